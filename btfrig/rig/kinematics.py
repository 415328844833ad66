"""The rig as a configured set of axes, and the pose solver (inverse and forward kinematics).

:class:`RigModel` is built from the ``rig`` config section (:mod:`btfrig.rig.schema`). Its
topology (:mod:`btfrig.rig.topologies`) proposes joint solutions for a requested pair of
sample-local directions; the model checks the holder, the minimum view-light separation
and the joint limits, picks the candidate nearest to the previous pose, and verifies it by
forward kinematics. Positions are axis units: deg (rotary), mm (linear), index (selector).

Extremes, and how they are handled
----------------------------------
view == light (or closer than ``rig.min_separation_deg``)
    The camera would block the lamp. The light is moved the least angle that restores the
    separation: along the great circle from the view through the light. When the two are
    equal that circle is undefined, and the light moves along the view's meridian (the
    plane of incidence containing the normal), towards the normal when ``theta_v >= sep``,
    else away from it; a frontal view uses azimuth 0 (its ``phi`` by the frames convention).
    Should the moved light fall below ``holder.max_theta_deg`` or be shadowed by the holder,
    it is put on the other side of the view on the same circle. Every move is written to ``Pose.notes``.
below the plate / holder shadowing
    The holder is the plate plane plus a square rim of height ``rim_height_mm`` at
    ``rim_half_size_mm`` around the sample opening (the config's ``holder`` section,
    :func:`btfrig.holderconfig.holder_from_config`; the preset's opening is 100 x 100 mm).
    A direction with ``theta > max_theta_deg``, or one for which the rim hides (view) or
    shadows (light) more than ``max_hidden_fraction`` of the opening, is :class:`Unreachable`.
    The positioner sits behind the plate and never occludes the front.
joint limits
    Every candidate (rail side x Euler branch x 360-degree wraps) is checked; when none fits
    the reason names each candidate's first violated axis and limit.
singular joint configurations
    Each topology keeps its decomposition finite: where an angle is undefined (a gimbal
    axis aligned) it keeps the previous pose's value, so trajectories stay continuous.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from btfrig.frames import ShotGeometry, angle_between, angles_from_dir
from btfrig.errors import ConfigError
from btfrig.holder import DEFAULT_HOLDER, Rim
from btfrig.rig.geometry import Axis, Unreachable, cross3, look_at, rot_y, rot_z
from btfrig.rig.motion import axis_move_time
from btfrig.rig.topologies import make_topology

__all__ = ["Axis", "Pose", "PosePrior", "Unreachable", "RigModel", "hidden_fraction", "holder_rim", "separate",
           "rot_y", "rot_z", "look_at", "cross3", "sample_to_camera"]

log = logging.getLogger(__name__)


@dataclass
class Pose:
    """Axis positions for one shot plus what they achieve.

    Attributes
    ----------
    positions : dict[str, float]
        Axis name -> position (deg, mm, or index for selectors).
    view_dir, light_dir : ndarray (3,)
        The requested sample-local directions.
    achieved_view_dir, achieved_light_dir : ndarray (3,)
        What forward kinematics of ``positions`` gives (after any documented adjustment).
    notes : list[str]
        Adjustments made, e.g. ``"minimum separation applied: light moved 8.0 deg away from view"``.
    camera_index, lamp_index : int
        Which camera and lamp take the shot (the dome selects; 0 elsewhere).
    """

    positions: dict
    view_dir: np.ndarray
    light_dir: np.ndarray
    achieved_view_dir: np.ndarray
    achieved_light_dir: np.ndarray
    notes: list = field(default_factory=list)
    camera_index: int = 0
    lamp_index: int = 0

    def as_record(self) -> dict:
        """Plain JSON-ready dict (lists for vectors), e.g. for the journal's plan."""
        return {"positions": dict(self.positions), "view_dir": [float(x) for x in self.view_dir],
                "light_dir": [float(x) for x in self.light_dir],
                "achieved_view_dir": [float(x) for x in self.achieved_view_dir],
                "achieved_light_dir": [float(x) for x in self.achieved_light_dir],
                "notes": list(self.notes), "camera_index": int(self.camera_index),
                "lamp_index": int(self.lamp_index)}


def _unit(d, what: str) -> np.ndarray:
    d = np.asarray(d, dtype=np.float64).reshape(-1)
    n = np.linalg.norm(d) if d.shape == (3,) else 0.0
    if not (d.shape == (3,) and np.isfinite(n) and n > 0):
        raise ValueError(f"{what}: need a finite non-zero 3-vector, got {d.tolist()}")
    return d / n


def _slerp_from(v: np.ndarray, towards: np.ndarray, angle: float) -> np.ndarray:
    """Unit vector at ``angle`` from ``v`` on the great circle through ``towards``."""
    w = towards - np.dot(towards, v) * v
    w /= np.linalg.norm(w)
    return math.cos(angle) * v + math.sin(angle) * w


def separate(view_dir, light_dir, *, min_separation: float, max_theta: float, acceptable=None):
    """Move ``light_dir`` minimally so that it is at least ``min_separation`` rad from ``view_dir``.

    Returns ``(light_dir, note)``; ``note`` is None when nothing moved. See the module
    docstring for the rule (great circle; meridian when equal). The moved light goes to the
    other side of the view on the same circle when it would be beyond ``max_theta`` or when
    ``acceptable(light_dir)`` (e.g. the holder check) is False for it.
    """
    v, l = _unit(view_dir, "view_dir"), _unit(light_dir, "light_dir")
    ang = float(angle_between(v, l))
    if min_separation <= 0 or ang >= min_separation:
        return l, None
    z = np.array([0.0, 0.0, 1.0])
    if np.linalg.norm(cross3(v, l)) > 1e-12:
        new = _slerp_from(v, l, min_separation)
        how = "along the great circle through view and light"
    else:
        theta_v, phi_v = angles_from_dir(v)
        meridian = np.array([math.cos(phi_v), math.sin(phi_v), 0.0])  # azimuth 0 for a frontal view
        if theta_v >= min_separation:
            new, how = _slerp_from(v, z, min_separation), "along the view's meridian towards the normal"
        else:
            new, how = _slerp_from(v, meridian, min_separation), "along the view's meridian away from the normal"
    if angles_from_dir(new)[0] > max_theta or (acceptable is not None and not acceptable(new)):
        new = 2 * np.dot(new, v) * v - new  # same circle, same angle, the other side of the view
        how += (", then to the other side of the view (the first choice was beyond the horizon limit "
                "or shadowed by the holder)")
    moved = math.degrees(float(angle_between(l, new)))
    note = (f"minimum separation applied: light moved {moved:.1f} deg away from view "
            f"({math.degrees(ang):.1f} -> {math.degrees(min_separation):.1f} deg, {how})")
    return new, note


def hidden_fraction(direction, *, rim_height: float, rim_half_size: float, opening_half_size: float,
                    grid: int = 48) -> float:
    """Fraction of the sample opening hidden from (or shadowed for) ``direction`` by the rim.

    The rim is a square wall of height ``rim_height`` (m) whose inner face is at
    ``+-rim_half_size`` (m); the opening is the square ``+-opening_half_size`` on the plate
    plane. A point is hidden when the ray from it towards ``direction`` meets the wall below
    its top. Sampled on a ``grid`` x ``grid`` lattice of the opening.
    """
    d = _unit(direction, "direction")
    rho = math.hypot(d[0], d[1])
    if rim_height <= 0 or rho < 1e-12:
        return 0.0
    if d[2] <= 0:
        return 1.0
    reach = rim_height * rho / d[2]  # horizontal run while the ray climbs to the rim top
    t = (np.arange(grid) + 0.5) / grid * 2 * opening_half_size - opening_half_size
    px, py = np.meshgrid(t, t)
    ux, uy = d[0] / rho, d[1] / rho
    with np.errstate(divide="ignore"):
        dx = np.where(abs(ux) > 1e-15, (math.copysign(rim_half_size, ux) - px) / ux, np.inf)
        dy = np.where(abs(uy) > 1e-15, (math.copysign(rim_half_size, uy) - py) / uy, np.inf)
    return float(np.mean(np.minimum(dx, dy) < reach))


class RigModel:
    """A configured rig: axes, topology, limits; solves and verifies poses.

    Attributes
    ----------
    axes : dict[str, Axis]
    topology : btfrig.rig.topologies.Topology (``.name`` is ``reference``, ``koudelka`` or ``dome``)
    parallel_cameras : int
        How many cameras capture one lamp setting at once: the dome fires all its cameras
        for each lamp (shots that share ``lamp_index`` can be taken together); 1 elsewhere.
    parallel_axis : str or None
        The axis that selects which of the parallel cameras captures (the dome's camera selector);
        None when ``parallel_cameras`` is 1.
    min_separation : float
        Radians.
    """

    def __init__(self, rig: dict, *, opening_size: float = DEFAULT_HOLDER.opening_size):
        self.config = rig
        self.name = rig["name"]
        self.axes = {n: Axis.from_config(n, a) for n, a in rig["axes"].items()}
        self.min_separation = math.radians(rig["min_separation_deg"])
        h = rig["holder"]
        self.max_theta = math.radians(h["max_theta_deg"])
        self.rim_height = h["rim_height_mm"] / 1000.0  # the validated section: holder_rim's values
        self.rim_half_size = h["rim_half_size_mm"] / 1000.0
        self.max_hidden_fraction = h["max_hidden_fraction"]
        self.opening_half_size = float(opening_size) / 2  # metres
        if self.rim_half_size < self.opening_half_size:
            raise ConfigError(f"rig.holder.rim_half_size_mm: the rim must stand outside the "
                              f"{opening_size * 1e3:g} mm sample opening (>= {self.opening_half_size * 1e3:g})")
        self._direction_cache: dict = {}
        self.topology = make_topology(rig["topology"], rig, self.axes)

    @classmethod
    def from_config(cls, config) -> "RigModel":
        """From a :class:`btfrig.config.Config` (or its ``rig`` section dict: the preset holder's opening)."""
        if not hasattr(config, "section"):
            return cls(config)
        from btfrig.holderconfig import holder_from_config

        return cls(config.section("rig"), opening_size=holder_from_config(config).opening_size)

    @property
    def parallel_cameras(self) -> int:
        return self.topology.parallel_cameras

    @property
    def parallel_axis(self) -> str | None:
        return self.topology.parallel_axis

    def home(self) -> dict:
        """Home positions of all axes."""
        return {n: a.home for n, a in self.axes.items()}

    def limit_violation(self, positions: dict) -> str | None:
        """The first axis limit ``positions`` violates, or None."""
        for name, x in positions.items():
            if name not in self.axes:
                raise KeyError(f"unknown axis {name!r} (rig has {sorted(self.axes)})")
            why = self.axes[name].violation(x)
            if why:
                return why
        return None

    def forward(self, positions: dict) -> ShotGeometry:
        """World geometry (camera, lamp, sample) of ``positions``; axes not given stay at home."""
        return self.topology.forward({**self.home(), **positions})

    def check_direction(self, d: np.ndarray, role: str) -> None:
        """Raise Unreachable when ``d`` is below the plate or the holder hides/shadows too much."""
        key = (role, d[0], d[1], d[2])
        why = self._direction_cache.get(key, False)
        if why is False:
            try:
                self._check_direction(d, role)
                why = None
            except Unreachable as exc:
                why = exc.reason
            if len(self._direction_cache) < 100_000:
                self._direction_cache[key] = why
        if why is not None:
            raise Unreachable(why)

    def _direction_ok(self, d: np.ndarray, role: str) -> bool:
        try:
            self.check_direction(d, role)
        except Unreachable:
            return False
        return True

    def _check_direction(self, d: np.ndarray, role: str) -> None:
        theta = float(angles_from_dir(d)[0])
        if theta > self.max_theta:
            raise Unreachable(f"{role}_dir below the plate plane limit: theta {math.degrees(theta):.2f} deg "
                              f"> holder.max_theta_deg {math.degrees(self.max_theta):g}")
        f = hidden_fraction(d, rim_height=self.rim_height, rim_half_size=self.rim_half_size,
                            opening_half_size=self.opening_half_size)
        if f > self.max_hidden_fraction:
            what = "hides" if role == "view" else "shadows"
            raise Unreachable(f"holder rim {what} {100 * f:.1f}% of the sample for the {role}_dir at theta "
                              f"{math.degrees(theta):.1f} deg (limit {100 * self.max_hidden_fraction:g}%)")

    def solve(self, view_dir, light_dir, *, previous=None) -> Pose:
        """Axis positions for sample-local ``view_dir`` and ``light_dir`` (unit or not).

        Parameters
        ----------
        previous : Pose or dict, optional
            The pose the rig is in; among valid solutions the one that moves there fastest
            (and keeps undefined angles unchanged) is chosen. Default: home.

        Raises
        ------
        Unreachable
            With the reason (holder, limits: which axis and limit, topology).
        """
        v, l_req = _unit(view_dir, "view_dir"), _unit(light_dir, "light_dir")
        self.check_direction(v, "view")
        self.check_direction(l_req, "light")
        l, note = separate(v, l_req, min_separation=self.min_separation, max_theta=self.max_theta,
                           acceptable=lambda d: self._direction_ok(d, "light"))
        notes = [note] if note else []
        if note:
            self.check_direction(l, "light")
        prev = self.home() if previous is None else {**self.home(), **getattr(previous, "positions", previous)}
        reasons, best, best_t = [], None, math.inf
        for cand in self.topology.candidates(v, l, prev):
            cand = self._wrap_nearest(cand, prev)
            why = self.limit_violation(cand)
            if why:
                reasons.append(why)
                continue
            t = max(axis_move_time(self.axes[n], prev[n], x) for n, x in cand.items())
            if t < best_t - 1e-12:
                best, best_t = cand, t
        if best is None:
            uniq = list(dict.fromkeys(reasons)) or ["the topology has no solution"]
            raise Unreachable("no solution within joint limits: " + "; ".join(uniq))
        g = self.forward(best)
        return Pose(best, v, l_req, g.local_view_dir(), g.local_light_dir(), notes, g.camera_index, g.lamp_index)

    def _wrap_nearest(self, cand: dict, prev: dict) -> dict:
        """For rotary axes pick x, x - 360 or x + 360: the one within limits nearest to ``prev``."""
        out = {}
        for n, x in cand.items():
            ax = self.axes[n]
            if ax.kind != "rotary":
                out[n] = x
                continue
            lo, hi = ax.lower - 1e-9, ax.upper + 1e-9
            ok = [o for o in (x - 360.0, x, x + 360.0) if lo <= o <= hi]
            out[n] = min(ok, key=lambda o: abs(o - prev[n])) if ok else x
        return out


def sample_to_camera(geometry: ShotGeometry) -> tuple[np.ndarray, np.ndarray]:
    """The sample-to-camera pose ``(R, t)`` of a shot's geometry: ``X_cam = R X_sample + t`` (OpenCV camera frame)."""
    T = np.linalg.inv(np.asarray(geometry.camera_to_world, np.float64)) @ np.asarray(geometry.sample_to_world,
                                                                                     np.float64)
    return T[:3, :3].copy(), T[:3, 3].copy()


def holder_rim(rig: dict | None) -> Rim | None:
    """The holder's rim of a ``rig`` config section (:class:`btfrig.holder.Rim`, metres), the schema's
    defaults where absent (2 mm high at 90 mm, 5 mm thick); None for a height of 0. The rim the kinematics
    plans with, the simulator draws and the marker fit masks."""
    from btfrig.rig.schema import HOLDER

    h = {**{k: f.default for k, f in HOLDER.fields.items()}, **((rig or {}).get("holder") or {})}
    height = float(h["rim_height_mm"]) / 1000.0
    if height <= 0:
        return None
    return Rim(height, float(h["rim_half_size_mm"]) / 1000.0, float(h["rim_thickness_mm"]) / 1000.0)


class PosePrior:
    """The expected sample-to-camera pose of a shot from its commanded axis positions (a pose prior).

    Forward kinematics of the journal's ``commanded`` positions through the configured (calibrated)
    rig: where the holder should be in the image. Postprocessing refines it with the marker images
    at grazing views (:func:`btfrig.postprocess.shots.measure_shot`); it receives this object and
    only calls it, so it never imports the rig. Picklable (the rig section is plain data), so it
    travels to Dask workers with the calibration.

    Parameters
    ----------
    rig : dict
        The config's ``rig`` section.
    """

    def __init__(self, rig: dict):
        self.rig = rig
        self._model: RigModel | None = None

    @classmethod
    def from_config(cls, config_data: dict | None) -> "PosePrior | None":
        """From a config as plain data (validated here, defaults filled in); None without a ``rig``
        section or when it does not validate (no prior: markers only)."""
        from btfrig.config import Config
        from btfrig.errors import ConfigError

        if not config_data or not config_data.get("rig"):
            return None
        try:
            return cls(Config.from_dict(config_data, "the run's config").section("rig"))
        except ConfigError as exc:
            log.warning("no pose prior for grazing views: %s", exc)
            return None

    def __getstate__(self):
        return {"rig": self.rig}

    def __setstate__(self, state):
        self.rig, self._model = state["rig"], None

    def __call__(self, record: dict):
        """``(R (3, 3), t (3,))`` for a journal shot record, or None (no commanded positions, unknown axes)."""
        geometry = self._geometry(record)
        return None if geometry is None else sample_to_camera(geometry)

    def _geometry(self, record: dict):
        """The commanded positions' ``ShotGeometry``, or None (none recorded, or axes this rig lacks)."""
        commanded = record.get("commanded")
        if not commanded:
            return None
        if self._model is None:
            self._model = RigModel(self.rig)
        try:
            return self._model.forward({k: float(v) for k, v in commanded.items()})
        except (KeyError, ValueError, TypeError) as exc:
            log.debug("no pose prior for %s: %s", commanded, exc)
            return None

    @property
    def rim(self) -> Rim | None:
        """The holder's rim (:class:`btfrig.holder.Rim`, metres, from ``rig.holder``), or None without one:
        the marker fit leaves out what it hides or shadows."""
        return holder_rim(self.rig)

    def lamp_in_camera(self, record: dict):
        """The lamp's emitting centre in the camera frame (homogeneous ``(x, y, z, 1)``, metres) for a
        journal shot record, or None (as :meth:`__call__`).

        Camera and lamp do not move with the sample's positioning error, so with a measured
        sample-to-camera pose ``(R, t)`` the actual light direction is ``R^T (lamp - t)``, roll and
        offset included (:func:`btfrig.postprocess.registration.corrected_directions`). An error of
        the camera's own axis (the rail) does move the camera against the lamp; it stays in the light.
        """
        g = self._geometry(record)
        if g is None:
            return None
        world_to_camera = np.linalg.inv(np.asarray(g.camera_to_world, np.float64))
        lamp = world_to_camera @ np.r_[np.asarray(g.lamp_pos_world, np.float64), 1.0]
        return lamp / lamp[3]
