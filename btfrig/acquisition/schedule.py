"""Order shots to minimize rig time, and predict how long a run takes.

Time model (per shot, seconds)::

    step(prev -> shot) = max(move(prev, shot) + settle, transfer)     # download overlaps the move
                         + sum(exposures) + (n_brackets - 1) * transfer

``move`` is the motion model: all axes move concurrently, each on a trapezoidal velocity
profile, so the slowest axis decides; ``settle`` is added only when something moves. The
last frame's download is added once at the end. The scheduler therefore minimizes an
open-path travelling-salesman tour under the *effective edge cost*
``c(a, b) = max(move(a, b) + settle, transfer)``: nearest neighbour, then 2-opt and Or-opt
moves over each shot's ``neighbours`` nearest shots until no move improves or the time
budget is spent.

The lower bound is the unavoidable per-shot time (exposures plus in-place downloads) plus
the weight of a minimum spanning tree under ``c`` (every open path through all shots is a
spanning tree, so it weighs at least as much as the MST).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["AxisModel", "Schedule", "schedule_order", "lexicographic_order", "predict_time",
           "lower_bound"]


@dataclass(frozen=True)
class AxisModel:
    """Motion model of the rig's axes (trapezoidal profiles, axes concurrent), as :mod:`btfrig.rig.motion`.

    An axis that moves takes ``trapezoid(d) + fixed + settle``; one that stays takes 0; the
    slowest axis decides. Selector axes (dome) have ``fixed`` = switch time and no travel.

    Attributes
    ----------
    names : tuple of str
        Axis names, the keys of a shot's ``positions``.
    max_speed, accel : ndarray (k,) float64
        Per axis, axis units per second and per second squared (> 0, finite).
    settle, fixed : ndarray (k,) float64
        Per axis, seconds added to every move of that axis.
    """

    names: tuple
    max_speed: np.ndarray
    accel: np.ndarray
    settle: np.ndarray
    fixed: np.ndarray

    @classmethod
    def from_rig(cls, rig) -> "AxisModel":
        """From a :class:`btfrig.rig.kinematics.RigModel`."""
        names = tuple(rig.axes)
        ax = [rig.axes[n] for n in names]
        sel = np.array([a.kind == "selector" for a in ax])
        v = np.array([1e12 if s else a.max_speed for a, s in zip(ax, sel)], dtype=np.float64)
        acc = np.array([1e12 if s else a.accel for a, s in zip(ax, sel)], dtype=np.float64)
        return cls(names, v, acc, np.array([a.settle for a in ax], dtype=np.float64),
                   np.array([a.switch_time if s else 0.0 for a, s in zip(ax, sel)], dtype=np.float64))

    def positions_array(self, shots: list[dict], start=None) -> np.ndarray:
        """(n, k) float64 of the shots' positions; a shot without positions repeats the previous one."""
        out = np.zeros((len(shots), len(self.names)))
        prev = np.zeros(len(self.names)) if start is None else np.asarray(start, dtype=np.float64)
        for i, s in enumerate(shots):
            if s.get("positions") is not None:
                try:
                    prev = np.array([s["positions"][n] for n in self.names], dtype=np.float64)
                except KeyError as exc:
                    raise ValueError(f"shot {i}: positions lack axis {exc.args[0]!r}") from None
            out[i] = prev
        return out

    def move_time(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Move time incl. settle, seconds, between positions ``a`` (..., k) and ``b`` (..., k) (broadcast)."""
        d = np.abs(np.asarray(b, dtype=np.float64) - np.asarray(a, dtype=np.float64))
        v, acc = self.max_speed, self.accel
        d_full = v * v / acc  # distance needed to reach full speed and stop again
        # accelerate/decelerate over min(d, d_full), cruise over the rest:
        # 2 sqrt(d / a) when d <= d_full, d / v + v / a otherwise
        t = 2.0 * np.sqrt(np.minimum(d, d_full) / acc) + np.maximum(d - d_full, 0.0) / v
        t = np.where(d > 0, t + self.fixed + self.settle, 0.0)
        return t.max(axis=-1)


@dataclass
class Schedule:
    order: np.ndarray  # (n,) int, indices into the input shots
    predicted_s: float
    improve_s: float   # wall-clock seconds spent optimizing


def predict_time(model: AxisModel, positions: np.ndarray, order, *, exposures_s, transfer_s: float,
                 start=None) -> float:
    """Predicted duration, seconds, of taking the shots in ``order`` (see module docstring)."""
    p = positions[np.asarray(order, dtype=np.int64)]
    if len(p) == 0:
        return 0.0
    prev = np.vstack([p[:1] if start is None else np.asarray(start, dtype=np.float64)[None], p[:-1]])
    m = model.move_time(prev, p)
    steps = np.maximum(m, transfer_s)
    steps[0] = m[0]  # nothing to download before the first shot
    nb = len(exposures_s)
    return float(steps.sum() + len(p) * (sum(exposures_s) + (nb - 1) * transfer_s) + transfer_s)


def lower_bound(model: AxisModel, positions: np.ndarray, *, exposures_s, transfer_s: float) -> float:
    """Unavoidable exposure + download time plus an MST bound on the steps between shots, seconds."""
    n = len(positions)
    if n == 0:
        return 0.0
    nb = len(exposures_s)
    # Prim's algorithm on the complete graph, one row of costs at a time (O(n^2), no n x n matrix)
    cols = [np.ascontiguousarray(positions[:, j]) for j in range(positions.shape[1])]
    v, acc, extra = model.max_speed, model.accel, model.settle + model.fixed
    d_full = v * v / acc
    in_tree = np.zeros(n, bool)
    best = np.full(n, np.inf)
    best[0] = 0.0
    total = 0.0
    row = np.empty(n)
    for _ in range(n):
        i = int(np.argmin(best))
        total += best[i]
        in_tree[i] = True
        row.fill(transfer_s)
        for j, c in enumerate(cols):
            d = np.abs(c - c[i])
            t = 2.0 * np.sqrt(np.minimum(d, d_full[j]) / acc[j]) + np.maximum(d - d_full[j], 0.0) / v[j]
            t = np.where(d > 0, t + extra[j], 0.0)
            np.maximum(row, t, out=row)
        np.minimum(best, row, out=best)
        best[in_tree] = np.inf
    return float(total + n * (sum(exposures_s) + (nb - 1) * transfer_s) + transfer_s)


def lexicographic_order(shots: list[dict]) -> np.ndarray:
    """View-major, then light index: how a naive script loops."""
    keys = [(s.get("view_index") or 0, s.get("light_index") or 0) for s in shots]
    return np.array(sorted(range(len(shots)), key=lambda i: keys[i]), dtype=np.int64)


def _scaled(model, p):
    # Chebyshev distance in axis-time units (d / v) orders pairs almost like the move time
    return p / model.max_speed


def _neighbours(model, p, k, tree):
    """The ``k`` nearest shots of each shot by move time (candidates from the KD-tree, exact re-rank)."""
    n = len(p)
    k = min(k, n - 1)
    if k <= 0:
        return np.zeros((n, 0), dtype=np.int64)
    kk = min(2 * k + 1, n)
    _, idx = tree.query(_scaled(model, p), k=kk, p=np.inf)
    c = model.move_time(p[:, None, :], p[idx])
    c[idx == np.arange(n)[:, None]] = np.inf
    order = np.argsort(c, axis=1, kind="stable")[:, :k]
    return np.take_along_axis(idx, order, 1)


def _nearest_neighbour(model, p, start, tree):
    """Greedy tour: always go to the nearest unvisited shot (KD-tree candidates, full scan fallback)."""
    n = len(p)
    q = _scaled(model, p)
    left = np.ones(n, bool)
    cur = (int(np.argmin(model.move_time(np.asarray(start)[None], p))) if start is not None else 0)
    tour = [cur]
    left[cur] = False
    remaining = np.arange(n)
    for step in range(n - 1):
        nxt = -1
        for kk in (8, 32):
            _, idx = tree.query(q[cur], k=min(kk, n), p=np.inf)
            cand = idx[left[idx]]
            if len(cand):
                nxt = int(cand[np.argmin(model.move_time(p[cur][None], p[cand]))])
                break
        if nxt < 0:
            if step % 64 == 0 or not left[remaining].all():
                remaining = np.flatnonzero(left)
            nxt = int(remaining[np.argmin(model.move_time(p[cur][None], p[remaining]))])
        cur = nxt
        tour.append(cur)
        left[cur] = False
    return np.array(tour, dtype=np.int64)


def schedule_order(model: AxisModel, positions: np.ndarray, *, transfer_s: float, exposures_s=(0.0,),
                   neighbours: int = 10, budget_s: float = 5.0, start=None, max_passes: int = 0) -> Schedule:
    """A short open tour through all ``positions`` (n, k) under the effective step cost.

    Parameters
    ----------
    transfer_s : float
        Camera download time per frame, seconds (overlaps the next move).
    neighbours : int
        Candidate neighbours per shot for 2-opt / Or-opt.
    budget_s : float
        Wall-clock seconds for the improvement phase.
    start : ndarray (k,), optional
        Positions the rig is at before the first shot (the first step is then charged).
    max_passes : int
        Stop after this many improvement passes (0: until no move improves). Within the
        budget the result depends only on the input, so a plan is reproducible.
    """
    t0 = time.perf_counter()
    p = np.asarray(positions, dtype=np.float64)
    n = len(p)
    if n <= 2:
        order = np.arange(n)
        return Schedule(order, predict_time(model, p, order, exposures_s=exposures_s, transfer_s=transfer_s,
                                            start=start), 0.0)
    from scipy.spatial import cKDTree

    tree = cKDTree(_scaled(model, p))
    tour = _nearest_neighbour(model, p, start, tree)
    nbr = _neighbours(model, p, neighbours, tree)
    tour = _improve(model, p, tour, nbr, transfer_s, start, t0 + budget_s, max_passes)
    dt = time.perf_counter() - t0
    pred = predict_time(model, p, tour, exposures_s=exposures_s, transfer_s=transfer_s, start=start)
    log.info("schedule: %d shots, %.1f s predicted, %.2f s to optimize", n, pred, dt)
    return Schedule(tour, pred, dt)


def _improve(model, p, tour, nbr, transfer_s, start, deadline, max_passes=0):
    """2-opt and Or-opt (segments of 1-3) on an open path, candidate lists ``nbr``."""
    vmax = [float(x) for x in model.max_speed]
    acc = [float(x) for x in model.accel]
    extra = [float(a + b) for a, b in zip(model.settle, model.fixed)]
    pts = p.tolist()
    k = len(vmax)
    start_pt: list[float] = [] if start is None else [float(x) for x in start]  # -2 occurs only with a start

    def cost(a, b):  # a, b: node ids; -1 = open end (free), -2 = start pose
        if a == -1 or b == -1:
            return 0.0
        pa = start_pt if a == -2 else pts[a]
        pb = start_pt if b == -2 else pts[b]
        t = 0.0
        for j in range(k):
            d = abs(pa[j] - pb[j])
            if d == 0.0:
                continue
            v, ac = vmax[j], acc[j]
            tj = (2.0 * math.sqrt(d / ac) if d <= v * v / ac else d / v + v / ac) + extra[j]
            t = tj if tj > t else t
        if a == -2 or b == -2:
            return t
        return max(t, transfer_s)

    head = -1 if start is None else -2
    path = [head] + tour.tolist() + [-1]  # sentinel ends
    n = len(tour)
    improved = True
    passes = 0
    while improved and time.perf_counter() < deadline and (not max_passes or passes < max_passes):
        improved = False
        passes += 1
        pos = np.empty(n, dtype=np.int64)
        pos[np.array(path[1:-1])] = np.arange(1, n + 1)
        for a in tour.tolist():
            if time.perf_counter() >= deadline:
                log.info("schedule: improvement budget spent after %d passes", passes)
                break
            i = int(pos[a])
            for c in nbr[a]:
                j = int(pos[c])
                # 2-opt: make a-c adjacent by reversing path[lo+1 .. hi]
                lo, hi = (i, j) if i < j else (j, i)
                if hi == lo + 1:
                    continue
                x, y, u, w = path[lo], path[lo + 1], path[hi], path[hi + 1]
                delta = cost(x, u) + cost(y, w) - cost(x, y) - cost(u, w)
                if delta < -1e-9:
                    path[lo + 1:hi + 1] = path[lo + 1:hi + 1][::-1]
                    pos[np.array(path[lo + 1:hi + 1])] = np.arange(lo + 1, hi + 1)
                    improved = True
                    break
                # Or-opt: move the segment starting at a (length 1-3) to just after c
                done = False
                for seg in (1, 2, 3):
                    if i + seg > n or (i <= j < i + seg):
                        break
                    s0, s1 = path[i], path[i + seg - 1]
                    prev, nxt = path[i - 1], path[i + seg]
                    cn = path[j + 1]
                    if j == i - 1:
                        continue
                    rem = cost(prev, s0) + cost(s1, nxt) + cost(c, cn)
                    add = cost(prev, nxt) + cost(c, s0) + cost(s1, cn)
                    if add - rem < -1e-9:
                        segment = path[i:i + seg]
                        del path[i:i + seg]
                        jj = path.index(c)
                        path[jj + 1:jj + 1] = segment
                        pos[np.array(path[1:-1])] = np.arange(1, n + 1)
                        improved = done = True
                        break
                if done:
                    break
        tour = np.array(path[1:-1], dtype=np.int64)
    log.debug("schedule: %d improvement passes", passes)
    return tour
