"""The Mitsuba scene of the rig: holder + target + lamp + camera, loaded once, moved in place.

Everything is built in the *sample-local* frame; each shot transforms the camera and the
lamp into that frame (``inv(sample_to_world) @ camera_to_world``), which is exact for a
rigid motion and means a shot only updates two transforms with ``mi.traverse``
(measured bit-identical to reloading). One scene per target role is loaded lazily and
kept for the life of the object.

Colour (``sim.render.spectral`` / ``rgb_mode``): spectral variants render camera raw RGB
directly (``specfilm`` with the camera's measured sensitivities, the lamp's spectrum,
ColorChecker spectra). RGB variants either render in *camera* RGB (``rgb_mode: camera``:
every reflectance becomes its per-channel band average under the lamp,
:func:`btfrig.sim.spectral.camera_band_reflectance`, of the same spectrum the spectral
variant would use; exact for single-bounce light, no spectral Monte Carlo noise) or in
linear sRGB converted by :func:`btfrig.sim.spectral.srgb_to_camera_matrix` (``srgb``).
Output radiance units: ``channel_k = sum L(lambda) s_k(lambda) dlambda`` (nm).
"""

from __future__ import annotations

import atexit
import logging
import shutil
import tempfile
from pathlib import Path

import numpy as np

from btfrig.charts import chart_grid, load_chart
from btfrig.holder import DEFAULT_HOLDER, WHITE_REFLECTANCE, HolderLayout, Rim
from btfrig.sim import geometry as geo
from btfrig.sim import spectral
from btfrig.sim.cameramodel import CameraModel
from btfrig.sim.materials import Material, heightfield
from btfrig.sim.variants import set_variant

log = logging.getLogger(__name__)

__all__ = ["RigScene", "TARGETS", "render_passes", "MAX_PASS_SPP", "mi_camera_to_world", "sample_shapes",
           "frontal_camera", "look_at_camera"]

TARGETS = ("sample", "white", "chart", "geocal")
#: Reflectance of the chart's black background.
CHART_BACKGROUND = 0.03
#: Film windows snap to multiples of this many render pixels: Dr.Jit compiles one kernel per
#: window (~0.3 s); over all 6561 H2 pairs 64 px gives 42 windows and traces 68 % of the film
#: (32 px: 158 windows, 59 %; measured with the reference rig).
CROP_QUANTUM_PX = 64
_FLIP = np.diag([-1.0, -1.0, 1.0, 1.0])  # OpenCV camera (x right, y down) -> Mitsuba (x left, y up)
#: Most samples per pixel of one render pass (a power of four, so every sampler keeps it).
MAX_PASS_SPP = 1024


def render_passes(spp: int, sampler: str = "multijitter") -> list[int]:
    """Samples per pixel of each render pass of a ``spp`` render, largest first (they sum to ``spp``).

    A pass renders a power-of-two number of samples per pixel (a power of four for the
    ``stratified`` sampler, which rounds others up to a square), at most :data:`MAX_PASS_SPP`,
    because then the render is the same bits on every run: Mitsuba's LLVM backend adds a
    pixel's samples (consecutive in the wavefront) into the film with atomic adds, and splits
    the wavefront into power-of-two work blocks run by parallel threads; with a power-of-two
    count a pixel's samples never straddle two blocks, so their order of addition is fixed.
    Measured: 6 renders of one shot in one process at 8 spp give 1 result; at 3 or 5 (rounded
    to 6 by multijitter) spp they give 4-6 different ones. One pass (today's render, bit for
    bit) when ``spp`` already is such a count.
    """
    spp = int(spp)
    if spp < 1:
        raise ValueError(f"spp must be >= 1, not {spp}")
    base = 4 if sampler == "stratified" else 2
    passes, unit = [], 1
    while unit * base <= min(spp, MAX_PASS_SPP):
        unit *= base
    while spp > 0:
        while unit > spp:
            unit //= base
        passes.append(unit)
        spp -= unit
    return passes


def mi_camera_to_world(camera_to_frame: np.ndarray) -> np.ndarray:
    """Mitsuba sensor ``to_world`` from an OpenCV camera-to-frame rigid transform (4, 4)."""
    return np.asarray(camera_to_frame, np.float64) @ _FLIP


def look_at_camera(eye, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenCV camera-to-frame transform (4, 4) of a camera at ``eye`` looking at ``target``.

    Image ``-y`` (up) is the projection of ``up``; for a camera on the ``up`` axis, +y of
    the frame is used instead, giving the frontal view with +y up in the image.
    """
    eye, target = np.asarray(eye, np.float64), np.asarray(target, np.float64)
    z = target - eye
    z /= np.linalg.norm(z)
    up = np.asarray(up, np.float64)
    if np.linalg.norm(np.cross(z, up)) < 1e-9:
        up = np.array([0.0, 1.0, 0.0])
    x = np.cross(-up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def frontal_camera(distance: float) -> np.ndarray:
    """OpenCV camera-to-sample transform of the frontal view at ``distance`` metres (+y up in the image)."""
    return look_at_camera([0.0, 0.0, distance])


def _tmpdir() -> Path:
    d = Path(tempfile.mkdtemp(prefix="btfrig-sim-"))
    atexit.register(shutil.rmtree, d, True)
    return d


def _reflectance(value, *, spectral_mode: bool, lamp_kind=None, band=None):
    """A Mitsuba reflectance for a scalar (flat) or a spectrum on WAVELENGTHS.

    ``band``: a function spectrum -> camera-channel reflectances (camera-RGB mode).
    """
    v = np.asarray(value, np.float64)
    if v.ndim == 0:
        return {"type": "spectrum", "value": float(v)} if spectral_mode else {"type": "rgb", "value": [float(v)] * 3}
    if spectral_mode:
        return spectral.mi_spectrum(v)
    rgb = band(v) if band is not None else _srgb_of_reflectance(v, lamp_kind)
    return {"type": "rgb", "value": [float(c) for c in rgb]}


def _camera_rgb_bsdf(node, band):
    """A copy of a BSDF dict with every ``{type: rgb}`` colour replaced by its camera-band values."""
    if isinstance(node, dict):
        if node.get("type") == "rgb" and "value" in node:
            spd = spectral.srgb_reflectance_spectrum(tuple(float(c) for c in node["value"]))
            return {"type": "rgb", "value": [float(c) for c in band(spd)]}
        return {k: _camera_rgb_bsdf(v, band) for k, v in node.items()}
    return node


def _srgb_of_reflectance(refl, lamp_kind):
    lamp = spectral.lamp_spectrum(*lamp_kind)
    xyz = np.einsum("...n,n,nk->...k", refl, lamp, spectral.cie_xyz_cmfs()) * spectral.DLAMBDA / np.pi
    return np.clip(xyz / spectral.xyz_white_scale(lamp) @ spectral.XYZ_TO_LINEAR_SRGB.T, 0, 1)


def sample_shapes(material: Material, *, texels_per_mm: float, half_size: float | None, tmp: Path,
                  prefix: str = "sample") -> dict:
    """Mitsuba shape dicts of a heightfield sample, one PLY per BSDF label.

    A relief (not ``flat``) gets smooth vertex normals computed here, deterministically,
    from the faces of its own PLY (:func:`btfrig.sim.geometry.vertex_normals`), and written
    into the file: left to Mitsuba they would change in the last bits with every load, and
    renders of the same shot with them (measured: 1 DN in a few pixels of some frames
    between two runs of the same seed).
    """
    x, y, z, label = heightfield(material, texels_per_mm=texels_per_mm, half_size=half_size)
    v, f, uv = geo.grid_mesh(x, y, z)
    lab_v = label.ravel()
    tri_label = np.max(lab_v[f], axis=1) if len(material.bsdfs) > 1 else np.zeros(len(f), int)
    flat = material.kind == "flat"
    shapes = {}
    for k, bsdf in enumerate(material.bsdfs):
        fk = f[tri_label == k]
        if len(fk) == 0:
            continue
        normals = None if flat else geo.vertex_normals(v, fk)
        p = geo.write_ply(tmp / f"{prefix}_{material.name}_{k}_{id(shapes)}.ply", v, fk, uv, normals=normals)
        shapes[f"{prefix}_{k}"] = {"type": "ply", "filename": str(p), "bsdf": dict(bsdf), "face_normals": flat}
    return shapes


class RigScene:
    """Loaded Mitsuba scenes (one per target) that render a shot from a ShotGeometry.

    Parameters
    ----------
    material : Material
        The sample in the opening (target ``"sample"``).
    camera : CameraModel
    render : dict
        The ``sim.render`` config section.
    lamp : dict
        The ``sim.lamp`` config section.
    camera_model_name : str
        ``colour.MSDS_CAMERA_SENSITIVITIES`` key.
    rim : btfrig.holder.Rim, optional
        The holder's rim (:func:`btfrig.sim.geometry.rim_mesh`), drawn for every target;
        ``None`` (the default here) or a height of 0: none. A simulated rig's camera passes its
        config's ``rig.holder`` (:func:`btfrig.sim.camera.make_renderer`).
    """

    def __init__(self, material: Material, camera: CameraModel, *, render: dict, lamp: dict,
                 camera_model_name: str = "Nikon 5100 (NPL)", layout: HolderLayout = DEFAULT_HOLDER,
                 chart: str = "ColorChecker N Ohta", rim: Rim | None = None):
        self.material, self.camera, self.render_cfg, self.lamp_cfg = material, camera, render, lamp
        self.chart = chart
        self.layout = layout
        self.rim = None if rim is None or float(rim[0]) <= 0 else Rim(*(float(v) for v in rim))
        self.spectral = bool(render["spectral"])
        self.camera_rgb = not self.spectral and render.get("rgb_mode", "camera") == "camera"
        self.sens = spectral.camera_sensitivities(camera_model_name)
        self.lamp_kind = (lamp["spectrum"], float(lamp["temperature_k"]))
        self.lamp_spd = spectral.lamp_spectrum(*self.lamp_kind)
        self.srgb_to_cam = spectral.srgb_to_camera_matrix(camera_model_name, *self.lamp_kind)
        self._band = (lambda spd: spectral.camera_band_reflectance(spd, lamp=self.lamp_spd, sensitivities=self.sens)) \
            if self.camera_rgb else None
        # The lamp's camera-RGB radiance per unit: sum S s_k dlambda (camera-RGB mode).
        self._lamp_cam = np.pi * spectral.camera_rgb(1.0, lamp=self.lamp_spd, sensitivities=self.sens)
        self.mi = set_variant(spectral=self.spectral)
        self.variant = self.mi.variant()
        self.ss = int(round(render.get("resolution_scale", 1)))
        self._scenes: dict = {}
        self._params: dict = {}
        self._intensity = None
        self._tmp = _tmpdir()
        log.info("RigScene: variant %s, material %s", self.variant, material.name)

    # -- building ----------------------------------------------------------------------------
    def _film(self):
        w, h = self.camera.render_size(self.ss)
        base = {"width": w, "height": h, "rfilter": {"type": "box"}}
        if not self.spectral:
            return {"type": "hdrfilm", "pixel_format": "rgb", **base}
        chans = {f"s{k}_{c}": spectral.mi_spectrum(self.sens[:, k]) for k, c in enumerate("rgb")}
        return {"type": "specfilm", **base, **chans}

    def _target_shapes(self, target: str) -> dict:
        sm = self.spectral
        L = self.layout
        half = L.opening_size / 2
        if target == "sample":
            mat = self.material
            if self.camera_rgb:
                from dataclasses import replace

                mat = replace(mat, bsdfs=[_camera_rgb_bsdf(b, self._band) for b in mat.bsdfs])
                set_variant(spectral=False)  # the upsampling above visits the spectral variant
            return sample_shapes(mat, texels_per_mm=float(self.render_cfg["mesh_texels_per_mm"]),
                                 half_size=None, tmp=self._tmp)
        if target == "white":
            v, f, uv = geo.square_mesh(half)
            p = geo.write_ply(self._tmp / "white.ply", v, f, uv)
            return {"white": {"type": "ply", "filename": str(p), "face_normals": True,
                              "bsdf": {"type": "diffuse", "reflectance": _reflectance(WHITE_REFLECTANCE,
                                                                                      spectral_mode=sm)}}}
        if target == "chart":
            out = {}
            v, f, uv = geo.square_mesh(half, z=-2e-4)
            p = geo.write_ply(self._tmp / "chart_bg.ply", v, f, uv)
            out["chart_bg"] = {"type": "ply", "filename": str(p), "face_normals": True,
                               "bsdf": {"type": "diffuse",
                                        "reflectance": _reflectance(CHART_BACKGROUND, spectral_mode=sm)}}
            refl = spectral.colorchecker_reflectances(self.chart)
            centres, side = chart_grid(load_chart(self.chart), L)
            for i, (cx, cy) in enumerate(centres):
                v, f, uv = geo.square_mesh(side / 2, centre=(cx, cy))
                p = geo.write_ply(self._tmp / f"patch{i}.ply", v, f, uv)
                out[f"patch{i:02d}"] = {"type": "ply", "filename": str(p), "face_normals": True,
                                        "bsdf": {"type": "diffuse", "reflectance": _reflectance(
                                            refl[i], spectral_mode=sm, lamp_kind=self.lamp_kind, band=self._band)}}
            return out
        if target == "geocal":
            img = geo.chessboard_bitmap(layout=L)
            v, f, uv = geo.square_mesh(half)
            p = geo.write_ply(self._tmp / "board.ply", v, f, uv)
            return {"board": {"type": "ply", "filename": str(p), "face_normals": True,
                              "bsdf": {"type": "diffuse", "reflectance": self._bitmap(img)}}}
        raise ValueError(f"target must be one of {TARGETS}, not {target!r}")

    def _bitmap(self, grey: np.ndarray) -> dict:
        rgb = np.repeat(np.asarray(grey, np.float32)[..., None], 3, axis=-1)
        return {"type": "bitmap", "bitmap": self.mi.Bitmap(rgb), "filter_type": "nearest", "wrap_mode": "clamp"}

    def _scene_dict(self, target: str) -> dict:
        mi, L = self.mi, self.layout
        rc = self.render_cfg
        f, cx, cy = self.camera.render_intrinsics(self.ss)
        w, h = self.camera.render_size(self.ss)
        integ = {"type": rc["integrator"]}
        if rc["integrator"] == "path":
            integ["max_depth"] = int(rc["max_depth"])
        sensor = {"type": "perspective", "fov_axis": "x", "fov": float(np.degrees(2 * np.arctan(w / 2 / f))),
                  # Mitsuba's offsets move the principal point opposite to OpenCV's (measured).
                  "principal_point_offset_x": float((w / 2 - (cx + 0.5)) / w),
                  "principal_point_offset_y": float((h / 2 - (cy + 0.5)) / h),
                  "near_clip": 1e-3, "far_clip": 100.0,
                  "to_world": mi.ScalarTransform4f(mi_camera_to_world(frontal_camera(1.0))),
                  "film": self._film(), "sampler": {"type": rc.get("sampler", "multijitter"), "sample_count": int(rc["spp"])}}
        i0 = self._intensity
        lamp = {"type": "spot", "cutoff_angle": float(self.lamp_cfg["cutoff_deg"]),
                "beam_width": float(self.lamp_cfg["beam_deg"]),
                "intensity": spectral.mi_spectrum(self.lamp_spd, scale=i0) if self.spectral
                else {"type": "rgb", "value": [float(c) for c in (self._lamp_cam if self.camera_rgb else np.ones(3)) * i0]},
                "to_world": mi.ScalarTransform4f().look_at([0, 0, 1], [0, 0, 0], [0, 1, 0])}
        plate_img = geo.plate_bitmap(texels_per_mm=float(rc["plate_texels_per_mm"]), layout=L)
        v, fa, uv = geo.plate_mesh(L)
        p_plate = geo.write_ply(self._tmp / "plate.ply", v, fa, uv)
        v, fa, _ = geo.wall_mesh(L)
        p_wall = geo.write_ply(self._tmp / "walls.ply", v, fa)
        d = {"type": "scene", "integrator": integ, "sensor": sensor, "lamp": lamp,
             "plate": {"type": "ply", "filename": str(p_plate), "face_normals": True,
                       "bsdf": {"type": "diffuse", "reflectance": self._bitmap(plate_img)}},
             "walls": {"type": "ply", "filename": str(p_wall), "face_normals": True,
                       "bsdf": {"type": "diffuse", "reflectance": _reflectance(L.plate_reflectance,
                                                                               spectral_mode=self.spectral)}}}
        if self.rim is not None:
            v, fa, _ = geo.rim_mesh(self.rim)
            grey = _reflectance(L.plate_reflectance, spectral_mode=self.spectral)
            d["rim"] = {"type": "ply", "filename": str(geo.write_ply(self._tmp / "rim.ply", v, fa)),
                        "face_normals": True, "bsdf": {"type": "diffuse", "reflectance": grey}}
        d.update(self._target_shapes(target))
        return d

    def _scene(self, target: str):
        self.mi = set_variant(spectral=self.spectral)  # another object may have switched it
        if target not in self._scenes:
            if target not in TARGETS:
                raise ValueError(f"target must be one of {TARGETS}, not {target!r}")
            self._scenes[target] = self.mi.load_dict(self._scene_dict(target))
            self._params[target] = self.mi.traverse(self._scenes[target])
        return self._scenes[target], self._params[target]

    # -- rendering ---------------------------------------------------------------------------
    def render_undistorted(self, geometry, *, target: str = "sample", seed: int = 0,
                           spp: int | None = None, window: tuple[int, int, int, int] | None = None) -> np.ndarray:
        """Camera raw RGB radiance (h_r, w_r, 3) float32 of the undistorted render with margin.

        ``window = (x0, y0, width, height)`` (render pixels of the undistorted film) renders that
        window only, through the film's ``crop_offset`` / ``crop_size``, and returns it alone
        (height, width, 3): studies of per-pixel error at large cameras (a 6 MP frame's
        reference at hundreds of spp) then cost the window's area. Mitsuba seeds each sample
        from its index in the film's wavefront, so a window is another Monte Carlo realization
        of the same pixels than the full film (same expectation, same variance).
        """
        mi = self.mi
        to_local = np.linalg.inv(np.asarray(geometry.sample_to_world, np.float64))
        cam_local = to_local @ np.asarray(geometry.camera_to_world, np.float64)
        lamp_local = (to_local @ np.append(geometry.lamp_pos_world, 1.0))[:3]
        aim_local = (to_local @ np.append(geometry.lamp_aim_world, 1.0))[:3]
        if self._intensity is None:  # a fixed lamp: intensity from the first shot's distance
            self._intensity = float(self.lamp_cfg["irradiance"]) * float(np.sum((lamp_local - aim_local) ** 2))
        scene, params = self._scene(target)
        axis = aim_local - lamp_local
        up = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 * np.linalg.norm(axis) else np.array([0.0, 1.0, 0.0])
        params["sensor.to_world"] = mi.ScalarTransform4f(mi_camera_to_world(cam_local))
        params["lamp.to_world"] = mi.ScalarTransform4f().look_at(lamp_local, aim_local, up)
        w, h = self.camera.render_size(self.ss)
        if window is not None:
            x0, y0, cw, ch = (int(k) for k in window)
            if not (0 <= x0 and 0 <= y0 and cw >= 1 and ch >= 1 and x0 + cw <= w and y0 + ch <= h):
                raise ValueError(f"window {tuple(window)} is not inside the {w} x {h} film")
        elif self.render_cfg.get("crop", True):
            (x0, y0), (cw, ch) = self.crop_window(scene, cam_local)
        else:
            (x0, y0), (cw, ch) = (0, 0), (w, h)
        params["sensor.film.crop_offset"] = mi.ScalarPoint2u(x0, y0)
        params["sensor.film.crop_size"] = mi.ScalarVector2u(cw, ch)
        params.update()
        img = self._render_passes(scene, seed=int(seed), spp=int(spp or self.render_cfg["spp"]))
        if not self.spectral:
            img = img[..., :3] if self.camera_rgb else img[..., :3] @ self.srgb_to_cam.T.astype(np.float32)
        if window is not None or (cw, ch) == (w, h):
            return img
        out = np.zeros((h, w, 3), np.float32)
        out[y0:y0 + ch, x0:x0 + cw] = img
        return out

    def _render_passes(self, scene, *, seed: int, spp: int) -> np.ndarray:
        """The film (float32) of ``spp`` samples per pixel, rendered in :func:`render_passes`.

        Pass ``i`` is seeded from ``(seed, i)``; the passes' films are averaged, weighted by
        their sample counts, in float64 and in pass order (one pass: its film as it is).
        """
        mi = self.mi
        passes = render_passes(spp, self.render_cfg.get("sampler", "multijitter"))
        acc = None
        for i, n in enumerate(passes):
            pass_seed = (seed + i * 0x9E3779B1) & 0x7FFFFFFF
            img = np.array(mi.render(scene, seed=pass_seed, spp=n), dtype=np.float32)
            if len(passes) == 1:
                return img
            acc = img.astype(np.float64) * n if acc is None else acc + img.astype(np.float64) * n
        return (acc / sum(passes)).astype(np.float32)

    def crop_window(self, scene, cam_local, *, margin_px: int = 2, quantum_px: int = CROP_QUANTUM_PX):
        """The render pixels (offset, size) that can see any shape of ``scene``.

        The scene's bounding box (sample-local, metres) is projected with the undistorted
        render's pinhole camera (``cam_local``: OpenCV camera-to-sample); the window is
        widened by ``margin_px`` and snapped outward to multiples of ``quantum_px`` so that
        nearby views share one compiled kernel (Dr.Jit compiles one per film window).
        Pixels outside it would see only empty space (zero radiance). The whole film when a
        box corner is behind the camera.
        """
        w, h = self.camera.render_size(self.ss)
        bb = scene.bbox()
        lo, hi = np.array(bb.min, np.float64), np.array(bb.max, np.float64)
        corners = np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]]
                            for i in (0, 1) for j in (0, 1) for k in (0, 1)])
        to_cam = np.linalg.inv(np.asarray(cam_local, np.float64))
        pc = corners @ to_cam[:3, :3].T + to_cam[:3, 3]
        if not np.all(np.isfinite(pc)) or np.any(pc[:, 2] <= 1e-6):
            return (0, 0), (w, h)
        f, cx, cy = self.camera.render_intrinsics(self.ss)
        u, v = f * pc[:, 0] / pc[:, 2] + cx, f * pc[:, 1] / pc[:, 2] + cy
        q = int(quantum_px)
        x0 = max(0, int(np.floor((u.min() + 0.5 - margin_px) / q)) * q)
        y0 = max(0, int(np.floor((v.min() + 0.5 - margin_px) / q)) * q)
        x1 = min(w, int(np.ceil((u.max() + 0.5 + margin_px) / q)) * q)
        y1 = min(h, int(np.ceil((v.max() + 0.5 + margin_px) / q)) * q)
        if x1 <= x0 or y1 <= y0:  # nothing in view: one quantum keeps the render call valid
            return (0, 0), (min(q, w), min(q, h))
        return (x0, y0), (x1 - x0, y1 - y0)

    def render(self, geometry, *, target: str = "sample", seed: int = 0, spp: int | None = None) -> np.ndarray:
        """Camera raw RGB radiance (height, width, 3) float32 on the distorted sensor grid."""
        return self.camera.distort_image(self.render_undistorted(geometry, target=target, seed=seed, spp=spp),
                                         supersample=self.ss)
