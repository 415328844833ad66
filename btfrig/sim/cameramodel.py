"""The simulated camera's optics: pinhole intrinsics + Brown-Conrady distortion (OpenCV model).

Mitsuba has no Brown-Conrady lens, so the renderer draws an *undistorted* image with
square pixels and a margin, and :meth:`CameraModel.distort_image` resamples it onto the
distorted sensor grid with ``cv2.remap``. The remap is the exact inverse: for every
output pixel centre ``(u, v)`` the undistorted normalised point ``(x, y)`` with
``distort(x, y) == (u, v)`` is found by Newton iteration to 1e-12 (not OpenCV's
5-step ``undistortPoints``), then looked up in the render at ``f_r * x + cx_r``.
Without distortion and with ``fx == fy`` the lookup positions are integers and the
remap is an exact copy.

Pixel convention: OpenCV (pixel (0, 0)'s centre at (0, 0)); a Mitsuba film pixel ``i``
spans ``[i, i + 1]``, so a Mitsuba film coordinate is the OpenCV one plus 0.5.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from btfrig.sim.schema import CAMERA_DEFAULTS

__all__ = ["CameraModel", "camera_model_from_config"]


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics (pixels, OpenCV convention) and distortion ``[k1, k2, p1, p2, k3]``."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple = (0.0, 0.0, 0.0, 0.0, 0.0)
    margin_px: int = 2

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def distort_normalized(self, x, y):
        """Brown-Conrady: undistorted normalised (x, y) -> distorted normalised coordinates."""
        k1, k2, p1, p2, k3 = (list(self.dist) + [0.0] * 5)[:5]
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return xd, yd

    def undistort_normalized(self, xd, yd, *, iters: int = 50, tol: float = 1e-12):
        """Invert :meth:`distort_normalized` by Newton iteration (numerical Jacobian)."""
        x, y = np.array(xd, np.float64), np.array(yd, np.float64)
        if not any(self.dist):
            return x, y
        h = 1e-7
        for _ in range(iters):
            fx_, fy_ = self.distort_normalized(x, y)
            ex, ey = fx_ - xd, fy_ - yd
            if max(np.abs(ex).max(), np.abs(ey).max()) < tol:
                break
            ax, ay = self.distort_normalized(x + h, y)
            bx, by = self.distort_normalized(x, y + h)
            j11, j21 = (ax - fx_) / h, (ay - fy_) / h
            j12, j22 = (bx - fx_) / h, (by - fy_) / h
            det = j11 * j22 - j12 * j21
            x = x - (j22 * ex - j12 * ey) / det
            y = y - (-j21 * ex + j11 * ey) / det
        return x, y

    def project(self, points_cam) -> np.ndarray:
        """Pixel coordinates (N, 2), OpenCV convention, of camera-frame points (N, 3)."""
        p = np.asarray(points_cam, np.float64).reshape(-1, 3)
        xd, yd = self.distort_normalized(p[:, 0] / p[:, 2], p[:, 1] / p[:, 2])
        return np.stack([self.fx * xd + self.cx, self.fy * yd + self.cy], axis=1)

    @cached_property
    def _render_layout(self):
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        x, y = self.undistort_normalized((u - self.cx) / self.fx, (v - self.cy) / self.fy)
        f = self.fx
        m = self.margin_px
        # Render-pixel coordinates before the offset (identity when undistorted, fx == fy).
        ur, vr = f * x + self.cx, f * y + self.cy * self.fx / self.fy
        off_x = int(np.ceil(max(0.0, -ur.min()))) + m
        off_y = int(np.ceil(max(0.0, -vr.min()))) + m
        w = off_x + int(np.ceil(max(self.width - 1.0, ur.max()))) + 1 + m
        h = off_y + int(np.ceil(max(self.height - 1.0, vr.max()))) + 1 + m
        maps = ((ur + off_x).astype(np.float32), (vr + off_y).astype(np.float32))
        return {"w": w, "h": h, "f": f, "cx": self.cx + off_x, "cy": self.cy * self.fx / self.fy + off_y,
                "maps": maps}

    def render_size(self, supersample: int = 1) -> tuple[int, int]:
        """(width, height) of the undistorted render with margin, at ``supersample`` x."""
        L = self._render_layout
        return L["w"] * supersample, L["h"] * supersample

    def render_intrinsics(self, supersample: int = 1) -> tuple[float, float, float]:
        """(f, cx, cy) of the undistorted render, OpenCV pixel convention, at ``supersample`` x."""
        L = self._render_layout
        s = supersample
        return L["f"] * s, (L["cx"] + 0.5) * s - 0.5, (L["cy"] + 0.5) * s - 0.5

    def distort_image(self, render: np.ndarray, *, supersample: int = 1) -> np.ndarray:
        """Resample an undistorted render (from :meth:`render_size`) onto the sensor grid.

        ``supersample`` > 1 first averages ``s x s`` blocks (pixel-area integration).
        Returns float32 (height, width, C).
        """
        import cv2

        img = np.asarray(render, np.float32)
        if supersample > 1:
            s = supersample
            h, w = img.shape[0] // s, img.shape[1] // s
            img = img[:h * s, :w * s].reshape(h, s, w, s, -1).mean(axis=(1, 3))
        L = self._render_layout
        if img.shape[:2] != (L["h"], L["w"]):
            raise ValueError(f"distort_image: render is {img.shape[:2]}, expected {(L['h'], L['w'])}")
        mx, my = L["maps"]
        img = np.ascontiguousarray(img)
        if img.ndim == 3 and img.shape[-1] <= 4:  # one remap for all channels (bit-identical, faster)
            out = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            return out.reshape(out.shape[:2] + (img.shape[-1],))
        chans = [cv2.remap(np.ascontiguousarray(img[..., c]), mx, my, cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE) for c in range(img.shape[-1])]
        return np.stack(chans, axis=-1)


def camera_model_from_config(config=None, *, margin_px: int = 2) -> CameraModel:
    """The camera model from the config's ``camera`` section, else :data:`CAMERA_DEFAULTS`.

    Reads ``width``, ``height``, ``camera.intrinsics`` (``fx, fy, cx, cy``) and
    ``camera.distortion`` (``k1, k2, p1, p2, k3``) as written by :mod:`btfrig.rig.schema`.
    """
    cam = {}
    if config is not None:
        data = getattr(config, "data", config)
        cam = dict(data.get("camera") or {})
        for sub in ("intrinsics", "distortion"):
            if isinstance(cam.get(sub), dict):
                cam = {**cam, **cam[sub]}
    d = {**CAMERA_DEFAULTS, **{k: v for k, v in cam.items() if k in CAMERA_DEFAULTS and v is not None}}
    if "resolution" in cam and isinstance(cam["resolution"], (list, tuple)):
        d["width"], d["height"] = int(cam["resolution"][0]), int(cam["resolution"][1])
    if not cam.get("dist") and any(k in cam for k in ("k1", "k2", "p1", "p2", "k3")):
        d["dist"] = [float(cam.get(k, 0.0) or 0.0) for k in ("k1", "k2", "p1", "p2", "k3")]
    for k in ("cx", "cy"):
        if cam.get(k) is None and k not in cam:
            d[k] = (d["width" if k == "cx" else "height"] - 1) / 2.0
    return CameraModel(int(d["width"]), int(d["height"]), float(d["fx"]), float(d["fy"]), float(d["cx"]),
                       float(d["cy"]), tuple(float(v) for v in d["dist"]), int(margin_px))
