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
from morph.errors import MorphInputError
from morph.render_settings import CameraState, GroundSpec, MaterialSpec

from .scene_dict import DEFAULT_LIGHTS, morph_scene, principled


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


#: most samples per pixel rendered in one call: the longest stretch a frame cannot be interrupted
PASS_SPP = 16


@dataclass(frozen=True, eq=False)
class ShownState:
    """What one (sub-)frame shows: lattice ``positions``, ``normals``, linear ``colors``, or the
    ``original`` of keyframe k instead; and the camera (None: unchanged)."""

    positions: np.ndarray | None
    normals: np.ndarray | None
    colors: np.ndarray | None
    original: int | None = None
    camera: CameraState | None = None
    texture: np.ndarray | None = None     # linear (h, w, 3) in the lattice's layout (texture morph)


def _transforms(mi, d):
    """The scene dict with its ``("matrix", m)`` / ``("look_at", eye, target, up)`` tuples as transforms."""
    if isinstance(d, dict):
        return {k: _transforms(mi, v) for k, v in d.items()}
    if isinstance(d, tuple) and d and d[0] == "matrix":
        return mi.ScalarTransform4f(np.asarray(d[1], dtype=np.float64).tolist())
    if isinstance(d, tuple) and d and d[0] == "look_at":
        return mi.ScalarTransform4f().look_at(*[mi.ScalarPoint3f(*v) for v in d[1:3]], mi.ScalarVector3f(*d[3]))
    return d


def _flat(a, dtype=np.float32):
    return np.ascontiguousarray(a, dtype=dtype).ravel()


def check_environment_maps(lights) -> None:
    """One clear error if an environment map cannot be read. :func:`render.sequence.render_sequence`
    calls it before any fitting; :class:`MorphRenderer` expects readable maps."""
    files = [light.file for light in lights or () if light.type == "envmap"]
    if not files:
        return
    mi, _ = backend.load()
    for f in files:
        try:
            mi.Bitmap(f)
        except Exception as exc:  # Mitsuba raises RuntimeError with its own log line
            raise MorphInputError(f"{f}: cannot read the environment map "
                                  f"({str(exc).strip().splitlines()[-1]})") from None


class MorphRenderer:
    """Renders one morphing mesh of fixed topology (``faces``) frame after frame, and the originals."""

    def __init__(self, faces: np.ndarray, n_vertices: int, camera: dict, ground_y: float,
                 originals: list[OriginalMesh] | tuple = (), lights=DEFAULT_LIGHTS, ground: GroundSpec = GroundSpec(),
                 material: MaterialSpec = MaterialSpec(), max_depth: int = 6, uv_layout=None):
        mi, dr = backend.load()
        self.mi, self.dr = mi, dr
        self.eye, self.target = np.array(camera["to_world"][1]), np.array(camera["to_world"][2])
        self.size = (camera["film"]["width"], camera["film"]["height"])
        self.thinlens = camera["type"] == "thinlens"
        self.material = material
        self._pixel_uv = None
        d = _transforms(mi, morph_scene(camera, ground_y, lights, ground, max_depth))
        # uv_layout = (index, faces, uv, texture): the lattice's UV-mapped twin carries a morphing texture
        # (morph.texture_morph); its vertices are gathered from the lattice's through ``index``
        self.uv_index = None
        if uv_layout is None:
            d["morph"] = self._mesh("morph", faces, n_vertices)
        else:
            self.uv_index, uv_faces, uv, texture = uv_layout
            d["morph"] = self._mesh("morph", uv_faces, len(uv), uv=uv, texture=texture, wrap="clamp")
        self.originals = list(originals)
        for i, o in enumerate(self.originals):
            d[f"original{i}"] = self._original_mesh(f"original{i}", o)
        self.scene = mi.load_dict(d, optimize=False)
        self.params = mi.traverse(self.scene)
        self.shown = None
        self._state = None
        for i, o in enumerate(self.originals):      # all originals start hidden
            self._place(f"original{i}", None, o)
        self.params.update()

    def set_camera(self, cam: CameraState) -> None:
        """Move the camera (applied with the next frame's single ``update()``)."""
        mi = self.mi
        self._state = None
        self.params["sensor.to_world"] = mi.ScalarTransform4f().look_at(
            mi.ScalarPoint3f(*cam.eye), mi.ScalarPoint3f(*cam.target), mi.ScalarVector3f(*cam.up))
        self.params["sensor.x_fov"] = float(cam.fov)
        if self.thinlens:
            self.params["sensor.focus_distance"] = float(cam.focus_distance)
        self.eye, self.target = np.asarray(cam.eye, float), np.asarray(cam.target, float)

    def _mesh(self, name, faces, n_vertices, vertices=None, normals=None, uv=None, texture=None, wrap="repeat",
              colors=None):
        """A mesh with the principled material: base colour from the linear ``texture`` through ``uv``
        (Mitsuba's convention, ``v = 0`` at the image's top row), else from per-vertex ``colors`` (grey
        by default; updated per frame for the morph)."""
        mi = self.mi
        props = mi.Properties()
        if texture is None:
            base = {"type": "mesh_attribute", "name": "vertex_color"}
        else:
            base = {"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(texture, dtype=np.float32)), "raw": True,
                    "filter_type": "bilinear", "wrap_mode": wrap}
        props["bsdf"] = mi.load_dict(principled(base, self.material))
        mesh = mi.Mesh(name, n_vertices, len(faces), has_vertex_normals=True, has_vertex_texcoords=uv is not None,
                       props=props)
        params = mi.traverse(mesh)
        params["faces"] = mi.UInt32(_flat(faces, np.uint32))
        if vertices is not None:
            params["vertex_positions"] = mi.Float(_flat(vertices))
            params["vertex_normals"] = mi.Float(_flat(normals))
        if uv is not None:
            params["vertex_texcoords"] = mi.Float(_flat(uv))
        params.update()
        if texture is None:
            colors = np.full((n_vertices, 3), 0.5) if colors is None else colors
            mesh.add_attribute("vertex_color", 3, mi.Float(_flat(np.clip(colors, 0, 1))))
        return mesh

    def _original_mesh(self, name, o: "OriginalMesh"):
        """A keyframe's source model: its 8-bit sRGB texture linearised here once (given to Mitsuba as
        raw data) with its UVs flipped to Mitsuba's convention (morph's v is up), or its colours."""
        if o.texture is None:
            return self._mesh(name, o.faces, len(o.vertices), o.vertices, o.normals, colors=o.colors)
        from morph.color import SRGB8_TO_LINEAR

        uv = np.asarray(o.uv, dtype=np.float64).copy()
        uv[:, 1] = 1.0 - uv[:, 1]
        return self._mesh(name, o.faces, len(o.vertices), o.vertices, o.normals, uv, SRGB8_TO_LINEAR[o.texture])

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

    def show(self, state: "ShownState") -> None:
        """Put ``state`` in the scene: one ``update()`` (the BVH is rebuilt only if positions changed)."""
        if state is self._state:           # already in the scene
            return
        mi = self.mi
        p = self.params
        if state.camera is not None:
            self.set_camera(state.camera)
        if state.original is None and self.uv_index is not None:
            p["morph.vertex_positions"] = mi.Float(_flat(state.positions[self.uv_index]))
            p["morph.vertex_normals"] = mi.Float(_flat(state.normals[self.uv_index]))
            if state.texture is not None:
                p["morph.bsdf.base_color.data"] = mi.TensorXf(np.ascontiguousarray(state.texture, dtype=np.float32))
        elif state.original is None:
            p["morph.vertex_positions"] = mi.Float(_flat(state.positions))
            p["morph.vertex_normals"] = mi.Float(_flat(state.normals))
            p["morph.vertex_color"] = mi.Float(_flat(np.clip(state.colors, 0, 1)))
        elif self.shown is None:
            self._place("morph", None)
        if state.original != self.shown:
            if self.shown is not None:
                self._place(f"original{self.shown}", None)
            if state.original is not None:
                o = self.originals[state.original]
                self._place(f"original{state.original}", o.vertices, o)
            self.shown = state.original
        p.update()
        self._state = state

    def render(self, positions: np.ndarray, normals: np.ndarray, colors: np.ndarray, seed: int = 0,
               original: int | None = None, spp: int = 0) -> np.ndarray:
        """Linear ``(h, w, 13)`` float32 of one frame in one sample pass (RGBA, then the AOVs of
        :data:`render.scene_dict.AOVS`): the lattice state given, or with ``original = k`` the original
        model of keyframe ``k`` instead."""
        self.show(ShownState(positions, normals, colors, original))
        img = self.mi.render(self.scene, seed=seed, spp=spp)   # spp = 0: the sensor's sample count
        return np.array(img, dtype=np.float32)

    def render_frame(self, states: list, seed: int, spp: int, stop=None) -> np.ndarray:
        """One frame as sample passes: ``spp`` samples split evenly over the sub-frame ``states`` (one
        state: no motion blur), each sub-frame's share in passes of at most :data:`PASS_SPP` samples
        with seeds of their own (``seed * 4096 + pass``); the passes are averaged, weighted by their
        samples. ``stop()`` is called between passes (a farm's SIGTERM lands there). The split depends
        only on ``spp`` and the sub-frame count, so the pixels depend only on the frame and the settings."""
        k = len(states)
        acc, j = None, 0
        for i, state in enumerate(states):
            n = spp // k + (i < spp % k)
            self.show(state)
            while n > 0:
                chunk = min(n, PASS_SPP)
                if stop is not None:
                    stop()
                img = np.array(self.mi.render(self.scene, seed=seed * 4096 + j, spp=chunk), dtype=np.float64)
                acc = img * chunk if acc is None else acc + img * chunk
                n -= chunk
                j += 1
        return (acc / spp).astype(np.float32)

    def render_passes(self, states: list, seed: int, spp: int, centre: "ShownState | None" = None, stop=None) -> dict:
        """Beauty and AOVs of one frame (:mod:`render.passes`), with exact ids and camera depth taken at
        ``centre`` (the shutter's middle; default: the first state)."""
        from .passes import camera_depth, split_channels

        passes = split_channels(self.render_frame(states, seed, spp, stop))
        if centre is not None and (len(states) > 1 or centre is not states[0]):
            self.show(centre)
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
