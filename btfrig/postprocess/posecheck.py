"""Capture-time pose check: the view direction measured from the holder's markers in one raw frame.

An open-loop axis (the rail's stepper) that loses steps reports the commanded position while the
camera is somewhere else; no device notices. The holder's markers do: :func:`check_pose` decodes
one frame (:func:`btfrig.postprocess.raw.decode_raw`), finds the markers
(:func:`btfrig.postprocess.markers.detect_markers`), fits the holder pose with the camera model
(:func:`btfrig.postprocess.registration.estimate_registration`) and compares the measured view
direction with the commanded one. It is the same detection and pose code that postprocessing
uses, so a shot that passes here registers there too.

Verdicts: ``ok`` (error within the tolerance), ``failed`` (beyond it), ``unknown`` (too few
markers, e.g. at grazing views or in a dark frame, a poor fit, or no decodable image). An unknown
frame is never a failure: the check only raises an alarm on evidence.

The acquisition engine takes the check as an injected callable (:func:`pose_checker` builds one
from a config); the engine itself never imports this module.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from btfrig.frames import angle_between
from btfrig.holder import DEFAULT_HOLDER, HolderLayout
from btfrig.postprocess.markers import detect_markers
from btfrig.postprocess.raw import RawDecodeError, decode_raw
from btfrig.postprocess.registration import RegistrationError, estimate_registration

log = logging.getLogger(__name__)

__all__ = ["PoseCheck", "check_pose", "pose_checker", "DEFAULT_TOLERANCE_DEG", "DEFAULT_MIN_MARKERS"]

#: Largest accepted angle between the measured and the commanded view direction, degrees. The
#: sim rig's positioning error and the registration error together stay below 0.8 deg (512 x 384
#: camera, markers >= 4); a lost-step stall moves the camera by many degrees.
DEFAULT_TOLERANCE_DEG = 2.0
#: Fewer markers give no verdict: with 2 markers the view direction is off by up to 1.8 deg on a
#: correctly posed 256 x 192 frame, with 4 or more by 0.1 deg.
DEFAULT_MIN_MARKERS = 4


@dataclass(frozen=True)
class PoseCheck:
    """The verdict on one frame.

    Attributes
    ----------
    status : {"ok", "failed", "unknown"}
    expected_view_dir : tuple of float
        The commanded view direction, sample-local unit vector.
    measured_view_dir : tuple of float or None
        From the markers (None when unknown).
    error_deg : float or None
        Angle between the two, degrees.
    markers : int
        Holder markers found.
    tolerance_deg : float
    reason : str
        Why the verdict is ``unknown`` (empty otherwise).
    """

    status: str
    expected_view_dir: tuple
    measured_view_dir: tuple | None
    error_deg: float | None
    markers: int
    tolerance_deg: float
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def failed(self) -> bool:
        return self.status == "failed"

    def as_dict(self) -> dict:
        """JSON-ready fields (directions rounded to 1e-6, the error to 1e-4 deg)."""
        r6 = (lambda v: None if v is None else [round(float(x), 6) for x in v])
        return {"status": self.status, "commanded_view_dir": r6(self.expected_view_dir),
                "measured_view_dir": r6(self.measured_view_dir),
                "error_deg": None if self.error_deg is None else round(float(self.error_deg), 4),
                "markers": self.markers, "tolerance_deg": self.tolerance_deg,
                **({"reason": self.reason} if self.reason else {})}


def check_pose(frame, camera, expected_view_dir, *, layout: HolderLayout = DEFAULT_HOLDER,
               tolerance_deg: float = DEFAULT_TOLERANCE_DEG, min_markers: int = DEFAULT_MIN_MARKERS,
               max_residual_px: float = 1.5) -> PoseCheck:
    """Compare the view direction measured in ``frame`` with ``expected_view_dir``.

    Parameters
    ----------
    frame : path-like or ndarray (H, W, 3) / (H, W)
        A raw frame (DNG; decoded with bilinear demosaicing) or linear intensity.
    camera : object with ``K`` (3, 3) and ``dist``
        Intrinsics and distortion (:class:`btfrig.postprocess.camcal.CameraModel`, or the
        simulator's :class:`btfrig.sim.cameramodel.CameraModel`).
    expected_view_dir : array_like (3,)
        Commanded direction from the sample centre to the camera, sample-local.
    layout : HolderLayout
    tolerance_deg : float
        A larger angle is a failure.
    min_markers : int
        Fewer markers found: ``unknown``.
    max_residual_px : float
        A pose fit whose RMS corner residual exceeds this gives ``unknown`` (a poor fit is no
        evidence either way).

    Returns
    -------
    PoseCheck
    """
    expected = np.asarray(expected_view_dir, np.float64).reshape(3)
    exp_t = tuple(float(x) for x in expected / np.linalg.norm(expected))

    def unknown(reason, n=0):
        return PoseCheck("unknown", exp_t, None, None, n, float(tolerance_deg), reason)

    if isinstance(frame, (str, Path)):
        try:
            rgb = decode_raw(frame).rgb
        except (RawDecodeError, ValueError) as exc:
            return unknown(f"decode: {exc}")
    else:
        rgb = np.asarray(frame)
    corners = detect_markers(rgb, layout=layout)
    n = len(corners)
    if n < min_markers:
        return unknown(f"{n} markers found (need {min_markers})", n)
    try:
        reg = estimate_registration(corners, layout=layout, camera=camera, min_markers=min_markers)
    except RegistrationError as exc:
        return unknown(f"registration: {exc}", n)
    if not np.isfinite(reg.residual_px) or reg.residual_px > max_residual_px:
        return unknown(f"marker residual {reg.residual_px:.2f} px > {max_residual_px}", n)
    measured = reg.view_dir
    err = float(np.rad2deg(angle_between(measured, expected)))
    return PoseCheck("ok" if err <= tolerance_deg else "failed", exp_t, tuple(float(x) for x in measured), err, n,
                     float(tolerance_deg))


def pose_checker(config_data: dict, *, tolerance_deg: float = DEFAULT_TOLERANCE_DEG,
                 min_markers: int = DEFAULT_MIN_MARKERS, layout: HolderLayout = DEFAULT_HOLDER):
    """The engine's ``shot_check``: ``check(path, view_dir) -> PoseCheck``, or None without intrinsics.

    Parameters
    ----------
    config_data : dict
        A config as plain data; its ``camera.intrinsics`` / ``camera.distortion`` are the camera
        model (as postprocessing uses them when the run has no chessboard calibration).
    tolerance_deg, min_markers, layout
        See :func:`check_pose`.
    """
    from btfrig.postprocess.calibrate import camera_from_config

    camera = camera_from_config(config_data)
    if camera is None:
        log.warning("pose check off: the config's camera section has no intrinsics")
        return None

    def check(path, view_dir) -> PoseCheck:
        return check_pose(path, camera, view_dir, layout=layout, tolerance_deg=tolerance_deg,
                          min_markers=min_markers)

    return check
