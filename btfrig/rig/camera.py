"""The camera interface: every backend (python-gphoto2, the Mitsuba simulator, stand-ins) implements it.

A capture writes one raw frame to ``dest_path`` atomically (temporary name next to it, fsync,
rename; see :mod:`btfrig.fileio`), so a file that exists under its final name is always complete.
The acquisition engine writes the journal's ``shot`` record only after the capture Status is done.

Subclasses implement :meth:`Camera._capture_bytes` (return the raw file's bytes) or override
:meth:`Camera.capture` when they can stream to disk themselves (then use :func:`finish_frame`).
"""

from __future__ import annotations

import errno
import logging
import time
from pathlib import Path
from typing import Callable, Mapping, Sequence

from btfrig.fileio import atomic_write, sha256_file
from btfrig.rig.device import DeviceError, Limits, Status

log = logging.getLogger(__name__)

__all__ = ["Camera", "CameraSelector", "CaptureFailed", "DiskFull", "finish_frame", "write_frame"]


class CaptureFailed(DeviceError):
    """The camera did not deliver a frame (trigger error, transfer error, timeout)."""

    kind = "capture_failed"


class DiskFull(DeviceError):
    """The frame could not be stored: no space left on the destination file system."""

    kind = "disk_full"


def write_frame(dest_path, data: bytes, *, device: str) -> dict:
    """Write ``data`` to ``dest_path`` atomically and return :func:`finish_frame` info.

    Raises
    ------
    DiskFull
        On ENOSPC / EDQUOT (the temporary file is removed, ``dest_path`` untouched).
    CaptureFailed
        On any other OS error while writing.
    """
    dest = Path(dest_path)
    try:
        with atomic_write(dest, "wb") as f:
            f.write(data)
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise DiskFull(device, f"no space left writing {dest}") from exc
        raise CaptureFailed(device, f"cannot write {dest}: {exc.strerror or exc}") from exc
    return finish_frame(dest)


def finish_frame(dest_path, **extra) -> dict:
    """File info reported by a capture: ``path``, ``bytes``, ``sha256``, ``time`` (unix s) + ``extra``."""
    p = Path(dest_path)
    info = {"path": str(p), "bytes": p.stat().st_size, "sha256": sha256_file(p), "time": time.time()}
    info.update(extra)
    return info


class Camera:
    """Base class of camera backends.

    A camera is :class:`~btfrig.rig.device.Readable`, :class:`~btfrig.rig.device.Stoppable` and
    :class:`~btfrig.rig.device.Connectable`, and captures (:meth:`capture`); it has no set-point,
    so it is not :class:`~btfrig.rig.device.Movable`.

    Attributes
    ----------
    name : str
        Device name (``"camera"`` by default).
    exposure_limits : Limits
        Allowed exposure times, seconds.
    gain_limits : Limits
        Allowed gains (linear multiplier; 1.0 = base ISO).
    """

    name = "camera"
    exposure_limits = Limits(1e-5, 60.0, "s")
    gain_limits = Limits(1.0, 64.0, "x")
    #: Which of several cameras captures (multi-camera rigs such as a dome; 0 otherwise).
    selected_index = 0

    def select(self, index: int) -> None:
        """Make camera ``index`` the one that captures (multi-camera backends override this)."""
        self.selected_index = int(index)

    def connect(self) -> None:
        """Open the connection to the camera (no-op by default)."""

    def close(self) -> None:
        """Release the camera (no-op by default)."""

    def describe(self) -> dict:
        """``model``, ``serial``, ``resolution`` [width, height], ``raw_format`` (e.g. "DNG"), limits."""
        raise NotImplementedError

    def read(self) -> dict:
        return {"value": None}

    def stop(self) -> None:
        """Abort a capture in progress where the backend can (no-op by default)."""

    def _capture_bytes(self, exposure_s: float, gain: float) -> bytes:
        """Expose and return the raw file's bytes (backends implement this)."""
        raise NotImplementedError

    def _check_request(self, exposure_s, gain, dest_path) -> tuple[float, float, Path]:
        """Validated ``(exposure_s, gain, dest)`` of a capture, before anything is triggered.

        Raises :class:`~btfrig.rig.device.LimitError` for out-of-range values and
        :class:`CaptureFailed` when the destination directory does not exist."""
        exposure_s = self.exposure_limits.check(exposure_s, device=self.name, what="exposure")
        gain = self.gain_limits.check(gain, device=self.name, what="gain")
        dest = Path(dest_path)
        if not dest.parent.is_dir():
            raise CaptureFailed(self.name, f"directory {dest.parent} does not exist")
        return exposure_s, gain, dest

    def capture(self, exposure_s: float, gain: float, dest_path, *, timeout: float | None = None) -> Status:
        """Take one raw frame and write it atomically to ``dest_path``.

        Parameters
        ----------
        exposure_s : float
            Exposure time, seconds, within :attr:`exposure_limits`.
        gain : float
            Linear gain (1.0 = base ISO), within :attr:`gain_limits`.
        dest_path : path-like
            Final file name; its directory must exist.

        Returns
        -------
        Status
            Its result is the file info dict (``path``, ``bytes``, ``sha256``, ``time``,
            ``exposure_s``, ``gain``). Fails with :class:`CaptureFailed` or :class:`DiskFull`.
            Out-of-range values fail at once with :class:`~btfrig.rig.device.LimitError`.
        """
        try:
            exposure_s, gain, dest = self._check_request(exposure_s, gain, dest_path)
        except DeviceError as exc:
            return Status.failed(self.name, exc)

        def work(status):
            data = self._capture_bytes(exposure_s, gain)
            info = write_frame(dest, data, device=self.name)
            info.update(exposure_s=exposure_s, gain=gain)
            log.debug("%s: captured %s (%d bytes)", self.name, dest, info["bytes"])
            return info

        return Status.run_in_thread(self.name, work, timeout=timeout or exposure_s + 60.0, stop=self.stop)


class CameraSelector:
    """A selector axis choosing which camera of a multi-camera backend captures (a Device; its
    own :class:`~btfrig.rig.device.GroupMover`, selecting is immediate).

    Parameters
    ----------
    name : str
        Axis name.
    camera : Camera
    count : int
        Number of cameras; positions are 0..count-1.
    """

    def __init__(self, name: str, camera: Camera, count: int):
        self.name, self.camera, self.count = name, camera, int(count)
        self.limits = Limits(0.0, float(self.count - 1))

    def check_index(self, value) -> int:
        """``value`` as an index, or :class:`LimitError` (nothing is selected)."""
        return self.limits.check_index(value, device=self.name)

    goal = check_index

    @property
    def mover(self) -> CameraSelector:
        return self

    def start_move(self, goals: Mapping[CameraSelector, int]) -> Callable[[], bool]:
        for sel, index in goals.items():
            sel.camera.select(index)
        return lambda: True

    def positions(self, axes: Sequence[CameraSelector]) -> dict[str, int]:
        return {a.name: a.position() for a in axes}

    def connect(self) -> None:
        """The camera is connected by its owner (the Station)."""

    def close(self) -> None:
        pass

    def position(self) -> int:
        return int(self.camera.selected_index)

    def read(self) -> dict:
        return {"value": self.position()}

    def describe(self) -> dict:
        d = self.camera.describe()
        return {"model": d.get("model"), "firmware": d.get("firmware"), "units": "index",
                "limits": self.limits.as_dict(), "count": self.count}

    def set(self, value) -> Status:
        try:
            self.camera.select(self.check_index(value))
        except DeviceError as exc:
            return Status.failed(self.name, exc)
        return Status.finished(self.name, self.position())

    def trigger(self) -> Status:
        return Status.finished(self.name, self.read())

    def stop(self) -> None:
        pass
