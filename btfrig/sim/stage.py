"""A simulated GRBL 1.1 motion controller (the documented subset, docs/protocols.md) for the rail.

Each axis letter is a rotary axis in degrees (GRBL "mm" = degrees). Motion follows a trapezoid
at the line's feed (``G1 F``, units/min, capped by ``$110``) or the max rate (``G0``) and ``$120``
acceleration, timed by the sim clock; moves queue like GRBL's planner. ``ok`` is sent when a
motion line is accepted (not when it finishes): the driver polls ``?`` until ``Idle``.

The stepper is open loop: ``MPos`` reports the commanded steps, while the carriage's true angle
differs by a seeded positioning error (``N(0, error_deg)`` per target, a function of the target
and the seed, not of the call order, plus a fixed
``N(0, offset_deg)``) that only :meth:`SimGrbl.true_positions` knows.

Faults (``btfrig.sim.faults``, device = this controller's device name): ``alarm`` (a limit switch
trips during the next motion: ``ALARM:1``, position lost), ``error`` (the line is answered
``error:1``), ``missing_reply`` (the line is never answered), ``stall`` (the carriage stops half
way while the steps complete: a silent truth error that persists until homing).
"""

from __future__ import annotations

import logging
import re
import threading

import numpy as np

from btfrig.sim.faults import FaultPlan
from btfrig.sim.profile import trapezoid_position, trapezoid_time

log = logging.getLogger(__name__)

__all__ = ["SimGrbl", "WELCOME"]

WELCOME = b"\r\nGrbl 1.1h ['$' for help]\r\n"
_WORD = re.compile(r"([A-Z])([-+]?(?:\d+\.?\d*|\.\d+))")


class SimGrbl:
    """GRBL-subset controller with rotary axes.

    Parameters
    ----------
    clock : SimClock
    axes : dict letter -> dict
        Per axis letter: ``min``, ``max`` (soft limits, deg), ``max_rate`` (deg/min), ``accel``
        (deg/s^2), ``home`` (deg), ``error_deg``, ``offset_deg``.
    name : str
        Device name for the fault plan.
    rng : numpy Generator
    homing_required : bool
        Start in ``Alarm`` (GRBL with ``$22=1``) until ``$H`` or ``$X``.
    report_wpos : bool
        Report the work position ``WPos`` (GRBL with ``$10=0``) instead of ``MPos``.
    wco : dict letter -> float, optional
        Work coordinate offset, deg (``MPos = WPos + WCO``): ``G90`` targets are work positions,
        ``G53`` ones machine positions. Reported as ``WCO`` in the first status report after a
        reset and then in every 10th (idle) or 30th (moving), as GRBL does.
    """

    def __init__(self, clock, axes: dict, *, name: str = "rail", faults: FaultPlan | None = None,
                 rng: np.random.Generator | None = None, homing_required: bool = True,
                 report_wpos: bool = False, wco: dict | None = None):
        self.clock, self.name = clock, name
        self.report_wpos, self.wco = bool(report_wpos), {k: float((wco or {}).get(k, 0.0)) for k in axes}
        self._wco_countdown = 0
        self.faults = faults or FaultPlan()
        self.rng = rng or np.random.default_rng(0)
        self.letters = list(axes)
        self.axes = {k: dict(v) for k, v in axes.items()}
        self.pos = {k: float(v.get("home", 0.0)) for k, v in axes.items()}  # commanded (steps)
        self.err = {k: 0.0 for k in axes}
        self.lost = {k: 0.0 for k in axes}  # steps lost by stalls: persist until homing
        self.offset = {k: float(self.rng.normal(0.0, v.get("offset_deg", 0.0))) if v.get("offset_deg") else 0.0
                       for k, v in axes.items()}
        # per-move error = f(axis seed, target): independent of call order (resumed runs repeat it)
        self.error_seed = {k: int(self.rng.integers(2**63)) for k in axes}
        self.state = "Alarm" if homing_required else "Idle"
        self.alarm = None
        self.absolute = True
        self.feed = None
        self.segments: list[dict] = []  # queued moves
        self._line = bytearray()
        self._lock = threading.RLock()
        self._armed: set[str] = set()
        self._hold_t = 0.0
        if hasattr(clock, "add_source"):
            clock.add_source(self.next_event)

    def next_event(self, now: float) -> float | None:
        """When the running segment ends (simulated s), or None (held, idle)."""
        with self._lock:
            if self.state in ("Run", "Home") and self.segments and now < self.segments[0]["end"]:
                return self.segments[0]["end"]
            return None

    def _later(self, sim_t: float, fn) -> None:
        """Run ``fn`` at simulated time ``sim_t`` (on the clock when it schedules, else a wall timer)."""
        if hasattr(self.clock, "call_at"):
            self.clock.call_at(sim_t, fn)
            return
        t = threading.Timer(max(self.clock.to_real(sim_t - self.clock.now()), 0.0), fn)
        t.daemon = True
        t.start()

    # -- motion ------------------------------------------------------------------------------
    def _update(self) -> None:
        """Retire finished segments (called under the lock)."""
        now = self.clock.now()
        while self.segments and self.state != "Hold" and now >= self.segments[0]["end"]:
            seg = self.segments.pop(0)
            self.pos[seg["axis"]] = seg["to"]
            self.err[seg["axis"]] = seg["err"]
            self.lost[seg["axis"]] += seg["lost"]
        if self.state in ("Run", "Home") and not self.segments:
            self.state = "Idle"

    def _current(self, axis) -> float:
        now = self._hold_t if self.state == "Hold" else self.clock.now()
        for seg in self.segments:
            if seg["axis"] == axis and seg["start"] <= now < seg["end"]:
                t = now - seg["start"]
                return seg["from"] + trapezoid_position(t, seg["to"] - seg["from"], seg["v"], seg["a"])
        return self.pos[axis]

    def _queue(self, axis, target, rate_per_min, *, stall=False) -> None:
        spec = self.axes[axis]
        start_pos = self.segments[-1]["to"] if self.segments and self.segments[-1]["axis"] == axis else (
            self._last_target(axis))
        v = min(rate_per_min, spec["max_rate"]) / 60.0
        a = spec["accel"]
        t0 = max(self.clock.now(), self.segments[-1]["end"] if self.segments else 0.0)
        dur = trapezoid_time(target - start_pos, v, a)
        e = self.move_error(axis, target) if spec.get("error_deg") else 0.0
        lost = (start_pos - target) / 2.0 if stall else 0.0
        self.segments.append({"axis": axis, "from": start_pos, "to": target, "start": t0, "end": t0 + dur,
                              "v": v, "a": a, "err": e, "lost": lost})
        self.state = "Run"

    def move_error(self, axis: str, target: float) -> float:
        """Where the carriage ends relative to ``target`` (deg, ``N(0, error_deg)``), seeded by (axis
        seed, target to 0.001 deg, G-code's resolution) only."""
        rng = np.random.default_rng([self.error_seed[axis], round(float(target) * 1000.0) % 2**32])
        return float(rng.normal(0.0, self.axes[axis]["error_deg"]))

    def _last_target(self, axis):
        for seg in reversed(self.segments):
            if seg["axis"] == axis:
                return seg["to"]
        return self.pos[axis]

    def true_positions(self) -> dict[str, float]:
        """The carriage's true angle per axis letter, degrees (MPos + positioning error)."""
        with self._lock:
            self._update()
            out = {}
            for k in self.letters:
                cur = self._current(k)
                moving = any(s["axis"] == k for s in self.segments)
                out[k] = cur + (0.0 if moving else self.err[k]) + self.lost[k] - self.offset[k]
            return out

    # -- wire --------------------------------------------------------------------------------
    def on_bytes(self, data: bytes, endpoint) -> None:
        for b in data:
            if b == ord("?"):
                endpoint.send(self._status_report())
            elif b == ord("!"):
                self._feed_hold()
            elif b == ord("~"):
                self._cycle_start()
            elif b == 0x18:
                self._soft_reset(endpoint)
            elif b in (0x0A, 0x0D):
                if self._line:
                    line = self._line.decode("ascii", "replace").strip().upper().replace(" ", "")
                    self._line.clear()
                    if line:
                        self._handle_line(line, endpoint)
            else:
                self._line.append(b)

    def _status_report(self) -> bytes:
        with self._lock:
            self._update()
            shift = self.wco if self.report_wpos else dict.fromkeys(self.letters, 0.0)
            mpos = ",".join(f"{self._current(k) - shift[k]:.3f}" for k in (self.letters + ["", "", ""])[:3] if k) or "0.000"
            if len(self.letters) < 3:
                mpos += ",0.000" * (3 - len(self.letters))
            feed = 0
            if self.state == "Run" and self.segments:
                feed = round(self.segments[0]["v"] * 60.0)
            state = "Hold:0" if self.state == "Hold" else self.state
            wco = ""
            if self._wco_countdown == 0:
                self._wco_countdown = 29 if self.state in ("Run", "Hold", "Home") else 9
                wco = "|WCO:" + ",".join(f"{self.wco.get(k, 0.0):.3f}" for k in (self.letters + ["", "", ""])[:3])
            else:
                self._wco_countdown -= 1
            return f"<{state}|{'WPos' if self.report_wpos else 'MPos'}:{mpos}|FS:{feed},0{wco}>\r\n".encode()

    def _feed_hold(self) -> None:
        with self._lock:
            self._update()
            if self.state == "Run":
                self._hold_t = self.clock.now()
                self.state = "Hold"

    def _cycle_start(self) -> None:
        with self._lock:
            if self.state != "Hold":
                return
            # resume: rebuild the queue from where the hold froze the carriage
            frozen = {k: self._current(k) for k in self.letters}
            pending = [(s["axis"], s["to"], s["v"] * 60.0) for s in self.segments]
            self.segments.clear()
            self.pos.update(frozen)
            self.state = "Idle"
            for axis, to, rate in pending:
                self._queue(axis, to, rate)

    def _soft_reset(self, endpoint) -> None:
        with self._lock:
            self._update()
            if self.segments:  # abort during a cycle: position lost
                for k in self.letters:
                    self.pos[k] = self._current(k)
                self.segments.clear()
                self.state, self.alarm = "Alarm", 3
                endpoint.send(b"ALARM:3\r\n")
            self._line.clear()
            self._wco_countdown = 0
            endpoint.send(WELCOME)
            if self.state == "Alarm":
                endpoint.send(b"[MSG:'$H'|'$X' to unlock]\r\n")

    def _handle_line(self, line: str, endpoint) -> None:
        kinds = self.faults.tick(self.name)
        if "missing_reply" in kinds:
            return
        if "error" in kinds:
            endpoint.send(b"error:1\r\n")
            return
        self._armed |= kinds & {"alarm", "stall"}
        with self._lock:
            self._update()
            reply = self._execute(line, endpoint)
        if reply:
            endpoint.send(reply.encode())

    def _execute(self, line: str, endpoint) -> str:
        if line == "$X":
            self.state, self.alarm = "Idle", None
            return "[MSG:Caution: Unlocked]\r\nok\r\n"
        if line == "$H":
            return self._home(endpoint)
        if line == "$$":
            return "".join(f"{k}={v}\r\n" for k, v in self._settings().items()) + "ok\r\n"
        if line == "$I":
            return "[VER:1.1h.20190825:btfrig-sim]\r\n[OPT:V,15,128]\r\nok\r\n"
        if line.startswith("$"):
            return "error:3\r\n"
        if self.state == "Alarm":
            return "error:9\r\n"
        words = _WORD.findall(line)
        if "".join(f"{a}{b}" for a, b in words) != line:
            return "error:2\r\n" if re.search(r"[A-Z](?![-+.\d])", line) else "error:1\r\n"
        motion, targets, machine = None, {}, False
        for letter, num in words:
            value = float(num)
            if letter == "G":
                if value == 53:
                    machine = True
                elif value in (0, 1):
                    motion = int(value)
                elif value == 90:
                    self.absolute = True
                elif value == 91:
                    self.absolute = False
                elif value == 4:
                    motion = 4
                else:
                    return "error:20\r\n"
            elif letter == "F":
                if value <= 0:
                    return "error:22\r\n"
                self.feed = value
            elif letter in self.letters:
                targets[letter] = value
            elif letter == "P" and motion == 4:
                pass
            else:
                return "error:20\r\n"
        if targets and motion is None:
            motion = 0
        if motion == 1 and self.feed is None:
            return "error:22\r\n"
        for letter, value in targets.items():
            spec = self.axes[letter]
            target = (value if machine else value + self.wco[letter]) if self.absolute or machine else (
                self._last_target(letter) + value)
            if not (spec["min"] <= target <= spec["max"]):
                self.state, self.alarm = "Alarm", 2
                self.segments.clear()
                return "ALARM:2\r\n"
            rate = spec["max_rate"] if motion == 0 else self.feed
            self._queue(letter, target, rate, stall="stall" in self._armed)
            self._armed.discard("stall")
        if targets and "alarm" in self._armed:
            self._armed.discard("alarm")
            self._trip_limit_later(endpoint)
        return "ok\r\n"

    def _trip_limit_later(self, endpoint) -> None:
        """A limit switch trips a third of the way through the queued motion (ALARM:1)."""
        seg = self.segments[-1]
        now = self.clock.now()

        def trip():
            with self._lock:
                for k in self.letters:
                    self.pos[k] = self._current(k)
                self.segments.clear()
                self.state, self.alarm = "Alarm", 1
            endpoint.send(b"ALARM:1\r\n")

        self._later(now + (seg["end"] - now) / 3.0, trip)

    def _home(self, endpoint) -> str:
        self.segments.clear()
        self.state = "Home"
        for k in self.letters:
            self._queue(k, float(self.axes[k].get("home", 0.0)), self.axes[k]["max_rate"] / 2.0)
        self.state = "Home"
        end = self.segments[-1]["end"] if self.segments else self.clock.now()

        def done():
            with self._lock:
                self._update()
                self.state, self.alarm = "Idle", None
                self.lost = {k: 0.0 for k in self.letters}  # the home switch re-references the axis
            endpoint.send(b"ok\r\n")

        self._later(end, done)  # GRBL answers $H only when homing is done
        return ""

    def _settings(self) -> dict:
        s = {"$0": 10, "$1": 25, "$2": 0, "$3": 0, "$20": 1, "$21": 1, "$22": 1, "$23": 0, "$24": 25.0,
             "$25": 500.0, "$27": 1.0}
        for i, k in enumerate(self.letters):
            spec = self.axes[k]
            s[f"$10{i}"] = 80.0
            s[f"$11{i}"] = float(spec["max_rate"])
            s[f"$12{i}"] = float(spec["accel"])
            s[f"$13{i}"] = float(spec["max"] - spec["min"])
        return s
