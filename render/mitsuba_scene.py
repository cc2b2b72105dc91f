"""The Mitsuba side of rendering: one scene per sequence, loaded once; each frame only updates the
morphing mesh's positions, normals and vertex colours through ``mi.traverse`` in one ``update()``."""

from __future__ import annotations

import numpy as np

from morph import backend

from .scene_dict import ground_matrix, key_light_matrix, morph_scene


class MorphRenderer:
    """Renders one morphing mesh of fixed topology (``faces``), frame after frame."""

    def __init__(self, faces: np.ndarray, n_vertices: int, camera: dict, ground_y: float):
        mi, dr = backend.load()
        self.mi, self.dr = mi, dr
        props = mi.Properties()
        props["bsdf"] = mi.load_dict({"type": "principled", "roughness": 0.45, "specular": 0.4,
                                      "base_color": {"type": "mesh_attribute", "name": "vertex_color"}})
        mesh = mi.Mesh("morph", n_vertices, len(faces), has_vertex_normals=True, has_vertex_texcoords=False,
                       props=props)
        mesh.add_attribute("vertex_color", 3, mi.Float(np.full(3 * n_vertices, 0.5, dtype=np.float32)))
        params = mi.traverse(mesh)
        params["faces"] = mi.UInt32(np.ascontiguousarray(faces, dtype=np.uint32).ravel())
        params.update()
        d = morph_scene(camera, ground_y)
        d["sensor"]["to_world"] = mi.ScalarTransform4f().look_at(*[mi.ScalarPoint3f(*v) for v in camera["to_world"][1:]])
        d["key"]["to_world"] = mi.ScalarTransform4f(key_light_matrix().tolist())
        d["ground"]["to_world"] = mi.ScalarTransform4f(ground_matrix(d["ground"]["to_world"][1]).tolist())
        d["morph"] = mesh
        self.scene = mi.load_dict(d, optimize=False)
        self.params = mi.traverse(self.scene)

    def render(self, positions: np.ndarray, normals: np.ndarray, colors: np.ndarray, seed: int = 0) -> np.ndarray:
        """Linear RGBA ``(h, w, 4)`` float32 of one frame."""
        mi = self.mi
        p = self.params
        p["morph.vertex_positions"] = mi.Float(np.ascontiguousarray(positions, dtype=np.float32).ravel())
        p["morph.vertex_normals"] = mi.Float(np.ascontiguousarray(normals, dtype=np.float32).ravel())
        p["morph.vertex_color"] = mi.Float(np.ascontiguousarray(np.clip(colors, 0, 1), dtype=np.float32).ravel())
        p.update()
        img = mi.render(self.scene, seed=seed)
        return np.array(img, dtype=np.float32)
