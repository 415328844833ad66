"""Solve every (view, light) pair of a measurement before anything moves.

:class:`PoseSolver` is acquisition's one pose-solving path: the rig's solver
(:meth:`btfrig.rig.kinematics.RigModel.solve`) with an unreachable pair answered ``None`` and its
reason kept; the plan (:func:`btfrig.acquisition.plan.prepare_plan`, ``chain_poses``) and
:func:`solve_all` all go through it.

:func:`solve_all` runs the rig's pose solver over all pairs (or a given shot order), chaining
each solution to the previous one so that branch choices stay continuous and moves short,
and collects every unreachable pair with its reason instead of stopping at the first.

Examples
--------
>>> from btfrig.config import load_config
>>> from btfrig.rig.kinematics import RigModel
>>> from btfrig.sampling import get_sampling
>>> rig = RigModel.from_config(load_config("configs/sim-rig.yaml"))
>>> s = get_sampling("h1")
>>> poses, unreachable = solve_all(rig, s.dirs[:3], s.dirs[:3])
>>> len(poses), len(unreachable)
(9, 0)
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from btfrig.frames import angles_from_dir
from btfrig.rig.kinematics import Pose, Unreachable

__all__ = ["PoseSolver", "UnreachablePair", "solve_all", "format_unreachable", "PosesUnreachable"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class UnreachablePair:
    """A (view, light) pair the rig cannot take, with the solver's reason."""

    view_index: int
    light_index: int
    view_dir: tuple
    light_dir: tuple
    reason: str

    def __str__(self) -> str:
        tv, pv = (math.degrees(x) for x in angles_from_dir(self.view_dir))
        tl, pl = (math.degrees(x) for x in angles_from_dir(self.light_dir))
        return (f"view {self.view_index} (theta {tv:.1f}, phi {pv:.1f}) x light {self.light_index} "
                f"(theta {tl:.1f}, phi {pl:.1f}): {self.reason}")


class PosesUnreachable(Exception):
    """Raised by callers that refuse to start with unreachable pairs; the message lists them."""

    def __init__(self, unreachable):
        self.unreachable = list(unreachable)
        first = self.unreachable[0] if self.unreachable else "none"
        super().__init__(f"{len(self.unreachable)} unreachable (view, light) pair(s); first: {first}")


def _pair_key(view_dir, light_dir) -> tuple:
    return tuple(np.round(np.asarray(view_dir, np.float64), 9)), tuple(np.round(np.asarray(light_dir, np.float64), 9))


class PoseSolver:
    """Solve (view, light) pairs on ``rig``; ``None`` for an unreachable pair, whose reason is kept.

    Parameters
    ----------
    rig : btfrig.rig.kinematics.RigModel

    Examples
    --------
    >>> from btfrig.config import load_config
    >>> from btfrig.rig.kinematics import RigModel
    >>> solver = PoseSolver(RigModel.from_config(load_config("configs/sim-rig.yaml")))
    >>> solver([0, 0, 1], [0, 0, -1]) is None, solver.reason([0, 0, 1], [0, 0, -1])[:9]
    (True, 'light_dir')
    """

    def __init__(self, rig):
        self.rig = rig
        self._reasons: dict[tuple, str] = {}

    def __call__(self, view_dir, light_dir, *, previous=None) -> Pose | None:
        """The pose realizing the pair (chained to ``previous``: a Pose or axis positions), or None."""
        try:
            return self.rig.solve(view_dir, light_dir, previous=previous)
        except Unreachable as exc:
            self._reasons[_pair_key(view_dir, light_dir)] = exc.reason
            return None

    def reason(self, view_dir, light_dir) -> str:
        """Why the pair was unreachable when last solved (``"unreachable"`` when not recorded)."""
        return self._reasons.get(_pair_key(view_dir, light_dir), "unreachable")


def _dirs(a, what) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or len(a) == 0:
        raise ValueError(f"solve_all: {what} must have shape (n, 3), got {a.shape}")
    return a


def solve_all(rig, view_dirs, light_dirs, *, pairs=None, previous=None):
    """Solve all pairs; report every unreachable one.

    Parameters
    ----------
    rig : btfrig.rig.kinematics.RigModel
    view_dirs, light_dirs : array_like (V, 3), (L, 3)
        Sample-local directions (e.g. ``Sampling.dirs``).
    pairs : iterable of (view_index, light_index), optional
        The shot order to solve in (each solution is chained to the one before). Default:
        view-major, ``(0, 0), (0, 1), ...``.
    previous : Pose or dict, optional
        The rig's pose before the first shot (default: home).

    Returns
    -------
    poses : dict[(int, int), Pose]
        In solve order; unreachable pairs are absent.
    unreachable : list[UnreachablePair]
    """
    v, l = _dirs(view_dirs, "view_dirs"), _dirs(light_dirs, "light_dirs")
    if pairs is None:
        pairs = ((i, j) for i in range(len(v)) for j in range(len(l)))
    poses: dict[tuple[int, int], Pose] = {}
    unreachable: list[UnreachablePair] = []
    last = previous
    solve = PoseSolver(rig)
    for i, j in pairs:
        if not (0 <= i < len(v) and 0 <= j < len(l)):
            raise IndexError(f"solve_all: pair ({i}, {j}) out of range ({len(v)} views, {len(l)} lights)")
        pose = solve(v[i], l[j], previous=last)
        if pose is None:
            unreachable.append(UnreachablePair(i, j, tuple(v[i]), tuple(l[j]), solve.reason(v[i], l[j])))
            continue
        poses[(i, j)] = pose
        last = pose
    if unreachable:
        log.warning("%d of %d pairs unreachable; first: %s", len(unreachable),
                    len(unreachable) + len(poses), unreachable[0])
    return poses, unreachable


def format_unreachable(unreachable, *, limit: int | None = None) -> str:
    """One line per unreachable pair (the first ``limit``), plus a count of the rest."""
    items = list(unreachable)
    shown = items if limit is None else items[:limit]
    lines = [f"{len(items)} unreachable pair(s):"] + [f"  {u}" for u in shown]
    if len(shown) < len(items):
        lines.append(f"  ... and {len(items) - len(shown)} more")
    return "\n".join(lines)
