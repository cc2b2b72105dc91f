"""A one-to-one map of a closed genus-0 mesh onto the unit sphere that does not squeeze limbs: the
refinement's map where the conformal map (:func:`morph.spherical.
conformal_flow`) squeezes legs, horns and fingers to patches too small for double precision (a
conformal map shrinks a limb by a factor exponential in its length over its girth; on the quaternius
Triceratops and Male_Casual its smallest faces are 1e-18 and 1e-22 of the sphere, and no flow can
open what rounding has already merged).

The construction is the progressive-mesh embedding of Shapiro and Tal 1998 ("Polyhedron realization
for shape transformation") and Praun and Hoppe 2003 ("Spherical parametrization and remeshing"), with
their stretch optimisation after each level (:mod:`morph.sphere_stretch`):

1. **Simplify** by half-edge collapses (shortest edge first, in rounds of collapses that do not touch
   each other, each one legal by the link condition) down to a tetrahedron; the vertices that stay
   keep their places, so every level is a coarser version of the shape.
2. **Embed** the tetrahedron as a regular one on the sphere (with the mesh's winding).
3. **Undo the collapses**, one round (level) at a time, in reverse order. A vertex split puts the
   removed vertex back a small step from the vertex it was merged into, along the bisector of the
   wedge its faces came from (a valid star stays valid under a small enough split), then as far toward
   the mean of its neighbours as every face around the two stays counter-clockwise: the map is
   one-to-one at every step. A round's collapses touch no vertex twice, so its splits are independent
   and are placed together (:func:`_split_positions`: each gets what it would one at a time; the
   synthetic dumbbell's 9218 vertices, 44 levels: 3.6 -> 2.1 s with the simplification's edges keyed).
   After each level the map of that level is relaxed toward a low stretch (both ways) of its faces on
   the (coarse) shape (:func:`morph.sphere_stretch.relax_stretch`, ``LEVEL_SWEEPS`` sweeps, or
   ``COARSE_MESH_SWEEPS`` where the whole mesh is coarse): a level's
   faces are never tiny, so the relaxation is well resolved, and the next level starts from a balanced
   map.

On the quaternius Male_Casual (767 vertices after welding), the 1% of the surface area worst served by
the map has ``e^-3.7`` of its share of the sphere with 3 sweeps of the stretch relaxation a level
(``e^-3.1`` with its ``COARSE_MESH_SWEEPS``), against ``e^-14`` with the density flow of
:func:`morph.spherical.equalise_density` after each level (whose vertex velocities, averages over each
vertex's faces, hardly move a squeezed limb's tip on a coarse level).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .sphere_stretch import relax_stretch
from .spherical import cross, dot3, gather, normalise, row_norm, sorted_unique, sphere_flips

#: stretch relaxation sweeps after each level (1 or 6 fitted Male_Casual and Triceratops no better than 3,
#: measured with the map's stretch alone in the energy, before the inverse's term; see ``COARSE_MESH_SWEEPS``)
LEVEL_SWEEPS = 3
#: ... and this many after the levels of more than ``FINE_LEVEL`` vertices, whose splits only need a
#: local mend (the coarse levels set the balance): the synthetic dumbbell's refinement (9218 vertices,
#: 44 levels) 6.5 -> 5.1 s, Chamfer 0.025 -> 0.026%, normals 3.6 -> 3.7 degrees, still none flipped
FINE_SWEEPS = 1
FINE_LEVEL = 1000
#: ... but every level of a mesh of at most ``FINE_LEVEL`` vertices gets this many: there the last levels
#: are the map the lattice is placed through, and each sweep still lowers their energy by 0.1-0.3%
#: (Male_Casual's 461-767 vertex levels, sweeps 5 to 20). Over 5 turns of the lattice frame
#: (``benchmarks/bench_refine_spread.py``, medians, 3 sweeps -> 12): Male_Casual's normals 12.06 ->
#: 11.07 degrees (within its tier's 12 in 2 -> 4 of 5 turns), flipped 24 -> 13, angles >= 2 degrees
#: 0.977 -> 0.984; Triceratops' flipped 0 in all 5 still, normals 6.54 -> 7.47, Hausdorff 1.69 ->
#: 1.96%; the embedding 300 -> 990 ms on Male_Casual, 240 -> 760 on Triceratops (min of 3). With 20:
#: Male_Casual's normals 10.68, flipped 12, but a turn of Triceratops' frame left 1 flipped. All levels
#: at 12 on finer meshes as well: the thin-finned fish of ``benchmarks/bench_refine_synthetic.py`` kept
#: its conformal map's 4 flipped (its embedding's lattice did worse), so not there
COARSE_MESH_SWEEPS = 12


def _tetrahedron(f4: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Positions on the unit sphere of the 4 vertices ``ids`` of the 4 faces ``f4`` (a regular
    tetrahedron, mirrored if needed so that the faces wind counter-clockwise seen from outside)."""
    reg = normalise(np.array([[1.0, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]))
    pos = {int(i): reg[k] for k, i in enumerate(ids)}
    t = np.array([[pos[int(a)] for a in face] for face in f4])
    if (np.einsum("ij,ij->i", np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), t.sum(1)) < 0).all():
        pos[int(ids[0])], pos[int(ids[1])] = reg[1], reg[0]
    return np.array([pos[int(i)] for i in ids])


class _Round(NamedTuple):
    """One round of collapses of :func:`_simplify`, in the order they were made: the vertices removed
    ``removed (k,)`` and those they went into ``kept (k,)``; the faces whose corner was renamed
    ``renamed``, collapse after collapse and sorted within one, each collapse's index in ``renamed_by``;
    the two faces each collapse removed ``shared (k, 2)``, sorted."""

    removed: np.ndarray
    kept: np.ndarray
    renamed: np.ndarray
    renamed_by: np.ndarray
    shared: np.ndarray


def _simplify(f: np.ndarray, v: np.ndarray):
    """Half-edge collapses down to 4 vertices: ``(rounds, cur, alive_face)``, where each round is a
    :class:`_Round`, ``cur`` the faces with their corners renamed and ``alive_face`` the faces left.

    A round walks the edges shortest first and collapses each that is legal and touches no vertex an
    earlier collapse of the round touched (its two ends and their neighbours). An edge whose ends are
    untouched has the neighbours and faces it had when the round began (a collapse changes only its own
    vertices' and their neighbours'), so legality is worked out for all edges at once from the round's
    start (the link condition's two common neighbours by a sparse product) and only the walk itself is
    a loop (blub's 7106 vertices: 366 -> 151 ms, min of 5, against sets updated collapse by collapse)."""
    from scipy.sparse import csr_matrix

    n = len(v)
    cur = f.copy()
    alive_face = np.ones(len(f), dtype=bool)
    alive = n
    rounds = []
    while alive > 4:
        live = np.flatnonzero(alive_face)
        fa = cur[live]
        fe = np.concatenate([fa[:, [0, 1]], fa[:, [1, 2]], fa[:, [2, 0]]])
        keys = np.sort(np.minimum(fe[:, 0], fe[:, 1]) * n + np.maximum(fe[:, 0], fe[:, 1]))
        first = np.empty(len(keys), dtype=bool)
        first[0] = True
        np.not_equal(keys[1:], keys[:-1], out=first[1:])
        key = keys[first]                     # the distinct edges, as ``np.unique(..., axis=0)`` orders them
        faces_on = np.diff(np.append(np.flatnonzero(first), len(keys)))
        a, b = key // n, key % n
        # shortest first; lengths equal to 1e-6 (the many equal edges of a symmetric low-poly model) in
        # the order of their vertices, so that a copy whose lengths differ in the last bits (turned, or
        # on the fit's grid, :mod:`morph.fit_frame`, which rounds to 1e-9) collapses the same edges
        length = np.linalg.norm(v[a] - v[b], axis=1)
        order = np.lexsort((b, a, np.round(length / max(length.max(), 1e-300) * 1e6)))
        adj = csr_matrix((np.ones(2 * len(key)), (np.concatenate([a, b]), np.concatenate([b, a]))), shape=(n, n))
        degree = np.diff(adj.indptr)
        both = (adj @ adj).multiply(adj).tocsr()          # per edge, the neighbours its two ends share
        both.sort_indices()
        both_key = np.repeat(np.arange(n), np.diff(both.indptr)) * n + both.indices
        at = np.minimum(np.searchsorted(both_key, key), max(len(both_key) - 1, 0))
        common = np.where(both_key[at] == key, both.data[at], 0) if len(both_key) else np.zeros(len(key))
        # remove the vertex of lower degree into the other (keeps the stars rounder)
        low = degree[a] <= degree[b]
        rm, keep = np.where(low, a, b), np.where(low, b, a)
        after = degree[keep] + degree[rm] - 4              # the kept vertex's degree after the collapse
        legal = (common == 2) & (degree[rm] >= 3) & (after >= 3) & (faces_on == 2)
        walk = order[legal[order]]
        touched = bytearray(n)
        ptr, nbr = adj.indptr.tolist(), adj.indices.tolist()
        chosen = []
        for k, x, y, tetra in zip(walk.tolist(), a[walk].tolist(), b[walk].tolist(), (after[walk] == 3).tolist()):
            if alive <= 4:
                break
            if touched[x] or touched[y] or (alive == 5 and not tetra):
                continue
            for z in nbr[ptr[x]:ptr[x + 1]]:
                touched[z] = 1
            for z in nbr[ptr[y]:ptr[y + 1]]:
                touched[z] = 1
            chosen.append(k)
            alive -= 1
        if not chosen:
            raise ValueError("no legal edge collapse left")
        rm, keep = rm[chosen], keep[chosen]
        which = np.full(n, -1)
        which[rm] = np.arange(len(chosen))
        owner, face, tri = _faces_by_owner(which, fa, live)     # (a face holds at most one removed vertex)
        shared = (tri == keep[owner][:, None]).any(axis=1)
        alive_face[face[shared]] = False
        renamed, by = face[~shared], owner[~shared]
        _rename(cur, renamed, rm[by], keep[by])
        rounds.append(_Round(rm, keep, renamed.astype(np.int64), by, face[shared].astype(np.int64).reshape(-1, 2)))
    return rounds, cur, alive_face


def _faces_by_owner(which: np.ndarray, corners: np.ndarray, faces: np.ndarray):
    """The faces ``faces`` (their corners ``corners (m, 3)``) with a corner marked in ``which`` (its
    owner, or -1; at most one owner per face): ``(owner, face, corners)`` of those, by owner, then face."""
    w = which[corners]
    on = (w >= 0).any(axis=1)
    owner, face = w[on].max(axis=1), faces[on]
    o = np.lexsort((face, owner))
    return owner[o], face[o], corners[on][o]


def _rename(cur: np.ndarray, faces: np.ndarray, old: np.ndarray, new: np.ndarray) -> None:
    """In the rows ``faces`` of ``cur``, each one's corner ``old`` (per row) renamed ``new``."""
    corners = cur[faces]
    hit = corners == old[:, None]
    corners[hit] = new[np.nonzero(hit)[0]]
    cur[faces] = corners


def _ring_means(s: np.ndarray, ring: np.ndarray, of: np.ndarray, count: int) -> np.ndarray:
    """Per ring ``k < count`` of the vertex ids ``ring`` (``of``: each one's ring, ascending), the mean of
    their rows of ``s``, added one after the other (as ``s[ids].mean(0)`` adds them, bit for bit;
    ``np.add.reduceat`` does not)."""
    size = np.bincount(of, minlength=count)
    ids = np.zeros((count, size.max()), dtype=np.int64)
    ids[of, np.arange(len(of)) - np.repeat(np.cumsum(size) - size, size)] = ring
    x = gather(s, ids)
    total = x[:, 0].copy()
    for j in range(1, ids.shape[1]):
        more = size > j
        total[more] += x[more, j]
    return total / size[:, None]


def _angle(x, e1, e2) -> np.ndarray:
    """Angles in ``[0, 2 pi)`` of the rows ``x`` in the planes of the frames ``(e1, e2)``."""
    return np.arctan2(dot3(x, e2), dot3(x, e1)) % (2 * np.pi)


def _first_without_folds(s, rm, faces, owner, base, way, scale, tries: int):
    """For each split ``k`` (removed vertex ``rm[k]``, the faces ``faces[owner == k]`` around it), the
    first of the positions ``normalise(base + scale * way)``, ``scale`` halved after each try, that folds
    none of its faces, at most ``tries`` of them, tried for all splits at once: ``(found, positions)``."""
    found = np.zeros(len(rm), dtype=bool)
    pos = np.zeros((len(rm), 3))
    scale = scale.copy()
    active = np.arange(len(rm))
    for _ in range(tries):
        if not len(active):
            break
        x = normalise(base[active] + scale[active][:, None] * way[active])
        s[rm[active]] = x
        keep_faces = np.isin(owner, active)
        bad = np.zeros(len(rm), dtype=bool)
        bad[owner[keep_faces][sphere_flips(s, faces[keep_faces])]] = True
        ok = ~bad[active]
        found[active[ok]], pos[active[ok]] = True, x[ok]
        active = active[~ok]
        scale[active] *= 0.5
    return found, pos


def _split_positions(s, keep, rm, shared, renamed, goal, tri, owner):
    """Where the splits of one level put their removed vertices ``rm (k,)`` back beside ``keep (k,)``,
    all at once: a small step from ``keep`` along the bisector of the wedge its faces came from
    (``shared (k, 2, 3)``, the two faces the collapse removed; ``renamed (k, 3)``, a face it renamed, -1
    where none), halved until no face around ``rm`` folds (``tri``, owned by split ``owner``; valid for
    a small enough step, as ``keep``'s star is), then as far toward ``goal (k, 3)`` as they all stay wound
    counter-clockwise; ``None`` if a split finds no place. The splits of one level are independent (a
    round of collapses touches no vertex twice), so each gets what it would one at a time."""
    p = gather(s, keep)
    third = shared[(shared != keep[:, None, None]) & (shared != rm[:, None, None])].reshape(len(rm), 2)
    a, b = gather(s, third[:, 0]), gather(s, third[:, 1])
    e1 = a - dot3(a, p)[:, None] * p
    e1 /= np.maximum(row_norm(e1), 1e-300)[:, None]
    e2 = cross(p, e1)
    # only the faces around ``rm`` change with it: the others are tested once
    moving = (tri == rm[owner][:, None]).any(axis=1)
    if sphere_flips(s, tri[~moving]).any():
        return None
    tri, owner = tri[moving], owner[moving]
    tb = _angle(b, e1, e2)
    ref = 0.5 * tb
    has = np.flatnonzero(renamed[:, 0] >= 0)
    if len(has):
        r = renamed[has]
        others = r[(r != keep[has, None]) & (r != rm[has, None])].reshape(len(has), 2)
        ref[has] = _angle(0.5 * (gather(s, others[:, 0]) + gather(s, others[:, 1])) - p[has], e1[has], e2[has])
    mid = np.where((0 < ref) & (ref < tb), 0.5 * tb, 0.5 * (tb + 2 * np.pi))
    direction = np.cos(mid)[:, None] * e1 + np.sin(mid)[:, None] * e2
    reach = 0.5 * np.minimum(row_norm(a - p), row_norm(b - p))
    found, start = _first_without_folds(s, rm, tri, owner, p, direction, reach, 60)
    if not found.all():
        return None
    found, pos = _first_without_folds(s, rm, tri, owner, start, goal - start, np.ones(len(rm)), 20)
    return np.where(found[:, None], pos, start)


def progressive_embedding(v: np.ndarray, f: np.ndarray) -> np.ndarray | None:
    """Module doc: vertex positions ``(n, 3)`` on the unit sphere, one-to-one with the faces ``f`` of a
    closed genus-0 mesh, or ``None`` if the construction fails (it should not on such a mesh)."""
    n = len(v)
    try:
        rounds, cur, alive_face = _simplify(f, v)
    except ValueError:
        return None
    ids = sorted_unique(cur[alive_face])
    if len(ids) != 4 or alive_face.sum() != 4:
        return None
    s = np.zeros((n, 3))
    s[ids] = _tetrahedron(cur[alive_face], ids)
    level_sweeps = COARSE_MESH_SWEEPS if n <= FINE_LEVEL else LEVEL_SWEEPS
    which = np.full(n, -1)
    for r in reversed(rounds):
        # undo the round's collapses (the splits numbered from its last collapse to its first)
        k = len(r.removed)
        _rename(cur, r.renamed, r.kept[r.renamed_by], r.removed[r.renamed_by])
        alive_face[r.shared.ravel()] = True
        rm, keep = r.removed[::-1], r.kept[::-1]
        # each split's faces: those around its removed or kept vertex (a face has at most one split's)
        which[rm] = which[keep] = np.arange(k)
        live = np.flatnonzero(alive_face)
        owner, _, tri = _faces_by_owner(which, cur[live], live)
        which[rm] = which[keep] = -1
        # its ring: the corners of the faces around the removed vertex, but that vertex
        fan = (tri == rm[owner][:, None]).any(axis=1)
        key = sorted_unique(np.repeat(owner[fan], 3) * n + tri[fan].ravel())
        of, vertex = key // n, key % n
        inner = vertex != rm[of]
        goal = normalise(_ring_means(s, vertex[inner], of[inner], k))
        first = np.full((k, 3), -1)             # a face each renamed, its first (or -1)
        has = np.flatnonzero(np.bincount(r.renamed_by, minlength=k))
        first[has] = cur[r.renamed[np.searchsorted(r.renamed_by, has)]]
        # (all the level's splits at once: they are independent)
        pos = _split_positions(s, keep, rm, cur[r.shared[::-1]], first[::-1], goal, tri, owner)
        if pos is None:
            return None
        s[rm] = pos
        # relax this level's map toward a low stretch of its faces on the coarse shape
        fl = cur[alive_face]
        sub = sorted_unique(fl)
        remap = np.full(n, -1, dtype=np.int64)
        remap[sub] = np.arange(len(sub))
        fs = remap[fl]
        s[sub] = relax_stretch(s[sub], fs, v[sub], sweeps=level_sweeps if len(sub) <= FINE_LEVEL else FINE_SWEEPS)
    if sphere_flips(s, f).any():
        return None
    return s
