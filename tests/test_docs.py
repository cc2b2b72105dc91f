"""The README and the scenes/ examples are executed, so the documentation cannot drift."""

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def readme_block(title: str) -> list[str]:
    text = (REPO / "README.md").read_text()
    section = text.split(f"## {title}", 1)[1]
    block = re.search(r"```sh\n(.*?)```", section, flags=re.S).group(1)
    return [ln for ln in block.splitlines() if ln.strip() and not ln.startswith("#")]


def test_readme_examples_run(tmp_path, assets):
    lines = readme_block("Examples")
    assert len(lines) >= 3
    env = dict(os.environ, MORPH_ASSETS=str(assets))
    for line in lines:
        args = shlex.split(os.path.expandvars(line.replace("$MORPH_ASSETS", str(assets))))
        assert args[0] == "morph"
        args = [str(REPO / a) if a.startswith("scenes/") else a for a in args]
        r = subprocess.run([sys.executable, "-m", "morph.cli", *args[1:]], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, (line, r.stderr)
    assert len(list((tmp_path / "paper_meshes" / "frames").glob("morph.*.ply"))) == 4
    assert len(list((tmp_path / "parts_meshes" / "frames").glob("morph.*.ply"))) == 3
    assert len(list((tmp_path / "parts_meshes" / "keyframes").glob("*.json"))) == 6 + 3 + 6   # one per part
    assert sorted(p.name for p in (tmp_path / "frames").glob("*.exr")) == ["paper.0012.exr", "paper.0013.exr"]
    assert (tmp_path / "frames" / ".morph" / "logs" / "paper.0013.json").is_file()
    for name in ("duck.lattice.npz", "duck_fit.glb", "duck_report.json", "spot_fit.ply", "vase_paper.json",
                 "paper_meshes/morph.glb"):
        assert (tmp_path / name).stat().st_size > 0


def test_readme_setup_test_and_demo_commands_match_the_project():
    assert readme_block("Set up")[-1] == ".venv/bin/pip install -e '.[test]'"
    assert readme_block("Run the tests") == ["make test"]
    assert readme_block("Run the main job: the paper's demo morph") == ["make demo"]
    ci = (REPO / ".ci" / "run").read_text()
    assert "make test" in ci and ".venv/bin/pip install -q -e '.[test]'" in ci
    make = (REPO / "Makefile").read_text()
    assert "-m pytest" in make and "demo" in make


def test_demo_scene_renders_end_to_end(tmp_path, assets):
    """The main job, as `make demo` runs it (scenes/paper_demo.toml)."""
    import OpenEXR

    out = tmp_path / "demo"
    r = subprocess.run([sys.executable, "-m", "morph.cli", "demo", str(REPO / "scenes" / "paper_demo.toml"),
                        "-o", str(out)], capture_output=True, text=True, timeout=900,
                       env=dict(os.environ, MORPH_ASSETS=str(assets)))
    assert r.returncode == 0, r.stderr
    assert "contact sheet:" in r.stdout and "(25/25, 100%)" in r.stderr
    frames = sorted((out / "frames").glob("morph.*.exr"))
    assert len(frames) == 25
    with OpenEXR.File(str(frames[12])) as f:
        rgba = f.channels()["RGBA"].pixels
        assert rgba.dtype == np.float16
        assert f.header()["compression"] == OpenEXR.ZIP_COMPRESSION
    rgb = rgba[..., :3].astype(np.float32)
    assert np.isfinite(rgb).all() and rgb.std() > 0.01
    # the first and last frames differ (duck vs head) and the sheet exists
    with OpenEXR.File(str(frames[0])) as a, OpenEXR.File(str(frames[-1])) as b:
        assert np.abs(a.channels()["RGBA"].pixels.astype(np.float32) - b.channels()["RGBA"].pixels.astype(np.float32)).mean() > 0.01
    assert (out / "contact_sheet.png").stat().st_size > 0 and (out / "morph.glb").stat().st_size > 0
    import imageio_ffmpeg
    probe = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-i", str(out / "morph.mp4")], capture_output=True, text=True)
    assert "h264" in probe.stderr and "yuv420p(tv, bt709" in probe.stderr, probe.stderr
    assert len(list((out / "keyframes").glob("*.json"))) == 3
    jumps = json.loads((out / "swap_jumps.json").read_text())
    assert sorted(jumps) == ["0", "1", "2"] and all(j["mean_abs_rgb"] > 0 for j in jumps.values())
    with OpenEXR.File(str(frames[0])) as f:
        assert f.header()["morph:shows"] == "original"
    with OpenEXR.File(str(frames[1])) as f:
        assert f.header()["morph:shows"] == "lattice"


def test_bad_scene_file_names_the_key(tmp_path, assets):
    bad = tmp_path / "bad.toml"
    bad.write_text('[timeline]\nfps = 3\n[[keyframe]]\nmesh = "a.obj"\n[[keyframe]]\nmesh = "b.obj"\n')
    r = subprocess.run([sys.executable, "-m", "morph.cli", "demo", str(bad), "-o", str(tmp_path / "o")],
                       capture_output=True, text=True, env=dict(os.environ, MORPH_ASSETS=str(assets)))
    assert r.returncode == 2 and "timeline.fps: unknown key" in r.stderr
    one = tmp_path / "one.toml"
    one.write_text('[[keyframe]]\nmesh = "a.obj"\n')
    r = subprocess.run([sys.executable, "-m", "morph.cli", "demo", str(one), "-o", str(tmp_path / "o")],
                       capture_output=True, text=True, env=dict(os.environ, MORPH_ASSETS=str(assets)))
    assert r.returncode == 2 and "two or more keyframes" in r.stderr
    assert not (tmp_path / "o" / "frames").exists() or not list((tmp_path / "o" / "frames").iterdir())


def test_every_example_scene_renders(tmp_path, assets):
    """Each scene in scenes/ besides the demo (run whole above): two frames render, as its header says."""
    import OpenEXR

    scenes = sorted(p for p in (REPO / "scenes").glob("*.toml") if p.name != "paper_demo.toml")
    assert scenes
    for scene in scenes:
        out = tmp_path / scene.stem / "f.####.exr"
        r = subprocess.run([sys.executable, "-m", "morph.cli", "render", str(scene), "--frames", "1,12",
                            "-o", str(out)], capture_output=True, text=True, timeout=600,
                           env=dict(os.environ, MORPH_ASSETS=str(assets)))
        assert r.returncode == 0, (scene.name, r.stderr)
        for f in ("0001", "0012"):
            with OpenEXR.File(str(out.parent / f"f.{f}.exr")) as exr:
                rgb = exr.channels()["RGBA"].pixels[..., :3].astype(np.float32)
            assert np.isfinite(rgb).all() and rgb.std() > 0.01, (scene.name, f)
