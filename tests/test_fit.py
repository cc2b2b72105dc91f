"""The paper's fit: hand-computed cases, its figures 5 and 6, and the acceptance meshes."""

import numpy as np
import pytest
import trimesh
from scipy.ndimage import map_coordinates

from morph.color import SRGB8_TO_LINEAR
from morph.fit import fit
from morph.lattice import STATUS_ARC, STATUS_HIT, STATUS_INTERPOLATED, STATUS_MISS, STATUS_PINNED
from morph.mesh_io import SourceMesh, load_mesh
from morph.report import fit_report
from morph.settings import FitSettings, Pin


def mesh_from_trimesh(tm: trimesh.Trimesh, name="synthetic") -> SourceMesh:
    from morph.mesh_io import Material
    v = np.asarray(tm.vertices, dtype=np.float64)
    f = np.asarray(tm.faces, dtype=np.int64)
    return SourceMesh(path=name, vertices=v, faces=f, normals=np.asarray(tm.vertex_normals), uv=None,
                      vertex_colors=None, face_colors=None, face_material=np.zeros(len(f), dtype=np.int64),
                      materials=(Material("m", np.array([0.5, 0.25, 0.125])),), face_geometry=np.zeros(len(f), dtype=np.int64),
                      geometry_names=("synthetic",))


def test_sphere_fitted_to_a_sphere_lands_on_it():
    sphere = mesh_from_trimesh(trimesh.creation.icosphere(subdivisions=5, radius=2.0))
    res = fit(sphere, FitSettings(rows=16, cols=32, refine=False))
    lat = res.lattice
    assert res.stats.hit_rate_initial == 1.0
    r = np.linalg.norm(lat.positions, axis=1)
    # every point on the polyhedral sphere: between its inradius and radius 2
    assert (r <= 2.0 + 1e-9).all() and (r > 2.0 * 0.999).all()
    # a hit on a sphere toward its centre keeps the direction of the lattice point
    assert (lat.color_case == 4).all() and np.allclose(lat.colors, [0.5, 0.25, 0.125])


def two_pillars() -> SourceMesh:
    """A 'U' seen from the front: two pillars on a base. A row slice through the pillars has its
    reference point (the mean of its lattice points) in the gap, outside the model: paper Fig. 5/7."""
    left = trimesh.creation.box([1.0, 3.0, 1.0], trimesh.transformations.translation_matrix([-1.5, 0.5, 0]))
    right = trimesh.creation.box([1.0, 3.0, 1.0], trimesh.transformations.translation_matrix([1.5, 0.5, 0]))
    base = trimesh.creation.box([4.0, 1.0, 1.0], trimesh.transformations.translation_matrix([0, -1.5, 0]))
    return mesh_from_trimesh(trimesh.util.concatenate([left, right, base]), "two_pillars")


def test_fig5_automatic_arc_division_gives_every_point_a_destination():
    mesh = two_pillars()
    res = fit(mesh, FitSettings(rows=24, cols=48, refine=False))
    st = res.lattice.grid("status")
    # the paper's single reference point leaves points of the pillar slices without a destination ...
    assert res.stats.hit_rate_initial < res.stats.hit_rate_after_arcs
    # slices whose plane cuts the two pillars (y from -1 to 2, above the base)
    from morph.lattice import ellipsoid_points
    height = ellipsoid_points(res.lattice.ellipsoid, 24, 48)[: 24 * 48].reshape(24, 48, 3)[:, 0, 1]
    pillar_rows = [r for r in res.stats.arc_rows if -0.95 < height[r] < 1.95]
    assert pillar_rows, "no pillar slice needed arc division"
    for r in pillar_rows:
        # ... and after arc division every lattice point of those slices has one (from a ray, not interpolated)
        assert np.isin(st[r], [STATUS_HIT, STATUS_ARC]).all(), f"row {r}: {st[r]}"
        assert (st[r] == STATUS_ARC).any()
    # arc destinations are on the surface of a pillar, not in the gap
    pos = res.lattice.grid()
    for r in pillar_rows:
        assert (np.abs(pos[r][:, 0]) >= 1.0 - 1e-9).all()


def test_fig5_without_arc_division_points_stay_without_destination():
    res = fit(two_pillars(), FitSettings(rows=24, cols=48, refine=False, auto_arcs=False))
    assert (res.lattice.status == STATUS_INTERPOLATED).sum() > 0
    assert (res.lattice.status != STATUS_MISS).all()  # repaired by interpolation, and flagged


def test_fig6_pin_makes_the_lattice_pass_through_a_feature_point():
    box = mesh_from_trimesh(trimesh.creation.box([2.0, 2.0, 2.0]), "box")
    corner = np.array([1.0, 1.0, 1.0])       # a feature point the lattice would otherwise round off
    plain = fit(box, FitSettings(rows=16, cols=32, refine=False)).lattice
    gap = np.linalg.norm(plain.positions[:-2] - corner, axis=1)
    assert gap.min() > 0.02
    i = int(np.argmin(gap))
    r, c = divmod(i, 32)
    pinned = fit(box, FitSettings(rows=16, cols=32, refine=False,
                                  pin=(Pin(index=[r, c], point=(1.0, 1.0, 1.0), radius=3),))).lattice
    assert np.allclose(pinned.positions[i], corner)
    assert pinned.status[i] == STATUS_PINNED
    # neighbours blend: the move decays with the distance on the lattice, and stops beyond the radius
    moved = np.linalg.norm(pinned.positions - plain.positions, axis=1)
    along = [moved[r * 32 + (c + k) % 32] for k in range(6)]
    assert along[0] > along[1] > along[2] > along[3] > 0 and along[4] < 1e-12 and along[5] < 1e-12


def independent_texture_lookup(image_u8: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear, repeat-wrapped lookup of a linearised sRGB image (v up), written independently of
    morph.texture with scipy.ndimage."""
    lin = SRGB8_TO_LINEAR[image_u8].astype(np.float64)
    h, w = lin.shape[:2]
    rows = (1.0 - uv[:, 1]) * h - 0.5
    cols = uv[:, 0] * w - 0.5
    return np.stack([map_coordinates(lin[..., ch], [rows, cols], order=1, mode="grid-wrap") for ch in range(3)], 1)


ACCEPTANCE = [("khronos_duck/Duck.glb", None), ("threejs_leeperrysmith/LeePerrySmith.glb", "threejs_leeperrysmith/Map-COL.jpg"),
              ("keenan_crane/spot/spot_triangulated.obj", "keenan_crane/spot/spot_texture.png")]


@pytest.mark.parametrize("path,texture", ACCEPTANCE, ids=["duck", "leeperrysmith", "spot"])
def test_acceptance_meshes(assets, path, texture):
    mesh = load_mesh(assets / path, texture=None if texture is None else assets / texture)
    res = fit(mesh, FitSettings(rows=64, cols=128))
    lat = res.lattice
    rep = fit_report(mesh, lat, res.stats)
    assert rep["hit_rate"]["after_repair"] == 1.0
    assert (lat.status != STATUS_MISS).all()
    assert rep["distance"]["chamfer_pct"] <= 0.2, rep["distance"]
    assert rep["quality"]["degenerate"] == 0
    # every colour is the texture at the point's UV; the UV is the face's UVs at the stored barycentrics
    uv = np.einsum("kj,kjd->kd", lat.bary, mesh.uv[mesh.faces[lat.face]])
    assert np.allclose(uv, lat.uv, atol=1e-9)
    image = mesh.materials[0].texture.image
    factor = mesh.materials[0].color
    assert (lat.color_case == 1).all()
    assert np.allclose(lat.colors, independent_texture_lookup(image, lat.uv) * factor, atol=1e-6)
    # positions lie on the source at the stored face and barycentrics (a few corners of would-be
    # collapsed triangles are kept just off it)
    on = np.linalg.norm(np.einsum("kj,kjd->kd", lat.bary, mesh.vertices[mesh.faces[lat.face]]) - lat.positions, axis=1)
    assert (on < 1e-9 * mesh.diagonal).mean() > 0.999 and on.max() < 5e-3 * mesh.diagonal


@pytest.mark.parametrize("rel", ["keenan_crane/spot/spot_triangulated.obj", "quaternius/Triceratops/Triceratops.obj"])
def test_rotated_and_scaled_source_gives_the_rotated_lattice(assets, rel):
    """Fitting a rotated, scaled copy with the lattice frame rotated the same way gives the rotated,
    scaled lattice, within 0.1% of the diagonal at every point after refinement (the refinement issue's
    criterion) and to rounding for the paper's stage: the fit runs in the lattice's frame on a grid
    (morph.fit_frame). Triceratops, through the progressive embedding, had 476 of its 8194 points
    more than 0.1% apart (at most 2.9%) before; its paper stage, 2 (grazing rays)."""
    from morph.lattice import rotation_from_euler_deg
    mesh = load_mesh(assets / rel)
    rot = rotation_from_euler_deg([20.0, -35.0, 50.0])
    scale = 2.5
    moved = SourceMesh(**{**mesh.__dict__, "vertices": scale * mesh.vertices @ rot.T, "normals": mesh.normals @ rot.T})
    for refine in (False, True):
        a = fit(mesh, FitSettings(refine=refine)).lattice
        b = fit(moved, FitSettings(refine=refine, rotation=tuple(_euler_xyz(rot)))).lattice
        err = np.linalg.norm(scale * a.positions @ rot.T - b.positions, axis=1) / moved.diagonal
        if refine:
            assert err.max() <= 1e-3, err.max()
        else:
            assert err.max() <= 1e-5
            assert (a.status == b.status).all()


def _euler_xyz(r):
    """XYZ Euler angles (degrees) of rotation ``r = Rz Ry Rx``."""
    ay = np.arcsin(-r[2, 0])
    ax = np.arctan2(r[2, 1], r[2, 2])
    az = np.arctan2(r[1, 0], r[0, 0])
    return np.degrees([ax, ay, az])


def test_normals_at_edges_and_corners_are_pseudo_normals():
    """On a box: inside a face its normal; on an edge (one barycentric 0) the mean of its two faces';
    at a corner (two barycentrics 0) the angle-weighted mean of the faces around it, (1, 1, 1)/sqrt 3
    at the corner of three right angles, whichever face names the point."""
    box = mesh_from_trimesh(trimesh.creation.box([2.0, 2.0, 2.0]), "box")
    fn = box.face_normals()
    f = 0
    inside = box.normals_at([f], [[0.2, 0.3, 0.5]])
    assert np.allclose(inside, fn[f])
    # every face's three edges and three corners
    for f in range(len(box.faces)):
        for k in range(3):
            b = np.full(3, 0.5)
            b[k] = 0.0
            edge = box.normals_at([f], [b])[0]
            mid = 0.5 * (box.vertices[box.faces[f, (k + 1) % 3]] + box.vertices[box.faces[f, (k + 2) % 3]])
            # the edge's two faces: the box's faces whose plane holds the edge's middle
            planes = [g for g in range(len(box.faces)) if abs(np.dot(mid - box.vertices[box.faces[g, 0]], fn[g])) < 1e-12
                      and np.dot(fn[g], fn[f]) > -0.5]
            axes = {tuple(np.round(fn[g])) for g in planes}
            expected = np.sum([np.array(a) for a in axes], axis=0)
            expected = expected / np.linalg.norm(expected)
            assert np.allclose(edge, expected if len(axes) == 2 else fn[f]), (f, k, axes)
            c = np.zeros(3)
            c[k] = 1.0
            corner = box.normals_at([f], [c])[0]
            assert np.allclose(corner, np.sign(box.vertices[box.faces[f, k]]) / np.sqrt(3)), (f, k)


def test_report_flipped_count_at_a_crease_does_not_depend_on_the_face_named():
    """A lattice triangle over a box's edge, its normal turned 100 degrees from one face and 10 from the
    other: its centre's closest point is on the edge, equally on both faces, and the face normal alone
    would count it flipped or not as the query names one face or the other. The report takes the
    edge's pseudo-normal, the same from both faces: not flipped; turned inward, flipped."""
    from morph.closest import point_triangle
    from morph.report import face_quality
    box = mesh_from_trimesh(trimesh.creation.box([2.0, 2.0, 2.0]), "box")
    # the edge x = 1, z = 1 (faces +x and +z); a triangle just outside its middle
    n = np.array([np.sin(np.radians(100)), 0.0, np.cos(np.radians(100))])
    u = np.array([0.0, 1.0, 0.0])
    w = np.cross(n, u)
    centre = np.array([1.0, 0.0, 1.0]) + 1e-3 * np.array([1.0, 0.0, 1.0]) / np.sqrt(2)
    tri = np.array([0.1 * w - 0.1 * u, 0.1 * w + 0.1 * u, -0.2 * w])
    tri += centre - tri.mean(axis=0)
    faces = np.array([[0, 1, 2]])
    if np.dot(np.cross(tri[1] - tri[0], tri[2] - tri[0]), n) < 0:
        faces = faces[:, ::-1].copy()
    # every face of the box as close to the centre as the closest: on the +x and on the +z side
    t = box.vertices[box.faces]
    m = len(t)
    point, bary = point_triangle(np.repeat(centre[None], m, axis=0), t[:, 0], t[:, 1], t[:, 2])
    d = np.linalg.norm(point - centre, axis=1)
    tied = np.flatnonzero(np.isclose(d, d.min(), rtol=1e-12, atol=0))
    fn = box.face_normals()
    assert {tuple(np.round(fn[g]) + 0.0) for g in tied} == {(1.0, 0.0, 0.0), (0.0, 0.0, 1.0)}
    assert np.isclose(d.min(), 1e-3) and (bary[tied] == 0).any(axis=1).all()
    # the face normal alone: with one face, against the other ...
    assert np.dot(n, [0, 0, 1]) < 0 < np.dot(n, [1, 0, 0])
    # ... the pseudo-normal: the same from each tied face, and with the triangle
    pseudo = box.normals_at(tied, bary[tied])
    assert np.allclose(pseudo, np.array([1.0, 0.0, 1.0]) / np.sqrt(2))
    assert face_quality(tri, faces, box.diagonal, None, box)["flipped"] == 0
    assert face_quality(tri, faces[:, ::-1].copy(), box.diagonal, None, box)["flipped"] == 1
