"""Whether a short Python script runs cleanly in a child process (a probe for what may crash this one).

Mitsuba's llvm variants abort the whole process, uncatchably, when Dr.Jit finds an old libLLVM
(LLVM 14-16 on Debian 12 die with ``Cannot select fminimum``): the simulator (:mod:`btfrig.sim.variants`)
and the BTF renderer (:mod:`btfrig.mitsuba.variants`) each try their own small render here first.
"""

from __future__ import annotations

import logging
import subprocess
import sys

log = logging.getLogger(__name__)

__all__ = ["script_runs"]


def script_runs(script: str, *, what: str, fallback: str, timeout_s: float = 120.0) -> bool:
    """True when ``python -c script`` exits 0 and its last output line is ``ok``.

    Parameters
    ----------
    script : str
        The Python source to run in a child process (same interpreter).
    what, fallback : str
        For the warning when it fails: what was probed, and what happens instead.
    timeout_s : float
        Wall-clock seconds before the probe counts as failed.
    """
    try:
        r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=timeout_s)
    except (subprocess.TimeoutExpired, OSError) as exc:
        log.warning("%s failed (%s); %s", what, exc, fallback)
        return False
    ok = r.returncode == 0 and r.stdout.strip().splitlines()[-1:] == ["ok"]
    if not ok:
        log.warning("%s failed (rc %s): %s; %s", what, r.returncode, r.stderr.strip().splitlines()[-1:] or "",
                    fallback)
    return ok
