"""Small synthetic inputs for the pipeline tests: a run directory with real DNG frames, a
normtexture stack and a postprocess summary, all computed from an analytic material
(a Lambertian checker texture, reflectance = albedo * cos(theta_l)), so that results can be
checked against the formula. Not a simulation of the rig: the frames are the texture itself.
"""

from __future__ import annotations

import json

import numpy as np
import tifffile

from btfrig.frames import dir_from_angles
from btfrig.pipeline.shotwork import StandInRawProcessor
from btfrig.runformat import RunWriter, frame_name, software_versions
from btfrig.stackformat import create_stack, finalize_stack

BLACK, WHITE = 64, 4095


def ring_dirs(thetas_deg=(0, 30, 60), counts=(1, 4, 6)) -> np.ndarray:
    out = []
    for th, n in zip(thetas_deg, counts):
        for k in range(n):
            out.append(dir_from_angles(np.radians(th), 2 * np.pi * k / n))
    return np.asarray(out)


def albedo(res: int) -> np.ndarray:
    """A (res, res, 3) checker albedo in [0.2, 0.8]."""
    i, j = np.mgrid[0:res, 0:res]
    c = ((i // max(1, res // 4) + j // max(1, res // 4)) % 2).astype(np.float64)
    return np.stack([0.2 + 0.6 * c, 0.5 - 0.2 * c, 0.3 + 0.3 * (j / res)], axis=-1)


def lambert(res: int, light_dir) -> np.ndarray:
    return (albedo(res) * max(0.0, float(light_dir[2]))).astype(np.float32)


def write_dng(path, rgb01: np.ndarray) -> None:
    """A Bayer (RGGB) DNG of a linear RGB image in [0, 1] (2x2 photosites per input pixel)."""
    h, w, _ = rgb01.shape
    up = np.repeat(np.repeat(rgb01, 2, axis=0), 2, axis=1)
    cfa = np.empty((2 * h, 2 * w))
    cfa[0::2, 0::2] = up[0::2, 0::2, 0]
    cfa[0::2, 1::2] = up[0::2, 1::2, 1]
    cfa[1::2, 0::2] = up[1::2, 0::2, 1]
    cfa[1::2, 1::2] = up[1::2, 1::2, 2]
    data = np.round(BLACK + np.clip(cfa, 0, 1) * (WHITE - BLACK)).astype(np.uint16)
    tags = [(33421, "H", 2, (2, 2), True), (33422, "B", 4, (0, 1, 1, 2), True),
            (50706, "B", 4, (1, 4, 0, 0), True), (50708, "s", 0, "btfrig pipeline test", True),
            (50714, "H", 1, (BLACK,), True), (50717, "H", 1, (WHITE,), True),
            (50721, "2i", 9, [v for x in np.eye(3).ravel() for v in (int(x * 10000), 10000)], True),
            (50728, "2I", 3, [1, 1, 1, 1, 1, 1], True), (50778, "H", 1, (21,), True)]
    tifffile.imwrite(path, data, photometric=32803, extratags=tags, subfiletype=0)


def make_run(root, *, res: int = 16, views=None, lights=None, missing=(), corrupt=(), time_scale=None,
             stop: bool = True):
    """A run directory with a DNG per sample shot (``missing``: (v, l) pairs left out;
    ``corrupt``: pairs whose frame is garbage, recorded with its true sha256)."""
    views = ring_dirs() if views is None else views
    lights = ring_dirs((0, 45), (1, 4)) if lights is None else lights
    w = RunWriter.create(root, config_text="acquisition: {}\n")
    w.append("start", run_id="synthetic", config_fingerprint="0", software=software_versions(),
             sampling={"name": "synthetic", "view_dirs": views, "light_dirs": lights},
             time_scale=time_scale)
    plan = [{"shot": k, "role": "sample", "view_index": v, "light_index": l, "t_end_s": 2.0 * (k + 1)}
            for k, (v, l) in enumerate((v, l) for v in range(len(views)) for l in range(len(lights)))]
    w.append("plan", shots=plan, predicted_duration_s=2.0 * len(plan))
    w.append("exposure", exposures=[{"exposure_s": 0.01, "gain": 1.0}])
    for p in plan:
        v, l = p["view_index"], p["light_index"]
        if (v, l) in set(missing):
            continue
        name = frame_name(p["shot"], 0)
        tmp = w.temp_path(name)
        if (v, l) in set(corrupt):
            tmp.write_bytes(b"not a raw file")
        else:
            write_dng(tmp, lambert(res, lights[l]))
        sha = w.commit_frame(tmp, name)
        w.append("shot", shot=p["shot"], role="sample", view_index=v, light_index=l, view_dir=views[v],
                 light_dir=lights[l], exposure_s=0.01, gain=1.0, bracket_index=0, target="sample",
                 file=name, sha256=sha)
    if stop:
        w.append("stop", exit_status="success")
    w.close()
    return root, views, lights


def make_stack(path, views, lights, *, res: int = 16, flagged=()):
    st = create_stack(path, nominal_view_dir=views, nominal_light_dir=lights, resolution=res,
                      pixels_per_mm=res / 100.0, provenance={"source": "tests/pipeline_synth.py"})
    for v in range(len(views)):
        for l in range(len(lights)):
            tex = lambert(res, lights[l]) * (1 + 0.1 * v)
            st.write_shot(v, l, tex, view_dir=views[v], light_dir=lights[l], ok=(v, l) not in set(flagged))
    finalize_stack(st)
    return st


def make_summary(path):
    rng = np.random.default_rng(1)
    summary = {"registration": {"per_shot": [{"view_index": v, "theta_deg": t, "residual_px": float(r)}
                                             for v, t in enumerate((0, 30, 30, 60, 60, 60))
                                             for r in rng.uniform(0.1, 0.3 + t / 100, 3)]},
               "colour_chart": {"delta_e00": [float(x) for x in rng.uniform(0.3, 3.5, 24)]},
               "flags": []}
    path.write_text(json.dumps(summary))
    return path


class SlowStandIn(StandInRawProcessor):
    """The batch's stand-in processor, slowed down so a test can kill a batch half-way."""

    def __init__(self, resolution: int = 16, delay_s: float = 0.08):
        super().__init__(resolution)
        self.delay_s = delay_s

    def process_shot(self, run_dir, shot, calib):
        import time

        time.sleep(self.delay_s)
        return super().process_shot(run_dir, shot, calib)
