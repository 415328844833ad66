"""The measurement plan as data: which shots to take, and the small steps that take them.

Two layers, after bluesky's plans-are-data:

1. :func:`build_shots` lists every shot (sample pairs plus calibration shots, each tagged
   with its ``role``) with the axis positions that realize it, in *groups* that share a
   target and lamp state. :mod:`btfrig.acquisition.schedule` orders each group; the ordered
   list, numbered 0..N-1, is the journal's ``plan`` record.
2. :func:`plan_steps` turns the ordered shots into messages (:class:`Step`): ``set_target``,
   ``lamp``, ``move``, ``settle``, ``capture``, ``checkpoint``, skipping frames that are
   already verified. The engine executes them; ``--dry-run`` only walks them.
3. :func:`prepare_plan` does both for a config: solve every pose, build, schedule, number,
   and predict the duration (lexicographic, scheduled, lower bound).

Calibration shots (see :mod:`btfrig.acquisition.schema`): ``white`` "cross" takes the white
target at every view with the light nearest the normal and at the frontal view with every
light (2V-1 configurations); a view's light is the nearest to the normal that the rig takes as asked at
that view and at the frontal view (the minimum separation moves the normal light at the frontal view);
then one more white, at a non-frontal view with the normal light, stands in for the frontal one (2V shots). That is enough to fit a separable lamp model (irradiance as a
function of light direction x camera response/vignetting per view) but not to divide per
configuration; ``white: all`` takes every (view, light) pair for per-configuration division.
``chart``: the colour chart, frontal view, light at ``chart_light_theta_deg``. ``geocal``: the
chessboard at ``geocal_poses`` views spread over theta <= ``geocal_max_theta_deg`` on a golden
spiral, lit from 30 deg at 90 deg azimuth from the view (never specular). ``dark``: lamp off,
taken last at the last pose (one frame per exposure, like every shot).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np

from btfrig.acquisition.parallel import (ParallelCapture, capture_groups, capture_units, grouped_lower_bound,
                                         grouped_timeline, order_groups)
from btfrig.acquisition.schedule import AxisModel, lexicographic_order, lower_bound, predict_time, schedule_order
from btfrig.frames import dir_from_angles
from btfrig.runformat import PlanShot

log = logging.getLogger(__name__)

__all__ = ["Step", "ShotGroup", "PlanShots", "build_shots", "plan_steps", "prepare_plan", "run_measurement_set",
           "settle_function", "ROLE_TARGET", "CALIBRATION_FIRST"]

#: The target in the holder for each role (dark frames leave whatever is there).
ROLE_TARGET = {"sample": "sample", "white": "white", "chart": "chart", "geocal": "geocal", "dark": None}


@dataclass(frozen=True)
class Step:
    """One message of a plan: ``kind`` plus its arguments.

    Kinds: ``set_target`` (target), ``lamp`` (on), ``move`` (shot, positions),
    ``settle`` (seconds), ``capture`` (shot, bracket_index), ``capture_group`` (shots, bracket_index,
    axis, positions: a camera array's cameras triggered together), ``checkpoint`` (shot).
    """

    kind: str
    args: dict = field(default_factory=dict)


@dataclass
class ShotGroup:
    """Shots that share target and lamp state; ``shots`` are dicts (see :func:`build_shots`)."""

    name: str
    target: str | None
    lamp: bool
    shots: list[dict]


@dataclass
class PlanShots:
    groups: list[ShotGroup]
    unreachable: list[tuple[int, int]]  # sample (view_index, light_index) pairs with no pose
    notes: list[str]


def _vec(d):
    return None if d is None else [float(x) for x in np.asarray(d, dtype=np.float64)]


def _shot(role, view_dir, light_dir, pose, *, view_index=None, light_index=None, lamp=True):
    """A shot dict. ``pose``: None, a positions dict, or a Pose-like object (``positions``,
    ``achieved_view_dir``, ``achieved_light_dir``, ``notes``). ``view_dir``/``light_dir`` of the
    shot are what the commanded pose achieves (the solver may move the light away from the view,
    see :mod:`btfrig.rig.kinematics`); the requested ones are kept as ``requested_*``."""
    positions = getattr(pose, "positions", pose)
    out = {"role": role, "target": ROLE_TARGET[role], "lamp": lamp,
           "view_index": view_index, "light_index": light_index,
           "view_dir": _vec(getattr(pose, "achieved_view_dir", view_dir)),
           "light_dir": _vec(getattr(pose, "achieved_light_dir", light_dir)),
           "positions": None if positions is None else {k: float(v) for k, v in positions.items()}}
    if view_dir is not None:
        out["requested_view_dir"], out["requested_light_dir"] = _vec(view_dir), _vec(light_dir)
    if getattr(pose, "notes", None):
        out["pose_notes"] = list(pose.notes)
    return out


def _as_asked(pose, light_dir, tol_deg: float = 0.5) -> bool:
    """A reachable pose whose achieved light is the requested one (no minimum-separation move)."""
    if pose is None:
        return False
    got = getattr(pose, "achieved_light_dir", None)
    if got is None:
        return True  # a bare positions dict: nothing was adjusted that we can see
    a, b = np.asarray(got, np.float64), np.asarray(light_dir, np.float64)
    cos = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return cos >= np.cos(np.radians(tol_deg))


def _pivot_white(pairs, pose_of, lights, by_z_light, frontal_v) -> list:
    """One more cross white when the frontal view cannot take the light nearest the normal as asked.

    Sample shots at that light then have no white at their light for the separable rule; a white at
    (v2, l0), with v2 a view whose own cross white is at the light most views use, gives them one.
    """
    l0 = int(by_z_light[0])
    if _as_asked(pose_of(frontal_v, l0), lights[l0]):
        return []
    refs = [li for v, li in pairs if v != frontal_v]
    if not refs:
        return []
    common = max(set(refs), key=refs.count)
    for v, li in pairs:
        if v != frontal_v and li == common and _as_asked(pose_of(v, l0), lights[l0]):
            return [(v, l0)]
    return []


def _first_reachable(solve, candidates):
    for view_dir, light_dir in candidates:
        pos = solve(view_dir, light_dir)
        if pos is not None:
            return view_dir, light_dir, pos
    return None


def build_shots(dirs: np.ndarray, solve: Callable, *, calibration: dict, light_dirs=None, pairs=None) -> PlanShots:
    """Every shot of a run, grouped by target, with its axis positions.

    Parameters
    ----------
    dirs : ndarray (n, 3) float64
        Sampling directions, sample-local unit vectors; used for views and (unless
        ``light_dirs``) lights.
    solve : callable
        ``solve(view_dir, light_dir) -> Pose | dict[str, float] | None``: the pose
        (:class:`btfrig.rig.kinematics.Pose`, or just its axis positions) realizing the pair,
        or None when unreachable.
    calibration : dict
        The ``acquisition.calibration`` config section.
    light_dirs : ndarray (L, 3) float64, optional
        Light directions when they differ from the views (default: ``dirs``).
    pairs : ndarray (P, 2) int, optional
        The measured ``(view_index, light_index)`` pairs (a pair list); default every pair.
        The white target still takes any pair of the views x lights its mode needs.

    Returns
    -------
    PlanShots
        Groups ``sample``, ``white``, ``chart``, ``geocal``, ``dark`` (empty ones dropped).
    """
    views = np.asarray(dirs, dtype=np.float64)
    lights = views if light_dirs is None else np.asarray(light_dirs, dtype=np.float64)
    notes: list[str] = []
    sample, unreachable = [], []
    pose: dict = {}

    def pose_of(v, li):
        if (v, li) not in pose:
            pose[v, li] = solve(views[v], lights[li])
        return pose[v, li]

    todo = ([(v, li) for v in range(len(views)) for li in range(len(lights))] if pairs is None
            else [(int(v), int(li)) for v, li in np.asarray(pairs).reshape(-1, 2)])
    for v, li in todo:
        pos = pose_of(v, li)
        if pos is None:
            unreachable.append((v, li))
        else:
            sample.append(_shot("sample", views[v], lights[li], pos, view_index=v, light_index=li))
    groups = [ShotGroup("sample", "sample", True, sample)]

    by_z_light = np.argsort(-lights[:, 2], kind="stable")
    frontal_v = int(np.argmax(views[:, 2]))
    white = []
    mode = calibration.get("white", "cross")
    if mode == "all":
        white_pairs = todo
    elif mode == "cross":
        white_pairs = [(frontal_v, li) for li in range(len(lights))]
        for v in range(len(views)):
            if v == frontal_v:
                continue
            # The separable rule (btfrig.postprocess.radiometry) divides by E(frontal, l*) and looks it up by
            # the directions achieved: l* must be taken as asked at this view and at the frontal view. The
            # light nearest the normal is not when the minimum separation moves it away from the frontal view.
            best = next((int(li) for li in by_z_light
                         if _as_asked(pose_of(v, int(li)), lights[li])
                         and _as_asked(pose_of(frontal_v, int(li)), lights[li])), None)
            best = best if best is not None else next((int(li) for li in by_z_light
                                                       if pose_of(v, int(li)) is not None), None)
            if best is None:
                notes.append(f"white: no reachable light for view {v}")
            else:
                white_pairs.append((v, best))
        white_pairs += _pivot_white(white_pairs, pose_of, lights, by_z_light, frontal_v)
    else:
        white_pairs = []
    for v, li in white_pairs:
        if pose_of(v, li) is not None:
            white.append(_shot("white", views[v], lights[li], pose[v, li], view_index=v, light_index=li))
    groups.append(ShotGroup("white", "white", True, white))

    if calibration.get("chart", True):
        th = np.radians(calibration.get("chart_light_theta_deg", 40.0))
        cands = [(np.array([0.0, 0.0, 1.0]), dir_from_angles(th, np.radians(p))) for p in range(0, 360, 15)]
        hit = _first_reachable(solve, cands)
        if hit is None:
            notes.append("chart: no reachable frontal pose")
        else:
            groups.append(ShotGroup("chart", "chart", True, [_shot("chart", *hit)]))

    n_geo = int(calibration.get("geocal_poses", 12))
    geo = []
    max_th = np.radians(calibration.get("geocal_max_theta_deg", 60.0))
    golden = np.pi * (3.0 - np.sqrt(5.0))
    for k in range(n_geo):
        th_v = max_th * np.sqrt((k + 0.5) / n_geo)
        ph_v = (k * golden) % (2 * np.pi)
        vd = dir_from_angles(th_v, ph_v)
        cands = [(vd, dir_from_angles(np.radians(t), ph_v + s * np.pi / 2)) for t in (30, 45, 15, 60) for s in (1, -1)]
        hit = _first_reachable(solve, cands)
        if hit is None:
            notes.append(f"geocal: pose {k} (theta {np.degrees(th_v):.0f} deg) unreachable")
        else:
            geo.append(_shot("geocal", *hit))
    if n_geo and len(geo) < 10:
        notes.append(f"geocal: only {len(geo)} reachable poses (Zhang calibration wants >= 10)")
    groups.append(ShotGroup("geocal", "geocal", True, geo))

    if calibration.get("dark", True):
        groups.append(ShotGroup("dark", None, False, [_shot("dark", None, None, None, lamp=False)]))
    for n in notes:
        log.warning("plan: %s", n)
    return PlanShots([g for g in groups if g.shots], unreachable, notes)


def plan_steps(shots: list[PlanShot], n_brackets: int | Callable[[int], int], *, settle_s: float, done=frozenset(),
               parallel_axis: str | None = None) -> Iterator[Step]:
    """The messages that take ``shots`` (ordered, each with its ``shot`` number).

    Parameters
    ----------
    shots : list of dict
        The plan record's shots, in capture order.
    n_brackets : int or callable
        Exposures per shot (from the ``exposure`` decision), or ``n_brackets(shot_number) -> int`` where
        shots differ (``acquisition.exposure.strategy: per-configuration``).
    settle_s : float or callable
        Wait after a move, seconds, or ``settle_s(prev_positions, positions) -> seconds``
        (``prev_positions`` None for the first move); no wait when a shot needs no move.
    done : set of (shot, bracket_index)
        Frames already verified; they are not captured again. Target and lamp state
        are (re)established before the first frame that is taken.
    parallel_axis : str, optional
        The camera selector of a camera array (``RigModel.parallel_axis``): consecutive shots of one
        ``capture_group`` then move once (every axis but this one) and take each bracket in one
        ``capture_group`` step (shots, bracket_index, axis, positions); without it they are taken one by one.
    """
    nb = n_brackets if callable(n_brackets) else (lambda shot, n=int(n_brackets): n)
    if parallel_axis is not None and any(s.get("capture_group") is not None for s in shots):
        yield from _group_steps(shots, nb, settle_s=settle_s, done=done, axis=parallel_axis)
        return
    target, lamp, last_pos = object(), None, None
    for s in shots:
        todo = [b for b in range(nb(s["shot"])) if (s["shot"], b) not in done]
        if not todo:
            continue
        if s["target"] is not None and s["target"] != target:
            yield Step("set_target", {"target": s["target"]})
            target = s["target"]
        if s["lamp"] != lamp:
            yield Step("lamp", {"on": s["lamp"]})
            lamp = s["lamp"]
        if s["positions"] is not None and s["positions"] != last_pos:
            yield Step("move", {"shot": s["shot"], "positions": s["positions"]})
            wait = settle_s(last_pos, s["positions"]) if callable(settle_s) else settle_s
            if wait > 0:
                yield Step("settle", {"seconds": float(wait)})
            last_pos = s["positions"]
        for b in todo:
            yield Step("capture", {"shot": s["shot"], "bracket_index": b})
        yield Step("checkpoint", {"shot": s["shot"]})


def _group_steps(shots, nb, *, settle_s, done, axis) -> Iterator[Step]:
    """:func:`plan_steps` for shots in capture groups: one move and one trigger per bracket per group."""
    pc = ParallelCapture(axis, 0, 1, 0.0)  # only its axis matters here (how groups are cut and moved)
    target, lamp, last_pos = object(), None, None
    for unit in capture_units(list(shots), pc):
        n_unit = nb(unit[0]["shot"])  # one trigger per bracket: the group's first shot's count
        todo = {b: [s["shot"] for s in unit if (s["shot"], b) not in done] for b in range(n_unit)}
        if not any(todo.values()):
            continue
        s0 = unit[0]
        if s0["target"] is not None and s0["target"] != target:
            yield Step("set_target", {"target": s0["target"]})
            target = s0["target"]
        if s0["lamp"] != lamp:
            yield Step("lamp", {"on": s0["lamp"]})
            lamp = s0["lamp"]
        grouped = s0.get("capture_group") is not None and s0["positions"] is not None and axis in s0["positions"]
        pos = pc.common(s0["positions"]) if grouped else s0["positions"]
        if pos is not None and pos != last_pos:
            yield Step("move", {"shot": s0["shot"], "positions": pos})
            wait = settle_s(last_pos, pos) if callable(settle_s) else settle_s
            if wait > 0:
                yield Step("settle", {"seconds": float(wait)})
            last_pos = pos
        for b in range(n_unit):
            if not todo[b]:
                continue
            if grouped:
                yield Step("capture_group", {"shots": todo[b], "bracket_index": b, "axis": axis, "positions": pos})
            else:
                yield Step("capture", {"shot": s0["shot"], "bracket_index": b})
        for s in unit:
            yield Step("checkpoint", {"shot": s["shot"]})


#: The group order of ``prepare_plan(..., calibration_first=True)``: every calibration shot before the
#: first sample shot, so that a postprocessing stream can calibrate while the sample is measured.
CALIBRATION_FIRST = ("geocal", "chart", "white", "dark", "sample")


def run_measurement_set(acq: dict, *, sampling=None):
    """The :class:`~btfrig.sampling.MeasurementSet` of an ``acquisition`` section: ``pairs`` if set,
    else ``view_sampling`` x ``light_sampling`` (each defaulting to ``sampling``). ``sampling``
    (an override, e.g. a benchmark's) replaces ``acquisition.sampling`` and then wins over the rest."""
    from btfrig.sampling import measurement_set

    if sampling is not None:
        return measurement_set(sampling)
    return measurement_set(acq["sampling"], view=acq.get("view_sampling") or None,
                           light=acq.get("light_sampling") or None, pairs=acq.get("pairs") or None)


def prepare_plan(cfg, *, sampling=None, calibration_first: bool = False) -> dict:
    """Solve and schedule every shot of ``cfg``; nothing moves.

    ``calibration_first`` takes the calibration groups first (:data:`CALIBRATION_FIRST`; the dark
    frames then at the white's last pose), as ``btfrig measure --postprocess`` needs; by default the
    sample shots come first and the darks last.

    Returns
    -------
    dict
        ``measurement`` (:class:`btfrig.sampling.MeasurementSet`: views, lights, pairs),
        ``sampling`` (its view Sampling, kept for callers of one sampling), ``shots`` (ordered, numbered), ``unreachable`` (list of
        (view_index, light_index, reason)), ``notes``, ``model`` (AxisModel), ``rig`` (RigModel),
        ``predicted`` ({"lexicographic_s", "scheduled_s", "lower_bound_s", "run_s"}: the first
        three for the sample shots, the last for the whole plan).
    """
    from btfrig.acquisition.poses import PoseSolver
    from btfrig.rig.kinematics import RigModel

    acq = cfg.section("acquisition")
    mset = run_measurement_set(acq, sampling=sampling)
    samp = mset.views
    rig = RigModel.from_config(cfg)
    model = AxisModel.from_rig(rig)
    solve = PoseSolver(rig)
    ps = build_shots(mset.views.dirs, solve, calibration=acq["calibration"], light_dirs=mset.lights.dirs,
                     pairs=mset.pairs)
    if calibration_first:
        ps.groups.sort(key=lambda g: CALIBRATION_FIRST.index(g.name))
    cam = cfg.section("camera")
    transfer = float(cam.get("transfer_time_s", 0.0))
    # the rig holds still for the trigger latency + the exposure (what the engine waits)
    ex = [acq["exposure"]["exposure_s"] + float(cam.get("trigger_latency_s", 0.0))]
    home = np.array([rig.home()[n] for n in model.names])
    order_cfg = acq["schedule"]
    pc = ParallelCapture.from_rig(rig, cam)
    if pc is not None:
        return {**_prepare_parallel(cfg, samp, rig, model, solve, ps, pc, ex, transfer, home), "measurement": mset}
    ordered, start, pred = [], home, {}
    n_total = sum(len(g.shots) for g in ps.groups)
    for g in ps.groups:
        p = model.positions_array(g.shots, start=start)
        if order_cfg["order"] == "tour" and g.shots[0]["positions"] is not None:
            budget = order_cfg["budget_s"] * len(g.shots) / max(n_total, 1)
            order = schedule_order(model, p, transfer_s=transfer, exposures_s=ex, neighbours=order_cfg["neighbours"],
                                   budget_s=budget, start=start, max_passes=order_cfg["max_passes"]).order
        else:
            order = lexicographic_order(g.shots)
        if g.name == "sample":
            pred["lexicographic_s"] = predict_time(model, p, lexicographic_order(g.shots), exposures_s=ex,
                                                   transfer_s=transfer, start=start)
        if g.shots[0]["positions"] is not None:  # solved near home, ordered: now chain along the order
            shots_g, p, order = _chain_if_shorter(rig, model, [g.shots[i] for i in order], start=start,
                                                  transfer_s=transfer, exposures_s=ex)
            g = ShotGroup(g.name, g.target, g.lamp, shots_g)
        if g.name == "sample":
            pred["scheduled_s"] = predict_time(model, p, order, exposures_s=ex, transfer_s=transfer, start=start)
            pred["lower_bound_s"] = lower_bound(model, p, exposures_s=ex, transfer_s=transfer)
        ordered += [g.shots[i] for i in order]
        start = p[order[-1]]
    shots = [{"shot": i, **s} for i, s in enumerate(ordered)]
    pred["run_s"] = predict_run_time(model, shots, exposures_s=ex, transfer_s=transfer, start=home)
    unreachable = [(v, li, solve.reason(mset.views.dirs[v], mset.lights.dirs[li])) for v, li in ps.unreachable]
    return {"sampling": samp, "measurement": mset, "shots": shots, "unreachable": unreachable, "notes": ps.notes, "model": model,
            "rig": rig, "predicted": pred, "exposures_guess": [acq["exposure"]["exposure_s"]], "transfer_s": transfer}


def _prepare_parallel(cfg, samp, rig, model, solve, ps, pc, ex, transfer, home) -> dict:
    """:func:`prepare_plan` for a camera array: each role's shots cut into capture groups
    (:mod:`btfrig.acquisition.parallel`), the groups ordered, every shot tagged with its
    ``capture_group``; ``predicted`` adds ``serial_s`` (the sample shots one camera at a time, in the
    scheduled order) to the keys of :func:`prepare_plan` (``lexicographic_s``: one camera at a time,
    view-major, as a naive script loops)."""
    acq = cfg.section("acquisition")
    order_cfg = acq["schedule"]
    ordered: list[dict] = []
    start, pred, n_groups = home, {}, 0
    for g in ps.groups:
        groups = capture_groups(g.shots, pc)
        groups = order_groups(model, groups, pc, start=start, order=order_cfg["order"], exposures_s=ex,
                              neighbours=order_cfg["neighbours"], budget_s=min(order_cfg["budget_s"], 5.0),
                              max_passes=order_cfg["max_passes"])
        part = [{**s, "capture_group": n_groups + k} for k, grp in enumerate(groups) for s in grp]
        n_groups += len(groups)
        if g.name == "sample":
            p = model.positions_array(g.shots, start=start)
            pred["lexicographic_s"] = predict_time(model, p, lexicographic_order(g.shots), exposures_s=ex,
                                                   transfer_s=transfer, start=start)
            ps_ = model.positions_array(part, start=start)
            pred["serial_s"] = predict_time(model, ps_, np.arange(len(part)), exposures_s=ex, transfer_s=transfer,
                                            start=start)
            pred["scheduled_s"] = grouped_timeline(model, part, exposures_s=ex, transfer_s=transfer, pc=pc,
                                                   start=start)[1]
            pred["lower_bound_s"] = grouped_lower_bound(part, exposures_s=ex, transfer_s=transfer, pc=pc)
        ordered += part
        start = model.positions_array(part, start=start)[-1]
    shots = [{"shot": i, **s} for i, s in enumerate(ordered)]
    pred["run_s"] = predict_run_time(model, shots, exposures_s=ex, transfer_s=transfer, start=home, parallel=pc)
    unreachable = [(v, li, solve.reason(samp.dirs[v], samp.dirs[li])) for v, li in ps.unreachable]
    return {"sampling": samp, "shots": shots, "unreachable": unreachable, "notes": ps.notes, "model": model,
            "rig": rig, "predicted": pred, "exposures_guess": [acq["exposure"]["exposure_s"]], "transfer_s": transfer,
            "parallel": {"cameras": pc.cameras, "links": pc.links, "axis": pc.axis, "capture_groups": n_groups}}


def chain_poses(rig, shots: list[dict], *, start: dict) -> list[dict]:
    """Re-solve ``shots`` (in this order) each with ``previous`` = the pose before it, starting at
    ``start`` (axis positions): the solver then keeps branch choices continuous along the order
    instead of picking the solution nearest home. Shots without requested directions, or that the
    chained solve cannot reach, keep their pose."""
    from btfrig.acquisition.poses import PoseSolver

    solve = PoseSolver(rig)
    out, prev = [], dict(start)
    for s in shots:
        if s["positions"] is not None and s.get("requested_view_dir") is not None:
            vd, ld = np.asarray(s["requested_view_dir"]), np.asarray(s["requested_light_dir"])
            pose = solve(vd, ld, previous=prev)
            if pose is not None:
                s = {**_shot(s["role"], vd, ld, pose, view_index=s["view_index"], light_index=s["light_index"],
                             lamp=s["lamp"]), "target": s["target"]}
        out.append(s)
        if s["positions"] is not None:
            prev = {**prev, **s["positions"]}
    return out


def _chain_if_shorter(rig, model, shots, *, start, transfer_s, exposures_s):
    """``shots`` in tour order re-solved by :func:`chain_poses` when that predicts a shorter run;
    returns (shots, positions array, order = identity)."""
    idx = np.arange(len(shots))
    p = model.positions_array(shots, start=start)
    chained = chain_poses(rig, shots, start=dict(zip(model.names, map(float, start))))
    pc = model.positions_array(chained, start=start)
    before = predict_time(model, p, idx, exposures_s=exposures_s, transfer_s=transfer_s, start=start)
    after = predict_time(model, pc, idx, exposures_s=exposures_s, transfer_s=transfer_s, start=start)
    log.debug("pose chaining along the order: %.0f s -> %.0f s", before, after)
    return (chained, pc, idx) if after < before else (shots, p, idx)


def predict_run_time(model: AxisModel, shots: list[dict], *, exposures_s, transfer_s: float, start,
                     before: dict | None = None, parallel=None) -> float:
    """Rig time (s) of ``shots`` in this order as the engine runs them: :func:`predict_time`, plus,
    at each target swap or lamp switch, the download the engine finishes before it (that step is
    move + transfer rather than max(move, transfer)). ``before``: the shot preceding ``shots[0]``.
    ``parallel`` (:class:`btfrig.acquisition.parallel.ParallelCapture`): shots tagged with a
    ``capture_group`` are triggered together (:func:`btfrig.acquisition.parallel.grouped_timeline`;
    ``before`` is then not supported)."""
    if parallel is not None and any(s.get("capture_group") is not None for s in shots):
        if before is not None:
            raise ValueError("predict_run_time: before= is not supported with parallel capture groups")
        return grouped_timeline(model, shots, exposures_s=exposures_s, transfer_s=transfer_s, pc=parallel,
                                start=start)[1]
    p = model.positions_array(shots, start=start)
    total = predict_time(model, p, np.arange(len(shots)), exposures_s=exposures_s, transfer_s=transfer_s,
                         start=start)
    prev, prev_p = before, np.asarray(start, dtype=np.float64)
    for s, pos in zip(shots, p):
        if prev is not None and (s["target"], s["lamp"]) != (prev["target"], prev["lamp"]):
            total += min(float(model.move_time(prev_p[None], pos[None])[0]), transfer_s)
        prev, prev_p = s, pos
    return float(total)


def settle_function(model: AxisModel):
    """``settle(prev, pos) -> seconds``: the longest settle of the axes that move (all when prev is None)."""
    names = model.names

    def settle(prev, pos):
        moved = [i for i, n in enumerate(names) if prev is None or prev.get(n) != pos.get(n)]
        return float(max((model.settle[i] for i in moved), default=0.0))

    return settle
