"""Texture morph: the lattice's own (u, v) layout, texel resampling, and rendering a morphing texture in
the one scene without new kernels."""

import numpy as np
import trimesh

from morph import backend
from morph.lattice import Ellipsoid, ellipsoid_points, lattice_faces
from morph.mesh_io import Material, SourceMesh
from morph.texture_morph import resample_texture, texel_points, uv_mesh


def test_uv_twin_has_the_lattice_triangles_and_proper_uvs():
    rows, cols = 6, 10
    index, faces, uv = uv_mesh(rows, cols)
    lattice = {tuple(f) for f in lattice_faces(rows, cols).tolist()}
    twin = {tuple(f) for f in index[faces].tolist()}
    assert twin == lattice and len(faces) == len(lattice_faces(rows, cols))
    assert uv.min() >= 0 and uv.max() <= 1
    # no triangle spans the seam: UV extents stay below a column and a ring (plus the pole rows)
    span = np.ptp(uv[faces], axis=1)
    assert span[:, 0].max() <= 1 / cols + 1e-12 and span[:, 1].max() <= 1 / (rows + 1) + 1e-12


def test_texels_land_on_the_lattice_and_take_the_colour_there():
    rows, cols = 32, 64
    sphere = trimesh.creation.icosphere(5, radius=0.5)
    v = np.asarray(sphere.vertices)
    colors = (v + 0.5)                                    # colour = position, a smooth field
    mesh = SourceMesh("sphere", v, np.asarray(sphere.faces), np.asarray(sphere.vertex_normals), None, colors,
                      None, np.zeros(len(sphere.faces), int), (Material("m", np.ones(3), None),),
                      np.zeros(len(sphere.faces), int), ("sphere",))
    lattice = ellipsoid_points(Ellipsoid(np.zeros(3), np.full(3, 0.5)), rows, cols)
    pts = texel_points(lattice, rows, cols, 128, 64)
    r = np.linalg.norm(pts, axis=1)
    assert r.max() <= 0.5 + 1e-9 and r.min() > 0.5 * 0.99            # on the (chordal) lattice surface
    assert pts[:128, 1].min() > pts[-128:, 1].max()                  # top row near the north pole (+Y)
    tex = resample_texture(mesh, lattice, rows, cols, 128, 64)
    assert tex.shape == (64, 128, 3)
    want = np.clip(pts / np.linalg.norm(pts, axis=1, keepdims=True) * 0.5 + 0.5, 0, 1).reshape(64, 128, 3)
    assert np.abs(tex - want).max() < 0.01


def test_a_morphing_texture_renders_without_new_kernels():
    from render.mitsuba_scene import MorphRenderer, ShownState
    from render.scene_dict import look_at_camera

    mi, dr = backend.load()
    rows, cols = 12, 24
    unit = ellipsoid_points(Ellipsoid(np.zeros(3), np.full(3, 0.3)), rows, cols)
    index, faces, uv = uv_mesh(rows, cols)
    red = np.zeros((16, 32, 3), np.float32)
    red[..., 0] = 0.8
    blue = red[..., ::-1].copy()
    cam = look_at_camera((0, 0.2, 1.5), (0, 0, 0), width=48, height=36, spp=4)
    r = MorphRenderer(lattice_faces(rows, cols), len(unit), cam, -0.35, [], uv_layout=(index, faces, uv, red))
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        first = r.render_frame([ShownState(unit, unit / 0.3, None, texture=red)], 1, 4)
        dr.kernel_history()
        later, shots = 0, []
        for f, t in enumerate(np.linspace(0, 1, 6), 2):
            shots.append(r.render_frame([ShownState(unit * (1 + 0.1 * t), unit / 0.3, None,
                                                    texture=(1 - t) * red + t * blue)], f, 4))
            later += sum(1 for k in dr.kernel_history() if "cache_hit" in k and not k["cache_hit"] and not k.get("cache_disk"))
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert later == 0
    centre = lambda img: img[14:22, 20:28, :3].mean(axis=(0, 1))   # noqa: E731
    assert centre(first)[0] > 2 * centre(first)[2]                  # red at the start
    assert centre(shots[-1])[2] > 2 * centre(shots[-1])[0]          # blue at the end
