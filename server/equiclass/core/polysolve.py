"""The global solve of section 3.2 for polygon faces (3..8 sides), as one sparse SPD solve.

    min_X  E_g + alpha (E_c + E_v + E_a) + beta E_b          (X: (n, 3) vertex positions)

E_g  edge-vector matching on every polygon edge (a, b): |X_b - X_a - (T_b - T_a)|^2, with T the
     placed canonical polygon of the face.  All n edge vectors of a face fix it up to a translation,
     so matching them to a planar target pulls the face planar.
E_c  each face's vertex mean to its closest point on the original surface (area weighted), E_v the
     same at every vertex, E_a springs to the original vertex positions where the caller asks
     (faces tilting past max_tilt), E_b boundary vertices to the original boundary polylines.
The terms, weights, assembly and factorization are the triangle solver's (``solve.GlobalSolver``,
of which this is a subclass); only the edge and centroid operators differ.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from .mesh import polygon_half_edges
from .solve import GlobalSolver, SolveTerms

__all__ = ["PolygonSolver", "SolveTerms"]


class PolygonSolver(GlobalSolver):
    """Assembles and solves the quadratic of the module docstring for a padded polygon mesh: the
    triangle solver's assembly (one ``bincount`` on a pattern fixed per run) and factorization
    (numeric LDL^T updates), on every polygon edge and the polygon's vertex mean.

    faces : (m, 8) int64 padded with -1, sides : (m,) int64, original_areas : (m,) float
    """

    def __init__(self, n_vertices: int, faces: np.ndarray, sides: np.ndarray,
                 original_areas: np.ndarray):
        faces = np.asarray(faces, np.int64)
        sides = np.asarray(sides, np.int64)
        he, hf = polygon_half_edges(faces, sides)
        self._setup(n_vertices, faces, sides, np.asarray(he, np.int64),
                    np.asarray(hf, np.int64), original_areas)
        # the corner each half-edge starts from, to pick the target edge T_{i+1} - T_i
        k = faces.shape[1]
        valid = np.arange(k)[None, :] < sides[:, None]
        self.corner = np.broadcast_to(np.arange(k), faces.shape)[valid]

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
