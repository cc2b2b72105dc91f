"""The oval-spherical (ellipsoid) lattice of the paper, section 3.1, and the fitted-lattice value.

Layout. A lattice of ``rows x cols`` has ``rows`` latitude rings (the paper's *row slices*) of ``cols``
points each, plus two pole points that close it. Flat point index: ring point ``(r, c)`` is
``r * cols + c``; the north pole is ``rows * cols``, the south pole ``rows * cols + 1``. Ring ``r`` sits
at polar angle ``theta_r = pi * (r + 1) / (rows + 1)`` from the north pole and column ``c`` at longitude
``phi_c = 2 pi c / cols``. Faces: two triangles per quad between neighbouring rings and a fan of
``cols`` triangles at each pole (no degenerate triangles, no duplicated pole points), all wound
counter-clockwise seen from outside (outward normals).

Ellipsoid frame (``world_from_local``): local ``y`` is the pole axis (north = +y), local ``x`` is
longitude 0 and local ``z`` longitude 90 degrees. A point of the lattice in local coordinates is
``(a sin(theta) cos(phi), b cos(theta), c sin(theta) sin(phi))`` with radii ``(a, b, c)``.

How the ellipsoid is chosen automatically (:meth:`Ellipsoid.circumscribing`): the centre is the centre
of the source's bounding box in the lattice frame. The pole radius is the box's half height, raised only
as far as needed (a) to put the first ring just inside the model's height range, since a ring above the
model gets no destination from search lines in its own plane, and (b) so that the sideways radii need
not exceed ``max_widening`` (3) times the box's half extents. The sideways radii are the box's half
extents (each at least 1% of the largest) widened by the smallest factor that puts every source vertex
inside, plus a margin (default 2%). The result circumscribes the source, as the paper requires. Its orientation is the world frame with the pole along +Y
(the up axis of glTF and most OBJ files) unless the user gives ``up`` or a rotation: a fixed frame,
not a principal-axis frame, so that the same lattice index lands on corresponding regions of different
models.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from .errors import MorphInputError
from .spherical import gather, scatter_sum

MIN_ROWS, MAX_ROWS = 2, 4096
MIN_COLS, MAX_COLS = 3, 8192

# status of each lattice point: how it got its position
STATUS_MISS = 0
STATUS_HIT = 1            # search line toward the slice's reference point hit the source
STATUS_ARC = 2            # hit after (automatic or manual) arc division
STATUS_DESTINATION = 3    # explicit destination from the fit settings
STATUS_PINNED = 4         # pinned to a feature point or a point in space
STATUS_INTERPOLATED = 5   # no destination: interpolated from neighbouring hits (paper 3.3)
STATUS_REFINED = 6        # moved by the refinement stage onto its closest surface point
STATUS_NAMES = ("miss", "hit", "arc", "destination", "pinned", "interpolated", "refined")

# where the colour of each lattice point came from (paper 3.2 step 4, cases a-c, plus textures)
CASE_NONE = 0             # interpolated from neighbours
CASE_TEXTURE = 1          # (a) vertex data: base-colour texture at the hit's interpolated UV
CASE_VERTEX = 2           # (a) vertex data: vertex colours
CASE_FACE = 3             # (b) face data: the hit face's colour
CASE_MATERIAL = 4         # (c) neither: the object's / material's colour
CASE_NAMES = ("interpolated", "texture", "vertex_color", "face_color", "material")


def check_resolution(rows, cols, what: str = "lattice") -> tuple[int, int]:
    """Validate a lattice resolution; one error naming the bad argument."""
    for name, value, lo, hi in (("rows", rows, MIN_ROWS, MAX_ROWS), ("cols", cols, MIN_COLS, MAX_COLS)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise MorphInputError(f"{what} {name}: expected an integer, got {value!r}")
        if not lo <= value <= hi:
            raise MorphInputError(f"{what} {name}: {value} is out of range ({lo}..{hi})")
    return int(rows), int(cols)


def rotation_from_euler_deg(angles) -> np.ndarray:
    """``world_from_local`` rotation from XYZ Euler angles in degrees (applied x first, then y, then z)."""
    ax, ay, az = np.radians(np.asarray(angles, dtype=np.float64))
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


def rotation_for_up(up: str) -> np.ndarray:
    """``world_from_local`` rotation that sends local +y (the pole axis) to the world axis ``up``."""
    axes = {"x": 0, "y": 1, "z": 2}
    sign = -1.0 if up.startswith("-") else 1.0
    key = up.lstrip("+-")
    if key not in axes:
        raise MorphInputError(f"up: expected one of x, y, z, -x, -y, -z, got {up!r}")
    i = axes[key]
    # a right-handed frame: columns = world directions of local x, y, z ("y" gives the identity)
    y = np.zeros(3)
    y[i] = sign
    x = np.zeros(3)
    x[(i + 2) % 3] = 1.0
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=1)


@dataclass(frozen=True, eq=False)
class Ellipsoid:
    """Centre ``(3,)``, radii along local x, y (pole), z ``(3,)``, ``world_from_local`` rotation ``(3, 3)``."""

    center: np.ndarray
    radii: np.ndarray
    world_from_local: np.ndarray = field(default_factory=lambda: np.eye(3))

    @classmethod
    def circumscribing(cls, vertices: np.ndarray, world_from_local: np.ndarray | None = None,
                       margin: float = 0.02, center=None, radii=None, rows: int = 64,
                       max_widening: float = 3.0) -> "Ellipsoid":
        """The automatic ellipsoid (module docstring); ``center`` / ``radii`` override either part."""
        rot = np.eye(3) if world_from_local is None else np.asarray(world_from_local, dtype=np.float64)
        local = vertices @ rot  # local_from_world = rot.T, applied to row vectors
        if center is None:
            center = rot @ (0.5 * (local.min(axis=0) + local.max(axis=0)))
        center = np.asarray(center, dtype=np.float64)
        if radii is None:
            d = (vertices - center) @ rot
            half = np.maximum(np.abs(d).max(axis=0), 1e-12)
            half = np.maximum(half, 0.01 * half.max())
            # normalised distance from the pole axis, and height, of every vertex
            rho2 = (d[:, 0] / half[0]) ** 2 + (d[:, 2] / half[2]) ** 2
            y = np.abs(d[:, 1])
            # pole radius: just above the model's top so the first ring is still at the model's height
            # (a ring above the model gets no destination from a search line in its own plane) ...
            theta0 = np.pi / (rows + 1)
            b = half[1] * (1.0 + min(margin, 0.5 * (1.0 / np.cos(theta0) - 1.0)))
            # ... but raised where that would need a sideways radius above `max_widening` half extents
            ok = rho2 < max_widening ** 2
            b = max(b, float((y[ok] / np.sqrt(1.0 - rho2[ok] / max_widening ** 2)).max()))
            # sideways radii: the smallest widening of the half extents that contains every vertex
            alpha = float(np.sqrt(rho2 / np.maximum(1.0 - (y / b) ** 2, 1e-12)).max())
            radii = np.array([half[0] * alpha, b, half[2] * alpha]) * (1.0 + margin)
            radii[1] = b * (1.0 + 1e-9)
        return cls(center, np.asarray(radii, dtype=np.float64), rot)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether each point ``(n, 3)`` lies inside (or on) the ellipsoid."""
        d = ((points - self.center) @ self.world_from_local) / self.radii
        return (d ** 2).sum(axis=1) <= 1.0 + 1e-9

    def to_dict(self) -> dict:
        return {"center": self.center.tolist(), "radii": self.radii.tolist(),
                "world_from_local": self.world_from_local.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "Ellipsoid":
        return cls(np.array(d["center"], dtype=np.float64), np.array(d["radii"], dtype=np.float64),
                   np.array(d["world_from_local"], dtype=np.float64))


def angles(rows: int, cols: int) -> tuple[np.ndarray, np.ndarray]:
    """Polar angles ``(rows,)`` of the rings and longitudes ``(cols,)`` of the columns."""
    theta = np.pi * (np.arange(rows) + 1) / (rows + 1)
    phi = 2 * np.pi * np.arange(cols) / cols
    return theta, phi


def unit_points(rows: int, cols: int, theta: np.ndarray | None = None) -> np.ndarray:
    """Lattice points ``(rows*cols+2, 3)`` on the unit sphere in the local frame (flat order); ``theta``
    ``(rows,)`` replaces the rings' even polar angles."""
    even, phi = angles(rows, cols)
    theta = even if theta is None else np.asarray(theta, dtype=np.float64)
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring = np.stack([st * np.cos(phi), np.broadcast_to(ct, (rows, cols)), st * np.sin(phi)], axis=-1)
    poles = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    return np.concatenate([ring.reshape(-1, 3), poles])


def ellipsoid_points(ellipsoid: Ellipsoid, rows: int, cols: int) -> np.ndarray:
    """The unfitted lattice ``(rows*cols+2, 3)`` on ``ellipsoid``, world coordinates."""
    local = unit_points(rows, cols) * ellipsoid.radii
    return local @ ellipsoid.world_from_local.T + ellipsoid.center


@lru_cache(maxsize=32)
def lattice_faces(rows: int, cols: int) -> np.ndarray:
    """Triangles ``(2*cols*rows, 3)`` of the lattice, outward winding (module docstring)."""
    r = np.arange(rows - 1)[:, None]
    c = np.arange(cols)[None, :]
    a = r * cols + c                  # (r, c)
    b = r * cols + (c + 1) % cols     # (r, c+1)
    d = (r + 1) * cols + c            # (r+1, c)
    e = (r + 1) * cols + (c + 1) % cols
    quads = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([b, e, d], -1).reshape(-1, 3)])
    north, south = rows * cols, rows * cols + 1
    cc = np.arange(cols)
    top = np.stack([np.full(cols, north), (cc + 1) % cols, cc], -1)
    last = (rows - 1) * cols
    bottom = np.stack([last + cc, last + (cc + 1) % cols, np.full(cols, south)], -1)
    faces = np.concatenate([top, quads, bottom]).astype(np.int64)
    faces.setflags(write=False)
    return faces


def lod_indices(rows: int, cols: int, level: int) -> tuple[np.ndarray, int, int]:
    """Level of detail (paper 5.2 (3)): the same fit on a coarser lattice, every ``level``-th ring
    (the last ring kept) and every ``level``-th point of a ring. Returns the flat indices of the
    points kept (poles last, in lattice order) and the coarse ``rows``, ``cols``."""
    rings = sorted(set(range(0, rows, level)) | {rows - 1})
    cs = list(range(0, cols, level))
    idx = np.array([r * cols + c for r in rings for c in cs] + [rows * cols, rows * cols + 1], dtype=np.int64)
    return idx, len(rings), len(cs)


@lru_cache(maxsize=32)
def lattice_edges(rows: int, cols: int) -> np.ndarray:
    """Unique undirected edges ``(e, 2)`` of the lattice graph."""
    f = lattice_faces(rows, cols)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    e = np.unique(e, axis=0)
    e.setflags(write=False)
    return e


def flat_index(rows: int, cols: int, index) -> int:
    """Flat point index from ``[row, col]``, ``"north"`` or ``"south"`` (validated)."""
    if isinstance(index, str):
        if index == "north":
            return rows * cols
        if index == "south":
            return rows * cols + 1
        raise MorphInputError(f"lattice index: expected [row, col], 'north' or 'south', got {index!r}")
    try:
        r, c = (int(x) for x in index)
    except (TypeError, ValueError):
        raise MorphInputError(f"lattice index: expected [row, col], 'north' or 'south', got {index!r}") from None
    if not (0 <= r < rows and 0 <= c < cols):
        raise MorphInputError(f"lattice index [{r}, {c}] is outside the {rows}x{cols} lattice")
    return r * cols + c


@lru_cache(maxsize=16)
def lattice_graph(rows: int, cols: int):
    """Adjacency (CSR) and uniform graph Laplacian of a lattice, built once per resolution."""
    from scipy.sparse import coo_matrix, diags

    edges = lattice_edges(rows, cols)
    n = rows * cols + 2
    a = coo_matrix((np.ones(2 * len(edges)), (np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]])),
                   shape=(n, n)).tocsr()
    return a, (diags(np.asarray(a.sum(axis=1)).ravel()) - a).tocsr()


def face_incidence(faces: np.ndarray, n: int):
    """Vertex-by-face incidence ``(n, m)`` of a triangle mesh as a sparse matrix of ones (row ``v``:
    the faces around ``v``; times per-face values, their sum at each vertex)."""
    from scipy.sparse import coo_matrix

    return coo_matrix((np.ones(faces.size), (faces.ravel(), np.repeat(np.arange(len(faces)), 3))),
                      shape=(n, len(faces))).tocsr()


def faces_touching(faces: np.ndarray, points: np.ndarray, n: int) -> np.ndarray:
    """The faces ``(k,)``, ascending, with a corner among ``points`` (indices, or a mask over the ``n``
    points): ``np.unique(face_incidence(faces, n)[points].indices)``, without SciPy's row slicing
    (0.06 ms for 16k faces, whatever the number of points; the slicing took 0.05-3 ms)."""
    mark = points if points.dtype == bool else np.zeros(n, dtype=bool)
    if points.dtype != bool:
        mark[points] = True
    return np.flatnonzero(mark[faces[:, 0]] | mark[faces[:, 1]] | mark[faces[:, 2]])


def vertex_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals ``(n, 3)`` of a triangle mesh."""
    tri = gather(points, faces)
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n = scatter_sum(faces.T.ravel(), np.tile(fn, (3, 1)), len(points))    # (corner 0 of every face first, ...)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(length > 0, length, 1.0)


@dataclass(frozen=True, eq=False)
class Lattice:
    """A fitted lattice: a frozen value shared by fit, refinement, morph and render.

    Per point ``(n,)`` / ``(n, k)`` with ``n = rows*cols + 2`` in flat order (module docstring):
    ``positions``, unit ``normals``, linear ``colors``, the hit's source ``uv`` (NaN where there is none),
    ``status`` (``STATUS_*``), ``color_case`` (``CASE_*``), the hit ``face`` (-1 if none) with
    barycentric weights ``bary``, the ``reference`` point of its search line, the hit's ``material``.
    """

    rows: int
    cols: int
    positions: np.ndarray
    normals: np.ndarray
    colors: np.ndarray
    uv: np.ndarray
    status: np.ndarray
    color_case: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    reference: np.ndarray
    material: np.ndarray
    ellipsoid: Ellipsoid
    meta: dict = field(default_factory=dict)

    ARRAYS = ("positions", "normals", "colors", "uv", "status", "color_case", "face", "bary",
              "reference", "material")

    @property
    def faces(self) -> np.ndarray:
        return lattice_faces(self.rows, self.cols)

    @property
    def n_points(self) -> int:
        return self.rows * self.cols + 2

    def grid(self, name: str = "positions") -> np.ndarray:
        """The ring part of a per-point array as ``(rows, cols, ...)`` (the poles are the last two)."""
        a = getattr(self, name)
        return a[: self.rows * self.cols].reshape(self.rows, self.cols, *a.shape[1:])

    def replace(self, **changes) -> "Lattice":
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d.update(changes)
        return Lattice(**d)
