"""A picture of the fit a person can look at: the source (grey, shaded) beside the lattice coloured by
each face's distance to the source (0 = dark blue ... >= 1% of the diagonal = yellow), both seen from
the front (+Z) with the same orthographic camera. Drawn with PIL (painter's algorithm, flat shading),
no renderer needed."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .atomic import atomic_write
from .closest import ClosestPointIndex

# a perceptual blue -> teal -> yellow ramp (viridis anchors)
_RAMP = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=np.float64)


def ramp(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0, 1) * (len(_RAMP) - 1)
    i = np.minimum(x.astype(int), len(_RAMP) - 2)
    f = (x - i)[:, None]
    return (_RAMP[i] * (1 - f) + _RAMP[i + 1] * f).astype(np.uint8)


def _draw(draw, points, faces, colors, offset_x, scale, lo, size):
    tri = points[faces]
    depth = tri[:, :, 2].mean(axis=1)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    light = np.clip(0.35 + 0.65 * np.abs(n @ np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])), 0, 1)
    for f in np.argsort(depth):
        xy = [(offset_x + (p[0] - lo[0]) * scale, size - (p[1] - lo[1]) * scale) for p in tri[f]]
        c = tuple(int(v) for v in colors[f] * light[f])
        draw.polygon(xy, fill=c)


def write_heatmap(path: str | Path, mesh, lattice, size: int = 512) -> Path:
    from PIL import Image, ImageDraw

    lat_pts, lat_faces = lattice.positions, lattice.faces
    d = ClosestPointIndex(mesh.vertices, mesh.faces).query(lat_pts[lat_faces].mean(axis=1)).distance
    rel = d / (0.01 * mesh.diagonal)
    lo = np.minimum(mesh.vertices.min(axis=0), lat_pts.min(axis=0))
    hi = np.maximum(mesh.vertices.max(axis=0), lat_pts.max(axis=0))
    scale = 0.9 * size / max(hi[0] - lo[0], hi[1] - lo[1])
    margin = 0.05 * size
    img = Image.new("RGB", (2 * size, size + 24), (30, 30, 30))
    draw = ImageDraw.Draw(img)
    grey = np.full((len(mesh.faces), 3), 200.0)
    _draw(draw, mesh.vertices, mesh.faces, grey, margin, scale, lo, size - margin)
    _draw(draw, lat_pts, lat_faces, ramp(rel).astype(np.float64), size + margin, scale, lo, size - margin)
    draw.text((8, size + 6), f"source: {Path(mesh.path).name}", fill=(220, 220, 220))
    draw.text((size + 8, size + 6), "lattice: distance to source, 0 (blue) .. >= 1% of diagonal (yellow)",
              fill=(220, 220, 220))
    return atomic_write(path, lambda tmp: img.save(tmp, format="PNG"))
