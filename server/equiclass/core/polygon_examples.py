"""Generated polygon meshes for tests, benchmarks and demos (no files needed).

Every function returns vertices (n, 3) float64 and faces as a list of polygons (lists of vertex
indices, counter-clockwise seen from +z).
"""
from __future__ import annotations

import numpy as np

SURFACES = {
    # height functions on [-1, 1]^2, scaled by ``size``
    "dome": lambda u, v: 0.3 * (2 - u * u - 0.6 * v * v),         # elliptic paraboloid
    "saddle": lambda u, v: 0.2 * (u * u - v * v),                 # hyperbolic paraboloid
    "wavy": lambda u, v: 0.1 * np.sin(2.5 * u) * np.cos(2.0 * v) + 0.1 * u,
    "flat": lambda u, v: 0.0 * u,
    # a shallow dome with a steep bump: doubly curved, the plan grid far from its curvature lines
    # near the bump (on a 30 x 30 grid 110 quads 0.05-0.089 % of the diagonal from planar)
    "freeform": lambda u, v: 0.25 * (1 - 0.5 * u * u) * (1 - 0.4 * v * v)
    + 0.54 * np.exp(-((u - 0.3) ** 2 + (v + 0.2) ** 2) / 0.125),
}


def quad_grid(nu: int, nv: int, surface: str = "dome", size: float = 10.0, jitter: float = 0.0,
              seed: int = 0, angle: float = 0.0):
    """An nu x nv quad grid over [-size, size]^2 lifted onto ``surface`` (a height field).
    ``jitter`` moves interior grid points in the plane by that fraction of the spacing; ``angle``
    (degrees) turns the grid in plan.  (On a paraboloid an axis-aligned plan grid has planar quads,
    a translational surface; a turned grid on an elliptic or hyperbolic paraboloid does not.)"""
    u, v = np.meshgrid(np.linspace(-1, 1, nu + 1), np.linspace(-1, 1, nv + 1), indexing="ij")
    if angle:
        t = np.radians(angle)
        u, v = np.cos(t) * u - np.sin(t) * v, np.sin(t) * u + np.cos(t) * v
    if jitter:
        rng = np.random.default_rng(seed)
        h = 2.0 / max(nu, nv)
        inner = (np.abs(u) < 1) & (np.abs(v) < 1)
        u = u + inner * rng.uniform(-jitter, jitter, u.shape) * h
        v = v + inner * rng.uniform(-jitter, jitter, v.shape) * h
    z = SURFACES[surface](u, v)
    V = np.stack([u.ravel(), v.ravel(), z.ravel()], axis=1) * size
    idx = lambda i, j: i * (nv + 1) + j  # noqa: E731
    F = [[idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)]
         for i in range(nu) for j in range(nv)]
    return V, F


def mixed_grid(nu: int, nv: int, surface: str = "saddle", size: float = 10.0, angle: float = 0.0):
    """A quad grid whose every third row of quads is split into two triangles (a mixed mesh)."""
    V, Q = quad_grid(nu, nv, surface, size, angle=angle)
    F = []
    for f, q in enumerate(Q):
        j = f % nv
        if j % 3 == 1:
            a, b, c, d = q
            F += [[a, b, c], [a, c, d]]
        else:
            F.append(q)
    return V, F


def hex_mesh(rings: int, surface: str = "dome", size: float = 10.0):
    """A honeycomb of regular hexagons (pointy-top, axial coordinates within ``rings`` of the centre)
    lifted onto ``surface``: a hexagon-dominant mesh (all faces hexagons)."""
    r = 1.0
    centres = []
    for q in range(-rings, rings + 1):
        for s in range(max(-rings, -q - rings), min(rings, -q + rings) + 1):
            centres.append((np.sqrt(3) * r * (q + s / 2.0), 1.5 * r * s))
    ang = np.radians(30 + 60 * np.arange(6))
    corner = np.stack([np.cos(ang), np.sin(ang)], 1) * r
    keys: dict = {}
    pts = []
    F = []
    for cx, cy in centres:
        face = []
        for dx, dy in corner:
            x, y = cx + dx, cy + dy
            k = (round(x * 1e6), round(y * 1e6))
            if k not in keys:
                keys[k] = len(pts)
                pts.append((x, y))
            face.append(keys[k])
        F.append(face)
    P = np.asarray(pts)
    ext = np.abs(P).max()
    u, v = P[:, 0] / ext, P[:, 1] / ext
    z = SURFACES[surface](u, v)
    V = np.stack([u, v, z], axis=1) * size
    return V, F


def planar_classes_mesh(k: int = 2, nu: int = 6, nv: int = 4, size: float = 10.0):
    """A flat strip of quads made of exactly ``k`` different planar quad shapes (trapezoids of k
    widths): every face congruent to one of k polygons, with zero gap and no need to move."""
    xs = [0.0]
    widths = [1.0 + 0.37 * (i % k) for i in range(nu)]
    for w in widths:
        xs.append(xs[-1] + w)
    ys = np.arange(nv + 1, dtype=float)
    V = np.array([[x, y, 0.0] for x in xs for y in ys]) * (size / xs[-1])
    idx = lambda i, j: i * (nv + 1) + j  # noqa: E731
    F = [[idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)]
         for i in range(nu) for j in range(nv)]
    return V, F
