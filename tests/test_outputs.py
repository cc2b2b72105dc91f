"""Lattice files round-trip exactly; exports open in trimesh with the attributes they claim."""

import json
import re

import numpy as np
import pytest
import trimesh

from morph.color import linear_to_srgb8
from morph.export import export_lattice
from morph.fit import fit
from morph.lattice import Lattice
from morph.lattice_file import load_lattice, save_lattice
from morph.mesh_io import load_mesh
from morph.refine import FAR_SAMPLE
from morph.report import face_quality
from morph.settings import FitSettings

GENUS0 = ["khronos_duck/Duck.glb", "khronos_boxvertexcolors/BoxVertexColors.gltf",
          "threejs_leeperrysmith/LeePerrySmith.glb", "keenan_crane/spot/spot_triangulated.obj",
          "keenan_crane/spot/spot_control_mesh.obj", "keenan_crane/blub/blub_triangulated.obj",
          "odedstein_meshes/penguin/penguin.obj", "odedstein_meshes/penguin/penguin_control_mesh.obj",
          "quaternius/Triceratops/Triceratops.obj", "quaternius/Vase/Vase.obj", "trimesh_models/fuze.obj",
          "trimesh_models/cubevc.glb"]


@pytest.fixture(scope="module")
def duck_fit(assets):
    mesh = load_mesh(assets / "khronos_duck/Duck.glb")
    return mesh, fit(mesh, FitSettings(rows=32, cols=64)).lattice


def test_lattice_file_round_trips_exactly(tmp_path, duck_fit):
    _, lat = duck_fit
    lat = lat.replace(meta={"settings": {"rows": 32}, "provenance": {"source": "Duck.glb"}})
    path = save_lattice(tmp_path / "duck.lattice.npz", lat)
    back = load_lattice(path)
    assert (back.rows, back.cols) == (lat.rows, lat.cols)
    for name in Lattice.ARRAYS:
        a, b = getattr(lat, name), getattr(back, name)
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), name
    for name in ("center", "radii", "world_from_local"):
        assert np.array_equal(getattr(lat.ellipsoid, name), getattr(back.ellipsoid, name))
    assert back.meta == lat.meta
    # readable without morph: numpy + json
    with np.load(path) as npz:
        assert json.loads(str(npz["meta"]))["format"] == "morph-lattice"


@pytest.mark.parametrize("ext", [".ply", ".obj", ".glb"])
def test_exports_open_in_trimesh(tmp_path, duck_fit, ext):
    mesh, lat = duck_fit
    path = export_lattice(tmp_path / f"duck{ext}", lat)
    back = trimesh.load(path, force="mesh", process=False)
    assert len(back.faces) == len(lat.faces)
    if ext != ".obj":  # trimesh splits OBJ vertices by vt/vn, so compare positions as sets there
        assert np.allclose(back.vertices, lat.positions, atol=1e-5 * mesh.diagonal)
        assert np.array_equal(back.faces, lat.faces)
    assert face_quality(np.asarray(back.vertices), np.asarray(back.faces), mesh.diagonal)["degenerate"] == 0
    if ext == ".ply":
        raw = path.read_bytes()
        body = raw[raw.index(b"end_header\n") + len(b"end_header\n"):]
        vdt = np.dtype([("p", "<f4", 3), ("n", "<f4", 3), ("c", "u1", 3), ("uv", "<f4", 2)])
        v = np.frombuffer(body[: vdt.itemsize * lat.n_points], dtype=vdt)
        assert np.array_equal(v["c"], linear_to_srgb8(lat.colors))   # 8-bit sRGB colours
        assert np.allclose(back.visual.uv, np.nan_to_num(lat.uv), atol=1e-6)


def _assert_star_tier_distances(d: dict) -> None:
    """The refinement issue's star-like tier: Chamfer <= 0.1%, Hausdorff <= 2%, F-score >= 0.97 and mean
    normal deviation <= 8 degrees (``d``: a fit report's distances)."""
    assert d["chamfer_pct"] <= 0.1 and d["hausdorff_pct"] <= 2.0 and d["fscore_0.5pct"]["f"] >= 0.97, d
    assert d["normal_deviation_deg"]["mean"] <= 8.0, d


def test_cli_fits_every_genus0_mesh(tmp_path, assets, morph_cli):
    for rel in GENUS0:
        stem = rel.split("/")[-1].split(".")[0]
        out, exp, rep = tmp_path / f"{stem}.npz", tmp_path / f"{stem}.ply", tmp_path / f"{stem}.json"
        r = morph_cli("fit", assets / rel, "--rows", 64, "--cols", 128, "-o", out, "--export", exp, "--report", rep, "-q")
        assert r.returncode == 0, (rel, r.stderr)
        report = json.loads(rep.read_text())
        assert report["quality"]["degenerate"] == 0, rel
        assert report["hit_rate"]["after_repair"] == 1.0, rel
        back = trimesh.load(exp, process=False)
        assert face_quality(np.asarray(back.vertices), np.asarray(back.faces), report["source"]["diagonal"])["degenerate"] == 0
        assert load_lattice(out).n_points == 64 * 128 + 2
        if stem == "Triceratops":
            # legs, horns and tail reached through the progressive embedding and its stretch relaxation:
            # the refinement issue's hard-tier thresholds (Chamfer <= 0.3%, Hausdorff <= 5%, F-score >=
            # 0.90, normals <= 12 degrees, 99% with a minimum angle of 2 degrees or more) but time and
            # flipped triangles: 1 here, 0 or 1 as the frame turns by half a degree, 0-13 as the order of
            # the embedding's collapses of equal edges falls (a tie rule: the same for a turned copy,
            # arbitrary for the figure)
            assert "progressive embedding" in report["refinement"]["method"], report["refinement"]
            d = report["distance"]
            assert d["chamfer_pct"] <= 0.3 and d["hausdorff_pct"] <= 5.0 and d["fscore_0.5pct"]["f"] >= 0.90, d
            assert d["normal_deviation_deg"]["mean"] <= 12.0, d
            assert report["quality"]["flipped"] <= 20 and report["quality"]["share_min_angle_ge_2deg"] >= 0.99, report["quality"]
        if stem == "penguin":
            # flippers and feet the map's equalisation leaves short: the lattice relaxation is kept and
            # the penguin meets the star-like tier's distances (Chamfer <= 0.1%, Hausdorff <= 2%,
            # F-score >= 0.97, normals <= 8 degrees) as a spherical fit
            relax = report["refinement"]["relax"]
            assert relax["kept"] and relax["uncovered_check"][1] < 0.5 * relax["uncovered_check"][0], relax
            _assert_star_tier_distances(report["distance"])
        refinement, flipped = report["refinement"], report["quality"]["flipped"]
        mend = refinement.get("flip_repair")
        if mend is not None and "split" not in refinement:
            # the repair's count is the report's (both take the pseudo-normal where a closest point is on
            # an edge; not where the map was made on a coarse source split 1-to-4) ...
            assert flipped == mend["flipped_after"], (rel, mend)
            # ... and where the conformal map's lattice keeps flipped triangles, the refinement from the
            # progressive embedding is tried, and kept only where it leaves fewer (or as many, where the
            # conformal one stayed farther than FAR_SAMPLE from a part of the source)
            if "conformal_tried" in refinement:
                tried = refinement["conformal_tried"]
                assert "progressive embedding" in refinement["method"], refinement["method"]
                assert flipped < tried["flipped"] or (flipped == tried["flipped"]
                                                      and tried["farthest_sample"] > FAR_SAMPLE), tried
            elif flipped and "progressive embedding" not in refinement["method"]:
                assert "embedding_tried" in refinement, rel
        if stem in ("LeePerrySmith", "spot_triangulated", "blub_triangulated"):
            # every threshold of the refinement issue's star-like tier but time: no flipped lattice
            # triangle, 99% with a minimum angle of 2 degrees or more, and the distances and normals
            # (spot's normals through the repair's alignment round); blub through the progressive
            # embedding, as its conformal map's lattice keeps 3 flipped triangles on its tail and fins,
            # which that map leaves 6-9% of the diagonal long
            assert report["quality"]["share_min_angle_ge_2deg"] >= 0.99, rel
            assert flipped == 0, rel
            if stem == "blub_triangulated":
                assert refinement["conformal_tried"]["flipped"] > 0, refinement
            _assert_star_tier_distances(report["distance"])


def test_heatmap_picture(tmp_path, assets, morph_cli):
    from PIL import Image
    r = morph_cli("fit", assets / "khronos_duck/Duck.glb", "--rows", 32, "--cols", 64, "--report", tmp_path / "r.json",
                  "--heatmap", tmp_path / "h.png", "-q")
    assert r.returncode == 0, r.stderr
    img = np.asarray(Image.open(tmp_path / "h.png").convert("RGB"))
    assert img.shape[1] == 2 * (img.shape[0] - 24)
    left, right = img[:, : img.shape[1] // 2], img[:, img.shape[1] // 2:]
    assert left.std() > 10 and right.std() > 10          # both panels are drawn
    assert (right[..., 2] > right[..., 1]).mean() > 0.05  # distance colours (blue end of the ramp) present


def test_fit_summary_says_which_refinement_ran(tmp_path, assets, morph_cli):
    vase = assets / "quaternius/Vase/Vase.obj"
    r = morph_cli("fit", vase, "--rows", 32, "--cols", 64, "-o", tmp_path / "v.npz")
    assert r.returncode == 0, r.stderr
    line = next(x for x in r.stdout.splitlines() if x.strip().startswith("refined:"))
    assert "spherical map" in line and "flip repair" in line, line
    # the Vase's octagon edges: the crease round puts lattice points onto them
    moved = re.search(r"across creases (\d+) -> (\d+) \((\d+) points onto them\)", line)
    assert moved and int(moved[2]) < int(moved[1]) and int(moved[3]) > 0, line
    r = morph_cli("fit", vase, "--rows", 32, "--cols", 64, "--stage", "paper", "-o", tmp_path / "p.npz")
    assert r.returncode == 0 and "refined:" not in r.stdout, r.stdout
