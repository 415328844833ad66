"""Worker-side units of a batch: one shot into one stack chunk, one view slot into its PCA.

Each task writes its output first and its completion marker (a small JSON file, written
atomically) second; the marker holds the SHA-256 of what was written, so a restarted batch
can verify a finished unit by reading it back instead of trusting that a file exists.

Shot processors
---------------
A processor turns the raw frames of one planned shot into a normtexture; the interface and
:class:`ShotResult` belong to postprocessing (:mod:`btfrig.postprocess.result`)::

    prepare(run_dir) -> calib                       # once per run (white, dark, chart, geometry)
    grid(run_dir, calib) -> dict(resolution=(H, W), pixels_per_mm=float, colour_space=str)
    process_shot(run_dir, shot, calib) -> ShotResult

``shot`` is the plan entry (``shot``, ``role``, ``view_index``, ``light_index``, ...) plus
``frames``: its verified ``shot`` records (one per exposure, each with an absolute ``path``).
:data:`PROCESSORS` maps names to factories; ``"module:attr"`` imports one.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import json
import logging
from pathlib import Path

import numpy as np

from btfrig.errors import ConfigError
from btfrig.fileio import atomic_write_bytes
from btfrig.postprocess.result import ShotResult

log = logging.getLogger(__name__)

__all__ = ["ShotResult", "StandInRawProcessor", "PROCESSORS", "get_processor", "shot_marker_path",
           "run_shot", "verify_shot", "run_slot", "verify_slot", "array_sha"]


class StandInRawProcessor:
    """STAND-IN for the real postprocessing: decode and demosaic the DNG, scale raw DN to [0, 1]
    of the sensor range, average the exposures and resample to ``resolution`` x ``resolution``.

    No registration, no white reference, no colour calibration: the frame *is* taken as the
    texture. Used by the batch tests and benchmarks (whose synthetic frames are textures) and
    when ``--processor standin`` is asked for; not a measurement pipeline.
    """

    name = "standin"

    def __init__(self, resolution: int = 16):
        self.resolution = int(resolution)

    def prepare(self, run_dir):
        return {"resolution": self.resolution}

    def grid(self, run_dir, calib):
        r = calib["resolution"]
        return {"resolution": (r, r), "pixels_per_mm": r / 100.0, "colour_space": "linear sRGB (D65)"}

    def process_shot(self, run_dir, shot, calib) -> ShotResult:
        import cv2

        from btfrig.postprocess.raw import decode_raw

        r = calib["resolution"]
        acc, sat = None, None
        for fr in shot["frames"]:
            raw = decode_raw(fr["path"])
            img = raw.rgb / (raw.white_level - raw.black_level)
            acc = img if acc is None else acc + img
            sat = raw.saturated if sat is None else sat | raw.saturated
        tex = cv2.resize(acc / len(shot["frames"]), (r, r), interpolation=cv2.INTER_AREA)
        valid = cv2.resize((~sat).astype(np.float32), (r, r), interpolation=cv2.INTER_AREA) > 0.999
        fr = shot["frames"][0]
        return ShotResult(np.clip(tex, 0, None).astype(np.float32), valid, np.asarray(fr["view_dir"], float),
                          np.asarray(fr["light_dir"], float), ok=True)


PROCESSORS = {"standin": StandInRawProcessor}


def get_processor(spec="auto", **options):
    """A shot processor by name (:data:`PROCESSORS`), ``"module:attr"`` or ``"auto"``.

    ``"auto"`` is the real postprocessing (``btfrig.postprocess.pipeline.ShotProcessor``).
    """
    if spec == "auto":
        from btfrig.postprocess.pipeline import ShotProcessor
        from btfrig.rig.kinematics import PosePrior

        # grazing views register from the commanded pose through the run's rig, as `btfrig postprocess` does
        return ShotProcessor(**{"pose_prior_for": PosePrior.from_config, **options})
    if spec in PROCESSORS:
        return PROCESSORS[spec](**options)
    if ":" in spec:
        mod, _, attr = spec.partition(":")
        return getattr(importlib.import_module(mod), attr)(**options)
    raise ConfigError(f"unknown shot processor {spec!r} (one of auto, {', '.join(PROCESSORS)}, or module:attr)")


def array_sha(*arrays) -> str:
    """SHA-256 over the raw bytes, dtypes and shapes of ``arrays`` (a chunk's fingerprint)."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def shot_marker_path(work_dir, v: int, l: int) -> Path:
    return Path(work_dir) / "shots" / f"v{v:03d}_l{l:03d}.json"


@functools.lru_cache(maxsize=8)
def _open_stack_cached(path: str):
    from btfrig.stackformat import open_stack

    return open_stack(path, mode="r+")


def run_shot(processor, run_dir, shot, calib, stack_path, work_dir) -> dict:
    """Process one shot, write its two chunks (normtex, valid), then its marker. Returns the marker.

    Only the per-shot chunks are written here: ``shot_ok`` and the direction arrays span
    many shots per chunk, so the client writes them once at the end (no concurrent
    read-modify-write of a shared chunk).
    """
    v, l = int(shot["view_index"]), int(shot["light_index"])
    res = processor.process_shot(run_dir, shot, calib)
    st = _open_stack_cached(str(stack_path))
    tex = np.asarray(res.texture, np.float32)
    if not np.all(np.isfinite(tex)):  # name the run's shot, not only the stack's slots
        raise ValueError(f"{run_dir}: shot {shot['shot']} (view {v}, light {l}) has NaN/Inf texels")
    noise = getattr(res, "noise", None)
    st.write_shot_chunks(v, l, tex, res.valid, noise if st.has_noise else None)
    back_t, back_m = np.asarray(st.normtex[v, l]), np.asarray(st.valid[v, l])  # hash what is on disk
    marker = {"shot": int(shot["shot"]), "view_index": v, "light_index": l, "ok": bool(res.ok),
              "view_dir": np.asarray(res.view_dir, float).tolist(),
              "light_dir": np.asarray(res.light_dir, float).tolist(),
              "sha256": array_sha(back_t, back_m), "info": res.info or {}}
    path = shot_marker_path(work_dir, v, l)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, json.dumps(marker).encode())
    return marker


def verify_shot(stack, work_dir, v: int, l: int):
    """The marker of shot (v, l) if it exists and the chunks on disk still match it, else None."""
    path = shot_marker_path(work_dir, v, l)
    try:
        marker = json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None
    if array_sha(np.asarray(stack.normtex[v, l]), np.asarray(stack.valid[v, l])) != marker.get("sha256"):
        log.warning("%s: chunk does not match its marker; shot will be redone", path)
        return None
    return marker


def slot_path(work_dir, v: int) -> Path:
    return Path(work_dir) / "slots" / f"slot{v:03d}.npz"


def run_slot(stack_path, v: int, work_dir, *, components: int, transform: str = "linear") -> dict:
    """Per-view PCA of view slot ``v`` (``btfrig.compress.pvpca.slot_pca``) saved as an .npz, then
    its marker (the file's SHA-256). Returns the marker."""
    import io

    from btfrig.compress.codecs import as_source
    from btfrig.compress.pvpca import LOG_EPS, slot_pca
    from btfrig.fileio import sha256_file
    from btfrig.stackformat import open_stack

    st = open_stack(stack_path)
    # the codec's own input adapter: refuses NaN/Inf, fills shots flagged not ok as the codec does
    X = as_source(st).view_slot(v).reshape(st.shape[1], -1)
    if transform == "log":
        X = np.log(np.clip(X, 0, None) + LOG_EPS)
    mean, comps, weights, ev = slot_pca(X, components=components)
    buf = io.BytesIO()
    np.savez(buf, mean=mean, comps=comps, weights=weights, eigvals=ev)
    path = slot_path(work_dir, v)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, buf.getvalue())
    marker = {"slot": v, "file": path.name, "sha256": sha256_file(path), "components": int(len(comps))}
    atomic_write_bytes(path.with_suffix(".json"), json.dumps(marker).encode())
    return marker


def verify_slot(work_dir, v: int):
    """The marker of view slot ``v`` if its .npz exists with the recorded SHA-256, else None."""
    from btfrig.fileio import sha256_file

    path = slot_path(work_dir, v)
    try:
        marker = json.loads(path.with_suffix(".json").read_text())
        return marker if sha256_file(path) == marker["sha256"] else None
    except (FileNotFoundError, json.JSONDecodeError, KeyError):
        return None
