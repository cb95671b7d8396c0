"""Random faces and classes for the assignment tests (shared by the numpy and compiled forms)."""
import numpy as np

from equiclass.core.congruence import planar_coords


def random_tris(rng, m, spread=1.0):
    """(m, 3) complex centred coordinates of random 3D triangles."""
    return planar_coords(rng.normal(size=(m, 3, 3)) * spread)


def random_classes(rng, k, near=None):
    """k random canonical triangles; with ``near`` also up to 8 almost congruent to some of those
    faces (many ties and near-ties in the searches)."""
    b = planar_coords(rng.normal(size=(k, 3, 2)) * rng.uniform(0.5, 1.5))
    if near is not None and len(near):
        j = rng.integers(0, len(near), size=min(len(near), 8))
        b = np.concatenate([b, near[j] * np.exp(1j * rng.uniform(0, 6.3)) + 1e-4 * rng.normal()])
    return b
