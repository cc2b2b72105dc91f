"""Stretch relaxation of a map onto the unit sphere (after Sander et al. 2001, "Texture mapping
progressive meshes", and Praun and Hoppe 2003, "Spherical parametrization and remeshing"): each vertex
in turn is moved within its star on the sphere to lower the stretch of the map between the sphere and
the surface, and never so far that a face of its star folds.

The L2 stretch of a face (the root mean square of the singular values of the map's Jacobian ``J`` from
the face's flat triangle on the sphere onto its triangle on the surface, the surface scaled to the
sphere's area) is ``sqrt(D / A_p)``, where ``D`` is the map's Dirichlet energy on the face and ``A_p``
its area on the sphere; that of the inverse map is ``sqrt(D A_p) / A_s``. The energy minimised is the
area-weighted sum of both squared, the inverse's ``INVERSE_WEIGHT`` times:
``E = sum A_s D / A_p + INVERSE_WEIGHT D A_p / A_s`` (a weighted symmetric Dirichlet energy, as in Smith
and Schaefer 2015, "Bijective parameterization with free boundaries"; Praun and Hoppe minimise the
first term alone). A face squeezed on the sphere has a large stretch (infinite as ``A_p`` goes to 0),
so the minimum gives every region of the surface its share of the sphere; the inverse's term is large
where a face is squeezed in one direction and drawn out in the other, so it keeps the map near
conformal. Praun and Hoppe's term alone left the lattice long thin triangles where legs join the
body (Triceratops 26 flipped, its 1st percentile of minimum angles 0.8 degrees; Male_Casual 191
flipped, normals 22 degrees); with ``INVERSE_WEIGHT`` 3: 0, 2.1 degrees; 41 flipped, 16 degrees
(one order of the embedding's collapses of equal edges: with others, Triceratops 4 or 13 flipped,
Male_Casual's normals 14.5-16).
Unlike the density flow of :func:`morph.spherical.equalise_density`, whose vertex velocities are
averages over a vertex's faces and so move a squeezed limb's tip hardly at all on a coarse mesh, this
opens a squeezed limb one star at a time: the progressive embedding (:mod:`morph.sphere_embed`) runs
it after each level. On a fine mesh each sweep only smooths (a squeeze spread over many stars takes
many sweeps), so it is the coarse-to-fine order that opens limbs.

Vertices move in independent sets (a colouring of the vertex graph, so that no face has two corners
moving at once), each along the negative gradient of its star's energy in the sphere's tangent plane,
by the best of a few step lengths (a fraction of its star's size) that lowers the energy and folds no
face. In formulas, for a face with corners ``p_k`` on the sphere, ``n = (p_1 - p_0) x (p_2 - p_0)``,
squared surface edge lengths ``l_k`` opposite corner ``k`` and weight ``W`` (its surface area, or the
curvature weight, scaled to a sum of ``4 pi``): ``E_f = W N / (2 |n| det(p_0, p_1, p_2)) +
INVERSE_WEIGHT N / (8 W)`` with ``N = sum_k l_k (p_{k+1} - p_k) . (p_{k+2} - p_k) = 8 A_p D`` (the
cotangent formula of ``D``; ``|n|^2`` would be the flat triangle's ``4 A_p^2``, ``|n| det`` is the same
for a small face and vanishes where the face's plane passes through the centre, i.e. where it folds
on the sphere, though its flat triangle is still large), infinite where ``det <= 0``.
"""

from __future__ import annotations

import numpy as np

from .spherical import cross, dot3, gather, normalise, row_norm, sorted_unique

#: the weight of the inverse map's stretch in the energy (module doc; with 1, 2, 3 and 4 Male_Casual's
#: flipped triangles are 88, 57, 41 and 36, its normals 16-16.5 degrees; with 5 Triceratops' Hausdorff
#: is 2.4% against 1.9%)
INVERSE_WEIGHT = 3.0

#: step lengths tried per move, as shares of the longest (module doc)
STEPS = (1.0, 0.5, 0.25, 0.125, 0.0625, 0.03125)


def colouring(f: np.ndarray, n: int) -> list[np.ndarray]:
    """Independent sets of vertices covering every vertex used by ``f`` (no two in a set share an edge):
    a greedy colouring, the vertices by falling degree (then index), each taking the least colour none
    of its coloured neighbours has. It depends on the mesh's connectivity alone, and it needs fewer
    sets than repeatedly taking the vertices whose random priority beats every uncoloured neighbour's,
    whose last sets held a few vertices each: Triceratops' embedding 281 -> 135 sets over its 28
    levels, its time 0.81 -> 0.70 of the session-18 embedding's (paired in one process), and its fit
    better too (Chamfer 0.056 -> 0.042%, Hausdorff 2.61 -> 1.80%, normals 7.78 -> 6.45 degrees;
    Male_Casual's normals 14.46 -> 12.85)."""
    # each vertex's neighbours, from the faces' edges both ways (one key per edge: faster than SciPy's
    # sparse sum, 9 ms a level on the synthetic dumbbell)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]).astype(np.int64)
    key = sorted_unique(np.concatenate([e[:, 0] * n + e[:, 1], e[:, 1] * n + e[:, 0]]))
    indptr = np.searchsorted(key // n, np.arange(n + 1))
    used = sorted_unique(f.ravel())
    degree = np.diff(indptr)
    order = used[np.lexsort((used, -degree[used]))].tolist()
    indices, indptr = (key % n).tolist(), indptr.tolist()
    colour = [-1] * n
    for v in order:
        taken = {colour[u] for u in indices[indptr[v]:indptr[v + 1]]}
        c = 0
        while c in taken:
            c += 1
        colour[v] = c
    colour = np.array(colour)
    return [np.flatnonzero(colour == k) for k in range(int(colour.max()) + 1)]


class StretchEnergy:
    """The stretch energy of maps of the faces ``f`` of the surface ``v`` (module doc)."""

    def __init__(self, v: np.ndarray, f: np.ndarray, weight: np.ndarray | None = None):
        self.f = f
        t = gather(v, f)
        self.l2 = np.stack([((t[:, (k + 2) % 3] - t[:, (k + 1) % 3]) ** 2).sum(axis=1) for k in range(3)], axis=1)
        area = 0.5 * np.linalg.norm(cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
        self.l2 /= area.sum() / (4 * np.pi)      # (so that a map preserving areas and angles has stretch 1)
        w = area if weight is None else weight
        self.w = 4 * np.pi * w / w.sum()

    def faces(self, s: np.ndarray) -> np.ndarray:
        """Energy per face of the map ``s`` (inf where folded on the sphere)."""
        p0, p1, p2 = s[self.f[:, 0]], s[self.f[:, 1]], s[self.f[:, 2]]
        return _star_energy(p0, p1, p2, cross(p1, p2), self.l2, self.w)[0]


class _Stars:
    """The faces around a set of vertices, each turned so that the set's vertex is its corner 0: ``faces``
    and ``owner`` (index into the set) per star face, ``b`` and ``c`` the indices of its other corners,
    ``l2`` its squared surface edges opposite corners 0, 1, 2 and ``w`` its weight."""

    def __init__(self, ids, f, energy, order, start):
        counts = start[ids + 1] - start[ids]
        corner = order[np.repeat(start[ids], counts) + np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)]
        self.ids, self.owner = ids, np.repeat(np.arange(len(ids)), counts)
        self.faces, k = corner // 3, corner % 3
        r = np.arange(len(corner))
        fk = f[self.faces]
        self.b, self.c = fk[r, (k + 1) % 3], fk[r, (k + 2) % 3]
        l2 = energy.l2[self.faces]
        self.l2 = np.stack([l2[r, k], l2[r, (k + 1) % 3], l2[r, (k + 2) % 3]], axis=1)
        self.w = energy.w[self.faces]
        self.counts = counts
        # (the owners of :func:`relax_stretch`'s trials: both directions, every step length)
        self.trial_owner = (self.owner[None] + len(ids) * np.arange(2 * len(STEPS))[:, None]).ravel()

    def sums(self, x):
        """Per vertex of the set, the sum of ``x`` (per star face, ``(m,)`` or ``(m, 3)``) over its star."""
        if x.ndim == 2:
            return np.stack([self.sums(x[:, d]) for d in range(x.shape[1])], axis=1)
        return np.bincount(self.owner, weights=x, minlength=len(self.ids))


def _star_energy(x, b, c, bc, l2, w):
    """Energy of star faces with corner 0 at ``x`` and corners 1, 2 at ``b``, ``c`` (``bc = b x c``); inf
    where the face is folded. Also returns ``(n, det, num)`` for the gradient. (``x`` may have leading
    axes more: several trial positions of every corner at once.)"""
    n = cross(b - x, c - x)
    det = dot3(x, bc)
    num = l2[:, 0] * dot3(b - x, c - x) + l2[:, 1] * dot3(c - b, x - b) + l2[:, 2] * dot3(x - c, b - c)
    q = row_norm(n) * det
    ok = q > 1e-300
    return np.where(ok, w * num / np.where(ok, 2 * q, 1.0) + INVERSE_WEIGHT * num / (8 * w), np.inf), (n, det, num)


def _star_gradient(x, b, c, bc, l2, w):
    """:func:`_star_energy` and its gradient by ``x`` per star face (where unfolded), and ``det(x, b, c)``."""
    e, (n, det, num) = _star_energy(x, b, c, bc, l2, w)
    length = np.maximum(row_norm(n), 1e-300)
    q = np.maximum(length * det, 1e-300)
    dnum = -l2[:, :1] * (b + c - 2 * x) + (l2[:, 1] - l2[:, 2])[:, None] * (c - b)
    dq = length[:, None] * bc + (det / length)[:, None] * cross(n, c - b)
    return e, (w / (2 * q))[:, None] * (dnum - (num / q)[:, None] * dq) + (INVERSE_WEIGHT / (8 * w))[:, None] * dnum, det


def relax_stretch(s: np.ndarray, f: np.ndarray, v: np.ndarray, sweeps: int = 5,
                  weight: np.ndarray | None = None) -> np.ndarray:
    """``sweeps`` sweeps of the stretch relaxation (module doc) of the map ``s`` (unit vectors, no face
    folded) of the mesh ``(v, f)``; ``weight``: per face, in place of the surface area (a wanted share of
    the sphere). Each moving vertex tries two directions, down the gradient (at most half its star's
    mean edge) and toward its neighbours' mean (at most all the way), each at ``STEPS`` shares of the
    longest step that folds no face of its star (its orientation, ``det(x, b, c)``, is linear in the
    moving corner ``x``, and scaling ``x`` back onto the sphere does not change its sign), and takes the
    lowest energy (or stays). Returns the new map; no face folds and the energy never rises."""
    s = s.copy()
    energy = StretchEnergy(v, f, weight)
    sets = colouring(f, len(s))
    corner_vertex = f.ravel()
    order = np.argsort(corner_vertex, kind="stable")
    start = np.searchsorted(corner_vertex[order], np.arange(len(s) + 1))
    stars = [_Stars(ids, f, energy, order, start) for ids in sets if len(ids)]
    shares = np.asarray(STEPS)
    for _ in range(sweeps):
        for st in stars:
            x0 = gather(s, st.ids)
            x = gather(x0, st.owner)
            b, c = gather(s, st.b), gather(s, st.c)
            bc = cross(b, c)
            e, gf, det = _star_gradient(x, b, c, bc, st.l2, st.w)
            g = st.sums(gf)
            g -= dot3(g, x0)[:, None] * x0
            mean = normalise(st.sums(b + c)) - x0
            mean -= dot3(mean, x0)[:, None] * x0
            reach = st.sums(row_norm(b - x) + row_norm(c - b) + row_norm(x - c)) / (3 * np.maximum(st.counts, 1))
            best_e, best_x = st.sums(e), x0.copy()
            trials, moving = [], []
            for direction, cap in ((-g, 0.5 * reach), (mean, None)):
                size = row_norm(direction)
                unit = direction / np.maximum(size, 1e-300)[:, None]
                rate = dot3(gather(unit, st.owner), bc)
                with np.errstate(divide="ignore", invalid="ignore"):
                    fold = np.where(rate < 0, -det / rate, np.inf)
                limit = np.full(len(st.ids), np.inf)
                np.minimum.at(limit, st.owner, fold)
                longest = np.minimum(size if cap is None else cap, 0.9 * limit)
                y = normalise((x0[None] + (shares[:, None] * longest[None])[..., None] * unit[None]).reshape(-1, 3))
                trials.append(y.reshape(len(STEPS), -1, 3))
                moving.append(size > 1e-300)
            # the energies of both directions' steps at once, then taken in order (the lowest wins)
            ys = np.concatenate(trials)
            eys = np.bincount(st.trial_owner, weights=_star_energy(np.take(ys, st.owner, axis=1), b, c, bc, st.l2, st.w)[0].ravel(),
                              minlength=ys.shape[0] * ys.shape[1]).reshape(ys.shape[:2])
            # (the first of the lowest, where it is below the star's energy now: as taking them in order)
            eys[:len(STEPS)][:, ~moving[0]] = np.inf
            eys[len(STEPS):][:, ~moving[1]] = np.inf
            k = np.argmin(eys, axis=0)
            cols = np.arange(len(k))
            better = eys[k, cols] < best_e
            best_x[better] = ys[k[better], cols[better]]
            s[st.ids] = best_x
    return s
