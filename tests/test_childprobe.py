"""The child-process probe behind both Mitsuba variant choices (a crash there must not end this process)."""

import logging

from btfrig.childprobe import script_runs


def test_a_clean_script_passes_and_a_crashing_or_slow_one_fails_with_a_warning(caplog):
    assert script_runs("print('ok')", what="probe", fallback="plan B")
    with caplog.at_level(logging.WARNING, logger="btfrig.childprobe"):
        assert not script_runs("import os, signal; os.kill(os.getpid(), signal.SIGABRT)", what="probe",
                               fallback="plan B")
        assert not script_runs("print('not ok')", what="probe", fallback="plan B")
        assert not script_runs("import time; time.sleep(5); print('ok')", what="probe", fallback="plan B",
                               timeout_s=0.5)
    msgs = [r.getMessage() for r in caplog.records]
    assert len(msgs) == 3 and all(m.startswith("probe failed") and m.endswith("plan B") for m in msgs), msgs
