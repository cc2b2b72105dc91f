"""Source meshes read through trimesh into one flat triangle mesh with its attributes.

Formats: OBJ (+MTL, ``map_Kd`` textures), PLY (vertex and face colours), glTF/GLB (materials,
base-colour textures, ``COLOR_0``), STL, OFF. Scene files are flattened with their node transforms
(``world_from_node`` applied to positions, its inverse transpose to normals).

What later stages need to split parts survives the flattening, per face:

* ``face_geometry`` -> ``geometry_names`` (glTF nodes/meshes, OBJ objects and material groups, STL solids),
* ``face_material`` -> ``materials`` (name, linear base colour, optional texture),
* connected components on demand (:func:`connected_components`).

Colour conventions (see :mod:`morph.color`): glTF ``COLOR_0`` and ``baseColorFactor`` and OBJ ``Kd`` are
linear; 8-bit colours of PLY/OFF/STL files are sRGB and are linearised here. Textures stay 8-bit sRGB
and are linearised when sampled.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from .color import srgb_to_linear
from .errors import MorphInputError
from .texture import Texture, load_texture, texture_from_pil

SUPPORTED = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")
_LINEAR_COLOUR_FORMATS = (".glb", ".gltf")


@dataclass(frozen=True, eq=False)
class Material:
    """A surface material: ``color`` linear RGB ``(3,)`` and an optional base-colour texture."""

    name: str
    color: np.ndarray
    texture: Texture | None = None


@dataclass(frozen=True, eq=False)
class SourceMesh:
    """One source model as a flat triangle soup with attributes.

    Shapes: ``vertices`` ``(n, 3)`` float64, ``faces`` ``(m, 3)`` int64, ``normals`` ``(n, 3)`` unit,
    ``uv`` ``(n, 2)`` or None (v up), ``vertex_colors`` / ``face_colors`` linear ``(n, 3)`` / ``(m, 3)``
    or None, ``face_material`` and ``face_geometry`` ``(m,)`` int indices.
    """

    path: str
    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    uv: np.ndarray | None
    vertex_colors: np.ndarray | None
    face_colors: np.ndarray | None
    face_material: np.ndarray
    materials: tuple
    face_geometry: np.ndarray
    geometry_names: tuple
    info: dict = field(default_factory=dict)

    @property
    def bounds(self) -> np.ndarray:
        return np.array([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    @property
    def diagonal(self) -> float:
        b = self.bounds
        return float(np.linalg.norm(b[1] - b[0]))

    @property
    def has_texture(self) -> bool:
        return self.uv is not None and any(m.texture is not None for m in self.materials)

    @cached_property
    def welded(self) -> tuple[np.ndarray, np.ndarray]:
        """``(vertices, faces)`` with coincident vertices merged (see :func:`weld`), computed once."""
        return weld(self.vertices, self.faces)

    @cached_property
    def edge_table(self) -> tuple[np.ndarray, np.ndarray]:
        """Unique undirected edges of the welded mesh ``(e, 2)`` and the edge id of each face side
        ``(m, 3)`` (side k joins corners k and k+1), computed once."""
        _, wf = self.welded
        n_w = int(wf.max()) + 1
        sides = np.sort(np.stack([wf[:, [0, 1]], wf[:, [1, 2]], wf[:, [2, 0]]], 1), 2).reshape(-1, 2)
        keys, inv = np.unique(sides[:, 0] * n_w + sides[:, 1], return_inverse=True)
        return np.stack([keys // n_w, keys % n_w], axis=1), inv.reshape(-1, 3)

    def face_normals(self) -> np.ndarray:
        """Unit face normals ``(m, 3)`` (0 for a face without area), computed once (read-only)."""
        return self._face_normals

    @cached_property
    def _face_normals(self) -> np.ndarray:
        tri = self.vertices[self.faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        length = np.linalg.norm(n, axis=1, keepdims=True)
        n = n / np.where(length > 0, length, 1.0)
        n.setflags(write=False)
        return n

    @cached_property
    def _pseudo_normal_parts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For :meth:`normals_at`, computed once: the face normals, the face across the edge opposite
        each corner on the welded mesh ``(m, 3)`` (-1 where not exactly one), and the welded vertices'
        angle-weighted normals."""
        from .spherical import face_across, gather, interior_cosines, scatter_sum

        wv, wf = self.welded
        fn = self.face_normals()
        # each face's normal weighted by its angle at each corner
        weighted = [np.arccos(np.clip(cos, -1.0, 1.0))[:, None] * fn for cos in interior_cosines(gather(wv, wf))]
        vn = scatter_sum(wf.T.ravel(), np.concatenate(weighted), len(wv))   # (corner 0 of every face first, ...)
        vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)
        return fn, face_across(wf), vn

    def normals_at(self, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """The surface's normal ``(k, 3)`` at points given by ``face (k,)`` and barycentrics ``(k, 3)``:
        the face's normal inside it; on an edge (one barycentric exactly 0) or at a vertex (two), the
        angle-weighted pseudo-normal (Baerentzen and Aanaes 2005): the mean of the two faces' normals on
        the edge, the angle-weighted mean of the normals of the faces around the vertex (welded).
        Where two faces are equally close to a query, their closest points are the same edge or vertex
        point, so this does not depend on which face a closest-point query names."""
        from .spherical import gather

        face = np.asarray(face, dtype=np.int64)
        bary = np.asarray(bary)
        fn, across, vn = self._pseudo_normal_parts
        out = gather(fn, face)
        zero = bary == 0
        count = zero.sum(axis=1)
        edge = np.flatnonzero(count == 1)
        if len(edge):
            other = across[face[edge], np.argmax(zero[edge], axis=1)]
            ok = other >= 0
            mean = out[edge[ok]] + fn[other[ok]]
            out[edge[ok]] = mean / np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-300)
        corner = np.flatnonzero(count == 2)
        if len(corner):
            _, wf = self.welded
            out[corner] = vn[wf[face[corner], np.argmin(zero[corner], axis=1)]]
        return out

    def face_areas(self) -> np.ndarray:
        tri = self.vertices[self.faces]
        return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)

    def submesh(self, face_mask: np.ndarray, name: str | None = None) -> "SourceMesh":
        """The faces selected by ``face_mask`` (with only the vertices they use), as a new mesh."""
        faces = self.faces[face_mask]
        used, inverse = np.unique(faces.ravel(), return_inverse=True)
        pick = lambda a: None if a is None else a[used]  # noqa: E731
        return SourceMesh(
            path=self.path if name is None else f"{self.path}#{name}",
            vertices=self.vertices[used], faces=inverse.reshape(-1, 3), normals=self.normals[used],
            uv=pick(self.uv), vertex_colors=pick(self.vertex_colors),
            face_colors=None if self.face_colors is None else self.face_colors[face_mask],
            face_material=self.face_material[face_mask], materials=self.materials,
            face_geometry=self.face_geometry[face_mask], geometry_names=self.geometry_names,
            info=dict(self.info))

    def with_texture(self, texture: Texture) -> "SourceMesh":
        """Bind ``texture`` as the base-colour texture of every material (for files that ship a texture
        they do not reference, e.g. ``spot_texture.png`` or LeePerrySmith's ``Map-COL.jpg``)."""
        if self.uv is None:
            raise MorphInputError(f"{self.path}: has no UV coordinates, cannot bind texture {texture.source}")
        mats = tuple(Material(m.name, np.ones(3) if m.texture is None else m.color, texture)
                     for m in self.materials)
        return SourceMesh(**{**self.__dict__, "materials": mats})


def _referenced_maps(obj_path: Path) -> bool:
    """Whether an OBJ's MTL files reference a ``map_Kd`` texture (trimesh invents a 2x2 placeholder
    image for OBJs with UVs and no material, which must not be mistaken for a texture)."""
    try:
        text = obj_path.read_text(errors="replace")
    except OSError:
        return False
    for lib in re.findall(r"^\s*mtllib\s+(.+?)\s*$", text, flags=re.M):
        mtl = obj_path.parent / lib
        if mtl.is_file() and re.search(r"^\s*map_Kd\s+\S", mtl.read_text(errors="replace"), flags=re.M):
            return True
    return False


def _material_of(visual, fmt: str, allow_images: bool, name: str) -> Material:
    mat = getattr(visual, "material", None)
    color = np.ones(3)
    texture = None
    if mat is not None:
        name = getattr(mat, "name", None) or name
        factor = getattr(mat, "baseColorFactor", None)
        diffuse = getattr(mat, "diffuse", None)
        if factor is not None:
            f = np.asarray(factor, dtype=np.float64)[:3]
            color = f / 255.0 if f.max() > 1.0 or np.asarray(factor).dtype == np.uint8 else f
        elif diffuse is not None:
            color = np.asarray(diffuse, dtype=np.float64)[:3] / 255.0
        image = getattr(mat, "baseColorTexture", None) or getattr(mat, "image", None)
        if image is not None and allow_images:
            texture = texture_from_pil(image, f"{name} (embedded)")
    return Material(str(name), color, texture)


def _check_file(path: Path) -> None:
    if not path.exists():
        raise MorphInputError(f"{path}: no such file")
    if path.is_dir():
        raise MorphInputError(f"{path}: is a directory, expected a mesh file")
    if path.suffix.lower() not in SUPPORTED:
        raise MorphInputError(
            f"{path}: unsupported mesh format '{path.suffix or '(none)'}' (expected one of {', '.join(SUPPORTED)})")


def load_mesh(path: str | Path, texture: str | Path | None = None) -> SourceMesh:
    """Read and validate a mesh file; optionally bind a base-colour texture image.

    Raises :class:`MorphInputError` with one line naming the file for: a missing file, an unsupported
    format, an unreadable file, a point cloud, an empty mesh, NaN/infinite coordinates, a mesh whose
    faces all have zero area, a missing texture.
    """
    import trimesh

    path = Path(path)
    _check_file(path)
    bound = load_texture(texture) if texture is not None else None
    fmt = path.suffix.lower()
    try:
        scene = trimesh.load(str(path), force="scene", process=False)
    except Exception as exc:  # trimesh raises many types for corrupt files
        raise MorphInputError(f"{path}: cannot read as {fmt[1:].upper()} ({type(exc).__name__}: {exc})") from exc

    allow_images = fmt != ".obj" or _referenced_maps(path)
    linear_colours = fmt in _LINEAR_COLOUR_FORMATS
    parts = {"v": [], "f": [], "n": [], "uv": [], "vc": [], "fc": [], "fm": [], "fg": []}
    materials: list[Material] = []
    names: list[str] = []
    node_transforms: dict = {}
    has_uv = has_vc = has_fc = True
    offset = 0
    point_cloud = False
    for node in scene.graph.nodes_geometry:
        world_from_node, geom_name = scene.graph[node]
        geom = scene.geometry[geom_name]
        if not isinstance(geom, trimesh.Trimesh):
            point_cloud = point_cloud or isinstance(geom, trimesh.PointCloud)
            continue
        if len(geom.faces) == 0:
            continue
        v = np.asarray(geom.vertices, dtype=np.float64)
        f = np.asarray(geom.faces, dtype=np.int64)
        if not np.isfinite(v).all():
            bad = int((~np.isfinite(v)).any(axis=1).sum())
            raise MorphInputError(f"{path}: {bad} vertices have NaN or infinite coordinates")
        with np.errstate(all="ignore"):
            n = np.asarray(geom.vertex_normals, dtype=np.float64)
        rot = world_from_node[:3, :3]
        v = v @ rot.T + world_from_node[:3, 3]
        n = n @ np.linalg.inv(rot)  # inverse transpose, applied to row vectors
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        if np.linalg.det(rot) < 0:
            f = f[:, ::-1]
        visual = geom.visual
        kind = visual.kind
        uv = getattr(visual, "uv", None) if kind == "texture" else None
        has_uv &= uv is not None and len(uv) == len(v)
        parts["uv"].append(None if uv is None else np.asarray(uv, dtype=np.float64)[:, :2])
        vc = fc = None
        if kind == "vertex":
            vc = np.asarray(visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0
        elif kind == "face":
            fc = np.asarray(visual.face_colors, dtype=np.float64)[:, :3] / 255.0
        if not linear_colours:
            vc = None if vc is None else srgb_to_linear(vc)
            fc = None if fc is None else srgb_to_linear(fc)
        has_vc &= vc is not None
        has_fc &= fc is not None
        parts["vc"].append(vc)
        parts["fc"].append(fc)
        materials.append(_material_of(visual, fmt, allow_images, str(geom_name)))
        # glTF: the node's name unless it is only a number (Duck's node "2" holds mesh "LOD3spShape")
        use_node = fmt in (".glb", ".gltf") and not str(node).isdigit()
        names.append(str(node) if use_node else str(geom_name))
        node_transforms[names[-1]] = np.asarray(world_from_node, dtype=np.float64).tolist()
        parts["v"].append(v)
        parts["n"].append(n)
        parts["f"].append(f + offset)
        parts["fm"].append(np.full(len(f), len(materials) - 1))
        parts["fg"].append(np.full(len(f), len(names) - 1))
        offset += len(v)

    if not parts["f"]:
        if point_cloud:
            raise MorphInputError(f"{path}: is a point cloud with no faces; morph needs a triangle mesh")
        raise MorphInputError(f"{path}: empty mesh (no triangles)")
    vertices = np.concatenate(parts["v"])
    faces = np.concatenate(parts["f"])
    if len(vertices) == 0:
        raise MorphInputError(f"{path}: empty mesh (no vertices)")
    tri = vertices[faces]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    scale = max(float(np.ptp(vertices, axis=0).max()), 1e-300)
    if not (area2 > 1e-12 * scale * scale).any():
        raise MorphInputError(f"{path}: all {len(faces)} faces have zero area")

    mesh = SourceMesh(
        path=str(path), vertices=vertices, faces=faces, normals=np.concatenate(parts["n"]),
        uv=np.concatenate(parts["uv"]) if has_uv else None,
        vertex_colors=np.concatenate(parts["vc"]) if has_vc else None,
        face_colors=np.concatenate(parts["fc"]) if has_fc else None,
        face_material=np.concatenate(parts["fm"]), materials=tuple(materials),
        face_geometry=np.concatenate(parts["fg"]), geometry_names=tuple(names),
        info={"format": fmt[1:], "node_transforms": node_transforms})
    if bound is not None:
        mesh = mesh.with_texture(bound)
    return mesh


def weld(vertices: np.ndarray, faces: np.ndarray, tol: float = 1e-6):
    """Merge vertices at (nearly) equal positions: ``(vertices', faces')``. Files split vertices at UV
    and normal seams; topology (genus, boundaries, bodies) is only meaningful after welding.
    Positions are snapped to a grid of ``tol`` times the largest extent (one 1-D sort)."""
    lo = vertices.min(axis=0)
    scale = max(float(np.ptp(vertices, axis=0).max()), 1e-300)
    cells = np.round((vertices - lo) / (tol * scale)).astype(np.int64)
    span = int(round(1.0 / tol)) + 2
    key = (cells[:, 0] * span + cells[:, 1]) * span + cells[:, 2]
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    return vertices[first], inverse.reshape(-1)[faces]


def connected_components(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Component label ``(m,)`` per face, faces joined when they share a vertex."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components as cc

    rows = np.repeat(np.arange(len(faces)), 3)
    graph = coo_matrix((np.ones(rows.size), (rows, faces.ravel())), shape=(len(faces), n_vertices)).tocsr()
    # faces x vertices incidence; two faces connect through a shared vertex
    adjacency = graph @ graph.T
    return cc(adjacency, directed=False)[1]


def topology(mesh: SourceMesh) -> dict:
    """Welded topology of a mesh: bodies, boundary and non-manifold edges, Euler characteristic, genus.

    ``genus`` is ``None`` unless the mesh is one closed manifold body."""
    v, f = mesh.welded
    area_ok = mesh.face_areas() > 0
    f = f[area_ok]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(edges[:, 0] * (len(v) + 1) + edges[:, 1], return_counts=True)
    used = np.unique(f)
    bodies = int(connected_components(f, len(v)).max() + 1) if len(f) else 0
    euler = int(len(used) - len(uniq) + len(f))
    boundary = int((counts == 1).sum())
    nonmanifold = int((counts > 2).sum())
    genus = (2 - euler) // 2 if (bodies == 1 and boundary == 0 and nonmanifold == 0) else None
    return {"bodies": bodies, "boundary_edges": boundary, "nonmanifold_edges": nonmanifold,
            "euler": euler, "genus": genus, "welded_vertices": int(len(used))}
