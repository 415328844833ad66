"""Capture-time shot check: every lit sample frame judged while the camera transfers the next.

The engine (:mod:`btfrig.acquisition.engine`) hands each downloaded sample frame to a
:class:`ShotChecker` before journaling it. The checker reads a 2 x 2-binned preview of the raw CFA
(one value per Bayer quad, black subtracted, as a fraction of ``white - black``) and measures:

``lamp``
    The lamp's level: the 90th percentile of the preview outside the sample's central ``roi_frac``
    (the holder plate: a diffuse grey, lit like the sample) divided by ``exposure_s * gain *
    cos(theta_light)``. The plate is Lambertian, so this is the same number at every view and
    light; a lamp that dipped during the exposure (flicker) or an exposure the camera did not
    apply gives another. Compared with the median of the accepted frames of the same view (two
    or more), else of every accepted frame: off by more than the factor ``lamp_tolerance`` either
    way is ``lamp``. The first accepted frames set the reference (no verdict before
    ``min_reference`` frames).
``sharp``
    Gradient energy of the plate region relative to its signal (``sum |grad|^2 / sum value^2``):
    the markers' and the plate texture's edges. A failed focus or a shaken sample lowers it.
    Compared with the median of the view's accepted frames (the first frame of a view is compared
    with no one: no verdict), below ``min_sharpness_ratio`` of it is ``sharp``.
``markers`` / ``pose``
    Where the program injected the holder-marker pose check (``pose_check``, as
    :class:`btfrig.postprocess.posecheck.PoseCheck`): a ``failed`` pose (the sample was knocked,
    an axis lost steps) is ``pose``; ``marker_drop`` or more markers fewer than the most any
    accepted frame of the view showed is ``markers`` (judged only where the view's accepted frames all
    showed one count: at oblique views how many markers are found changes with the light direction).
``saturated_frac``
    Of the sample region's CFA values, reported only (the exposure plan decides exposures).

With an exposure bracket every exposure is judged, each for what it can show (:func:`structure_frame`):
the ``lamp`` criterion at every exposure whose plate is not clipped (``plate_clip`` of the plate's values
at most ``max_plate_clip``; the level is per unit exposure, so one reference serves all exposures), and
``sharp``, ``markers`` and ``pose`` only on the shot's *structure frame*, the longest exposure whose plate
(its 99th percentile, the markers' white quiet zones) stays below saturation: the most signal with
unclipped edges. A frame decides that from its own preview and the bracket's exposures, so the verdict
needs no other frame of the shot (the engine judges each frame as its download ends).

A frame that fails any criterion is ``bad`` (the engine retakes it, then flags it); one that fails
none but lacks a reference is ``unknown`` (never an alarm); else ``ok``. Only ``ok`` and ``unknown``
frames enter the references, so one bad frame never moves them. The acquisition layer imports no
postprocessing (``tests/test_layering.py``): the pose check comes in as a callable from
:mod:`btfrig.assemble`; everything else here is numpy on the raw file.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["ShotVerdict", "ShotChecker", "preview", "region_masks", "shot_metrics", "checkable",
           "structure_frame"]


def preview(path, *, with_peak: bool = False):
    """The raw DNG at ``path`` binned 2 x 2 (a Bayer quad's mean), black subtracted, as a fraction of
    ``white - black`` (the levels from the DNG's BlackLevel / WhiteLevel tags): float32 (H // 2, W // 2).

    ``with_peak``: also the quad's largest value on the same scale, ``(mean, peak)``. A quad whose
    brightest channel has clipped has a mean below the saturation level that no longer grows with
    the light: only the peak tells it is saturated (:func:`shot_metrics`).
    """
    import tifffile

    with tifffile.TiffFile(str(path)) as tif:
        page: Any = tif.pages[0]
        raw = page.asarray()
        tags = page.tags
        black = float(np.mean(tags["BlackLevel"].value)) if "BlackLevel" in tags else 0.0
        white = float(np.max(tags["WhiteLevel"].value)) if "WhiteLevel" in tags else float(raw.max())
    h, w = (raw.shape[0] // 2) * 2, (raw.shape[1] // 2) * 2
    quads = raw[:h, :w].astype(np.float32).reshape(h // 2, 2, w // 2, 2)
    scale = np.float32(max(white - black, 1.0))
    mean = (quads.mean(axis=(1, 3)) - np.float32(black)) / scale
    if not with_peak:
        return mean
    return mean, (quads.max(axis=(1, 3)) - np.float32(black)) / scale


def _quad(geometry, camera: dict, shape, half: float) -> np.ndarray:
    """Pixels (bool ``shape``) inside the sample-plane square ``|x|, |y| <= half`` (metres) of a shot."""
    import cv2

    c = np.array([[-half, -half, 0, 1], [half, -half, 0, 1], [half, half, 0, 1], [-half, half, 0, 1]], np.float64)
    cam = (c @ np.asarray(geometry.sample_to_world).T) @ np.linalg.inv(np.asarray(geometry.camera_to_world)).T
    k = camera["intrinsics"]
    sx, sy = shape[1] / camera["width"], shape[0] / camera["height"]
    mask = np.zeros(shape, np.uint8)
    if np.all(cam[:, 2] > 0):
        u = (k["fx"] * cam[:, 0] / cam[:, 2] + k["cx"] + 0.5) * sx - 0.5
        v = (k["fy"] * cam[:, 1] / cam[:, 2] + k["cy"] + 0.5) * sy - 0.5
        cv2.fillConvexPoly(mask, np.round(np.stack([u, v], 1) * 16).astype(np.int32), 1, shift=4)
    return mask.astype(bool)


def region_masks(geometry, camera: dict, *, shape, layout=None) -> tuple[np.ndarray, np.ndarray]:
    """``(plate, sample)`` pixel masks (bool ``shape``) of a shot's preview.

    ``plate``: the holder plate between 0.6 of the way from the opening's edge to the plate's and
    0.92 of the plate's half size (the markers and the grey, away from both edges); ``sample``: the
    central 0.8 of the opening. ``geometry`` is the commanded :class:`btfrig.frames.ShotGeometry`,
    ``camera`` the config's ``camera`` section (pinhole intrinsics; the distortion is a sub-pixel
    matter at this scale), ``shape`` the preview's (h, w).
    """
    from btfrig.holder import DEFAULT_HOLDER

    lay = layout or DEFAULT_HOLDER
    ho, hp = lay.opening_size / 2, lay.plate_size / 2
    inner = ho + 0.15 * (hp - ho)
    plate = _quad(geometry, camera, shape, 0.92 * hp) & ~_quad(geometry, camera, shape, inner)
    return plate, _quad(geometry, camera, shape, 0.8 * ho)


def shot_metrics(img: np.ndarray, *, exposure_s: float, gain: float, light_dir, plate: np.ndarray,
                 sample: np.ndarray, saturation_level: float = 0.98, peak: np.ndarray | None = None) -> dict:
    """The check's measurements of one preview (see the module docstring).

    Parameters
    ----------
    img : ndarray (h, w) float32
        :func:`preview` of the frame.
    exposure_s, gain : float
        As the frame was taken (seconds, linear gain).
    light_dir : array_like (3,)
        Sample-local unit vector towards the lamp (``z``: the sample normal).
    plate, sample : ndarray (h, w) bool
        :func:`region_masks`.
    saturation_level : float
        A value at or above this fraction of the raw range is saturated.
    peak : ndarray (h, w) float32, optional
        The quads' largest raw value (:func:`preview` ``with_peak``): a quad is saturated when any of
        its four values is, and ``plate_clip``, ``saturated_frac`` and ``plate_p99`` are read from it.
        Without it, from ``img`` (a quad whose green alone clipped then passes for unsaturated, and
        the plate's median, no longer linear in the light, misjudged the lamp of a bracket's longer
        exposures by 27 %).

    Returns
    -------
    dict
        ``lamp`` (the plate's median per unit exposure, gain and ``cos theta_light``), ``sharp``
        (relative gradient energy of the plate, 1 / px^2), ``saturated_frac`` (of the sample),
        ``plate_px`` (pixels of the plate region), ``plate_clip`` (the plate's saturated fraction),
        ``plate_p99`` (the plate's 99th percentile, fraction of the raw range). NaN where a region is empty.
    """
    nan = float("nan")
    cos_l = max(float(np.asarray(light_dir, float)[2]), 0.02)
    n = int(plate.sum())
    level = float(np.median(img[plate])) if n else nan
    gy, gx = np.gradient(img)
    denom = float(np.sum(np.square(img[plate], dtype=np.float64))) if n else 0.0
    sharp = float(np.sum((gx * gx + gy * gy)[plate], dtype=np.float64) / denom) if denom > 0 else nan
    top = img if peak is None else peak
    sat = float(np.mean(top[sample] >= saturation_level)) if sample.any() else nan
    clip = float(np.mean(top[plate] >= saturation_level)) if n else nan
    p99 = float(np.percentile(top[plate], 99)) if n else nan
    return {"lamp": level / (exposure_s * gain * cos_l), "sharp": sharp, "saturated_frac": sat, "plate_px": n,
            "plate_clip": clip, "plate_p99": p99}


#: Judge the longer exposures of a bracket too (the lamp level at each unclipped one; sharpness, markers and
#: pose on :func:`structure_frame`'s choice). It was off: on the 3-exposure brackets of
#: tests/test_report_rigtime.py's run it judged 71 good frames of the longer exposures bad (65 lamp, 6 sharp).
#: The cause was the preview's quad mean: a quad whose green had clipped passed for unsaturated, so the plate's
#: median was no longer linear in the light. Saturation is now read from each quad's peak (``preview``
#: ``with_peak``), and the same run has no bad frame.
JUDGE_LONGER_EXPOSURES = True


def structure_frame(plate_p99: float, bracket_index: int, exposures, *, saturation_level: float = 0.98) -> bool:
    """Whether a frame is its shot's structure frame (``sharp``, ``markers``, ``pose`` are judged there).

    Parameters
    ----------
    plate_p99 : float
        This frame's plate 99th percentile, fraction of the raw range (:func:`shot_metrics`).
    bracket_index : int
        This frame's index in ``exposures``.
    exposures : sequence of (exposure_s, gain)
        The shot's bracket; None or one entry: every frame is a structure frame.
    saturation_level : float
        As :func:`shot_metrics`.

    Returns
    -------
    bool
        True where this frame is the bracket's longest exposure (exposure x gain) whose plate, predicted
        from this frame's own level (the sensor is linear), stays below ``saturation_level``; where every
        exposure clips, the shortest; a frame that cannot tell (no plate) only when it is the shortest.
    """
    if exposures is None or len(exposures) <= 1:
        return True
    h = [float(e) * float(g) for e, g in exposures]
    mine = h[bracket_index]
    shortest = int(np.argmin(h))
    if not math.isfinite(plate_p99) or plate_p99 >= saturation_level:
        return bracket_index == shortest  # clipped here: the prediction from this frame is a lower bound only
    fits = [k for k, hk in enumerate(h) if plate_p99 * hk / mine < saturation_level]
    best = max(fits, key=lambda k: h[k]) if fits else shortest
    return best == bracket_index


def checkable(shot) -> bool:
    """Whether the check judges ``shot`` (a plan shot): lit sample frames with a known light direction."""
    return shot.get("role") == "sample" and bool(shot.get("lamp")) and shot.get("light_dir") is not None


@dataclass
class ShotVerdict:
    """The check's verdict on one frame.

    Attributes
    ----------
    status : {"ok", "bad", "unknown"}
    reasons : list of str
        The criteria that failed (``lamp``, ``sharp``, ``markers``, ``pose``), empty unless ``bad``.
    metrics : dict
        Measurements (:func:`shot_metrics`, ``markers``, ``pose``) and their references.
    cost_s : float
        Wall seconds the check took (decode, statistics, pose check).
    """

    status: str
    reasons: list = field(default_factory=list)
    metrics: dict = field(default_factory=dict)
    cost_s: float = 0.0
    pose: Any = None  # the pose check's result, for the engine's pose window (not journaled here)

    @property
    def pose_only(self) -> bool:
        """Bad for the pose alone (the engine's pose path, re-homing, takes over after one retake)."""
        return self.status == "bad" and set(self.reasons) == {"pose"}

    def as_dict(self) -> dict:
        """JSON-ready fields for the ``shot`` record's ``check``."""
        r = (lambda v: v if not isinstance(v, float) or not math.isfinite(v) else float(f"{v:.6g}"))
        return {"status": self.status, "reasons": list(self.reasons),
                "metrics": {k: r(v) for k, v in self.metrics.items()}, "cost_s": round(self.cost_s, 6)}


@dataclass
class ShotChecker:
    """Judge lit sample frames against references built from the run's own accepted frames.

    Parameters
    ----------
    forward : callable, optional
        ``forward(positions) -> ShotGeometry`` (the rig model's forward kinematics); with ``camera``
        (the config's ``camera`` section) it places the plate and sample regions (:func:`region_masks`).
        Without them: the central ``roi_frac`` x ``roi_frac`` of the frame is the sample, the rest the plate.
    camera : dict, optional
    roi_frac : float
        See ``forward``.
    saturation_level : float
        As :func:`shot_metrics`.
    min_plate_px : int
        A plate region of fewer preview pixels gives no ``lamp`` and ``sharp`` verdict.
    lamp_tolerance : float
        Largest accepted ratio (either way) between a frame's lamp level and its reference (> 1).
    min_sharpness_ratio : float
        Smallest accepted sharpness relative to the view's reference (0..1).
    marker_drop : int
        This many markers fewer than the view's accepted frames showed is a failure (judged only where
        two or more accepted frames of the view all showed the same count: at oblique views the count
        changes with the image rotation that each light direction needs).
    min_reference : int
        Accepted frames the run-wide lamp reference needs before it judges.
    max_plate_clip : float
        A plate with a larger saturated fraction gives no ``lamp`` verdict (its median may be clipped).
    pose_check : callable, optional
        ``pose_check(path, view_dir) -> result`` with ``status`` and ``markers`` (the injected
        holder-marker pose check); None: no ``pose`` and ``markers`` criteria.
    """

    forward: Callable | None = None
    camera: dict | None = None
    roi_frac: float = 0.5
    saturation_level: float = 0.98
    min_plate_px: int = 64
    lamp_tolerance: float = 1.3
    min_sharpness_ratio: float = 0.6
    marker_drop: int = 2
    min_reference: int = 3
    max_plate_clip: float = 0.25
    pose_check: Callable | None = None
    _lamp: dict = field(default_factory=dict)  # (view_index, bracket_index) -> accepted lamp levels
    _sharp: dict = field(default_factory=dict)
    _markers: dict = field(default_factory=dict)  # view_index -> markers of the accepted frames
    costs: list = field(default_factory=list)
    pose_costs: list = field(default_factory=list)
    cpu: list = field(default_factory=list)  # CPU seconds of this thread per check (robust on a loaded machine)
    pose_cpu: list = field(default_factory=list)
    _mask_cache: dict = field(default_factory=dict)

    def __call__(self, path, shot, *, exposure_s: float, gain: float, bracket_index: int = 0,
                 exposures=None) -> ShotVerdict:
        """Measure and judge the frame at ``path`` of plan shot ``shot``; accept it into the references
        unless it is bad.

        ``bracket_index`` and ``exposures`` (the bracket, ``(exposure_s, gain)`` per index; None: a single
        exposure) say which criteria this exposure is judged for (module docstring, :func:`structure_frame`).
        """
        t0, c0 = time.perf_counter(), time.thread_time()
        img, peak = preview(path, with_peak=True)
        plate, sample = self._masks(shot, img.shape)
        m = shot_metrics(img, exposure_s=exposure_s, gain=gain, light_dir=shot["light_dir"], plate=plate,
                         sample=sample, saturation_level=self.saturation_level, peak=peak)
        if m["plate_px"] < self.min_plate_px:
            m["lamp"] = m["sharp"] = float("nan")
        elif not m.get("plate_clip", 0.0) <= self.max_plate_clip:
            m["lamp"] = float("nan")  # a clipped plate's median is no lamp level
        elif int(bracket_index) != 0 and not JUDGE_LONGER_EXPOSURES:
            m["lamp"] = float("nan")
        m["bracket_index"] = int(bracket_index)
        if JUDGE_LONGER_EXPOSURES:
            m["structure"] = structure_frame(m.get("plate_p99", float("nan")), int(bracket_index), exposures,
                                             saturation_level=self.saturation_level)
        else:
            m["structure"] = int(bracket_index) == 0
        if not m["structure"]:
            m["sharp"] = float("nan")  # judged on the bracket's structure frame only
        pose = None
        if self.pose_check is not None and shot.get("view_dir") is not None and m["structure"]:
            t1, c1 = time.perf_counter(), time.thread_time()
            pose = self.pose_check(path, shot["view_dir"])
            m["pose_cost_s"] = time.perf_counter() - t1
            self.pose_cpu.append(time.thread_time() - c1)
            m["pose"] = pose.status
            m["markers"] = int(pose.markers)
        v = self.judge(m, shot.get("view_index"))
        v.cost_s = time.perf_counter() - t0
        self.cpu.append(time.thread_time() - c0)
        v.pose = pose
        self.costs.append(v.cost_s)
        if "pose_cost_s" in m:
            self.pose_costs.append(m["pose_cost_s"])
        if v.status != "bad":
            self.accept(m, shot.get("view_index"))
        return v

    def _masks(self, shot, shape):
        pos = shot.get("positions")
        key = (tuple(sorted(pos.items())) if isinstance(pos, dict) else None, shape)
        if key not in self._mask_cache:
            if self.forward is not None and self.camera is not None and pos is not None:
                masks = region_masks(self.forward(pos), self.camera, shape=shape)
            else:
                h, w = shape
                dh, dw = int(round(h * (1 - self.roi_frac) / 2)), int(round(w * (1 - self.roi_frac) / 2))
                sample = np.zeros(shape, bool)
                sample[dh:h - dh or None, dw:w - dw or None] = True
                masks = (~sample, sample)
            if len(self._mask_cache) > 256:
                self._mask_cache.clear()
            self._mask_cache[key] = masks
        return self._mask_cache[key]

    def judge(self, m: dict, view) -> ShotVerdict:
        """The verdict on metrics ``m`` of a frame at view index ``view`` (references unchanged)."""
        reasons, known = [], True
        # references per exposure of the bracket: a level per unit exposure or a sharpness measured on a
        # longer exposure is not that of a shorter one (partly clipped plate, noise floor), so each exposure
        # is compared with the accepted frames of the same exposure
        b = int(m.get("bracket_index", 0))
        view = (view, b)
        mine = self._lamp.get(view, [])
        pool = mine if len(mine) >= 2 else [x for k, xs in self._lamp.items() if k[1] == b for x in xs]
        if (pool is mine or len(pool) >= self.min_reference) and math.isfinite(m["lamp"]):
            ref = float(np.median(pool))
            m["lamp_ref"] = ref
            ratio = m["lamp"] / ref if ref > 0 else float("inf")
            if not 1.0 / self.lamp_tolerance <= ratio <= self.lamp_tolerance:
                reasons.append("lamp")
        else:
            known = False
        sharp = self._sharp.get(view, [])
        if not m.get("structure", True):
            pass  # another exposure of the bracket is judged for sharpness, markers and pose
        elif sharp and math.isfinite(m["sharp"]):
            ref = float(np.median(sharp))
            m["sharp_ref"] = ref
            if m["sharp"] < self.min_sharpness_ratio * ref:
                reasons.append("sharp")
        else:
            known = False
        if m.get("pose") == "failed":
            reasons.append("pose")
        seen = self._markers.get(view)
        if "markers" in m and seen is not None and len(seen) >= 2 and min(seen) == max(seen):
            m["markers_ref"] = seen[0]  # only where every accepted frame of the view showed as many
            if m["markers"] <= seen[0] - self.marker_drop:
                reasons.append("markers")
        status = "bad" if reasons else ("ok" if known else "unknown")
        return ShotVerdict(status, reasons, m)

    def accept(self, m: dict, view) -> None:
        """Add a good frame's metrics to the references of ``view`` (at the frame's ``bracket_index``)."""
        view = (view, int(m.get("bracket_index", 0)))
        if math.isfinite(m.get("lamp", float("nan"))):
            self._lamp.setdefault(view, []).append(float(m["lamp"]))
        if math.isfinite(m.get("sharp", float("nan"))):
            self._sharp.setdefault(view, []).append(float(m["sharp"]))
        if "markers" in m:
            self._markers.setdefault(view, []).append(int(m["markers"]))

    def seed(self, records) -> int:
        """Rebuild the references from a run's journaled ``shot`` records (``resume``): every record
        whose ``check`` was not ``bad``. Returns how many records were used."""
        n = 0
        for r in records:
            c = r.get("check") if r.get("type", "shot") == "shot" else None
            if isinstance(c, dict) and c.get("status") in ("ok", "unknown") and isinstance(c.get("metrics"), dict):
                keys = (("lamp", "sharp", "markers") if c["metrics"].get("structure", True) else ("lamp",)) + (
                    "bracket_index",)
                self.accept({k: v for k, v in c["metrics"].items() if k in keys
                             and isinstance(v, (int, float))}, r.get("view_index"))
                n += 1
        return n

    def summary(self) -> dict:
        """Cost of the checks so far per frame: ``checked``; wall seconds ``median_cost_s``, ``max_cost_s``
        (the whole check), ``median_pose_cost_s`` (its pose-check part); the checking thread's CPU seconds
        ``median_cpu_s`` and ``median_pose_cpu_s`` (what a loaded machine does not inflate)."""
        c = np.asarray(self.costs, float)
        med = (lambda a: round(float(np.median(np.asarray(a, float))), 6) if len(a) else None)
        return {"checked": int(c.size), "median_cost_s": med(self.costs),
                "max_cost_s": round(float(c.max()), 6) if c.size else None,
                "median_pose_cost_s": med(self.pose_costs), "median_cpu_s": med(self.cpu),
                "median_pose_cpu_s": med(self.pose_cpu)}
