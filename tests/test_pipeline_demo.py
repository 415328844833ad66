"""Tests for btfrig.pipeline.demo: output directories, config derivation, and one tiny real demo."""

import base64
import json
import re
import sys
import time
from pathlib import Path

import pytest

from btfrig.pipeline import demo

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "sim-rig.yaml"


def test_new_demo_dir_never_reuses_an_existing_one(tmp_path):
    a = demo.new_demo_dir(tmp_path)
    (a / "keep.txt").write_text("earlier result")
    b = demo.new_demo_dir(tmp_path)
    assert a != b and b.parent == a.parent and not any(b.iterdir())
    assert (a / "keep.txt").read_text() == "earlier result"


def test_demo_sampling_csv_is_a_valid_scheme(tmp_path):
    from btfrig.sampling import get_sampling

    s = get_sampling(str(demo.demo_sampling_csv(tmp_path / "s.csv")))
    assert len(s.dirs) == 13
    assert sorted(set(round(t) for t in s.theta_deg)) == [0, 30, 60]


@pytest.mark.skipif(not CONFIG.exists(), reason="configs/sim-rig.yaml not present")
def test_derived_config_validates(tmp_path):
    from btfrig.config import load_config

    p = demo._derive_config(CONFIG, tmp_path / "rig.yaml", material="plaster", resolution=32, spp=2, brackets=1)
    cfg = load_config(p)
    assert cfg.section("sim")["material"] == "plaster" and cfg.section("sim")["render"]["spp"] == 2
    assert cfg.section("acquisition")["exposure"]["max_brackets"] == 1
    assert cfg.data["postprocess"]["resolution"] == 32


def test_missing_config_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="rig config not found"):
        demo.run_demo(out=tmp_path, config=tmp_path / "nope.yaml")
    assert not any(tmp_path.iterdir())  # nothing created for a demo that cannot start


@pytest.mark.slow
@pytest.mark.mitsuba
@pytest.mark.skipif(not CONFIG.exists(), reason="configs/sim-rig.yaml not present")
def test_tiny_demo_end_to_end_from_another_directory(tmp_path):
    """The real chain (simulated rig + Mitsuba, postprocess, pvpca, UBO2014 export, report), tiny,
    run as a user runs it: the command line, from a directory outside the checkout, with a
    relative ``--out``. Every section of the report has content."""
    import os
    import subprocess

    (tmp_path / "tiny.csv").write_text("theta_deg,phi_deg\n0,0\n40,0\n40,120\n40,240\n")
    # Dask's environment (a worker, or a process after an in-process cluster, has it): with it one 3.3 M-lane
    # Dr.Jit wavefront of the render stage segfaulted every time; the render runs in bounded passes now.
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
           "MALLOC_TRIM_THRESHOLD_": "65536", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "btfrig.cli", "demo", "--out", "demo-out", "--sampling", "tiny.csv",
                           "--resolution", "16", "--spp", "2", "--brackets", "1", "--material", "plaster",
                           "--components", "2", "--config", str(CONFIG)],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    progress = proc.stderr
    for stage in ("measure", "postprocess", "compress", "export", "fidelity", "trade", "render", "view", "report"):
        assert f"[{stage}] done" in progress, progress
        # what each stage's wall time bought, its child processes (the stream's workers, Dask's) included
        assert re.search(rf"\[{stage}\] done: .* \(CPU \d+ s = \d+\.\d\d cores\)", progress), (stage, progress)
    assert re.search(r"sample\.btfz: pvpca, 2 components, \d+ bytes, ratio \d+\.\d\d:1 .*PSNR \d+\.\d dB", progress)
    assert re.search(r"sample\.btf: .*Bonn reader: PSNR \d+\.\d dB vs sample\.btfz", progress)
    res = {k: tmp_path / v for k, v in json.loads(proc.stdout).items() if k != "seconds"}
    assert not Path(json.loads(proc.stdout)["dir"]).is_absolute()
    for k in ("stack", "compressed", "exported", "report", "viewer", "render"):
        assert res[k].exists(), k
    cpu = json.loads((res["dir"] / "demo.json").read_text())["cpu_s"]
    assert cpu["measure"] > 1.0 and cpu["postprocess"] > 1.0 and cpu["render"] > 0.1, cpu  # children counted
    import cv2

    preview = cv2.imread(str(res["render"]))  # the material on a sphere: lit, not black
    assert preview is not None and preview.shape[:2] == (320, 320) and preview.mean() > 5
    manifest = json.loads((res["run"] / "artefacts.json").read_text())
    for k, v in manifest.items():  # relative to the run, whatever the working directory was
        assert v is not None and not Path(v).is_absolute() and (res["run"] / v).exists(), (k, v)
    import btfrig

    btf = btfrig.open(res["compressed"])
    assert btf.shape[:2] == (4, 4) and btf.resolution == (16, 16)
    fid = json.loads((res["run"] / "fidelity.json").read_text())
    # 16x16 texels, 2 components: the file is about as large as its float16 stack (the header, each view
    # slot's mean image and the measured directions dominate), so only the count and the ratio's sense are held
    assert fid["compressed"]["ratio"] > 0.9 and fid["compressed"]["components"] == 2
    html = res["report"].read_text()
    assert "Not available" not in html and 'class="absent"' not in html
    assert "<td>none</td>" not in html
    assert '<a id="viewer-link" href="viewer.html">' in html and res["viewer"].parent == res["report"].parent
    assert "per-shot status from run" in res["viewer"].read_text()
    assert '<figure id="render-preview"><img' in html
    sections = re.split(r"<h2>", html)[1:]
    assert len(sections) == 10 and any(sec.startswith("Missing slots") for sec in sections)
    for sec in sections:
        title, body = sec.split("</h2>", 1)
        assert len(re.sub(r"<[^>]+>", "", body).strip()) > 20 or "<img" in body, title
    assert "simulated clock" in html and "against the measured rig time" in html
    assert "read back with btfrig&#x27;s Bonn reader" in html
    imgs = re.findall(r'src="data:image/png;base64,([^"]+)"', html)
    assert len(imgs) == 7 and all(base64.b64decode(i).startswith(b"\x89PNG") for i in imgs)  # 6 plots + render.png
    info = json.loads((res["dir"] / "demo.json").read_text())
    assert set(info["timings_s"]) >= {"measure", "postprocess", "compress", "export", "fidelity", "report"}
    # the stages after the measurement ran side by side (two at a time on this 2-core machine or more)
    side = info["side_by_side"]
    assert side["stages"] == ["export", "render", "trade", "fidelity", "view"], side
    assert side["at_a_time"] == demo.post_parallel() and 0 < side["wall_s"] <= sum(
        info["timings_s"][k] for k in side["stages"]) + 5, (side, info["timings_s"])
    assert re.search(r"btfrig demo: export, render, trade, fidelity, view: \d\d:\d\d:\d\d wall, \d at a time", progress)
    trade = json.loads((res["run"] / "codec_trade.json").read_text())
    assert any(r["codec"] == "pvpca" and "rmse" in r for r in trade["rows"])
    print(f"tiny demo: {info['total_s']:.0f} s", file=sys.stderr)


def test_a_stage_without_progress_is_stopped_as_stalled(tmp_path):
    argv = [sys.executable, "-c", "import time; time.sleep(60)"]
    t = time.monotonic()
    with open(tmp_path / "p.txt", "w") as stream, pytest.raises(demo.StageFailed, match="stalled: no progress for 2 s"):
        demo._run_stage("measure", argv, logs=tmp_path / "logs", stream=stream, poll=lambda: (3, 10),
                        unit="frames", stall_s=2.0)
    assert time.monotonic() - t < 30


def test_a_failing_stage_names_its_log(tmp_path):
    argv = [sys.executable, "-c", "import sys; print('boom'); sys.exit(3)"]
    with open(tmp_path / "p.txt", "w") as stream, \
            pytest.raises(demo.StageFailed, match=r"stage export failed \(exit 3\)") as exc:
        demo._run_stage("export", argv, logs=tmp_path / "logs", stream=stream)
    assert "boom" in str(exc.value) and "export.log" in str(exc.value)


def test_a_stage_killed_by_a_signal_runs_once_more_and_an_error_does_not(tmp_path):
    marker = tmp_path / "tried"
    crash_once = (f"import os, pathlib, signal; m = pathlib.Path({str(marker)!r})\n"
                  "if not m.exists():\n    m.write_text('1'); os.kill(os.getpid(), signal.SIGSEGV)\nprint('drawn')")
    with open(tmp_path / "p.txt", "w") as stream:
        demo._run_stage("render", [sys.executable, "-c", crash_once], logs=tmp_path / "logs", stream=stream,
                        signal_retries=1)
    said = (tmp_path / "p.txt").read_text()
    assert "stage render died of signal 11; running it once more" in said, said
    assert "drawn" in (tmp_path / "logs" / "render.log").read_text()
    assert (tmp_path / "logs" / "render.1.log").exists()  # the failed attempt's log is kept
    marker.unlink()
    always = [sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGSEGV)"]
    with open(tmp_path / "q.txt", "w") as stream, pytest.raises(demo.StageFailed, match=r"exit -11"):
        demo._run_stage("render", always, logs=tmp_path / "logs2", stream=stream, signal_retries=1)
    assert (tmp_path / "q.txt").read_text().count("running it once more") == 1
    argv = [sys.executable, "-c", "import sys; sys.exit(3)"]  # an error exit is not retried
    with open(tmp_path / "r.txt", "w") as stream, pytest.raises(demo.StageFailed, match=r"exit 3"):
        demo._run_stage("render", argv, logs=tmp_path / "logs3", stream=stream, signal_retries=1)
    assert "once more" not in (tmp_path / "r.txt").read_text()


def test_default_components_compress_the_demo_and_too_many_are_warned_about():
    assert demo.components_warning(demo.DEFAULTS["components"], 13) is None  # the demo's 13 lights
    assert demo.components_warning(demo.FULL["components"], 81) is None  # --full: H2's 81 lights
    assert "not compressed" in demo.components_warning(16, 13)
    assert demo.components_warning(13, 13) is not None and demo.components_warning(12, 13) is None


def test_postprocess_progress_counts_the_stack_being_written(tmp_path):
    """postprocess writes ``.normtextures.zarr.partial-PID`` and swaps it in at the end: the progress line
    (and the stall watchdog, which kills a stage whose progress does not move) must count that one."""
    final = tmp_path / "normtextures.zarr"
    final.mkdir()  # a previous stack under the final name does not count as progress
    (final / "normtex" / "c" / "0" / "0").mkdir(parents=True)
    for i in range(5):
        (final / "normtex" / "c" / "0" / "0" / str(i)).write_bytes(b"x")
    poll = demo._stack_progress(final, 9)
    assert poll() == (0, 9)
    part = tmp_path / ".normtextures.zarr.partial-4242" / "normtex" / "c" / "1" / "2"
    part.mkdir(parents=True)
    for i in range(3):
        (part / str(i)).write_bytes(b"x")
    assert poll() == (3, 9)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_streamed_demo_on_the_planar_rig(tmp_path):
    """``--stream``: postprocess and compress run inside ``measure``; the later
    stages find the stack and the compressed file where the unstreamed demo puts them."""
    import io

    import yaml

    cfg = yaml.safe_load(CONFIG.read_text())
    cfg["sim"] = {"renderer": "planar", "time_scale": 10000.0}
    cfg["acquisition"] = {"calibration": {"geocal_poses": 0}, "exposure": {"policy": "fixed", "exposure_s": 0.01}}
    (tmp_path / "planar.yaml").write_text(yaml.safe_dump(cfg))
    (tmp_path / "s.csv").write_text("theta_deg,phi_deg\n0,0\n40,0\n40,120\n")
    out = io.StringIO()
    res = demo.run_demo(out=tmp_path / "d", sampling=str(tmp_path / "s.csv"), resolution=16, brackets=1,
                        components=2, config=str(tmp_path / "planar.yaml"), streamed=True, stream=out,
                        time_scale=10000.0)
    log = out.getvalue()
    assert "ran inside the measurement (streamed)" in log and "[postprocess]" not in log, log
    assert res["compressed"].is_file() and res["exported"].is_file() and res["report"].is_file()
    info = json.loads((res["dir"] / "demo.json").read_text())
    assert info["timings_s"]["postprocess"] == 0.0 and info["timings_s"]["measure"] > 0
    summary = json.loads((res["run"] / "postprocess.json").read_text())
    assert summary["stream"] is True and summary["counts"]["ok"] == 9, summary["flags"]


def test_full_streams_by_default_and_no_stream_turns_it_off():
    import argparse

    from btfrig.pipeline import cli as pcli

    parser = argparse.ArgumentParser()
    pcli.register(parser.add_subparsers())
    for argv, want in ((["demo", "--full"], True), (["demo", "--full", "--no-stream"], False), (["demo"], False),
                       (["demo", "--stream"], True)):
        a = parser.parse_args(argv)
        assert demo.streams(full=a.full, streamed=a.stream) is want, argv


def test_progress_is_polled_at_most_every_poll_every_s(tmp_path):
    """A poll reads the whole journal: the demo must not do it every second of a long stage."""
    calls = []

    def poll():
        calls.append(time.monotonic())
        return len(calls), 100

    argv = [sys.executable, "-c", "import time; time.sleep(7)"]
    with open(tmp_path / "p.txt", "w") as stream:
        demo._run_stage("measure", argv, logs=tmp_path / "logs", stream=stream, poll=poll, unit="frames",
                        poll_every_s=3.0)
    assert 1 <= len(calls) <= 3, calls
    assert all(b - a >= 2.9 for a, b in zip(calls, calls[1:])), calls


def test_sigterm_stops_the_running_stage_and_ends_with_one_line(tmp_path):
    """A user's ``kill`` (or a batch scheduler's) of ``btfrig demo``: the measure stage gets the signal
    too, stops at a shot boundary, and the demo says in one line what it stopped and how to resume."""
    import os
    import signal
    import subprocess

    import yaml

    cfg = yaml.safe_load(CONFIG.read_text())
    cfg["sim"] = {"renderer": "planar", "time_scale": 10.0}  # slow enough to be caught measuring
    cfg["acquisition"] = {"calibration": {"geocal_poses": 0}, "exposure": {"policy": "fixed", "exposure_s": 0.01}}
    (tmp_path / "planar.yaml").write_text(yaml.safe_dump(cfg))
    (tmp_path / "s.csv").write_text("theta_deg,phi_deg\n0,0\n40,0\n40,120\n")
    proc = subprocess.Popen([sys.executable, "-m", "btfrig.cli", "demo", "--out", "d", "--config", "planar.yaml",
                             "--sampling", "s.csv", "--resolution", "16", "--brackets", "1", "--components", "2",
                             "--time-scale", "10"], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    journals = []
    while time.monotonic() < deadline and not journals:
        time.sleep(0.5)
        journals = [j for j in tmp_path.glob("d/demo-*/run/journal.jsonl") if b'"type":"shot"' in j.read_bytes()]
    assert journals, "the measurement never took a frame"
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=180)
    assert proc.returncode == 128 + signal.SIGTERM, err
    last = err.strip().splitlines()[-1]
    run = journals[0].parent
    demo_dir = run.parent.relative_to(tmp_path)
    assert last == f"btfrig demo: stopped by SIGTERM during stage measure; the measurement is resumable: " \
                   f"btfrig resume {run.relative_to(tmp_path)}; go on with: btfrig demo --resume {demo_dir}", err
    assert "Traceback" not in err
    # the stage stopped with the demo: no child is left measuring into the run
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        assert str(run).encode() not in cmd and b"d/demo-" not in cmd, cmd
    from btfrig.runformat import read_run

    st = read_run(run, verify=False).status()
    assert st.exit_status == "aborted" and 0 < st.done < st.total, st
    # the line's own command goes on: the measurement resumed, then every later stage
    res = subprocess.run([sys.executable, "-m", "btfrig.cli", "demo", "--resume", str(demo_dir)], cwd=tmp_path,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert f"going on with {demo_dir}" in res.stderr and "[measure] done" in res.stderr, res.stderr
    assert "$ " + sys.executable + " -m btfrig.cli resume" in (run.parent / "logs" / "measure.log").read_text()
    st = read_run(run, verify=False).status()
    assert st.done == st.total and st.n_resumes == 1, st
    info = json.loads((run.parent / "demo.json").read_text())
    assert (run.parent / "report.html").is_file() and info["timings_s"]["measure"] > 0
    first = {p.name: p.stat().st_mtime_ns for p in (run.parent / "sample.btfz", run.parent / "sample.btf",
                                                    run.parent / "render.png", run / "codec_trade.json")}
    # a finished demo resumed keeps every output and writes only the report again
    res = subprocess.run([sys.executable, "-m", "btfrig.cli", "demo", "--resume", str(demo_dir)], cwd=tmp_path,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    for stage in ("measure", "export", "fidelity", "trade", "render", "view"):
        assert f"stage {stage}: kept" in res.stderr, (stage, res.stderr)
    assert {p.name: p.stat().st_mtime_ns for p in (run.parent / "sample.btfz", run.parent / "sample.btf",
                                                   run.parent / "render.png", run / "codec_trade.json")} == first
    # a resumed demo takes no other settings
    res = subprocess.run([sys.executable, "-m", "btfrig.cli", "demo", "--resume", str(demo_dir), "--seed", "3"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert res.returncode == 1 and "do not pass --config or --seed" in res.stderr.strip().splitlines()[-1]


def test_resume_refuses_a_directory_the_demo_did_not_make_and_other_settings(tmp_path):
    import io

    from btfrig.errors import ConfigError, MissingInputError

    with pytest.raises(MissingInputError, match="demo-settings.json: not found; --resume takes a directory"):
        demo.run_demo(resume=tmp_path, stream=io.StringIO())
    (tmp_path / demo.SETTINGS_FILE).write_text(json.dumps({"settings": dict(demo.DEFAULTS), "sampling": "demo",
                                                           "streamed": False, "seed": 0, "config": "x"}))
    with pytest.raises(ConfigError, match="do not pass --resolution"):
        demo.run_demo(resume=tmp_path, resolution=32, stream=io.StringIO())
    (tmp_path / demo.SETTINGS_FILE).write_text(json.dumps({"settings": dict(demo.DEFAULTS),
                                                           "sampling": "elsewhere/d/demo-1/sampling.csv",
                                                           "streamed": False, "seed": 4, "config": "x"}))
    (tmp_path / "rig.yaml").write_text("{}")
    d, base, samp, streamed, seed = demo._resumed_settings(tmp_path, given={})
    # the sampling CSV recorded relative to the first run's working directory is the demo's own
    assert samp == str(tmp_path / "sampling.csv") and seed == 4 and streamed is False and base == demo.DEFAULTS
    (tmp_path / "rig.yaml").unlink()
    (tmp_path / demo.SETTINGS_FILE).write_text('{"settings": {"sampling": "demo"}}')
    with pytest.raises(ConfigError, match="not a demo settings file"):
        demo.run_demo(resume=tmp_path, stream=io.StringIO())
    assert sorted(p.name for p in tmp_path.iterdir()) == [demo.SETTINGS_FILE]  # nothing made or removed
