"""The sampling trade: rig time and file size against the error of the interpolated BTF.

For each sampling scheme (25, 41, 81 = H2 and 151 = Bonn dome directions, used for both
views and lights) this prints

- the predicted rig time of the whole measurement on the reference rig
  (``btfrig.acquisition.cli.prepare_plan``: the engine's pose solver and scheduler, as
  ``btfrig measure --dry-run`` reports it);
- the per-view PCA file size (c = 16, float16), from the codec run on the rendered view
  slots and scaled to the scheme's V slots (every slot stores the same arrays);
- the error of the BTF at held-out directions (in no scheme): ground truth rendered there
  vs. the scheme's BTF interpolated with the 4 nearest view x 4 nearest light directions
  (``btfrig.compress.evaluate``, ``nearest4``), both uncompressed and after pvpca.

Stand-in, said plainly: a scheme is "measured" by the simulator's ground-truth renderer
(``btfrig.sim.groundtruth``: orthographic, noise-free) at the scheme's directions, not by
a simulated rig run with registration. Only the view slots that the held-out views
interpolate from are rendered (their full light sets), which is all the error needs.

Usage: ``python benchmarks/sampling_tradeoff.py [--res 16] [--spp 4] [--material woven]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

SCHEMES = {
    "rings25": [(0.0, 1, 0.0), (22.5, 6, 0.0), (45.0, 8, 0.0), (67.5, 10, 0.0)],
    "rings41": [(0.0, 1, 0.0), (18.0, 6, 0.0), (36.0, 10, 0.0), (54.0, 12, 0.0), (72.0, 12, 0.0)],
    "h2": "h2",
    "dome151": "dome151",
}


def held_out(rng, n, schemes, *, min_sep_deg=4.0, theta_deg=(8.0, 70.0)):
    """``n`` random directions at least ``min_sep_deg`` from every direction of every scheme."""
    from btfrig.frames import angle_between, dir_from_angles

    allx = np.concatenate([s.dirs for s in schemes])
    out = []
    while len(out) < n:
        th = np.radians(rng.uniform(*theta_deg))
        d = dir_from_angles(th, rng.uniform(0, 2 * np.pi))
        if np.degrees(angle_between(allx, d).min()) >= min_sep_deg:
            out.append(d)
    return np.asarray(out)


def rig_time_s(cfg_path, sampling) -> tuple[float, int]:
    from btfrig.acquisition.cli import prepare_plan
    from btfrig.config import Config, load_config

    cfg = load_config(cfg_path)
    data = cfg.data
    data["acquisition"]["schedule"]["budget_s"] = 5.0  # the tour search's time budget; short here
    plan = prepare_plan(Config.from_dict(data, str(cfg_path)), sampling=sampling)
    return plan["predicted"]["run_s"], len(plan["unreachable"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=16)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--material", default="woven")
    ap.add_argument("--views", type=int, default=2, help="held-out view directions")
    ap.add_argument("--lights", type=int, default=8, help="held-out light directions")
    ap.add_argument("--config", default=str(ROOT / "configs" / "sim-rig.yaml"))
    a = ap.parse_args(argv)

    from btfrig.sampling import get_sampling, ring_sampling
    from btfrig.compress.codecs import encode
    from btfrig.compress.evaluate import BTF, direction_weights
    from btfrig.sim.groundtruth import GroundTruthRenderer

    schemes = {k: (get_sampling(v) if isinstance(v, str) else ring_sampling(k, v)) for k, v in SCHEMES.items()}
    rng = np.random.default_rng(7)
    hv = held_out(rng, a.views, schemes.values())
    hl = held_out(rng, a.lights, schemes.values())
    t0 = time.perf_counter()
    gt = GroundTruthRenderer(a.material, resolution=a.res, spp=a.spp, max_depth=3)
    truth = np.stack([np.stack([gt.render(v, l, seed=1000 + i * 97 + j) for j, l in enumerate(hl)])
                      for i, v in enumerate(hv)])  # (nv, nl, H, W, 3)
    again = np.stack([np.stack([gt.render(v, l, seed=5000 + i * 97 + j) for j, l in enumerate(hl)])
                      for i, v in enumerate(hv)])
    # Monte Carlo noise of one render: the floor under any scheme's error at this spp
    noise = float(np.sqrt(np.mean((truth - again) ** 2) / 2))
    rows, n_render = [], 2 * len(hv) * len(hl)
    for name, s in schemes.items():
        d = s.dirs
        iv, wv = direction_weights(hv, d, interp="nearest4")
        need = np.unique(iv[wv > 0])
        stack = np.stack([np.stack([gt.render(d[v], l, seed=v * len(d) + j) for j, l in enumerate(d)])
                          for v in need])  # (len(need), L, H, W, 3)
        n_render += stack.shape[0] * stack.shape[1]
        # the subset interpolates exactly as the full scheme would: same neighbours, same weights
        iv_sub, wv_sub = direction_weights(hv, d[need], interp="nearest4")
        assert np.allclose(np.sort(wv_sub, axis=1), np.sort(wv, axis=1)), "subset changes the view weights"
        il, wl = direction_weights(hl, d, interp="nearest4")
        raw_err, pca_err = [], []
        enc = encode(stack, method="pvpca", view_dir=d[need], light_dir=d, components=16)
        btf = BTF(enc)
        for i in range(len(hv)):
            for j in range(len(hl)):
                interp = sum(wv_sub[i, a_] * wl[j, b_] * stack[iv_sub[i, a_], il[j, b_]]
                             for a_ in range(iv_sub.shape[1]) for b_ in range(il.shape[1]))
                raw_err.append(np.mean((interp - truth[i, j]) ** 2))
                pca_err.append(np.mean((btf.texture(hv[i], hl[j]) - truth[i, j]) ** 2))
        per_slot = enc.nbytes / len(need)
        rig_s, unreach = rig_time_s(a.config, s)
        rows.append((name, len(d), len(d) ** 2, rig_s, unreach, per_slot * len(d), np.sqrt(np.mean(raw_err)),
                     np.sqrt(np.mean(pca_err)), len(need)))
        print(f"  {name}: done ({time.perf_counter() - t0:.0f} s so far)", file=sys.stderr)
    print(f"\nSampling trade: material {a.material}, {a.res}x{a.res} texels, {a.spp} spp ground truth; "
          f"{len(hv)} held-out views x {len(hl)} held-out lights; {n_render} renders in "
          f"{time.perf_counter() - t0:.0f} s; render noise (RMSE of one render) {noise:.4f}")
    print(f"{'scheme':>8} {'dirs':>5} {'shots':>6} {'rig_time':>9} {'unreach':>7} {'pvpca16_MB':>10} "
          f"{'RMSE_interp':>11} {'RMSE_pvpca':>10} {'excess_pvpca':>12} {'slots_rendered':>14}")
    for name, n, shots, rig_s, unreach, nbytes, e_raw, e_pca, ns in rows:
        print(f"{name:>8} {n:>5} {shots:>6} {rig_s / 3600:>8.2f}h {unreach:>7} {nbytes / 1e6:>10.2f} "
              f"{e_raw:>11.4f} {e_pca:>10.4f} {np.sqrt(max(e_pca ** 2 - noise ** 2, 0.0)):>12.4f} {ns:>14}")
    print("rig_time: predicted whole plan (calibration included) on configs/sim-rig.yaml; pvpca16_MB at this "
          "resolution (x (256/res)^2 for 256x256); RMSE in reflectance factor at the held-out pairs, per texel "
          "(includes the render noise of the truth and of the interpolated renders); excess_pvpca = "
          "sqrt(RMSE_pvpca^2 - noise^2), the part above the truth's own noise.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
