"""Edge flips: the paper's last future-work item (section 5), fewer classes from the same surface.

    flippable(V, F, pinned) -> Quads         interior edges that may flip, with their quads
    apply_flips(F, quads, which) -> F', flipped    flipped: (r, 2, 2) edge removed, edge added
    regular_flips(V, quads) -> which         toward the intrinsic Delaunay triangulation
    replay_flips(F, flipped) -> F'           the same flips on the input (warm starts, tests)
    discretize_flips(solve, vertices, faces, opts, ...) -> Result   the policy around a solve

Topology.  An edge (a, b) between faces f = (a, b, c) and g = (b, a, d) (consistent winding: the
edge is walked a -> b in f and b -> a in g) is replaced by (c, d): f becomes (c, a, d) and g
becomes (d, b, c), so both keep the winding of the quad a -> d -> b -> c and the mesh stays
consistently oriented; the face count, the vertex order and the boundary are unchanged.  A flip
is allowed only when

- the edge is interior and manifold (exactly two faces, walked in opposite directions): boundary
  edges and non-manifold configurations are never touched;
- none of a, b, c, d is pinned (the policy pins ``fixed`` vertices, every boundary vertex and
  unreferenced vertices);
- (c, d) is not already an edge (no duplicate edges; this also refuses vertices of valence 3);
- a and b keep at least 3 faces when interior (2 on the boundary);
- the surface keeps its shape: the dihedral angle across (a, b) and across (c, d), and the angle
  between every new face normal and both old ones, are at most ``max_dihedral`` degrees
  (``MAX_DIHEDRAL_DEG``).  The two triangulations of a quad bound a thin tetrahedron; the
  surface moves by at most its thickness, the distance between the two diagonals, which is
  measured (``Quads.thickness``) and held by the policy within ``MAX_THICKNESS`` times the
  tolerance;
- neither new face is a sliver (each keeps at least ``MIN_AREA_SHARE`` of the quad's area).

Flips applied together share no face, so every check above stays true of the result.

Policy (``discretize_flips``).  The run without flips comes first and is the answer to beat: a
set of flips is kept only when the certified result with its faces has fewer classes, reaches
the tolerance, and keeps the deviation from the *original* surface (the solve on flipped faces
is held to and measured against the input's faces, ``surface=``) and every face's normal
change (against the input faces it covers) within the limits of the run without flips.  Two
sets of flips, both deterministic functions of the mesh and the first result:

- regular: the edges the intrinsic Delaunay criterion flips (regularity on the surface), one
  round, most violated first (``regular_flips``);
- fitting: the flips whose two new faces, on the original surface, are clearly closer to the
  first result's classes than the two old faces (``fitting_flips``): flips that let faces join
  the classes the run found.

When the fitting set holds more than half as many flips as the regular one it is solved from
the start, then the regular set as a warm start from the first result (its classes, the new
faces) with the iterations left; otherwise the regular set, as a warm start and, when that did
not pay, from the start.  All within
``CANDIDATE_ITERATIONS`` of the first run's iterations; the solve from the start without the
snapshot restart and with twice the failed removals in its merge pass (``COLD_MERGE_TRIALS``).
Flips chosen to let one small class's faces fit the others (in the first result's geometry)
were measured and found nothing to flip (docs/flips.md): the faces of small classes sit where
the surface is curved, and the dihedral limit leaves them no flippable edge.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Callable, Optional

import numpy as np
from scipy.spatial import cKDTree

from .assign import ClassIndex
from .congruence import face_frames, outline_coords
from .mesh import face_normals, validate_mesh
from .result import CanonicalClass
from .solve import SurfaceProjector

#: the largest dihedral angle (degrees) across an edge that may flip, and between the old and new
#: face normals: the surface keeps its shape to this angle
MAX_DIHEDRAL_DEG = 6.0
#: where an edge flips, the surface moves by at most this fraction of the tolerance (the
#: distance between the quad's diagonals)
MAX_THICKNESS = 1.0
#: the candidates together get this share of the first run's outer iterations (what decides:
#: an iteration of a candidate costs about one of the first run, so a run with flips takes
#: about 1 + this share of the time without, plus the preparation)
CANDIDATE_ITERATIONS = 0.75
#: ... and at least this many (a small mesh's first run may take 20 iterations, a fraction of a
#: second: the candidates would have no room)
CANDIDATE_MIN_ITERATIONS = 30
#: the solve from the start tolerates this many times the failed class removals of the run
#: without flips (``merge_trials``) before its merge pass stops: within the same iterations it
#: can only end with fewer classes, and its iterations are bounded anyway
COLD_MERGE_TRIALS = 2
#: ... and uses at most this many times the first run's classes (at least 10 more): a candidate
#: pays only with fewer classes, and clustering alone, which the solve tries first up to
#: ``max_classes``, gives up sooner where it cannot pay (the same classes, in the same
#: iterations, on BubbleShell and spot; spot's candidate 22 % less CPU time)
COLD_MAX_CLASSES = 2
#: a guard: the candidates stop when the whole run has taken (1 + this share) of the first
#: run's time; a candidate it stops is never kept (see ``discretize_flips``)
TIME_SHARE = 1.5
#: ... and never before this many seconds after the first run: below it, a loaded machine's
#: jitter would stop candidates of a small mesh the iterations let finish
GUARD_MIN_SECONDS = 1.0
#: a flip fits the classes when its new faces' worst gap is at most this share of the old ones'
FIT_SHARE = 0.7
#: a new face keeps at least this share of its quad's area (no slivers)
MIN_AREA_SHARE = 0.05


@dataclass
class Quads:
    """The interior edges that may flip and their quads (q of them).

    face   : (q, 2) int64, faces f and g on either side of the edge
    corner : (q, 2) int64, the corner of f where the edge starts (a) and of g where it starts (b)
    abcd   : (q, 4) int64, a, b (the edge), c (opposite in f), d (opposite in g)
    dihedral  : (q,) float, angle (degrees) between the normals of f and g
    thickness : (q,) float, distance between the diagonals (a, b) and (c, d): how far the flip
                moves the surface
    """
    face: np.ndarray
    corner: np.ndarray
    abcd: np.ndarray
    dihedral: np.ndarray
    thickness: np.ndarray

    def __len__(self) -> int:
        return len(self.face)

    def subset(self, keep: np.ndarray) -> "Quads":
        return Quads(self.face[keep], self.corner[keep], self.abcd[keep], self.dihedral[keep],
                     self.thickness[keep])


def _angle(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip((u * v).sum(-1), -1.0, 1.0)))


def _segment_distance(p0, p1, q0, q1) -> np.ndarray:
    """(q,) distance between segments p0-p1 and q0-q1 (rows), by the clamped closest points."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e = (d1 * d1).sum(1), (d2 * d2).sum(1)
    b, c, f = (d1 * d2).sum(1), (d1 * r).sum(1), (d2 * r).sum(1)
    den = np.maximum(a * e - b * b, 1e-300)
    s = np.clip((b * f - c * e) / den, 0.0, 1.0)
    t = np.clip((b * s + f) / np.maximum(e, 1e-300), 0.0, 1.0)
    s = np.clip((b * t - c) / np.maximum(a, 1e-300), 0.0, 1.0)
    return np.linalg.norm(p0 + d1 * s[:, None] - q0 - d2 * t[:, None], axis=1)


def new_faces(abcd: np.ndarray) -> tuple:
    """The two faces that replace f = (a, b, c) and g = (b, a, d): (c, a, d) and (d, b, c)."""
    a, b, c, d = abcd.T
    return np.stack([c, a, d], 1), np.stack([d, b, c], 1)


def _edge_codes(F: np.ndarray, n: int) -> np.ndarray:
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    return np.unique(e[:, 0] * np.int64(n) + e[:, 1])


def flippable(V: np.ndarray, F: np.ndarray, pinned: np.ndarray,
              max_dihedral: float = MAX_DIHEDRAL_DEG) -> Quads:
    """The interior edges of (V (n,3), F (m,3)) that may flip under the rules of the module
    docstring (all but ``max_thickness``, which the caller applies), each once, in the order
    of their first face and corner.  pinned : (n,) bool, vertices a flip must not touch."""
    V = np.asarray(V, float)
    F = np.asarray(F, np.int64)
    n, m = len(V), len(F)
    he_a = F.reshape(-1)
    he_b = np.roll(F, -1, axis=1).reshape(-1)
    code = he_a * np.int64(n) + he_b             # directed half-edge a -> b
    rev = he_b * np.int64(n) + he_a
    order = np.argsort(code, kind="stable")
    sc = code[order]
    dup = np.zeros(3 * m, bool)                  # a directed half-edge used twice: non-manifold
    same = np.nonzero(sc[1:] == sc[:-1])[0]
    dup[order[same]] = dup[order[same + 1]] = True
    pos = np.searchsorted(sc, rev)
    pos = np.minimum(pos, 3 * m - 1)
    has_twin = sc[pos] == rev
    twin = np.where(has_twin, order[pos], -1)
    # each undirected edge once: from the half-edge with a < b; both half-edges single
    und = np.sort(np.stack([he_a, he_b], 1), axis=1)
    ucode = und[:, 0] * np.int64(n) + und[:, 1]
    ucount = np.bincount(np.unique(ucode, return_inverse=True)[1], minlength=0)
    uinv = np.unique(ucode, return_inverse=True)[1]
    manifold = ucount[uinv] == 2
    h = np.nonzero(has_twin & (he_a < he_b) & manifold & ~dup)[0]
    t = twin[h]
    h = h[~dup[t]]
    t = twin[h]
    f, k = h // 3, h % 3
    g, l_ = t // 3, t % 3
    a, b = F[f, k], F[f, (k + 1) % 3]
    c = F[f, (k + 2) % 3]
    d = F[g, (l_ + 2) % 3]
    abcd = np.stack([a, b, c, d], 1)
    ok = c != d
    ok &= ~pinned[abcd].any(1)
    # no duplicate edge: (c, d) must not exist yet
    edges = _edge_codes(F, n)
    cd = np.sort(np.stack([c, d], 1), axis=1)
    cdc = cd[:, 0] * np.int64(n) + cd[:, 1]
    at = np.minimum(np.searchsorted(edges, cdc), len(edges) - 1)
    ok &= edges[at] != cdc
    # a and b keep enough faces (interior vertices 3, boundary vertices 2, after the flip)
    valence = np.bincount(F.reshape(-1), minlength=n)
    bnd = np.zeros(n, bool)
    single = ~has_twin | dup
    bnd[he_a[single]] = bnd[he_b[single]] = True
    need = np.where(bnd, 3, 4)
    ok &= (valence[a] >= need[a]) & (valence[b] >= need[b])
    # shape: dihedral angles and normals, no slivers
    P = V[abcd]                                   # (q, 4, 3)
    nf = face_normals(V, F[f])
    ng = face_normals(V, F[g])
    f1, g1 = new_faces(abcd)
    n1, n2 = face_normals(V, f1), face_normals(V, g1)
    dih = _angle(nf, ng)
    ok &= dih <= max_dihedral
    ok &= _angle(n1, n2) <= max_dihedral
    for u in (n1, n2):
        for w in (nf, ng):
            ok &= _angle(u, w) <= max_dihedral
    quad_area = 0.5 * (np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)
                       + np.linalg.norm(np.cross(P[:, 0] - P[:, 1], P[:, 3] - P[:, 1]), axis=1))
    for tri in (f1, g1):
        tv = V[tri]
        area = 0.5 * np.linalg.norm(np.cross(tv[:, 1] - tv[:, 0], tv[:, 2] - tv[:, 0]), axis=1)
        ok &= area >= MIN_AREA_SHARE * quad_area
    thick = _segment_distance(P[:, 0], P[:, 1], P[:, 2], P[:, 3])
    keep = np.nonzero(ok)[0]
    return Quads(np.stack([f, g], 1)[keep], np.stack([k, l_], 1)[keep], abcd[keep],
                 dih[keep], thick[keep])


def independent(quads: Quads, priority: np.ndarray) -> np.ndarray:
    """Indices of quads that share no face, greedily by ``priority`` (highest first; ties by
    index), so they can flip together."""
    order = np.lexsort((np.arange(len(quads)), -np.asarray(priority, float)))
    used: set = set()
    out = []
    for i in order:
        f, g = (int(x) for x in quads.face[i])
        if f in used or g in used:
            continue
        used.add(f)
        used.add(g)
        out.append(int(i))
    return np.asarray(sorted(out), np.int64)


def apply_flips(F: np.ndarray, quads: Quads, which=None):
    """Flip the edges ``quads[which]`` (no two sharing a face).  Returns the new faces (m, 3)
    (faces f and g of each quad replaced in place) and the flipped edges (r, 2, 2): the edge
    removed (a, b) and the edge added (c, d)."""
    F2 = np.array(F, np.int64, copy=True)
    q = quads if which is None else quads.subset(np.asarray(which, np.int64))
    fg = q.face
    if len(np.unique(fg)) != fg.size:
        raise ValueError("flips applied together must not share a face")
    f1, g1 = new_faces(q.abcd)
    F2[fg[:, 0]] = f1
    F2[fg[:, 1]] = g1
    flipped = np.stack([q.abcd[:, :2], q.abcd[:, 2:]], 1)
    return F2, flipped


def replay_flips(F: np.ndarray, flipped) -> Optional[np.ndarray]:
    """The faces after flipping ``flipped`` ((r, 2, 2): edge removed, edge added) one after the
    other on F (m, 3), or None when one of them is not a flip of the faces it meets."""
    F2 = np.array(F, np.int64, copy=True)
    for (a, b), (c, d) in np.asarray(flipped, np.int64).reshape(-1, 2, 2):
        hit = []
        for x, y, z in ((a, b, c), (b, a, d)):
            rows = np.nonzero(((F2 == x) & (np.roll(F2, -1, 1) == y)).any(1))[0]
            if len(rows) != 1:
                return None
            f = int(rows[0])
            k = int(np.nonzero(F2[f] == x)[0][0])
            if F2[f, (k + 2) % 3] != z:
                return None
            hit.append(f)
        f1, g1 = new_faces(np.array([[a, b, c, d]]))
        F2[hit[0]], F2[hit[1]] = f1[0], g1[0]
    return F2


def carries_flips(initial) -> bool:
    """A previous Result whose faces are flipped (a warm start from it keeps its faces)."""
    fl = getattr(initial, "flipped", None)
    return fl is not None and len(np.asarray(fl).reshape(-1, 4)) > 0


def flipped_result_of(initial, F: np.ndarray) -> bool:
    """A previous Result whose faces are the flips of its ``flipped`` on the faces F: a result of
    this mesh with ``flips`` on."""
    if not carries_flips(initial):
        return False
    try:
        F1 = replay_flips(np.asarray(F, np.int64), initial.flipped)
        return F1 is not None and np.array_equal(F1, np.asarray(initial.faces))
    except (TypeError, ValueError, IndexError):
        return False


def delaunay_excess(V: np.ndarray, quads: Quads) -> np.ndarray:
    """(q,) degrees by which the angles opposite each edge (at c and d, on the surface) sum past
    180: positive where the intrinsic Delaunay criterion flips the edge."""
    P = V[quads.abcd]
    a, b, c, d = P[:, 0], P[:, 1], P[:, 2], P[:, 3]

    def angle(p, x, y):
        u, v = x - p, y - p
        cos = (u * v).sum(1) / np.maximum(np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1),
                                          1e-300)
        return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return angle(c, a, b) + angle(d, a, b) - 180.0


def fitting_flips(V0: np.ndarray, F0: np.ndarray, quads: Quads, base,
                  share: float = FIT_SHARE) -> np.ndarray:
    """Indices of the quads whose two new faces, on the original surface, fit the classes of
    ``base`` (a Result of (V0, F0)) better than the two old faces: the larger of the two smallest
    gaps at most ``share`` of the old one.  No two share a face; the largest relative gains
    first.

    Each old face's gap is computed once (a face is in up to three quads), and a new face's
    exact gap only where its lower bound, the RMS vertex distance sqrt(D / 3) to its
    least-squares nearest class, does not already rule the flip out: the same answer as the
    exact gaps of every face, at a fraction of the branch and bound."""
    rep = [c for c in base.classes if not c.custom]
    if not len(quads) or not rep:
        return np.zeros(0, np.int64)
    b = outline_coords(np.asarray([np.asarray(c.outline, float) for c in rep]))
    index = ClassIndex(b, bool(base.stats.get("oriented", False)))
    faces, inv = np.unique(quads.face.reshape(-1), return_inverse=True)
    g_face = index.smallest_gap(face_frames(V0[F0[faces]])[3])[1]
    old = g_face[inv.reshape(-1, 2)].max(1)
    alive = np.arange(len(quads))
    new = np.zeros(len(quads))
    for tri in new_faces(quads.abcd):
        a = face_frames(V0[tri[alive]])[3]
        lab, D, _ = index.nearest(a)
        low = np.sqrt(np.maximum(D, 0.0) / 3.0) * (1.0 - 1e-9)   # <= the exact gap
        maybe = low < share * old[alive]
        alive, a, lab = alive[maybe], a[maybe], lab[maybe]
        g = index.smallest_gap(a, hint=lab)[1]
        fits = g < share * old[alive]
        alive = alive[fits]
        new[alive] = np.maximum(new[alive], g[fits])
    good = alive
    if not len(good):
        return good
    gain = (old[good] - new[good]) / np.maximum(old[good], 1e-300)
    return good[independent(quads.subset(good), gain)]


def regular_flips(V: np.ndarray, quads: Quads) -> np.ndarray:
    """Indices of the quads to flip toward the intrinsic Delaunay triangulation (one round,
    most violated first, no two sharing a face): regularity on the surface."""
    ex = delaunay_excess(V, quads)
    bad = np.nonzero(ex > 1e-9)[0]
    if not len(bad):
        return bad
    return bad[independent(quads.subset(bad), ex[bad])]


def normal_change_from_original(V0: np.ndarray, F0: np.ndarray, X: np.ndarray, F1: np.ndarray,
                                pairs: np.ndarray) -> np.ndarray:
    """(m,) degrees: the angle between each face of F1 at X and the input faces it covers, the
    largest over its own input face and those of every flip it took part in (``pairs`` (r, 2):
    the faces f and g of each flip)."""
    n0 = face_normals(V0, F0)
    n1 = face_normals(X, F1)
    out = _angle(n1, n0)
    p = np.asarray(pairs, np.int64).reshape(-1, 2)
    for i, j in ((p[:, 0], p[:, 1]), (p[:, 1], p[:, 0])):
        np.maximum.at(out, i, _angle(n1[i], n0[j]))
    return out


def flip_pairs(F0: np.ndarray, F1: np.ndarray, flipped) -> np.ndarray:
    """(r, 2) the two faces (rows of F1) each flip of ``flipped`` produced: the faces of F1 that
    hold the added edge (flips whose added edge is not held by exactly two faces are left out)."""
    F1 = np.asarray(F1, np.int64)
    cd = np.sort(np.asarray(flipped, np.int64).reshape(-1, 2, 2)[:, 1], axis=1)
    if not len(cd) or not len(F1):
        return np.zeros((0, 2), np.int64)
    n = np.int64(max(int(F1.max()), int(cd.max())) + 1)
    e = np.sort(np.stack([F1, np.roll(F1, -1, 1)], 2).reshape(-1, 2), axis=1)
    code = e[:, 0] * n + e[:, 1]
    order = np.argsort(code, kind="stable")
    sc = code[order]
    want = cd[:, 0] * n + cd[:, 1]
    lo, hi = np.searchsorted(sc, want, "left"), np.searchsorted(sc, want, "right")
    two = hi - lo == 2
    rows = order[np.stack([lo[two], lo[two] + 1], 1)] // 3
    return np.sort(rows, axis=1).reshape(-1, 2)


# -- the policy ------------------------------------------------------------------------------

def _pinned(V0: np.ndarray, F0: np.ndarray, opts) -> np.ndarray:
    """(n,) bool: vertices no flip may touch: ``fixed`` (indices, or points snapped to the
    nearest vertex as the solve snaps them), every boundary vertex, unreferenced vertices."""
    n = len(V0)
    pinned = np.ones(n, bool)
    pinned[F0.reshape(-1)] = False
    fixed = list(opts.fixed)
    if fixed and isinstance(fixed[0], tuple):
        _, idx = cKDTree(V0).query(np.asarray(fixed, float))
        fixed = [int(i) for i in np.atleast_1d(idx) if 0 <= int(i) < n]
    pinned[np.asarray([i for i in fixed if 0 <= int(i) < n], np.int64)] = True
    he = np.sort(np.concatenate([F0[:, [0, 1]], F0[:, [1, 2]], F0[:, [2, 0]]]), axis=1)
    code = he[:, 0] * np.int64(n) + he[:, 1]
    u, cnt = np.unique(code, return_counts=True)
    b = u[cnt == 1]
    pinned[b // n] = pinned[b % n] = True
    return pinned


def on_original(r, V0: np.ndarray, F0: np.ndarray, flipped, proj=None):
    """The Result ``r`` of a solve on flipped faces, measured against the *original* surface
    (V0, F0): each vertex's deviation from it, each face's normal change against the input faces
    it covers, ``converged`` again with the deviation limit; ``flipped`` and ``stats.flips``
    set.  The gaps are the solve's certificate (they depend on the faces only)."""
    proj = proj if proj is not None else SurfaceProjector(V0, F0)
    X, F1 = np.asarray(r.vertices, float), np.asarray(r.faces, np.int64)
    d2, _, _ = proj.closest(X)
    dev = np.sqrt(np.maximum(d2, 0.0))
    used = np.zeros(len(V0), bool)
    used[F0.reshape(-1)] = True
    dev[~used] = 0.0
    nc = normal_change_from_original(V0, F0, X, F1, flip_pairs(F0, F1, flipped))
    s = dict(r.stats)
    pct = 100.0 / s["bbox_diagonal"]
    s.update({"max_deviation": float(dev.max()), "mean_deviation": float(dev[used].mean()),
              "max_deviation_percent": float(dev.max()) * pct,
              "mean_deviation_percent": float(dev[used].mean()) * pct,
              "max_normal_change_deg": float(nc.max()), "mean_normal_change_deg": float(nc.mean()),
              "flips": int(len(np.asarray(flipped).reshape(-1, 4)))})
    lim = s.get("max_deviation_limit")
    s["converged"] = bool(s["max_gap"] <= s["tolerance"] * (1 + 1e-9)
                          and (lim is None or s["max_deviation"] <= lim * (1 + 1e-9)))
    return replace(r, deviation=dev, stats=s,
                   flipped=np.asarray(flipped, np.int64).reshape(-1, 2, 2))


def _admissible(cand, base) -> bool:
    """A flipped result that may replace ``base``: certified at the tolerance, fewer classes
    (and no more one-off panels), deviation and normal change within the limits of the run
    without flips."""
    s, s0 = cand.stats, base.stats
    dev_ok = max(s0["deviation_target"], s0["max_deviation"]) * (1 + 1e-9)
    return bool(s["converged"] and s["classes"] < s0["classes"]
                and s["custom_panels"] <= s0["custom_panels"]
                and s["max_deviation"] <= dev_ok
                and s["max_normal_change_deg"] <= s0["normal_change_limit_deg"] + 1e-9)


def _warm_from(base, F1: np.ndarray):
    """A previous Result of the flipped faces for a warm start: the base result's vertices and
    classes, each face labelled with its nearest class there."""
    rep = [c for c in base.classes if not c.custom]
    classes = [CanonicalClass(id=i, outline=np.asarray(c.outline, float))
               for i, c in enumerate(rep)]
    b = outline_coords(np.asarray([c.outline for c in classes], float))
    a = face_frames(np.asarray(base.vertices, float)[F1])[3]
    labels = ClassIndex(b, bool(base.stats.get("oriented", False))).smallest_gap(a)[0]
    stats = {"tolerance": base.stats["tolerance"], "converged": False,
             "iterations": base.stats["iterations"]}
    return replace(base, faces=F1, labels=np.asarray(labels, np.int64), classes=classes,
                   stats=stats, flipped=None)


def _progress_after(progress, offset: int, what: str):
    if progress is None:
        return None
    return lambda p: progress(dict(p, iteration=p["iteration"] + offset,
                                   **{"pass": f"flips {what}: {p.get('pass', '')}"}))


def discretize_flips(solve: Callable, vertices, faces, opts, *, progress=None, cancel=None,
                     quads: str = "split", max_faces=None, initial=None):
    """The run with ``flips`` on (or a warm start from a flipped result), around ``solve`` (the
    pipeline's ``discretize``, called with ``flips`` off).

    A warm start from a flipped result keeps its faces: the flips are replayed on the input
    and the solve runs on them.  Otherwise the run without flips comes first; the candidates of
    the module docstring follow within ``CANDIDATE_ITERATIONS`` of the first run's iterations;
    the first candidate with the fewest classes that passes ``_admissible`` is kept, else the
    first result is returned with ``stats.flips`` 0.  The iterations decide; the time only
    guards (the whole run within 1 + ``TIME_SHARE`` of the first run's time): a candidate it
    stops is never kept."""
    off = replace(opts, flips=False)
    t0 = time.perf_counter()
    if initial is not None and "flips" not in (getattr(initial, "stats", None) or {}):
        # a result of a run without flips (the Flips toggle turned on): the run with flips, as
        # from the start; a warm start answers a step of a run with flips (the same faces)
        initial = None
    if carries_flips(initial):
        return _warm_flipped(solve, vertices, faces, opts, off, progress, cancel, quads,
                             max_faces, initial, t0)
    base = solve(vertices, faces, options=off, progress=progress, cancel=cancel, quads=quads,
                 max_faces=max_faces, initial=initial)
    t_base = time.perf_counter() - t0
    base.stats["options"] = opts.to_dict()
    none = replace(base, flipped=np.zeros((0, 2, 2), np.int64),
                   stats=dict(base.stats, flips=0))
    if initial is not None or not base.converged:
        return none   # a warm start answers a step (keeps its faces); flips only beat a result
    V0 = np.asarray(base.original_vertices, float)
    F0 = np.asarray(base.faces, np.int64)
    eps = float(base.stats["tolerance"])
    q = flippable(V0, F0, _pinned(V0, F0, opts))
    q = q.subset(q.thickness <= MAX_THICKNESS * eps)
    regular = regular_flips(V0, q)
    fitting = fitting_flips(V0, F0, q, base)
    # the solve from the start takes the flips that fit the classes when they are more than
    # half as many as the regular ones, and the warm start on the regular ones gets what it
    # leaves; else the warm start on the regular ones first, and the solve from the start on
    # them when that did not pay (module docstring)
    cold = fitting if len(fitting) > len(regular) / 2 else regular
    plan = [("cold", cold), ("warm", regular)] if cold is fitting else \
        [("warm", regular), ("cold", regular)]
    plan = [(w, which) for w, which in plan if len(which)]
    if not plan:
        return none
    proj = SurfaceProjector(V0, F0)
    budget = max(int(CANDIDATE_ITERATIONS * int(base.stats["iterations"])),
                 CANDIDATE_MIN_ITERATIONS)
    t_end = t0 + t_base + max(TIME_SHARE * t_base, GUARD_MIN_SECONDS)
    best, used, tried = None, 0, set()
    for what, which in plan:
        if what == "cold" and best is not None and np.array_equal(which, regular):
            break   # the warm start already paid with these flips
        left = min(budget - used, opts.max_iterations)
        limit = min(opts.time_limit - (time.perf_counter() - t0), t_end - time.perf_counter())
        if left < 1 or limit <= 0:
            break
        F1, flipped = apply_flips(F0, q, which)
        tried.update(int(i) for i in which)
        # the solve from the start without the snapshot restart (the same classes in fewer
        # iterations, docs/flips.md), with more failed removals in its merge pass and at most
        # COLD_MAX_CLASSES times the classes
        cand_opts = replace(off, max_iterations=left, time_limit=limit)
        if what == "cold":
            k = int(base.stats["classes"])
            cand_opts = replace(cand_opts, restarts=0,
                                merge_trials=COLD_MERGE_TRIALS * off.merge_trials,
                                max_classes=min(off.max_classes,
                                                max(COLD_MAX_CLASSES * k, k + 10)))
        t1 = time.perf_counter()
        r = solve(V0, F1, options=cand_opts, cancel=cancel, surface=F0,
                  progress=_progress_after(progress, int(base.stats["iterations"]) + used, what),
                  initial=_warm_from(base, F1) if what == "warm" else None)
        used += int(r.stats["iterations"])
        if time.perf_counter() - t1 >= limit:
            continue   # stopped by the time guard: not kept
        r = on_original(r, V0, F0, flipped, proj)
        if _admissible(r, base) and (best is None or r.stats["classes"] < best.stats["classes"]):
            best = r
    if best is None:
        none.stats["flips_tried"] = len(tried)
        return none
    flipped = best.flipped
    s = dict(best.stats, options=opts.to_dict(), seconds=time.perf_counter() - t0,
             classes_without_flips=int(base.stats["classes"]))
    repaired = validate_mesh(vertices, faces, quads=quads, max_faces=max_faces).warnings
    warnings = list(repaired) + list(best.warnings) + [
        f"flips: {len(flipped)} edges flipped (dihedral <= {MAX_DIHEDRAL_DEG:g} degrees, the "
        f"surface moved <= {MAX_THICKNESS:g}x the tolerance): {base.stats['classes']} -> "
        f"{best.stats['classes']} classes"]
    return replace(best, stats=s, warnings=warnings, original_vertices=V0)


def _warm_flipped(solve, vertices, faces, opts, off, progress, cancel, quads, max_faces,
                  initial, t0):
    """A warm start from a flipped result: its flips replayed on the validated input; when they
    do not replay (another mesh), solved from the start with a warning."""
    vm = validate_mesh(vertices, faces, quads=quads, max_faces=max_faces)
    V0, F0 = vm.vertices, vm.faces
    F1 = replay_flips(F0, initial.flipped)
    ok = F1 is not None and np.array_equal(F1, np.asarray(initial.faces))
    if not ok:
        r = discretize_flips(solve, vertices, faces, opts, progress=progress, cancel=cancel,
                             quads=quads, max_faces=max_faces, initial=None) if opts.flips else \
            solve(vertices, faces, options=off, progress=progress, cancel=cancel, quads=quads,
                  max_faces=max_faces)
        r.warnings.append("initial: the previous result's flipped faces are not of this mesh; "
                          "solved from the start")
        return r
    st = dict(getattr(initial, "stats", None) or {})
    if isinstance(st.get("options"), dict):
        st["options"] = dict(st["options"], flips=False)   # the inner solve runs with flips off
    view = replace(initial, stats=st, flipped=None)
    r = solve(V0, F1, options=off, progress=progress, cancel=cancel, initial=view, surface=F0)
    r = on_original(r, V0, F0, initial.flipped)
    r.stats["options"] = opts.to_dict()
    r.stats["seconds"] = time.perf_counter() - t0
    return replace(r, warnings=vm.warnings + list(r.warnings), original_vertices=V0)
