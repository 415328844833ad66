"""The normtexture stack on disk: a chunked zarr v3 group (see docs/architecture.md).

Written shot by shot (one chunk per shot, so Dask workers can write concurrently
without locks) by postprocessing and by the simulator's ground truth; read slot by
slot by the codecs without loading the whole stack.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr

__all__ = ["FORMAT", "create_stack", "open_stack", "NormtextureStack", "finalize_stack"]

FORMAT = "btfrig-normtextures"
VERSION = 1
COLOUR_SPACES = ("linear sRGB (D65)", "CIE XYZ")


@dataclass
class NormtextureStack:
    """A handle on a normtexture stack. Arrays are zarr arrays (lazy); index them to read.

    Attributes
    ----------
    path : Path
    normtex : zarr.Array  (V, L, H, W, 3) float16 or float32, reflectance factor
    valid : zarr.Array    (V, L, H, W) bool
    shot_ok : zarr.Array  (V, L) bool
    view_dir, light_dir : zarr.Array (V, L, 3) float64, actual sample-local directions
    nominal_view_dir : ndarray (V, 3); nominal_light_dir : ndarray (L, 3)
    attrs : dict
    """

    path: Path
    group: zarr.Group

    def __getattr__(self, name):
        if name in ("normtex", "valid", "shot_ok", "view_dir", "light_dir"):
            return self.group[name]
        if name in ("nominal_view_dir", "nominal_light_dir"):
            return np.asarray(self.group[name][...])
        raise AttributeError(name)

    @property
    def attrs(self) -> dict:
        return dict(self.group.attrs)

    @property
    def shape(self) -> tuple:
        return tuple(self.group["normtex"].shape)

    def view_slot(self, v: int) -> np.ndarray:
        """All light images of view slot ``v`` as float32 (L, H, W, 3)."""
        return np.asarray(self.group["normtex"][v], dtype=np.float32)

    def write_shot(self, v: int, l: int, texture, valid=None, *, view_dir=None, light_dir=None,
                   ok: bool = True) -> None:
        """Write one shot's normtexture (H, W, 3), its validity mask and its actual directions."""
        texture = np.asarray(texture)
        if not np.all(np.isfinite(texture)):
            raise ValueError(f"{self.path}: shot (view {v}, light {l}) has NaN/Inf texels")
        self.group["normtex"][v, l] = texture.astype(self.group["normtex"].dtype)
        self.group["valid"][v, l] = np.ones(texture.shape[:2], bool) if valid is None else valid
        if view_dir is not None:
            self.group["view_dir"][v, l] = view_dir
        if light_dir is not None:
            self.group["light_dir"][v, l] = light_dir
        self.group["shot_ok"][v, l] = ok


def create_stack(path, *, nominal_view_dir, nominal_light_dir, resolution: int | tuple,
                 dtype="float32", colour_space: str = "linear sRGB (D65)", pixels_per_mm: float,
                 provenance: dict | None = None, overwrite: bool = False) -> NormtextureStack:
    """Create an empty stack. Directions are sample-local unit vectors (V, 3) and (L, 3).

    ``resolution`` is the texture side in texels (or ``(H, W)``). Shots start as not
    ok and directions start as the nominal ones, so an unwritten shot is never mistaken
    for a measured one.
    """
    path = Path(path)
    if colour_space not in COLOUR_SPACES:
        raise ValueError(f"{path}: colour_space must be one of {COLOUR_SPACES}, not {colour_space!r}")
    dtype = np.dtype(dtype)
    if dtype not in (np.float16, np.float32):
        raise ValueError(f"{path}: dtype must be float16 or float32, not {dtype}")
    vd = np.asarray(nominal_view_dir, np.float64).reshape(-1, 3)
    ld = np.asarray(nominal_light_dir, np.float64).reshape(-1, 3)
    h, w = (resolution, resolution) if np.isscalar(resolution) else tuple(resolution)
    V, L = len(vd), len(ld)
    if path.exists():
        if not overwrite:
            raise FileExistsError(f"{path}: exists (refusing to overwrite a stack)")
        shutil.rmtree(path)
    g = zarr.open_group(str(path), mode="w")
    g.create_array("normtex", shape=(V, L, h, w, 3), chunks=(1, 1, h, w, 3), dtype=dtype, fill_value=0)
    g.create_array("valid", shape=(V, L, h, w), chunks=(1, 1, h, w), dtype=bool, fill_value=False)
    g.create_array("shot_ok", shape=(V, L), chunks=(V, L), dtype=bool, fill_value=False)
    g.create_array("view_dir", shape=(V, L, 3), chunks=(1, L, 3), dtype=np.float64)
    g.create_array("light_dir", shape=(V, L, 3), chunks=(1, L, 3), dtype=np.float64)
    g["view_dir"][...] = np.broadcast_to(vd[:, None, :], (V, L, 3))
    g["light_dir"][...] = np.broadcast_to(ld[None, :, :], (V, L, 3))
    g.create_array("nominal_view_dir", data=vd)
    g.create_array("nominal_light_dir", data=ld)
    g.attrs.update({
        "format": FORMAT, "version": VERSION, "colour_space": colour_space,
        "units": "reflectance factor", "pixels_per_mm": float(pixels_per_mm),
        "size_mm": [w / pixels_per_mm, h / pixels_per_mm],
        "provenance": json.loads(json.dumps(provenance or {})),
        "complete": False,
    })
    return NormtextureStack(path, g)


def finalize_stack(stack: NormtextureStack, **extra_attrs) -> None:
    """Mark a stack complete (readers may require it) and store summary attributes."""
    stack.group.attrs.update({**json.loads(json.dumps(extra_attrs)), "complete": True})


def open_stack(path, *, mode: str = "r", require_complete: bool = False) -> NormtextureStack:
    """Open a stack, checking its format tag, array shapes and dtypes; errors name the path."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such normtexture stack")
    try:
        g = zarr.open_group(str(path), mode=mode)
    except Exception as exc:  # zarr raises several types for a damaged group
        raise ValueError(f"{path}: not a zarr group ({exc})") from None
    if g.attrs.get("format") != FORMAT:
        raise ValueError(f"{path}: not a btfrig normtexture stack (format={g.attrs.get('format')!r})")
    for name in ("normtex", "valid", "shot_ok", "view_dir", "light_dir", "nominal_view_dir", "nominal_light_dir"):
        if name not in g:
            raise ValueError(f"{path}: missing array {name!r}")
    V, L, h, w, c = g["normtex"].shape
    expect = {"valid": (V, L, h, w), "shot_ok": (V, L), "view_dir": (V, L, 3), "light_dir": (V, L, 3),
              "nominal_view_dir": (V, 3), "nominal_light_dir": (L, 3)}
    for name, shp in expect.items():
        if tuple(g[name].shape) != shp:
            raise ValueError(f"{path}: {name} has shape {tuple(g[name].shape)}, expected {shp}")
    if c != 3:
        raise ValueError(f"{path}: normtex has {c} channels, expected 3")
    if require_complete and not g.attrs.get("complete", False):
        raise ValueError(f"{path}: stack is incomplete (writing was interrupted)")
    return NormtextureStack(path, g)
