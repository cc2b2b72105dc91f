"""Export a fitted lattice as an ordinary mesh: PLY, OBJ or GLB.

Each carries positions, unit normals, colours and the source UV of each lattice point (0 where it has
none). PLY and OBJ store 8-bit **sRGB** vertex colours (converted from the linear lattice colours):
PLY as ``red green blue`` vertex properties, OBJ as the common ``v x y z r g b`` extension (floats in
[0, 1], read by Blender, MeshLab and trimesh). GLB stores ``COLOR_0`` as linear floats, as glTF requires.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .atomic import atomic_write
from .color import linear_to_srgb, linear_to_srgb8
from .errors import MorphInputError
from .gltf import GlbBuilder

FORMATS = (".ply", ".obj", ".glb")


def check_export_path(path: str | Path) -> Path:
    p = Path(path)
    if p.suffix.lower() not in FORMATS:
        raise MorphInputError(f"--export {p}: unsupported format '{p.suffix}' (expected .ply, .obj or .glb)")
    return p


def _write_ply(tmp, pos, faces, normals, colors, uv):
    n, m = len(pos), len(faces)
    header = "\n".join([
        "ply", "format binary_little_endian 1.0", "comment written by morph", f"element vertex {n}",
        "property float x", "property float y", "property float z",
        "property float nx", "property float ny", "property float nz",
        "property uchar red", "property uchar green", "property uchar blue",
        "property float s", "property float t",
        f"element face {m}", "property list uchar int vertex_indices", "end_header", ""]).encode()
    vdt = np.dtype([("p", "<f4", 3), ("n", "<f4", 3), ("c", "u1", 3), ("uv", "<f4", 2)])
    v = np.empty(n, dtype=vdt)
    v["p"], v["n"], v["c"], v["uv"] = pos, normals, linear_to_srgb8(colors), uv
    fdt = np.dtype([("k", "u1"), ("i", "<i4", 3)])
    f = np.empty(m, dtype=fdt)
    f["k"], f["i"] = 3, faces
    with open(tmp, "wb") as fh:
        fh.write(header)
        fh.write(v.tobytes())
        fh.write(f.tobytes())


def _write_obj(tmp, pos, faces, normals, colors, uv):
    c = linear_to_srgb(colors)
    with open(tmp, "w") as fh:
        fh.write("# written by morph: v x y z r g b (sRGB), vt, vn\n")
        np.savetxt(fh, np.hstack([pos, c]), fmt="v %.7g %.7g %.7g %.5f %.5f %.5f")
        np.savetxt(fh, uv, fmt="vt %.7g %.7g")
        np.savetxt(fh, normals, fmt="vn %.6f %.6f %.6f")
        f = faces + 1
        np.savetxt(fh, np.repeat(f, 3, axis=1), fmt="f %d/%d/%d %d/%d/%d %d/%d/%d")


def export_mesh(path: str | Path, positions, faces, normals, colors, uv=None, name: str = "lattice") -> Path:
    """Write a mesh with per-vertex attributes atomically; the format follows the file extension."""
    p = check_export_path(path)
    uv = np.zeros((len(positions), 2)) if uv is None else np.nan_to_num(np.asarray(uv, dtype=np.float64))
    ext = p.suffix.lower()
    if ext == ".ply":
        return atomic_write(p, lambda tmp: _write_ply(tmp, positions, faces, normals, colors, uv))
    if ext == ".obj":
        return atomic_write(p, lambda tmp: _write_obj(tmp, positions, faces, normals, colors, uv))
    b = GlbBuilder()
    b.add_mesh(name, positions, faces, normals, colors, uv)
    return atomic_write(p, b.write)


def export_lattice(path: str | Path, lattice) -> Path:
    return export_mesh(path, lattice.positions, lattice.faces, lattice.normals, lattice.colors, lattice.uv)
