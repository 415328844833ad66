"""The pipeline's own noise floor, end to end, and which render settings of the simulated camera stay below it.

What it measures
----------------
Each row is one complete simulated measurement with the project's own commands,

    btfrig measure CFG --out RUN --sampling CSV --seed 0     # CFG = configs/sim-rig.yaml + a sim.render override
    btfrig postprocess RUN --resolution R

scored in the normtexture domain (linear sRGB reflectance factor; PSNR with data range
1.0 = a perfect white diffuser; over the valid texels of shots that are ok in every run)
against the simulator's ground truth

    btfrig groundtruth MATERIAL --sampling CSV --resolution R --spp N --max-depth D -o GT.zarr

(orthographic, texel by texel, colorimetric; see :mod:`btfrig.sim.groundtruth`).

* **floor** = PSNR(reference run vs ground truth). The reference renders converged
  (spectral, ``--ref-spp`` spp, depth 6), so what is left is what the *pipeline* adds:
  sensor noise, demosaicing, registration and resampling, white-reference division,
  colour calibration (the camera's metamerism), the rig's positioning error. A render
  setting whose own error, as it reaches the normtextures, is below this is invisible in
  the product, which is the criterion the issue sets ("defaults are the cheapest settings
  whose error is below the pipeline's own noise floor"). This replaces the earlier floor
  (the sensor's shot noise at 10 ms in the raw image, see ``sim_knobs.py``), which the
  pipeline never delivers: bracketing/HDR merging, demosaicing and resampling change the
  noise, and the other error sources above add to it.
* per candidate: **total** = PSNR(candidate vs ground truth) and its loss vs the floor (dB);
  **render part** = PSNR(candidate vs reference normtextures). Same ``--seed`` everywhere,
  so the rig's positioning error, the render seeds and the sensor seeds are the same in every
  run; at equal exposures the sensor noise is then the same realization (``btfrig.sim.sensor``
  draws one standard normal per photosite above 100 electrons, scaled by the pixel's own
  sigma: only the noise's amplitude follows the render, and the exact Poisson draws below
  100 electrons are the one part that decorrelates), so this isolates the render's own error
  as it reaches the normtextures (plus the reference's Monte Carlo noise, 1/16 of a 16-spp
  candidate's). "below floor": render-part MSE < floor MSE; "% floor": render-part MSE as
  a percentage of the floor's MSE.
* a **noise twin**: the reference config with another ``sim.seed`` and the same
  ``acquisition.seed`` (same poses and exposures; independent sensor and render noise).
  MSE(twin vs reference) / 2 bounds the sensor-noise share of the floor from above (it
  includes the reference's Monte Carlo noise), and MSE(twin vs reference) itself bounds how
  much sensor noise a candidate's render part could hold if it did not cancel.
* the ground truth's own Monte Carlo noise: a second, cheaper ground truth
  (``--gt-check-spp``) against the one used; the used one's share is that MSE times
  ``check_spp / (check_spp + gt_spp)`` (independent noise, variance ~ 1/spp).
* what the floor is made of: the floor again after a Gaussian blur of both stacks by 1
  and 2 texels (fine-detail errors: the 512 x 384 simulated camera puts ~0.7 px on a
  texel of a 256 x 256 normtexture at normal view, fewer at grazing), and after a
  per-channel least-squares gain (colour / exposure scale errors).
* all of it split by the view elevation of the sampling's rings (0 / 45 / 60 deg by default).
* seconds of wall and CPU per measured frame of ``btfrig measure`` (its children's CPU time
  from ``getrusage``, all threads; the machine is shared, so CPU-s is the figure to trust),
  frames per run (journal ``frames_done``; the auto-exposure test shots come on top), and
  the postprocess CPU-s.

Exposures: the reference runs with auto-exposure; its chosen exposure(s) (journal record
``exposure``) are then imposed on every other run. One exposure: ``policy: fixed``. A
bracket (``fixed`` supports one exposure only): auto-exposure clamped to the reference's
range, ``exposure_s = min_s = t_short`` and ``max_s = t_long``, with ``underexposed_level``
raised 4x so the darkest test shots always ask for at least ``t_long``; the test shots then
reproduce the reference's bracket exactly (same count, same float values). Every run's
exposures are printed in the header, marked where they differ from the reference's.

Camera intrinsics: every run is postprocessed twice. The main table imposes the rig
config's true intrinsics (``--camera true``: a ``camera_calibration.json`` from the config's
``camera`` section beside the stack, which ``btfrig postprocess`` then reuses); the second
table lets each run calibrate its camera from its own 12 chessboard shots (``own``, the pure
end-to-end pipeline). The self-calibration of the 512 x 384 simulated camera is weakly
conditioned: with a free principal point, runs that differ only in render noise gave cx from
239 to 370 px and k1 from -0.67 to +0.21 (truth 255.5 and -0.04), and the converged
reference's own calibration left its chart shot unregistrable (no colour calibration), so the
``own`` floor and render parts measured that scatter, not the render. Postprocess now holds
the principal point at the image centre; k1 still scatters. The ``own`` table shows each
run's fx, cx, cy, k1 and whether its chart was used.

Shots left out of every comparison: those whose recorded actual view or light direction is
more than ``--dir-tol-deg`` from the nominal one (the plan moves the light 8 deg away from
a view that coincides with it, ``rig.min_separation_deg``, so the v = l pairs are not the
ground truth's configuration), and shots flagged in any run.

Usage::

    PYTHONPATH=. python benchmarks/sim_noise_floor.py [--material corduroy] [--resolution 256]
        [--dirs 0:1:0,45:3:0,60:3:60] [--ref-spp 256] [--gt-spp 256] [--gt-check-spp 64]
        [--settings NAME,...] [--camera true|own] [--no-twin] [--keep DIR [--reuse]] [--quick]

``--dirs`` is a ring set ``THETA:COUNT:PHI_OFFSET,...`` (default: pole, 3 at 45 deg, 3 at 60
deg, 7 directions -> 49 sample shots). The grazing ring is at 60 deg because at 256 x 256
the postprocess flags grazing views of the 512 x 384 simulated camera (estimated registration
error > 0.5 texel): in trial runs none of 21 shots at 75 deg passed (reference) and 7 of 21 at
70 deg (camera RGB, 8 spp), all at 60 deg did (at 128 x 128 the limit is further out).
``--settings`` picks rows of :data:`SETTINGS` by name (``--list`` prints them). ``--quick``:
resolution 128 and three candidates. ``--keep DIR`` keeps the runs (else a temp dir is
removed); with ``--reuse`` a later call reuses the measurements and stacks there whose
derived config is unchanged. Writes ``benchmarks/out/sim_noise_floor.json``.

Expected runtime (2 shared cores, llvm variant, the 3-exposure bracket rendered once per
pose): about 18 min for the defaults at 256 x 256 (corduroy): ground truth 256 spp ~5 min
and 64 spp ~1 min, reference and noise twin ~3 min each, the seven candidates 15-40 s
each, each postprocess pass ~10 s. ``--quick`` takes about a third of that.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's btfrig, not whichever one the venv's editable install names

from btfrig.stackformat import open_stack  # noqa: E402

#: Candidate rows: (name, ``sim.render`` override on the rig config). Unnamed keys keep the
#: rig config's values (configs/sim-rig.yaml: spectral, 16 spp, multijitter, depth 3, mesh 4/mm).
SETTINGS = [
    ("spectral spp=16", {"spectral": True, "spp": 16}),
    ("spectral spp=16 depth=2", {"spectral": True, "spp": 16, "max_depth": 2}),
    ("camera RGB spp=4", {"spectral": False, "rgb_mode": "camera", "spp": 4}),
    ("camera RGB spp=8", {"spectral": False, "rgb_mode": "camera", "spp": 8}),
    ("camera RGB spp=16", {"spectral": False, "rgb_mode": "camera", "spp": 16}),
    ("camera RGB spp=32", {"spectral": False, "rgb_mode": "camera", "spp": 32}),
    ("camera RGB spp=8 depth=2", {"spectral": False, "rgb_mode": "camera", "spp": 8, "max_depth": 2}),
]
QUICK = ("spectral spp=16", "camera RGB spp=8", "camera RGB spp=8 depth=2")
REF_DEPTH = 6
TWIN_SIM_SEED = 1  # the noise twin's sim.seed (sensor + render noise); its acquisition.seed stays --seed
DEFAULT_DIRS = "0:1:0,45:3:0,60:3:60"
JSON_OUT = ROOT / "benchmarks" / "out" / "sim_noise_floor.json"


# ---------------------------------------------------------------- inputs

def parse_rings(text: str) -> list[tuple[float, int, float]]:
    """``"0:1:0,45:3:0"`` -> [(theta_deg, count, phi_offset_deg), ...]."""
    rings = []
    for part in text.split(","):
        f = part.strip().split(":")
        if len(f) not in (2, 3):
            raise SystemExit(f"--dirs: {part!r}: want THETA:COUNT[:PHI_OFFSET]")
        rings.append((float(f[0]), int(f[1]), float(f[2]) if len(f) == 3 else 0.0))
    return rings


def write_sampling(path: Path, rings) -> Path:
    from btfrig.pipeline.demo import demo_sampling_csv

    return demo_sampling_csv(path, rings=tuple(rings))


def derive_config(dest: Path, *, base: Path, material: str, resolution: int, render: dict,
                  exposure: dict | None = None, sim_seed: int | None = None, acq_seed: int | None = None) -> Path:
    """The rig config with this row's ``sim.render`` override (and exposure / seeds when given)."""
    data = yaml.safe_load(base.read_text()) or {}
    sim = data.setdefault("sim", {})
    sim["material"] = material
    sim.setdefault("renderer", "mitsuba")
    sim.setdefault("render", {}).update(render)
    if sim_seed is not None:
        sim["seed"] = int(sim_seed)
    data.setdefault("postprocess", {})["resolution"] = int(resolution)
    acq = data.setdefault("acquisition", {})
    if acq_seed is not None:
        acq["seed"] = int(acq_seed)
    if exposure:
        acq.setdefault("exposure", {}).update(exposure)
    dest.write_text(yaml.safe_dump(data, sort_keys=False))
    return dest


def imposed_exposure(rec: dict, policy: dict) -> dict:
    """An ``acquisition.exposure`` override that makes a run choose the reference's exposures."""
    ex = [e["exposure_s"] for e in rec["exposures"]]
    if len(ex) == 1:
        return {"policy": "fixed", "exposure_s": ex[0]}
    lo, hi = float(rec["t_short"]), float(rec["t_long"])
    return {"policy": "auto", "exposure_s": lo, "min_s": lo, "max_s": hi,
            "underexposed_level": min(4.0 * policy.get("underexposed_level", 0.02), 0.5 * policy.get(
                "saturation_level", 0.98))}


# ---------------------------------------------------------------- running

def _btfrig(*args) -> list[str]:
    return [sys.executable, "-m", "btfrig.cli", *map(str, args)]


def run_child(argv, log: Path) -> tuple[float, float]:
    """Run one command (output to ``log``); (wall s, CPU s of it and its threads/children)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    r0, t0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    with open(log, "w") as f:
        f.write("$ " + " ".join(map(str, argv)) + "\n")
        f.flush()
        p = subprocess.run(argv, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT, env=env)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    if p.returncode != 0:
        tail = "\n  ".join(log.read_text().splitlines()[-15:])
        raise SystemExit(f"failed (exit {p.returncode}): {' '.join(map(str, argv))}\n  {tail}")
    return wall, cpu


def journal(run: Path) -> dict:
    recs = [json.loads(line) for line in (run / "journal.jsonl").read_text().splitlines() if line.strip()]
    exp = next((r for r in recs if r["type"] == "exposure"), None)
    stop = next((r for r in recs if r["type"] == "stop"), None)
    return {"exposure": exp, "stop": stop, "frames": stop["frames_done"] if stop else None,
            "test_shots": len(exp.get("tests", [])) if exp else 0}


#: Postprocess passes over every measured run: ``true`` = the rig config's camera intrinsics
#: imposed (written as ``camera_calibration.json`` beside the stack, which postprocess reuses),
#: ``own`` = the run calibrates its camera from its own chessboard shots (pure end to end).
CAMERAS = ("true", "own")


def _stack_complete(path: Path) -> bool:
    try:
        return bool(open_stack(path, require_complete=False).attrs.get("complete", False))
    except Exception:  # noqa: BLE001 - missing or partial
        return False


def _measured(run: Path, cfg_text: str) -> bool:
    try:
        j = journal(run)
        t = json.loads((run / "timing.json").read_text())
        return (run / "derived.yaml").read_text() == cfg_text and j["stop"]["exit_status"] == "success" and \
            "measure_cpu_s" in t
    except (OSError, KeyError, TypeError, ValueError):
        return False


def stack_path(run: Path, camera: str) -> Path:
    return run / "normtextures.zarr" if camera == "own" else run / f"{camera}cam" / "normtextures.zarr"


def true_camera_json(cfg: Path, dest: Path) -> Path:
    """The config's camera intrinsics as a camera calibration file (postprocess reuses it)."""
    from btfrig.postprocess.calibrate import camera_from_config
    from btfrig.postprocess.camcal import save_camera

    cam = camera_from_config(yaml.safe_load(cfg.read_text()))
    if cam is None:
        raise SystemExit(f"{cfg}: no camera intrinsics to impose")
    dest.parent.mkdir(parents=True, exist_ok=True)
    save_camera(dest, cam)
    return dest


def _camera_facts(pp: dict) -> dict:
    c = pp.get("camera") or {}
    K, d = c.get("K"), c.get("dist") or [None]
    return {"source": c.get("source"), "fx": K[0][0] if K else None, "cx": K[0][2] if K else None,
            "cy": K[1][2] if K else None, "k1": d[0], "rms_px": c.get("rms_px"),
            "chart": bool(pp.get("colour_chart")), "colour_method": (pp.get("colour_chart") or {}).get("method"),
            "white_shots": (pp.get("white") or {}).get("shots_used"), "counts": pp.get("counts", {})}


def measure_and_postprocess(name: str, cfg: Path, run: Path, *, sampling: Path, seed: int | None, resolution: int,
                            reuse: bool, log=print) -> dict:
    """``btfrig measure`` into ``run``, then ``btfrig postprocess`` once per :data:`CAMERAS` mode."""
    cfg_text = cfg.read_text()
    logs = run.parent / f"{run.name}.logs"
    if reuse and _measured(run, cfg_text):
        t = json.loads((run / "timing.json").read_text())
        log(f"  {name}: reusing the measurement in {run}")
    else:
        if run.exists():
            shutil.rmtree(run)
        logs.mkdir(parents=True, exist_ok=True)
        argv = ["measure", cfg, "--out", run, "--sampling", sampling, "--quiet"]
        if seed is not None:
            argv += ["--seed", seed]
        mw, mc = run_child(_btfrig(*argv), logs / "measure.log")
        t = {"measure_wall_s": mw, "measure_cpu_s": mc}
        (run / "derived.yaml").write_text(cfg_text)
    pp_t = t.setdefault("postprocess", {})
    for cam in CAMERAS:
        out = stack_path(run, cam)
        if reuse and cam in pp_t and _stack_complete(out):
            continue
        if cam == "true":
            if out.parent.exists():
                shutil.rmtree(out.parent)
            true_camera_json(cfg, out.parent / "camera_calibration.json")
        else:  # calibrate afresh (postprocess would reuse a camera_calibration.json beside the stack)
            (out.parent / "camera_calibration.json").unlink(missing_ok=True)
            if out.exists():
                shutil.rmtree(out)
        logs.mkdir(parents=True, exist_ok=True)
        w, c = run_child(_btfrig("postprocess", run, "--resolution", resolution, "--out", out),
                         logs / f"postprocess_{cam}.log")
        pp_t[cam] = {"wall_s": w, "cpu_s": c}
    (run / "timing.json").write_text(json.dumps(t))
    j = journal(run)
    frames = j["frames"] or 1
    out = {"measure_wall_s": t["measure_wall_s"], "measure_cpu_s": t["measure_cpu_s"], "postprocess_s": pp_t,
           "postprocess_cpu_s": pp_t["own"]["cpu_s"], "frames": j["frames"], "test_shots": j["test_shots"],
           "wall_s_per_frame": t["measure_wall_s"] / frames, "cpu_s_per_frame": t["measure_cpu_s"] / frames,
           "exposures_s": [e["exposure_s"] for e in j["exposure"]["exposures"]] if j["exposure"] else [],
           "exposure_record": j["exposure"], "stacks": {cam: str(stack_path(run, cam)) for cam in CAMERAS},
           "calibration": {cam: _camera_facts(json.loads((stack_path(run, cam).parent / "postprocess.json")
                                                         .read_text())) for cam in CAMERAS}}
    log(f"  {name}: {j['frames']} frames + {j['test_shots']} test shots, measure {t['measure_wall_s']:.0f} s wall / "
        f"{t['measure_cpu_s']:.0f} CPU-s, postprocess {pp_t['own']['wall_s']:.0f} s / {pp_t['own']['cpu_s']:.0f} "
        f"CPU-s, exposures {fmt_exposures(out['exposures_s'])} ms", flush=True)
    return out


def fmt_exposures(ex) -> str:
    return "/".join(f"{1e3 * e:.4g}" for e in ex) if ex else "-"


# ---------------------------------------------------------------- metrics

def _angle_deg(a, b):
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    c = np.sum(a * b, -1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.rad2deg(np.arccos(np.clip(c, -1.0, 1.0)))


def direction_error_deg(stack):
    """(V, L) largest angle between a shot's recorded actual view/light direction and the nominal one."""
    av = _angle_deg(np.asarray(stack.view_dir[...]), stack.nominal_view_dir[:, None, :])
    al = _angle_deg(np.asarray(stack.light_dir[...]), stack.nominal_light_dir[None, :, :])
    return np.maximum(av, al)


class Accum:
    """Sum of squared errors and count per group ("all" and each view elevation)."""

    def __init__(self):
        self.sse, self.n = {}, {}

    def add(self, group, a, b, mask):
        d = (a[mask] - b[mask]).ravel()
        for g in ("all", group):
            self.sse[g] = self.sse.get(g, 0.0) + float(d @ d)
            self.n[g] = self.n.get(g, 0) + d.size

    def mse(self, g="all"):
        return self.sse[g] / self.n[g] if self.n.get(g) else float("nan")


def psnr(mse) -> float:
    if mse is None or math.isnan(mse):
        return float("nan")
    return 10.0 * math.log10(1.0 / mse) if mse > 0 else float("inf")


def _blurred(x, m, sigma):
    """Gaussian blur (sigma texels) of a (H, W, 3) texture and the mask eroded by 3 sigma."""
    from scipy.ndimage import binary_erosion, gaussian_filter

    k = int(math.ceil(3 * sigma))
    return gaussian_filter(x, (sigma, sigma, 0)), binary_erosion(m, iterations=k, border_value=0)


def compare(runs: dict, ref: str, gt_path: Path, *, camera: str, twin: str | None, dir_tol_deg: float,
            gt_check: Path | None = None, check_share: float = 0.0):
    """All metrics of the ``camera`` postprocess pass over the common shot set: (per-run dict, facts dict)."""
    gt = open_stack(gt_path)
    stacks = {k: open_stack(v["stacks"][camera]) for k, v in runs.items()}
    V, L = gt.shape[:2]
    for k, s in stacks.items():
        if s.shape != gt.shape:
            raise SystemExit(f"{k}: stack shape {s.shape} != ground truth {gt.shape}")
    dir_err = {k: direction_error_deg(s) for k, s in stacks.items()}
    ok = {k: np.asarray(s.shot_ok[...]) for k, s in stacks.items()}
    moved = np.zeros((V, L), bool)
    for k in stacks:
        moved |= dir_err[k] > dir_tol_deg
    all_ok = np.logical_and.reduce(list(ok.values()))
    use = all_ok & ~moved
    theta_v = np.rint(np.rad2deg(np.arccos(np.clip(gt.nominal_view_dir[:, 2], -1, 1)))).astype(int)
    vs_gt = {k: Accum() for k in stacks}
    vs_ref = {k: Accum() for k in stacks if k != ref}
    gt_self, blur1, blur2, gain = Accum(), Accum(), Accum(), Accum()
    gt2 = open_stack(gt_check) if gt_check else None
    texels = 0
    for v in range(V):
        for li in range(L):
            if not use[v, li]:
                continue
            g = np.asarray(gt.normtex[v, li], np.float64)
            m = np.asarray(gt.valid[v, li]).copy()
            tex = {}
            for k, s in stacks.items():
                tex[k] = np.asarray(s.normtex[v, li], np.float64)
                m &= np.asarray(s.valid[v, li])
            if not m.any():
                continue
            texels += int(m.sum())
            grp = str(theta_v[v])
            for k in stacks:
                vs_gt[k].add(grp, tex[k], g, m)
                if k != ref:
                    vs_ref[k].add(grp, tex[k], tex[ref], m)
            if gt2 is not None:
                gt_self.add(grp, np.asarray(gt2.normtex[v, li], np.float64), g, m)
            x = tex[ref]
            for sigma, acc in ((1.0, blur1), (2.0, blur2)):
                xb, mb = _blurred(x, m, sigma)
                gb, _ = _blurred(g, m, sigma)
                acc.add(grp, xb, gb, mb)
            kch = (x[m] * g[m]).sum(0) / np.maximum((x[m] ** 2).sum(0), 1e-30)
            gain.add(grp, x * kch, g, m)
    groups = ["all"] + [str(t) for t in sorted(set(theta_v.tolist()))]
    floor = {g: vs_gt[ref].mse(g) for g in groups}
    res = {}
    for k in stacks:
        r = {"flagged": int((~ok[k]).sum()), "total_mse": {g: vs_gt[k].mse(g) for g in groups}}
        r["total_psnr"] = {g: psnr(r["total_mse"][g]) for g in groups}
        r["loss_vs_floor_db"] = {g: r["total_psnr"][g] - psnr(floor[g]) for g in groups}
        if k != ref:
            rm = {g: vs_ref[k].mse(g) for g in groups}
            r["render_mse"] = rm
            r["render_psnr"] = {g: psnr(rm[g]) for g in groups}
            if k != twin:
                r["below_floor"] = {g: bool(rm[g] < floor[g]) if not math.isnan(rm[g]) else None for g in groups}
        res[k] = r
    facts = {"groups": groups, "floor_mse": floor, "floor_psnr": {g: psnr(floor[g]) for g in groups},
             "floor_blur1_psnr": {g: psnr(blur1.mse(g)) for g in groups},
             "floor_blur2_psnr": {g: psnr(blur2.mse(g)) for g in groups},
             "floor_gain_corrected_psnr": {g: psnr(gain.mse(g)) for g in groups},
             "shots": int(V * L), "shots_compared": int(use.sum()), "shots_direction_moved": int(moved.sum()),
             "shots_flagged_in_some_run": int((~all_ok & ~moved).sum()), "texels_compared": texels,
             "direction_error_deg_used_max": float(max(dir_err[k][use].max() for k in stacks)) if use.any() else None,
             "direction_error_deg_used_mean": float(np.mean([dir_err[k][use].mean() for k in stacks]))
             if use.any() else None,
             "shots_per_group": {str(t): int(use[theta_v == t].sum()) for t in sorted(set(theta_v.tolist()))},
             "flagged_per_group": {k: {str(t): int((~ok[k])[theta_v == t].sum()) for t in sorted(set(theta_v.tolist()))}
                                   for k in stacks}}
    if twin:
        facts["sensor_noise_psnr_bound"] = {g: psnr(vs_ref[twin].mse(g) / 2) for g in groups}
    if gt2 is not None:
        facts["gt_check_vs_gt_psnr"] = {g: psnr(gt_self.mse(g)) for g in groups}
        facts["gt_noise_psnr"] = {g: psnr(gt_self.mse(g) * check_share) for g in groups}
        facts["gt_noise_share_of_floor"] = {g: gt_self.mse(g) * check_share / floor[g] for g in groups}
    return res, facts


# ---------------------------------------------------------------- report

def _f(x, w=7, p=2):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return f"{'-':>{w}}"
    if isinstance(x, float) and math.isinf(x):
        return f"{'inf':>{w}}"
    return f"{x:>{w}.{p}f}"


def _by(d, groups):
    return " / ".join(_f(d.get(g), 0, 1).strip() for g in groups)


def print_report(args, rows, runs, res, facts, gt_info, exposure_note, out=print):
    groups = facts["groups"]
    elev = groups[1:]
    ge = f"(all / view {' / '.join(elev)} deg)"
    out(f"# {args.material}, directions {args.dirs} -> {facts['shots']} sample shots, normtextures "
        f"{args.resolution}x{args.resolution}, seed {args.seed}, {args.config}; PSNR: linear sRGB reflectance "
        f"factor, data range 1.0")
    gtl = (f"# ground truth: btfrig groundtruth, spp {args.gt_spp}, depth {args.gt_max_depth}, mesh "
           f"{args.gt_mesh:g}/mm ({gt_info['gt']['wall_s']:.0f} s wall, {gt_info['gt']['cpu_s']:.0f} CPU-s)")
    if "gt_noise_psnr" in facts:
        gtl += (f"; {args.gt_check_spp}-spp twin vs it {_by(facts['gt_check_vs_gt_psnr'], groups)} dB, so its own "
                f"noise {_by(facts['gt_noise_psnr'], groups)} dB {ge} = "
                f"{100 * facts['gt_noise_share_of_floor']['all']:.1f} % of the floor MSE")
    out(gtl)
    out(f"# compared: {facts['shots_compared']} of {facts['shots']} shots "
        f"({' / '.join(str(facts['shots_per_group'][g]) for g in elev)} at view {' / '.join(elev)} deg; left out: "
        f"{facts['shots_direction_moved']} with light or view > {args.dir_tol_deg:g} deg from nominal (min. "
        f"separation), {facts['shots_flagged_in_some_run']} flagged in some run), {facts['texels_compared']} "
        f"texels valid everywhere; remaining direction error mean {facts['direction_error_deg_used_mean']:.2f}, "
        f"max {facts['direction_error_deg_used_max']:.2f} deg")
    cam = args.camera
    nochart = [n for n in runs if not runs[n]["calibration"][cam]["chart"]]
    out("# camera: " + ("the config's true intrinsics imposed on every run" if cam == "true" else
                         "each run's own calibration") + "; colour chart registered in "
        f"{len(runs) - len(nochart)} of {len(runs)} runs" + (f" (NOT in: {', '.join(nochart)})" if nochart else ""))
    out("# exposures (ms): " + "; ".join(f"{n}: {fmt_exposures(runs[n]['exposures_s'])}" for n in runs))
    out(f"# {exposure_note}")
    out(f"# floor = PSNR(reference vs ground truth) {_by(facts['floor_psnr'], groups)} dB {ge}; blurred 1 / 2 "
        f"texels: {facts['floor_blur1_psnr']['all']:.1f} / {facts['floor_blur2_psnr']['all']:.1f} dB; "
        f"per-channel gain fitted: {facts['floor_gain_corrected_psnr']['all']:.1f} dB"
        + (f"; sensor noise (twin, halved) <= {_by(facts['sensor_noise_psnr_bound'], groups)} dB"
           if "sensor_noise_psnr_bound" in facts else ""))
    w = max(26, max(len(n) for n in runs) + 1)
    out(f"{'setting':<{w}}{'frames':>7}{'wall/fr':>8}{'CPU/fr':>8}{'pp CPU':>7}{'flagged':>8}{'total dB':>9}"
        f"{'vs floor':>9}{'render dB':>10}{'% floor':>8}  below floor")
    for n in runs:
        r, t = res[n], runs[n]
        role = rows[n]["role"]
        share = 100 * r["render_mse"]["all"] / facts["floor_mse"]["all"] if "render_mse" in r else None
        rnd = r.get("render_psnr", {}).get("all")
        bf = r.get("below_floor", {}).get("all")
        if role != "candidate":
            below = "(floor)" if role == "reference" else "(noise twin: 2x sensor noise)"
        else:
            below = "-" if bf is None else "yes" if bf else "no"
        out(f"{n:<{w}}{t['frames']:>7}{t['wall_s_per_frame']:>8.2f}{t['cpu_s_per_frame']:>8.2f}"
            f"{t['postprocess_cpu_s']:>7.0f}{r['flagged']:>8}{_f(r['total_psnr']['all'], 9)}"
            f"{_f(r['loss_vs_floor_db']['all'], 9)}{_f(rnd, 10)}{_f(share, 8, 1)}  {below}")
    out("\n## by view elevation (deg): total PSNR dB | render part dB | below floor | flagged shots")
    hdr = "".join(f"{'tot ' + g:>8}" for g in elev) + " |" + "".join(f"{'rnd ' + g:>8}" for g in elev) + " |" + \
        "".join(f"{'<fl ' + g:>7}" for g in elev) + " |" + "".join(f"{'fl ' + g:>6}" for g in elev)
    out(f"{'setting':<{w}}{hdr}")
    for n in runs:
        r = res[n]
        rp = r.get("render_psnr", {})
        bf = r.get("below_floor", {})
        fl = facts["flagged_per_group"][n]
        out(f"{n:<{w}}" + "".join(_f(r["total_psnr"][g], 8) for g in elev) + " |"
            + "".join(_f(rp.get(g), 8) for g in elev) + " |"
            + "".join(f"{'-' if bf.get(g) is None else 'yes' if bf[g] else 'no':>7}" for g in elev) + " |"
            + "".join(f"{fl[g]:>6}" for g in elev))


def print_other(args, rows, runs, res, facts, *, camera: str, out=print):
    """A compact table of the other postprocess pass (each run's own camera calibration, or the true one)."""
    groups = facts["groups"]
    what = "each run's own camera calibration (its 12 chessboard shots)" if camera == "own" else \
        "the config's true camera intrinsics"
    out(f"\n## the same runs postprocessed with {what}: {facts['shots_compared']} shots compared; floor "
        f"{_by(facts['floor_psnr'], groups)} dB (all / view {' / '.join(groups[1:])} deg), per-channel gain fitted "
        f"{facts['floor_gain_corrected_psnr']['all']:.1f} dB")
    w = max(26, max(len(n) for n in runs) + 1)
    out(f"{'setting':<{w}}{'flagged':>8}{'chart':>6}{'fx':>8}{'cx':>7}{'cy':>7}{'k1':>7}{'total dB':>9}{'vs floor':>9}"
        f"{'render dB':>10}  below floor")
    for n in runs:
        r, c = res[n], runs[n]["calibration"][camera]
        bf = r.get("below_floor", {}).get("all")
        role = rows[n]["role"]
        below = "(floor)" if role == "reference" else "(twin)" if role == "twin" else "-" if bf is None else \
            "yes" if bf else "no"
        out(f"{n:<{w}}{r['flagged']:>8}{'ok' if c['chart'] else 'NONE':>6}{_f(c['fx'], 8, 1)}{_f(c['cx'], 7, 1)}"
            f"{_f(c['cy'], 7, 1)}{_f(c['k1'], 7, 3)}{_f(r['total_psnr']['all'], 9)}"
            f"{_f(r['loss_vs_floor_db']['all'], 9)}{_f(r.get('render_psnr', {}).get('all'), 10)}  {below}")


# ---------------------------------------------------------------- main

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--material", default="corduroy")
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--dirs", default=DEFAULT_DIRS, help="rings THETA:COUNT:PHI_OFFSET,... (default %(default)s)")
    ap.add_argument("--config", default="configs/sim-rig.yaml")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ref-spp", type=int, default=256)
    ap.add_argument("--gt-spp", type=int, default=256)
    ap.add_argument("--gt-max-depth", type=int, default=REF_DEPTH)
    ap.add_argument("--gt-mesh", type=float, default=None, help="ground-truth mesh density (default: the rig's)")
    ap.add_argument("--gt-check-spp", type=int, default=64,
                    help="a second, cheaper ground truth: estimates the used one's own noise (0: skip)")
    ap.add_argument("--settings", default=None, help="comma-separated SETTINGS names (default: all)")
    ap.add_argument("--list", action="store_true", help="print the SETTINGS names and exit")
    ap.add_argument("--no-twin", action="store_true", help="skip the noise twin (the sensor-noise bound)")
    ap.add_argument("--dir-tol-deg", type=float, default=1.0)
    ap.add_argument("--camera", choices=CAMERAS, default="true",
                    help="camera intrinsics of the main table: the config's (true) or each run's own calibration; "
                         "the other is summarised below it")
    ap.add_argument("--keep", default=None, help="keep the runs in this directory")
    ap.add_argument("--reuse", action="store_true", help="with --keep: reuse complete runs of identical configs")
    ap.add_argument("--quick", action="store_true", help=f"resolution 128, rows {', '.join(QUICK)}")
    ap.add_argument("--json", default=str(JSON_OUT))
    args = ap.parse_args(argv)
    if args.list:
        for n, o in SETTINGS:
            print(f"{n:<28} {o}")
        return 0
    if args.quick:
        args.resolution = 128 if args.resolution == 256 else args.resolution
        args.settings = args.settings or ",".join(QUICK)
    names = [s.strip() for s in args.settings.split(",")] if args.settings else [n for n, _ in SETTINGS]
    known = dict(SETTINGS)
    for n in names:
        if n not in known:
            raise SystemExit(f"--settings: unknown {n!r} (known: {list(known)})")
    config = Path(args.config)
    config = config if config.is_absolute() or config.exists() else ROOT / config
    base = yaml.safe_load(config.read_text()) or {}
    if args.gt_mesh is None:
        args.gt_mesh = float(((base.get("sim") or {}).get("render") or {}).get("mesh_texels_per_mm", 4.0))
    t_start = time.perf_counter()
    if args.keep:
        work = Path(args.keep)
        work.mkdir(parents=True, exist_ok=True)
    else:
        work = Path(tempfile.mkdtemp(prefix="sim_noise_floor_"))
    try:
        rings = parse_rings(args.dirs)
        sampling = write_sampling(work / "sampling.csv", rings)
        print(f"# work dir {work}", flush=True)
        # ground truth (and its convergence check)
        gt_info = {}
        gts = [("gt", args.gt_spp)] + ([("gt_check", args.gt_check_spp)] if args.gt_check_spp else [])
        for tag, spp in gts:
            gtp = work / f"{tag}_{args.material}_{args.resolution}_{spp}spp_d{args.gt_max_depth}.zarr"
            timing = gtp.with_suffix(".timing.json")
            try:
                done = args.reuse and open_stack(gtp, require_complete=False).attrs.get("complete", False) and timing.exists()
            except Exception:  # noqa: BLE001 - missing or partial: render it
                done = False
            if not done:
                w, c = run_child(_btfrig("groundtruth", args.material, "--sampling", sampling, "--resolution",
                                         args.resolution, "--spp", spp, "--max-depth", args.gt_max_depth,
                                         "--mesh-texels-per-mm", args.gt_mesh, "--overwrite", "-o", gtp),
                                 work / f"{tag}.log")
                timing.write_text(json.dumps({"wall_s": w, "cpu_s": c}))
            gt_info[tag] = {"path": str(gtp), "spp": spp, **json.loads(timing.read_text())}
            print(f"  ground truth {spp} spp: {gt_info[tag]['wall_s']:.0f} s wall / {gt_info[tag]['cpu_s']:.0f} "
                  f"CPU-s", flush=True)
        # reference (auto exposure), then every other run at its exposures
        rows = {}
        runs = {}
        ref_name = f"reference spectral spp={args.ref_spp} depth={REF_DEPTH}"
        ref_render = {"spectral": True, "spp": args.ref_spp, "max_depth": REF_DEPTH}
        cfg = derive_config(work / "ref.yaml", base=config, material=args.material, resolution=args.resolution,
                            render=ref_render)
        rows[ref_name] = {"role": "reference", "render": ref_render}
        runs[ref_name] = measure_and_postprocess(ref_name, cfg, work / "run_ref", sampling=sampling, seed=args.seed,
                                                 resolution=args.resolution, reuse=args.reuse)
        rec = runs[ref_name]["exposure_record"]
        from btfrig.acquisition.schema import EXPOSURE

        policy = {**EXPOSURE.validate(None, "exposure"),
                  **(((base.get("acquisition") or {}).get("exposure")) or {})}
        imposed = imposed_exposure(rec, policy)
        todo = []
        if not args.no_twin:
            todo.append((f"noise twin (sim.seed={TWIN_SIM_SEED})", "twin", ref_render, "run_twin"))
        todo += [(n, "candidate", known[n], f"run_{i:02d}") for i, n in enumerate(names)]
        for name, role, render, d in todo:
            twin = role == "twin"
            cfg = derive_config(work / f"{d}.yaml", base=config, material=args.material, resolution=args.resolution,
                                render=render, exposure=imposed, sim_seed=TWIN_SIM_SEED if twin else None,
                                acq_seed=args.seed if twin else None)
            rows[name] = {"role": role, "render": render}
            runs[name] = measure_and_postprocess(name, cfg, work / d, sampling=sampling,
                                                 seed=None if twin else args.seed, resolution=args.resolution,
                                                 reuse=args.reuse)
        ref_ex = runs[ref_name]["exposures_s"]
        mismatch = [n for n in runs if runs[n]["exposures_s"] != ref_ex]
        exposure_note = (f"reference: auto-exposure chose {len(ref_ex)} exposure(s); imposed on the others as "
                         f"{imposed}; " + (f"MISMATCH in: {', '.join(mismatch)}" if mismatch else
                                           "every run has exactly the reference's exposures"))
        twin_name = next((n for n in rows if rows[n]["role"] == "twin"), None)
        results = {}
        for cam in (args.camera, *[c for c in CAMERAS if c != args.camera]):
            results[cam] = compare(runs, ref_name, Path(gt_info["gt"]["path"]), camera=cam, twin=twin_name,
                                   dir_tol_deg=args.dir_tol_deg,
                                   gt_check=Path(gt_info["gt_check"]["path"]) if "gt_check" in gt_info else None,
                                   check_share=args.gt_check_spp / (args.gt_check_spp + args.gt_spp))
        print()
        print_report(args, rows, runs, *results[args.camera], gt_info, exposure_note)
        for cam in results:
            if cam != args.camera:
                print_other(args, rows, runs, *results[cam], camera=cam)
        total = time.perf_counter() - t_start
        ru = resource.getrusage(resource.RUSAGE_CHILDREN)
        print(f"\n# total {total / 60:.1f} min wall, {(ru.ru_utime + ru.ru_stime) / 60:.1f} CPU-min of the commands")
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        clean = {n: {k: v for k, v in r.items() if k != "exposure_record"} for n, r in runs.items()}
        out.write_text(json.dumps({
            "args": vars(args), "work_dir": str(work) if args.keep else None, "imposed_exposure": imposed,
            "exposure_mismatch": mismatch, "ground_truth": gt_info,
            "facts": {cam: results[cam][1] for cam in results},
            "rows": {n: {**rows[n], **clean[n], "metrics": {cam: results[cam][0][n] for cam in results}}
                     for n in runs}, "total_s": total,
        }, indent=1, default=float, allow_nan=True))
        print(f"# wrote {out}")
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
