"""Capture-time pose check: the view direction measured from the holder's markers in one raw frame.

An open-loop axis (the rail's stepper) that loses steps reports the commanded position while the
camera is somewhere else; no device notices. The holder's markers do: :func:`check_pose` decodes
one frame (:func:`btfrig.postprocess.raw.decode_raw`), finds the markers
(:func:`btfrig.postprocess.markers.detect_markers`), fits the holder pose with the camera model
(:func:`btfrig.postprocess.registration.estimate_registration`) and compares the measured view
direction with the commanded one. It is the same detection and pose code that postprocessing
uses, so a shot that passes here registers there too.

Verdicts: ``ok`` (error within the tolerance), ``failed`` (beyond it), ``unknown`` (too few
markers, e.g. at grazing views or in a dark frame; markers too small to locate their corners
without bias; a measured direction less certain than the tolerance; a poor fit; no decodable
image). An unknown frame is never a failure: the check only raises an alarm on evidence.

Precision. A planar target seen frontally constrains the view direction worst (tilting the
plate moves its corners to second order). The direction's standard uncertainty is propagated
from an assumed corner noise of :data:`CORNER_SIGMA_PX` through the pose fit's Jacobian; a frame
whose uncertainty exceeds the tolerance gives no verdict. Markers below :data:`MIN_MARKER_PX`
(square root of the marker's image area) give none either: at 128 x 96 px (``sim-rig-fast.yaml``,
markers about 10 px) ArUco's corners are biased enough that a correctly posed frame measures 9 deg
off, while at 256 x 192 px (20 px markers) the error stays below 0.3 deg.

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

__all__ = ["PoseCheck", "check_pose", "pose_checker", "view_dir_uncertainty_deg", "DEFAULT_TOLERANCE_DEG",
           "DEFAULT_MIN_MARKERS", "MIN_MARKER_PX", "CORNER_SIGMA_PX"]

#: Largest accepted angle between the measured and the commanded view direction, degrees. The
#: sim rig's positioning error and the registration error together stay below 0.8 deg (512 x 384
#: camera, markers >= 4); a lost-step stall moves the camera by many degrees.
DEFAULT_TOLERANCE_DEG = 2.0
#: Fewer markers give no verdict: with 2 markers the view direction is off by up to 1.8 deg on a
#: correctly posed 256 x 192 frame, with 4 or more by 0.1 deg.
DEFAULT_MIN_MARKERS = 4
#: Smallest marker (square root of its image area, px, the median over the markers found) that gives a verdict.
MIN_MARKER_PX = 12.0
#: Corner noise assumed for the direction's uncertainty, px (the refined corners' error on sim frames
#: is 0.05-0.3 px; a quarter pixel overestimates the direction error of correctly posed 256 x 192 frames 3-fold).
CORNER_SIGMA_PX = 0.25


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
    uncertainty_deg : float or None
        Standard uncertainty of the measured direction (see the module docstring).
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
    uncertainty_deg: float | None = None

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
                "uncertainty_deg": None if self.uncertainty_deg is None else round(float(self.uncertainty_deg), 4),
                **({"reason": self.reason} if self.reason else {})}


def check_pose(frame, camera, expected_view_dir, *, layout: HolderLayout = DEFAULT_HOLDER,
               tolerance_deg: float = DEFAULT_TOLERANCE_DEG, min_markers: int = DEFAULT_MIN_MARKERS,
               max_residual_px: float = 1.5, min_marker_px: float = MIN_MARKER_PX) -> PoseCheck:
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
    min_marker_px : float
        Markers smaller than this (median square root of image area) give ``unknown``.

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
    size = float(np.median([np.sqrt(_quad_area(c)) for c in corners.values()]))
    if size < min_marker_px:
        return unknown(f"markers {size:.1f} px (need {min_marker_px:g})", n)
    try:
        reg = estimate_registration(corners, layout=layout, camera=camera, min_markers=min_markers)
    except RegistrationError as exc:
        return unknown(f"registration: {exc}", n)
    if not np.isfinite(reg.residual_px) or reg.residual_px > max_residual_px:
        return unknown(f"marker residual {reg.residual_px:.2f} px > {max_residual_px}", n)
    measured = reg.view_dir
    sigma = view_dir_uncertainty_deg(reg, corners, camera, layout=layout)
    if not sigma <= tolerance_deg:
        return unknown(f"view direction uncertain by {sigma:.2f} deg (> {tolerance_deg:g})", n)
    err = float(np.rad2deg(angle_between(measured, expected)))
    return PoseCheck("ok" if err <= tolerance_deg else "failed", exp_t, tuple(float(x) for x in measured), err, n,
                     float(tolerance_deg), uncertainty_deg=sigma)


def _quad_area(c) -> float:
    x, y = np.asarray(c, float).T
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _view_dir(rvec, tvec) -> np.ndarray:
    import cv2

    R, _ = cv2.Rodrigues(np.asarray(rvec, float).reshape(3, 1))
    c = -R.T @ np.asarray(tvec, float).reshape(3)
    return c / np.linalg.norm(c)


def view_dir_uncertainty_deg(reg, corners, camera, *, layout: HolderLayout = DEFAULT_HOLDER,
                             sigma_px: float = CORNER_SIGMA_PX) -> float:
    """Standard uncertainty (deg) of ``reg``'s view direction for corner noise ``sigma_px``.

    The pose covariance ``sigma^2 (J^T J)^-1`` (``J``: the corners' projection Jacobian in
    rotation and translation) mapped through the view direction's Jacobian (finite differences);
    the root of its trace.
    """
    import cv2

    mc = layout.marker_corners()
    obj = np.concatenate([mc[i] for i in sorted(corners)], axis=0)
    rvec, _ = cv2.Rodrigues(reg.R)
    tvec = np.asarray(reg.t, float).reshape(3, 1)
    _, jac = cv2.projectPoints(obj, rvec, tvec, np.asarray(camera.K, float), np.asarray(camera.dist, float))
    J = jac[:, :6]
    try:
        cov = sigma_px ** 2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return float("inf")
    p0 = np.concatenate([rvec.ravel(), tvec.ravel()])
    v0 = _view_dir(p0[:3], p0[3:])
    D = np.empty((3, 6))
    for k in range(6):
        h = 1e-6 * max(1.0, abs(p0[k]))
        p = p0.copy()
        p[k] += h
        D[:, k] = (_view_dir(p[:3], p[3:]) - v0) / h
    var = float(np.trace(D @ cov @ D.T))
    return float(np.rad2deg(np.sqrt(var))) if var >= 0 and np.isfinite(var) else float("inf")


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
