"""The global optimization of section 3.2 as one sparse SPD solve per iteration.

    min_X  E_g + alpha (E_c + E_v) + beta E_b          (X: (n, 3) vertex positions)

E_g  edge-vector matching to the placed canonical triangles: for every face and each of its edges
     (a, b), |X_b - X_a - (C_b - C_a)|^2.  This is the paper's area-weighted gradient matching written
     on edges (each term is a length^2, so the energy is scale-free).
E_c  the paper's closeness term: each face centroid to its closest point on the ORIGINAL surface,
     weighted by face area / mean area (GlobalSolver explains why springs to closest points are the
     paper's tangent-plane term at convergence).
E_v  the same at every vertex (ours): holding only centroids lets faces tilt about them (corrugation,
     engineering notes); holding vertices too keeps normals close to the original while vertices
     still slide along the surface.
E_b  boundary vertices to their closest point on the ORIGINAL boundary polylines (the paper's term).
Pinned vertices (boundary corners, user ``fixed``) are eliminated from the system.

The same solver serves planar polygon faces (3..8 sides, ``GlobalSolver(..., sides=)``): E_g on
every polygon edge (all n edge vectors of a face fix it up to a translation, so matching them to a
planar target pulls the face planar) and E_c at each polygon's vertex mean.

All weights are dimensionless and multiply length^2 terms, so the result does not depend on the
model's units or size.  Per-vertex weights ``vertex_weight`` let the caller raise the closeness of
vertices that drift too far (``max_deviation``).
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Optional

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from . import kernels as K
from .congruence import place, to_3d
from .mesh import boundary_loops, face_normals, faces_across_edges, polygon_half_edges, vertex_faces

try:  # LDL^T with numeric updates (qdldl wheels for Windows, macOS and Linux)
    import qdldl as _qdldl
except Exception:  # pragma: no cover - SuperLU then
    _qdldl = None


class _LDL:
    """QDLDL factor of an SPD matrix given by its upper triangle; ``update`` refactors new
    values of the same pattern (the symbolic analysis and ordering are kept)."""

    def __init__(self, upper):
        self._s = _qdldl.Solver(upper, upper=True)

    def update(self, upper) -> None:
        self._s.update(upper, upper=True)

    def solve(self, b: np.ndarray) -> np.ndarray:
        """Solves for the columns of b (n, k)."""
        b = np.asarray(b, float)
        return np.column_stack([self._s.solve(np.ascontiguousarray(b[:, k]))
                                for k in range(b.shape[1])])


#: the walk of a tracked query from its previous closest faces (``kernels.closest_walk_k``;
#: without the compiled kernels every query asks the k-d tree)
_WALK = K.compiled_or(None)(lambda *args: K.closest_walk_k(*args))


#: the last surface trees, solver operators and sparsity plan built (one of each kind), by the
#: bytes they were built from: a warm tolerance step builds them again for the same mesh (~10 ms
#: of a 0.06 s step on 1600 quads).  What they hold is never written (its arrays are read only).
_LAST: dict = {}


def _last(kind: str, key: bytes, build):
    hit = _LAST.get(kind)
    if hit is None or hit[0] != key:
        hit = _LAST[kind] = (key, build())
        for a in (hit[1].values() if isinstance(hit[1], dict) else hit[1]):
            if isinstance(a, np.ndarray):
                a.flags.writeable = False
    return hit[1]


def forget() -> None:
    """Forget the kept set-up (the next solve builds its own, as for a new mesh)."""
    _LAST.clear()


def _key(*arrays) -> bytes:
    """The digest of the arrays' shapes, types and bytes (what ``_last`` keeps with an entry;
    a copy of the bytes themselves would be a mesh's size again for every kind)."""
    h = hashlib.blake2b(repr([(a.shape, a.dtype.str) for a in arrays]).encode(), digest_size=32)
    for a in arrays:
        h.update(np.ascontiguousarray(a).data)
    return h.digest()


def _surface_trees(V, F):
    """The AABB trees of the surface (V, F) and of its boundary (libigl), the face normals, the
    boundary loops and their segments."""
    import igl  # libigl: AABB tree with exact point-triangle and point-segment distances
    tree = igl.AABB()
    tree.init(V, F)
    loops = boundary_loops(F, len(V))
    segs = []
    for lp in loops:
        if len(lp) >= 2:
            segs += [[lp[i], lp[(i + 1) % len(lp)]] for i in range(len(lp))]
    segments = np.asarray(segs, np.int64).reshape(-1, 2)
    btree = None
    if len(segments):
        btree = igl.AABB()
        btree.init(V, segments)
    return tree, face_normals(V, F), loops, segments, btree


class SurfaceProjector:
    """Closest points and normals on the original surface and on its boundary polylines.
    The AABB trees are built once (libigl)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.V = np.ascontiguousarray(vertices, dtype=np.float64)
        self.F = np.ascontiguousarray(faces, dtype=np.int64)
        self._mesh = _key(self.V, self.F)
        self.tree, self.fn, self.loops, self.segments, self.btree = _last(
            "surface", self._mesh, lambda: _surface_trees(self.V, self.F))
        self._tracks: dict = {}
        self._adj = None
        self._asked = None      # the last points the tree answered, and its answer

    #: a tracked query's walk gives up after this many face steps (the AABB tree answers)
    WALK_STEPS = 32

    def closest(self, P: np.ndarray, track: Optional[str] = None, exact: bool = False):
        """Closest points on the original surface.  Returns d2 (q,), points (q, 3) and the unit
        normals (q, 3) of the closest original triangles.

        Without ``track`` (every measurement that is reported or certified) the AABB tree gives
        the exact answer.  With ``track`` (a name for a set of points that move a little between
        calls: the vertices, the centroids of one outer iteration) and compiled kernels, each
        point walks from its previous closest face over the mesh (``kernels.closest_walk_k``),
        an order of magnitude cheaper; its answers are points of the surface, so the distances
        bound the exact ones from above, and equal them where the surface is smooth at the scale
        of the motion.  ``exact`` asks the tree and restarts the track there."""
        P = np.ascontiguousarray(P, dtype=np.float64)
        prev = self._tracks.get(track) if track is not None else None
        if _WALK is not None and prev is not None and len(prev) == len(P) and not exact:
            if self._adj is None:
                n = len(self.V)
                self._adj = _last("adjacency", self._mesh, lambda: vertex_faces(self.F, n) + (
                    faces_across_edges(self.F, n),))
            vf_ptr, vf_idx, TT = self._adj
            d2, C, fi, ok = _WALK(self.V, self.F, vf_ptr, vf_idx, TT, P, prev, self.WALK_STEPS)
            if not ok.all():
                bad = np.flatnonzero(~ok)
                d2[bad], fi[bad], C[bad] = self._tree_query(P[bad])
        else:
            d2, fi, C = self._tree_query(P)
        if track is not None:
            self._tracks[track] = np.ascontiguousarray(fi, dtype=np.int64)
        return d2, C, self.fn[fi]

    def _tree_query(self, P):
        """The AABB tree's exact answer; the same points asked again (a warm start's state is
        measured, then its first iteration starts its tracks there) are answered from the last
        answer."""
        last = self._asked
        if last is not None and last[0].shape == P.shape and np.array_equal(last[0], P):
            return tuple(a.copy() for a in last[1:])
        d2, fi, C = self.tree.squared_distance(self.V, self.F, P)
        out = (np.asarray(d2, float), np.asarray(fi, np.int64).reshape(-1), np.asarray(C, float))
        self._asked = (P.copy(),) + tuple(a.copy() for a in out)
        return out

    def closest_on_boundary(self, P: np.ndarray) -> np.ndarray:
        """(q, 3) closest points on the original boundary polylines (the paper's E_b foot point)."""
        P = np.ascontiguousarray(P, dtype=np.float64)
        _, _, C = self.btree.squared_distance(self.V, self.segments, P)
        return C


def corner_vertices(vertices: np.ndarray, loops: list, angle_deg: float = 30.0) -> np.ndarray:
    """Boundary vertices where the boundary polyline turns by more than ``angle_deg``."""
    out = []
    cos_t = np.cos(np.radians(angle_deg))
    for lp in loops:
        if len(lp) < 3:
            out += lp
            continue
        idx = np.asarray(lp)
        p = vertices[idx]
        d_in = p - np.roll(p, 1, axis=0)
        d_out = np.roll(p, -1, axis=0) - p
        d_in /= np.linalg.norm(d_in, axis=1, keepdims=True)
        d_out /= np.linalg.norm(d_out, axis=1, keepdims=True)
        out += idx[(d_in * d_out).sum(1) < cos_t].tolist()
    return np.asarray(sorted(set(out)), np.int64)


@dataclass
class SolveTerms:
    """Everything one global solve needs besides the targets."""
    free: np.ndarray            # (n,) bool, vertices that move
    boundary: np.ndarray        # (b,) int, non-pinned boundary vertices
    alpha: float                # closeness weight
    beta: float                 # boundary weight
    vertex_weight: np.ndarray   # (n,) per-vertex closeness multipliers
    face_weight: np.ndarray     # (m,) per-face matching weight (0 for custom panels)
    anchor_weight: Optional[np.ndarray] = None  # (n,) springs to the original vertex positions
    anchor: Optional[np.ndarray] = None         # (n, 3) the original vertex positions


def _compressed_np(major: np.ndarray, minor: np.ndarray, n_major: int, n_minor: int):
    """``_compressed`` by one sort of the keys (the reference of the compiled form)."""
    keys = major.astype(np.int64) * max(n_minor, 1) + minor
    ukeys, inv = np.unique(keys, return_inverse=True)
    ptr = np.zeros(n_major + 1, np.int32)
    np.cumsum(np.bincount(ukeys // max(n_minor, 1), minlength=n_major), out=ptr[1:])
    return inv.reshape(-1), (ukeys % max(n_minor, 1)).astype(np.int32), ptr, ukeys


@K.compiled_or(_compressed_np)
def _compressed(major: np.ndarray, minor: np.ndarray, n_major: int, n_minor: int):
    """The compressed pattern (CSC with columns as ``major``, or CSR with rows) of the entries
    (major, minor), duplicates summed: for every entry its position in the data array, the
    int32 minor indices and pointers, and the sorted keys major * n_minor + minor (compiled:
    ``kernels.compressed_k``, 10x faster than the sort at 2M entries)."""
    inv, idx, ptr = K.compressed_k(np.ascontiguousarray(major, np.int64),
                                   np.ascontiguousarray(minor, np.int64), int(n_major))
    ukeys = np.repeat(np.arange(n_major, dtype=np.int64), np.diff(ptr)) * max(n_minor, 1) + idx
    return inv, idx, ptr, ukeys


class GlobalSolver:
    """Assembles and solves the quadratic of the module docstring.

    The closeness and boundary terms are written as springs to the closest points on the original
    surface / boundary (recomputed every iteration) instead of to fixed tangent planes.  At a fixed
    point the spring force is normal to the surface, which is exactly the stationarity condition of
    the paper's point-to-plane terms, but the matrix no longer depends on the normals: it is the
    same for x, y and z and constant between changes of weights, so it is factored once and every
    iteration costs three triangular solves (the "keep the matrix, move the change into the
    right-hand side" of the engineering notes).
    """

    def __init__(self, n_vertices: int, faces: np.ndarray, original_areas: np.ndarray,
                 sides: Optional[np.ndarray] = None):
        """faces (m, 3) triangles, or with ``sides`` (m,) polygons (m, 8) padded with -1."""
        faces = np.asarray(faces, np.int64)
        m = len(faces)
        #: the corner each half-edge starts from (polygons: to pick the target edge
        #: T_{i+1} - T_i; None for triangles, whose target edges are one roll)
        self.corner = None
        if sides is None:
            he = np.stack([faces.reshape(-1), np.roll(faces, -1, axis=1).reshape(-1)], 1)
            self._setup(n_vertices, faces, np.full(m, 3, np.int64), he,
                        np.repeat(np.arange(m), 3), original_areas)
            return
        sides = np.asarray(sides, np.int64)
        he, hf = polygon_half_edges(faces, sides)
        self._setup(n_vertices, faces, sides, np.asarray(he, np.int64), np.asarray(hf, np.int64),
                    original_areas)
        k = faces.shape[1]
        valid = np.arange(k)[None, :] < sides[:, None]
        self.corner = np.broadcast_to(np.arange(k), faces.shape)[valid]
        # the rows of the target corners (m * k, 3) each half-edge runs from and to
        self._t_from = self.hf * k + self.corner
        self._t_to = self.hf * k + (self.corner + 1) % sides[self.hf]

    def _setup(self, n_vertices: int, faces: np.ndarray, sides: np.ndarray, he: np.ndarray,
               hf: np.ndarray, original_areas: np.ndarray) -> None:
        """The operators of any face model: faces (m, K) padded with -1 past ``sides``; the
        half-edges he (h, 2) (from, to) with their faces hf (h,)."""
        self.n = n_vertices
        self.faces = faces
        self.sides = sides
        self.he, self.hf = he, hf
        self._mesh = _key(np.int64(n_vertices), faces, sides, he)
        self.G, self.Cavg = _last("operators", self._mesh, self._operators)
        self.area_w = original_areas / max(float(original_areas.mean()), 1e-300)
        #: factor with SuperLU even where qdldl is installed (the tests compare the two)
        self.use_superlu = False
        self._key = None          # the terms factored last
        self._plan_key = None     # the free vertices the pattern was made for
        self._skey = None         # the face weights and alpha the off-diagonal part holds
        self._lu = None
        self._ldl = None
        self.factorizations = 0

    def _operators(self):
        """G (h, n): the edge vector of every half-edge; Cavg (m, n): every face's vertex mean."""
        n, faces, sides, he = self.n, self.faces, self.sides, self.he
        h, m = len(he), len(faces)
        rows = np.repeat(np.arange(h), 2)
        vals = np.tile([-1.0, 1.0], h)
        G = sp.csr_matrix((vals, (rows, he.reshape(-1))), shape=(h, n))
        valid = np.arange(faces.shape[1])[None, :] < sides[:, None]
        cf = np.broadcast_to(np.arange(m)[:, None], faces.shape)[valid]
        return G, sp.csr_matrix((1.0 / sides[cf], (cf, faces[valid])), shape=(m, n))

    def _plan(self, free: np.ndarray) -> None:
        self.__dict__.update(_last("plan", self._mesh + free.tobytes(), lambda: self._pattern(free)))
        self._plan_key = free.tobytes()
        self._ldl = self._up = self._Afc = self._skey = None   # all values anew

    def _pattern(self, free: np.ndarray) -> dict:
        """The sparsity pattern of the system restricted to the free vertices, and where every
        term lands in it, so that new weights are assembled by one weighted ``bincount``.

        Terms: per half-edge (i, j) with its face's matching weight, +w at (i, i) and (j, j),
        -w at (i, j) and (j, i); per face, its centroid closeness weight / sides^2 at every
        (u, v) of its vertices; a zero at every diagonal entry, so the diagonal can always be
        written."""
        n, F, sides = self.n, self.faces, self.sides
        m, K = F.shape
        fa, fb, hf = self.he[:, 0], self.he[:, 1], self.hf
        h = len(hf)
        # (u, v) over the pairs of corners of each face, weight 1 / sides^2 (the vertex mean)
        pu, pv = np.meshgrid(np.arange(K), np.arange(K), indexing="ij")
        ok = (pu.reshape(1, -1) < sides[:, None]) & (pv.reshape(1, -1) < sides[:, None])
        pf = np.broadcast_to(np.arange(m)[:, None], ok.shape)[ok]
        fu = F[:, pu.reshape(-1)][ok]
        fv = F[:, pv.reshape(-1)][ok]
        rows = np.concatenate([fa, fb, fa, fb, fu, np.arange(n)])
        cols = np.concatenate([fa, fb, fb, fa, fv, np.arange(n)])
        coef = np.concatenate([np.ones(2 * h), -np.ones(2 * h), 1.0 / sides[pf] ** 2.0,
                               np.zeros(n)])
        # into the weights [face weight (m), centroid closeness weight (m), 0]
        src = np.concatenate([hf, hf, hf, hf, m + pf, np.full(n, 2 * m)])
        nf = int(free.sum())
        nn_ = n - nf
        fidx = np.cumsum(free) - 1
        nidx = np.cumsum(~free) - 1
        ff = free[rows] & free[cols]
        fc = free[rows] & ~free[cols]
        # free x free by columns (CSC, for the factorization), free x pinned by rows (CSR)
        inv, ff_indices, ff_indptr, ukeys = _compressed(fidx[cols[ff]], fidx[rows[ff]], nf, nf)
        d = np.arange(nf, dtype=np.int64)
        colof = np.repeat(np.arange(nf), np.diff(ff_indptr))
        upper = ff_indices <= colof
        up_indptr = np.zeros(nf + 1, np.int32)
        np.cumsum(np.bincount(colof[upper], minlength=nf), out=up_indptr[1:])
        invc, fc_indices, fc_indptr, ukc = _compressed(fidx[rows[fc]], nidx[cols[fc]], nf, nn_)
        return dict(_ff=(inv, coef[ff], src[ff], len(ukeys)), _ff_indices=ff_indices,
                    _ff_indptr=ff_indptr, _diag_pos=np.searchsorted(ukeys, d * nf + d),
                    _upper=upper, _up_indices=ff_indices[upper], _up_indptr=up_indptr,
                    _fc=(invc, coef[fc], src[fc], len(ukc)), _fc_indices=fc_indices,
                    _fc_indptr=fc_indptr, _nf=nf, _nn=nn_)

    def _factor(self, terms: SolveTerms):
        """Factor the system of ``terms`` unless it is the one already factored.

        The pattern is fixed by the free vertices (``_plan``); new face weights (custom panels,
        the min-max emphasis near the tolerance) or vertex weights (deviation, tilt) only change
        the values, assembled by one ``bincount`` and refactored numerically."""
        aw = terms.anchor_weight
        key = (terms.alpha, terms.beta, terms.vertex_weight.tobytes(), terms.face_weight.tobytes(),
               None if aw is None else aw.tobytes(),
               terms.free.tobytes(), terms.boundary.tobytes())
        if key == self._key:
            return
        n = self.n
        free = terms.free
        if self._plan_key != free.tobytes():
            self._plan(free)
        skey = (terms.alpha, terms.face_weight.tobytes())
        if skey != self._skey:
            wf = terms.face_weight[self.hf]
            wc = terms.alpha * self.area_w * (terms.face_weight > 0)
            w_all = np.concatenate([terms.face_weight, wc, [0.0]])
            inv, coef, src, nnz = self._ff
            self._sdata = np.bincount(inv, weights=coef * w_all[src], minlength=nnz)
            inv, coef, src, nnz = self._fc
            fc = np.bincount(inv, weights=coef * w_all[src], minlength=nnz)
            if self._Afc is None:
                self._Afc = sp.csr_matrix((fc, self._fc_indices, self._fc_indptr),
                                          shape=(self._nf, self._nn))
            self._Afc.data = fc     # the pattern is the plan's: new values only
            self._wf, self._wc = wf, wc
            self._skey = skey
        wv = terms.alpha * terms.vertex_weight
        wb = np.zeros(n)
        wb[terms.boundary] = terms.beta
        wa = np.zeros(n) if aw is None else terms.alpha * aw
        data = self._sdata.copy()
        diag = data[self._diag_pos] + (wv + wb + wa)[free]
        eps = 1e-10 * (diag.mean() if len(diag) else 1.0)
        data[self._diag_pos] = diag + eps
        self._lu = self._factorize(data)
        self._wv, self._wa = wv, wa
        self._key = key
        self.factorizations += 1

    def _factorize(self, data: np.ndarray):
        """A solver object with ``.solve(b (nf, 3))`` for the free system with values ``data``:
        QDLDL (LDL^T with a fixed ordering: the pattern never changes, so a new set of weights
        is a numeric update only) when it is installed, else SuperLU in symmetric mode."""
        nf = self._nf
        if _qdldl is not None and nf > 0 and not self.use_superlu:
            if self._ldl is None:
                self._up = sp.csc_matrix((data[self._upper], self._up_indices, self._up_indptr),
                                         shape=(nf, nf))
                self._ldl = _LDL(self._up)
            else:
                self._up.data = data[self._upper]     # the same pattern, new values
                self._ldl.update(self._up)
            return self._ldl
        A = sp.csc_matrix((data, self._ff_indices, self._ff_indptr), shape=(nf, nf))
        return spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                         options=dict(SymmetricMode=True))

    def solve(self, X: np.ndarray, targets: np.ndarray, terms: SolveTerms,
              target_v: np.ndarray, target_c: np.ndarray, target_b: Optional[np.ndarray]) -> np.ndarray:
        """One global step.

        X        : (n, 3) current positions (pinned vertices keep theirs)
        targets  : (m, 3, 3) placed (and normal-pulled) canonical triangles, vertex l on corner l
                   (polygons: (m, 8, 3) placed planar polygons, padding unused)
        target_v : (n, 3) closest points of the vertices on the original surface
        target_c : (m, 3) closest points of the face centroids on the original surface
        target_b : (b, 3) closest points of ``terms.boundary`` on the original boundary
        Returns new X (n, 3).
        """
        self._factor(terms)
        if self.corner is None:
            t_edges = (np.roll(targets, -1, axis=1) - targets).reshape(-1, 3)
        else:
            flat = targets.reshape(-1, 3)
            t_edges = np.take(flat, self._t_to, axis=0) - np.take(flat, self._t_from, axis=0)
        rhs = self.G.T @ (self._wf[:, None] * t_edges)
        rhs += self._wv[:, None] * target_v
        if terms.anchor is not None:
            rhs += self._wa[:, None] * terms.anchor
        rhs += self.Cavg.T @ (self._wc[:, None] * target_c)
        if target_b is not None and len(terms.boundary):
            rhs[terms.boundary] += terms.beta * target_b
        free = terms.free
        Xn = X.copy()
        b = rhs[free] - self._Afc @ X[~free]
        Xn[free] = self._lu.solve(np.ascontiguousarray(b))
        return Xn


def placed_targets_np(a, b, lab, code, keep, c, e1, e2, n0, nc, pull, adaptive):
    """The numpy form of ``placed_targets`` (the reference of ``kernels.targets_k``)."""
    m_i = np.cross(e1, e2)
    q = np.asarray(a, complex).copy()
    q[keep] = place(a[keep], b[lab[keep]], code[keep])
    targets = to_3d(q, c, e1, e2)
    if adaptive:
        own = (m_i * n0).sum(1) < (m_i * nc).sum(1)
        nt = np.where(own[:, None], n0, nc)
        return rotate_toward(targets, m_i, nt, adaptive_pull(m_i, nt, pull))
    return rotate_toward(targets, m_i, nc, pull)


@K.compiled_or(placed_targets_np)
def placed_targets(a, b, lab, code, keep, c, e1, e2, n0, nc, pull: float, adaptive: bool):
    """Steps 2 of the outer iteration: every kept face's canonical triangle placed on it by the
    best rigid motion (eq. 1; other faces keep their own shape), in 3D, then rotated about its
    centroid toward a target normal (section 3.2): with ``adaptive`` the face's own original
    normal when it has turned away from it, else the closest original point's normal, by the
    fraction ``adaptive_pull`` gives; otherwise the closest point's normal by ``pull``.

    a (m, 3) complex face coordinates in the frames (c, e1, e2); b (k, 3) classes; lab, code (m,)
    class and correspondence; keep (m,) bool; n0 (m, 3) original normals, nc (m, 3) normals at
    the closest points of the centroids.  Returns (m, 3, 3)."""
    m_i = np.cross(e1, e2)
    cx = np.ascontiguousarray
    return K.targets_k(cx(a, dtype=np.complex128), cx(b, dtype=np.complex128),
                       cx(lab, dtype=np.int64), cx(code, dtype=np.int64),
                       cx(keep, dtype=np.bool_), cx(c, dtype=float), cx(e1, dtype=float),
                       cx(e2, dtype=float), cx(m_i, dtype=float), cx(n0, dtype=float),
                       cx(nc, dtype=float), float(pull), bool(adaptive), 4.0, 10.0)


def rotate_toward(tris: np.ndarray, m: np.ndarray, n: np.ndarray, fraction: float) -> np.ndarray:
    """Rotate each triangle about its centroid by ``fraction`` of the angle from normal m to n
    (section 3.2, "rotate the transformed canonical polygon about the axis m x n").

    tris : (k, 3, 3), m, n : (k, 3) unit normals, fraction : scalar or (k,).  Returns (k, 3, 3).
    """
    fraction = np.asarray(fraction, float)
    if not np.any(fraction):
        return tris
    axis = np.cross(m, n)
    s = np.linalg.norm(axis, axis=1)
    c = np.clip((m * n).sum(1), -1, 1)
    theta = np.arctan2(s, c) * fraction
    k = np.divide(axis, s[:, None], out=np.zeros_like(axis), where=s[:, None] > 1e-15)
    cen = tris.mean(1, keepdims=True)
    v = tris - cen
    ct, st = np.cos(theta)[:, None, None], np.sin(theta)[:, None, None]
    kk = k[:, None, :]
    kv = np.cross(np.broadcast_to(kk, v.shape), v)
    kdv = (v * kk).sum(-1, keepdims=True)
    return cen + v * ct + kv * st + kk * kdv * (1 - ct)


def adaptive_pull(m: np.ndarray, n: np.ndarray, base: float, start_deg: float = 4.0,
                  full_deg: float = 10.0) -> np.ndarray:
    """Per-face rotation fraction (ours, beyond the paper's constant 10%): the base fraction for
    faces within ``start_deg`` of the original normal, ramping to a full rotation at ``full_deg``
    (4 and 10 degrees by default).
    Small tilts keep the paper's gentle pull (large pulls cost classes); faces that start to
    corrugate are turned back into the tangent plane before they become jagged."""
    ang = np.degrees(np.arccos(np.clip((m * n).sum(1), -1, 1)))
    ramp = np.clip((ang - start_deg) / (full_deg - start_deg), 0.0, 1.0)
    return base + (1.0 - base) * ramp
