"""What a shot processor returns, and the interface ``btfrig.pipeline`` drives (postprocess owns it).

A processor turns the raw frames of one planned shot into a normtexture::

    prepare(run_dir) -> calib                       # once per run (white, dark, chart, geometry)
    grid(run_dir, calib) -> dict(resolution=(H, W), pixels_per_mm=float, colour_space=str)
    process_shot(run_dir, shot, calib) -> ShotResult

``shot`` is the plan entry (``shot``, ``role``, ``view_index``, ``light_index``, ...) plus ``frames``: its
verified ``shot`` records (one per exposure, each with an absolute ``path``). The real one is
:class:`btfrig.postprocess.pipeline.ShotProcessor`; ``btfrig.pipeline.shotwork`` runs any of them on Dask.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

__all__ = ["ShotResult", "ShotProcessorProtocol"]


@dataclass
class ShotResult:
    """One processed shot. ``texture`` (H, W, 3) float32 reflectance factor, ``valid`` (H, W) bool,
    actual sample-local ``view_dir``/``light_dir`` (3,), ``ok`` False for a flagged shot,
    ``info`` JSON-able per-shot diagnostics (e.g. registration residual), ``noise`` (H, W, 3) float32 the
    per-texel sigma in the texture's units (:mod:`btfrig.postprocess.noise`) or None."""

    texture: np.ndarray
    valid: np.ndarray
    view_dir: np.ndarray
    light_dir: np.ndarray
    ok: bool = True
    info: dict | None = None
    noise: np.ndarray | None = None


class ShotProcessorProtocol(Protocol):
    """The processor interface (see the module docstring)."""

    name: str

    def prepare(self, run_dir) -> Any: ...

    def grid(self, run_dir, calib) -> dict: ...

    def process_shot(self, run_dir, shot: dict, calib) -> ShotResult: ...
