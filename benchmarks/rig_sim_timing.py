"""Latency of driver transactions against the simulated devices, and predicted vs simulated move times.

Runs the real drivers (Station) against SimRig on pseudo-terminals, from configs/sim-rig.yaml
without the camera. Prints two tables:

1. round-trip latency (wall clock, ms) per transaction kind;
2. per time scale, for random poses: the planner's prediction (``btfrig.rig.motion.move_time``
   without settle times) vs the simulated duration the Station observed (sim clock) and the
   wall-clock time;
3. per time scale, a whole small run (``btfrig measure``, planar renderer, a CSV of
   ``--dirs`` directions, calibration shots included): the planner's prediction
   (``btfrig.acquisition.plan.predict_run_time`` over the journaled shots with the exposures
   the auto-exposure chose) vs the simulated time between the first and the last trigger
   (``sim_time_s`` of the journal's shot records), and the run's wall-clock time.

``inf`` is "as fast as possible" (no pacing). Usage:
``.venv/bin/python benchmarks/rig_sim_timing.py [--n 200] [--moves 5] [--dirs 3]``
"""

from __future__ import annotations

import argparse
import math
import copy
import statistics
import time
from pathlib import Path

import numpy as np
import yaml

from btfrig.config import Config
from btfrig.rig.dynamixel import ADDR
from btfrig.rig.kinematics import RigModel
from btfrig.rig.motion import trapezoid_time
from btfrig.rig.station import Station
from btfrig.sim.rig import SimRig

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "sim-rig.yaml"


def config() -> Config:
    data = yaml.safe_load(CONFIG.read_text())
    data["rig"]["devices"] = {k: v for k, v in data["rig"]["devices"].items() if v["type"] != "camera"}
    return Config.from_dict(copy.deepcopy(data), str(CONFIG))


def timed(fn, n):
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def latency_table(n: int) -> None:
    cfg = config()
    with SimRig(cfg, seed=0, time_scale=1.0) as sim, Station.from_config(cfg, ports=sim.ports, idle=sim.clock.idle) as st:
        bus, ids = st["yaw"].bus, [st[a].id for a in ("yaw", "tilt", "roll")]
        rows = [
            ("dynamixel read 4 B (present position)", lambda: bus.read_uint(1, ADDR["present_position"], 4)),
            ("dynamixel write 1 B (LED)", lambda: bus.write_uint(1, 65, 1, 0)),
            ("dynamixel sync read 3 ids x 4 B", lambda: bus.sync_read(ADDR["present_position"], 4, ids)),
            ("Station.read_positions (sync read + GRBL ?)", st.read_positions),
            ("GRBL status report ?", st["rail"].ctl.status),
            ("lamp query STAT:LAMP?", st.lamp.state),
            ("lamp command + SYST:ERR?", lambda: st.lamp.command("SOUR:POW 150")),
        ]
        print(f"\nround trip, wall clock, {n} each (ms)")
        print(f"{'transaction':46s} {'median':>8s} {'p95':>8s} {'max':>8s}")
        for name, fn in rows:
            ms = sorted(timed(fn, n))
            print(f"{name:46s} {statistics.median(ms):8.3f} {ms[int(0.95 * len(ms)) - 1]:8.3f} {ms[-1]:8.3f}")


def move_table(scales, moves: int) -> None:
    cfg = config()
    model = RigModel.from_config(cfg)
    rng = np.random.default_rng(1)
    print(f"\nmoves: planner prediction vs simulated duration ({moves} random poses per scale)")
    print(f"{'time_scale':>10s} {'predicted s':>12s} {'simulated s':>12s} {'excess s':>9s} {'excess %':>9s} "
          f"{'wall s':>8s}")
    for scale in scales:
        with SimRig(cfg, seed=0, time_scale=scale) as sim, Station.from_config(cfg, ports=sim.ports, idle=sim.clock.idle) as st:
            st.torque(True)
            cur = st.read_positions()
            pred = simd = wall = 0.0
            for _ in range(moves):
                pose = {"rail": rng.uniform(-30, 30), "yaw": rng.uniform(-90, 90), "tilt": rng.uniform(0, 75),
                        "roll": rng.uniform(-90, 90)}
                pred += max(trapezoid_time(pose[k] - cur[k], model.axes[k].max_speed, model.axes[k].accel)
                            for k in pose)
                t0, w0 = sim.clock.now(), time.perf_counter()
                cur = st.move(pose).wait(600.0)
                simd += sim.clock.now() - t0
                wall += time.perf_counter() - w0
            print(f"{scale:10g} {pred:12.3f} {simd:12.3f} {simd - pred:9.3f} {100 * (simd - pred) / pred:9.2f} "
                  f"{wall:8.3f}")


def run_table(scales, n_dirs: int) -> None:
    import tempfile

    from btfrig.acquisition.cli import measure
    from btfrig.acquisition.plan import predict_run_time
    from btfrig.acquisition.schedule import AxisModel
    from btfrig.runformat import read_journal

    data = yaml.safe_load(CONFIG.read_text())
    data["camera"].update(width=64, height=48, intrinsics={"fx": 208.3, "fy": 208.3, "cx": 31.5, "cy": 23.5})
    data["rig"]["devices"]["lamp"]["options"] = {"warmup_s": 2.0}  # keep the real-time row short
    data["sim"].update(renderer="planar")
    data["acquisition"] = {"calibration": {"geocal_poses": 0}}
    cfg = Config.from_dict(copy.deepcopy(data), str(CONFIG))
    model = AxisModel.from_rig(RigModel.from_config(cfg))
    cam = cfg.section("camera")
    print(f"\nwhole run: planner prediction vs simulated time, first to last trigger ({n_dirs} directions, "
          "planar renderer, 64x48)")
    print(f"{'time_scale':>10s} {'frames':>7s} {'predicted s':>12s} {'simulated s':>12s} {'excess %':>9s} "
          f"{'wall s':>8s}")
    with tempfile.TemporaryDirectory() as tmp:
        csv = Path(tmp) / "dirs.csv"
        th = np.linspace(0.0, 60.0, n_dirs)
        csv.write_text("theta_deg,phi_deg\n" + "".join(f"{t:.1f},{(37.0 * i) % 360:.1f}\n" for i, t in enumerate(th)))
        cfg_path = Path(tmp) / "bench.yaml"
        cfg_path.write_text(yaml.safe_dump(data, sort_keys=False))
        for scale in scales:
            out = Path(tmp) / f"run-{scale:g}"
            w0 = time.perf_counter()
            rc = measure(cfg_path, out, sampling=str(csv), time_scale=scale, progress=False)
            wall = time.perf_counter() - w0
            recs = read_journal(out)
            shots = sorted((r for r in recs if r["type"] == "shot"), key=lambda r: r["sim_time_s"])
            expo = sorted({(r["bracket_index"], r["exposure_s"]) for r in shots})
            ex = [e + float(cam.get("trigger_latency_s", 0.0)) for _, e in expo]
            by_shot = [{"positions": r["commanded"], "target": r["target"], "lamp": r["lamp"]}
                       for r in {r["shot"]: r for r in shots}.values()]
            start = model.positions_array(by_shot[:1])[0]
            # the planner's model from the first trigger on: its last download is not in the span
            pred = predict_run_time(model, by_shot[1:], exposures_s=ex, transfer_s=float(cam["transfer_time_s"]),
                                    start=start, before=by_shot[0]) - float(cam["transfer_time_s"])
            sim = shots[-1]["sim_time_s"] - shots[0]["sim_time_s"]
            print(f"{scale:10g} {len(shots):7d} {pred:12.2f} {sim:12.2f} {100 * (sim - pred) / pred:9.2f} "
                  f"{wall:8.2f}{'' if rc == 0 else f'  (exit {rc})'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200, help="transactions per kind")
    ap.add_argument("--moves", type=int, default=5, help="random poses per time scale")
    ap.add_argument("--scales", type=float, nargs="+", default=[1.0, 10.0, 100.0, 1000.0, math.inf])
    ap.add_argument("--dirs", type=int, default=3, help="directions of the whole-run table (dirs^2 sample shots)")
    ap.add_argument("--run-scales", type=float, nargs="+", default=[1.0, 100.0, 1000.0, math.inf])
    args = ap.parse_args()
    latency_table(args.n)
    move_table(args.scales, args.moves)
    run_table(args.run_scales, args.dirs)


if __name__ == "__main__":
    main()
