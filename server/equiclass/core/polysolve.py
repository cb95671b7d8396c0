"""The global solve of section 3.2 for polygon faces (3..8 sides), as one sparse SPD solve.

    min_X  E_g + alpha (E_c + E_v + E_a) + beta E_b          (X: (n, 3) vertex positions)

E_g  edge-vector matching on every polygon edge (a, b): |X_b - X_a - (T_b - T_a)|^2, with T the
     placed canonical polygon of the face.  All n edge vectors of a face fix it up to a translation,
     so matching them to a planar target pulls the face planar.
E_c  each face's vertex mean to its closest point on the original surface (area weighted), E_v the
     same at every vertex, E_a springs to the original vertex positions where the caller asks
     (faces tilting past max_tilt), E_b boundary vertices to the original boundary polylines.
The terms, weights and the factor-once / move-the-change-to-the-right-hand-side scheme are those of
the triangle solver (``solve.GlobalSolver``); only the edge and centroid operators differ.
"""
from __future__ import annotations

from typing import Optional

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .mesh import polygon_half_edges
from .solve import SolveTerms

__all__ = ["PolygonSolver", "SolveTerms"]


class PolygonSolver:
    """Assembles and solves the quadratic of the module docstring for a padded polygon mesh.

    faces : (m, 8) int64 padded with -1, sides : (m,) int64, original_areas : (m,) float
    """

    def __init__(self, n_vertices: int, faces: np.ndarray, sides: np.ndarray,
                 original_areas: np.ndarray):
        self.n = n_vertices
        self.faces = faces
        self.sides = sides
        m = len(faces)
        he, hf = polygon_half_edges(faces, sides)
        h = len(he)
        self.he, self.hf = he, hf
        # the corner each half-edge starts from, to pick the target edge T_{i+1} - T_i
        k = faces.shape[1]
        valid = np.arange(k)[None, :] < sides[:, None]
        self.corner = np.broadcast_to(np.arange(k), faces.shape)[valid]
        rows = np.repeat(np.arange(h), 2)
        cols = he.reshape(-1)
        vals = np.tile([-1.0, 1.0], h)
        self.G = sp.csr_matrix((vals, (rows, cols)), shape=(h, n_vertices))
        self.Cavg = sp.csr_matrix((1.0 / np.repeat(sides, sides), (hf, he[:, 0])),
                                  shape=(m, n_vertices))
        self.area_w = original_areas / max(float(original_areas.mean()), 1e-300)
        self._key = None
        self._lu = None
        self.factorizations = 0

    def _factor(self, terms: SolveTerms):
        aw = terms.anchor_weight
        key = (terms.alpha, terms.beta, terms.vertex_weight.tobytes(), terms.face_weight.tobytes(),
               None if aw is None else aw.tobytes(), terms.free.tobytes(), terms.boundary.tobytes())
        if key == self._key:
            return
        n = self.n
        wf = terms.face_weight[self.hf]
        L = self.G.T @ sp.diags(wf) @ self.G
        wv = terms.alpha * terms.vertex_weight
        wb = np.zeros(n)
        wb[terms.boundary] = terms.beta
        wc = terms.alpha * self.area_w * (terms.face_weight > 0)
        wa = np.zeros(n) if aw is None else terms.alpha * aw
        A = (L + sp.diags(wv + wb + wa) + self.Cavg.T @ sp.diags(wc) @ self.Cavg).tocsc()
        free = terms.free
        Aff = A[free][:, free].tocsc()
        eps = 1e-10 * (Aff.diagonal().mean() if Aff.shape[0] else 1.0)
        Aff = Aff + eps * sp.identity(Aff.shape[0], format="csc")
        self._Afc = A[free][:, ~free].tocsr()
        self._lu = spla.splu(Aff, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                             options=dict(SymmetricMode=True))
        self._wf, self._wv, self._wc, self._wa = wf, wv, wc, wa
        self._key = key
        self.factorizations += 1

    def solve(self, X: np.ndarray, targets: np.ndarray, terms: SolveTerms,
              target_v: np.ndarray, target_c: np.ndarray, target_b: Optional[np.ndarray]) -> np.ndarray:
        """One global step.

        X        : (n, 3) current positions (pinned vertices keep theirs)
        targets  : (m, 8, 3) placed canonical polygons, corner i on face corner i (padding unused)
        target_v : (n, 3), target_c : (m, 3), target_b : (b, 3) closest points on the original
        Returns new X (n, 3).
        """
        self._factor(terms)
        nxt = (self.corner + 1) % self.sides[self.hf]
        t_edges = targets[self.hf, nxt] - targets[self.hf, self.corner]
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
