"""H1 lights at the seed's raw size (3032 x 2008) through ``btfrig postprocess`` to 1024^2 float16, per view.

A synthetic run (:func:`btfrig.testing.synthrun.make_synthetic_run`, the stand-in renderer, which
knows each shot's true pose and actual directions) with the camera of ``configs/sim-rig-6mp.yaml``
(3032 x 2008, f = 8888.9 px, k1 = -0.04, k2 = 0.01), a few view directions (``--view-thetas``,
default the pole, 45, 75 and 85 deg, at each azimuth of ``--view-phi``, default 30 deg; the pole once)
and the lights of the H1 sampling
(every one of its 81 by default; ``--light-step N`` keeps every N-th), cross whites, a colour
chart and a dark; then, as its own child process, what

    btfrig postprocess RUN --resolution 1024 --dtype float16 --workers 1

runs (``postprocess_run``), with the synthetic run's pose prior ( :class:`btfrig.testing.synthrun.LookAtPrior`: a synthetic
run has no axes, so the prior is its stand-in rig's commanded look-at pose, which the run perturbs
by 0.3 deg and 0.5 mm as a real rig's positioning error moves the commanded pose)
and per view: sample shots registered (ok) / flagged, registration method counts, the
registration error against the truth (angle between the stack's measured view direction and the
shot's true actual one, and the same for the light, deg; ok shots), the postprocess's own estimate
of its registration error (texels), its stage seconds per shot (wall), and for the whole
postprocess the CPU seconds per sample shot (calibration included) and the peak RSS of the worker
(``os.wait4``'s ``ru_maxrss``: with ``--workers 1`` the one process that does all the work).

Usage::

    PYTHONPATH=. python benchmarks/h1_6mp.py [--view-thetas 0,45,75,85] [--view-phi 30] [--light-step 1]
        [--keep DIR [--reuse]]

Grazing rows at more azimuths (the markers the fit sees change with the azimuth), a light subset::

    PYTHONPATH=. python benchmarks/h1_6mp.py --view-thetas 75,85 --view-phi 0,45,90,135,180,225,270,315 \
        --light-step 16 --json benchmarks/out/h1_6mp_azimuths.json

Writes ``benchmarks/out/h1_6mp.json``. Cost: rendering about 1.5 CPU-s per 6 MP frame, postprocess
about 2.5 CPU-s per shot (docs/full-job.md); 4 views x 81 lights is 410 frames.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's btfrig

JSON_OUT = ROOT / "benchmarks" / "out" / "h1_6mp.json"
GIB = 2.0 ** 30
#: The lens of configs/sim-rig-6mp.yaml.
F_PX, DIST = 8888.9, (-0.04, 0.01, 0.0, 0.0, 0.0)


def run_child(argv, log: Path) -> dict:
    """Run ``argv`` (output to ``log``); its wall s, CPU s and peak RSS (bytes) from ``os.wait4``."""
    t0 = time.monotonic()
    with open(log, "w") as f:
        proc = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONPATH": str(ROOT)})
        _, status, ru = os.wait4(proc.pid, 0)
    rc = os.waitstatus_to_exitcode(status)
    if rc != 0:
        raise SystemExit(f"{' '.join(map(str, argv))} failed (exit {rc}); log: {log}")
    return {"wall_s": time.monotonic() - t0, "cpu_s": ru.ru_utime + ru.ru_stime, "peak_rss_bytes": ru.ru_maxrss * 1024}


def _angle_deg(a, b) -> np.ndarray:
    a = np.asarray(a, float) / np.linalg.norm(a, axis=-1, keepdims=True)
    b = np.asarray(b, float) / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.rad2deg(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


def view_angles(thetas, phis) -> list[tuple[float, float]]:
    """(theta, phi) deg of every view: each polar angle at each azimuth, the pole once."""
    return [(th, ph) for th in thetas for ph in (phis if th > 0 else phis[:1])]


def make_run(run: Path, *, views, light_step: int) -> dict:
    """Render the run; returns the truth (per shot) and the render's CPU seconds per frame."""
    from btfrig.frames import dir_from_angles
    from btfrig.sampling import get_sampling
    from btfrig.testing.synthetic import SynthCamera
    from btfrig.testing.synthrun import make_synthetic_run

    vd = np.array([dir_from_angles(np.deg2rad(th), np.deg2rad(ph)) for th, ph in views])
    ld = get_sampling("h1").dirs[::light_step]
    cam = SynthCamera(f_px=F_PX, dist=DIST)
    c0, t0 = time.process_time(), time.monotonic()
    truth = make_synthetic_run(run, cam=cam, view_dirs=vd, light_dirs=ld, white="cross", chart=True, supersample=2)
    cpu, wall = time.process_time() - c0, time.monotonic() - t0
    n_frames = sum(json.loads(line).get("type") == "shot" for line in (run / "journal.jsonl").read_text().splitlines())
    return {"truth": truth, "render_cpu_s": cpu, "render_wall_s": wall, "frames": n_frames}


def _true_dirs(p: dict, cam) -> dict:
    """The shot's true actual view and light directions from its true pose (R, t), derived as
    ``make_synthetic_run`` derives them: the lamp is the nominal light direction in the nominal
    look-at camera frame.

    Its truth records keep the plan's directions as ``nominal_view_dir`` / ``nominal_light_dir``
    (``view_dir`` / ``light_dir`` are the actual ones). Until 18 December this used ``view_dir`` /
    ``light_dir`` as the nominal ones, which put the light's truth 0.10 deg (mean) off and made every
    light error in the table about 0.1 deg too large.
    """
    from btfrig.testing.synthetic import look_at_pose

    R, t = np.asarray(p["R"], float), np.asarray(p["t"], float)
    R0, _ = look_at_pose(np.asarray(p.get("nominal_view_dir", p["view_dir"]), float), cam.distance)
    c = -R.T @ t
    ld = R.T @ (R0 @ np.asarray(p.get("nominal_light_dir", p["light_dir"]), float))
    return {"view_dir": c / np.linalg.norm(c), "light_dir": ld / np.linalg.norm(ld)}


def per_view_table(stack_path: Path, summary: dict, truth: dict, views) -> list[dict]:
    from btfrig.stackformat import open_stack

    st = open_stack(stack_path)
    vdir, ldir = np.asarray(st.view_dir[...]), np.asarray(st.light_dir[...])
    shots = {(e["view_index"], e["light_index"]): e for e in summary["shots"]}
    tr = {(p["view_index"], p["light_index"]): _true_dirs(p, truth["cam"]) for p in truth["shots"].values()
          if p.get("role") == "sample"}
    rows = []
    for v, (th, ph) in enumerate(views):
        es = [shots[k] for k in sorted(shots) if k[0] == v]
        ok = [e for e in es if e["ok"]]
        methods: dict = {}
        for e in es:
            m = e.get("registration_method", "none")
            methods[m] = methods.get(m, 0) + 1
        ev = [float(_angle_deg(vdir[v, e["light_index"]], tr[(v, e["light_index"])]["view_dir"])) for e in ok]
        el = [float(_angle_deg(ldir[v, e["light_index"]], tr[(v, e["light_index"])]["light_dir"])) for e in ok]
        est = [e["est_registration_error_texels"] for e in ok if "est_registration_error_texels" in e]
        stage = [sum(e.get("timing_s", {}).values()) for e in es]
        rows.append({"theta_deg": th, "phi_deg": ph, "shots": len(es), "ok": len(ok), "flagged": len(es) - len(ok),
                     "methods": methods, "view_err_deg_mean": float(np.mean(ev)) if ev else None,
                     "view_err_deg_max": float(np.max(ev)) if ev else None,
                     "light_err_deg_mean": float(np.mean(el)) if el else None,
                     "est_err_texels_mean": float(np.mean(est)) if est else None,
                     "stage_wall_s_per_shot": float(np.mean(stage)) if stage else None,
                     "flags": sorted({str(e.get("reason", "?"))[:90] for e in es if not e["ok"]})})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--view-thetas", default="0,45,75,85", help="view polar angles, deg (default %(default)s)")
    ap.add_argument("--view-phi", default="30", help="view azimuths, deg, comma-separated (default %(default)s)")
    ap.add_argument("--light-step", type=int, default=1, help="every N-th of H1's 81 lights (default every one)")
    ap.add_argument("--resolution", type=int, default=1024)
    ap.add_argument("--keep", default=None, help="keep the run and stack in this directory")
    ap.add_argument("--reuse", action="store_true", help="with --keep: reuse the rendered run and stack there")
    ap.add_argument("--json", default=str(JSON_OUT))
    args = ap.parse_args(argv)
    thetas = [float(x) for x in args.view_thetas.split(",")]
    views = view_angles(thetas, [float(x) for x in args.view_phi.split(",")])
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="btfrig-h1-6mp-"))
    work.mkdir(parents=True, exist_ok=True)
    run = work / "run"
    truth_file = work / "truth.pickle"
    import pickle

    try:
        if args.reuse and (run / "journal.jsonl").exists() and truth_file.exists():
            made = pickle.loads(truth_file.read_bytes())
        else:
            shutil.rmtree(run, ignore_errors=True)
            made = make_run(run, views=views, light_step=args.light_step)
            truth_file.write_bytes(pickle.dumps(made))
        n_lights = len(made["truth"]["light_dirs"])
        print(f"# synthetic run: 3032x2008 (f {F_PX} px, k1 {DIST[0]}, k2 {DIST[1]}), views at theta {thetas} deg "
              f"(phi {args.view_phi}; {len(views)} views), {n_lights} H1 lights (every {args.light_step}), cross whites, chart, dark: "
              f"{made['frames']} frames rendered in {made['render_cpu_s']:.0f} CPU-s = "
              f"{made['render_cpu_s'] / made['frames']:.2f} CPU-s per frame ({made['render_wall_s']:.0f} s wall)",
              flush=True)
        stack = work / "stack.zarr"
        pp_file = work / "postprocess-rusage.json"
        if args.reuse and pp_file.exists():
            r = json.loads(pp_file.read_text())
        else:
            shutil.rmtree(stack, ignore_errors=True)
            # ``btfrig postprocess`` with the synthetic run's pose prior (its stand-in rig's commanded look-at
            # pose: btfrig.testing.synthrun.LookAtPrior) where the command would build the rig's from the config
            code = ("import sys; from btfrig.postprocess.pipeline import postprocess_run; "
                    "from btfrig.testing.synthrun import synthetic_pose_prior; "
                    "postprocess_run(sys.argv[1], out=sys.argv[2], resolution=int(sys.argv[3]), dtype='float16', "
                    "workers=1, pose_prior_for=synthetic_pose_prior)")
            r = run_child([sys.executable, "-c", code, str(run), str(stack), str(args.resolution)],
                          work / "postprocess.log")
            pp_file.write_text(json.dumps(r))
        from btfrig.postprocess.pipeline import summary_path

        summary = json.loads(summary_path(stack).read_text())
        rows = per_view_table(stack, summary, made["truth"], views)
        n = summary["counts"]["sample_shots"]
        print(f"# postprocess to {args.resolution}^2 float16, 1 worker: {n} sample shots, counts {summary['counts']}; "
              f"{r['cpu_s']:.0f} CPU-s = {r['cpu_s'] / n:.2f} CPU-s per sample shot (calibration included), "
              f"{r['wall_s']:.0f} s wall; peak RSS of the worker {r['peak_rss_bytes'] / GIB:.2f} GiB; "
              f"calibration {summary['timing_s']['calibration']:.1f} s wall")
        print(f"{'view':>9} {'shots':>5} {'ok':>4} {'flag':>4}  {'methods':<34} {'view err deg':>16} "
              f"{'light err':>9} {'est err tx':>10} {'stage s/shot':>12}")
        for w in rows:
            meth = ", ".join(f"{k} {v}" for k, v in sorted(w["methods"].items()))
            ve = "-" if w["view_err_deg_mean"] is None else f"{w['view_err_deg_mean']:.3f} / {w['view_err_deg_max']:.3f}"
            le = "-" if w["light_err_deg_mean"] is None else f"{w['light_err_deg_mean']:.3f}"
            ee = "-" if w["est_err_texels_mean"] is None else f"{w['est_err_texels_mean']:.3f}"
            print(f"{w['theta_deg']:>4.0f}/{w['phi_deg']:<4.0f} {w['shots']:>5} {w['ok']:>4} {w['flagged']:>4}  {meth:<34} {ve:>16} "
                  f"{le:>9} {ee:>10} {w['stage_wall_s_per_shot']:>12.2f}")
            for f in w["flags"]:
                print(f"       flagged: {f}")
        print("# view err: mean / max angle between the measured and the true actual view direction (ok shots); "
              "light err: the same for the light; est err: postprocess's own estimate (texels); stage s/shot: "
              "wall seconds of its per-shot stages (loaded machine: the CPU-s above is the figure to trust)")
        out = {"views_deg": views, "lights": n_lights, "frames": made["frames"],
               "render_cpu_s_per_frame": made["render_cpu_s"] / made["frames"], "postprocess": r,
               "counts": summary["counts"], "rows": rows}
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=1))
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
