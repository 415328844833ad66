"""A stand-in camera for the simulated rig, for tests that need the capture path without Mitsuba.

It renders nothing: it writes a small but valid Bayer DNG (RGGB, 12 bit, readable by rawpy)
whose flat level follows exposure, gain, lamp state and target, so the capture path (timing on
the sim clock, atomic file writing, faults, journal) can be exercised without Mitsuba. Its frames
carry no geometry and are not for postprocessing.
"""

from __future__ import annotations

import io
import logging

import numpy as np

from btfrig.rig.camera import Camera, CaptureFailed, DiskFull
from btfrig.rig.device import Limits, Status

log = logging.getLogger(__name__)

__all__ = ["StandInCamera", "dng_bytes"]

_TARGET_LEVEL = {"sample": 0.3, "white": 0.9, "chart": 0.5, "geocal": 0.5}


def dng_bytes(raw: np.ndarray, *, black: int = 256, white: int = 4095, model: str = "btfrig stand-in") -> bytes:
    """A minimal CFA DNG (RGGB) of ``raw`` (uint16, H x W, even sizes)."""
    import tifffile

    raw = np.ascontiguousarray(raw, dtype=np.uint16)
    tags = [
        (33421, "H", 2, (2, 2), True),  # CFARepeatPatternDim
        (33422, "B", 4, (0, 1, 1, 2), True),  # CFAPattern RGGB
        (50706, "B", 4, (1, 4, 0, 0), True),  # DNGVersion
        (50708, "s", 0, model, True),  # UniqueCameraModel
        (50714, "H", 1, black, True),  # BlackLevel
        (50717, "H", 1, white, True),  # WhiteLevel
        (50721, "2i", 9, (10000, 10000, 0, 10000, 0, 10000, 0, 10000, 10000, 10000, 0, 10000,
                          0, 10000, 0, 10000, 10000, 10000), True),  # ColorMatrix1 (identity)
        (50728, "2I", 3, (1, 1, 1, 1, 1, 1), True),  # AsShotNeutral
    ]
    buf = io.BytesIO()
    tifffile.imwrite(buf, raw, photometric=32803, extratags=tags, subfiletype=0)
    return buf.getvalue()


class StandInCamera(Camera):
    """Writes small flat DNG frames (a stand-in for the Mitsuba camera; see the module docstring).

    Parameters
    ----------
    config : Config or dict
    sim_rig : SimRig
    clock : SimClock
        Exposure plus ``camera.transfer_time_s`` are slept on this clock.
    faults : FaultPlan
        Kinds ``capture_error``, ``disk_full``, ``timeout``, ``corrupt_file`` for device ``camera``.
    """

    def __init__(self, config, *, sim_rig, clock, faults, name: str = "camera", width: int = 64, height: int = 48):
        self.name, self.sim_rig, self.clock, self.faults = name, sim_rig, clock, faults
        cam = {}
        try:
            cam = config.section("camera") if hasattr(config, "section") else dict(config.get("camera") or {})
        except ValueError:
            pass
        self.transfer_s = float(cam.get("transfer_time_s", 0.0))
        if cam.get("exposure_range_s"):
            self.exposure_limits = Limits(*map(float, cam["exposure_range_s"]), "s")
        if cam.get("gain_range"):
            self.gain_limits = Limits(*map(float, cam["gain_range"]), "x")
        self.width, self.height = width, height
        self._rng = np.random.default_rng(getattr(sim_rig, "seed", 0))

    def describe(self) -> dict:
        return {"model": "btfrig stand-in camera (no rendering)", "serial": "STANDIN", "firmware": None,
                "resolution": [self.width, self.height], "raw_format": "DNG",
                "limits": {"exposure_s": self.exposure_limits.as_dict(), "gain": self.gain_limits.as_dict()}}

    def capture(self, exposure_s, gain, dest_path, *, timeout=None) -> Status:
        kinds = self.faults.tick("camera")  # camera faults name the device "camera" (as SimCamera)
        if "capture_error" in kinds:
            return Status.failed(self.name, CaptureFailed(self.name, "camera reported a capture error (injected)"))
        if "disk_full" in kinds:
            return Status.failed(self.name, DiskFull(self.name, f"no space left writing {dest_path} (injected)"))
        self._kinds = kinds
        return super().capture(exposure_s, gain, dest_path, timeout=timeout)

    def _capture_bytes(self, exposure_s: float, gain: float) -> bytes:
        kinds = getattr(self, "_kinds", set())
        self.clock.sleep(exposure_s + self.transfer_s)
        if "timeout" in kinds:
            raise CaptureFailed(self.name, "no image from the camera (injected timeout)")
        lit = self.sim_rig.lamp_lit() if self.sim_rig is not None else True
        level = _TARGET_LEVEL.get(getattr(self.sim_rig, "target", "sample"), 0.3) * (1.0 if lit else 0.0)
        signal = np.clip(level * exposure_s / 0.01 * gain, 0.0, 1.0) * (4095 - 256)
        raw = 256 + signal + self._rng.normal(0.0, 3.0, (self.height, self.width))
        data = dng_bytes(np.clip(np.round(raw), 0, 4095).astype(np.uint16))
        if "corrupt_file" in kinds:
            data = data[: len(data) // 2]
        return data

