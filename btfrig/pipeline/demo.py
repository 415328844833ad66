"""``btfrig demo``: a complete simulated measurement on a fresh machine, end to end.

Stages (each the project's own command, run as a child process so a crash or Mitsuba's
memory stays contained; its output goes to ``DEMO/logs/STAGE.log``):

1. ``btfrig measure``: the simulated rig (real wire protocols) with the Mitsuba camera;
2. ``btfrig postprocess``: raw frames to the normtexture stack + summary JSON;
3. ``btfrig compress --method pvpca --components C``: the compressed BTF, with fewer
   components than lights (8 for the demo's 13, 16 for ``--full``'s 81) so that it is
   compressed;
4. beside each other, two at a time (:func:`post_parallel`; :mod:`btfrig.pipeline.stages`):
   ``btfrig export --format ubo2014`` (the Bonn ``.btf`` file), ``btfrig render``'s material
   preview ``render.png`` (the ``.btfz`` on a sphere, Mitsuba 3), ``btfrig trade``'s codec trade
   table, ``btfrig fidelity`` once the export is there (ratio and PSNR of the ``.btfz`` against
   the stack, PSNR of the ``.btf`` read back by btfrig's Bonn reader against the ``.btfz``:
   :mod:`btfrig.pipeline.fidelity`; printed and written to ``RUN/fidelity.json``) and
   ``btfrig view``'s interactive ``viewer.html``;
5. ``btfrig report``'s HTML report (which embeds the preview and links to the viewer).

With ``--stream`` (the default of ``--full``; ``--no-stream`` turns it off) stages 2 and 3 run inside stage 1: ``measure --postprocess
--compress pvpca`` postprocesses each shot while the rig measures (:mod:`btfrig.pipeline.stream`).
A stage that fails ends the demo with one line: the stage, its exit status or exception, the
stage's last line of output and its log. So does SIGTERM or Ctrl-C (:class:`DemoStopped`): the
running stage gets the same signal (a measurement then stops at a shot boundary, resumable with
``btfrig resume RUN``), is waited for, and the line says which stage was stopped and how to go on.

``RUN/artefacts.json`` lists every product by a path relative to the run directory, so the
report finds them from any working directory.

Each demo writes a new directory ``OUT/demo-YYYYmmdd-HHMMSS[-N]`` (never reusing one), so
running it twice keeps the earlier result. One progress line per stage with an ETA; the
measure and postprocess ETAs come from their own progress on disk (journal, stack chunks).
"""

from __future__ import annotations

import datetime
import json
import logging
import os
import signal
import sys
import time
from pathlib import Path

import yaml

from btfrig.errors import BtfrigError, ConfigError, MissingInputError
from btfrig.fileio import atomic_write_bytes
from btfrig.pipeline.stages import POLL_EVERY_S, STALL_S, DemoSignal, Stage, StageFailed, run_stages
from btfrig.progress import format_eta
from btfrig.resources import resolve, shipped_names

log = logging.getLogger(__name__)

__all__ = ["run_demo", "streams", "DEFAULTS", "FULL", "demo_sampling_csv", "new_demo_dir", "StageFailed",
           "components_warning", "DemoSignal", "DemoStopped", "handle_termination", "stopped", "resume_hint",
           "SETTINGS_FILE"]

#: Default settings: finish well inside 15 minutes on 2 cores.
DEFAULTS = {"sampling": "demo", "resolution": 64, "material": "woven", "spp": 8, "time_scale": 1000.0,
            "brackets": 3, "components": 8}
#: ``--full``: the seed's full measurement, 81 x 81 H2 at 256 x 256.
FULL = {"sampling": "h2", "resolution": 256, "material": "woven", "spp": 8, "time_scale": 1000.0, "brackets": 3,
        "components": 16}

#: The reduced demo scheme: 13 directions (pole, 6 at 30 deg, 6 at 60 deg) -> 169 sample shots.
DEMO_RINGS = ((0.0, 1, 0.0), (30.0, 6, 0.0), (60.0, 6, 30.0))


class DemoStopped(BtfrigError):
    """The demo was stopped by a signal; ``exit_code`` is 128 + the signal number."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.exit_code = 128 + int(signum)


def handle_termination():
    """Make SIGTERM raise :class:`DemoSignal` in the main thread (Ctrl-C raises KeyboardInterrupt anyway)."""
    def on_term(signum, frame):
        raise DemoSignal(signum)
    signal.signal(signal.SIGTERM, on_term)


#: the stage running now and its run directory, for the stop message
_NOW: dict = {"stage": None, "run": None, "demo": None}


def stopped(signum: int) -> DemoStopped:
    """The one-line stop of the demo by ``signum``: the stage it stopped and how to go on."""
    stage, run = _NOW["stage"], _NOW["run"]
    name = signal.Signals(signum).name
    hint = (f"; the measurement is resumable: btfrig resume {run}" if stage == "measure" and run is not None else
            "; its outputs so far are kept")
    return DemoStopped(f"stopped by {name} during stage {stage or 'setup'}{hint}{resume_hint()}", signum)


def resume_hint() -> str:
    """``"; go on with: btfrig demo --resume DIR"`` for the demo running now (empty before it has a directory)."""
    return f"; go on with: btfrig demo --resume {_NOW['demo']}" if _NOW.get("demo") is not None else ""


def demo_sampling_csv(path: Path, rings=DEMO_RINGS) -> Path:
    """Write the reduced demo sampling as a ``theta_deg,phi_deg`` CSV and return its path."""
    lines = ["# btfrig demo: reduced sampling (rings: theta_deg, count, phi offset)", "theta_deg,phi_deg"]
    for th, n, off in rings:
        lines += [f"{th:g},{(off + 360.0 * k / n) % 360:g}" for k in range(n)]
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())
    return path


def new_demo_dir(out_root) -> Path:
    """A new, empty ``OUT/demo-<UTC time>[-N]`` directory (an existing one is never reused)."""
    out_root = Path(out_root)
    out_root.mkdir(parents=True, exist_ok=True)
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("demo-%Y%m%d-%H%M%S")
    for n in range(1000):
        d = out_root / (stamp if n == 0 else f"{stamp}-{n}")
        try:
            d.mkdir()
            return d
        except FileExistsError:
            continue
    raise FileExistsError(f"{out_root}: cannot make a new demo directory")


def _derive_config(src: Path, dest: Path, *, material: str, resolution: int, spp: int, brackets: int) -> Path:
    """The rig config with the demo's material, render, exposure and postprocess settings."""
    data = yaml.safe_load(src.read_text()) or {}
    sim = data.setdefault("sim", {}) or {}
    data["sim"] = sim
    sim["material"] = material
    sim.setdefault("renderer", "mitsuba")
    sim.setdefault("render", {})["spp"] = int(spp)
    data.setdefault("postprocess", {})["resolution"] = int(resolution)
    acq = data.setdefault("acquisition", {}) or {}
    data["acquisition"] = acq
    acq.setdefault("exposure", {})["max_brackets"] = int(brackets)
    atomic_write_bytes(dest, yaml.safe_dump(data, sort_keys=False).encode())
    return dest


def components_warning(components: int, n_lights: int) -> str | None:
    """Why ``components`` per-view PCA components leave ``n_lights`` lights uncompressed, or None."""
    if int(components) >= int(n_lights):
        return (f"{components} components for {n_lights} lights: the per-view PCA is then exact and the file "
                "is not compressed (pass --components below the number of lights)")
    return None


def streams(*, full: bool, streamed: bool | None) -> bool:
    """Whether the demo streams postprocess and compress into the measurement: ``streamed`` when
    given (``--stream`` / ``--no-stream``), else with ``full`` (the 81 x 81 run, where it saves the most).

    >>> streams(full=True, streamed=None), streams(full=True, streamed=False), streams(full=False, streamed=None)
    (True, False, False)
    """
    return bool(full) if streamed is None else bool(streamed)


def _run_relative(path, run: Path) -> str | None:
    """``path`` relative to the run directory (``None`` stays ``None``), for ``artefacts.json``."""
    if path is None:
        return None
    return os.path.relpath(Path(path).resolve(), Path(run).resolve())


def _btfrig_argv(*args) -> list[str]:
    return [sys.executable, "-m", "btfrig.cli", *map(str, args)]


def _run_stage(stage, argv, *, logs: Path, stream, poll=None, total=1, unit="steps", stall_s: float = STALL_S,
               signal_retries: int = 0, poll_every_s: float = POLL_EVERY_S) -> float:
    """Run one child command (:class:`~btfrig.pipeline.stages.Stage`'s parameters); its wall seconds."""
    return _run_stages([Stage(stage, argv, poll=poll, total=total, unit=unit, stall_s=stall_s,
                              signal_retries=signal_retries, poll_every_s=poll_every_s)], logs=logs,
                       stream=stream)[stage]


def _run_stages(stages, *, logs: Path, stream, parallel: int = 1) -> dict:
    """:func:`~btfrig.pipeline.stages.run_stages` with the demo's stop line and CPU record; each stage's wall s."""
    def now(names):
        _NOW["stage"] = ", ".join(names) if names else _NOW["stage"]

    try:
        return run_stages(stages, logs=logs, stream=stream, parallel=parallel, on_running=now, cpu_s=STAGE_CPU_S)
    except DemoSignal as sig:
        raise stopped(sig.signum) from None
    except KeyboardInterrupt:
        raise stopped(signal.SIGINT) from None


#: Stages after the measurement that run at once (each needs one or two cores and at most ~4 GiB).
POST_PARALLEL = 2


def post_parallel() -> int:
    """How many of the stages after the measurement run at once: :data:`POST_PARALLEL`, at most one per core."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return max(1, min(POST_PARALLEL, cores))


#: CPU seconds (user + system) of each stage of this demo, its child processes included.
STAGE_CPU_S: dict = {}


def _measure_progress(run_dir, *, streamed: bool = False):
    """Frames taken (and, ``streamed``, shots the stream has postprocessed) out of the total."""
    from btfrig.runformat import JournalProgress

    journal = JournalProgress(run_dir)  # reads only what was appended since the last poll

    def poll():
        done, total = journal.poll()
        if not streamed:
            return done, total
        n = sum(1 for s in journal.plan if s.get("role") == "sample")
        done_file = Path(run_dir) / ".stream" / "done.jsonl"
        if done_file.exists():
            pp = done_file.read_bytes().count(b"\n")
        else:
            pp = n if (Path(run_dir) / "normtextures.zarr").exists() else 0
        return done + min(pp, n), total + n
    return poll


def _stack_progress(stack_path, n_shots):
    """Shots written so far: chunks of the stack being written (``.NAME.partial-PID``, swapped in at the end)."""
    stack_path = Path(stack_path)

    def poll():
        def count(p):
            chunks = p / "normtex" / "c"
            return sum(1 for _ in chunks.rglob("*") if _.is_file()) if chunks.exists() else 0
        partials = stack_path.parent.glob(f".{stack_path.name}.partial-*")
        return max([count(p) for p in partials] + [0]), n_shots
    return poll


#: the trade table's stage is stalled when no setting finished for this long (one setting of an
#: 81 x 81 stack takes about a minute on 9 view slots)
TRADE_STALL_S = 1800.0
#: the settings a demo started with, for ``btfrig demo --resume``
SETTINGS_FILE = "demo-settings.json"


def _new_demo(*, out, config, full, streamed, stream, given, seed):
    """Make the new demo directory, its rig config and sampling, and write its settings."""
    base = dict(FULL if full else DEFAULTS)
    base.update({k: v for k, v in given.items() if v is not None})
    config = resolve(config)  # the user's file, else a shipped config of that name
    if not config.exists():
        raise MissingInputError(f"{config}: rig config not found (pass --config with a path or a shipped "
                                f"config: {', '.join(shipped_names())})")
    d = new_demo_dir(out)
    stream.write(f"btfrig demo: writing to {d}\n")
    samp = str(demo_sampling_csv(d / "sampling.csv")) if base["sampling"] == "demo" else base["sampling"]
    _derive_config(config, d / "rig.yaml", material=base["material"], resolution=base["resolution"],
                   spp=base["spp"], brackets=base["brackets"])
    streamed = streams(full=full, streamed=streamed)
    atomic_write_bytes(d / SETTINGS_FILE, json.dumps({"settings": base, "sampling": samp, "streamed": streamed,
                                                      "seed": int(seed), "config": str(config)},
                                                     indent=1).encode())
    return d, base, samp, streamed


def _resumed_settings(resume, *, given):
    """``(dir, settings, sampling, streamed, seed)`` of an earlier demo; refuses other settings."""
    d = Path(resume)
    f = d / SETTINGS_FILE
    if not f.is_file():
        raise MissingInputError(f"{f}: not found; --resume takes a directory btfrig demo made "
                                "(OUT/demo-...), which records the settings it started with")
    passed = sorted(k for k, v in given.items() if v is not None)
    if passed:
        raise ConfigError(f"--resume {d}: goes on with the settings the demo started with ({f}); "
                          f"do not pass {', '.join('--' + k.replace('_', '-') for k in passed)}")
    try:
        data = json.loads(f.read_bytes())
        base, samp, streamed, seed = data["settings"], data["sampling"], bool(data["streamed"]), int(data["seed"])
        missing = sorted(set(DEFAULTS) - set(base))
        if missing:
            raise KeyError(missing[0])
    except (ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"{f}: not a demo settings file ({type(exc).__name__}: {exc})") from None
    if not (d / "rig.yaml").is_file():
        raise MissingInputError(f"{d / 'rig.yaml'}: the demo's rig config is missing; cannot go on")
    if base["sampling"] == "demo":  # the demo's own CSV, wherever DIR is seen from now
        samp = str(d / "sampling.csv")
    return d, base, samp, streamed, seed


def _kept(stage: str, path, stream) -> bool:
    """Whether ``path`` is present (a resumed demo's finished output); if so, say it is kept."""
    if path is None or not Path(path).exists():
        return False
    stream.write(f"btfrig demo: stage {stage}: kept {path} (done before --resume)\n")
    return True


def _unless_kept(stage: str, path, stream, run_it) -> float:
    """The stage's seconds: 0.0 when its output ``path`` is kept (:func:`_kept`), else ``run_it()``'s."""
    return 0.0 if _kept(stage, path, stream) else run_it()


def _complete_table(path) -> bool:
    try:
        return json.loads(Path(path).read_bytes()).get("complete", True) is True
    except (OSError, ValueError, AttributeError):
        return False


def run_demo(*, out="demo-out", sampling=None, resolution=None, material=None, full=False,
             config="configs/sim-rig.yaml", seed=0, spp=None, time_scale=None, brackets=None,
             components=None, stall_s: float = STALL_S, stream=None, streamed: bool | None = None,
             resume=None) -> dict:
    """Run the whole simulated measurement; returns the paths of what it produced.

    Parameters
    ----------
    out : path
        Output root; the demo makes a new ``demo-...`` subdirectory in it.
    sampling : str, optional
        Sampling scheme for views and lights (``h1``, ``h2``, ``dome151`` or a CSV);
        default the reduced 13-direction demo scheme, ``h2`` with ``full``.
    resolution : int, optional
        Normtexture side in texels (default 64; 256 with ``full``).
    material : str, optional
        Simulated material (``configs/materials/NAME.yaml``), default ``woven``.
    full : bool
        The full 81 x 81 H2 measurement at 256 x 256.
    components : int, optional
        Per-view PCA components of the compressed file (default 8; 16 with ``full``); at or
        above the number of lights the file is not compressed (the demo warns).
    stall_s : float
        Stop the measure or postprocess stage when its progress on disk has not moved for
        this many seconds.
    streamed : bool, optional
        Postprocess and compress inside the measurement (``measure --postprocess --compress
        pvpca``: :mod:`btfrig.pipeline.stream`) instead of as stages after it; default: with ``full``.
    resume : path, optional
        An earlier demo directory to go on with (``btfrig demo --resume DIR``), with the settings
        it started with (``DIR/demo-settings.json``; no other setting may be passed): an
        unfinished measurement is resumed (``btfrig resume``), every stage whose output is there
        is kept (outputs are only ever written whole), an interrupted trade table keeps its rows,
        and the rest runs.
    """
    stream = stream if stream is not None else sys.stderr
    if resume is not None:
        d, base, samp, streamed, seed = _resumed_settings(resume, given=dict(
            sampling=sampling, resolution=resolution, material=material, spp=spp, time_scale=time_scale,
            brackets=brackets, components=components, streamed=streamed, full=full or None))
        stream.write(f"btfrig demo: going on with {d}\n")
    else:
        d, base, samp, streamed = _new_demo(out=out, config=config, full=full, streamed=streamed, stream=stream,
                                            given=dict(sampling=sampling, resolution=resolution,
                                                       material=material, spp=spp, time_scale=time_scale,
                                                       brackets=brackets, components=components), seed=seed)
    cfg, logs, run = d / "rig.yaml", d / "logs", d / "run"
    _NOW.update(stage=None, run=run, demo=d)  # the CLI's stop and failure lines say how to go on
    timings = {}
    STAGE_CPU_S.clear()
    t0 = time.monotonic()
    compressed = d / "sample.btfz"
    if resume is not None and compressed.exists() and (run / "normtextures.zarr").exists():
        _kept("measure", compressed, stream)  # the demo moves the .btfz out of the run once it is measured
        timings["measure"] = 0.0
    elif resume is not None and (run / "journal.jsonl").exists():
        timings["measure"] = _run_stage(
            "measure", _btfrig_argv("resume", run, "--time-scale", base["time_scale"],
                                    *(("--postprocess",) if streamed else ())),
            logs=logs, stream=stream, poll=_measure_progress(run, streamed=streamed),
            unit="frames + shots" if streamed else "frames", stall_s=stall_s)
    else:
        extra = ("--postprocess", "--compress", "pvpca", "--components", base["components"]) if streamed else ()
        if resume is not None and run.exists():  # died before its journal: measure again from nothing
            raise MissingInputError(f"{run}: a run directory without a journal; remove it (it holds no "
                                    "measurement) and run btfrig demo --resume again")
        timings["measure"] = _run_stage(
            "measure", _btfrig_argv("measure", cfg, "--out", run, "--sampling", samp, "--seed", seed,
                                    "--time-scale", base["time_scale"], *extra),
            logs=logs, stream=stream, poll=_measure_progress(run, streamed=streamed),
            unit="frames + shots" if streamed else "frames", stall_s=stall_s)
    from btfrig.runformat import read_run

    stack = run / "normtextures.zarr"
    from btfrig.stackformat import open_stack

    if streamed:  # the measurement wrote the stack and RUN/sample.btfz itself
        if not compressed.exists():
            os.replace(run / "sample.btfz", compressed)
        timings["postprocess"] = timings["compress"] = 0.0
        stream.write("btfrig demo: postprocess and compress ran inside the measurement (streamed)\n")
    elif _kept("postprocess", stack if resume is not None else None, stream):
        timings["postprocess"] = 0.0
    else:
        n_sample = len({(r["view_index"], r["light_index"]) for r in read_run(run, verify=False).shots("sample")})
        timings["postprocess"] = _run_stage("postprocess", _btfrig_argv("postprocess", run), logs=logs,
                                            stream=stream, poll=_stack_progress(stack, n_sample), unit="shots",
                                            stall_s=stall_s)
    warning = components_warning(base["components"], open_stack(stack).shape[1])
    if warning:
        stream.write(f"btfrig demo: warning: {warning}\n")
    keep = resume is not None
    if not streamed:
        timings["compress"] = _unless_kept("compress", compressed if keep else None, stream, lambda: _run_stage(
            "compress", _btfrig_argv("compress", stack, "--method", "pvpca", "--components", base["components"],
                                     "-o", compressed), logs=logs, stream=stream))
    exported, fid_path, trade = d / "sample.btf", run / "fidelity.json", run / "codec_trade.json"
    render, viewer = d / "render.png", d / "viewer.html"  # before the report, which embeds and links them
    summary = next((p for p in (run / "postprocess.json", stack / "summary.json", run / "summary.json")
                    if p.exists()), None)
    manifest = {k: _run_relative(v, run) for k, v in (
        ("stack", stack), ("compressed", compressed), ("exported", exported), ("trade", trade),
        ("summary", summary), ("fidelity", fid_path))}
    atomic_write_bytes(run / "artefacts.json", json.dumps(manifest, indent=1).encode())
    from btfrig.pipeline.fidelity import fidelity_lines
    from btfrig.pipeline.trade import trade_progress

    # Each a child process (a signal stops it at once; the trade table keeps its rows so far), two at a
    # time where they do not need each other's output; the longest one-core stage (render) starts beside the
    # export, so both cores stay busy
    post = [Stage("export", _btfrig_argv("export", compressed, "--format", "ubo2014", "-o", exported)),
            Stage("render", _btfrig_argv("render", compressed, "--scene", "sphere", "--spp", 32, "--resolution",
                                         320, "-o", render),
                  signal_retries=1),  # Dr.Jit's LLVM backend once segfaulted here
            Stage("trade", _btfrig_argv("trade", stack, "-o", trade, "--resume"), poll=trade_progress(trade),
                  unit="settings", stall_s=max(stall_s, TRADE_STALL_S)),
            Stage("fidelity", _btfrig_argv("fidelity", stack, compressed, "--exported", exported, "-o", fid_path),
                  needs=("export",), unit="files"),
            Stage("view", _btfrig_argv("view", compressed, "-o", viewer, "--run", run))]
    kept = {"export": exported, "render": render, "fidelity": fid_path, "view": viewer,
            "trade": trade if _complete_table(trade) else None}
    todo = []
    for st in post:
        if keep and _kept(st.name, kept[st.name], stream):
            timings[st.name] = 0.0
        else:
            todo.append(Stage(**{**vars(st), "needs": tuple(n for n in st.needs if n not in timings)}))
    t_post, parallel = time.monotonic(), post_parallel()
    walls = _run_stages(todo, logs=logs, stream=stream, parallel=parallel)
    timings.update(walls)
    post_s = time.monotonic() - t_post
    side = [st.name for st in todo]  # in their order of start
    if len(side) > 1:
        stream.write(f"btfrig demo: {', '.join(side)}: {format_eta(post_s)} wall, {parallel} at a time "
                     f"(their own times add up to {format_eta(sum(walls.values()))})\n")
    for line in fidelity_lines(json.loads(fid_path.read_bytes())):
        stream.write(f"btfrig demo: {line}\n")
    report = d / "report.html"  # always written again: it shows every stage's outputs
    timings["report"] = _run_stage("report", _btfrig_argv("report", run, "-o", report), logs=logs, stream=stream)
    total = time.monotonic() - t0
    result = {"dir": d, "run": run, "stack": stack, "compressed": compressed, "exported": exported,
              "report": report, "viewer": viewer, "render": render, "seconds": round(total, 1)}
    atomic_write_bytes(d / "demo.json", json.dumps(
        {"settings": {**base, "sampling": samp}, "timings_s": timings, "cpu_s": dict(STAGE_CPU_S), "total_s": total,
         "side_by_side": {"stages": side, "at_a_time": parallel, "wall_s": post_s},
         "outputs": {k: str(v) for k, v in result.items()}}, indent=1).encode())
    stream.write(f"btfrig demo: done in {format_eta(total)}; report: {report}\n")
    _NOW.update(stage=None, demo=None)
    return result
