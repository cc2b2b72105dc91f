"""`morph animate`: scene files, per-frame meshes and the animated glTF."""

import json
import struct

import numpy as np
import trimesh

SCENE = """
[fit]
rows = 16
cols = 32

[timeline]
frames_per_segment = 4
hold = 2
easing = "ease_in_out"

[[keyframe]]
mesh = "$MORPH_ASSETS/keenan_crane/spot/spot_control_mesh.obj"

[[keyframe]]
mesh = "$MORPH_ASSETS/odedstein_meshes/penguin/penguin_control_mesh.obj"

[[keyframe]]
mesh = "$MORPH_ASSETS/quaternius/Vase/Vase.obj"
"""


def read_glb(path):
    raw = path.read_bytes()
    magic, version, total = struct.unpack("<4sII", raw[:12])
    assert magic == b"glTF" and version == 2 and total == len(raw)
    n = struct.unpack("<I", raw[12:16])[0]
    return json.loads(raw[20:20 + n])


def test_animate_writes_frames_and_gltf(tmp_path, assets, morph_cli):
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE)
    out = tmp_path / "out"
    r = morph_cli("animate", scene, "-o", out, env={"MORPH_ASSETS": str(assets)})
    assert r.returncode == 0, r.stderr
    frames = sorted((out / "frames").glob("morph.*.ply"))
    assert len(frames) == 3 * 2 + 2 * 3          # holds of 2, 3 in-betweens per segment
    first = trimesh.load(frames[0], process=False)
    assert len(first.vertices) == 16 * 32 + 2
    doc = read_glb(out / "morph.glb")
    prim = doc["meshes"][0]["primitives"][0]
    assert len(prim["targets"]) == 2                # one morph target per further keyframe
    anim = doc["animations"][0]
    times = doc["accessors"][anim["samplers"][0]["input"]]
    weights = doc["accessors"][anim["samplers"][0]["output"]]
    assert times["count"] == len(frames) and weights["count"] == len(frames) * 2
    back = trimesh.load(out / "morph.glb", force="mesh", process=False)
    assert len(back.faces) == 2 * 16 * 32
    # frame 1 is keyframe 0 exactly (the glTF base); the last frame is the last keyframe
    assert np.allclose(back.vertices, first.vertices, atol=1e-6)
    assert len(list((out / "keyframes").glob("*.json"))) == 3


def test_animate_frame_subset_and_bad_input(tmp_path, assets, morph_cli):
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE)
    env = {"MORPH_ASSETS": str(assets)}
    r = morph_cli("animate", scene, "--frames", "1-2,5", "-o", tmp_path / "o", env=env)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (tmp_path / "o" / "frames").iterdir()) == [
        "morph.0001.ply", "morph.0002.ply", "morph.0005.ply"]
    cases = [
        ("--frames", "20", SCENE, "outside the timeline"),
        ("--frames", "5-2x0", SCENE, "step must be a positive integer"),
        ("--frames", "x", SCENE, "--frames x"),
        (None, None, SCENE.split("[[keyframe]]")[0] + "[[keyframe]]" + SCENE.split("[[keyframe]]")[1], "two or more keyframes"),
        (None, None, SCENE.replace("easing = \"ease_in_out\"", "easing = \"bounce\""), "timeline.easing"),
        (None, None, SCENE.replace("hold = 2", "hold = 2\nspeed = 3"), "timeline.speed: unknown key"),
        (None, None, SCENE.replace("hold = 2", "hold = 2\nnormals = \"smooth\""), "timeline.normals"),
        (None, None, SCENE.replace("hold = 2", "hold = 2\nuntangle = \"yes\""), "timeline.untangle"),
        (None, None, SCENE + "[keyframe.fit]\nrows = 8\n", "cannot be paired"),
        (None, None, SCENE.replace("Vase/Vase.obj", "Vase/Nope.obj"), "Nope.obj: no such file"),
    ]
    for flag, value, text, message in cases:
        scene.write_text(text)
        out = tmp_path / "bad"
        args = ["animate", scene, "-o", out] + ([flag, value] if flag else [])
        r = morph_cli(*args, env=env)
        assert r.returncode == 2, (message, r.stderr)
        assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert not list(out.glob("frames/*.ply")), message


def test_usd_export_has_the_frames_as_time_samples(tmp_path, assets, morph_cli):
    from pxr import Usd, UsdGeom

    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE)
    out = tmp_path / "out"
    r = morph_cli("animate", scene, "--frames", "1,4,7", "-o", out, "--usd", "morph.usdc",
                  env={"MORPH_ASSETS": str(assets)})
    assert r.returncode == 0, r.stderr
    stage = Usd.Stage.Open(str(out / "morph.usdc"))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1.0, 7.0)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/morph/lattice"))
    points = mesh.GetPointsAttr()
    assert points.GetTimeSamples() == [1.0, 4.0, 7.0]
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
    assert (counts == 3).all() and len(counts) == 2 * 16 * 32
    for f in (1, 4, 7):                     # the same points as the frame's PLY
        ply = trimesh.load(out / "frames" / f"morph.{f:04d}.ply", process=False)
        assert np.allclose(np.array(points.Get(float(f))), ply.vertices, atol=1e-6)
    assert not list(out.glob(".*tmp*"))
    bad = morph_cli("animate", scene, "--frames", "1", "-o", tmp_path / "bad", "--usd", "morph.abc",
                    env={"MORPH_ASSETS": str(assets)})
    assert bad.returncode == 2 and "USD files end in .usd, .usda or .usdc" in bad.stderr
    assert not (tmp_path / "bad" / "frames").exists() or not list((tmp_path / "bad" / "frames").iterdir())
