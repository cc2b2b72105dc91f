"""`morph render`: multi-channel EXR frames with exact ids, camera depth and job metadata."""

import json

import numpy as np
import OpenEXR
import pytest

SCENE = """
[fit]
rows = 16
cols = 32

[timeline]
frames_per_segment = 4

[render]
width = 40
height = 30
spp = 4
compression = "{compression}"

[[keyframe]]
mesh = "$MORPH_ASSETS/keenan_crane/spot/spot_control_mesh.obj"

[[keyframe]]
mesh = "$MORPH_ASSETS/odedstein_meshes/penguin/penguin_control_mesh.obj"
"""

CHANNELS = {"R", "G", "B", "A", "albedo.R", "albedo.G", "albedo.B", "N.X", "N.Y", "N.Z", "P.X", "P.Y", "P.Z", "Z", "id",
            "denoised.R", "denoised.G", "denoised.B"}


@pytest.mark.parametrize("compression", ["zip", "piz"])
def test_render_frames(tmp_path, assets, morph_cli, compression):
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE.format(compression=compression))
    r = morph_cli("render", scene, "--frames", "1-3", "-o", tmp_path / "out" / "shot.####.exr",
                  env={"MORPH_ASSETS": str(assets)})
    assert r.returncode == 0, r.stderr
    files = sorted((tmp_path / "out").iterdir())
    assert [f.name for f in files] == ["shot.0001.exr", "shot.0002.exr", "shot.0003.exr"]
    with OpenEXR.File(str(files[1]), separate_channels=True) as f:
        ch = {k: v.pixels for k, v in f.channels().items()}
        header = dict(f.header())
    assert set(ch) == CHANNELS
    for name in ("R", "G", "B", "A", "albedo.R", "N.X", "denoised.R"):
        assert ch[name].dtype == np.float16, name
    for name in ("P.X", "Z", "id"):
        assert ch[name].dtype == np.float32, name
    expected = OpenEXR.ZIP_COMPRESSION if compression == "zip" else OpenEXR.PIZ_COMPRESSION
    assert header["compression"] == expected
    assert np.allclose(header["chromaticities"], (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290), atol=1e-6)
    assert header["morph:frame"] == 2 and 0 < header["morph:time"] < 1
    assert len(header["morph:scene_sha256"]) == 64 and header["morph:render_seconds"] > 0
    assert json.loads(header["morph:software"])["mitsuba"] == "3.9.1"
    assert json.loads(header["morph:render"])["filter"] == "box"
    assert json.loads(header["morph:render"])["denoise"] == "layer"
    assert np.isfinite(ch["denoised.G"]).all() and ch["denoised.G"].astype(np.float32).std() > 0.005
    rgb = np.stack([ch["R"], ch["G"], ch["B"]], -1).astype(np.float32)
    assert np.isfinite(rgb).all() and rgb.std() > 0.005 and rgb.max() > 0.05   # not blank, no NaN
    # ids are exact integers naming shapes; the morphing lattice covers some pixels
    names = dict(kv.split("=") for kv in header["morph:ids"].split(","))
    ids = ch["id"]
    assert np.array_equal(ids, np.round(ids)) and set(np.unique(ids).astype(int)) <= set(map(int, names))
    morph_id = int([k for k, v in names.items() if v == "morph"][0])
    assert (ids == morph_id).mean() > 0.02
    z = ch["Z"]
    assert np.isfinite(z[ids > 0]).all() and (z[ids > 0] > 0).all() and np.isinf(z[ids == 0]).all()
    # frames 1 shows the original model (keyframe), frame 2 the lattice
    with OpenEXR.File(str(files[0])) as f:
        assert f.header()["morph:shows"] == "original"
    assert header["morph:shows"] == "lattice"


def test_same_frame_same_pixels(tmp_path, assets, morph_cli):
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE.format(compression="zip"))
    env = {"MORPH_ASSETS": str(assets)}
    for run in ("a", "b"):
        r = morph_cli("render", scene, "--frames", "2", "-o", tmp_path / run / "f.####.exr", env=env)
        assert r.returncode == 0, r.stderr
    with OpenEXR.File(str(tmp_path / "a" / "f.0002.exr"), separate_channels=True) as a, \
            OpenEXR.File(str(tmp_path / "b" / "f.0002.exr"), separate_channels=True) as b:
        for name, chan in a.channels().items():
            assert np.array_equal(chan.pixels, b.channels()[name].pixels, equal_nan=True), name


@pytest.mark.parametrize("change,output,message", [
    ("", "out/frame.exr", "needs a run of '#'"),
    ("", "out/frame.####.png", "must end in .exr"),
    ("width = 40", "out/f.####.exr", "render.width: 0 is out of range"),
    ("spp = 4", "out/f.####.exr", "render.fov: 0.0 is out of range"),
    ("BLOCKER", "blocker/f.####.exr", "blocker"),
    ("TEXTURE", "out/f.####.exr", "missing.png: texture file does not exist"),
])
def test_render_bad_input(tmp_path, assets, morph_cli, change, output, message):
    text = SCENE.format(compression="zip")
    if change == "width = 40":
        text = text.replace("width = 40", "width = 0")
    elif change == "spp = 4":
        text = text.replace("spp = 4", "spp = 4\nfov = 0.0")
    elif change == "BLOCKER":
        (tmp_path / "blocker").write_text("a file, not a folder")
    elif change == "TEXTURE":
        text = text.replace('penguin_control_mesh.obj"', 'penguin_control_mesh.obj"\ntexture = "missing.png"')
    scene = tmp_path / "scene.toml"
    scene.write_text(text)
    r = morph_cli("render", scene, "-o", tmp_path / output, env={"MORPH_ASSETS": str(assets)})
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], r.stderr
    assert not list((tmp_path / "out").glob("*.exr")) if (tmp_path / "out").exists() else True


def test_preview_movie_and_sheet(tmp_path, assets, morph_cli):
    import imageio_ffmpeg
    from PIL import Image

    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE.format(compression="zip"))
    env = {"MORPH_ASSETS": str(assets)}
    assert morph_cli("render", scene, "--frames", "1-4", "-o", tmp_path / "f" / "s.####.exr", env=env).returncode == 0
    r = morph_cli("preview", tmp_path / "f" / "s.####.exr", "-o", tmp_path / "m.mp4", "--sheet", tmp_path / "c.png")
    assert r.returncode == 0, r.stderr
    probe = __import__("subprocess").run([imageio_ffmpeg.get_ffmpeg_exe(), "-i", str(tmp_path / "m.mp4")],
                                         capture_output=True, text=True)
    assert "h264" in probe.stderr and "yuv420p(tv, bt709" in probe.stderr and "40x30" in probe.stderr
    sheet = np.asarray(Image.open(tmp_path / "c.png"))
    assert sheet.shape == (30 + 8, 6 * 44 + 4, 3)
    bad = morph_cli("preview", tmp_path / "nothing.####.exr", "-o", tmp_path / "n.mp4")
    assert bad.returncode == 2 and "no frames match" in bad.stderr and not (tmp_path / "n.mp4").exists()
