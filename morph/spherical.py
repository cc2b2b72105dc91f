"""Spherical parametrization of a closed genus-0 triangle mesh (the refinement's map, see
:mod:`morph.refine`).

Three steps, each a standard method, in NumPy/SciPy (the sparse systems by QDLDL's LDL^T, :func:`shifted_solver`):

1. **Conformalized mean-curvature flow** (Kazhdan, Solomon and Ben-Chen 2012, "Can mean-curvature flow
   be modified to be non-singular?"): ``(M_k + dt K_0) x_{k+1} = M_k x_k`` with the cotangent stiffness
   ``K_0`` of the input kept fixed and the lumped mass ``M_k`` of the current shape. Unlike plain mean
   curvature flow it does not pinch necks or limbs; a genus-0 surface flows to a round sphere and the
   flow is (nearly) conformal, so projecting it onto the sphere gives a map without folds.
2. **Mobius centring**: the conformal map is unique up to Mobius transformations; we take the one
   whose area-weighted centroid (by source area) is the sphere's centre, so that no region is squeezed
   toward one point (the normalisation of Praun & Hoppe 2003 and Baden, Crane and Kazhdan 2018).
3. **Density equalisation** (the diffusion cartogram of Gastner and Newman 2004, on the sphere as in
   Lyu, Choi et al. 2024): a conformal map shrinks limbs and cavities (the inside of a vase, the legs of
   a model) to tiny patches, which a lattice with even spacing on the sphere would miss. We move the
   sphere's vertices along the gradient of the solution of a Poisson problem for the log density
   ``log(weight / sphere area)`` (a Newton step of the equalising map, :func:`equalise_density`), so
   that each region's share of the sphere approaches its share of the (curvature-weighted) surface,
   with steps bounded so that no triangle inverts. The weight favours curved regions: more lattice
   points go where the detail is.

:func:`locate` finds, for points on the unit sphere, the source triangle and barycentric weights
(gnomonic projection onto the spherical triangles).

Limits: the input must be one closed, manifold, genus-0 body (:func:`is_sphere_like`); everything is
invariant under rotating, translating and scaling the input.
"""

from __future__ import annotations

import threading

import numpy as np

from . import face_geometry
from .face_geometry import FaceGeometry


#: largest cotangent weight of the flow (a sliver's near-infinite cotangent is cut here)
COT_CLIP = 20.0


def is_sphere_like(faces: np.ndarray, n_vertices: int) -> str | None:
    """``None`` if the (welded) mesh is one closed, manifold, genus-0 body, else why not, in words."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = faces
    if len(f) == 0:
        return "no faces"
    if ((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])).any():
        return "faces with repeated vertices"
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = directed[:, 0] * n_vertices + directed[:, 1]
    unique = sorted_unique(key)
    if len(unique) != len(key):
        return "non-manifold or inconsistently oriented edges"
    # (every edge's reverse is an edge: the reversed keys, as many and as distinct, are the same set)
    if not np.array_equal(np.sort(directed[:, 1] * n_vertices + directed[:, 0]), unique):
        return "boundary edges (open mesh)"
    used = sorted_unique(f)
    g = coo_matrix((np.ones(len(directed)), (directed[:, 0], directed[:, 1])), shape=(n_vertices, n_vertices))
    n_comp = connected_components(g.tocsr()[used][:, used], directed=False)[0]
    if n_comp != 1:
        return f"{n_comp} bodies"
    euler = len(used) - len(key) // 2 + len(f)
    if euler != 2:
        return f"genus {(2 - euler) // 2}"
    return None


def cot_stiffness(v: np.ndarray, f: np.ndarray, clip: float = 1e3, lo: float | None = None,
                  geometry: FaceGeometry | None = None):
    """Cotangent stiffness matrix ``K`` (positive semi-definite, rows sum to 0) and face areas. Filled in
    through the mesh's :class:`_StiffnessPattern` where it can be (the density flow builds it 30 times
    on the same faces: Duck's 2.0 -> 0.8 ms, LeePerrySmith's 6.5 -> 3.4 ms), else by SciPy.
    ``geometry``: ``FaceGeometry(v, f)``, where the caller has it."""
    from scipy.sparse import coo_matrix, csr_matrix, diags

    n = len(v)
    geometry = geometry or FaceGeometry(v, f)
    area2 = geometry.area2
    vals = []
    for cot in geometry.cotangents():      # the weight of the edge opposite corner k, once per direction
        w = 0.5 * np.clip(cot, -clip if lo is None else lo, clip)
        vals += [w, w]
    vals = np.concatenate(vals)
    pattern = _stiffness_pattern(f, n)
    data = pattern.values(vals) if pattern is not None else None
    if data is not None:
        return csr_matrix((data, pattern.indices, pattern.indptr), shape=(n, n)), 0.5 * area2
    rows, cols = _stiffness_entries(f)
    w = coo_matrix((vals, (rows, cols)), shape=(n, n)).tocsr()
    deg = np.asarray(w.sum(axis=1)).ravel()
    return (diags(deg) - w).tocsr(), 0.5 * area2


def _stiffness_entries(f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row and column of each of :func:`cot_stiffness`'s weights (corner ``k``'s edge, both ways)."""
    rows, cols = [], []
    for k in range(3):
        i, j = f[:, (k + 1) % 3], f[:, (k + 2) % 3]
        rows += [i, j]
        cols += [j, i]
    return np.concatenate(rows), np.concatenate(cols)


class _StiffnessPattern:
    """Where :func:`cot_stiffness`'s weights go on one mesh, so that its matrix is filled in directly
    with the values SciPy's ``diags(deg) - coo_matrix(w).tocsr()`` gives, bit for bit: each entry off
    the diagonal the sum of its edge's two weights (two, so the order does not matter), each diagonal
    entry its row's sum in column order (``np.add.reduceat``, as SciPy sums a row)."""

    def __init__(self, f: np.ndarray, n: int):
        rows, cols = _stiffness_entries(f)
        key, slot, count = np.unique(rows.astype(np.int64) * n + cols, return_inverse=True, return_counts=True)
        self.slot = slot.ravel()
        w_row, w_col = key // n, key % n
        self.w_indptr = np.searchsorted(w_row, np.arange(n + 1))
        # (at most two weights per entry, none on the diagonal, no empty row: else SciPy builds it)
        self.usable = bool((count <= 2).all() and (w_row != w_col).all() and (np.diff(self.w_indptr) > 0).all())
        all_row, all_col = np.concatenate([w_row, np.arange(n)]), np.concatenate([w_col, np.arange(n)])
        order = np.lexsort((all_col, all_row))
        self.indices = all_col[order].astype(np.int32)
        self.indptr = np.searchsorted(all_row[order], np.arange(n + 1)).astype(np.int32)
        at = np.empty(len(order), dtype=np.int64)
        at[order] = np.arange(len(order))
        self.off_diagonal, self.diagonal = at[:len(key)], at[len(key):]

    def values(self, vals: np.ndarray) -> np.ndarray | None:
        """The matrix's data from the weights ``vals``, or None where an entry is 0 (SciPy leaves those
        out, so its sparsity would differ)."""
        w = np.bincount(self.slot, weights=vals, minlength=len(self.off_diagonal))
        data = np.empty(len(self.off_diagonal) + len(self.diagonal))
        data[self.off_diagonal] = 0.0 - w
        data[self.diagonal] = np.add.reduceat(w, self.w_indptr[:-1])
        return data if (data != 0).all() else None


_PATTERN_CACHE: dict = {}


def _stiffness_pattern(f: np.ndarray, n: int) -> _StiffnessPattern | None:
    """The :class:`_StiffnessPattern` of ``f`` (cached for the last mesh asked), or None where unusable."""
    key = (n, f.shape, hash(f.tobytes()))
    hit = _PATTERN_CACHE.get(key)     # (one lookup: safe where threads share the cache)
    if hit is None:
        hit = _StiffnessPattern(f, n)
        _PATTERN_CACHE.clear()
        _PATTERN_CACHE[key] = hit
    return hit if hit.usable else None


class _Factor:
    """A sparse LDL^T factorisation (QDLDL, with its AMD ordering) that is refactored in place for a new
    matrix with the same pattern. The map solves 10 to 40 systems on one mesh's pattern (the flow's
    ``M + dt K_0``, the equalisation's ``K + eps M``): the ordering and the symbolic analysis are done once,
    and each later matrix costs only its numeric factorisation (a quarter of SuperLU's time on a 9k system)."""

    def __init__(self, upper):
        import qdldl

        self.key = _pattern_key(upper)
        self.ldl = qdldl.Solver(upper, upper=True)

    def refactor(self, upper):
        self.ldl.update(upper, upper=True)

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        if rhs.ndim == 1:
            return self.ldl.solve(rhs)
        return np.stack([self.ldl.solve(np.ascontiguousarray(rhs[:, j])) for j in range(rhs.shape[1])], axis=1)


def _pattern_key(upper) -> tuple:
    return upper.shape[0], upper.nnz, hash(upper.indptr.tobytes()), hash(upper.indices.tobytes())


_FACTORS = threading.local()     # each thread's last _Factor (threads fit meshes side by side)


def _solver(matrix):
    """A direct solver of a symmetric positive-definite sparse system: ``solve(rhs)`` for ``rhs (n,)`` or
    ``(n, k)``, valid until the next call on the same thread. The factorisation of the last pattern seen on
    this thread is refactored in place (:class:`_Factor`); a system QDLDL cannot factor (a zero pivot) goes
    to SuperLU in symmetric mode."""
    from scipy.sparse import triu

    upper = triu(matrix, format="csc")
    upper.sort_indices()
    return _factored(upper, lambda: matrix)


def shifted_solver(k, diagonal: np.ndarray, scale: float = 1.0):
    """:func:`_solver` of ``scale * k + diags(diagonal)`` (the flow's and the equalisation's systems), its
    upper triangle by :func:`shifted_upper`."""
    from scipy.sparse import diags

    upper = shifted_upper(k, diagonal, scale)
    if upper is None:
        return _solver(scale * k + diags(diagonal))
    return _factored(upper, lambda: scale * k + diags(diagonal))


def shifted_upper(k, diagonal: np.ndarray, scale: float = 1.0):
    """The upper triangle (CSC, sorted) of ``scale * k + diags(diagonal)`` for a symmetric CSR matrix ``k``,
    taken from ``k``'s rows directly, without SciPy's sum and ``triu`` (1.5 ms a system on
    LeePerrySmith's map): SciPy's matrix, bit for bit, entries that sum to 0 dropped as SciPy's sum
    drops them. None where a row of ``k`` has no diagonal entry."""
    from scipy.sparse import csc_matrix

    k = k if k.has_sorted_indices else k.sorted_indices()
    n = k.shape[0]
    rows = np.repeat(np.arange(n), np.diff(k.indptr))
    on_diagonal = np.flatnonzero(k.indices == rows)
    if len(on_diagonal) != n:
        return None
    values = k.data * scale if scale != 1.0 else k.data.copy()
    values[on_diagonal] = values[on_diagonal] + diagonal
    # (row i of the symmetric k, up to its diagonal, is column i of the upper triangle)
    keep = (k.indices <= rows) & (values != 0)
    indptr = np.concatenate([[0], np.cumsum(np.bincount(rows[keep], minlength=n))])
    return csc_matrix((values[keep], k.indices[keep], indptr), shape=(n, n))


def _factored(upper, matrix):
    """``solve`` of the system whose upper triangle is the CSC ``upper`` (sorted); ``matrix()``: the whole
    matrix, for SuperLU, where QDLDL cannot factor it."""
    factor = getattr(_FACTORS, "factor", None)
    try:
        if factor is not None and factor.key == _pattern_key(upper):
            factor.refactor(upper)
        else:
            factor = _FACTORS.factor = None     # (the old one freed before the new one is built)
            factor = _FACTORS.factor = _Factor(upper)
    except (RuntimeError, ValueError):
        _FACTORS.factor = None
        return _superlu(matrix())
    return factor.solve


def _superlu(matrix):
    from scipy.sparse.linalg import splu

    return splu(matrix.tocsc(), permc_spec="MMD_AT_PLUS_A", options={"SymmetricMode": True}).solve


def vertex_mass(f: np.ndarray, area: np.ndarray, n: int) -> np.ndarray:
    return np.bincount(f.ravel(), weights=np.repeat(area / 3.0, 3), minlength=n)


def face_areas(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    if len(f) >= face_geometry.COLUMNS_FROM:
        return FaceGeometry(v, f).areas()
    t = gather(v, f)
    return 0.5 * row_norm(cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]))


def normalise(x: np.ndarray) -> np.ndarray:
    """Rows of ``x`` scaled to unit length (zero rows stay zero). Column by column: the same sums and
    quotients as ``x / np.linalg.norm(x, axis=1, keepdims=True)``, bit for bit, 3.5 times faster on
    (n, 3) (a reduction along rows of 3 and a division by a broadcast column are slow in NumPy)."""
    x = np.asarray(x)
    columns = [x[:, k] for k in range(x.shape[1])]
    length = columns[0] * columns[0]
    for c in columns[1:]:
        length += c * c
    length = np.maximum(np.sqrt(length), 1e-300)
    out = np.empty_like(x, dtype=np.result_type(x, length))     # (in x's memory order, as x / length gives)
    for k, c in enumerate(columns):
        np.divide(c, length, out=out[:, k])
    return out


def row_norm(x: np.ndarray) -> np.ndarray:
    """Lengths of the vectors along the last axis of ``x (..., 3)``: ``np.linalg.norm(x, axis=-1)``, bit
    for bit (the same squares summed in the same order), without its temporaries."""
    x0, x1, x2 = x[..., 0], x[..., 1], x[..., 2]
    return np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)


def gather(a: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``a[index]`` for an integer ``index`` array (any shape) into the rows of ``a``: ``np.take``, the
    same values, 3 to 6 times faster than indexing on ``(n, 3)`` rows (NumPy's general index path copies
    row by row; 16k faces' corners of an ``(n, 3)`` array: 0.47 -> 0.07 ms). Not for boolean masks."""
    return np.take(a, index, axis=0)


def sorted_unique(x: np.ndarray) -> np.ndarray:
    """``np.unique(x)`` of an integer array (its distinct values, sorted), by one sort: NumPy 2's
    ``np.unique`` takes a hash path that is 10-20 times slower on 40k values (5.6 against 0.3 ms)."""
    s = np.sort(np.asarray(x).ravel())
    if len(s) < 2:
        return s
    keep = np.empty(len(s), dtype=bool)
    keep[0] = True
    np.not_equal(s[1:], s[:-1], out=keep[1:])
    return s[keep]


def interior_cosines(t: np.ndarray) -> list[np.ndarray]:
    """Cosines of the interior angles at corners 0, 1 and 2 ``[(m,)] * 3`` of triangles ``t (m, 3, 3)``,
    from the three edge vectors and their lengths taken once (corner ``i`` between edge ``i``, which
    leaves it, and edge ``i - 1`` reversed: the same products and sums, bit for bit, as from the two
    vectors out of each corner)."""
    if len(t) >= face_geometry.COLUMNS_FROM:
        return face_geometry.interior_cosines([[t[:, j, c] for c in range(3)] for j in range(3)])
    edge = [t[:, 1] - t[:, 0], t[:, 2] - t[:, 1], t[:, 0] - t[:, 2]]     # edge i leaves corner i
    length = [row_norm(e) for e in edge]
    return [-np.einsum("ij,ij->i", edge[i], edge[i - 1]) / np.maximum(length[i] * length[i - 1], 1e-300)
            for i in range(3)]


def corner_sum(t: np.ndarray) -> np.ndarray:
    """``t.sum(axis=-2)`` of triangles' corners ``t (..., 3, d)``, bit for bit (the same sums in the same
    order), without NumPy's slow reduction along an axis of three; ``/ 3`` gives ``t.mean(axis=-2)``."""
    return t[..., 0, :] + t[..., 1, :] + t[..., 2, :]


def dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(a * b).sum(axis=-1)`` of vectors ``(..., 3)``: the same sums in the same order, so the same
    values (NumPy's start from +0, so where all three products are -0 its sum is +0 and this one -0),
    without the slow reduction along an axis of three."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def dot_as_einsum(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.einsum("...d,...d->...", a, b)`` of vectors ``(..., 3)`` (broadcast), the same values: its sums
    are ``(a0 b0 + a2 b2) + a1 b1`` here (``"kd,kjd->kj"``, ``"cpjd,cpjd->cpj"``, ``"ved,ved->ve"``, bit for
    bit), so the choices made on them stay the same; half the time of einsum on arrays of more than two
    axes (on ``(k, 3)`` rows, the same)."""
    return (a[..., 0] * b[..., 0] + a[..., 2] * b[..., 2]) + a[..., 1] * b[..., 1]


def corner_min(x: np.ndarray) -> np.ndarray:
    """``x.min(axis=-1)`` of ``x (..., 3)``, the same values, without NumPy's slow reduction along an axis
    of three."""
    return np.minimum(np.minimum(x[..., 0], x[..., 1]), x[..., 2])


def corner_max(x: np.ndarray) -> np.ndarray:
    """``x.max(axis=-1)`` of ``x (..., 3)`` (as :func:`corner_min`)."""
    return np.maximum(np.maximum(x[..., 0], x[..., 1]), x[..., 2])


def scatter_sum(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """``out (n,)`` or ``(n, d)`` with ``values (k,)`` or ``(k, d)`` summed at ``index (k,)``: what
    ``np.add.at`` into zeros gives, bit for bit (the same sums in the same order), about 9 times faster
    (a ``np.bincount`` per column)."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim == 1:
        return np.bincount(index, weights=values, minlength=n)
    out = np.empty((n,) + values.shape[1:])
    for d in range(values.shape[1]):
        out[:, d] = np.bincount(index, weights=values[:, d], minlength=n)
    return out


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of two ``(n, 3)`` arrays: ``np.cross``'s formula, bit for bit, about 4
    times faster (it moves axes and copies; this works on the columns)."""
    shape = a.shape if a.shape == b.shape else np.broadcast_shapes(a.shape, b.shape)   # (slow on small arrays)
    out = np.empty(shape, dtype=np.result_type(a, b))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    np.subtract(a1 * b2, a2 * b1, out=out[..., 0])
    np.subtract(a2 * b0, a0 * b2, out=out[..., 1])
    np.subtract(a0 * b1, a1 * b0, out=out[..., 2])
    return out


def sphere_flips(s: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Faces of a map on the unit sphere that are folded (wound clockwise seen from outside)."""
    return sphere_flips_of(gather(s, f))


def sphere_flips_of(t: np.ndarray) -> np.ndarray:
    """:func:`sphere_flips` of triangles given by their corners on the sphere ``t (..., 3, 3)``: ``(...)``
    (for triangles whose corners are gathered already). The sign of ``cross(b - a, c - a) . (a + b + c)``,
    worked out on the coordinates' strided views without copying the corners out: the products and
    sums of :func:`cross` and of ``np.einsum("ij,ij->i", ...)`` (whose sum is ``(x0 + x2) + x1``, as
    :func:`dot_as_einsum`), bit for bit; 200k triangles 12.7 -> 9.3 ms, 18k 0.53 -> 0.31 ms."""
    a, b, c = ([t[..., k, d] for d in range(3)] for k in range(3))
    u = [b[d] - a[d] for d in range(3)]
    v = [c[d] - a[d] for d in range(3)]
    w = [a[d] + b[d] + c[d] for d in range(3)]
    x0 = (u[1] * v[2] - u[2] * v[1]) * w[0]
    x1 = (u[2] * v[0] - u[0] * v[2]) * w[1]
    x2 = (u[0] * v[1] - u[1] * v[0]) * w[2]
    return (x0 + x2) + x1 <= 0


def conformal_flow(v: np.ndarray, f: np.ndarray, steps: int = 10, dt: float = 0.2) -> np.ndarray:
    """Conformalized mean-curvature flow (module doc, step 1), ``steps`` implicit steps, then the central
    projection onto the unit sphere. ``dt`` is relative to a unit-area surface."""
    n = len(v)
    area = face_areas(v, f)
    x = (v - (vertex_mass(f, area, n)[:, None] * v).sum(0) / area.sum()) / np.sqrt(area.sum())
    # non-negative, bounded weights: slivers of low-poly models would make the flow unstable
    k0, _ = cot_stiffness(x, f, clip=COT_CLIP, lo=0.0)
    s = normalise(x)
    for _ in range(steps):
        area = face_areas(x, f)
        m = vertex_mass(f, area, n)
        x = shifted_solver(k0, m, dt)(m[:, None] * x)
        area = face_areas(x, f)
        m = vertex_mass(f, area, n)
        x = (x - (m[:, None] * x).sum(0) / m.sum()) / np.sqrt(area.sum())
        s = normalise(x)
    return s


def _mobius(s: np.ndarray, a: np.ndarray) -> np.ndarray:
    """The Mobius transformation of the unit sphere that sends the ball point ``a`` to the centre."""
    d = s - a
    num = (1 - a @ a) * d - np.einsum("ij,ij->i", d, d)[:, None] * a
    return normalise(num)


def mobius_centre(s: np.ndarray, f: np.ndarray, weight: np.ndarray, iterations: int = 30) -> np.ndarray:
    """Module doc, step 2: the Mobius image of ``s`` whose ``weight``-weighted face centroid is 0."""
    w = weight / weight.sum()
    for _ in range(iterations):
        c = (w[:, None] * normalise(corner_sum(gather(s, f)) / 3)).sum(0)
        if np.linalg.norm(c) < 1e-6:
            break
        s = _mobius(s, 0.5 * c)
    return s


def adjacency(f: np.ndarray, n: int):
    """Row-normalised vertex adjacency (the uniform neighbour mean) as a sparse matrix."""
    from scipy.sparse import coo_matrix, diags

    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    a = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    a = ((a + a.T) > 0).astype(np.float64)
    return (diags(1.0 / np.asarray(a.sum(axis=1)).ravel()) @ a).tocsr()


def csr_rows(matrix, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The entries' count per row ``(r,)`` and their column indices, row after row, of the rows ``rows``
    of a CSR matrix: ``np.diff(matrix[rows].indptr)`` and ``matrix[rows].indices``, without SciPy's row
    slicing (its overhead is most of the time on a few rows)."""
    start = matrix.indptr[rows]
    count = matrix.indptr[rows + 1] - start
    first = np.cumsum(count) - count            # (where each row starts in the output)
    return count, matrix.indices[np.repeat(start - first, count) + np.arange(count.sum())]


def dilate(adj, mask: np.ndarray, rings: int) -> np.ndarray:
    """``mask`` (per vertex) grown by ``rings`` rings of neighbours over the adjacency ``adj``."""
    mask = np.asarray(mask, dtype=bool)
    for _ in range(rings):
        mask = mask | ((adj @ mask.astype(np.float64)) > 0)
    return mask


def untangle(s: np.ndarray, f: np.ndarray, adj, allowed: np.ndarray, passes: int = 30):
    """Unfold the faces of the spherical map ``s`` folded beyond ``allowed`` by moving their corners (and,
    if needed, their neighbours) to their neighbours' mean; ``None`` if some stay folded."""
    return _untangle(s, f, adj, allowed, passes)[0]


def _untangle(s, f, adj, allowed, passes: int = 30, flips=None):
    """:func:`untangle`, and the folded faces of the map it returns (``sphere_flips``; ``flips``: those
    of ``s``, where known). After a pass only the faces around the moved corners are tested again."""
    from .lattice import faces_touching     # (lattice imports this module)

    s = s.copy()
    flips = sphere_flips(s, f) if flips is None else flips.copy()
    for p in range(passes):
        bad = flips & ~allowed
        if not bad.any():
            return s, flips
        mask = np.zeros(len(s), dtype=bool)
        mask[f[bad].ravel()] = True
        if p >= passes // 2:     # stubborn: relax a wider patch
            mask = dilate(adj, mask, 1)   # (the corners of a face are each other's neighbours)
        idx = np.flatnonzero(mask)
        s[idx] = normalise(adj[idx] @ s)
        near = faces_touching(f, mask, len(s))
        flips[near] = sphere_flips(s, f[near])
    return None, None


def _inversion_step(s, f, vel, n, geometry: FaceGeometry | None = None) -> np.ndarray:
    """Per vertex, the smallest step ``t > 0`` at which an incident face of ``s + t vel`` has zero
    signed area (``inf`` if none): :meth:`FaceGeometry.inversion_steps` per face, the least at each corner."""
    t = (geometry or FaceGeometry(s, f)).inversion_steps(vel)
    out = np.full(n, np.inf)
    np.minimum.at(out, f.ravel(), np.repeat(t, 3))
    return out


def log_density(a: np.ndarray, f: np.ndarray, w: np.ndarray, n: int) -> np.ndarray:
    """Per vertex ``(n,)``, ``log`` of (one-ring share of the weight ``w``) / (one-ring share of the
    sphere, whose face areas are ``a``)."""
    num = np.bincount(f.ravel(), weights=np.repeat(w, 3), minlength=n)
    den = np.bincount(f.ravel(), weights=np.repeat(a / a.sum(), 3), minlength=n)
    return np.log(np.maximum(num, 1e-300) / np.maximum(den, 1e-300))


def density_spread(s: np.ndarray, f: np.ndarray, weight: np.ndarray) -> float:
    """The 5-95% spread of the log density (:func:`log_density`) of the map ``s`` against ``weight``."""
    lo, hi = np.percentile(log_density(face_areas(s, f), f, weight / weight.sum(), len(s)), [5, 95])
    return float(hi - lo)


#: the equalisation stops once four iterations improved the density spread by less than this share.
#: (Its step is held back by the worst 0.5% of vertices: 0.01-0.02 in LeePerrySmith's later iterations,
#: where 95% of them allowed 0.3. Letting the worst 1-4% fold and untangling them equalised further in
#: as many or fewer iterations, LeePerrySmith's spread 2.6 -> 1.6-2.0 in 18-30, but each took longer,
#: the map 508 -> 857-956 ms, and the fits were worse, blub 3 -> 13-19 flipped at 2-4%. A step per vertex,
#: from its own faces' limit, breaks the flow's balance of area: LeePerrySmith's spread 2.0 -> 6.0 in 10
#: iterations.)
STALL = 0.03


def equalise_density(s: np.ndarray, f: np.ndarray, weight: np.ndarray, iterations: int = 30,
                     stages: int = 5, tol: float = 0.25) -> tuple[np.ndarray, dict]:
    """Module doc, step 3. Each iteration solves the Poisson problem ``Laplace psi = phi - mean(phi)``
    for the log density ``phi`` (a vertex's share of ``weight`` over its share of the sphere) on the
    current map and moves the vertices along ``grad psi``: to first order that changes the log area of
    every region by its excess, so compressed regions open up and stretched ones close (Moser's
    construction; a diffusion cartogram integrates the same flow). The target density goes from the
    map's own to ``weight`` over the first ``stages`` iterations (continuation). The step is one for
    all vertices: half the largest before all but the worst 0.5% of faces would invert (a face's signed
    area is quadratic in the step); faces it still folds are untangled locally, else the step is halved.
    Stops when the 5-95% spread of ``phi`` is below ``tol``, stalls (``STALL``) or no step is possible. Returns the map and
    ``{"iterations", "density_spread"}``; the map never has more folded faces than it started with."""
    n = len(s)
    w1 = np.log(np.maximum(weight / weight.sum(), 1e-300))
    a0 = face_areas(s, f)
    w0 = np.log(np.maximum(a0 / a0.sum(), 1e-300))
    adj = adjacency(f, n)
    it, spread, history = 0, np.inf, []
    folded = None     # (the folded faces of s, where known)
    for it in range(1, iterations + 1):
        t = min(1.0, it / stages)
        w = np.exp(t * w1 + (1 - t) * w0)
        geometry = FaceGeometry(s, f)       # (the triangles of this iteration's map, for all that follows)
        a = geometry.areas()
        phi = log_density(a, f, w / w.sum(), n)
        m = vertex_mass(f, a, n)
        lo, hi = np.percentile(phi, [5, 95])
        spread = float(hi - lo)
        history.append(spread)
        if it >= stages and (spread < tol or (it >= stages + 4 and history[-5] - spread < STALL * history[-5])):
            break
        k, _ = cot_stiffness(s, f, geometry=geometry)
        excess = phi - (m * phi).sum() / m.sum()
        psi = shifted_solver(k, 1e-8 * m)(-m * excess)
        # the faces' gradients times their areas, summed at their corners
        vel = np.stack([scatter_sum(f.ravel(), np.repeat(g * a, 3), n) for g in geometry.gradient(psi)], axis=1)
        vel /= np.maximum(3 * m, 1e-300)[:, None]
        vel -= np.einsum("ij,ij->i", vel, s)[:, None] * s          # tangent to the sphere
        folded_before = sphere_flips(s, f) if folded is None else folded
        limit = np.minimum(_inversion_step(s, f, vel, n, geometry), 1e30)
        step = min(1.0, 0.5 * float(np.percentile(limit, 0.5)))
        for _ in range(10):
            s_new, folded = _untangle(normalise(s + step * vel), f, adj, folded_before)
            if s_new is not None:
                break
            step *= 0.5
        else:
            break
        s = s_new
    return s, {"iterations": it, "density_spread": spread}


def _in_triangles(s, f, queries, cand):
    """For each query, the first candidate face ``cand (q, k)`` of the map ``s`` that contains it (central
    projection onto the face's plane) with its barycentrics, and whether one did; where none did, the
    first candidate (the nearest centre) with its barycentrics clamped. (:func:`_in_triangle` of every
    candidate, each query repeated.)"""
    q, k = cand.shape
    _, bary, inside = _in_triangle(s, f, np.repeat(queries, k, axis=0), cand.ravel())
    inside = inside.reshape(q, k)
    ok = inside.any(axis=1)
    pick = np.where(ok, np.argmax(inside, axis=1), 0)
    r = np.arange(q)
    return cand[r, pick], bary.reshape(q, k, 3)[r, pick], ok


def _in_triangle(s, f, queries, face):
    """Whether each query lies in its candidate face ``face (q,)`` of the map ``s`` (central projection
    onto the face's plane): ``(face, barycentrics, inside)``, the barycentrics clamped where not."""
    t = gather(s, gather(f, face))
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    e1, e2 = b - a, c - a
    nrm = cross(e1, e2)
    denom = np.einsum("qd,qd->q", nrm, queries)
    lam = np.einsum("qd,qd->q", nrm, a) / np.where(np.abs(denom) > 1e-300, denom, 1e-300)
    p = lam[:, None] * queries - a
    d00, d01, d11 = np.einsum("qd,qd->q", e1, e1), np.einsum("qd,qd->q", e1, e2), np.einsum("qd,qd->q", e2, e2)
    d20, d21 = np.einsum("qd,qd->q", p, e1), np.einsum("qd,qd->q", p, e2)
    det = np.maximum(d00 * d11 - d01 * d01, 1e-300)
    b1 = (d11 * d20 - d01 * d21) / det
    b2 = (d00 * d21 - d01 * d20) / det
    b0 = 1 - b1 - b2
    ok = (b0 >= -1e-9) & (b1 >= -1e-9) & (b2 >= -1e-9) & (denom > 0)
    c0, c1, c2 = np.clip(b0, 0, None), np.clip(b1, 0, None), np.clip(b2, 0, None)
    total = np.maximum(c0 + c1 + c2, 1e-300)
    return face, np.where(ok[:, None], np.stack([b0, b1, b2], -1), np.stack([c0 / total, c1 / total, c2 / total], -1)), ok


def _first_inside(s, f, queries, cand, first=None):
    """:func:`_in_triangles`, bit for bit, trying the candidates one column at a time on the queries
    no earlier column contains (most are in the first or second: fewer triangles are tested).
    ``first``: :func:`_in_triangle` of the first column, where it is known."""
    face, bary, ok = first if first is not None else _in_triangle(s, f, queries, cand[:, 0])   # (the fallback: the first, clamped)
    todo = np.flatnonzero(~ok)
    for j in range(1, cand.shape[1]):
        if not len(todo):
            break
        fc, bc, hit = _in_triangle(s, f, gather(queries, todo), cand[todo, j])
        idx = todo[hit]
        face[idx], bary[idx], ok[idx] = fc[hit], bc[hit], True
        todo = todo[~hit]
    return face, bary, ok


_ACROSS_CACHE: dict = {}


def face_across(f: np.ndarray) -> np.ndarray:
    """``(m, 3)``: for each face and corner ``k``, the face across the edge opposite ``k`` (-1 where that
    edge does not have exactly two faces). Cached for the last mesh asked."""
    key = (f.shape, hash(f.tobytes()))
    hit = _ACROSS_CACHE.get(key)     # (one lookup: safe where threads share the cache)
    if hit is not None:
        return hit
    m = len(f)
    a = np.concatenate([f[:, (k + 1) % 3] for k in range(3)])
    b = np.concatenate([f[:, (k + 2) % 3] for k in range(3)])
    edge = np.minimum(a, b).astype(np.int64) * (int(f.max()) + 1) + np.maximum(a, b)
    order = np.argsort(edge, kind="stable")
    across = np.full(3 * m, -1, dtype=np.int64)
    same = edge[order[:-1]] == edge[order[1:]]
    single = same & np.r_[True, ~same[:-1]] & np.r_[~same[1:], True]
    x, y = order[:-1][single], order[1:][single]
    across[x], across[y] = y % m, x % m
    out = across.reshape(3, m).T.copy()
    _ACROSS_CACHE.clear()
    _ACROSS_CACHE[key] = out
    return out


#: steps a point-location walk takes across edges before the query goes to the wider searches
WALK_STEPS = 24


def _walk(s: np.ndarray, f: np.ndarray, queries: np.ndarray, start: np.ndarray):
    """From the faces ``start``, step across the edge each query lies beyond (the most negative of its
    three side tests) until a face contains it: ``(face, found)``. On a one-to-one map this reaches the
    face containing the query in a few steps, even past a big face among many tiny ones."""
    across = face_across(f)
    face = start.copy()
    found = np.zeros(len(queries), dtype=bool)
    todo = np.arange(len(queries))
    for _ in range(WALK_STEPS):
        t = gather(s, gather(f, face[todo]))
        u = gather(queries, todo)
        side = np.stack([np.einsum("ij,ij->i", u, cross(t[:, (k + 1) % 3], t[:, (k + 2) % 3]))
                         for k in range(3)], axis=1)
        inside = (side >= 0).all(axis=1)
        found[todo[inside]] = True
        todo, side = todo[~inside], side[~inside]
        if not len(todo):
            break
        nxt = across[face[todo], np.argmin(side, axis=1)]
        ok = nxt >= 0
        face[todo[ok]] = nxt[ok]
        todo = todo[ok]
    return face, found


def centre_tree(s: np.ndarray, f: np.ndarray):
    """The search tree of the face centres of the spherical map ``s`` (for :func:`locate`)."""
    from scipy.spatial import cKDTree

    return cKDTree(normalise(corner_sum(gather(s, f)) / 3), balanced_tree=False, compact_nodes=False)


#: a hint face of :func:`locate` is taken where each barycentric of the query is larger than this: then no
#: other face of an unfolded map holds it (the faces' own test allows -1e-9)
HINT_MARGIN = 1e-6


def locate(s: np.ndarray, f: np.ndarray, queries: np.ndarray, k: int = 8, tree=None, hint=None):
    """Source face ``(q,)`` and barycentrics ``(q, 3)`` of unit vectors ``queries`` on the spherical map
    ``s`` (central projection onto the triangles whose centres are nearest, then onto every triangle for
    the few queries none of those contains; the nearest candidate is clamped where no face contains
    the query). ``tree``: :func:`centre_tree` of the map, where it is at hand, or a function that returns
    it (called only where a query is left for the search). ``hint (q,)``: a face
    per query to test first (-1: none), e.g. the face a ray from the centre hits; where it contains the
    query by more than ``HINT_MARGIN``, it is the answer: the search's (the one face of an unfolded map
    that holds the query), with its barycentrics."""
    q = len(queries)
    face = np.full(q, -1, dtype=np.int64)
    bary = np.zeros((q, 3))
    todo = np.arange(q)
    if hint is not None:     # (only inside by a margin: a query on an edge goes on to the search)
        fc, bc, ok = _in_triangle(s, f, queries, np.maximum(hint, 0))
        ok &= (hint >= 0) & (corner_min(bc) > HINT_MARGIN)
        face[ok], bary[ok] = fc[ok], bc[ok]
        todo = todo[~ok]
        if not len(todo):
            return face, bary
    tree = tree() if callable(tree) else tree if tree is not None else centre_tree(s, f)
    # most queries lie in the face of the nearest centre: that face alone first (the first candidate
    # of the k nearest, so the answer is the same)
    left = queries if len(todo) == q else gather(queries, todo)
    _, near = tree.query(left, k=1)
    fc, bc, ok = _in_triangle(s, f, left, np.atleast_1d(near))
    face[todo[ok]], bary[todo[ok]] = fc[ok], bc[ok]
    missed = (fc[~ok], bc[~ok], ok[~ok])      # (the first of the k nearest, where it is this one)
    todo = todo[~ok]
    for kk in (k, 0, 64, len(f)):
        if not len(todo):
            break
        if kk == 0:    # a walk from the nearest centre's face
            left = gather(queries, todo)
            _, near = tree.query(left, k=1)
            wf, hit = _walk(s, f, left, np.atleast_1d(near))
            if hit.any():
                fc, bc, ok = _in_triangle(s, f, gather(queries, todo[hit]), wf[hit])
                idx = todo[hit][ok]
                face[idx], bary[idx] = fc[ok], bc[ok]
                done = np.zeros(len(todo), dtype=bool)
                done[np.flatnonzero(hit)[ok]] = True
                todo = todo[~done]
            continue
        if kk < len(f):
            _, cand = tree.query(gather(queries, todo), k=min(kk, len(f)))
            cand = np.atleast_2d(cand)
        else:   # a big face beside many tiny ones is not among the nearest centres: try every face
            cand = np.broadcast_to(np.arange(len(f)), (len(todo), len(f)))
        chunk = max(1, 250_000 // cand.shape[1])
        got_face, got_bary, inside = [], [], []
        if kk == k and not (cand[:, 0] == missed[0]).all():
            missed = None
        for c0 in range(0, len(todo), chunk):
            if kk == k:
                first = None if missed is None else tuple(x[c0:c0 + chunk].copy() for x in missed)
                fc, bc, ok = _first_inside(s, f, gather(queries, todo[c0:c0 + chunk]), cand[c0:c0 + chunk], first)
            else:
                fc, bc, ok = _in_triangles(s, f, gather(queries, todo[c0:c0 + chunk]), cand[c0:c0 + chunk])
            got_face.append(fc)
            got_bary.append(bc)
            inside.append(ok)
        fc, bc, ok = np.concatenate(got_face), np.concatenate(got_bary), np.concatenate(inside)
        if kk == k:   # where no face contains a query (a folded neighbourhood): the nearest, clamped
            face[todo], bary[todo] = fc, bc
        face[todo[ok]], bary[todo[ok]] = fc[ok], bc[ok]
        todo = todo[~ok]
    return face, bary
