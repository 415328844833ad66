"""The simulated camera: renders the rig's current state and writes a DNG like a real camera.

Each capture takes the *true* geometry of the simulated rig (``sim_rig.geometry()``:
positions with positioning error), renders the target sitting in the holder
(``sim_rig`` target role: sample | white | chart | geocal) lit by the lamp when it is on,
turns the radiance into raw DN (:mod:`btfrig.sim.sensor`: noise seeded from the run seed
and the destination file name), writes the DNG atomically, and takes
``camera.transfer_time_s`` of simulated time. Camera faults of the fault plan
(``capture_error``, ``disk_full``, ``timeout``, ``corrupt_file``) are injected here, and so are the
faults that spoil one exposure's image (:data:`btfrig.sim.faults.SCENE_KINDS`, :func:`spoil_radiance`):
``flicker`` (the lamp gives :data:`FLICKER_FACTOR` of its output), ``defocus`` (a Gaussian blur of
:data:`DEFOCUS_SIGMA_FRAC` of the image width) and ``bump`` (the sample, knocked, is tilted by
:data:`BUMP_DEG` about its x axis during the exposure; it settles back before the next one).
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging

import numpy as np

from btfrig.errors import ConfigError
from btfrig.holderconfig import holder_from_config
from btfrig.rig.camera import Camera, CaptureFailed, DiskFull, write_frame
from btfrig.rig.device import DeviceTimeout, Limits, Status
from btfrig.sim import spectral
from btfrig.sim.cameramodel import camera_model_from_config
from btfrig.sim.dng import dng_bytes
from btfrig.sim.materials import load_material
from btfrig.sim.schema import sim_defaults
from btfrig.sim.sensor import expose, sensor_levels, sensor_settings, shot_seed

log = logging.getLogger(__name__)

__all__ = ["SimCamera", "make_renderer", "spoil_radiance", "FLICKER_FACTOR", "DEFOCUS_SIGMA_FRAC", "BUMP_DEG"]

#: ``flicker``: the lamp's output during the exposure, relative to its set output (an HMI arc's dip).
FLICKER_FACTOR = 0.5
#: ``defocus``: standard deviation of the blur, as a fraction of the image width (3.1 px at 256 px).
DEFOCUS_SIGMA_FRAC = 0.012
#: ``bump``: tilt of the knocked sample (and its holder) about the sample's x axis, degrees.
BUMP_DEG = 6.0


def _section(config, name):
    data = getattr(config, "data", config) or {}
    return data.get(name) or {}


def make_renderer(config=None, *, renderer: str | None = None):
    """The renderer of a config: :class:`RigScene` (Mitsuba) or :class:`PlanarRenderer` (stand-in),
    drawing the config's holder (:func:`btfrig.holderconfig.holder_from_config`). The Mitsuba scene
    draws the holder's rim (:func:`btfrig.rig.kinematics.holder_rim` of ``rig``); the planar stand-in has no
    relief and draws none."""
    sim = {**sim_defaults(), **_section(config, "sim")}
    layout = holder_from_config(config)
    renderer = renderer or sim["renderer"]
    cam = camera_model_from_config(config, margin_px=int(sim["render"]["margin_px"]))
    model = sensor_settings(config)["camera_model"]
    if renderer == "planar":
        from btfrig.sim.planar import PlanarRenderer

        return PlanarRenderer(cam, lamp=sim["lamp"], camera_model_name=model,
                              plate_texels_per_mm=float(sim["render"]["plate_texels_per_mm"]), chart=sim["chart"],
                              layout=layout)
    if renderer == "mitsuba":
        from btfrig.rig.kinematics import holder_rim
        from btfrig.sim.scene import RigScene

        return RigScene(load_material(sim["material"]), cam, render=sim["render"], lamp=sim["lamp"],
                        camera_model_name=model, chart=sim["chart"], layout=layout,
                        rim=holder_rim(_section(config, "rig")))
    raise ConfigError(f"sim.renderer: must be 'mitsuba' or 'planar', not {renderer!r}")


def _rig_target(sim_rig) -> str:
    for attr in ("target", "current_target"):
        v = getattr(sim_rig, attr, None)
        v = v() if callable(v) else v
        if isinstance(v, str):
            return v
    return "sample"


def _lamp_power_factor(sim_rig, nominal_power_w: float) -> float:
    """Lamp output relative to the nominal power (1 when the rig has no power set-point)."""
    lamp = getattr(sim_rig, "lamp", None)
    power = getattr(lamp, "power_w", None)
    return 1.0 if not isinstance(power, (int, float)) else float(power) / nominal_power_w


def _lamp_lit(sim_rig) -> bool:
    for attr in ("lamp_lit", "lamp_is_lit"):
        f = getattr(sim_rig, attr, None)
        if callable(f):
            return bool(f())
    lamps = getattr(sim_rig, "lamps", None)
    if isinstance(lamps, dict) and lamps:
        return any(lp.is_lit() for lp in lamps.values())
    lamp = getattr(sim_rig, "lamp", None)
    if lamp is not None and hasattr(lamp, "is_lit"):
        return bool(lamp.is_lit())
    return True


def _state_key(geometry, target: str) -> str:
    """A digest of what a render depends on: the target and the exact geometry (float64 bytes)."""
    h = hashlib.sha256(target.encode())
    for a in (geometry.sample_to_world, geometry.camera_to_world, geometry.lamp_pos_world, geometry.lamp_aim_world):
        h.update(np.ascontiguousarray(a, np.float64).tobytes())
    return h.hexdigest()[:32]


def spoil_radiance(radiance: np.ndarray, kinds, *, rerender=None) -> np.ndarray:
    """Apply the image faults of ``kinds`` (``flicker``, ``defocus``, ``bump``) to ``radiance``.

    Parameters
    ----------
    radiance : ndarray (H, W, 3) float32
        Camera raw RGB radiance of the unspoiled exposure.
    kinds : set of str
        Fault kinds firing at this capture (others are ignored).
    rerender : callable, optional
        ``rerender() -> radiance`` of the bumped scene (``bump`` needs it; without it ``bump`` is ignored).

    Returns
    -------
    ndarray (H, W, 3) float32
    """
    out = np.asarray(radiance, np.float32)
    if "bump" in kinds and rerender is not None:
        out = np.asarray(rerender(), np.float32)
    if "defocus" in kinds:
        from scipy.ndimage import gaussian_filter

        sigma = DEFOCUS_SIGMA_FRAC * out.shape[1]
        out = gaussian_filter(out, sigma=(sigma, sigma, 0), mode="nearest").astype(np.float32)
    if "flicker" in kinds:
        out = out * np.float32(FLICKER_FACTOR)
    return out


class SimCamera(Camera):
    """A :class:`btfrig.rig.camera.Camera` backed by the simulator.

    Parameters
    ----------
    config : Config or dict
        The station config (``camera`` and ``sim`` sections).
    sim_rig : SimRig
        Supplies ``geometry()`` (true ShotGeometry), the target role and the lamp state.
    clock : SimClock, optional
        Simulated time (default: ``sim_rig.clock``); the transfer time elapses on it.
    faults : FaultPlan, optional
        Camera faults (``device: camera``); default ``sim_rig.faults`` when present.
    renderer : "mitsuba" | "planar", optional
        Overrides ``sim.renderer``.
    """

    def __init__(self, config, *, sim_rig, clock=None, faults=None, renderer: str | None = None):
        self.config = config
        self.sim_rig = sim_rig
        self.clock = clock if clock is not None else getattr(sim_rig, "clock", None)
        self.faults = faults if faults is not None else getattr(sim_rig, "faults", None)
        sim = {**sim_defaults(), **_section(config, "sim")}
        self.seed = int(sim["seed"])
        self.sensor = sensor_settings(config)
        self.black, self.white, _ = sensor_levels(self.sensor)
        cam = _section(config, "camera")
        self.transfer_s = float(cam.get("transfer_time_s", 1.5))
        self.latency_s = float(cam.get("trigger_latency_s", 0.0))
        er, gr = cam.get("exposure_range_s", [1e-4, 30.0]), cam.get("gain_range", [1.0, 16.0])
        self.exposure_limits = Limits(float(er[0]), float(er[1]), "s")
        self.gain_limits = Limits(float(gr[0]), float(gr[1]), "x")
        self.nominal_power_w = float(sim["lamp"]["nominal_power_w"])
        self.colour_tags = spectral.dng_colour_tags(self.sensor["camera_model"], sim["lamp"]["spectrum"],
                                                    float(sim["lamp"]["temperature_k"]))
        self.renderer_name = renderer or sim["renderer"]
        self.renderer = make_renderer(config, renderer=self.renderer_name)
        self.model = camera_model_from_config(config)
        self.last_radiance = None
        self._last_render = None  # (state key, radiance) of the last render
        self.renders = 0  # how many renders this camera made (frames of one bracket share one)

    def describe(self) -> dict:
        return {"model": f"btfrig SimCamera ({self.renderer_name})", "serial": "SIM-0001",
                "resolution": [self.model.width, self.model.height], "raw_format": "DNG",
                "exposure_limits": self.exposure_limits.as_dict(), "gain_limits": self.gain_limits.as_dict()}

    def render_radiance(self, *, name: str | None = None) -> np.ndarray:
        """Camera raw RGB radiance (H, W, 3) of the rig's current state (zeros when the lamp is off).

        The render is a function of the scene state alone: its Monte Carlo seed comes from
        the run seed, the target and the true geometry (not from the file name), so the
        frames of one exposure bracket see one scene, and the last render is reused while
        the state has not changed (a bracket renders once). A resumed run renders the same
        radiance as an uninterrupted one. ``name`` is accepted for callers that pass it.

        The Mitsuba render is the same bits in every process and with any number of threads
        (:class:`btfrig.sim.scene.RigScene`: the relief's vertex normals are computed in a fixed
        order, and a samples-per-pixel count that is not a power of two renders in power-of-two
        passes), so two runs of one seed and config write identical DNG bytes.
        """
        if not _lamp_lit(self.sim_rig):
            return np.zeros((self.model.height, self.model.width, 3), np.float32)
        geometry = self.sim_rig.geometry()
        target = _rig_target(self.sim_rig)
        key = _state_key(geometry, target)
        if self._last_render is None or self._last_render[0] != key:
            img = self.renderer.render(geometry, target=target, seed=shot_seed(self.seed, "r" + key))
            self._last_render = (key, img)
            self.renders += 1
        img = self._last_render[1]
        # Rendering is linear in the lamp's intensity, so the set power scales the result exactly.
        k = _lamp_power_factor(self.sim_rig, self.nominal_power_w)
        return img if k == 1.0 else img * np.float32(k)

    def capture(self, exposure_s: float, gain: float, dest_path, *, timeout: float | None = None) -> Status:
        """Render, expose, write ``dest_path`` atomically; see :meth:`btfrig.rig.camera.Camera.capture`."""
        try:
            exposure_s, gain, dest = self._check_request(exposure_s, gain, dest_path)
        except Exception as exc:
            return Status.failed(self.name, exc)
        kinds = self.faults.tick("camera") if self.faults is not None else set()
        # Render now, in the caller's thread (the exposure: the rig must hold still), then
        # let the transfer time pass in the background; the Status completes after the write.
        try:
            data = self._frame_bytes(exposure_s, gain, dest.name, kinds)
        except Exception as exc:
            return Status.failed(self.name, exc)

        def work(status):
            if self.clock is not None:
                self.clock.sleep(self.latency_s + exposure_s + self.transfer_s)
            return self._deliver(dest, data, kinds, exposure_s, gain)

        limit = timeout or (exposure_s + self.latency_s + self.transfer_s) / getattr(self.clock, "time_scale", 1.0) + 60
        return Status.run_in_thread(self.name, work, timeout=limit)

    def _deliver(self, dest, data, kinds, exposure_s, gain) -> dict:
        """The end of a download: the injected faults, else the frame written atomically."""
        if "timeout" in kinds:
            raise DeviceTimeout(self.name, "no frame from the camera (injected timeout)")
        if "disk_full" in kinds:
            raise DiskFull(self.name, f"no space left writing {dest} (injected)")
        info = write_frame(dest, data, device=self.name)
        info.update(exposure_s=exposure_s, gain=gain)
        return info

    def capture_group(self, indices, exposure_s: float, gain: float, dest_paths) -> list[Status]:
        """Trigger cameras ``indices`` of the dome together; one frame each to ``dest_paths``.

        Every frame is rendered now for its camera (the rig holds still for the exposure); the downloads
        then share ``camera.parallel_transfers`` links (0: one per camera), so frame ``k`` of the group is
        written at trigger + latency + exposure + ``(k // links + 1) * transfer_time_s`` simulated seconds
        (:mod:`btfrig.acquisition.parallel`). Faults are injected per frame, as for :meth:`capture`.
        Returns one Status per camera, in order.
        """
        links = int(_section(self.config, "camera").get("parallel_transfers", 0) or 0) or max(len(indices), 1)
        t0 = self.clock.now() if self.clock is not None else 0.0
        scale = getattr(self.clock, "time_scale", 1.0)
        out = []
        for k, (index, dest_path) in enumerate(zip(indices, dest_paths)):
            self.select(index)
            try:
                exposure_s, gain, dest = self._check_request(exposure_s, gain, dest_path)
                kinds = self.faults.tick("camera") if self.faults is not None else set()
                data = self._frame_bytes(exposure_s, gain, dest.name, kinds)
            except Exception as exc:
                out.append(Status.failed(self.name, exc))
                continue
            done_at = t0 + self.latency_s + exposure_s + (k // links + 1) * self.transfer_s

            def work(status, dest=dest, data=data, kinds=kinds, done_at=done_at):
                if self.clock is not None:
                    self.clock.wait_until(done_at)  # absolute: the group's trigger time anchors every download
                return self._deliver(dest, data, kinds, exposure_s, gain)

            out.append(Status.run_in_thread(self.name, work, timeout=(done_at - t0) / scale + 60))
        return out

    def _frame_bytes(self, exposure_s, gain, name, kinds=frozenset()) -> bytes:
        if "capture_error" in kinds:
            raise CaptureFailed(self.name, "capture failed (injected camera fault)")
        radiance = self.render_radiance(name=name)
        if kinds & {"flicker", "defocus", "bump"}:
            radiance = self.spoil_radiance(radiance, kinds)
        self.last_radiance = radiance
        raw = expose(radiance, exposure_s=exposure_s, gain=gain, sensor=self.sensor,
                     seed=shot_seed(self.seed, name))
        data = dng_bytes(raw, black_level=self.black, white_level=self.white,
                         model=f"btfrig SimCamera {self.sensor['camera_model']}",
                         color_matrix=self.colour_tags[0], as_shot_neutral=self.colour_tags[1])
        if "corrupt_file" in kinds:
            data = data[: len(data) // 3]
        return data

    def spoil_radiance(self, radiance: np.ndarray, kinds) -> np.ndarray:
        """``radiance`` (H, W, 3) as one exposure spoiled by ``kinds`` sees it (see the module docstring)."""
        return spoil_radiance(radiance, kinds, rerender=self._bumped_radiance)

    def _bumped_radiance(self) -> np.ndarray:
        """The rig's current state rendered with the sample (and holder) tilted by :data:`BUMP_DEG`."""
        g = self.sim_rig.geometry()
        a = np.radians(BUMP_DEG)
        rot = np.eye(4)
        rot[1:3, 1:3] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
        s2w = np.asarray(g.sample_to_world, np.float64)
        moved = dataclasses.replace(g, sample_to_world=s2w @ rot)
        img = self.renderer.render(moved, target=_rig_target(self.sim_rig), seed=shot_seed(self.seed, "bump"))
        k = _lamp_power_factor(self.sim_rig, self.nominal_power_w)
        return img if k == 1.0 else img * np.float32(k)

    def _capture_bytes(self, exposure_s: float, gain: float) -> bytes:
        return self._frame_bytes(exposure_s, gain, f"frame-{id(self)}")
