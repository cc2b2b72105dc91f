"""Render nodes and farms, with real processes: frame specs, resume after kill -9, SIGTERM, exit codes,
progress formats, an OpenJD job run locally, a Dask cluster that loses a worker, and the same pixels in
any chunking."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import OpenEXR
import pytest

from morph.errors import MorphInputError
from morph.frames import parse_frame_spec, select_frames
from morph.timeline import Timeline

BIN = Path(sys.executable).parent

SCENE = """
[fit]
rows = 16
cols = 32
[timeline]
frames_per_segment = {segment}
start = {start}
[render]
width = {width}
height = {height}
spp = {spp}
denoise = "off"
[[keyframe]]
mesh = "$MORPH_ASSETS/keenan_crane/spot/spot_control_mesh.obj"
[[keyframe]]
mesh = "$MORPH_ASSETS/odedstein_meshes/penguin/penguin_control_mesh.obj"
"""


def scene_file(tmp_path, width=40, height=30, spp=4, start=1, segment=5, name="scene.toml"):
    """Two keyframes: ``segment + 1`` frames from ``start``."""
    p = tmp_path / name
    p.write_text(SCENE.format(width=width, height=height, spp=spp, start=start, segment=segment))
    return p


def morph(*args, env=None, **kw):
    return subprocess.Popen([sys.executable, "-m", "morph.cli", *map(str, args)], env={**os.environ, **(env or {})},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def run(*args, env=None, timeout=300):
    p = morph(*args, env=env)
    out, err = p.communicate(timeout=timeout)
    return p.returncode, out, err


def wait_for(predicate, timeout, what):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def complete_frames(folder):
    out = {}
    for p in sorted(Path(folder).glob("f.*.exr")):
        with OpenEXR.File(str(p), separate_channels=True) as f:      # parses whole: not corrupt
            out[p.name] = (f.header()["morph:fingerprint"], {k: v.pixels for k, v in f.channels().items()})
    return out


def temporaries(folder):
    return [p for p in Path(folder).iterdir() if p.name.endswith(".tmp")]


# --- frame specs -----------------------------------------------------------------------------------

SPECS = [
    ("1001", [1001]),
    ("1-5", [1, 2, 3, 4, 5]),
    ("1-10x3", [1, 4, 7, 10]),
    ("1-5:2", [1, 3, 5]),                          # OpenJD's step
    ("10-15:2,1-3", [10, 12, 14, 1, 2, 3]),        # an OpenJD chunk expression, verbatim and in order
    ("1-3,7,10-12", [1, 2, 3, 7, 10, 11, 12]),
    ("-3--1", [-3, -2, -1]),
    ("-2-2", [-2, -1, 0, 1, 2]),
    ("5-1", [5, 4, 3, 2, 1]),
    ("9-1x4", [9, 5, 1]),
    ("3,1,3,2", [3, 1, 2]),                        # repeats once, first place
    (" 4 ", [4]),
]
REJECTED = [
    ("", "empty frame spec"),
    ("1,,2", "empty item"),
    ("1-20:5x2", "'x' and ':' both mean step"),
    ("1-10y3", "is not a frame"),
    ("1-5:0", "step must be a positive integer"),
    ("1-5x-2", "step must be a positive integer"),
    ("#", "is not a frame"),
    ("1-", "is not a frame"),
    ("a-b", "is not a frame"),
    ("1.5", "is not a frame"),
]


@pytest.mark.parametrize("spec,frames", SPECS)
def test_frame_specs(spec, frames):
    assert parse_frame_spec(spec) == frames


@pytest.mark.parametrize("spec,message", REJECTED)
def test_rejected_frame_specs(spec, message):
    with pytest.raises(MorphInputError, match=message):
        parse_frame_spec(spec)


def test_start_end_step_and_the_timeline():
    tl = Timeline(2, 5, 1, start=1001)             # 1001..1006
    assert select_frames(tl) == list(range(1001, 1007))
    assert select_frames(tl, start=1002, end=1006, step=2) == [1002, 1004, 1006]
    assert select_frames(tl, end=1002) == [1001, 1002]
    for kw, message in (({"spec": "1-3"}, "frame 1 is outside the timeline \\(1001-1006\\)"),
                        ({"spec": "1001", "start": 1001}, "cannot be combined"),
                        ({"start": 1005, "end": 1003}, "end comes before the start"),
                        ({"step": 0}, "must be a positive integer")):
        with pytest.raises(MorphInputError, match=message):
            select_frames(tl, **kw)
    negative = Timeline(2, 5, 1, start=-3)          # -3..2
    assert select_frames(negative, "2--3x5") == [2, -3]


# --- resume, kill -9, SIGTERM, exit codes, progress ---------------------------------------------------

def test_kill_9_then_resume(tmp_path, assets):
    env = {"MORPH_ASSETS": str(assets)}
    scene = scene_file(tmp_path, width=160, height=120, spp=64)
    out = tmp_path / "out"
    out.mkdir()
    # a leftover of an earlier killed run (a process of this host that no longer exists)
    stale = out / f".f.0006.exr.{os.uname()[1].split('.')[0]}.999999.x1.tmp"
    stale.write_bytes(b"half a frame")
    p = morph("render", scene, "--frames", "1-6", "-o", out / "f.####.exr", env=env, start_new_session=True)
    wait_for(lambda: len(list(out.glob("f.*.exr"))) >= 2 or p.poll() is not None, 240, "two frames")
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    first = {q.name: (q.stat().st_ino, q.stat().st_mtime_ns) for q in out.glob("f.*.exr")}
    assert 2 <= len(first) < 6
    rc, stdout, stderr = run("render", scene, "--frames", "1-6", "-o", out / "f.####.exr", env=env)
    assert rc == 0, stderr
    frames = complete_frames(out)
    assert sorted(frames) == [f"f.{i:04d}.exr" for i in range(1, 7)]
    assert len({fp for fp, _ in frames.values()}) == 1
    for name, ident in first.items():               # finished frames were not rendered again
        assert (out / name).stat().st_ino == ident[0] and (out / name).stat().st_mtime_ns == ident[1]
    assert f"{len(first)} of 6 frames already complete" in stderr
    assert temporaries(out) == []
    logs = {q.stem: json.loads(q.read_text()) for q in (out / ".morph" / "logs").glob("*.json")}
    for i in range(1, 7):        # the rerun's frames are "done"; the killed run's are "done", or "skipped"
        name = f"f.{i:04d}"     # when the kill fell between a frame's rename and its log
        assert logs[name]["status"] in (("done", "skipped") if f"{name}.exr" in first else ("done",)), logs[name]
    assert {"host", "pid", "argv", "timings", "fingerprint"} <= set(logs["f.0006"])
    # a frame of another job version is redone: change the scene, frame 1 is rendered again
    scene.write_text(scene.read_text().replace("spp = 64", "spp = 32"))
    rc, _, stderr = run("render", scene, "--frames", "1", "-o", out / "f.####.exr", env=env)
    assert rc == 0 and "already complete" not in stderr
    assert complete_frames(out)["f.0001.exr"][0] != frames["f.0001.exr"][0]


def test_sigterm_stops_between_sample_passes(tmp_path, assets):
    env = {"MORPH_ASSETS": str(assets)}
    scene = scene_file(tmp_path, width=200, height=150, spp=1024)     # 64 passes per frame
    out = tmp_path / "out"
    p = morph("render", scene, "--frames", "1-3", "-o", out / "f.####.exr", env=env)
    time.sleep(6.0)                     # past the fit, inside the first frame's 64 sample passes
    assert p.poll() is None
    t0 = time.time()
    p.send_signal(signal.SIGTERM)
    stdout, stderr = p.communicate(timeout=30)
    assert time.time() - t0 < 10, "SIGTERM took too long"
    assert p.returncode == 143, stderr
    assert "stopped by SIGTERM" in stderr.strip().splitlines()[-1]
    assert not list(out.glob("f.*.exr")) and temporaries(out) == []


def test_a_failed_frame_exits_1_after_the_others_and_progress_formats(tmp_path, assets):
    env = {"MORPH_ASSETS": str(assets)}
    scene = scene_file(tmp_path)
    out = tmp_path / "out"
    (out / "f.0002.exr").mkdir(parents=True)        # frame 2 cannot be written
    rc, stdout, stderr = run("render", scene, "--frames", "1-3", "-o", out / "f.####.exr", "--progress", "deadline", env=env)
    assert rc == 1, stderr
    assert sorted(p.name for p in out.glob("f.*.exr") if p.is_file()) == ["f.0001.exr", "f.0003.exr"]
    assert [ln for ln in stdout.splitlines() if ln.startswith("Progress:")] == ["Progress: 33%", "Progress: 66%", "Progress: 100%"]
    assert "1 of 3 frames failed: 2" in stderr.strip().splitlines()[-1]
    log = json.loads((out / ".morph" / "logs" / "f.0002.json").read_text())
    assert log["status"] == "failed" and "IsADirectoryError" in log["error"] and log["traceback"]
    (out / "f.0002.exr").rmdir()
    rc, stdout, _ = run("render", scene, "--frames", "1-3", "-o", out / "f.####.exr", "--progress", "openjd", env=env)
    assert rc == 0
    lines = stdout.splitlines()
    assert "openjd_progress: 66" in lines and "openjd_progress: 100" in lines
    assert any(ln.startswith("openjd_status: 2 of 3 frames already complete") for ln in lines)
    rc, stdout, _ = run("render", scene, "--frames", "1-3", "-o", out / "f.####.exr", "--progress", "alfred", env=env)
    assert rc == 0 and "ALF_PROGRESS 100%" in stdout.splitlines()
    rc, _, stderr = run("render", scene, "--frames", "1-5x0", "-o", out / "f.####.exr", env=env)
    assert rc == 2 and stderr.strip().splitlines() == ["morph: error: --frames 1-5x0: '1-5x0': the step must be a positive integer"]


def test_timeline_start_and_output_name_styles(tmp_path, assets):
    env = {"MORPH_ASSETS": str(assets)}
    scene = scene_file(tmp_path, start=1001)
    rc, _, stderr = run("render", scene, "--start", "1004", "--end", "1006", "--step", "2", "-o",
                        tmp_path / "a" / "f.%04d.exr", env=env)
    assert rc == 0, stderr
    assert sorted(p.name for p in (tmp_path / "a").glob("*.exr")) == ["f.1004.exr", "f.1006.exr"]
    rc, _, stderr = run("render", scene, "--frames", "1006", "-o", tmp_path / "b" / "f.$F4.exr", env=env)
    assert rc == 0 and (tmp_path / "b" / "f.1006.exr").is_file()
    # frame 1006 is the same picture whichever command, chunk and name style rendered it
    a, b = complete_frames(tmp_path / "a")["f.1006.exr"], complete_frames(tmp_path / "b")["f.1006.exr"]
    assert a[0] == b[0] and all(np.array_equal(a[1][k], b[1][k], equal_nan=True) for k in a[1])


# --- Open Job Description --------------------------------------------------------------------------

def test_openjd_bundle_checks_and_runs_three_chunks_and_the_preview(tmp_path, assets):
    env = {"MORPH_ASSETS": str(assets)}
    scene = scene_file(tmp_path)
    rc, stdout, stderr = run("farm", "openjd", scene, "-o", tmp_path / "job", "--chunk", "2", env=env)
    assert rc == 0, stderr
    template = json.loads((tmp_path / "job" / "template.json").read_text())
    render, preview = template["steps"]
    assert "TASK_CHUNKING" in template["extensions"]
    assert render["parameterSpace"]["taskParameterDefinitions"][0]["type"] == "CHUNK[INT]"
    assert render["script"]["actions"]["onRun"]["cancelation"]["mode"] == "NOTIFY_THEN_TERMINATE"
    assert preview["dependencies"] == [{"dependsOn": "Render"}]
    types = {p["name"]: p["type"] for p in template["parameterDefinitions"]}
    assert types["SceneFile"] == types["OutputRoot"] == types["AssetRoot"] == "PATH"
    check = subprocess.run([BIN / "openjd", "check", tmp_path / "job" / "template.json"], capture_output=True, text=True)
    assert check.returncode == 0 and "passes validation" in check.stdout, check.stdout + check.stderr
    job = subprocess.run([BIN / "openjd", "run", tmp_path / "job" / "template.json",
                          "-p", f"file://{tmp_path / 'job' / 'job_params.json'}", "-p", "Frames=1-6",
                          "-p", f"MorphCommand={BIN / 'morph'}", "--step", "Preview", "--run-dependencies"],
                         capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert job.returncode == 0, job.stdout[-3000:] + job.stderr[-2000:]
    assert "Chunks run: 4" in job.stdout                  # 3 render chunks of 2 frames, then the preview
    assert job.stdout.count("2 frames complete (2 rendered, 0 already done)") == 3   # one morph render per chunk
    assert "openjd_progress: 100" in job.stdout
    frames = tmp_path / "job" / "out" / "frames"
    assert sorted(p.name for p in frames.glob("*.exr")) == [f"morph.{i:04d}.exr" for i in range(1, 7)]
    assert (tmp_path / "job" / "out" / "morph.mp4").stat().st_size > 0
    assert (tmp_path / "job" / "out" / "contact_sheet.png").stat().st_size > 0
    rc, _, stderr = run("farm", "openjd", scene, "-o", tmp_path / "job2", "--frames", "1-6x2", env=env)
    assert rc == 2 and "step with ':'" in stderr


# --- Dask ----------------------------------------------------------------------------------------

def renders_in_session(sid: int) -> list[int]:
    """``morph render`` processes in session ``sid`` (a worker started with its own session)."""
    found = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
                cmd = (d / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[3]) == sid and b"morph.cli" in cmd and b"render" in cmd:
                found.append(int(d.name))
    return found


def test_dask_cluster_survives_losing_a_worker(tmp_path, assets):
    env = {**os.environ, "MORPH_ASSETS": str(assets)}
    sched_file = tmp_path / "scheduler.json"
    procs = []
    try:
        procs.append(subprocess.Popen([BIN / "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
                                       "--scheduler-file", sched_file, "--no-dashboard"], env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        wait_for(sched_file.exists, 60, "the scheduler")
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for _ in range(2):
            procs.append(subprocess.Popen([BIN / "dask", "worker", "--scheduler-file", sched_file, "--nthreads", "1",
                                           "--resources", "render=1", "--no-dashboard", "--host", "127.0.0.1"], env=env,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        scene = scene_file(tmp_path, width=64, height=48, spp=16, segment=15)
        out = tmp_path / "out"
        client = morph("render", scene, "--frames", "1-16", "-o", out / "f.####.exr", "--scheduler", address,
                       "--chunk", "2", env={"MORPH_ASSETS": str(assets)})
        # kill one worker (nanny, worker and its render) while it is in the middle of a chunk
        wait_for(lambda: renders_in_session(procs[1].pid) or client.poll() is not None, 60, "a chunk on worker 1")
        assert client.poll() is None
        os.killpg(procs[1].pid, signal.SIGKILL)
        stdout, stderr = client.communicate(timeout=400)
        assert client.returncode == 0, stderr
        assert "16 frames complete" in stdout, stderr
        frames = complete_frames(out)
        assert sorted(frames) == [f"f.{i:04d}.exr" for i in range(1, 17)] and temporaries(out) == []
        # the same frame rendered locally, in another chunking, has the same pixels
        rc, _, err = run("render", scene, "--frames", "5", "-o", tmp_path / "local" / "f.####.exr",
                         env={"MORPH_ASSETS": str(assets)})
        assert rc == 0, err
        local = complete_frames(tmp_path / "local")["f.0005.exr"]
        assert local[0] == frames["f.0005.exr"][0]
        for k, v in local[1].items():
            assert np.array_equal(v, frames["f.0005.exr"][1][k], equal_nan=True), k
    finally:
        for p in procs:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait()
