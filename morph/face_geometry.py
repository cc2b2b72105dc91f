"""The flat triangles of a mesh or a spherical map, coordinate by coordinate, worked out once per shape.

The map's density flow (:func:`morph.spherical.equalise_density`) needs, on every iteration, the face
areas, the cotangent weights, the gradient of the Poisson solution and the step at which a face would
invert, all from the same triangles. Each of those took its own corner gather, edge vectors and cross
product on ``(m, 3)`` rows, where NumPy is slow (every column a strided view). :class:`FaceGeometry`
gathers each coordinate of each corner once into its own contiguous array and keeps the edges and the
normal for all of them (LeePerrySmith's 17.7k faces: face areas 1.1 -> 0.4 ms).

The arithmetic is that of the row-wise functions it replaces, operation by operation, so the results
are the same bit for bit (tested): :func:`dot` sums the three products in the order NumPy's
``einsum("ij,ij->i")`` sums them on (m, 3) rows, ``(x + z) + y``.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np


#: below this many faces the row-wise formulas are faster (fewer NumPy calls: 10 faces' least angles 26
#: against 49 us, 16k faces' 2.0 against 1.5 ms); their callers keep both, bit for bit the same
COLUMNS_FROM = 512


def dot(a: list, b: list) -> np.ndarray:
    """Dot products of vectors given as three columns each, summed ``(x + z) + y`` (module doc)."""
    return (a[0] * b[0] + a[2] * b[2]) + a[1] * b[1]


def cross(a: list, b: list) -> list:
    """Cross products of vectors given as three columns each (:func:`morph.spherical.cross`'s formula)."""
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def columns(x: np.ndarray) -> list:
    """The three coordinates of the rows of ``x (n, 3)``, each contiguous."""
    return [np.ascontiguousarray(x[:, c]) for c in range(3)]


def interior_cosines(p: list) -> list:
    """Cosines of the interior angles at corners 0, 1 and 2 ``[(m,)] * 3`` of triangles given by their
    corners' coordinates ``p[corner][coordinate] (m,)``, from the three edge vectors and their lengths
    taken once (corner ``i`` between edge ``i``, which leaves it, and edge ``i - 1`` reversed)."""
    edge = [[b - a for a, b in zip(p[i], p[(i + 1) % 3])] for i in range(3)]     # edge i leaves corner i
    length = [np.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]) for e in edge]
    return [-dot(edge[i], edge[i - 1]) / np.maximum(length[i] * length[i - 1], 1e-300) for i in range(3)]


class FaceGeometry:
    """The triangles ``f (m, 3)`` of the points ``v (n, 3)``: each corner's coordinates (``corners[k][c]``,
    ``(m,)`` each), the edges between corners (:meth:`edge`), the normal scaled by twice the area
    (``normal``: the cross product of the edges from corner 0 to corners 1 and 2) and its length
    (``area2``), each worked out once asked."""

    def __init__(self, v: np.ndarray, f: np.ndarray):
        self.index = [np.ascontiguousarray(f[:, k]) for k in range(3)]
        self.corners = self.gather(v)
        self._edges: dict = {}

    @cached_property
    def normal(self) -> list:
        return cross(self.edge(0, 1), self.edge(0, 2))

    @cached_property
    def area2(self) -> np.ndarray:
        n = self.normal
        return np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])

    def gather(self, x: np.ndarray) -> list:
        """Per corner ``k`` and coordinate ``c``, ``x[f[:, k], c]`` (``x (n, 3)``, per-point vectors)."""
        cols = columns(x)
        return [[np.take(col, index) for col in cols] for index in self.index]

    def edge(self, i: int, j: int) -> list:
        """The edge vectors from corner ``i`` to corner ``j``, as three columns."""
        e = self._edges.get((i, j))
        if e is None:
            e = self._edges[i, j] = [b - a for a, b in zip(self.corners[i], self.corners[j])]
        return e

    def interior_cosines(self) -> list:
        """Cosines of the interior angles at corners 0, 1 and 2 (:func:`interior_cosines`)."""
        return interior_cosines(self.corners)

    def areas(self) -> np.ndarray:
        """The faces' areas (:func:`morph.spherical.face_areas`)."""
        return 0.5 * self.area2

    def cotangents(self) -> list:
        """The cotangent of each corner's angle ``[(m,)] * 3`` (0 where a face has no area)."""
        d = np.maximum(self.area2, 1e-300)
        return [dot(self.edge(k, (k + 1) % 3), self.edge(k, (k + 2) % 3)) / d for k in range(3)]

    def gradient(self, values: np.ndarray) -> list:
        """The gradient, three columns of ``(m,)``, of the piecewise-linear function with ``values (n,)`` at
        the points, on each flat triangle."""
        a2 = np.maximum(self.area2, 1e-300)
        nu = [c / a2 for c in self.normal]
        g = [np.zeros(len(a2)) for _ in range(3)]
        for k in range(3):
            # (the edge opposite corner k, turned in the face's plane, times corner k's value)
            turned = cross(nu, self.edge((k + 1) % 3, (k + 2) % 3))
            value = np.take(values, self.index[k])
            g = [gc + value * tc for gc, tc in zip(g, turned)]
        return [gc / a2 for gc in g]

    def inversion_steps(self, vel: np.ndarray) -> np.ndarray:
        """Per face, the smallest ``t > 0`` at which the face of the points moved by ``t vel (n, 3)`` has
        zero signed area seen from the origin (``inf`` if none): the roots of ``A0 + A1 t + A2 t^2``."""
        p, u = self.corners, self.gather(vel)
        centre = [(p[0][c] + p[1][c]) + p[2][c] for c in range(3)]
        e1, e2 = self.edge(0, 1), self.edge(0, 2)
        d1 = [b - a for a, b in zip(u[0], u[1])]
        d2 = [b - a for a, b in zip(u[0], u[2])]
        a0 = dot(self.normal, centre)
        a1 = dot([x + y for x, y in zip(cross(e1, d2), cross(d1, e2))], centre)
        a2 = dot(cross(d1, d2), centre)
        t = np.full(len(a0), np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            disc = a1 * a1 - 4 * a2 * a0
            sq = np.sqrt(np.maximum(disc, 0))
            for r in ((-a1 - sq) / (2 * a2), (-a1 + sq) / (2 * a2)):
                ok = (disc >= 0) & (np.abs(a2) > 1e-300) & (r > 0)
                t = np.where(ok, np.minimum(t, r), t)
            lin = (np.abs(a2) <= 1e-300) & (a1 != 0)
            r = -a0 / a1
            t = np.where(lin & (r > 0), np.minimum(t, r), t)
        return t
