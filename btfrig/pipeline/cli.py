"""Subcommands ``demo``, ``batch``, ``trade``, ``fidelity``, ``report`` and ``view`` (see :mod:`btfrig.cli`)."""

from __future__ import annotations

import argparse
import json
import logging
import sys

log = logging.getLogger(__name__)


def _report(args) -> int:
    from btfrig.pipeline.report import build_report

    out = build_report(args.run, out=args.output, stack=args.stack, summary=args.summary,
                       compressed=args.btf, exported=args.exported, trade=args.trade,
                       fidelity=args.fidelity, viewer=args.viewer)
    print(out)
    return 0


def _view(args) -> int:
    from btfrig.pipeline.viewer import build_viewer

    if args.max_mb <= 0:
        from btfrig.errors import ConfigError

        raise ConfigError(f"--max-mb: must be positive, not {args.max_mb:g}")
    out = build_viewer(args.file, args.output, max_bytes=int(args.max_mb * 1e6), run=args.run, stack=args.stack)
    print(out)
    return 0


def _batch(args) -> int:
    from btfrig.pipeline.batch import outcomes_json, run_batch

    opts = {"resolution": args.resolution} if args.resolution else {}
    outcomes = run_batch(args.runs, scheduler=args.scheduler, workers=args.workers,
                         memory_limit=args.memory_limit, processor=args.processor, processor_options=opts,
                         codec=args.codec, components=args.components)
    for o in outcomes:
        line = (f"{o.run}: {o.status}" + (f" ({o.reason})" if o.reason else "")
                + (f"; shots redone {o.shots_redone}, reused {o.shots_reused}; slots redone {o.slots_redone}, "
                   f"reused {o.slots_reused}" if o.status == "done" else ""))
        print(line)
    if args.json:
        with open(args.json, "w") as f:
            f.write(outcomes_json(outcomes))
    return 0 if all(o.status in ("done", "skipped") for o in outcomes) else 1


def _view_slots(text: str):
    """``--view-slots``: auto, a count, or a comma-separated list of slot indices."""
    from btfrig.errors import ConfigError

    text = text.strip()
    if text == "auto":
        return "auto"
    try:
        vals = [int(x) for x in text.split(",")]
    except ValueError:
        raise ConfigError(f"--view-slots: 'auto', a count or a comma-separated list of view slots, "
                          f"not {text!r}") from None
    if any(v < 0 for v in vals) or (len(vals) == 1 and "," not in text and vals[0] < 1):
        raise ConfigError(f"--view-slots: counts and slots must be positive, not {text!r}")
    return vals[0] if len(vals) == 1 and "," not in text else vals


def _check_output(path, is_ours, what: str) -> "Path":
    """Refuse an output that exists and is not ``what`` (``is_ours(parsed JSON)``): nothing else is overwritten."""
    from pathlib import Path

    from btfrig.errors import ConfigError, OutputExistsError

    p = Path(path)
    if p.is_dir():
        raise OutputExistsError(f"{p}: is a directory; -o names the output file")
    if p.exists() or p.is_symlink():
        try:
            t = json.loads(p.read_bytes()) if p.is_file() else None
        except (OSError, ValueError):
            t = None
        if not (isinstance(t, dict) and is_ours(t)):
            raise OutputExistsError(f"{p}: exists and is not {what}; not overwritten "
                                    "(remove it or choose another -o)")
    if not p.parent.is_dir():
        raise ConfigError(f"{p}: the output's directory {p.parent} does not exist")
    return p


def _is_trade_table(t: dict) -> bool:
    return "rows" in t and "view_slots" in t


def _is_fidelity(t: dict) -> bool:
    return "compressed" in t and "shots_compared" in t


def _trade(args) -> int:
    from btfrig.compress.cli import resolve_stack
    from btfrig.pipeline import trade
    from btfrig.progress import ProgressLine

    stack = resolve_stack(args.stack)
    out = _check_output(args.output, _is_trade_table, "a codec trade table")
    prog = ProgressLine("trade", len(trade.DEFAULT_SETTINGS), unit="settings", every_s=0.0)

    def progress(done, total, row):
        what = row.get("error") or (f"{row['psnr_db']:.2f} dB, ratio {row['ratio']}, "
                                    f"encode {row['encode_s']} s")
        print(f"trade: {row['codec']} {row['options']}: {what}", file=sys.stderr, flush=True)
        prog.total = total
        prog.update(done)

    rows = trade.codec_trade(stack, out=out, view_slots=_view_slots(args.view_slots), progress=progress,
                             resume=args.resume)
    prog.finish()
    print(out)
    # a setting that cannot run on this stack (clusterpca's memory limit at 1024^2) is a row with its
    # error, printed above; the table fails only when no setting could be measured
    return 0 if any("error" not in r for r in rows) else 1


def _fidelity(args) -> int:
    from pathlib import Path

    from btfrig.compress.cli import resolve_stack
    from btfrig.errors import MissingInputError
    from btfrig.pipeline.fidelity import compression_fidelity, fidelity_lines, write_fidelity

    stack = resolve_stack(args.stack)
    for name, f in (("COMPRESSED", args.compressed), ("--exported", args.exported)):
        if f is not None and not Path(f).is_file():
            raise MissingInputError(f"{f}: {name}: no such file")
    out = _check_output(args.output, _is_fidelity, "a fidelity JSON")
    fid = compression_fidelity(stack, args.compressed, args.exported)
    write_fidelity(out, fid)
    for line in fidelity_lines(fid):
        print(line)
    return 0


def _demo(args) -> int:
    import signal  # noqa: PLC0415

    from btfrig.pipeline.demo import (DemoSignal, DemoStopped, StageFailed, handle_termination, resume_hint,
                                      run_demo, stopped)

    handle_termination()  # SIGTERM stops the running stage and ends with one line, like Ctrl-C
    try:
        return _run_demo(args, run_demo)
    except (DemoSignal, KeyboardInterrupt) as sig:  # between stages or in an in-process stage
        exc = stopped(sig.signum if isinstance(sig, DemoSignal) else signal.SIGINT)
    except DemoStopped as stop:
        exc = stop
    except StageFailed as failed:  # the stages done are kept: say how to go on once it is fixed
        print(f"btfrig demo: error: {failed}{resume_hint()}", file=sys.stderr)
        return 1
    print(f"btfrig demo: {exc}", file=sys.stderr)
    return exc.exit_code


def _run_demo(args, run_demo) -> int:
    if args.resume is not None and (args.config is not None or args.seed is not None):
        from btfrig.errors import ConfigError

        raise ConfigError(f"--resume {args.resume}: goes on with the config and seed the demo started with; "
                          "do not pass --config or --seed")
    picked = {k: v for k, v in (("config", args.config), ("seed", args.seed)) if v is not None}
    result = run_demo(out=args.out, sampling=args.sampling, resolution=args.resolution, material=args.material,
                      full=args.full, spp=args.spp, time_scale=args.time_scale, brackets=args.brackets,
                      components=args.components, streamed=args.stream, resume=args.resume, **picked)
    print(json.dumps({k: str(v) for k, v in result.items()}, indent=1))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("trade", help="measure the codec trade table of a stack (size, error, time)")
    p.add_argument("stack", help="normtexture stack (.zarr) or a run directory")
    p.add_argument("-o", "--output", default="codec_trade.json", help="output JSON (default codec_trade.json)")
    p.add_argument("--view-slots", default="auto", help="auto (all of a stack that fits in 1 GiB, else 9 "
                   "spread over elevation), a count, or a comma-separated list of view slots")
    p.add_argument("--resume", action="store_true", help="keep the rows an interrupted table at OUTPUT "
                   "measured on the same stack and slots")
    p.set_defaults(func=_trade)

    p = subparsers.add_parser("fidelity", help="how faithful a compressed BTF (and its export) is to its stack: "
                              "ratio and PSNR")
    p.add_argument("stack", metavar="STACK", help="normtexture stack (.zarr) or a run directory")
    p.add_argument("compressed", metavar="COMPRESSED", help="the compressed BTF made from it (.btfz)")
    p.add_argument("--exported", default=None, help="its export (a Bonn .btf): PSNR against COMPRESSED and "
                   "the stack")
    p.add_argument("-o", "--output", default="fidelity.json", help="output JSON (default fidelity.json)")
    p.set_defaults(func=_fidelity)

    p = subparsers.add_parser("report", help="write a self-contained HTML report of a run")
    p.add_argument("run", help="run directory")
    p.add_argument("-o", "--output", default=None, help="output HTML file (default RUN/report.html)")
    p.add_argument("--stack", default=None, help="normtexture stack (default from RUN/artefacts.json)")
    p.add_argument("--summary", default=None, help="postprocess summary JSON")
    p.add_argument("--btf", default=None, help="compressed BTF file for the reconstruction section")
    p.add_argument("--exported", default=None, help="exported Bonn .btf file (its fidelity and reconstructions)")
    p.add_argument("--trade", default=None, help="codec trade table JSON")
    p.add_argument("--fidelity", default=None, help="fidelity JSON of the compressed and exported files "
                   "(btfrig demo writes RUN/fidelity.json; otherwise measured for the report)")
    p.add_argument("--viewer", default=None, help="btfrig view page to link to (default viewer.html beside "
                   "the report, when it is there)")
    p.set_defaults(func=_report)

    p = subparsers.add_parser("view", help="write a self-contained interactive HTML viewer of a BTF file")
    p.add_argument("file", help="BTF file (.btfz or Bonn .btf)")
    p.add_argument("-o", "--output", default="viewer.html", help="output HTML file (default viewer.html)")
    p.add_argument("--run", default=None, help="run directory: show its missing and flagged shots "
                   "(default: the run named in the file's provenance, when it is there)")
    p.add_argument("--stack", default=None, help="normtexture stack: show the shots it marks not usable")
    p.add_argument("--max-mb", type=float, default=24.0, help="texture data the page may embed, in MB "
                   "(default 24); larger files are box-subsampled and the page says so")
    p.set_defaults(func=_view)

    p = subparsers.add_parser("batch", help="postprocess and compress many runs on Dask (resumable)")
    p.add_argument("runs", nargs="+", metavar="RUN", help="run directories")
    p.add_argument("--scheduler", default=None, help="existing Dask scheduler, tcp://HOST:PORT "
                   "(default: a local cluster on 127.0.0.1)")
    p.add_argument("--workers", type=int, default=None, help="local cluster workers (default: cores that fit)")
    p.add_argument("--memory-limit", default="1.5GiB", help="memory limit per local worker (default 1.5GiB)")
    p.add_argument("--processor", default="auto", help="shot processor: auto (postprocessing), standin, "
                   "or module:attr")
    p.add_argument("--resolution", type=int, default=None, help="normtexture side in texels (processor option)")
    p.add_argument("--codec", default="pvpca", help="pvpca (split by view slot) or fullpca (Dask out of core)")
    p.add_argument("--components", type=int, default=16, help="PCA components (default 16)")
    p.add_argument("--json", default=None, help="also write the per-run outcomes as JSON here")
    p.set_defaults(func=_batch)

    p = subparsers.add_parser("demo", help="a complete simulated measurement: measure, postprocess, "
                              "compress, export .btf, report")
    p.add_argument("--out", default="demo-out", help="output root; each demo gets a new subdirectory")
    p.add_argument("--sampling", default=None, help="sampling scheme (default: a reduced scheme; --full: h2)")
    p.add_argument("--resolution", type=int, default=None, help="normtexture side (default 64; --full: 256)")
    p.add_argument("--material", default=None, help="simulated material (configs/materials/)")
    p.add_argument("--config", default=None, help="rig config (default configs/sim-rig.yaml)")
    p.add_argument("--seed", type=int, default=None, help="seed of the simulator (default 0)")
    p.add_argument("--spp", type=int, default=None, help="Mitsuba samples per pixel")
    p.add_argument("--time-scale", type=float, default=None, help="simulated rig speed-up (default 1000)")
    p.add_argument("--brackets", type=int, default=None, choices=(1, 2, 3),
                   help="most exposures per shot (auto exposure; default 3)")
    p.add_argument("--components", type=int, default=None,
                   help="per-view PCA components of the compressed file (default 8; --full: 16)")
    p.add_argument("--full", action="store_true", help="the full 81x81 H2 measurement at 256x256")
    p.add_argument("--stream", action=argparse.BooleanOptionalAction, default=None,
                   help="postprocess and compress inside the measurement (measure --postprocess; "
                   "default with --full, --no-stream runs them as stages after it)")
    p.add_argument("--resume", metavar="DIR", default=None,
                   help="go on with an earlier demo directory (OUT/demo-...) that stopped or failed: with its own "
                   "settings, the measurement resumed, the stages done kept and the rest run")
    p.set_defaults(func=_demo)

