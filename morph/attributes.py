"""Attributes of the source surface at given points (paper 3.2 step 4, plus textures).

Given hit triangles ``face`` ``(k,)`` and barycentric weights ``bary`` ``(k, 3)`` this returns, per
point, linear colour, unit normal, the source UV and which case supplied the colour:

* (a) vertex data: a base-colour texture at the UV interpolated from the face's vertices
  (``CASE_TEXTURE``), else vertex colours (``CASE_VERTEX``); interpolated with the barycentric weights, or
  with the paper's plain average of the three vertices (``vertex_average = "plain"``);
* (b) face data: the hit face's colour (``CASE_FACE``);
* (c) neither: the material's (object's) colour (``CASE_MATERIAL``).

Normals are the source's vertex normals interpolated with the same weights and renormalised.
A texture is multiplied by its material's base-colour factor (glTF's rule).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lattice import CASE_FACE, CASE_MATERIAL, CASE_TEXTURE, CASE_VERTEX
from .mesh_io import SourceMesh


@dataclass(frozen=True, eq=False)
class SurfaceAttributes:
    """``colors`` ``(k, 3)`` linear, ``normals`` ``(k, 3)``, ``uv`` ``(k, 2)`` (NaN without UVs),
    ``case`` ``(k,)`` (``CASE_*``), ``material`` ``(k,)``."""

    colors: np.ndarray
    normals: np.ndarray
    uv: np.ndarray
    case: np.ndarray
    material: np.ndarray


def attributes_at(mesh: SourceMesh, face: np.ndarray, bary: np.ndarray,
                  vertex_average: str = "barycentric") -> SurfaceAttributes:
    face = np.asarray(face, dtype=np.int64)
    k = len(face)
    w = np.full((k, 3), 1.0 / 3.0) if vertex_average == "plain" else np.asarray(bary, dtype=np.float64)
    corners = mesh.faces[face]                     # (k, 3) vertex ids of the hit faces

    def interp(values):                            # per-vertex values -> per-point, weighted
        return np.einsum("kj,kjd->kd", w, values[corners])

    normals = interp(mesh.normals)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    uv = interp(mesh.uv) if mesh.uv is not None else np.full((k, 2), np.nan)
    material = mesh.face_material[face]
    colors = np.empty((k, 3))
    case = np.empty(k, dtype=np.int8)
    # (c) the material colour everywhere first, then the better cases override it
    base = np.array([m.color for m in mesh.materials])[material]
    colors[:] = base
    case[:] = CASE_MATERIAL
    if mesh.face_colors is not None:
        colors[:] = mesh.face_colors[face]
        case[:] = CASE_FACE
    if mesh.vertex_colors is not None:
        colors[:] = interp(mesh.vertex_colors)
        case[:] = CASE_VERTEX
    if mesh.uv is not None:
        for mi, mat in enumerate(mesh.materials):
            if mat.texture is None:
                continue
            sel = material == mi
            if sel.any():
                colors[sel] = mat.texture.sample(uv[sel]) * mat.color
                case[sel] = CASE_TEXTURE
    return SurfaceAttributes(colors, normals, uv, case, material)
