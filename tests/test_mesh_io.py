"""Mesh input through trimesh: formats, attributes, colour spaces, parts."""

import numpy as np
import pytest

from morph.color import srgb_to_linear
from morph.errors import MorphInputError
from morph.mesh_io import connected_components, load_mesh, topology


def test_gltf_texture_and_materials(assets):
    duck = load_mesh(assets / "khronos_duck/Duck.glb")
    assert duck.uv is not None and duck.has_texture
    assert duck.materials[0].texture.image.shape == (512, 512, 3)
    assert topology(duck)["genus"] == 0


def test_gltf_color0_is_linear(assets):
    box = load_mesh(assets / "khronos_boxvertexcolors/BoxVertexColors.gltf")
    assert box.vertex_colors is not None
    # COLOR_0 = position in [0, 1]: linear values, not decoded as sRGB
    lo, hi = box.bounds
    expected = (box.vertices - lo) / (hi - lo)
    assert np.abs(box.vertex_colors - expected).max() < 1.5 / 255


def test_obj_material_groups_and_unreferenced_texture(assets):
    tri = load_mesh(assets / "quaternius/Triceratops/Triceratops.obj")
    assert set(tri.geometry_names) == {"Brown", "Purple", "LightBrown"}
    assert len(tri.materials) == 3 and not tri.has_texture
    assert np.array_equal(np.unique(tri.face_geometry), [0, 1, 2])
    spot = load_mesh(assets / "keenan_crane/spot/spot_triangulated.obj")
    assert spot.uv is not None and not spot.has_texture  # no MTL: trimesh's placeholder is not a texture
    bound = load_mesh(assets / "keenan_crane/spot/spot_triangulated.obj", texture=assets / "keenan_crane/spot/spot_texture.png")
    assert bound.has_texture


def test_texture_on_mesh_without_uv_is_an_error(assets):
    with pytest.raises(MorphInputError, match="no UV"):
        load_mesh(assets / "quaternius/Vase/Vase.obj", texture=assets / "keenan_crane/spot/spot_texture.png")


def test_stl_named_solids_and_components(assets):
    m = load_mesh(assets / "trimesh_models/multibody.stl")
    assert set(m.geometry_names) == {"bodyA", "bodyB"}
    assert topology(m)["bodies"] == 2
    assert connected_components(m.faces, len(m.vertices)).max() == 1


def test_ply_vertex_and_face_colours_are_linearised(tmp_path):
    p = tmp_path / "tri.ply"
    p.write_text("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
                 "property uchar red\nproperty uchar green\nproperty uchar blue\nelement face 2\n"
                 "property list uchar int vertex_indices\nend_header\n"
                 "0 0 0 255 0 0\n1 0 0 0 128 0\n0 1 0 0 0 64\n1 1 0 10 20 30\n3 0 1 2\n3 1 3 2\n")
    m = load_mesh(p)
    assert m.vertex_colors is not None
    assert np.allclose(m.vertex_colors[1], srgb_to_linear(np.array([0, 128, 0]) / 255))
    q = tmp_path / "face.ply"
    q.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                 "element face 1\nproperty list uchar int vertex_indices\nproperty uchar red\nproperty uchar green\n"
                 "property uchar blue\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2 200 100 50\n")
    f = load_mesh(q)
    assert f.face_colors is not None
    assert np.allclose(f.face_colors[0], srgb_to_linear(np.array([200, 100, 50]) / 255))


def test_off_format(tmp_path):
    p = tmp_path / "tet.off"
    p.write_text("OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n")
    m = load_mesh(p)
    assert m.faces.shape == (4, 3)
    assert topology(m)["genus"] == 0


def test_scene_node_transforms_are_applied(tmp_path):
    import trimesh
    scene = trimesh.Scene()
    box = trimesh.creation.box([1, 1, 1])
    scene.add_geometry(box, node_name="moved", geom_name="box",
                       transform=trimesh.transformations.translation_matrix([10, 0, 0]))
    path = tmp_path / "scene.glb"
    scene.export(path)
    m = load_mesh(path)
    assert np.allclose(m.bounds, [[9.5, -0.5, -0.5], [10.5, 0.5, 0.5]])
    assert m.geometry_names == ("moved",)
