"""Sample materials: heightfield mesostructure + Mitsuba BSDFs, parameters from YAML.

A material file (``configs/materials/NAME.yaml``) names a heightfield ``kind`` with its
parameters (millimetres) and one BSDF per surface label (Mitsuba plugin dicts; colours
as linear sRGB ``{type: rgb, value: [r, g, b]}``, which spectral variants upsample).

Heightfields cover the sample opening (``HolderLayout.opening_size``); heights are
metres, ``<= 0``: the top of the relief is the reference plane ``z = 0`` and the relief
lies below it. Each vertex carries an integer label choosing its triangle's BSDF
(e.g. warp vs weft thread of a weave).

Kinds
-----
``flat``      a plane (the Lambertian test material).
``corduroy``  parallel rounded ridges (wales) along y: strong view-dependent occlusion.
``woven``     plain weave of two thread families (labels 0 warp, 1 weft): fine
              self-shadowing, anisotropic highlights.
``plaster``   rough plaster with seeded round holes: deep shadows, interreflection.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from btfrig.errors import ConfigError, MissingInputError
from btfrig.holder import DEFAULT_HOLDER, HolderLayout
from btfrig.resources import data_dir

log = logging.getLogger(__name__)

__all__ = ["Material", "load_material", "heightfield", "MATERIALS_DIR", "KINDS"]

MATERIALS_DIR = data_dir() / "materials"  # shipped with the package (btfrig.resources)
KINDS = ("flat", "corduroy", "woven", "plaster")


@dataclass(frozen=True)
class Material:
    """A sample material: heightfield kind + parameters (mm) + BSDF per label."""

    name: str
    kind: str
    params: dict = field(default_factory=dict)
    bsdfs: list = field(default_factory=list)
    source: str = "<dict>"


def load_material(name_or_path) -> Material:
    """Load ``configs/materials/NAME.yaml`` (or a YAML path); errors name the file and field."""
    p = Path(name_or_path)
    if not p.suffix:
        p = MATERIALS_DIR / f"{name_or_path}.yaml"
    if not p.is_file():
        known = sorted(q.stem for q in MATERIALS_DIR.glob("*.yaml"))
        raise MissingInputError(f"{p}: no such material file (known materials: {known})")
    data = yaml.safe_load(p.read_text()) or {}
    return material_from_dict(data, source=str(p))


def material_from_dict(data: dict, *, source: str = "<dict>") -> Material:
    """Validate a material mapping (``name``, ``kind``, ``params``, ``bsdfs``)."""
    for key in data:
        if key not in ("name", "kind", "params", "bsdfs", "doc"):
            raise ConfigError(f"{source}: {key}: unknown key")
    kind = data.get("kind")
    if kind not in KINDS:
        raise ConfigError(f"{source}: kind: must be one of {list(KINDS)}, not {kind!r}")
    bsdfs = data.get("bsdfs")
    n_labels = 2 if kind == "woven" else 1
    if not isinstance(bsdfs, list) or len(bsdfs) != n_labels or not all(isinstance(b, dict) for b in bsdfs):
        raise ConfigError(f"{source}: bsdfs: kind {kind!r} needs a list of {n_labels} Mitsuba BSDF mappings")
    params = dict(data.get("params") or {})
    defaults = _DEFAULTS[kind]
    for key in params:
        if key not in defaults:
            raise ConfigError(f"{source}: params.{key}: unknown parameter for kind {kind!r} "
                             f"(known: {sorted(defaults)})")
    merged = {**defaults, **params}
    for key, v in merged.items():
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0 <= v < float("inf"):
            raise ConfigError(f"{source}: params.{key}: expected a finite non-negative number, got {v!r}")
        if key in _POSITIVE and v <= 0:  # a zero period or size divides by zero: a NaN surface
            raise ConfigError(f"{source}: params.{key}: must be > 0, got {v!r}")
    return Material(name=str(data.get("name", Path(source).stem)), kind=kind, params=merged,
                    bsdfs=bsdfs, source=source)


#: Parameters that are periods or sizes the relief divides by: zero is refused.
_POSITIVE = {"period_mm", "pitch_mm", "thread_mm", "hole_radius_mm"}

_DEFAULTS = {
    "flat": {},
    "corduroy": {"period_mm": 4.0, "depth_mm": 1.5, "groove_mm": 0.6},
    "woven": {"pitch_mm": 2.5, "thread_mm": 1.1, "lift_mm": 0.35, "seed": 0},
    "plaster": {"roughness_mm": 0.15, "hole_fraction": 0.12, "hole_radius_mm": 2.5,
                "hole_depth_mm": 4.0, "seed": 1},
}


def heightfield(material: Material, *, texels_per_mm: float, half_size: float | None = None,
                layout: HolderLayout = DEFAULT_HOLDER) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sample the material's heightfield on a vertex grid centred on the origin.

    The grid is aligned to multiples of ``1 / texels_per_mm`` and the relief is a fixed
    function of the sample-local position, so a larger ``half_size`` (the ground truth's
    padded patch) contains exactly the same surface as the opening.

    Parameters
    ----------
    half_size : float, optional
        Half side of the patch, metres (default: half the holder's opening).

    Returns
    -------
    x, y : ndarray (n,) float64
        Vertex coordinates along x (left to right) and y (top to bottom, +y first), metres.
    z : ndarray (n, n) float64
        Heights, metres, ``<= 0`` with the reliefs's top at 0 (z[i, j] at (x[j], y[i])).
    label : ndarray (n, n) int
        BSDF index per vertex.
    """
    half = layout.opening_size / 2 if half_size is None else float(half_size)
    if material.kind == "flat":
        x = np.array([-half, half])
    else:
        k = int(np.ceil(half * 1e3 * texels_per_mm - 1e-9))
        x = np.arange(-k, k + 1) / (texels_per_mm * 1e3)
        x = np.clip(x, -half, half)
    y = x[::-1].copy()
    X, Y = np.meshgrid(x * 1e3, y * 1e3)  # millimetres
    p = material.params
    label = np.zeros(X.shape, int)
    if material.kind == "flat":
        z = np.zeros_like(X)
        top = 0.0
    elif material.kind == "corduroy":
        z, top = _corduroy(X, p), 0.0
    elif material.kind == "woven":
        (z, label), top = _woven(X, Y, p), p["thread_mm"] / 2 + p["lift_mm"]
    else:
        z = _plaster(X, Y, p)
        top = 3.0 * p["roughness_mm"]
    # Shift by a position-independent top, so every patch size gives the same surface.
    z = np.minimum(z - top, 0.0) * 1e-3
    return x, y, z, label


def _corduroy(X, p):
    per, depth, groove = p["period_mm"], p["depth_mm"], p["groove_mm"]
    t = np.mod(X, per) - per / 2  # -per/2 .. per/2 across one wale
    half = max(per / 2 - groove / 2, 1e-6)
    r = np.clip(np.abs(t) / half, 0, 1)
    return depth * (np.sqrt(1 - r ** 2) - 1)  # rounded wale, flat groove bottom at -depth


def _woven(X, Y, p):
    pitch, thread, lift = p["pitch_mm"], p["thread_mm"], p["lift_mm"]
    r = thread / 2

    def family(across, along, sign):
        i = np.floor(across / pitch)
        d = across - (i + 0.5) * pitch  # distance from the thread axis
        prof = r * np.sqrt(np.clip(1 - (d / r) ** 2, 0, 1)) - r * (np.abs(d) > r)
        # Over/under: the thread rises over every other crossing thread; the two families
        # are in antiphase so one is on top at each crossing.
        return prof + sign * lift * np.sin(np.pi * (along / pitch + i))

    warp = family(X, Y, 1.0)  # threads running along y
    weft = family(Y, X, -1.0)  # threads running along x
    label = (weft > warp).astype(int)
    return np.maximum(warp, weft), label


def _plaster(X, Y, p):
    rng = np.random.default_rng(int(p["seed"]))
    # Rough base: a sum of random low-frequency waves (deterministic per seed), clipped at 3 sigma.
    z = np.zeros_like(X)
    for _ in range(24):
        k = rng.uniform(0.3, 2.5)
        a = rng.uniform(0, 2 * np.pi)
        z += np.cos(k * (X * np.cos(a) + Y * np.sin(a)) + rng.uniform(0, 2 * np.pi))
    z *= p["roughness_mm"] / np.sqrt(24 / 2)
    r0, depth = p["hole_radius_mm"], p["hole_depth_mm"]
    # Holes drawn over a fixed 200 mm domain, so any patch inside it sees the same holes.
    n_holes = int(round(p["hole_fraction"] * 200.0 ** 2 / (np.pi * r0 ** 2)))
    centres = rng.uniform(-100.0, 100.0, (n_holes, 2))
    radii = r0 * rng.uniform(0.5, 1.5, n_holes)
    for (cx, cy), rad in zip(centres, radii):
        if cx + rad < X.min() or cx - rad > X.max() or cy + rad < Y.min() or cy - rad > Y.max():
            continue
        d2 = ((X - cx) ** 2 + (Y - cy) ** 2) / rad ** 2
        bowl = -depth * np.sqrt(np.clip(1 - d2 ** 4, 0, 1))  # steep walls, round bottom
        z = np.where(d2 < 1, np.minimum(z, bowl), z)
    return z
