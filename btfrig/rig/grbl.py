"""The rail's motion controller: a GRBL 1.1 subset over pyserial (see docs/protocols.md).

:class:`GrblController` owns the serial line (one lock per exchange): soft reset and welcome,
``$I`` build info, ``$$`` settings, ``$X`` unlock, ``$H`` homing, ``G90``, motion lines, the
``?`` status report, feed hold ``!`` / resume ``~``. :class:`GrblAxis` is one rotary axis,
mapped to a GRBL axis letter in degrees (the controller's "mm" are degrees), as a
:class:`~btfrig.rig.device.Device`; the controller is its axes' :class:`~btfrig.rig.device.GroupMover`
(one motion line per axis, one ``?`` report tells when all are at rest). Every line sent and received is logged to
``btfrig.rig.traffic`` at DEBUG.

Positions are machine positions (``MPos``), whatever the controller's work offsets: moves are
sent in machine coordinates (``G53``), and a controller that reports the work position
(``WPos``, setting ``$10=0``) has its reports completed with the work coordinate offset
(``WCO``) that GRBL adds to every 10th to 30th report: ``MPos = WPos + WCO``.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from typing import Callable, Mapping, Sequence

from btfrig.rig.device import DeviceError, DeviceFault, DeviceTimeout, Limits, Status, wait_until_done
from btfrig.rig.serialline import SerialLine

log = logging.getLogger(__name__)

__all__ = ["ALARMS", "ERRORS", "GrblAxis", "GrblController", "parse_status"]

ALARMS = {1: "hard limit triggered (position lost; re-home)", 2: "soft limit: target beyond machine travel",
          3: "reset while in motion (position lost; re-home)", 4: "probe fail", 5: "probe fail",
          6: "homing fail: reset during homing", 7: "homing fail: safety door", 8: "homing fail: pull-off",
          9: "homing fail: limit switch not found"}
ERRORS = {1: "expected command letter", 2: "bad number format", 3: "invalid $ statement",
          9: "G-code locked out during alarm", 15: "travel exceeded", 20: "unsupported or invalid g-code command",
          22: "feed rate not set"}
_STATUS = re.compile(r"<([A-Za-z]+)(?::\d)?((?:\|[A-Za-z]+:[^|>]*)*)>?$")
#: Most ``?`` reports a WPos-reporting controller may send before one carries ``WCO`` (GRBL: 10 idle, 30 busy).
WCO_REPORTS_MAX = 32


def parse_status(line: str) -> dict:
    """Parse a status report such as ``<Idle|MPos:1.000,0.000,0.000|FS:0,0>``.

    Returns
    -------
    dict
        ``state`` and ``feed``, and of ``mpos``, ``wpos`` and ``wco`` (lists, one value per
        axis) those the report carries: GRBL sends ``MPos`` or ``WPos`` (setting ``$10``) and
        the work coordinate offset ``WCO`` only in some reports.
    """
    m = _STATUS.match(line.strip())
    fields = dict(f.split(":", 1) for f in m.group(2).split("|")[1:]) if m else {}
    if not m or ("MPos" in fields) == ("WPos" in fields):
        raise ValueError(f"not a GRBL status report: {line!r}")
    try:
        out = {"state": m.group(1)}
        for key, name in (("MPos", "mpos"), ("WPos", "wpos"), ("WCO", "wco")):
            if key in fields:
                out[name] = [float(v) for v in fields[key].split(",")]
        out["feed"] = float((fields.get("FS") or fields.get("F") or "0").split(",")[0])
    except ValueError:
        raise ValueError(f"not a GRBL status report: {line!r}") from None
    return out


class GrblController(SerialLine):
    """A GRBL controller on a serial port.

    Parameters
    ----------
    port : str
        Serial device path or pyserial URL.
    baudrate : int
    name : str
        Device name in messages.
    timeout : float
        Seconds to wait for the reply to one line.
    home_on_connect : bool
        Home (``$H``) on connect instead of only unlocking (``$X``) an alarm; the right choice
        after a hard-limit alarm or a reset while moving, when the position is lost.
    """

    #: How poll loops wait for the device (``Station.from_config(..., idle=...)`` replaces it).
    idle: Callable[[float], None] = staticmethod(time.sleep)

    def __init__(self, port: str, *, baudrate: int = 115200, name: str = "rail", timeout: float = 2.0,
                 home_on_connect: bool = False, idle: Callable[[float], None] | None = None):
        self.port_name, self.baudrate, self.name, self.timeout = port, int(baudrate), name, float(timeout)
        if idle is not None:
            self.idle = idle
        self.home_on_connect = bool(home_on_connect)
        self._ser = None
        self._lock = threading.RLock()
        self.build_info: list[str] = []
        self.settings: dict[str, float] = {}
        self.alarm: int | None = None
        self.wco: list[float] | None = None  # the last work coordinate offset reported
        self.last_status: dict | None = None  # the last ``?`` report, ``mpos`` completed

    # -- line I/O ----------------------------------------------------------------------------
    def connect(self, *, home: bool | None = None) -> None:
        if not self._open():
            return
        self.soft_reset()
        self.build_info = self.command("$I")
        self.settings = {k: float(v) for k, v in (ln.split("=", 1) for ln in self.command("$$") if "=" in ln)}
        if self.home_on_connect if home is None else home:
            self.home()

    def _note_alarm(self, line: str) -> None:
        self.alarm = int(line.split(":", 1)[1])
        log.warning("%s: ALARM:%d %s", self.name, self.alarm, ALARMS.get(self.alarm, ""))

    def alarm_fault(self, code: int) -> DeviceFault:
        """The :class:`DeviceFault` of alarm ``code`` (code ``ALARM:N``, the alarm's meaning in the message)."""
        return DeviceFault(self.name, f"ALARM:{code} {ALARMS.get(code, 'unknown alarm')}", code=f"ALARM:{code}")

    def command(self, line: str, *, timeout: float | None = None, idle: bool = False) -> list[str]:
        """Send one line; return the lines before its ``ok``.

        Raises
        ------
        DeviceError
            On ``error:N`` (the line was refused).
        DeviceFault
            On ``ALARM:N`` (the controller is locked until ``$X`` / ``$H``).
        DeviceTimeout
            When no ``ok`` / ``error`` / ``ALARM`` arrives within ``timeout``.

        ``idle=True``: the reply comes only when the controller is done (``$H``): wait with
        :attr:`idle` between reads.
        """
        with self._lock:
            self._write(line.encode("ascii") + b"\n")
            deadline = time.monotonic() + (timeout or self.timeout)
            lines: list[str] = []
            while True:
                reply = self._readline(deadline, idle=idle)
                if reply is None:
                    raise DeviceTimeout(self.name, f"no reply to {line!r} within {timeout or self.timeout:g} s")
                if reply == "ok":
                    return lines
                if reply.startswith("error:"):
                    code = int(reply.split(":", 1)[1])
                    raise DeviceError(self.name, f"{line!r} refused: error:{code} {ERRORS.get(code, '')}".rstrip())
                if reply.startswith("ALARM:"):
                    self._note_alarm(reply)
                    raise self.alarm_fault(self.alarm or 0)
                if reply.startswith("<") or reply.startswith("Grbl"):
                    continue  # a stray status report / welcome
                lines.append(reply)

    def status(self) -> dict:
        """The ``?`` report: ``state`` (Idle, Run, Hold, Alarm, Home...), ``mpos`` (deg), ``feed``.

        A report in work coordinates (``WPos``) gets ``mpos = wpos + wco`` with the last offset
        the controller reported; until it has reported one, ``?`` is asked again.

        Raises
        ------
        DeviceError
            When a controller reporting ``WPos`` sends no ``WCO`` in :data:`WCO_REPORTS_MAX` reports.
        """
        with self._lock:
            for _ in range(WCO_REPORTS_MAX):
                st = self._status_report()
                if "wco" in st:
                    self.wco = st["wco"]
                if "mpos" not in st and self.wco is not None:
                    st["mpos"] = [w + o for w, o in zip(st["wpos"], self.wco)]
                if "mpos" in st:
                    self.last_status = st
                    return st
            raise DeviceError(self.name, f"reports the work position (WPos, $10=0) but no work coordinate "
                                         f"offset (WCO) in {WCO_REPORTS_MAX} status reports")

    def _status_report(self) -> dict:
        self._write(b"?")
        deadline = time.monotonic() + self.timeout
        while True:
            reply = self._readline(deadline)
            if reply is None:
                raise DeviceTimeout(self.name, f"no status report within {self.timeout:g} s")
            if reply.startswith("ALARM:"):
                self._note_alarm(reply)
            elif reply.startswith("<"):
                return parse_status(reply)

    def soft_reset(self) -> None:
        """Ctrl-X: stop at once, flush; wait for the welcome banner."""
        with self._lock:
            self._ser.reset_input_buffer()
            self._write(b"\x18")
            self.wco = None  # learnt again from the next reports
            deadline = time.monotonic() + self.timeout
            while True:
                reply = self._readline(deadline)
                if reply is None:
                    raise DeviceTimeout(self.name, "no GRBL welcome after soft reset (is it a GRBL controller?)")
                if reply.startswith("ALARM:"):
                    self._note_alarm(reply)
                if reply.startswith("Grbl"):
                    break
            time.sleep(0.01)
            while (extra := self._readline(time.monotonic() + 0.02)) is not None:
                if "unlock" in extra:
                    self.alarm = self.alarm or 0

    def unlock(self) -> None:
        self.command("$X")
        self.alarm = None

    def home(self, *, timeout: float = 120.0) -> None:
        """``$H``; GRBL answers ``ok`` when homing is complete."""
        self.command("$H", timeout=timeout, idle=True)
        self.alarm = None

    # -- group moves (the axes' GroupMover) ----------------------------------------------------
    def at_rest(self) -> bool:
        """One ``?`` report: True when Idle; an Alarm raises :class:`DeviceFault` (the completion check)."""
        st = self.status()
        if st["state"] == "Alarm":
            raise self.alarm_fault(self.alarm or 0)
        return st["state"] == "Idle"

    def start_move(self, goals: Mapping[GrblAxis, str]) -> Callable[[], bool]:
        """Send each axis's motion line (:meth:`GrblAxis.goal`); return :meth:`at_rest`."""
        for line in goals.values():
            self.command(line)
        return self.at_rest

    def positions(self, axes: Sequence[GrblAxis]) -> dict[str, float]:
        """Machine position of each axis, degrees, from one ``?`` report."""
        mpos = self.status()["mpos"]
        return {a.name: mpos[a.index] for a in axes}

    def feed_hold(self) -> None:
        with self._lock:
            self._write(b"!")

    def resume(self) -> None:
        with self._lock:
            self._write(b"~")


class GrblAxis:
    """One rotary axis of a :class:`GrblController`, in degrees.

    Parameters
    ----------
    name : str
        Axis name (e.g. ``"rail"``).
    controller : GrblController
    letter : str
        GRBL axis letter (``X``, ``Y`` or ``Z``).
    limits : Limits
        Allowed angles, degrees; moves outside are refused before anything is sent.
    velocity_deg_s : float
        Feed of ``G1`` moves (sent as ``F`` in deg/min).
    accel_deg_s2 : float or None
        The acceleration the plan assumes; connect warns when the controller's ``$12N`` differs.
    """

    def __init__(self, name: str, controller: GrblController, letter: str = "X", *, limits: Limits,
                 velocity_deg_s: float = 30.0, accel_deg_s2: float | None = None, poll_s: float = 0.01):
        self.name, self.ctl, self.letter = name, controller, letter.upper()
        self.limits, self.velocity_deg_s, self.poll_s = limits, float(velocity_deg_s), poll_s
        self.accel_deg_s2 = None if accel_deg_s2 is None else float(accel_deg_s2)
        self.index = "XYZ".index(self.letter)  # in the controller's position lists

    @property
    def mover(self) -> GrblController:
        """The controller: it moves this axis together with its other axes."""
        return self.ctl

    def connect(self) -> None:
        self.ctl.connect()
        if self.ctl.alarm is not None:
            self.ctl.unlock()
        self.ctl.command("G90")
        rate, accel = self.ctl.settings.get(f"$11{self.index}"), self.ctl.settings.get(f"$12{self.index}")
        if rate is not None and rate / 60.0 < self.velocity_deg_s - 1e-9:
            log.warning("%s: controller max rate $11%d=%g deg/min caps the configured %g deg/s: moves take longer "
                        "than planned", self.name, self.index, rate, self.velocity_deg_s)
        want = self.accel_deg_s2
        if accel is not None and want is not None and abs(accel - want) > 1e-6 * max(1.0, want):
            log.warning("%s: controller acceleration $12%d=%g deg/s^2 differs from the configured %g: planned move "
                        "times will be off", self.name, self.index, accel, want)

    def close(self) -> None:
        """The controller is closed by its owner (the Station)."""

    def position(self) -> float:
        return self.ctl.status()["mpos"][self.index]

    def read(self) -> dict:
        st = self.ctl.status()
        return {"value": st["mpos"][self.index], "moving": st["state"] in ("Run", "Home", "Jog"),
                "state": st["state"], "alarm": self.ctl.alarm}

    def describe(self) -> dict:
        ver = next((ln for ln in self.ctl.build_info if ln.startswith("[VER:")), "")
        idx = self.index
        return {"model": "GRBL motion controller", "firmware": ver.strip("[]").removeprefix("VER:") or None,
                "units": "deg", "limits": self.limits.as_dict(), "letter": self.letter,
                "max_rate_deg_s": self.ctl.settings.get(f"$11{idx}", float("nan")) / 60.0,
                "accel_deg_s2": self.ctl.settings.get(f"$12{idx}"), "port": self.ctl.port_name}

    def move_line(self, value: float) -> str:
        """The G-code line for a move to machine position ``value`` deg (:class:`LimitError` outside limits)."""
        v = self.limits.check(value, device=self.name, what="target")
        return f"G53 G1 {self.letter}{v:.3f} F{self.velocity_deg_s * 60.0:.1f}"

    goal = move_line  # what the controller sends for a group move

    def wait_idle(self) -> float:
        """Poll ``?`` until Idle; return the position (deg) the Idle report gave. An Alarm raises
        :class:`DeviceFault`."""
        wait_until_done([self.ctl.at_rest], self.ctl.idle, longest=self.poll_s)
        assert self.ctl.last_status is not None  # at_rest read one
        return self.ctl.last_status["mpos"][self.index]

    def set(self, value: float, *, timeout: float | None = None) -> Status:
        """Move to ``value`` degrees; the Status finishes when the controller is Idle again."""
        try:
            line = self.move_line(value)
        except DeviceError as exc:
            return Status.failed(self.name, exc)

        def work(status):
            self.ctl.command(line)
            return self.wait_idle()

        return Status.run_in_thread(self.name, work, timeout=timeout or 120.0, stop=self.stop)

    def trigger(self) -> Status:
        return Status.finished(self.name, self.read())

    def stop(self) -> None:
        """Feed hold then soft reset (GRBL's way to stop without losing position at rest)."""
        try:
            self.ctl.feed_hold()
            time.sleep(0.05)
            self.ctl.soft_reset()
        except DeviceError as exc:
            log.warning("%s: stop failed: %s", self.name, exc)
