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
