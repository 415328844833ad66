"""The python-gphoto2 backend.

Without a camera its error handling runs against ``FakeGPhoto2``, a stand-in module (a mock of
the python-gphoto2 API, since neither the library nor a camera is present here). With
``--gphoto2-camera NAME`` the hardware test takes one real frame.
"""

import sys
import types

import pytest

from btfrig.rig.camera import CaptureFailed
from btfrig.rig.device import DeviceError
from btfrig.rig.gphoto import GPhotoCamera, nearest_choice, parse_shutter


class FakeGPhoto2Error(Exception):
    def __init__(self, code):
        super().__init__(f"[{code}] Unspecified error")
        self.code = code


class FakeWidget:
    def __init__(self, value, choices):
        self.value, self.choices = value, choices

    def count_choices(self):
        return len(self.choices)

    def get_choice(self, i):
        return self.choices[i]

    def get_value(self):
        return self.value

    def set_value(self, v):
        assert v in self.choices
        self.value = v


class FakeConfig:
    def __init__(self, widgets):
        self.widgets = widgets

    def get_child_by_name(self, key):
        if key not in self.widgets:
            raise FakeGPhoto2Error(-2)
        return self.widgets[key]


def fake_gphoto2(*, cameras, fail_capture=False, data=b"RAWDATA"):
    """A stand-in ``gphoto2`` module with the calls GPhotoCamera makes."""
    gp = types.ModuleType("gphoto2")
    gp.GPhoto2Error = FakeGPhoto2Error
    gp.GP_CAPTURE_IMAGE, gp.GP_FILE_TYPE_NORMAL = 0, 1
    state = {"set": [], "deleted": []}
    gp.state = state

    class PortInfoList:
        def load(self):
            pass

        def lookup_path(self, addr):
            return 0

        def __getitem__(self, i):
            return "port-info"

    class Camera:
        @staticmethod
        def autodetect():
            return list(cameras)

        def set_port_info(self, info):
            pass

        def init(self):
            pass

        def exit(self):
            pass

        def get_config(self):
            self.cfg = FakeConfig({"shutterspeed": FakeWidget("1/60", ["bulb", "1/250", "1/125", "1/60", "1/30",
                                                                     "0.5", "1"]),
                                   "iso": FakeWidget("100", ["Auto", "100", "200", "400", "800"]),
                                   "serialnumber": FakeWidget("12345", []),
                                   "cameramodel": FakeWidget("Nikon D850", [])})
            return self.cfg

        def set_config(self, cfg):
            state["set"].append((cfg.widgets["shutterspeed"].value, cfg.widgets["iso"].value))

        def capture(self, kind):
            if fail_capture:
                raise FakeGPhoto2Error(-110)
            return types.SimpleNamespace(folder="/store_00010001/DCIM/100NIKON", name="DSC_0001.NEF")

        def file_get(self, folder, name, kind):
            return types.SimpleNamespace(get_data_and_size=lambda: data)

        def file_delete(self, folder, name):
            state["deleted"].append(name)

    gp.Camera, gp.PortInfoList = Camera, PortInfoList
    return gp


def test_choice_parsing():
    assert parse_shutter("1/125") == 1 / 125 and parse_shutter("2s") == 2.0 and parse_shutter("bulb") is None
    assert nearest_choice(0.01, ["1/250", "1/125", "1/60"], parse_shutter) == "1/125"
    with pytest.raises(ValueError, match="no usable choice"):
        nearest_choice(1.0, ["bulb"], parse_shutter)


def test_gphoto2_missing(monkeypatch):
    monkeypatch.setitem(sys.modules, "gphoto2", None)  # import gphoto2 -> ImportError
    with pytest.raises(DeviceError, match=r"camera: python-gphoto2 is not installed \(pip install 'btfrig\[gphoto2\]'"):
        GPhotoCamera().connect()


def test_no_camera_and_wrong_model(monkeypatch):
    monkeypatch.setitem(sys.modules, "gphoto2", fake_gphoto2(cameras=[]))
    with pytest.raises(DeviceError, match=r"camera: no camera found by gphoto2 \(connected: none\)"):
        GPhotoCamera().connect()
    monkeypatch.setitem(sys.modules, "gphoto2", fake_gphoto2(cameras=[("Nikon DSC D850", "usb:001,004")]))
    with pytest.raises(DeviceError, match=r"no camera matching 'Canon' found by gphoto2 "
                                          r"\(connected: Nikon DSC D850\)"):
        GPhotoCamera(model="Canon").connect()


def test_capture_sets_nearest_exposure_and_writes_atomically(monkeypatch, tmp_path):
    gp = fake_gphoto2(cameras=[("Nikon DSC D850", "usb:001,004")])
    monkeypatch.setitem(sys.modules, "gphoto2", gp)
    cam = GPhotoCamera(model="D850", base_iso=100.0)
    cam.connect()
    assert cam.describe()["model"] == "Nikon D850" and cam.describe()["serial"] == "12345"
    info = cam.capture(0.009, 2.0, tmp_path / "s.nef").wait(5.0)
    assert (tmp_path / "s.nef").read_bytes() == b"RAWDATA" and info["bytes"] == 7
    assert gp.state["set"] == [("1/125", "200")] and gp.state["deleted"] == ["DSC_0001.NEF"]
    cam.close()


def test_capture_error(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "gphoto2", fake_gphoto2(cameras=[("Cam", "usb:1")], fail_capture=True))
    cam = GPhotoCamera()
    cam.connect()
    with pytest.raises(CaptureFailed, match=r"camera: capture failed: \[-110\]"):
        cam.capture(0.01, 1.0, tmp_path / "x.nef").wait(5.0)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.hardware
def test_real_camera_capture(request, tmp_path):
    name = request.config.getoption("--gphoto2-camera")
    if not name:
        pytest.skip("no camera named (pytest --gphoto2-camera NAME)")
    cam = GPhotoCamera(model=name)
    cam.connect()
    try:
        info = cam.capture(0.01, 1.0, tmp_path / "real.raw").wait(120.0)
        assert info["bytes"] > 100_000
    finally:
        cam.close()
