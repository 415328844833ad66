"""Camera calibration (Zhang) from chessboard shots: intrinsics, distortion, RMS reprojection error.

The chessboard (``HolderLayout.board_squares`` squares of ``board_square`` metres) sits
in the holder's opening; role ``geocal`` shots show it at varied poses. The result is
saved as JSON with the run's outputs and reused on the next run.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from btfrig.errors import ConfigError, FileFormatError
from btfrig.holder import DEFAULT_HOLDER, HolderLayout, chessboard_corners

log = logging.getLogger(__name__)

__all__ = ["CameraModel", "find_chessboard", "calibrate_camera", "save_camera", "load_camera"]


@dataclass
class CameraModel:
    """Pinhole intrinsics ``K`` (3, 3), OpenCV distortion (k1, k2, p1, p2, k3), image size (w, h).

    ``rms_px`` is the RMS reprojection error of the calibration (NaN when the model came
    from the config rather than a calibration); ``n_views`` the number of boards used.
    """

    K: np.ndarray
    dist: np.ndarray
    image_size: tuple
    rms_px: float = float("nan")
    n_views: int = 0
    source: str = "calibration"

    def to_json(self) -> dict:
        d = asdict(self)
        d["K"] = np.asarray(self.K).tolist()
        d["dist"] = np.asarray(self.dist).ravel().tolist()
        d["image_size"] = list(self.image_size)
        return d

    @classmethod
    def from_json(cls, d: dict) -> "CameraModel":
        return cls(np.asarray(d["K"], float), np.asarray(d["dist"], float), tuple(d["image_size"]),
                   float(d.get("rms_px", float("nan"))), int(d.get("n_views", 0)), d.get("source", "calibration"))


def find_chessboard(gray, *, layout: HolderLayout = DEFAULT_HOLDER):
    """Inner chessboard corners (N, 2) float32 with sub-pixel refinement, or None if not found.

    ``gray`` is linear intensity (H, W), any scale; it is scaled to 8 bits for detection
    and refined on float32.
    """
    import cv2

    from btfrig.postprocess.markers import to_detection_image

    img8, f = to_detection_image(gray)
    n = layout.board_squares - 1
    ok, c = cv2.findChessboardCorners(img8, (n, n), cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    c = cv2.cornerSubPix(f, c.astype(np.float32), (5, 5), (-1, -1),
                         (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 60, 1e-4))
    c = c.reshape(-1, 2)
    # OpenCV may return the grid starting at any corner; order it like chessboard_corners()
    # (row-major from the top-left, i.e. from -x,+y) using the board's chirality in the image.
    return _orient(c, n)


def _orient(c, n):
    grid = c.reshape(n, n, 2)
    cands = []
    for k in range(4):
        g = np.rot90(grid, k)
        cands.append(g)
        cands.append(g.transpose(1, 0, 2))
    obj = chessboard_corners()[:, :2].reshape(n, n, 2)
    best, best_err = None, np.inf
    import cv2

    for g in cands:
        H, _ = cv2.findHomography(obj.reshape(-1, 2), g.reshape(-1, 2), 0)
        if H is None:
            continue
        # the board is seen from the front (+z): the plane->image map keeps orientation
        # with image y down and sample y up, so det(H[:2,:2]) < 0; and the top-left square
        # is black, which picks among the remaining symmetric orderings (checked by the caller)
        if np.linalg.det(H[:2, :2]) >= 0:
            continue
        p = cv2.perspectiveTransform(obj.reshape(-1, 1, 2), H).reshape(-1, 2)
        # prefer the ordering whose first corner is nearest the image's top-left-most extreme
        err = np.sum((p - g.reshape(-1, 2)) ** 2) + 0.0
        score = err + 1e-3 * (g[0, 0, 0] + g[0, 0, 1])
        if score < best_err:
            best, best_err = g, score
    return None if best is None else best.reshape(-1, 2).astype(np.float32)


def calibrate_camera(images, *, layout: HolderLayout = DEFAULT_HOLDER, image_size=None,
                     distortion: str = "k1", principal_point: str = "centre") -> CameraModel:
    """Zhang calibration from linear images (or precomputed (N, 2) corner arrays) of the chessboard.

    ``distortion`` picks the distortion terms fitted: ``"k1"`` (default), ``"k1k2"``,
    ``"full"`` (k1, k2, p1, p2; k3 stays 0) or ``"none"``. The board fills only the centre
    of a narrow-angle rig camera, where higher terms are unobservable (a free k2 runs off
    to large values that fit the board and nothing else), so the default is k1 only.
    For the same reason ``principal_point="centre"`` (default) holds the principal point at
    the image centre with square pixels (fx = fy): with a board covering a third of a
    17-degree view the principal point trades off against the board poses (measured on the
    simulated rig: cx scattered by 70 px and k1 from -0.67 to +0.21 across runs differing
    only in render noise). ``"free"`` fits cx, cy, fx and fy.

    Raises ValueError when fewer than 3 boards are found.
    """
    import cv2

    obj = chessboard_corners(layout).astype(np.float32)
    img_pts, size = [], image_size
    for im in images:
        if isinstance(im, np.ndarray) and im.ndim == 2 and im.shape[1] == 2:
            c = im.astype(np.float32)
        else:
            size = size or (im.shape[1], im.shape[0])
            c = find_chessboard(im if im.ndim == 2 else np.asarray(im).mean(-1), layout=layout)
        if c is not None:
            img_pts.append(c.reshape(-1, 1, 2))
    if len(img_pts) < 3:
        raise ValueError(f"camera calibration: only {len(img_pts)} chessboards found (need 3)")
    flags = {"none": cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST,
             "k1": cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST,
             "k1k2": cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST, "full": cv2.CALIB_FIX_K3}[distortion]
    objs = [obj.reshape(-1, 1, 3)] * len(img_pts)
    K0 = None
    if principal_point == "centre":
        K0 = cv2.initCameraMatrix2D(objs, img_pts, tuple(size))
        f0 = float(np.sqrt(K0[0, 0] * K0[1, 1]))
        K0 = np.array([[f0, 0, (size[0] - 1) / 2], [0, f0, (size[1] - 1) / 2], [0, 0, 1.0]])
        flags |= cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_PRINCIPAL_POINT | cv2.CALIB_FIX_ASPECT_RATIO
    elif principal_point != "free":
        raise ConfigError(f"camera calibration: principal_point must be 'centre' or 'free', not {principal_point!r}")
    rms, K, dist, _, _ = cv2.calibrateCamera(objs, img_pts, tuple(size), K0, None, flags=flags)
    log.info("camera calibration: %d boards, RMS reprojection %.3f px", len(img_pts), rms)
    return CameraModel(K, dist.ravel(), tuple(size), float(rms), len(img_pts))


def save_camera(path, cam: CameraModel) -> None:
    from btfrig.fileio import atomic_write

    with atomic_write(Path(path), "w") as f:
        json.dump(cam.to_json(), f, indent=1)


def load_camera(path) -> CameraModel:
    try:
        return CameraModel.from_json(json.loads(Path(path).read_text()))
    except (KeyError, ValueError, TypeError) as exc:
        raise FileFormatError(f"{path}: not a camera calibration ({exc})") from None
