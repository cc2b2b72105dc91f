"""Texture morph (beyond the paper): a model's colours re-sampled into the lattice's own (u, v) layout.

The lattice is a latitude-longitude grid, so it has a natural texture layout: image column ``x`` runs
around the rings (``u = c / cols``), image row ``y`` from the north pole (top) to the south pole
(bottom), ring ``r`` at ``(r + 1) / (rows + 1)`` of the height. Every texel centre maps to a point of
the fitted lattice surface (bilinear in its quad, or between a pole and the first or last ring); the
texel takes the source model's colour at the closest source point (barycentric there, the same rule
as the lattice points' own attributes: texture at the interpolated UV, vertex, face or material
colour). Two keyframes' textures share the layout, so a morph cross-blends them texel for texel
instead of blurring to vertex colours.

For rendering, the lattice gets a UV-mapped twin (:func:`uv_mesh`): the seam column and the poles are
duplicated so every triangle has proper UVs; an index map gathers the twin's positions and normals from
the lattice each frame.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np


def texel_points(positions: np.ndarray, rows: int, cols: int, width: int, height: int) -> np.ndarray:
    """The lattice surface point under each texel centre, ``(height * width, 3)`` in image order."""
    p = np.asarray(positions, dtype=np.float64)
    grid = p[: rows * cols].reshape(rows, cols, 3)
    north, south = p[rows * cols], p[rows * cols + 1]
    x = (np.arange(width) + 0.5) / width * cols
    c0 = np.floor(x).astype(np.int64) % cols
    c1 = (c0 + 1) % cols
    a = (x - np.floor(x))[None, :, None]
    r = (np.arange(height) + 0.5) / height * (rows + 1) - 1.0          # -1 (north) .. rows (south)

    def ring(ri):                                                      # (h, w, 3) points on rings ri
        return (1 - a) * grid[ri][:, c0] + a * grid[ri][:, c1]

    r0 = np.clip(np.floor(r).astype(np.int64), 0, rows - 1)
    r1 = np.clip(r0 + 1, 0, rows - 1)
    t = np.clip(r - r0, 0.0, 1.0)[:, None, None]
    out = (1 - t) * ring(r0) + t * ring(r1)
    top = r < 0
    if top.any():                                                     # between the north pole and ring 0
        s = (-r[top])[:, None, None]
        out[top] = s * north + (1 - s) * ring(np.zeros(top.sum(), np.int64))
    bottom = r > rows - 1
    if bottom.any():                                                  # between the last ring and the south pole
        s = (r[bottom] - (rows - 1))[:, None, None]
        out[bottom] = (1 - s) * ring(np.full(bottom.sum(), rows - 1)) + s * south
    return out.reshape(-1, 3)


def resample_texture(mesh, positions: np.ndarray, rows: int, cols: int, width: int, height: int) -> np.ndarray:
    """The source model's linear colours in the lattice's layout, ``(height, width, 3)``."""
    from .attributes import attributes_at
    from .closest import closest_points

    pts = texel_points(positions, rows, cols, width, height)
    near = closest_points(pts, mesh.vertices, mesh.faces)
    colors = attributes_at(mesh, near.face, near.bary).colors
    return np.clip(colors, 0.0, 1.0).reshape(height, width, 3)


@lru_cache(maxsize=8)
def uv_mesh(rows: int, cols: int):
    """The UV-mapped twin of the lattice: ``(index, faces, uv)``; ``index`` gathers its vertices from the
    lattice's, ``uv`` is in Mitsuba's convention (``v = 0`` at the image's top row)."""
    r, c = np.meshgrid(np.arange(rows), np.arange(cols + 1), indexing="ij")
    grid_index = (r * cols + c % cols).ravel()
    grid_uv = np.stack([c.ravel() / cols, (r.ravel() + 1) / (rows + 1)], axis=1)
    n_grid = rows * (cols + 1)
    cc = np.arange(cols)
    index = np.concatenate([grid_index, np.full(cols, rows * cols), np.full(cols, rows * cols + 1)])
    uv = np.concatenate([grid_uv, np.stack([(cc + 0.5) / cols, np.zeros(cols)], 1),
                         np.stack([(cc + 0.5) / cols, np.ones(cols)], 1)])
    g = lambda rr, ccol: rr * (cols + 1) + ccol          # noqa: E731
    north, south = n_grid + cc, n_grid + cols + cc
    top = np.stack([north, g(0, cc + 1), g(0, cc)], -1)
    rr = np.arange(rows - 1)[:, None]
    ccg = cc[None, :]
    a, b, d, e = g(rr, ccg), g(rr, ccg + 1), g(rr + 1, ccg), g(rr + 1, ccg + 1)
    quads = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([b, e, d], -1).reshape(-1, 3)])
    bottom = np.stack([g(rows - 1, cc), g(rows - 1, cc + 1), south], -1)
    faces = np.concatenate([top, quads, bottom]).astype(np.int64)
    for arr in (index, faces, uv):
        arr.setflags(write=False)
    return index, faces, uv
