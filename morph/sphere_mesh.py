"""A closed genus-0 mesh made from a source, for the spherical map of :mod:`morph.refine`.

Real models are rarely one clean closed surface: faces collapse when seams are welded, two parts touch
along an edge (non-manifold), small extra bodies (eyes) float inside, and holes are left open (eye
sockets, a neck). :func:`sphere_mesh` repairs what a map onto the sphere needs and says what it did:

1. faces whose corners weld together are dropped;
2. faces are joined only across manifold edges (two faces, opposite orientation); where more faces meet
   at an edge, each body's own pair is joined again, the rest is cut open (this also separates
   vertices where two fans touch);
3. the body with the largest area is kept; the others are listed (their area is what the map misses,
   except where they plug a hole: :mod:`morph.hole_plugs`);
4. each hole (boundary loop) is closed by a fan around its centroid (corner 2 of each fan face).

The result is accepted only if it is one closed, manifold, genus-0 body (:func:`morph.spherical.is_sphere_like`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .mesh_io import connected_components
from .spherical import face_areas, is_sphere_like

#: the kept body must hold at least this share of the source's area
MIN_MAIN_SHARE = 0.9


@dataclass(frozen=True, eq=False)
class SphereMesh:
    """``vertices`` ``(n, 3)``, ``faces`` ``(m, 3)``, ``source_face`` ``(m,)`` (the source face each face is,
    -1 for a face that closes a hole), ``notes`` (what was repaired, in words), the share of the source's
    area in the bodies left out and their source faces ``left_out_faces``."""

    vertices: np.ndarray
    faces: np.ndarray
    source_face: np.ndarray
    notes: list = field(default_factory=list)
    left_out_area_share: float = 0.0
    left_out_faces: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def left_out_mask(self, source_faces: int) -> np.ndarray:
        """Per source face ``(source_faces,)``: whether it is on a body left out (``left_out_faces``)."""
        mask = np.zeros(source_faces, dtype=bool)
        mask[self.left_out_faces] = True
        return mask

    def map_faces(self, source_faces: int) -> np.ndarray:
        """Per source face ``(source_faces,)``: the face of this mesh that it is (-1 where it was left out)."""
        own = np.full(source_faces, -1, dtype=np.int64)
        own[self.source_face[self.source_face >= 0]] = np.flatnonzero(self.source_face >= 0)
        return own


def _components(n: int, pairs: np.ndarray) -> np.ndarray:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(g, directed=False)[1]


def _corner_vertices(m: int, glue: np.ndarray) -> np.ndarray:
    """New vertex id per corner ``(m, 3)``: the corners of one old vertex joined across the glued pairs
    ``glue`` ``(g, 2)`` of directed edges (index ``k * m + face`` for side ``k`` from corner ``k`` to
    ``k + 1``) that run opposite ways along one edge."""
    i, j = glue[:, 0], glue[:, 1]
    fi, ki, fj, kj = i % m, i // m, j % m, j // m
    start_i, end_i = fi * 3 + ki, fi * 3 + (ki + 1) % 3
    start_j, end_j = fj * 3 + kj, fj * 3 + (kj + 1) % 3
    pairs = np.concatenate([np.stack([start_i, end_j], 1), np.stack([end_i, start_j], 1)])
    return _components(3 * m, pairs).reshape(m, 3)


def _edge_faces(f: np.ndarray):
    """Directed edges ``(3m, 2)`` (side ``k`` of face ``i`` at ``k * m + i``), their face ``(3m,)`` and the
    key of their undirected edge ``(3m,)``."""
    d = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    face = np.tile(np.arange(len(f)), 3)
    n = int(f.max()) + 1
    key = np.minimum(d[:, 0], d[:, 1]) * n + np.maximum(d[:, 0], d[:, 1])
    return d, face, key


def _pair_around_edge(vertices, f, d, face, idx):
    """Directed-edge pairs to join at an edge shared by more than two faces: going round the edge from a face
    into the solid behind it (against its normal), the first face met that runs the other way is its
    partner (two bodies touching along an edge each get their own pair back)."""
    a, b = d[idx[0]]
    e = vertices[b] - vertices[a]
    e /= max(float(np.linalg.norm(e)), 1e-300)
    fwd = [int(i) for i in idx if d[i, 0] == a]
    bwd = [int(i) for i in idx if d[i, 0] != a]

    def wing(i):
        other = [k for k in f[face[i]] if k != a and k != b][0]
        w = vertices[other] - vertices[a]
        w -= e * (w @ e)
        return w / max(float(np.linalg.norm(w)), 1e-300)

    pairs, taken = [], set()
    for fa in fwd:
        u = wing(fa)
        v = np.cross(e, u)
        t = vertices[f[face[fa]]]
        n = np.cross(t[1] - t[0], t[2] - t[0])
        turn = -np.sign(n @ v) or 1.0           # the solid lies against the normal
        best, best_angle = None, np.inf
        for fb in bwd:
            if fb in taken:
                continue
            wb = wing(fb)
            ang = np.arctan2(turn * (wb @ v), wb @ u) % (2 * np.pi)
            if ang < best_angle:
                best, best_angle = fb, ang
        if best is not None:
            taken.add(best)
            pairs.append((fa, best))
    return pairs


def sphere_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[SphereMesh | None, str | None]:
    """The repaired mesh of the module doc, or ``(None, why not)``. ``vertices``/``faces`` are welded."""
    notes = []
    f_all = np.asarray(faces)
    keep = (f_all[:, 0] != f_all[:, 1]) & (f_all[:, 1] != f_all[:, 2]) & (f_all[:, 0] != f_all[:, 2])
    area_all = face_areas(vertices, f_all)
    if (~keep).any():
        notes.append(f"{int((~keep).sum())} collapsed faces dropped")
    src = np.flatnonzero(keep)
    f = f_all[src]
    if not len(f):
        return None, "no faces"
    d, face, key = _edge_faces(f)
    order = np.argsort(key, kind="stable")
    _, starts, counts = np.unique(key[order], return_index=True, return_counts=True)
    # an edge of two faces that run opposite ways along it is glued (in the order of the edges' keys)
    first, second = order[starts[counts == 2]], order[starts[counts == 2] + 1]
    manifold = d[first, 0] == d[second, 1]
    glue = np.stack([first[manifold], second[manifold]], axis=1).astype(np.int64).reshape(-1, 2)
    odd = [order[s0:s0 + c] for s0, c in zip(starts[counts > 2], counts[counts > 2])]
    corner = _corner_vertices(len(f), glue)
    if odd:
        extra = [pair for idx in odd for pair in _pair_around_edge(vertices, f, d, face, idx)]
        notes.append(f"{len(odd)} non-manifold edges split ({len(extra)} face pairs joined around them)")
        if extra:
            glue = np.concatenate([glue, np.array(extra, dtype=np.int64)])
            corner = _corner_vertices(len(f), glue)
    _, new_id = np.unique(corner.ravel(), return_inverse=True)
    nf = new_id.reshape(-1, 3)
    old_of_new = np.zeros(int(nf.max()) + 1, dtype=np.int64)
    old_of_new[nf.ravel()] = f.ravel()
    nv = vertices[old_of_new]
    # bodies: keep the largest
    fcomp = connected_components(nf, len(nv))
    area = area_all[src]
    body_area = np.bincount(fcomp, weights=area)
    main = int(np.argmax(body_area))
    share = float(body_area[main] / area_all.sum())
    if share < MIN_MAIN_SHARE:
        return None, f"{len(body_area)} bodies, the largest holds {100 * share:.1f}% of the area"
    if len(body_area) > 1:
        notes.append(f"{len(body_area) - 1} smaller bodies left out ({100 * (1 - share):.2f}% of the area)")
    sel = fcomp == main
    left_out = src[~sel]
    nf, src = nf[sel], src[sel]
    used, inv = np.unique(nf.ravel(), return_inverse=True)
    nf, nv = inv.reshape(-1, 3), nv[used]
    # holes: boundary half-edges (no twin), chained into loops and closed by fans
    dh = np.concatenate([nf[:, [0, 1]], nf[:, [1, 2]], nf[:, [2, 0]]])
    n = len(nv)
    fwd_key = np.sort(dh[:, 0] * n + dh[:, 1])
    rev_key = dh[:, 1] * n + dh[:, 0]
    twin = fwd_key[np.minimum(np.searchsorted(fwd_key, rev_key), len(fwd_key) - 1)] == rev_key
    bnd = dh[~twin]
    source_face = src.copy()
    if len(bnd):
        nxt = {}
        for a, b in bnd:
            if b in nxt:
                return None, "a hole whose rim touches itself"
            nxt[b] = a                     # the hole runs against the faces' orientation
        loops, seen = [], set()
        for startv in list(nxt):
            if startv in seen:
                continue
            loop, v0 = [], startv
            while v0 not in seen:
                seen.add(v0)
                loop.append(v0)
                v0 = nxt.get(v0)
                if v0 is None:
                    return None, "an open hole rim"
            loops.append(loop)
        new_f, new_v = [], []
        for loop in loops:
            c = n + len(new_v)
            new_v.append(nv[loop].mean(axis=0))
            for i in range(len(loop)):
                new_f.append((loop[i], loop[(i + 1) % len(loop)], c))
        nv = np.concatenate([nv, np.array(new_v)])
        nf = np.concatenate([nf, np.array(new_f, dtype=np.int64)])
        source_face = np.concatenate([source_face, np.full(len(new_f), -1, dtype=np.int64)])
        notes.append(f"{len(loops)} holes closed ({len(bnd)} boundary edges)")
    why = is_sphere_like(nf, len(nv))
    if why is not None:
        return None, why
    return SphereMesh(nv, nf, source_face, notes, 1.0 - share, left_out), None
