"""The device interface: Status, Limits, errors."""

import pickle
import threading
import time

import pytest

from btfrig.rig.device import DeviceError, DeviceFault, DeviceTimeout, LimitError, Limits, Status, wait_all


def test_status_success_result_and_callbacks():
    st = Status("pos1")
    seen, progress = [], []
    st.add_callback(lambda s: seen.append(s.success))
    st.add_progress_callback(progress.append)
    assert not st.done and st.result is None
    st.report_progress(0.5)
    st.report_progress(2.0)  # clamped
    st.set_finished({"value": 3.0})
    st.set_exception(RuntimeError("late"))  # ignored: a Status completes once
    assert st.done and st.success and st.exception is None
    assert st.wait(0.1) == {"value": 3.0}
    assert seen == [True] and progress == [0.5, 1.0]
    late = []
    st.add_callback(late.append)  # already done: called at once
    assert late == [st]


def test_status_failure_reraises():
    st = Status.failed("rail", DeviceFault("rail", "ALARM:1 hard limit", code="ALARM:1"))
    assert st.done and not st.success
    with pytest.raises(DeviceFault, match="rail: ALARM:1") as e:
        st.wait()
    assert e.value.code == "ALARM:1" and e.value.device == "rail"


def test_status_wait_timeout_raises_device_timeout():
    st = Status("lamp", timeout=0.05)
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match="lamp: operation not finished within 0.05 s"):
        st.wait()
    assert time.monotonic() - t0 < 1.0


def test_run_in_thread_and_wait_all():
    gate = threading.Event()
    a = Status.run_in_thread("a", lambda s: (gate.wait(1.0), 1)[1])
    b = Status.run_in_thread("b", lambda s: (_ for _ in ()).throw(DeviceError("b", "broken")))
    assert not a.done
    gate.set()
    with pytest.raises(DeviceError, match="b: broken"):
        wait_all([a, b], timeout=2.0)
    assert a.wait() == 1  # wait_all waited for all, not just until the first failure


def test_limits_refuse_outside_and_nonfinite():
    lim = Limits(-10.0, 180.0, "deg")
    assert lim.check(180.0, device="tilt") == 180.0
    with pytest.raises(LimitError, match=r"tilt: goal 181 deg outside limits \[-10, 180\] deg"):
        lim.check(181, device="tilt", what="goal")
    with pytest.raises(LimitError):
        lim.check(float("nan"), device="tilt")
    assert isinstance(LimitError("x", "y"), ValueError)
    with pytest.raises(ValueError):
        Limits(1.0, 0.0)


def test_errors_pickle_and_format():
    for exc in (DeviceError("lamp", "m"), DeviceTimeout("lamp", "t"), DeviceFault("lamp", "f", code=-300)):
        back = pickle.loads(pickle.dumps(exc))
        assert type(back) is type(exc) and str(back) == str(exc)
    assert pickle.loads(pickle.dumps(DeviceFault("lamp", "f", code=-300))).code == -300


def test_docstring_examples():
    import doctest

    from btfrig.rig import device
    from btfrig.sim import clock, profile, servo_packet

    for mod in (device, clock, profile, servo_packet):
        assert doctest.testmod(mod).failed == 0, mod.__name__
