"""The sample holder: plate, registration markers, and the calibration targets it carries.

Pure geometry shared by the simulator (which renders it) and postprocessing (which
detects it); no hardware here. All positions are in the sample-local frame
(:mod:`btfrig.frames`), metres, on the reference plane ``z = 0``.

Layout (frontal view, +y up)::

    +-----------------------------+  plate 180 x 180 mm, matte grey
    | [0]        [1]         [2]  |  8 ArUco markers (DICT_4X4_50, ids 0-7),
    |     +-----------------+     |  24 mm black squares on 32 mm white quiet
    |     |                 |     |  zones, centred 70 mm from the plate centre
    | [7] |  sample opening | [3] |  at the corners and side midpoints.
    |     |  100 x 100 mm   |     |
    |     +-----------------+     |
    | [6]        [5]         [4]  |
    +-----------------------------+

Why this layout: at a 75 deg view the markers are foreshortened by cos(75) = 0.26;
24 mm markers then still span about 40 px at the default 512 px camera, enough for
ArUco's 4x4 bit grid plus its border (6 modules) with SUBPIX refinement. Eight
markers give 32 corners around the opening, so the plane-to-image homography is
well conditioned even when the holder hides one or two at grazing views.

Calibration targets sit in the opening in place of the sample, flush with the plate:
the white reference (diffuse, reflectance :data:`WHITE_REFLECTANCE`), the colour chart
(24 ColorChecker patches) and the chessboard for Zhang camera calibration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "HolderLayout",
    "DEFAULT_HOLDER",
    "WHITE_REFLECTANCE",
    "ARUCO_DICT",
    "marker_image",
    "chart_patch_centres",
    "chessboard_corners",
]

ARUCO_DICT = "DICT_4X4_50"
#: Reflectance of the white reference target (spectrally flat, diffuse), like a
#: calibrated Spectralon-type tile.
WHITE_REFLECTANCE = 0.95


@dataclass(frozen=True)
class HolderLayout:
    """Holder geometry, metres, sample-local frame.

    Attributes
    ----------
    plate_size : float
        Side of the square plate.
    opening_size : float
        Side of the square sample opening (the measured region) centred on the origin.
    marker_size : float
        Side of each black ArUco square (its outer border included).
    marker_margin : float
        Width of the white quiet zone around each marker.
    marker_centres : ndarray (N, 2)
        Marker centres (x, y); marker ``i`` has ArUco id ``i``.
    plate_reflectance : float
        Diffuse reflectance of the grey plate.
    chart_pitch, chart_patch : float
        Colour chart: 6 x 4 patches of side ``chart_patch`` on a ``chart_pitch`` grid.
    board_squares, board_square : int, float
        Chessboard: ``board_squares`` x ``board_squares`` squares of side ``board_square``.
    """

    plate_size: float = 0.180
    opening_size: float = 0.100
    marker_size: float = 0.024
    marker_margin: float = 0.004
    marker_centres: np.ndarray = None  # type: ignore[assignment]
    plate_reflectance: float = 0.35
    chart_pitch: float = 0.016
    chart_patch: float = 0.013
    board_squares: int = 9
    board_square: float = 0.010

    def __post_init__(self):
        if self.marker_centres is None:
            r = 0.070
            c = np.array(
                [(-r, r), (0, r), (r, r), (r, 0), (r, -r), (0, -r), (-r, -r), (-r, 0)], dtype=np.float64
            )
            object.__setattr__(self, "marker_centres", c)

    @property
    def n_markers(self) -> int:
        return len(self.marker_centres)

    def marker_corners(self) -> np.ndarray:
        """Corners of every marker, shape (N, 4, 3), in OpenCV's ArUco corner order.

        OpenCV orders a marker's corners top-left, top-right, bottom-right,
        bottom-left as the marker image is drawn; the marker image's top row is
        at +y in the sample frame (the frontal view shows it upright).
        """
        h = self.marker_size / 2
        offs = np.array([(-h, h), (h, h), (h, -h), (-h, -h)])
        xy = self.marker_centres[:, None, :] + offs[None]
        return np.concatenate([xy, np.zeros(xy.shape[:2] + (1,))], axis=-1)

    def opening_corners(self) -> np.ndarray:
        """Corners of the sample opening (4, 3): top-left, top-right, bottom-right, bottom-left."""
        h = self.opening_size / 2
        return np.array([(-h, h, 0), (h, h, 0), (h, -h, 0), (-h, -h, 0)], dtype=np.float64)

    def texel_centres(self, resolution: int) -> np.ndarray:
        """Sample-local (x, y) of the texel centres of a normtexture, shape (R, R, 2).

        Row 0 is the top edge of the opening (+y), column 0 its left edge (-x);
        texel ``(i, j)`` covers ``x in [-s/2 + j s/R, -s/2 + (j+1) s/R]``.
        """
        s = self.opening_size
        t = (np.arange(resolution) + 0.5) / resolution * s - s / 2
        x, y = np.meshgrid(t, -t)
        return np.stack([x, y], axis=-1)


DEFAULT_HOLDER = HolderLayout()


def marker_image(marker_id: int, pixels: int = 240, *, quiet_zone: float | None = None,
                 layout: HolderLayout = DEFAULT_HOLDER) -> np.ndarray:
    """The marker as drawn on the plate: a uint8 image (0 black, 255 white), row 0 at +y.

    With ``quiet_zone`` (default: the layout's margin) the image includes the white
    margin, so it spans ``marker_size + 2 * margin``.
    """
    import cv2

    margin = layout.marker_margin if quiet_zone is None else quiet_zone
    total = layout.marker_size + 2 * margin
    inner = int(round(pixels * layout.marker_size / total))
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, ARUCO_DICT))
    m = cv2.aruco.generateImageMarker(d, int(marker_id), inner, borderBits=1)
    out = np.full((pixels, pixels), 255, np.uint8)
    o = (pixels - inner) // 2
    out[o:o + inner, o:o + inner] = m
    return out


def chart_patch_centres(layout: HolderLayout = DEFAULT_HOLDER) -> np.ndarray:
    """Centres (24, 2) of the colour chart's patches in ColorChecker order (row-major, 6 x 4).

    Patch 0 (dark skin) is top-left in the frontal view, patch 23 (black) bottom-right.
    """
    i = np.arange(24)
    col, row = i % 6, i // 6
    return np.stack([(col - 2.5) * layout.chart_pitch, (1.5 - row) * layout.chart_pitch], axis=-1)


def chessboard_corners(layout: HolderLayout = DEFAULT_HOLDER) -> np.ndarray:
    """Inner corners of the chessboard, shape ((n-1)^2, 3), row-major from the top-left.

    The top-left square (at -x, +y) is black. These are the object points for
    ``cv2.findChessboardCorners`` with pattern size ``(n-1, n-1)``.
    """
    n, s = layout.board_squares, layout.board_square
    t = (np.arange(1, n) - n / 2) * s
    x, y = np.meshgrid(t, -t)
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=-1)
