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
the white reference (diffuse, reflectance :data:`WHITE_REFLECTANCE`, filling the opening),
the colour chart (24 ColorChecker patches) and the chessboard for Zhang camera calibration.

This layout is one preset, :data:`DEFAULT_HOLDER`. A lab's own holder is configuration: the
``holder`` section of the rig config (:mod:`btfrig.holderconfig`), recorded in each run's
start record (:meth:`HolderLayout.to_record`), so postprocessing registers against the
holder the run was measured with; ``btfrig holder print`` (:mod:`btfrig.holderprint`) draws
it at scale to be printed and built.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

__all__ = [
    "HolderLayout",
    "DEFAULT_HOLDER",
    "WHITE_REFLECTANCE",
    "ARUCO_DICT",
    "marker_image",
    "chart_patch_centres",
    "chessboard_corners",
    "ARUCO_DICTIONARIES",
    "marker_bits",
    "ring_centres",
    "Rim",
    "rim_hidden",
]

#: The preset's ArUco dictionary (OpenCV's predefined name).
ARUCO_DICT = "DICT_4X4_50"
#: OpenCV's predefined ArUco dictionaries: name -> (bits per side, number of markers).
#: Kept as data so a config is validated without importing OpenCV; tests/test_holder.py
#: checks every entry against ``cv2.aruco``.
ARUCO_DICTIONARIES: dict[str, tuple[int, int]] = {
    **{f"DICT_{n}X{n}_{k}": (n, k) for n in (4, 5, 6, 7) for k in (50, 100, 250, 1000)},
    "DICT_ARUCO_ORIGINAL": (5, 1024),
    "DICT_APRILTAG_16h5": (4, 30),
    "DICT_APRILTAG_25h9": (5, 35),
    "DICT_APRILTAG_36h10": (6, 2320),
    "DICT_APRILTAG_36h11": (6, 587),
    "DICT_ARUCO_MIP_36h12": (6, 250),
}
#: Reflectance of the white reference target (spectrally flat, diffuse), like a
#: calibrated Spectralon-type tile.
WHITE_REFLECTANCE = 0.95


def ring_centres(r: float) -> np.ndarray:
    """Eight marker centres (8, 2) on a square ring of half-side ``r`` (metres or mm, as given).

    Corners and side midpoints, clockwise from the top-left: ids 0-7 as drawn in the module docstring.
    """
    return np.array([(-r, r), (0, r), (r, r), (r, 0), (r, -r), (0, -r), (-r, -r), (-r, 0)], dtype=np.float64)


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
        Marker centres (x, y); marker ``i`` has ArUco id ``i``. Default: the preset's 8
        markers on a square ring 70 mm from the centre (:func:`ring_centres`).
    plate_reflectance : float
        Diffuse reflectance of the grey plate.
    chart_pitch, chart_patch : float
        Colour chart: 6 x 4 patches of side ``chart_patch`` on a ``chart_pitch`` grid.
    board_squares, board_square : int, float
        Chessboard: ``board_squares`` x ``board_squares`` squares of side ``board_square``.
    aruco_dict : str
        The markers' OpenCV dictionary (a key of :data:`ARUCO_DICTIONARIES`).
    name : str
        A name for the holder, printed on it and recorded with each run.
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
    aruco_dict: str = ARUCO_DICT
    name: str = "btfrig-180"

    def __post_init__(self):
        c = ring_centres(0.070) if self.marker_centres is None else self.marker_centres
        c = np.array(c, dtype=np.float64).reshape(-1, 2)
        c.setflags(write=False)  # a frozen layout: nobody moves a marker of a shared preset
        object.__setattr__(self, "marker_centres", c)
        if self.aruco_dict not in ARUCO_DICTIONARIES:
            raise ValueError(f"unknown ArUco dictionary {self.aruco_dict!r}")

    def __eq__(self, other) -> bool:
        return isinstance(other, HolderLayout) and self.to_record() == other.to_record()

    def __hash__(self) -> int:
        return hash(json.dumps(self.to_record(), sort_keys=True))

    @property
    def n_markers(self) -> int:
        return len(self.marker_centres)

    @property
    def marker_modules(self) -> int:
        """Modules per marker side: the dictionary's bits plus the one-module black border each side."""
        return ARUCO_DICTIONARIES[self.aruco_dict][0] + 2

    def to_record(self) -> dict:
        """The layout as plain JSON data in millimetres, shaped like the ``holder`` config section.

        This is what a run's start record keeps (``holder``); :meth:`from_record` reads it back.
        """
        def mm(v) -> float:  # metres to mm, without float noise (0.085 m is 85.0, not 85.00000000000001)
            return round(float(v) * 1e3, 6)

        return {
            "name": self.name,
            "plate": {"size_mm": mm(self.plate_size), "opening_mm": mm(self.opening_size),
                      "reflectance": float(self.plate_reflectance)},
            "markers": {"dictionary": self.aruco_dict, "size_mm": mm(self.marker_size),
                        "margin_mm": mm(self.marker_margin),
                        "centres_mm": [[mm(x), mm(y)] for x, y in self.marker_centres]},
            "chart": {"pitch_mm": mm(self.chart_pitch), "patch_mm": mm(self.chart_patch)},
            "chessboard": {"squares": int(self.board_squares), "square_mm": mm(self.board_square)},
        }

    @classmethod
    def from_record(cls, rec: dict) -> "HolderLayout":
        """The layout of a :meth:`to_record` dict (or a validated ``holder`` config section).

        Raises
        ------
        KeyError, TypeError, ValueError
            For a malformed record (callers turn them into their one-line errors).
        """
        p, m, c, b = rec["plate"], rec["markers"], rec["chart"], rec["chessboard"]
        centres = m.get("centres_mm")
        if centres is None:
            centres = ring_centres(float(m["ring_mm"]) / 1e3) * 1e3
        return cls(plate_size=p["size_mm"] / 1e3, opening_size=p["opening_mm"] / 1e3,
                   plate_reflectance=float(p["reflectance"]),
                   marker_size=m["size_mm"] / 1e3, marker_margin=m["margin_mm"] / 1e3,
                   marker_centres=np.asarray(centres, np.float64) / 1e3, aruco_dict=str(m["dictionary"]),
                   chart_pitch=c["pitch_mm"] / 1e3, chart_patch=c["patch_mm"] / 1e3,
                   board_squares=int(b["squares"]), board_square=b["square_mm"] / 1e3,
                   name=str(rec.get("name", "holder")))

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


#: The preset holder (the layout drawn in the module docstring); what a config without a
#: ``holder`` section, and a run recorded before runs kept their holder, is measured with.
DEFAULT_HOLDER = HolderLayout()


def _dictionary(layout: HolderLayout):
    import cv2

    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, layout.aruco_dict))


def marker_bits(marker_id: int, layout: HolderLayout = DEFAULT_HOLDER) -> np.ndarray:
    """The marker's modules, bool (M, M) with ``M = layout.marker_modules``, True = white, row 0 at +y.

    The black border is included (row and column 0 and M-1 are False). Straight from OpenCV's
    dictionary, one pixel per module.
    """
    import cv2

    m = layout.marker_modules
    return cv2.aruco.generateImageMarker(_dictionary(layout), int(marker_id), m, borderBits=1) > 127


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
    m = cv2.aruco.generateImageMarker(_dictionary(layout), int(marker_id), inner, borderBits=1)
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


class Rim(NamedTuple):
    """The holder's rim: a square wall standing on the plate plane around the plate, metres.

    ``height`` above the plate plane, the inner face at ``+-half_size`` (sample frame), ``thickness``
    from the inner to the outer face. The rig config's ``rig.holder`` section states it
    (``rim_height_mm``, ``rim_half_size_mm``, ``rim_thickness_mm``; read by
    :func:`btfrig.rig.kinematics.holder_rim`): the kinematics plans with it, the simulator draws it and
    the marker fit leaves out what it hides.
    """

    height: float
    half_size: float
    thickness: float = 0.005


def rim_hidden(px, py, eye, rim: Rim) -> np.ndarray:
    """Whether the rim stands between the plane points ``(px, py, 0)`` (sample frame, m) and ``eye``.

    ``rim`` is a :class:`Rim`, as :func:`btfrig.rig.kinematics.hidden_fraction` plans with it; ``eye`` (3,)
    is the camera's centre or the lamp's in the sample frame. The segment from a point to the eye climbs
    the rim's height over a horizontal run ``height * rho / eye_z`` (``rho`` its horizontal length); the
    rim is in the way when that run passes over the wall's band (between the inner and the outer square):
    a plate point the wall hides (or shadows), or, for a point beyond the plate, a ray that meets the
    wall's inner, top or outer face before the plane (the pixel sees the rim, not the plate). NaN: False.
    """
    px, py = np.asarray(px), np.asarray(py)
    ex, ey, ez = (float(v) for v in np.asarray(eye, np.float64).ravel()[:3])
    s, o, h = float(rim.half_size), float(rim.half_size) + float(rim.thickness), float(rim.height)
    with np.errstate(invalid="ignore", divide="ignore"):
        if ez <= 0:
            return np.isfinite(px) & np.isfinite(py)  # an eye below the plate plane: nothing is seen
        f = h / ez  # the run's end: P + f (E - P) horizontally
        qx, qy = px + f * (ex - px), py + f * (ey - py)
        in_inner = (np.abs(px) < s) & (np.abs(py) < s) & (np.abs(qx) < s) & (np.abs(qy) < s)
        # Liang-Barsky: does the segment P-Q meet the outer square [-o, o]^2?
        lo, hi = np.zeros_like(px), np.ones_like(px)
        for p, q in ((px, qx), (py, qy)):
            d = q - p
            t1, t2 = (-o - p) / d, (o - p) / d  # +-inf where d == 0
            lo = np.fmax(lo, np.where(d == 0, np.where(np.abs(p) <= o, -np.inf, np.inf), np.fmin(t1, t2)))
            hi = np.fmin(hi, np.where(d == 0, np.where(np.abs(p) <= o, np.inf, -np.inf), np.fmax(t1, t2)))
        return (lo <= hi) & ~in_inner & np.isfinite(px) & np.isfinite(py)
