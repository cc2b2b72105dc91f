"""Bad input gives one line naming the file or argument, exit status 2, and no output file."""

import pytest

BAD_FILES = {
    "empty.obj": "",
    "nan.obj": "v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n",
    "inf.obj": "v 0 0 0\nv 1 0 0\nv 0 inf 0\nf 1 2 3\n",
    "zero_area.obj": "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 1 3 2\n",
    "cloud.ply": "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                 "end_header\n0 0 0\n1 0 0\n0 1 0\n",
    "mesh.xyz": "0 0 0\n",
    "garbage.glb": "this is not a glb file",
}
EXPECT = {"empty.obj": "empty", "nan.obj": "NaN or infinite", "inf.obj": "NaN or infinite",
          "zero_area.obj": "zero area", "cloud.ply": "point cloud", "mesh.xyz": "unsupported mesh format",
          "garbage.glb": "cannot read"}


def _check(result, must_name, outputs):
    assert result.returncode == 2, result.stderr
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("morph: error: ") and must_name in lines[0], lines[0]
    assert "Traceback" not in result.stderr
    for p in outputs:
        assert not p.exists(), f"{p} was written"


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_bad_mesh_files(tmp_path, morph_cli, name):
    src = tmp_path / name
    src.write_text(BAD_FILES[name])
    outs = [tmp_path / "out.npz", tmp_path / "out.ply", tmp_path / "out.json"]
    r = morph_cli("fit", src, "-o", outs[0], "--export", outs[1], "--report", outs[2], cwd=tmp_path)
    _check(r, name, outs)
    assert EXPECT[name] in r.stderr


def test_missing_file(tmp_path, morph_cli):
    out = tmp_path / "x.npz"
    r = morph_cli("fit", tmp_path / "nope.obj", "-o", out)
    _check(r, "nope.obj", [out])
    assert "no such file" in r.stderr


@pytest.mark.parametrize("args,name", [
    (["--rows", "1"], "--rows"), (["--rows", "5000"], "--rows"), (["--cols", "2"], "--cols"),
    (["--cols", "abc"], "--cols"), (["--texture", "missing.png"], "missing.png"),
    (["--export", "out.fbx"], "out.fbx"), (["--settings", "missing.toml"], "missing.toml"),
])
def test_bad_arguments(tmp_path, assets, morph_cli, args, name):
    out = tmp_path / "x.npz"
    r = morph_cli("fit", assets / "khronos_duck/Duck.glb", "-o", out, *args, cwd=tmp_path)
    _check(r, name, [out, tmp_path / "out.fbx"])


def test_bad_settings_file_names_the_key(tmp_path, assets, morph_cli):
    out = tmp_path / "x.npz"
    for text, key in [("[fit]\nrowz = 3\n", "fit.rowz"), ("[fit]\nrows = 'many'\n", "fit.rows"),
                      ("[fit]\nmargin = -1.0\n", "fit.margin"), ("[fit]\nnormals = 'up'\n", "fit.normals"),
                      ("[fit\n", "invalid TOML"), ("[fit]\n[[fit.pin]]\nindex = [99, 0]\npoint = [0, 0, 0]\n", "fit.pin[0].index")]:
        s = tmp_path / "s.toml"
        s.write_text(text)
        r = morph_cli("fit", assets / "khronos_duck/Duck.glb", "--settings", s, "-o", out)
        _check(r, key, [out])
        assert "s.toml" in r.stderr


def test_unwritable_output_folder(tmp_path, assets, morph_cli):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("a file where the output folder should be")
    r = morph_cli("fit", assets / "khronos_duck/Duck.glb", "-o", blocker / "x.npz")
    _check(r, "x.npz", [blocker / "x.npz"])
    assert "folder" in r.stderr
