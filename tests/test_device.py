"""The device interface: Status, Limits, errors."""

import pickle
import threading
import time

import pytest

from btfrig.rig.device import (AndStatus, Device, DeviceError, DeviceFault, DeviceTimeout, InvalidState, LimitError,
                               Limits, Movable, Readable, Status, Stoppable, Triggerable, wait_all, wait_until_done)


def test_status_success_result_and_callbacks():
    st = Status("pos1")
    seen, progress = [], []
    st.add_callback(lambda s: seen.append(s.success))
    st.add_progress_callback(progress.append)
    assert not st.done and st.result is None
    st.report_progress(0.5)
    st.report_progress(2.0)  # clamped
    st.set_finished({"value": 3.0})
    with pytest.raises(InvalidState, match="already"):  # a Status completes once: a second report is a bug
        st.set_exception(RuntimeError("late"))
    with pytest.raises(InvalidState):
        st.set_finished(None)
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
    assert st.done and not st.success and isinstance(st.exception, DeviceTimeout)  # failed itself


def test_status_fails_itself_on_timeout_and_stops_its_device_first():
    events = []
    st = Status("rail", timeout=0.05, stop=lambda: events.append(("stop", st.done)))
    st.add_callback(lambda s: events.append(("callback", type(s.exception).__name__)))
    time.sleep(0.3)  # nobody waits: the Status fails on its own
    assert st.done and not st.success and st.exception.kind == "timeout"
    assert events == [("stop", False), ("callback", "DeviceTimeout")]  # stopped before anyone learns of it
    st.set_finished(1.0)  # the driver's late report: accepted once, ignored
    assert isinstance(st.exception, DeviceTimeout) and st.result is None
    with pytest.raises(InvalidState):
        st.set_finished(2.0)


def test_status_wait_shorter_than_its_timeout_leaves_it_running():
    st = Status("pos1", timeout=5.0, stop=lambda: pytest.fail("stopped"))
    with pytest.raises(DeviceTimeout, match="within 0.01 s"):
        st.wait(0.01)
    assert not st.done
    st.set_finished(4.0)
    assert st.wait(0) == 4.0


def test_run_in_thread_times_out_and_stops():
    gate, stopped = threading.Event(), []

    def work(status):
        gate.wait(5.0)  # a move that ends only when stopped
        return "late"

    st = Status.run_in_thread("pos1", work, timeout=0.05, stop=lambda: (stopped.append(1), gate.set()))
    with pytest.raises(DeviceTimeout, match="pos1: operation not finished within 0.05 s"):
        st.wait(2.0)
    assert stopped == [1] and st.result is None


def test_and_status_composes():
    a, b, c = Status("a"), Status("b"), Status("c")
    both = a & b & c
    assert isinstance(both, AndStatus) and a in both and c in both and not both.done
    seen = []
    both.add_callback(lambda s: seen.append(s.success))
    a.set_finished(1)
    c.set_finished(3)
    assert not both.done
    b.set_finished(2)
    assert both.wait(0) == [1, 2, 3] and seen == [True]
    x, y = Status("x"), Status("y")
    either = x & y
    y.set_exception(DeviceFault("y", "overload"))  # fails at once, without waiting for x
    with pytest.raises(DeviceFault, match="y: overload"):
        either.wait(0)
    x.set_finished()
    assert not either.success
    assert (Status.finished("p", 1) & Status.finished("q", 2)).wait(0) == [1, 2]


def test_wait_until_done_polls_each_check_until_true():
    calls, sleeps = {"a": 0, "b": 0}, []

    def check(name, n):
        def f():
            calls[name] += 1
            return calls[name] >= n
        return f

    wait_until_done([check("a", 1), check("b", 3)], sleeps.append, longest=0.002)
    assert calls == {"a": 1, "b": 3} and sleeps == [0.0005, 0.001]

    def alarm():
        raise DeviceFault("rail", "ALARM:1")

    with pytest.raises(DeviceFault):
        wait_until_done([alarm], sleeps.append)


def test_fault_kinds_are_class_attributes():
    from btfrig.errors import BtfrigError
    from btfrig.rig.camera import CaptureFailed, DiskFull

    kinds = {cls.__name__: cls("d", "m").kind for cls in (DeviceError, DeviceTimeout, DeviceFault, LimitError,
                                                          CaptureFailed, DiskFull)}
    assert kinds == {"DeviceError": "device_error", "DeviceTimeout": "timeout", "DeviceFault": "device_fault",
                     "LimitError": "limit", "CaptureFailed": "capture_failed", "DiskFull": "disk_full"}
    assert isinstance(DeviceFault("d", "m"), BtfrigError)


def test_small_protocols_camera_is_not_movable():
    from btfrig.rig.camera import Camera, CameraSelector

    cam = Camera()
    assert isinstance(cam, Readable) and isinstance(cam, Stoppable)
    assert not isinstance(cam, Movable) and not isinstance(cam, Triggerable) and not hasattr(cam, "set")
    sel = CameraSelector("camera_sel", cam, 3)
    assert isinstance(sel, Device) and sel.set(2).wait(0) == 2 and cam.selected_index == 2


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
