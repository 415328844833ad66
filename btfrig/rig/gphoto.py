"""Tethered DSLR / mirrorless capture through python-gphoto2 (optional: ``pip install 'btfrig[gphoto2]'``).

``gphoto2`` is imported only when a :class:`GPhotoCamera` connects, so btfrig works without it.
A capture sets ``shutterspeed`` and ``iso`` to the nearest choices the camera offers, triggers,
downloads the raw file from the camera into ``dest_path`` atomically, and deletes it on the card.
Errors: python-gphoto2 missing or no camera -> :class:`~btfrig.rig.device.DeviceError`; a failed
trigger / download -> :class:`~btfrig.rig.camera.CaptureFailed`; no space -> ``DiskFull``.
"""

from __future__ import annotations

import logging
import re
import threading
from fractions import Fraction

from btfrig.rig.camera import Camera, CaptureFailed
from btfrig.rig.device import DeviceError

log = logging.getLogger(__name__)

__all__ = ["GPhotoCamera", "import_gphoto2", "nearest_choice", "parse_shutter"]


def import_gphoto2():
    """The ``gphoto2`` module, or a DeviceError saying how to install it."""
    try:
        import gphoto2
    except ImportError as exc:
        raise DeviceError("camera", "python-gphoto2 is not installed (pip install 'btfrig[gphoto2]'; "
                                    f"it needs libgphoto2): {exc}") from exc
    return gphoto2


def parse_shutter(choice: str) -> float | None:
    """Seconds of a gphoto2 ``shutterspeed`` choice (``"1/125"``, ``"0.5"``, ``"2s"``); None for bulb etc."""
    text = choice.strip().lower().removesuffix("s").strip()
    if not re.fullmatch(r"\d+(\.\d+)?(/\d+)?", text):
        return None
    return float(Fraction(text))


def nearest_choice(value: float, choices: list[str], parse) -> str:
    """The choice whose parsed value is nearest ``value`` in log scale."""
    import math

    best, best_d = None, math.inf
    for c in choices:
        v = parse(c)
        if v is None or v <= 0:
            continue
        d = abs(math.log(v / value))
        if d < best_d:
            best, best_d = c, d
    if best is None:
        raise ValueError(f"no usable choice among {choices}")
    return best


def _iso(choice: str) -> float | None:
    return float(choice) if choice.strip().isdigit() else None


class GPhotoCamera(Camera):
    """A camera tethered over USB, driven by libgphoto2.

    Parameters
    ----------
    name : str
        Device name.
    model : str, optional
        Substring of the camera's model as gphoto2 lists it (``gphoto2 --auto-detect``);
        default: the only camera connected.
    base_iso : float
        ISO of gain 1.0.
    """

    def __init__(self, name: str = "camera", *, model: str | None = None, base_iso: float = 100.0, **options):
        self.name, self.model, self.base_iso, self.options = name, model, float(base_iso), options
        self._gp = None
        self._camera = None
        self._lock = threading.Lock()
        self._summary: dict[str, str] = {}

    def _error(self, exc, what: str) -> CaptureFailed:
        return CaptureFailed(self.name, f"{what}: {exc}")

    def connect(self) -> None:
        if self._camera is not None:
            return
        gp = import_gphoto2()
        try:
            found = list(gp.Camera.autodetect())
        except gp.GPhoto2Error as exc:
            raise DeviceError(self.name, f"camera detection failed: {exc}") from exc
        matches = [(n, addr) for n, addr in found if self.model is None or self.model.lower() in n.lower()]
        if not matches:
            seen = ", ".join(n for n, _ in found) or "none"
            want = f" matching {self.model!r}" if self.model else ""
            raise DeviceError(self.name, f"no camera{want} found by gphoto2 (connected: {seen})")
        if len(matches) > 1 and self.model is None:
            raise DeviceError(self.name, f"several cameras connected ({[n for n, _ in matches]}): name one")
        model, addr = matches[0]
        cam = gp.Camera()
        try:
            ports = gp.PortInfoList()
            ports.load()
            cam.set_port_info(ports[ports.lookup_path(addr)])
            cam.init()
        except gp.GPhoto2Error as exc:
            raise DeviceError(self.name, f"cannot open {model} at {addr}: {exc}") from exc
        self._gp, self._camera = gp, cam
        self._summary = {"model": model, "port": addr}
        try:
            cfg = cam.get_config()
            for key in ("serialnumber", "eosserialnumber", "cameramodel", "deviceversion", "imageformat"):
                w = _child(cfg, key)
                if w is not None:
                    self._summary[key] = str(w.get_value())
        except gp.GPhoto2Error:
            pass

    def close(self) -> None:
        if self._camera is not None:
            try:
                self._camera.exit()
            finally:
                self._camera = None

    def describe(self) -> dict:
        s = self._summary
        return {"model": s.get("cameramodel") or s.get("model") or self.model, "firmware": s.get("deviceversion"),
                "serial": s.get("serialnumber") or s.get("eosserialnumber"), "resolution": [],
                "raw_format": s.get("imageformat") or "camera raw", "port": s.get("port")}

    def _set(self, cfg, key: str, value: float, parse) -> str | None:
        w = _child(cfg, key)
        if w is None:
            return None
        choices = [w.get_choice(i) for i in range(w.count_choices())]
        choice = nearest_choice(value, choices, parse)
        w.set_value(choice)
        return choice

    def _capture_bytes(self, exposure_s: float, gain: float) -> bytes:
        if self._camera is None:
            raise CaptureFailed(self.name, "not connected")
        gp = self._gp
        with self._lock:
            try:
                cfg = self._camera.get_config()
                shutter = self._set(cfg, "shutterspeed", exposure_s, parse_shutter)
                iso = self._set(cfg, "iso", self.base_iso * gain, _iso)
                self._camera.set_config(cfg)
                log.debug("%s: shutterspeed %s, iso %s", self.name, shutter, iso)
            except (gp.GPhoto2Error, ValueError) as exc:
                raise self._error(exc, "cannot set exposure") from exc
            try:
                path = self._camera.capture(gp.GP_CAPTURE_IMAGE)
                cf = self._camera.file_get(path.folder, path.name, gp.GP_FILE_TYPE_NORMAL)
                data = bytes(memoryview(cf.get_data_and_size()))
            except gp.GPhoto2Error as exc:
                raise self._error(exc, "capture failed") from exc
            try:
                self._camera.file_delete(path.folder, path.name)
            except gp.GPhoto2Error as exc:
                log.warning("%s: could not delete %s/%s on the camera: %s", self.name, path.folder, path.name, exc)
            if not data:
                raise CaptureFailed(self.name, f"camera returned an empty file for {path.name}")
            return data


def _child(cfg, key):
    try:
        return cfg.get_child_by_name(key)
    except Exception:  # gphoto2.GPhoto2Error: no such setting on this camera
        return None
