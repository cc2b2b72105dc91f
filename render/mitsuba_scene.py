"""The Mitsuba side of rendering: one scene per sequence, loaded once (``mi.load_dict``); each frame only
updates parameters through ``mi.traverse`` and one ``update()``: the morphing lattice's positions,
normals and vertex colours, and which mesh is visible.

Keyframes show the **original** models (paper section 2: the originals are swapped in at the ends and
in holds). They are part of the same scene from the start, each with its own material (its base-colour
texture through its UVs, or vertex colours, or its materials' colours per face). A hidden mesh has all
its vertices collapsed onto one point: zero-area triangles that no ray can hit, so visibility changes
need no new scene and no new kernel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from morph import backend

from .scene_dict import ground_matrix, key_light_matrix, morph_scene


@dataclass(frozen=True, eq=False)
class OriginalMesh:
    """A keyframe's source model in the render frame: ``vertices`` ``(n, 3)``, ``faces``, ``normals``;
    either ``uv`` ``(n, 2)`` (v up) with an 8-bit sRGB ``texture`` ``(h, w, 3)``, or linear ``colors``
    ``(n, 3)``."""

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    colors: np.ndarray | None = None


def _flat(a, dtype=np.float32):
    return np.ascontiguousarray(a, dtype=dtype).ravel()


class MorphRenderer:
    """Renders one morphing mesh of fixed topology (``faces``) frame after frame, and the originals."""

    def __init__(self, faces: np.ndarray, n_vertices: int, camera: dict, ground_y: float,
                 originals: list[OriginalMesh] | tuple = ()):
        mi, dr = backend.load()
        self.mi, self.dr = mi, dr
        self.eye, self.target = np.array(camera["to_world"][1]), np.array(camera["to_world"][2])
        self.size = (camera["film"]["width"], camera["film"]["height"])
        self._pixel_uv = None
        d = morph_scene(camera, ground_y)
        d["sensor"]["to_world"] = mi.ScalarTransform4f().look_at(*[mi.ScalarPoint3f(*v) for v in camera["to_world"][1:]])
        d["key"]["to_world"] = mi.ScalarTransform4f(key_light_matrix().tolist())
        d["ground"]["to_world"] = mi.ScalarTransform4f(ground_matrix(d["ground"]["to_world"][1]).tolist())
        d["morph"] = self._mesh("morph", faces, n_vertices, None, vertex_color=True)
        self.originals = list(originals)
        for i, o in enumerate(self.originals):
            name = f"original{i}"
            d[name] = self._mesh(name, o.faces, len(o.vertices), o, vertex_color=o.texture is None)
        self.scene = mi.load_dict(d, optimize=False)
        self.params = mi.traverse(self.scene)
        self.shown = None
        for i, o in enumerate(self.originals):      # all originals start hidden
            self._place(f"original{i}", None, o)
        self.params.update()

    def _mesh(self, name, faces, n_vertices, original, vertex_color):
        mi = self.mi
        props = mi.Properties()
        if vertex_color:
            base = {"type": "mesh_attribute", "name": "vertex_color"}
        else:
            # the 8-bit texture is sRGB-encoded: linearised here once, then given to Mitsuba as raw data
            from morph.color import SRGB8_TO_LINEAR
            linear = np.ascontiguousarray(SRGB8_TO_LINEAR[original.texture], dtype=np.float32)
            base = {"type": "bitmap", "bitmap": mi.Bitmap(linear), "raw": True,
                    "filter_type": "bilinear", "wrap_mode": "repeat"}
        props["bsdf"] = mi.load_dict({"type": "principled", "roughness": 0.45, "specular": 0.4, "base_color": base})
        has_uv = original is not None and original.texture is not None
        mesh = mi.Mesh(name, n_vertices, len(faces), has_vertex_normals=True, has_vertex_texcoords=has_uv, props=props)
        params = mi.traverse(mesh)
        params["faces"] = mi.UInt32(_flat(faces, np.uint32))
        if original is not None:
            params["vertex_positions"] = mi.Float(_flat(original.vertices))
            params["vertex_normals"] = mi.Float(_flat(original.normals))
            if has_uv:
                uv = np.asarray(original.uv, dtype=np.float64).copy()
                uv[:, 1] = 1.0 - uv[:, 1]           # morph's v is up; Mitsuba's bitmap row 0 is at v = 0
                params["vertex_texcoords"] = mi.Float(_flat(uv))
        params.update()
        if vertex_color:
            colors = np.full((n_vertices, 3), 0.5) if original is None else original.colors
            mesh.add_attribute("vertex_color", 3, mi.Float(_flat(np.clip(colors, 0, 1))))
        return mesh

    def _place(self, name, positions, original=None):
        """Show ``positions`` for mesh ``name``, or hide it (``positions=None``)."""
        mi = self.mi
        key = f"{name}.vertex_positions"
        n = len(self.params[key]) // 3
        if positions is None:
            self.params[key] = mi.Float(np.zeros(3 * n, dtype=np.float32))
        else:
            self.params[key] = mi.Float(_flat(positions))
            if original is not None:
                self.params[f"{name}.vertex_normals"] = mi.Float(_flat(original.normals))

    def render(self, positions: np.ndarray, normals: np.ndarray, colors: np.ndarray, seed: int = 0,
               original: int | None = None, spp: int = 0) -> np.ndarray:
        """Linear ``(h, w, 13)`` float32 of one frame (RGBA, then the AOVs of
        :data:`render.scene_dict.AOVS`): the lattice state given, or with ``original = k`` the original
        model of keyframe ``k`` instead."""
        mi = self.mi
        p = self.params
        if original is None:
            p["morph.vertex_positions"] = mi.Float(_flat(positions))
            p["morph.vertex_normals"] = mi.Float(_flat(normals))
            p["morph.vertex_color"] = mi.Float(_flat(np.clip(colors, 0, 1)))
        elif self.shown is None:
            self._place("morph", None)
        if original != self.shown:
            if self.shown is not None:
                self._place(f"original{self.shown}", None)
            if original is not None:
                o = self.originals[original]
                self._place(f"original{original}", o.vertices, o)
            self.shown = original
        p.update()
        img = mi.render(self.scene, seed=seed, spp=spp)   # spp = 0: the sensor's sample count
        return np.array(img, dtype=np.float32)

    def render_passes(self, positions, normals, colors, seed: int = 0, original: int | None = None) -> dict:
        """Beauty and AOVs of one frame (:mod:`render.passes`), with exact ids and camera depth."""
        from .passes import camera_depth, split_channels

        passes = split_channels(self.render(positions, normals, colors, seed, original))
        passes["id"] = self.pixel_ids()
        passes["Z"] = camera_depth(passes["position"], passes["id"], self.eye, self.target)
        return passes

    def id_names(self) -> dict:
        """Object id -> name: 0 background, then the scene's shapes in order (lights included)."""
        return {0: "background", **{i + 1: s.id() for i, s in enumerate(self.scene.shapes())}}

    def pixel_ids(self) -> np.ndarray:
        """``(h, w)`` exact object id at each pixel centre: one primary ray per pixel."""
        mi = self.mi
        if self._pixel_uv is None:
            w, h = self.size
            y, x = np.mgrid[0:h, 0:w]
            self._pixel_uv = mi.Point2f(np.ascontiguousarray((x.ravel() + 0.5) / w, dtype=np.float32),
                                        np.ascontiguousarray((y.ravel() + 0.5) / h, dtype=np.float32))
        sensor = self.scene.sensors()[0]
        ray, _ = sensor.sample_ray(0.0, 0.0, self._pixel_uv, mi.Point2f(0.5, 0.5))
        pi = self.scene.ray_intersect_preliminary(ray)
        valid = np.array(pi.is_valid(), dtype=bool)
        ids = np.zeros(valid.shape, dtype=np.float32)
        for i, shape in enumerate(self.scene.shapes()):
            ids[np.array(pi.shape == mi.ShapePtr(shape), dtype=bool) & valid] = i + 1
        w, h = self.size
        return ids.reshape(h, w)
