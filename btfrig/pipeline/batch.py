"""``btfrig batch RUN...``: postprocess and compress many runs on a Dask cluster.

A local cluster by default (bound to 127.0.0.1, one single-threaded worker per core that
fits the memory limit), or an existing scheduler by address. Work is split by shot
(postprocessing: one task writes one stack chunk) and by view slot (per-view PCA); the
full-matrix codec runs as a Dask array computation out of core.

Crash safety and resumption, per run (work files under ``RUN/.batch/``):

- the stack is written to ``RUN/.batch/normtextures.partial.zarr``; each shot task writes its
  chunks, reads them back and then writes a marker with their SHA-256 (atomically);
- a restarted batch re-verifies every marker against the chunks on disk (on the workers)
  and redoes only shots without a valid marker; likewise per view slot for the PCA;
- only a complete stack is renamed to ``RUN/normtextures.zarr``, only a complete compressed
  file is renamed into place, and ``RUN/.batch/done.json`` (with the outputs' checksums)
  is written last. A run whose done marker verifies is skipped.

A failing run (bad raw file, unreadable journal...) is reported with its reason; the
other runs go on.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from btfrig.fileio import atomic_write_bytes, sha256_file, swap_in
from btfrig.pipeline import shotwork
from btfrig.pipeline.batchsummary import batch_summary
from btfrig.pipeline.compressout import write_compressed, write_pvpca
from btfrig.progress import ProgressLine

log = logging.getLogger(__name__)

__all__ = ["RunOutcome", "run_batch", "make_client", "WORK", "STACK_NAME"]

WORK = ".batch"
STACK_NAME = "normtextures.zarr"
SUMMARY_NAME = "postprocess.json"
PARTIAL = "normtextures.partial.zarr"


@dataclass
class RunOutcome:
    """What the batch did with one run. ``status``: done | skipped (already complete) | failed."""

    run: str
    status: str = "pending"
    reason: str = ""
    shots_total: int = 0
    shots_redone: int = 0
    shots_reused: int = 0
    slots_redone: int = 0
    slots_reused: int = 0
    outputs: dict = field(default_factory=dict)
    seconds: float = 0.0


def _parse_bytes(text) -> int:
    from dask.utils import parse_bytes

    return int(parse_bytes(text))


def make_client(*, scheduler=None, workers=None, memory_limit="1.5GiB"):
    """A ``distributed.Client``: to ``scheduler`` (``tcp://HOST:PORT``) or to a new local cluster.

    The local cluster listens on 127.0.0.1 only, has HTTP status server on a random local port, and gets ``workers``
    single-threaded workers (default: as many as cores, capped by free memory / limit).
    """
    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler, timeout="30s")
    import psutil

    limit = _parse_bytes(memory_limit)
    if workers is None:
        fit = int(psutil.virtual_memory().available * 0.8 // limit)
        workers = max(1, min(os.cpu_count() or 1, fit))
    cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, memory_limit=limit,
                           host="127.0.0.1", dashboard_address="127.0.0.1:0", processes=True)
    return Client(cluster)


def _done_ok(run: Path) -> dict | None:
    """The run's done marker if every output it names still has the recorded checksum."""
    try:
        done = json.loads((run / WORK / "done.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None
    stack = run / done.get("stack", STACK_NAME)
    if not (stack / "zarr.json").exists():
        return None
    for rel, sha in done.get("files", {}).items():
        if not (run / rel).exists() or sha256_file(run / rel) != sha:
            return None
    return done


def _shot_unit(processor, run_dir, shot, calib, stack_path, work_dir):
    """Worker task: reuse a shot whose marker verifies, else process it."""
    from btfrig.stackformat import open_stack

    v, l = int(shot["view_index"]), int(shot["light_index"])
    marker = shotwork.verify_shot(open_stack(stack_path, require_complete=False), work_dir, v, l)
    if marker is not None:
        return {**marker, "reused": True}
    return {**shotwork.run_shot(processor, run_dir, shot, calib, stack_path, work_dir), "reused": False}


def _slot_unit(stack_path, v, work_dir, components, transform):
    marker = shotwork.verify_slot(work_dir, v)
    if marker is not None:
        return {**marker, "reused": True}
    return {**shotwork.run_slot(stack_path, v, work_dir, components=components, transform=transform),
            "reused": False}


def _sample_shots(run):
    """Plan entries of the run's sample shots that have verified frames (with ``frames``)."""
    frames = {}
    for r in run.shots("sample"):
        frames.setdefault(int(r["shot"]), []).append(r)
    out = []
    for p in run.plan:
        if p.get("role", "sample") == "sample" and int(p["shot"]) in frames:
            fr = sorted(frames[int(p["shot"])], key=lambda r: r.get("bracket_index", 0))
            out.append({**p, "view_index": fr[0].get("view_index", p.get("view_index")),
                        "light_index": fr[0].get("light_index", p.get("light_index")), "frames": fr})
    return out


def _postprocess_runs(client, states, processor, progress_stream):
    """Stage 1 for all runs at once: shot tasks, then each run's stack is finalized and renamed."""
    from distributed import as_completed

    from btfrig.stackformat import check_stack_output, create_stack, finalize_stack, open_stack

    futures = {}
    # calibrations of all runs in parallel (one task per run), before any shot needs them
    prep = {id(st): client.submit(processor.prepare, str(st["run"].path), pure=False,
                                  key=f"prepare-{st['key']}") for st in states}
    for st in states:
        out, run = st["outcome"], st["run"]
        try:
            check_stack_output(run.path / STACK_NAME)  # only a finished stack is ever replaced
            calib = prep[id(st)].result()
            grid = processor.grid(str(run.path), calib)
            work = run.path / WORK
            work.mkdir(exist_ok=True)
            partial = work / PARTIAL
            vd, ld = run.sampling.view_dirs, run.sampling.light_dirs
            if partial.exists():
                stack = open_stack(partial, require_complete=False)
                if stack.shape != (len(vd), len(ld), *grid["resolution"], 3):
                    raise ValueError(f"{partial}: shape {stack.shape} does not match this batch; remove it")
            else:
                create_stack(partial, nominal_view_dir=vd, nominal_light_dir=ld, resolution=grid["resolution"],
                             pixels_per_mm=grid["pixels_per_mm"], colour_space=grid["colour_space"],
                             noise=bool(grid.get("noise", False)),
                             provenance={"run": str(run.path), "run_id": run.start.get("run_id"),
                                         "processor": getattr(processor, "name", type(processor).__name__)})
            calib_f = client.scatter(calib, broadcast=False)
            shots = _sample_shots(run)
            out.shots_total = len(shots)
            st.update(partial=partial, markers=[], work=work, calib=calib,
                      processor_name=getattr(processor, "name", type(processor).__name__))
            for shot in shots:
                f = client.submit(_shot_unit, processor, str(run.path), shot, calib_f, str(partial), str(work),
                                  key=f"shot-{st['key']}-{shot['view_index']}-{shot['light_index']}", pure=False)
                futures[f] = st
        except Exception as exc:  # noqa: BLE001 - one bad run must not stop the batch
            out.status, out.reason = "failed", f"{type(exc).__name__}: {exc}"
    prog = ProgressLine("batch postprocess", len(futures), stream=progress_stream, unit="shots")
    for f in as_completed(list(futures)):
        st = futures[f]
        out = st["outcome"]
        prog.advance()
        if out.status == "failed":
            continue
        if f.status == "error":
            out.status, out.reason = "failed", f"{type(f.exception()).__name__}: {f.exception()}"
            for g, s in futures.items():
                if s is st:
                    g.cancel()
            continue
        m = f.result()
        st["markers"].append(m)
        if m["reused"]:
            out.shots_reused += 1
        else:
            out.shots_redone += 1
    prog.finish()
    for st in states:
        out = st["outcome"]
        if out.status == "failed":
            continue
        stack = open_stack(st["partial"], mode="r+")
        V, L = stack.shape[:2]
        ok = np.zeros((V, L), bool)
        vdir, ldir = np.asarray(stack.view_dir[...]), np.asarray(stack.light_dir[...])
        info = []
        for m in st["markers"]:
            v, l = m["view_index"], m["light_index"]
            ok[v, l], vdir[v, l], ldir[v, l] = m["ok"], m["view_dir"], m["light_dir"]
            if m.get("info"):
                info.append({"view_index": v, "light_index": l, **m["info"]})
        stack.shot_ok[...] = ok
        stack.view_dir[...] = vdir
        stack.light_dir[...] = ldir
        pairs = getattr(st["run"].sampling, "pairs", None)  # a pair list: the stack says which slots were planned
        finalize_stack(stack, n_shots_ok=int(ok.sum()),
                       **({} if pairs is None else {"pairs": {"version": 1, "list": pairs.tolist()}}))
        summary = batch_summary(st["run"], st["markers"], ok, calib=st.get("calib"),
                                processor=st.get("processor_name"))
        atomic_write_bytes(st["work"] / "summary.json", json.dumps(summary, indent=1, default=str).encode())
        swap_in(st["partial"], st["run"].path / STACK_NAME)
        os.replace(st["work"] / "summary.json", st["run"].path / SUMMARY_NAME)
        out.outputs["stack"] = STACK_NAME
        out.outputs["summary"] = SUMMARY_NAME


def _compress_runs(client, states, *, codec, components, transform, progress_stream):
    """Stage 2: per-view PCA split by view slot (or the full-matrix codec out of core)."""
    from distributed import as_completed

    live = [s for s in states if s["outcome"].status != "failed"]
    futures = {}
    for st in live:
        stack_path = st["run"].path / STACK_NAME
        if codec == "pvpca":
            from btfrig.stackformat import open_stack

            V = open_stack(stack_path).shape[0]
            st["slots"] = {}
            for v in range(V):
                f = client.submit(_slot_unit, str(stack_path), v, str(st["work"]), components, transform,
                                  key=f"slot-{st['key']}-{v}", pure=False)
                futures[f] = st
    prog = ProgressLine("batch compress", len(futures) or len(live), stream=progress_stream,
                        unit="view slots" if codec == "pvpca" else "runs")
    for f in as_completed(list(futures)):
        st = futures[f]
        out = st["outcome"]
        prog.advance()
        if f.status == "error":
            out.status, out.reason = "failed", f"compress: {type(f.exception()).__name__}: {f.exception()}"
            continue
        m = f.result()
        st["slots"][m["slot"]] = m
        if m["reused"]:
            out.slots_reused += 1
        else:
            out.slots_redone += 1
    for st in live:
        out = st["outcome"]
        if out.status == "failed":
            continue
        try:
            from btfrig.stackformat import open_stack

            stack = open_stack(st["run"].path / STACK_NAME, require_complete=True)
            if codec == "pvpca":  # streamed from the workers' slot files, one slot at a time
                name = write_pvpca(stack, st["work"], st["run"].path, stem=f"sample.{codec}",
                                   components=components, transform=transform)
            else:
                from btfrig.compress.codecs import codec_options, encode

                # Dask out of core where the codec can (fullpca, dfmf); the others hold the stack in memory
                ooc = {"out_of_core": True} if "out_of_core" in codec_options(codec) else {}
                enc = encode(stack, method=codec, components=components, **ooc)
                prog.advance()
                name = write_compressed(enc, st["run"].path, stem=f"sample.{codec}", attrs=stack.attrs)
            out.outputs["compressed"] = name
        except Exception as exc:  # noqa: BLE001
            out.status, out.reason = "failed", f"compress: {type(exc).__name__}: {exc}"
    prog.finish()


def run_batch(runs, *, scheduler=None, workers=None, memory_limit="1.5GiB", processor="auto",
              processor_options=None, codec="pvpca", components=16, transform="linear",
              client=None, progress_stream=None) -> list[RunOutcome]:
    """Postprocess and compress ``runs`` on Dask; returns one :class:`RunOutcome` per run.

    Parameters
    ----------
    runs : list of path
        Run directories (``btfrig measure`` output).
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://HOST:PORT``); default a local cluster.
    workers, memory_limit : int, str
        Local cluster size and per-worker memory limit (``"1.5GiB"``).
    processor : str
        Shot processor (:func:`btfrig.pipeline.shotwork.get_processor`).
    codec : {"pvpca", "fullpca", ...}
        ``pvpca`` is split by view slot; other registered codecs run through
        ``btfrig.compress.codecs.encode`` (``fullpca`` as a Dask array computation).
    """
    from btfrig.compress.codecs import validate_method
    from btfrig.runformat import read_run

    validate_method(codec)  # before hours of postprocessing, not after
    proc = shotwork.get_processor(processor, **(processor_options or {}))
    t0 = time.monotonic()
    outcomes, states = [], []
    for k, r in enumerate(runs):
        out = RunOutcome(run=str(r))
        outcomes.append(out)
        try:
            path = Path(r)
            if _done_ok(path) is not None:
                out.status, out.outputs = "skipped", json.loads((path / WORK / "done.json").read_text())["outputs"]
                continue
            states.append({"outcome": out, "run": read_run(path), "key": f"{k}-{path.name}"})
        except Exception as exc:  # noqa: BLE001
            out.status, out.reason = "failed", f"{type(exc).__name__}: {exc}"
    own = client is None
    if states:
        client = client or make_client(scheduler=scheduler, workers=workers, memory_limit=memory_limit)
        try:
            _postprocess_runs(client, states, proc, progress_stream)
            _compress_runs(client, states, codec=codec, components=components, transform=transform,
                           progress_stream=progress_stream)
        finally:
            if own:
                cluster = getattr(client, "cluster", None)
                client.close()
                if cluster is not None:
                    cluster.close()
    for st in states:
        out = st["outcome"]
        if out.status == "failed":
            continue
        run = st["run"].path
        files = {n: sha256_file(run / n) for k, n in out.outputs.items() if k != "stack"}
        manifest = json.loads((run / "artefacts.json").read_text()) if (run / "artefacts.json").exists() else {}
        manifest.update(out.outputs)
        atomic_write_bytes(run / "artefacts.json", json.dumps(manifest, indent=1).encode())
        atomic_write_bytes(run / WORK / "done.json", json.dumps(
            {"stack": STACK_NAME, "files": files, "outputs": out.outputs, "time": time.time()}).encode())
        out.status = "done"
    for out in outcomes:
        out.seconds = time.monotonic() - t0
    return outcomes


def outcomes_json(outcomes) -> str:
    return json.dumps([asdict(o) for o in outcomes], indent=1)
