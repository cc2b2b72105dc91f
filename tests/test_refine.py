"""The refinement stage (issue: faithful approximations of hard shapes): the spherical map, the repairs
that make a source one closed genus-0 body, the fallback to the envelope, and layout consistency."""

from __future__ import annotations

import numpy as np
import pytest

from morph.closest import ClosestPointIndex, sample_surface
from morph.errors import MorphInputError
from morph.flip_repair import flipped_faces
from morph.fit import fit
from morph.mesh_io import Material, SourceMesh, load_mesh
from morph.report import fit_report
from morph.settings import FitSettings
from morph.sphere_mesh import sphere_mesh
from morph.spherical import conformal_flow, equalise_density, is_sphere_like, locate, mobius_centre, sphere_flips


def _cup(n: int = 48):
    """A closed cup (outer wall, rim, inner wall, inner floor) made by revolving a profile: genus 0 and
    deeply concave, the paper's Fig. 8 case."""
    import trimesh

    profile = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0], [0.85, 2.0], [0.85, 0.3], [0.0, 0.3]])
    # densify the profile so the walls have rings of vertices
    pts = []
    for a, b in zip(profile[:-1], profile[1:]):
        for t in np.linspace(0, 1, 12, endpoint=False):
            pts.append(a + t * (b - a))
    pts.append(profile[-1])
    m = trimesh.creation.revolve(np.array(pts), sections=n)
    m.merge_vertices()
    return m


def _source(tm, name: str = "cup") -> SourceMesh:
    v = np.asarray(tm.vertices, dtype=np.float64)
    f = np.asarray(tm.faces, dtype=np.int64)
    return SourceMesh(path=name, vertices=v, faces=f, normals=np.asarray(tm.vertex_normals), uv=None,
                      vertex_colors=None, face_colors=None, face_material=np.zeros(len(f), dtype=np.int64),
                      materials=(Material("grey", np.full(3, 0.5)),), face_geometry=np.zeros(len(f), dtype=np.int64), geometry_names=(name,))


def test_spherical_map_of_a_cup_is_one_to_one_and_reaches_its_floor():
    tm = _cup()
    v, f = np.asarray(tm.vertices), np.asarray(tm.faces)
    if np.einsum("ij,ij->i", np.asarray(tm.face_normals), tm.triangles_center - tm.centroid).mean() < 0:
        f = f[:, ::-1]
    assert is_sphere_like(f, len(v)) is None
    s = conformal_flow(v, f)
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    s = mobius_centre(s, f, area)
    s, _ = equalise_density(s, f, area)
    assert not sphere_flips(s, f).any()
    # every direction on the sphere lands in exactly one face: the map covers the whole source
    rng = np.random.default_rng(0)
    q = rng.normal(size=(2000, 3))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    face, bary = locate(s, f, q)
    assert (bary >= -1e-9).all() and np.allclose(bary.sum(axis=1), 1)
    # the fitted lattice reaches the inner floor (z = 0.3, radius < 0.85) that search lines cannot
    import trimesh

    mesh = _source(trimesh.Trimesh(v, f, process=False))
    res = fit(mesh, FitSettings(rows=32, cols=64, up="z"))
    p = res.lattice.positions
    floor = (np.abs(p[:, 2] - 0.3) < 1e-6) & (np.hypot(p[:, 0], p[:, 1]) < 0.84)
    assert floor.sum() >= 20, floor.sum()
    paper = fit(mesh, FitSettings(rows=32, cols=64, up="z", refine=False)).lattice.positions
    assert ((np.abs(paper[:, 2] - 0.3) < 1e-6) & (np.hypot(paper[:, 0], paper[:, 1]) < 0.84)).sum() < floor.sum()
    assert "why_not_spherical" not in res.stats.refine


def test_vase_inside_is_covered(assets):
    """The inside of Quaternius' vase: 99% of the inner wall within 1% of the diagonal of the lattice."""
    mesh = load_mesh(assets / "quaternius/Vase/Vase.obj")
    res = fit(mesh, FitSettings())
    assert "why_not_spherical" not in res.stats.refine
    pts, face = sample_surface(mesh.vertices, mesh.faces, 20000, seed=5)
    centre = mesh.vertices.mean(axis=0)
    radial = pts - centre
    radial[:, 1] = 0.0
    inner = np.einsum("ij,ij->i", mesh.face_normals()[face], radial) < -0.3 * np.linalg.norm(radial, axis=1)
    assert inner.mean() > 0.1      # the inner wall is a real part of the surface
    d = ClosestPointIndex(res.lattice.positions, res.lattice.faces).query(pts[inner]).distance
    assert np.percentile(d, 99) <= 0.01 * mesh.diagonal, np.percentile(d, 99) / mesh.diagonal
    rep = fit_report(mesh, res.lattice, res.stats)
    assert rep["distance"]["chamfer_pct"] <= 0.3 and rep["distance"]["hausdorff_pct"] <= 5.0, rep["distance"]
    # every hard-tier threshold of the refinement issue but time: F-score, normals, no flipped lattice
    # triangle (the pole fan on its bottom, evened by morph/pole_caps.py; 0 in 4 of 5 half-degree turns
    # of the frame, benchmarks/bench_refine_spread.py) and 99% with a minimum angle of 2 degrees or more
    assert rep["distance"]["fscore_0.5pct"]["f"] >= 0.90 and rep["distance"]["normal_deviation_deg"]["mean"] <= 12.0
    assert rep["quality"]["flipped"] == 0 and rep["quality"]["share_min_angle_ge_2deg"] >= 0.99, rep["quality"]


def test_repairs_make_real_sources_sphere_like(assets):
    tri = load_mesh(assets / "quaternius/Triceratops/Triceratops.obj")
    sm, why = sphere_mesh(*tri.welded)
    assert why is None and any("non-manifold" in n for n in sm.notes)
    assert is_sphere_like(sm.faces, len(sm.vertices)) is None
    assert (sm.source_face >= 0).all()          # nothing had to be invented
    suz = load_mesh(assets / "khronos_suzanne/glTF/Suzanne.gltf")
    sm, why = sphere_mesh(*suz.welded)
    assert why is None
    assert any("holes closed" in n for n in sm.notes) and any("bodies left out" in n for n in sm.notes)
    assert 0.0 < sm.left_out_area_share < 0.1
    assert (sm.source_face < 0).any()
    bob = load_mesh(assets / "keenan_crane/bob/bob_tri.obj")
    assert sphere_mesh(*bob.welded) == (None, "genus 1")


def test_a_source_the_map_cannot_take_falls_back_to_the_envelope(assets):
    bob = load_mesh(assets / "keenan_crane/bob/bob_tri.obj")
    res = fit(bob, FitSettings(rows=24, cols=48))
    assert res.stats.refine["why_not_spherical"] == "genus 1"
    with pytest.raises(MorphInputError, match="refine_method = 'spherical' is not possible: genus 1"):
        fit(bob, FitSettings(rows=24, cols=48, refine_method="spherical"))


def test_two_heads_put_the_same_rows_on_corresponding_heights(assets):
    """Criterion: the mean height of each ring (0 = chin, 1 = crown, along the lattice's pole axis) falls
    from ring to ring on both heads (it never rises by more than 1% of the height), and differs between LeePerrySmith and Suzanne by at most 0.1 on
    average and 0.2 at worst."""
    heights = []
    for rel in ("threejs_leeperrysmith/LeePerrySmith.glb", "khronos_suzanne/glTF/Suzanne.gltf"):
        mesh = load_mesh(assets / rel)
        lat = fit(mesh, FitSettings()).lattice
        y = lat.positions[: lat.rows * lat.cols, 1].reshape(lat.rows, lat.cols)
        lo, hi = mesh.vertices[:, 1].min(), mesh.vertices[:, 1].max()
        heights.append(((y - lo) / (hi - lo)).mean(axis=1))
    a, b = heights
    assert (np.diff(a) < 0.01).all() and (np.diff(b) < 0.01).all()
    assert a[0] - a[-1] > 0.9 and b[0] - b[-1] > 0.9
    assert np.abs(a - b).mean() <= 0.1 and np.abs(a - b).max() <= 0.2, (np.abs(a - b).mean(), np.abs(a - b).max())


@pytest.mark.parametrize("rel,problem", [("keenan_crane/bob/bob_tri.obj", "genus 1"),
                                         ("trimesh_models/octagonal_pocket.ply", "genus 1"),
                                         ("odedstein_meshes/cube/cube_no_bottom.obj", "boundary edges"),
                                         ("quaternius/Bucket/Bucket.obj", "separate bodies")],
                         ids=["bob", "pocket", "open-cube", "bucket"])
def test_what_one_lattice_cannot_cover_is_a_warning_with_the_uncovered_share(tmp_path, assets, morph_cli, rel, problem):
    import json

    r = morph_cli("fit", assets / rel, "--rows", 32, "--cols", 64, "--report", tmp_path / "r.json", "-q")
    assert r.returncode == 0, r.stderr
    lines = r.stderr.strip().splitlines()
    assert all(line.startswith("morph: warning: ") for line in lines), lines
    assert any(problem in line for line in lines), lines
    uncovered = [line for line in lines if "of the source area is uncovered" in line]
    assert len(uncovered) == 1
    rep = json.loads((tmp_path / "r.json").read_text())
    assert f"{100 * rep['distance']['uncovered_area_share']:.1f}%" in uncovered[0]


def test_flip_repair_turns_lattice_triangles_back_onto_the_surface(assets):
    """spot's horns and ears leave lattice triangles facing away from the surface after the map (28 at
    64x128); the repair moves their corners on the sphere and leaves at most a tenth of them, then at
    most half of the triangles under 2 degrees (120), then lines up the triangles turned away from the
    surface, and every point stays on the source."""
    mesh = load_mesh(assets / "keenan_crane/spot/spot_triangulated.obj")
    res = fit(mesh, FitSettings(refine=True))
    mend = res.stats.refine["flip_repair"]
    assert mend["flipped_before"] >= 10 and mend["moved"] > 0
    rep = fit_report(mesh, res.lattice, res.stats)
    assert 10 * rep["quality"]["flipped"] <= mend["flipped_before"], (rep["quality"]["flipped"], mend)
    assert mend["flipped_after"] <= rep["quality"]["flipped"] + 1
    assert mend["thin_before"] >= 50 and 2 * mend["thin_after"] <= mend["thin_before"], mend
    assert rep["quality"]["share_min_angle_ge_2deg"] >= 0.99
    d = ClosestPointIndex(mesh.vertices, mesh.faces).query(res.lattice.positions).distance
    assert d.max() < 1e-9 * mesh.diagonal
    # the repair is not paid for in distance: the star-tier Chamfer and Hausdorff still hold
    assert rep["distance"]["chamfer_pct"] <= 0.1 and rep["distance"]["hausdorff_pct"] <= 2.0
    # the alignment round lines up the fans across the neck (752 triangles turned over 30 degrees ->
    # 469), which takes spot's mean normal deviation under the star tier's 8 degrees (8.3 without it)
    align = mend["align"]
    assert align["moved"] > 0 and 10 * align["misaligned_after"] <= 7 * align["misaligned_before"], align
    assert rep["distance"]["normal_deviation_deg"]["mean"] <= 8.0, rep["distance"]["normal_deviation_deg"]
    # no round leaves the grid folded on the sphere (the alignment round's undoing of one corner beside
    # a neighbour that kept its move left one fold on spot)
    assert mend["sphere_folds"] == 0


def test_the_flip_mask_the_repair_keeps_is_the_full_flip_test(assets, monkeypatch):
    """The repair keeps the report's flip test of its lattice up to date (``flipped=``), and the local
    relaxation around what it leaves tests again only the faces it moved: the masks are those of a full
    test, face by face (the penguin leaves the repair with flips, so both paths run; on the conformal
    map's lattice: the second try from the progressive embedding is left out)."""
    from morph import refine as refine_module

    mesh = load_mesh(assets / "odedstein_meshes/penguin/penguin.obj")
    closest = ClosestPointIndex(mesh.vertices, mesh.faces)
    seen = []
    original = refine_module.repair_flips

    def checked(q, placed, faces, place, closest_, mesh_, movable, **kw):
        given = kw.get("flipped")     # (the fit's own source and index: it works in the lattice frame)
        if given is not None:
            assert np.array_equal(given, flipped_faces(placed, faces, closest_, mesh_))
        out, stats = original(q, placed, faces, place, closest_, mesh_, movable, **kw)
        if given is not None:
            assert np.array_equal(given, flipped_faces(out, faces, closest_, mesh_))
            assert int(given.sum()) == stats["flipped_after"]
            seen.append(stats["flipped_after"])
        return out, stats
    monkeypatch.setattr(refine_module, "repair_flips", checked)
    monkeypatch.setattr(refine_module, "_second_try_from_embedding", lambda *a: a[-1])
    res = fit(mesh, FitSettings(refine=True))
    assert len(seen) == 2 and res.stats.refine["flip_repair"]["local_relax"]["kept"], seen
    # one face's answer is its own, whatever is asked with it
    lat = fit(mesh, FitSettings(refine=False)).lattice     # (the paper's lattice: 600 flipped)
    placed = (lat.positions, lat.face, lat.bary)
    full = flipped_faces(placed, lat.faces, closest, mesh)
    some = np.random.default_rng(3).choice(len(lat.faces), 500, replace=False)
    assert full.sum() > 100 and np.array_equal(flipped_faces(placed, lat.faces, closest, mesh, some), full[some])


def test_the_repair_after_a_local_relaxation_gives_up_only_where_it_would_not_be_kept(assets, monkeypatch):
    """blub's repair leaves flips on its tail; the repair after the relaxation around them gives up
    before its thin round where its flipped-only round leaves no fewer (``give_up_at``), and the whole
    repair, run on a copy, leaves no fewer either: the relaxation is rejected as it was. (On the
    conformal map's lattice: the refinement from the progressive embedding, which blub's flips then
    start, is left out.)"""
    from morph import refine as refine_module

    mesh = load_mesh(assets / "keenan_crane/blub/blub_triangulated.obj")
    original = refine_module.repair_flips
    calls = []

    def checked(q, placed, faces, place, closest_, mesh_, movable, **kw):
        limit = kw.get("give_up_at")
        if limit is not None:
            kw_full = dict(kw, give_up_at=None, flipped=kw["flipped"].copy())
            _, full = original(q.copy(), placed, faces, place, closest_, mesh_, movable, **kw_full)
        out, stats = original(q, placed, faces, place, closest_, mesh_, movable, **kw)
        if limit is not None:
            calls.append((limit, stats, full))
        return out, stats
    monkeypatch.setattr(refine_module, "repair_flips", checked)
    monkeypatch.setattr(refine_module, "_second_try_from_embedding", lambda *a: a[-1])
    res = fit(mesh, FitSettings(refine=True))
    assert len(calls) == 1, calls
    limit, stats, full = calls[0]
    assert stats.get("gave_up") and stats["thin_passes"] == 0 and stats["flipped_after"] >= limit > 0, stats
    assert full["thin_passes"] > 0 and full["flipped_after"] >= limit, full
    assert res.stats.refine["flip_repair"]["local_relax"]["kept"] is False
    assert res.stats.refine["flip_repair"]["flipped_after"] == limit


def test_crease_points_are_placed_where_the_map_puts_them():
    """The crease round's candidates come placed from their arcs (the edge's split by the sines of the
    angles to its ends, or its corner): the point the map gives for the same direction, on a faceted
    gem whose map is the central projection of its (convex) vertices."""
    import trimesh

    from morph.creases import CreaseArcs
    from morph.spherical import normalise

    tm = trimesh.creation.icosphere(subdivisions=1).apply_scale((1.0, 0.75, 0.55))
    tm.merge_vertices()
    v, f = np.asarray(tm.vertices, dtype=np.float64), np.asarray(tm.faces)
    sm, _ = sphere_mesh(v, f)
    s = normalise(sm.vertices - sm.vertices.mean(axis=0))
    arcs = CreaseArcs(s, sm, len(f), 10.0)
    assert arcs.count > 50
    rng = np.random.default_rng(4)
    q = normalise(rng.normal(size=(3000, 3)))
    face, _ = locate(s, sm.faces, q)
    p, ang, (pos, src_face, bary) = arcs.project(q, sm.source_face[face], 2)
    ok = np.isfinite(ang)
    assert ok[:, 0].all() and ok.mean() > 0.9
    at = np.einsum("kj,kjd->kd", bary[ok], v[f[src_face[ok]]])      # (the source face's own corners)
    np.testing.assert_allclose(at, pos[ok], atol=1e-12)
    assert (bary[ok].min(axis=1) == 0).all()      # on an edge of its face
    lf, lb = locate(s, sm.faces, normalise(p[ok]))
    there = np.einsum("kj,kjd->kd", lb, sm.vertices[sm.faces[lf]])
    np.testing.assert_allclose(pos[ok], there, atol=1e-9)


@pytest.mark.parametrize("shape", ["gem", "box"])
def test_lattice_points_go_onto_the_creases_of_a_faceted_model(shape, monkeypatch):
    """A faceted model (an icosahedron split once and squashed, 80 flat faces 20 degrees apart; a
    box): the crease round puts lattice points on the edges between facets, so that the lattice's
    triangles each lie in one facet. The mean normal deviation falls to a third or less of the fit
    without that round (measured: gem 1.92 -> 0.55 degrees, box 1.35 -> 0.25), the Chamfer distance
    too, with no triangle flipped or thin, and every point still on the source."""
    import trimesh

    import morph.refine as refine

    tm = (trimesh.creation.icosphere(subdivisions=1).apply_scale((1.0, 0.75, 0.55)) if shape == "gem"
          else trimesh.creation.box((1.0, 0.7, 1.3)))
    tm.merge_vertices()
    src = _source(tm)
    reports = {}
    for crease_deg in (180.0, refine.CREASE_DEG):     # no crease that sharp: the round is not run
        monkeypatch.setattr(refine, "CREASE_DEG", crease_deg)
        res = fit(src, FitSettings(refine=True))
        reports[crease_deg] = (fit_report(src, res.lattice, res.stats), res)
    (without, plain), (rep, res) = reports[180.0], reports[refine.CREASE_DEG]
    assert "creases" not in plain.stats.refine["flip_repair"]
    rounds = res.stats.refine["flip_repair"]["creases"]
    assert rounds["moved"] > 100 and 2 * rounds["straddling_after"] <= rounds["straddling_before"], rounds
    nd, nd0 = rep["distance"]["normal_deviation_deg"]["mean"], without["distance"]["normal_deviation_deg"]["mean"]
    assert 3 * nd <= nd0, (nd, nd0)
    assert rep["distance"]["chamfer_pct"] < without["distance"]["chamfer_pct"]
    assert rep["quality"]["flipped"] == 0 and rep["quality"]["degenerate"] == 0
    assert rep["quality"]["share_min_angle_ge_2deg"] >= 0.99
    assert res.stats.refine["flip_repair"]["sphere_folds"] == 0
    # the points it moved lie on the source's edges (a barycentric of 0), exactly on the source
    assert (res.lattice.bary.min(axis=1) <= 1e-9).mean() >= 0.03
    d = ClosestPointIndex(src.vertices, src.faces).query(res.lattice.positions).distance
    assert d.max() < 1e-9 * src.diagonal


def test_the_crease_rounds_no_move_scores_from_the_kept_figures_are_those_worked_out_again(monkeypatch):
    """The crease round sums the score of leaving a corner where it is from the figures it keeps per
    lattice face (``now``) instead of scoring its triangles again: on every chunk of a gem's round, the
    same candidates, placements and scores, bit for bit, as the scorer that works them all out."""
    import trimesh

    import morph.flip_repair as flip_repair

    tm = trimesh.creation.icosphere(subdivisions=1).apply_scale((1.0, 0.75, 0.55))
    tm.merge_vertices()
    scorer, chunks = flip_repair._crease_score, []

    def both(*args, now=None, **kw):
        kept = scorer(*args, now=now, **kw)
        if now is not None:
            again = scorer(*args, now=None, **kw)
            assert np.array_equal(kept[0], again[0]) and np.array_equal(kept[2], again[2])
            assert all(np.array_equal(a, b) for a, b in zip(kept[1], again[1]))
            chunks.append(len(kept[2]))
        return kept
    monkeypatch.setattr(flip_repair, "_crease_score", both)
    res = fit(_source(tm, "gem"), FitSettings(refine=True))
    assert res.stats.refine["flip_repair"]["creases"]["moved"] > 100
    assert len(chunks) >= 4 and sum(chunks) > 1000


def _capsule_source(height: float, radius: float) -> SourceMesh:
    import trimesh

    return _source(trimesh.creation.capsule(height=height, radius=radius, count=[24, 24]))


def test_a_limb_the_conformal_map_squeezes_starts_from_the_progressive_embedding():
    """A long thin capsule (a limb: 10 times longer than it is thick): its conformal map squeezes the
    ends past what equalisation can open, so the map starts from the progressive embedding, which is
    one-to-one, and the lattice covers the whole capsule."""
    from morph.refine import uncovered_share
    from morph.sphere_embed import progressive_embedding

    mesh = _capsule_source(1.6, 0.08)
    s = progressive_embedding(mesh.vertices, mesh.faces)
    assert s is not None and not sphere_flips(s, mesh.faces).any()
    rng = np.random.default_rng(1)
    q = rng.normal(size=(2000, 3))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    _, bary = locate(s, mesh.faces, q)
    assert (bary >= -1e-9).all()
    res = fit(mesh, FitSettings(rows=32, cols=64))
    assert "progressive embedding" in res.stats.refine["method"], res.stats.refine
    assert uncovered_share(mesh, res.lattice) <= 0.01
    d = ClosestPointIndex(mesh.vertices, mesh.faces).query(res.lattice.positions).distance
    assert d.max() < 1e-9 * mesh.diagonal



def _fish_source() -> SourceMesh:
    """A star-shaped fish: an ellipsoid body (2 x 1.1 x 0.8) with a tail fin and a dorsal fin, both thin
    across (a Gaussian of width about 0.09 in the direction's z), on a 64 x 96 lat-long grid."""
    import trimesh

    from morph.lattice import lattice_faces, unit_points

    d = unit_points(64, 96)
    thin = np.exp(-120.0 * d[:, 2] ** 2)
    r = (1 / np.sqrt((d[:, 0] / 1.0) ** 2 + (d[:, 1] / 0.55) ** 2 + (d[:, 2] / 0.4) ** 2)
         + 0.9 * thin * np.clip(-d[:, 0], 0, 1) ** 12 + 0.35 * thin * np.clip(d[:, 1], 0, 1) ** 10)
    return _source(trimesh.Trimesh(d * r[:, None], lattice_faces(64, 96), process=False), "fish")


def test_fins_the_conformal_map_leaves_short_are_reached_from_the_progressive_embedding(monkeypatch):
    """The fish's fin tips: the conformal map's lattice has no flipped triangle there but stays more than
    ``FAR_SAMPLE`` (2% of the diagonal) from them, so the refinement runs again from the progressive
    embedding and keeps that lattice, which meets the star-like tier's Hausdorff limit (2%). The
    alignment and crease rounds run once, on the lattice kept: the two maps are compared before them."""
    from morph import refine as refine_module
    from morph.flip_repair import repair_flips
    from morph.refine import FAR_SAMPLE

    rounds = []

    def counted(*args, **kwargs):
        if kwargs.get("align") or kwargs.get("creases") is not None:
            rounds.append("crease" if kwargs.get("creases") is not None else "align")
        return repair_flips(*args, **kwargs)
    monkeypatch.setattr(refine_module, "repair_flips", counted)
    mesh = _fish_source()
    res = fit(mesh, FitSettings(refine=True))
    r = res.stats.refine
    assert "progressive embedding" in r["method"] and r["map"] == "progressive embedding", r["method"]
    assert rounds == ["align", "crease"], rounds
    assert r["flip_repair"]["align"]["passes"] > 0 and r["flip_repair"]["creases"]["passes"] > 0, r["flip_repair"]
    tried = r["conformal_tried"]
    assert tried["flipped"] == 0 and tried["farthest_sample"] > FAR_SAMPLE, tried
    report = fit_report(mesh, res.lattice, res.stats)
    assert report["distance"]["hausdorff_pct"] <= 2.0 and report["quality"]["flipped"] == 0, report["distance"]


def test_the_splits_of_one_level_are_independent():
    """The embedding places a level's vertex splits together (``_split_positions``), which gives each
    what it would get one at a time only because no split's faces hold another split's removed vertex
    (a round of collapses touches no vertex twice): on a capsule, round by round, each removed vertex's
    neighbours after its split and its kept vertex's are no other split's removed vertex."""
    import trimesh

    from morph.sphere_embed import _simplify

    m = trimesh.creation.capsule(height=1.6, radius=0.08, count=[24, 24])
    f = np.asarray(m.faces)
    rounds, cur, alive_face = _simplify(f, np.asarray(m.vertices))
    assert len(rounds) > 5 and max(len(r.removed) for r in rounds) > 20
    for r in reversed(rounds):      # (undo the collapses as the embedding does)
        for k in range(len(r.removed)):
            for face in r.renamed[r.renamed_by == k]:
                cur[face][cur[face] == r.kept[k]] = r.removed[k]
        alive_face[r.shared.ravel()] = True
        faces = cur[alive_face]
        for rm, keep in zip(r.removed, r.kept):
            star = np.unique(faces[(faces == rm).any(axis=1) | (faces == keep).any(axis=1)])
            assert not np.isin(np.setdiff1d(r.removed, [rm]), star).any()


def _collapses_one_by_one(f, v):
    """The embedding's simplification written out collapse by collapse, with each vertex's neighbours and
    faces kept in sets and updated after every collapse: the reference that ``_simplify``, which works
    out a round's legal edges at once, must match."""
    n = len(v)
    cur, alive_face = f.copy(), np.ones(len(f), dtype=bool)
    vfaces, nbr = [set() for _ in range(n)], [set() for _ in range(n)]
    for k, face in enumerate(f):
        for x in face:
            vfaces[x].add(k)
    for x, y in np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]).tolist():
        nbr[x].add(y)
        nbr[y].add(x)
    alive, rounds = n, []
    while alive > 4:
        e = np.unique(np.sort(np.concatenate([cur[alive_face][:, [0, 1]], cur[alive_face][:, [1, 2]],
                                              cur[alive_face][:, [2, 0]]]), axis=1), axis=0)
        length = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
        order = np.lexsort((e[:, 1], e[:, 0], np.round(length / length.max() * 1e6)))
        touched, done = [False] * n, []
        for x, y in e[order].tolist():
            if alive <= 4:
                break
            if touched[x] or touched[y]:
                continue
            rm, keep = (x, y) if len(nbr[x]) <= len(nbr[y]) else (y, x)
            after = len(nbr[keep]) + len(nbr[rm]) - 4
            if len(nbr[rm] & nbr[keep]) != 2 or len(nbr[rm]) < 3 or after < 3 or (alive == 5 and after != 3):
                continue
            shared = vfaces[rm] & vfaces[keep]
            if len(shared) != 2:
                continue
            renamed = sorted(vfaces[rm] - shared)
            for k in renamed:
                cur[k][cur[k] == rm] = keep
                vfaces[keep].add(k)
            for k in shared:
                alive_face[k] = False
                for c in cur[k]:
                    vfaces[c].discard(k)
            vfaces[rm] = set()
            for z in nbr[rm]:
                nbr[z].discard(rm)
                if z != keep:
                    nbr[z].add(keep)
                    nbr[keep].add(z)
            nbr[rm] = set()
            touched[rm] = touched[keep] = True
            for z in nbr[keep]:
                touched[z] = True
            done.append((rm, keep, renamed, sorted(shared)))
            alive -= 1
        rounds.append(done)
    return rounds, cur, alive_face


@pytest.mark.parametrize("shape", ["capsule", "icosphere", "bumpy sphere"])
def test_the_simplification_collapses_what_one_collapse_at_a_time_would(shape):
    """``_simplify`` decides a round's legal collapses for all edges at once; it collapses the same edges
    in the same rounds, renames and removes the same faces and leaves the same faces as the collapses
    made one at a time (a capsule, whose many equal edges test the order of ties; an icosphere, whose
    coarse levels hold edges that only the link condition makes illegal; a bumpy sphere)."""
    import trimesh

    from morph.sphere_embed import _simplify

    if shape == "capsule":
        m = trimesh.creation.capsule(height=1.6, radius=0.08, count=[16, 16])
    elif shape == "icosphere":
        m = trimesh.creation.icosphere(subdivisions=2)
    else:
        m = trimesh.creation.icosphere(subdivisions=3)
        m.vertices *= 1.0 + 0.1 * np.sin(5 * m.vertices[:, [0]]) * np.cos(3 * m.vertices[:, [1]])
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    rounds, cur, alive_face = _simplify(f, v)
    want, want_cur, want_alive = _collapses_one_by_one(f, v)
    assert len(rounds) == len(want) > 5
    for r, ref in zip(rounds, want):
        got = [(int(r.removed[k]), int(r.kept[k]), r.renamed[r.renamed_by == k].tolist(), r.shared[k].tolist())
               for k in range(len(r.removed))]
        assert got == ref
    assert np.array_equal(cur, want_cur) and np.array_equal(alive_face, want_alive) and alive_face.sum() == 4


def test_the_progressive_embedding_of_a_rotated_copy_is_the_same_map():
    """The embedding depends on the mesh alone: a rotated, scaled copy of a capsule (whose many equal
    edges differ in their last bits once rotated) collapses the same edges in the same order and gets
    the same map (before the simplification ordered equal lengths by vertex, the two maps differed by
    1.4 on the unit sphere, and Triceratops' refined lattices by up to 29% of the diagonal)."""
    import trimesh

    from morph.lattice import rotation_from_euler_deg
    from morph.sphere_embed import progressive_embedding

    m = trimesh.creation.capsule(height=1.6, radius=0.08, count=[12, 12])
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    rot = rotation_from_euler_deg([20.0, -35.0, 50.0])
    a, b = progressive_embedding(v, f), progressive_embedding(2.5 * v @ rot.T, f)
    assert np.abs(a - b).max() < 1e-9


def test_a_figure_with_arms_and_legs_gets_the_map_not_the_envelope(assets):
    """The quaternius Male_Casual (a low-poly figure: arms, legs, 767 vertices after welding): its
    conformal map collapses and the progressive embedding squeezed its limbs when each level was
    balanced by the density flow, so it went to the envelope (Hausdorff 11% of the diagonal, normals 35
    degrees, 5251 flipped triangles). With the stretch relaxation after each level the map covers it:
    the hard tier's distance thresholds hold. Relaxed 12 sweeps a level (a coarse mesh's levels are its
    map), its normals are 11.1 degrees and 11 triangles are flipped (10.8-14.1 and 11-28 over five
    small turns of the lattice frame; with 3 sweeps 11.7-14.8 and 18-59), where lattice triangles
    bridge the crotch and the neck: the bounds leave room for a machine's rounding turning it as much."""
    mesh = load_mesh(assets / "quaternius/Male_Casual/Male_Casual.obj")
    res = fit(mesh, FitSettings(refine=True))
    assert "progressive embedding" in res.stats.refine["method"], res.stats.refine.get("why_not_spherical")
    report = fit_report(mesh, res.lattice, res.stats)
    d = report["distance"]
    assert d["chamfer_pct"] <= 0.3 and d["hausdorff_pct"] <= 5.0 and d["fscore_0.5pct"]["f"] >= 0.90, d
    assert d["uncovered_area_share"] <= 0.03 and d["normal_deviation_deg"]["mean"] <= 14.5, d
    assert report["quality"]["flipped"] <= 30, report["quality"]


def test_a_coarse_mesh_s_levels_are_relaxed_further(assets, monkeypatch):
    """A mesh of at most ``FINE_LEVEL`` vertices is the map the lattice is placed through at its last
    levels, so each level is relaxed ``COARSE_MESH_SWEEPS`` sweeps, not ``LEVEL_SWEEPS``: Male_Casual's
    map has 15% less stretch energy (254 -> 215 measured) and stays one-to-one."""
    from morph import sphere_embed
    from morph.sphere_stretch import StretchEnergy

    mesh = load_mesh(assets / "quaternius/Male_Casual/Male_Casual.obj")
    sm, _ = sphere_mesh(*mesh.welded)
    v, f = sm.vertices, sm.faces
    assert len(v) <= sphere_embed.FINE_LEVEL
    relaxed = sphere_embed.progressive_embedding(v, f)
    monkeypatch.setattr(sphere_embed, "COARSE_MESH_SWEEPS", sphere_embed.LEVEL_SWEEPS)
    fewer = sphere_embed.progressive_embedding(v, f)
    energy = StretchEnergy(v, f)
    assert not sphere_flips(relaxed, f).any()
    assert energy.faces(relaxed).sum() < 0.9 * energy.faces(fewer).sum()


def test_lattice_relaxation_evens_out_a_crowded_lattice():
    """On a sphere (the map is the identity), a lattice whose rings are crowded toward one pole goes
    back to the even lattice (the wanted one there): after 300 steps the 5-95% spread of the log area
    excess is under a tenth of what it was and the rings' mean polar angles are within 15% of their
    starting error; the grid never folds, every point stays on the surface and no triangle gets an
    angle under 2 degrees."""
    from morph.lattice import lattice_faces, unit_points
    from morph.lattice_relax import relax_density
    from morph.report import triangle_angles

    rows, cols = 16, 32
    faces = lattice_faces(rows, cols)
    even = np.pi * (np.arange(rows) + 1) / (rows + 1)
    crowded = np.pi * (even / np.pi) ** 1.6
    q0 = unit_points(rows, cols, crowded)

    def place(q):
        return q.copy(), np.zeros(len(q), dtype=np.int64), np.tile([1.0, 0.0, 0.0], (len(q), 1))

    movable = np.ones(len(q0), dtype=bool)
    q, placed, stats = relax_density(q0, place(q0), faces, place, lambda pl: np.ones(len(pl[0])), movable,
                                     unit_points(rows, cols), iterations=300)
    start, end = stats["log_excess_spread"]
    assert end <= 0.1 * start, stats
    ring_theta = np.arccos(np.clip(q[:-2, 1], -1, 1)).reshape(rows, cols).mean(axis=1)
    assert np.abs(ring_theta - even).mean() <= 0.15 * np.abs(crowded - even).mean()
    assert not sphere_flips(q, faces).any()
    assert np.allclose(np.linalg.norm(placed[0], axis=1), 1.0)
    assert triangle_angles(placed[0], faces).min() >= 2.0


def test_a_map_that_leaves_feet_uncovered_is_relaxed_even_where_the_envelope_covers_no_more(assets):
    """The penguin with its lattice frame turned by half a degree: the map leaves over 3% of the area
    uncovered (its feet and flippers) and the envelope about as much. The lattice relaxation runs and is
    kept (without it, 5.7% uncovered, Hausdorff 3.8%, F-score 0.967), and the fit meets the star-like
    tier's Chamfer and F-score and 3% Hausdorff."""
    mesh = load_mesh(assets / "odedstein_meshes/penguin/penguin.obj")
    res = fit(mesh, FitSettings(refine=True, rotation=(0.5, 0.0, 0.0)))
    relax = res.stats.refine["relax"]
    assert relax is not None and relax["kept"], res.stats.refine
    before, after = relax["uncovered_check"]
    assert before > 0.03 and after <= 0.5 * before, relax
    d = fit_report(mesh, res.lattice, res.stats)["distance"]
    assert d["chamfer_pct"] <= 0.1 and d["fscore_0.5pct"]["f"] >= 0.97 and d["hausdorff_pct"] <= 3.0, d


def test_a_collapsed_conformal_map_is_caught():
    """Two balls joined by a thin bar (a waist): the conformal flow pinches the bar and the map collapses
    onto two points of the sphere. The refinement must see it (its triangles cover almost none of the
    sphere) instead of equalising the collapsed map, and still reach the whole dumbbell."""
    import trimesh

    from morph.refine import uncovered_share

    m = trimesh.creation.capsule(height=4.0, radius=1.0, count=[48, 48])
    z = np.asarray(m.vertices)[:, 2]
    bar = np.clip((1.0 - np.abs(z)) / 0.3, 0, 1)          # radius 1 at the ends, 0.15 along the bar
    m.vertices[:, :2] *= (1 - 0.85 * bar)[:, None]
    mesh = _source(m)
    res = fit(mesh, FitSettings(rows=32, cols=64))
    r = res.stats.refine
    assert "collapses" in str(r.get("why_not_spherical", r.get("method"))), r
    assert uncovered_share(mesh, res.lattice) <= 0.03


def test_pulled_rings_keep_the_pole_bands_in_shape():
    """Rings pulled toward stage-1 hits that crowd the first ring onto its pole: the first (and last)
    ring stays at least half as far from its pole as the next one, as on the even grid, so the band of
    triangles next to each pole keeps its unfitted shape; with no pull the rings are the even ones."""
    from morph.refine import ring_latitudes

    rows, cols = 8, 4
    even = np.pi * (np.arange(rows) + 1) / (rows + 1)
    theta = np.repeat(even, cols)
    theta[:cols], theta[-cols:] = 0.01, np.pi - 0.01            # hits of the end rings next to the poles
    hits = np.stack([np.sin(theta), np.cos(theta), np.zeros_like(theta)], axis=1)
    index = np.arange(rows * cols)
    assert np.allclose(ring_latitudes(hits, index, rows, cols, 0.0), even)
    out = ring_latitudes(hits, index, rows, cols, 1.0)
    assert out[0] >= 0.5 * out[1] - 1e-12 and np.pi - out[-1] >= 0.5 * (np.pi - out[-2]) - 1e-12
    assert np.all(np.diff(out) > 0)


def test_rings_spaced_evenly_on_the_surface():
    """On a sphere stretched three times along its pole axis the even rings' bands along the columns
    differ by up to 2.9 times in length (mean over the columns, the poles' bands too); the rings of
    ``surface_even_latitudes`` by 1.04 at most, and the same rings come from the placement turned, moved
    and scaled. On the unit sphere the even rings stay where they are."""
    from scipy.spatial.transform import Rotation

    from morph.lattice import unit_points
    from morph.refine import surface_even_latitudes

    rows, cols = 16, 32
    even = np.pi * (np.arange(rows) + 1) / (rows + 1)
    stretch = np.array([1.0, 3.0, 1.0])       # (the lattice's pole axis is y)

    def bands(p):
        rings = p[: rows * cols].reshape(rows, cols, 3)
        return np.concatenate([[np.linalg.norm(rings[0] - p[rows * cols], axis=1).mean()],
                               np.linalg.norm(rings[1:] - rings[:-1], axis=2).mean(axis=1),
                               [np.linalg.norm(rings[-1] - p[rows * cols + 1], axis=1).mean()]])

    placed = unit_points(rows, cols, even) * stretch
    assert bands(placed).max() / bands(placed).min() > 2.5
    theta = surface_even_latitudes(placed, even, rows, cols)
    assert np.all(np.diff(theta) > 0)
    spaced = bands(unit_points(rows, cols, theta) * stretch)
    assert spaced.max() / spaced.min() < 1.05, spaced
    turn = Rotation.from_euler("xyz", [20, 40, 70], degrees=True).as_matrix()
    assert np.allclose(surface_even_latitudes(7.5 * placed @ turn.T + 3.0, even, rows, cols), theta, atol=1e-12)
    assert np.allclose(surface_even_latitudes(unit_points(rows, cols, even), even, rows, cols), even, atol=1e-12)


def test_rings_on_the_surface_fit_one_model_closer(assets):
    """``[fit] rings = "surface"``: the Vase's refined rings are spaced evenly along its surface (they
    cover it as well as the slices' rings), and its lattice is closer than with the default rings near
    the paper's slices (Hausdorff 1.95 -> 1.08% of the diagonal, normals 2.7 -> 1.5 degrees measured),
    with none flipped either way."""
    mesh = load_mesh(assets / "quaternius/Vase/Vase.obj")
    reports = {}
    for rings in ("slices", "surface"):
        res = fit(mesh, FitSettings(refine=True, rings=rings))
        reports[rings] = (res.stats.refine, fit_report(mesh, res.lattice, res.stats))
    (st_slices, slices), (st_surface, surface) = reports["slices"], reports["surface"]
    assert st_surface["layout"] == "even on the surface" and st_slices["layout_pull"] is not None
    assert surface["distance"]["hausdorff_pct"] < 0.8 * slices["distance"]["hausdorff_pct"], (surface["distance"], slices["distance"])
    assert (surface["distance"]["normal_deviation_deg"]["mean"]
            < 0.8 * slices["distance"]["normal_deviation_deg"]["mean"])
    assert surface["quality"]["flipped"] == 0 and slices["quality"]["flipped"] == 0


def _plugged_ball():
    """A unit ball with a hole at its top (z > 0.9) and a separate dome, the cap of a smaller ball, that
    passes through the hole's rim and stands 0.1 out of it (an eye in its socket), its lower rim hidden
    inside the ball."""
    import trimesh

    big = trimesh.creation.icosphere(subdivisions=4)
    head = trimesh.Trimesh(big.vertices, big.faces[big.triangles_center[:, 2] < 0.9])
    eye = trimesh.creation.icosphere(subdivisions=4, radius=0.575)
    eye.apply_translation([0, 0, 0.525])
    eye = trimesh.Trimesh(eye.vertices, eye.faces[eye.triangles_center[:, 2] > 0.85])
    for m in (head, eye):
        m.remove_unreferenced_vertices()
    return head, eye


def test_a_body_that_plugs_a_hole_is_covered_where_it_shows(monkeypatch):
    """The spherical map keeps the ball and closes its hole; the lattice points on that fan move onto the
    dome (morph.hole_plugs): 90% of the dome's visible part within 0.5% of the diagonal of the lattice,
    against under a fifth (next to the rim) on the flat fan, without flipping a triangle; the points there
    take the dome's faces as their attributes' source. The same dome set beside the ball plugs nothing."""
    import trimesh

    import morph.hole_plugs as hole_plugs

    head, eye = _plugged_ball()
    both = trimesh.util.concatenate([head, eye])
    mesh = _source(both)
    pts, _ = sample_surface(np.asarray(eye.vertices), np.asarray(eye.faces), 4000, seed=0)
    shows = pts[np.linalg.norm(pts, axis=1) > 1.0]
    sm, _ = sphere_mesh(*mesh.welded)
    from morph.raycast import MitsubaRayCaster

    plugs = hole_plugs.HolePlugs(sm, mesh.vertices, mesh.faces, lambda: MitsubaRayCaster(mesh.vertices, mesh.faces))
    assert plugs.count == 1 and np.allclose(plugs.axis[plugs.radius > 0], [0, 0, 1], atol=0.05)
    # the same dome beside the ball plugs nothing (a prop next to an open neck)
    away = eye.copy()
    away.apply_translation([2.5, 0, 0])
    apart = _source(trimesh.util.concatenate([head, away]))
    sm2, _ = sphere_mesh(*apart.welded)
    assert not hole_plugs.HolePlugs(sm2, apart.vertices, apart.faces,
                                    lambda: MitsubaRayCaster(apart.vertices, apart.faces)).any
    settings = FitSettings(rows=32, cols=64, up="z", refine_method="spherical")
    covered = {}
    for gap in (hole_plugs.PLUG_SHARE, 2.0):      # 2: no hole counts as plugged, the fan stays flat
        monkeypatch.setattr(hole_plugs, "PLUG_SHARE", gap)
        lat = fit(mesh, settings).lattice
        d = ClosestPointIndex(lat.positions, lat.faces).query(shows).distance
        covered[gap] = float((d <= 0.005 * mesh.diagonal).mean())
        if gap < 1:
            on_eye = lat.face >= len(both.faces) - len(eye.faces)
            assert on_eye.sum() >= 20
            placed = (lat.positions, lat.face, lat.bary)
            assert not flipped_faces(placed, lat.faces, ClosestPointIndex(mesh.vertices, mesh.faces), mesh).any()
    assert covered[0.5] >= 0.9 and covered[2.0] <= 0.2, covered


def test_no_envelope_where_the_map_covers_its_body_and_the_bodies_it_leaves_out_plug_its_holes(monkeypatch):
    """Where the map leaves more than MAX_UNCOVERED uncovered only because of bodies it leaves out, and
    each of those plugs one of its holes (eyes in their sockets), the envelope refinement is not run:
    the part of them no lattice on the outer envelope reaches is inside the kept body. A body beside the
    model, which plugs nothing, still gets the envelope tried."""
    import trimesh

    import morph.refine as refine_module
    from morph.hole_plugs import HolePlugs
    from morph.raycast import MitsubaRayCaster

    head, eye = _plugged_ball()
    prop = trimesh.creation.icosphere(subdivisions=2, radius=0.12)      # (a small ball beside the head)
    prop.apply_translation([2.5, 0, 0])
    plugged = _source(trimesh.util.concatenate([head, eye]))
    plus_prop = _source(trimesh.util.concatenate([head, eye, prop]))
    for mesh, every in ((plugged, True), (plus_prop, False)):
        sm, _ = sphere_mesh(*mesh.welded)
        plugs = HolePlugs(sm, mesh.vertices, mesh.faces, lambda: MitsubaRayCaster(mesh.vertices, mesh.faces))
        assert plugs.count == 1 and plugs.every_body_plugs(mesh.welded[1]) is every

    # (the shares as the rule reads them: the kept body covered, the whole source not)
    real = refine_module.uncovered_share
    monkeypatch.setattr(refine_module, "uncovered_share",
                        lambda m, lat, samples=2048, faces=None: 0.01 if faces is not None else max(0.2, real(m, lat)))

    class Envelope:
        started = False

        def start(self):
            self.started = True

        def __call__(self):
            return 1.0

    settings = FitSettings(rows=32, cols=64, up="z")
    for mesh, skipped in ((plugged, True), (plus_prop, False)):
        lattice = fit(mesh, FitSettings(rows=32, cols=64, up="z", refine=False)).lattice
        sm, _ = sphere_mesh(*mesh.welded)
        envelope = Envelope()
        _, stats = refine_module.refine_spherical(mesh, lattice, settings, sm, envelope_share=envelope)
        assert envelope.started is not skipped
        assert (stats["envelope_skipped"] is not None) is skipped
        if skipped:
            assert stats["envelope_skipped"] == {"kept_body_uncovered_check": 0.01, "plugged_holes": 1}


def test_splitting_a_source_changes_no_point_of_its_surface():
    """Splitting a source 1-to-4 changes no point of its surface: points placed on the split model by
    their faces and barycentrics are where the same points are on the original, both ways."""
    import trimesh

    from morph.source_split import split_levels, split_source, to_child, to_parent

    src = _source(trimesh.creation.icosphere(subdivisions=1).apply_scale((1.0, 0.75, 0.55)))
    split = split_source(src, 2)
    assert len(split.mesh.faces) == 16 * len(src.faces) and split_levels(len(src.faces), 8192) == 3
    rng = np.random.default_rng(0)
    face = rng.integers(0, len(src.faces), 500)
    bary = rng.dirichlet(np.ones(3), 500)
    on = lambda m, f, b: np.einsum("kj,kjd->kd", b, m.vertices[m.faces[f]])   # noqa: E731
    cf, cb = to_child(split, face, bary)
    assert (cb >= -1e-12).all() and np.allclose(cb.sum(axis=1), 1)
    assert np.allclose(on(split.mesh, cf, cb), on(src, face, bary), atol=1e-12)
    pf, pb = to_parent(split, cf, cb)
    assert (pf == face).all() and np.allclose(pb, bary, atol=1e-12)
    # the split's faces keep the winding: their normals are their parents'
    assert np.allclose(split.mesh.face_normals(), src.face_normals()[split.parent], atol=1e-9)


def test_a_control_mesh_gets_the_spherical_map_through_its_split(assets):
    """The odedstein penguin's control mesh (398 faces for 8192 lattice points): on the source itself the
    map's equalisation stalls and leaves 44% of the area uncovered (it went to the envelope: 521 flipped
    triangles, Chamfer 0.13%); on the source split twice it covers the model, and the lattice's faces
    and attributes are the source's own."""
    mesh = load_mesh(assets / "odedstein_meshes/penguin/penguin_control_mesh.obj")
    res = fit(mesh, FitSettings(refine=True))
    r = res.stats.refine
    assert "why_not_spherical" not in r, r.get("why_not_spherical")
    assert r["split"]["levels"] == 2 and r["split"]["uncovered_unsplit"] > 0.3, r["split"]
    assert any("split 1-to-4" in x for x in r["repairs"])
    rep = fit_report(mesh, res.lattice, res.stats)
    d = rep["distance"]
    assert d["uncovered_area_share"] <= 0.03 and d["chamfer_pct"] <= 0.1 and d["fscore_0.5pct"]["f"] >= 0.95, d
    lat = res.lattice
    assert lat.face.max() < len(mesh.faces)
    on = np.einsum("kj,kjd->kd", lat.bary, mesh.vertices[mesh.faces[lat.face]])
    assert np.abs(on - lat.positions).max() < 1e-9 * mesh.diagonal


def test_where_the_envelope_covers_more_the_repair_that_ran_beside_it_is_not_used(monkeypatch):
    """Where the map leaves more than MAX_UNCOVERED uncovered, the envelope refinement is started on a
    second thread before the flip repair runs; where it then covers more, the map's lattice is the one
    placed before the repair (no repair stats), and where it does not, the repaired one."""
    import trimesh

    import morph.refine as refine_module

    mesh = _source(trimesh.creation.icosphere(subdivisions=2))
    settings = FitSettings(rows=16, cols=32)
    lattice = fit(mesh, FitSettings(rows=16, cols=32, refine=False)).lattice
    sm, _ = sphere_mesh(*mesh.welded)
    monkeypatch.setattr(refine_module, "MAX_UNCOVERED", -1.0)    # every map "leaves too much"

    class Envelope:
        def __init__(self, share):
            self.share, self.started = share, False

        def start(self):
            self.started = True

        def __call__(self):
            assert self.started      # (started before the repair, so that the two run together)
            return self.share

    before = []      # the placement the repair starts from

    def marked(q, placed, *args):     # a repair whose result shows wherever it is used
        before.append(placed[0].copy())
        (pos, face, bary), mend, qr = repair(q, placed, *args)
        return (pos + 1.0, face, bary), mend, qr
    repair = refine_module._repair
    wins, loses = Envelope(-2.0), Envelope(2.0)
    with monkeypatch.context() as m:
        m.setattr(refine_module, "_repair", marked)
        out_m, _ = refine_module.refine_spherical(mesh, lattice, settings, sm, envelope_share=wins)
    assert np.array_equal(out_m.positions, before[0])        # the map's lattice as placed, not the repair's
    out_w, stats_w = refine_module.refine_spherical(mesh, lattice, settings, sm, envelope_share=wins)
    out_l, stats_l = refine_module.refine_spherical(mesh, lattice, settings, sm, envelope_share=loses)
    assert wins.started and loses.started
    assert stats_w["flip_repair"] is None
    assert stats_l["flip_repair"] is not None and stats_l["flip_repair"]["creases"]["moved"] > 0
    assert not np.array_equal(out_w.positions, out_l.positions)   # the repair moved points, and was dropped
