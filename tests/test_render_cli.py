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
    files = sorted((tmp_path / "out").glob("*.exr"))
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


def _blocker(text, tmp):
    (tmp / "blocker").write_text("a file, not a folder")
    return text


def _bad_envmap(text, tmp):
    (tmp / "broken.exr").write_bytes(b"not an image at all")
    return text + '\n[[light]]\ntype = "envmap"\nfile = "broken.exr"\n'


PENGUIN = 'penguin_control_mesh.obj"'
BAD_INPUT = [
    (lambda t, _: t, "out/frame.exr", "needs a run of '#'"),
    (lambda t, _: t, "out/frame.####.png", "must end in .exr"),
    (lambda t, _: t.replace("width = 40", "width = 0"), "out/f.####.exr", "render.width: 0 is out of range"),
    (lambda t, _: t + "\n[camera]\nfov = 0.0\n", "out/f.####.exr", "camera.fov: 0.0 is out of range"),
    (_blocker, "blocker/f.####.exr", "blocker"),
    (lambda t, _: t.replace(PENGUIN, PENGUIN + '\ntexture = "missing.png"'), "out/f.####.exr",
     "missing.png: texture file does not exist"),
    (lambda t, _: t + '\n[[light]]\ntype = "envmap"\nfile = "studio.exr"\n', "out/f.####.exr",
     "light[0].file:"),
    (_bad_envmap, "out/f.####.exr", "broken.exr: cannot read the environment map"),
    (lambda t, _: t + '\n[[light]]\ntype = "envmap"\nfile = "sky.png"\n', "out/f.####.exr",
     "light[0].file: sky.png: environment maps must be .exr or .hdr"),
    (lambda t, _: t + '\n[[light]]\ntype = "sunsky"\n[[light]]\ntype = "constant"\n', "out/f.####.exr",
     "light[1]: a scene takes one environment light"),
    (lambda t, _: t + '\n[[light]]\ntype = "constant"\nsize = 2.0\n', "out/f.####.exr",
     "light[0].size: not a setting of a 'constant' light"),
    (lambda t, _: t + "\n[camera]\neye = [0.0, 0.0, 0.0]\ntarget = [0.0, 0.0, -1.0]\n", "out/f.####.exr",
     "the camera [0.0, 0.0, 0.0] is inside"),
    (lambda t, _: t + "\n[camera]\n[[camera.key]]\nframe = 99\n", "out/f.####.exr",
     "camera.key[0].frame: 99.0 is outside the timeline"),
    (lambda t, _: t.replace("spp = 4", 'spp = 4\nquality = "draft"'), "out/f.####.exr",
     "render.quality: 'draft' is not one of"),
    (lambda t, _: t.replace("spp = 4", "spp = 4\nshutter = 0.5\nsubframes = 8"), "out/f.####.exr",
     "render.subframes: 8 sub-frames need at least as many samples"),
]


@pytest.mark.parametrize("edit,output,message", BAD_INPUT)
def test_render_bad_input(tmp_path, assets, morph_cli, edit, output, message):
    scene = tmp_path / "scene.toml"
    scene.write_text(edit(SCENE.format(compression="zip"), tmp_path))
    r = morph_cli("render", scene, "-o", tmp_path / output, env={"MORPH_ASSETS": str(assets)})
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    errors = [line for line in lines if line.startswith("morph: error:")]
    # one error line, the last; before it at most the fit's progress lines (the camera check needs the fit)
    assert len(errors) == 1 and lines[-1] == errors[0] and message in errors[0], r.stderr
    assert all(line.startswith("[fit ") for line in lines[:-1]) and "Traceback" not in r.stderr
    # nothing written, not even an empty folder; only a check after the fit (the camera) leaves the
    # fitted lattices, complete files, in the job's fit cache
    written = [p for p in (tmp_path / "out").rglob("*") if p.is_file()] if (tmp_path / "out").exists() else []
    assert all(".morph" in p.parts and "fits" in p.parts for p in written), written
    assert written or not (tmp_path / "out").exists()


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


LOOK = """
[camera]
model = "thinlens"
aperture_radius = 0.02
orbit = 120.0
[[camera.key]]
frame = 1
fov = 32.0
[[camera.key]]
frame = 4
fov = 44.0
[[light]]
type = "envmap"
file = "sky.exr"
intensity = 1.0
[[light]]
type = "area"
position = [1.5, 2.0, 1.0]
intensity = 4.0
[material]
preset = "clay"
"""


def _channels(path):
    with OpenEXR.File(str(path), separate_channels=True) as f:
        return {k: v.pixels for k, v in f.channels().items()}, dict(f.header())


def test_camera_lights_material_motion_blur(tmp_path, assets, morph_cli):
    """Thin lens, animated field of view and a turntable orbit, an environment map and an area light,
    a material preset, motion blur: all in the one scene; frames are the same in any chunking."""
    sky = np.ones((16, 32, 3), np.float32) * np.array([0.2, 0.4, 0.8], np.float32)
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION}, {"RGB": sky}).write(str(tmp_path / "sky.exr"))
    base = SCENE.format(compression="zip").replace("[render]", "[render]\nshutter = 0.5\nsubframes = 4", 1)
    scene = tmp_path / "scene.toml"
    scene.write_text(base + LOOK)
    still = tmp_path / "still.toml"
    still.write_text(SCENE.format(compression="zip") + LOOK)
    env = {"MORPH_ASSETS": str(assets)}
    for name, s, frames in (("a", scene, "2-3"), ("b", scene, "3"), ("still", still, "3")):
        r = morph_cli("render", s, "--frames", frames, "-o", tmp_path / name / "f.####.exr", env=env)
        assert r.returncode == 0, r.stderr
    a, header = _channels(tmp_path / "a" / "f.0003.exr")
    b, _ = _channels(tmp_path / "b" / "f.0003.exr")
    s, _ = _channels(tmp_path / "still" / "f.0003.exr")
    for name in a:                                   # frame 3 alone and as part of 2-3: the same pixels
        assert np.array_equal(a[name], b[name], equal_nan=True), name
    settings = json.loads(header["morph:render"])
    assert settings["shutter"] == 0.5 and settings["subframes"] == 4 and settings["camera"] == "thinlens"
    assert settings["lights"] == ["envmap", "area"] and settings["material"]["roughness"] == 0.8
    rgb = np.stack([a["R"], a["G"], a["B"]], -1).astype(np.float32)
    assert np.isfinite(rgb).all() and rgb.std() > 0.005
    # the background (id 0) is the environment map, seen directly
    sky_px = rgb[a["id"] == 0]
    assert len(sky_px) > 20 and np.allclose(np.median(sky_px, axis=0), [0.2, 0.4, 0.8], atol=0.01)
    # the motion-blurred frame differs from the still one where the model is, not in the sky
    still_rgb = np.stack([s["R"], s["G"], s["B"]], -1).astype(np.float32)
    model = a["id"] == float([k for k, v in (kv.split("=") for kv in header["morph:ids"].split(",")) if v == "morph"][0])
    assert np.abs(rgb - still_rgb)[model].mean() > 0.002
    # the orbit and the field of view animate: frames 2 and 3 see the model at different places
    a2, _ = _channels(tmp_path / "a" / "f.0002.exr")
    assert (a2["id"] != a["id"]).mean() > 0.01


def test_dissolve_frames_are_marked_and_between_the_two(tmp_path, assets, morph_cli):
    env = {"MORPH_ASSETS": str(assets)}
    cut, fade = tmp_path / "cut.toml", tmp_path / "fade.toml"
    cut.write_text(SCENE.format(compression="zip").replace("spp = 4", 'spp = 128\ndenoise = "off"'))
    fade.write_text(SCENE.format(compression="zip").replace("spp = 4", 'spp = 128\ndenoise = "off"\ndissolve = 1'))
    for name, scene in (("cut", cut), ("fade", fade)):
        r = morph_cli("render", scene, "--frames", "1-2", "-o", tmp_path / name / "f.####.exr", env=env)
        assert r.returncode == 0, r.stderr
    c1, _ = _channels(tmp_path / "cut" / "f.0001.exr")      # the original (keyframe 0)
    c2, _ = _channels(tmp_path / "cut" / "f.0002.exr")      # the approximation
    d2, header = _channels(tmp_path / "fade" / "f.0002.exr")
    assert header["morph:shows"] == "dissolve 0.500 of the original of keyframe 0"
    rgb = lambda ch: np.stack([ch["R"], ch["G"], ch["B"]], -1).astype(np.float32)   # noqa: E731
    # the cross-fade is the mean of the approximation and the original (rendered from the same frame)
    differs = np.abs(rgb(c2) - rgb(c1)).max(axis=2) > 0.05
    assert differs.mean() > 0.01
    mid = 0.5 * (rgb(c2) + rgb(c1))
    assert np.abs(rgb(d2) - mid)[differs].mean() < 0.5 * np.abs(rgb(d2) - rgb(c2))[differs].mean()
