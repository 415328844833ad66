"""Fuzz the run-directory, config and sampling readers: 10^4 random mutations each must give a clean
one-line error (a BtfrigError) or correct data, never another exception."""

import json
import random
import time

import numpy as np
import pytest

from btfrig.sampling import get_sampling
from btfrig.config import load_config
from btfrig.errors import BtfrigError
from btfrig.runformat import JOURNAL, RunWriter, read_run

N = 10_000
TOKENS = [b"", b"0", b"-1", b"1e400", b".inf", b"-.inf", b".nan", b"NaN", b"Infinity", b"null", b"~", b"true",
          b"[]", b"{}", b"[[[[", b"\"", b"'", b"&a", b"*a", b"!!python/object:os.system", b"<<: *a", b"? [a]",
          b"\xef\xbb\xbf", b"\xff", b"\x00", b"\r\n", b"\n", b",", b":", b"#", b"-", b"2001-01-01", b"0x1f",
          b"../x", b"/etc/passwd", b"\"shot\"", b"\"file\"", b"\"plan\"", b"\"seq\"", b"9" * 40]


def mutate(rng: random.Random, data: bytes) -> bytes:
    """One to three random edits: flips, inserted tokens, deletions, duplicated or swapped lines, cuts."""
    for _ in range(rng.randint(1, 3)):
        op = rng.randrange(7)
        i = rng.randrange(len(data) + 1)
        if op == 0 and data:
            j = min(i, len(data) - 1)
            data = data[:j] + bytes([data[j] ^ (1 << rng.randrange(8))]) + data[j + 1:]
        elif op == 1:
            data = data[:i] + rng.choice(TOKENS) + data[i:]
        elif op == 2:
            data = data[:i] + data[i + rng.randint(1, 40):]
        elif op == 3:
            data = data[:i]
        elif op == 4 or op == 5:
            lines = data.split(b"\n")
            a, b = rng.randrange(len(lines)), rng.randrange(len(lines))
            if op == 4:
                lines.insert(a, lines[b])
            else:
                lines[a], lines[b] = lines[b], lines[a]
            data = b"\n".join(lines)
        else:  # replace a token-sized span
            data = data[:i] + rng.choice(TOKENS) + data[i + rng.randint(1, 8):]
    return data


def _fuzz(seed, base: bytes, path, check):
    rng = random.Random(seed)
    t0 = time.perf_counter()
    outcomes = {"ok": 0, "error": 0}
    for k in range(N):
        data = mutate(rng, base)
        path.write_bytes(data)
        try:
            check()
        except BtfrigError as exc:
            msg = str(exc)
            assert msg and "\n" not in msg, (k, data, msg)
            outcomes["error"] += 1
        except Exception as exc:  # noqa: BLE001
            raise AssertionError(f"mutation {k}: {type(exc).__name__}: {exc}\n{data!r}") from exc
        else:
            outcomes["ok"] += 1
    print(f"{N} mutations in {time.perf_counter() - t0:.1f} s: {outcomes}")
    assert outcomes["ok"] > 100 and outcomes["error"] > 100, outcomes  # the mutations reach both sides
    return outcomes


def _run_dir(tmp_path):
    w = RunWriter.create(tmp_path / "r", config_text="acquisition: {}\n")
    views = np.eye(3)[[2]]
    w.append("start", run_id="r", config_fingerprint="f", config={"acquisition": {}}, plan_sha256=None,
             sampling={"name": "t", "view_dirs": views, "light_dirs": views})
    w.append("plan", shots=[{"shot": i, "role": "sample", "positions": {"rail": 1.5}} for i in range(3)])
    w.append("exposure", exposures=[{"exposure_s": 0.01, "gain": 1.0}, {"exposure_s": 0.08, "gain": 1.0}])
    for s in range(2):
        name = f"shots/{s:06d}_b0.dng"
        (w.run_dir / name).write_bytes(b"frame")
        w.append("shot", shot=s, bracket_index=0, role="sample", file=name,
                 sha256="50ad1d2b4b09e54bbe1c6e50e0ae9b1d1c5e0c5a2dbd13bcbff16fed5b39d2fc")
    w.append("fault", device="servos", kind="timeout", message="late", shot=1)
    w.append("stop", exit_status="paused")
    w.close()
    return w.run_dir


def test_fuzz_journal(tmp_path):
    run = _run_dir(tmp_path)
    base = (run / JOURNAL).read_bytes()

    def check():
        r = read_run(run)
        st = r.status()
        assert 0 <= st.done <= st.total == len(r.frame_keys())
        assert all(str(x["path"]).startswith(str(r.path)) for x in r.shots())
        json.dumps(st.as_dict())
        try:
            r.check_plan()
        except BtfrigError:
            pass

    _fuzz(1, base, run / JOURNAL, check)


CONFIG = b"""# a station's acquisition and simulator settings (the rig section is tested by test_config.py)
acquisition:
  sampling: h1
  seed: 3
  position_tolerance: 0.5
  exposure: {policy: fixed, exposure_s: 0.01, bracket_ratio: 8.0, max_brackets: 2}
  calibration: {white: cross, geocal_poses: 10}
sim:
  renderer: planar
  time_scale: 1.0e7
  faults:
    - {device: servos, kind: overload, id: 2, at: 40}
  positioning_error: {settle_deg: 0.05, error_deg: 0.02}
  render: {spp: 8}
postprocess: {resolution: 64, max_pose_error_deg: 2.0}
compress: {method: pvpca, components: 8}
"""


def test_fuzz_config(tmp_path):
    path = tmp_path / "station.yaml"

    def check():
        cfg = load_config(path)
        assert isinstance(cfg.data, dict)
        cfg.fingerprint()
        cfg.to_yaml()

    _fuzz(2, CONFIG, path, check)


CSV = b"\xef\xbb\xbftheta_deg,phi_deg\n# pole\n0,0\n30,0\n30,120.5\n60,240\n45,60\n75,359.9\n"


def test_fuzz_sampling_csv(tmp_path):
    path = tmp_path / "s.csv"

    def check():
        s = get_sampling(str(path))
        assert len(s) > 0 and np.all(np.isfinite(s.dirs))
        assert np.allclose(np.linalg.norm(s.dirs, axis=1), 1.0) and np.all(s.dirs[:, 2] > 0)
        assert np.all((s.theta_deg >= 0) & (s.theta_deg < 90))

    _fuzz(3, CSV, path, check)
