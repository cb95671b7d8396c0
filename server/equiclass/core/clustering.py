"""Clustering of eq. (2): assign faces to canonical triangles, fit canonical triangles.

a : (m, 3) complex centred face coordinates (congruence.face_frames / planar_coords)
b : (k, 3) complex centred canonical triangles

Seeding is the deterministic variant of section 3.1 (Wang et al. 2009): start from one cluster, run
k-means to convergence, add a cluster at the face with the worst error, repeat.  Canonical triangles
are fitted by generalized Procrustes analysis (align each member with its best correspondence,
average, back to the normal form), which reaches the k-means optimum in one or two steps; the
paper's Levenberg-Marquardt fit is 50-100x slower and not better (engineering notes).
"""
from __future__ import annotations

import numpy as np

from . import kernels as _K
from .assign import ClassIndex, pair_distance
from .congruence import PERMS, normal_form, outline_coords


def assign(a: np.ndarray, b: np.ndarray, oriented: bool, hint=None):
    """Nearest class of every face (exact, by branch and bound: ``assign.ClassIndex``).
    ``hint``: each face's previous class, which only narrows the search.
    Returns labels (m,), D (m,) and correspondence code (m,)."""
    return ClassIndex(b, oriented).nearest(a, hint)


def _aligned_members(a: np.ndarray, b_lab: np.ndarray, code: np.ndarray) -> np.ndarray:
    """Bring each face into its class's frame, in the class's vertex order.

    For a_l ~ r b_sigma(l) the class vertex sigma(l) is estimated by conj(r) a_l; for a reflection
    a_l ~ r conj(b_sigma(l)) by r conj(a_l).  Returns (m, 3) complex indexed by class vertex.
    """
    perm = PERMS[code // 2]
    refl = (code % 2).astype(bool)
    bp = np.take_along_axis(b_lab, perm, axis=1)
    bq = np.where(refl[:, None], np.conj(bp), bp)
    s = (a * np.conj(bq)).sum(1)
    r = s / np.where(np.abs(s) > 0, np.abs(s), 1.0)
    est = np.where(refl[:, None], r[:, None] * np.conj(a), np.conj(r)[:, None] * a)
    out = np.empty_like(est)
    np.put_along_axis(out, perm, est, axis=1)
    return out


def fit_canonical(a: np.ndarray, labels: np.ndarray, b: np.ndarray, oriented: bool,
                  steps: int = 2, weights=None) -> np.ndarray:
    """Generalized Procrustes fit of every class to its members (classes without members keep
    their triangle).  Returns new b (k, 3) complex, centred, in normal form orientation."""
    b = b.copy()
    w = np.ones(len(a)) if weights is None else np.asarray(weights, float)
    for _ in range(steps):
        acc, cnt = fit_step(a, labels, b, w, oriented)
        has = cnt > 0
        b[has] = acc[has] / cnt[has, None]
        b = outline_coords(normal_form(b, oriented))
    return b


def fit_step_np(a, labels, b, w, oriented):
    """One Procrustes accumulation in numpy (the reference of ``kernels.fit_step_k``): per class
    the weighted sums of its members brought into its frame, and the weights."""
    k = len(b)
    D, code = distance_to_classes_for_labels_np(a, b, labels, oriented)
    est = _aligned_members(a, b[labels], code)
    acc = np.zeros((k, 3), complex)
    np.add.at(acc, labels, est * w[:, None])
    return acc, np.bincount(labels, weights=w, minlength=k)


@_K.compiled_or(fit_step_np)
def fit_step(a, labels, b, w, oriented):
    """One Procrustes accumulation (``kernels.fit_step_k``, or ``fit_step_np``)."""
    cx = np.ascontiguousarray
    return _K.fit_step_k(cx(a, dtype=np.complex128), cx(labels, dtype=np.int64),
                         cx(b, dtype=np.complex128), cx(w, dtype=np.float64), bool(oriented))


def distance_to_classes_for_labels_np(a, b, labels, oriented):
    """The numpy form of ``distance_to_classes_for_labels``."""
    nperm = 3 if oriented else 6
    bl = b[labels][:, PERMS[:nperm]]  # (m, p, 3)
    rot = np.abs(np.einsum("ml,mpl->mp", a, np.conj(bl)))
    if oriented:
        best, c = rot.max(1), rot.argmax(1) * 2
    else:
        ref = np.abs(np.einsum("ml,mpl->mp", a, bl))
        both = np.stack([rot, ref], axis=2).reshape(len(a), -1)
        best, c = both.max(1), both.argmax(1)
    d = (np.abs(a) ** 2).sum(1) + (np.abs(b[labels]) ** 2).sum(1) - 2 * best
    return np.maximum(d, 0.0), c.astype(np.int64)


@_K.compiled_or(distance_to_classes_for_labels_np)
def distance_to_classes_for_labels(a, b, labels, oriented):
    """D and best code of each face against its own class only.  Returns (m,), (m,)."""
    return pair_distance(a, b[labels], oriented)


def used_classes(labels: np.ndarray, k: int) -> np.ndarray:
    """The classes (of k) some face uses, ascending: ``np.unique(labels)`` without the sort
    (20 ms per call at 100k faces)."""
    return np.flatnonzero(np.bincount(labels, minlength=k))


def kmeans(a: np.ndarray, b: np.ndarray, oriented: bool, max_iter: int = 50):
    """Lloyd iterations of eq. (2) from classes b until the assignment stops changing.

    Returns b (k, 3), labels (m,), D (m,), code (m,).  Empty classes are dropped.
    """
    prev = None
    for _ in range(max_iter):
        lab, D, code = assign(a, b, oriented, prev)
        used = used_classes(lab, len(b))
        if len(used) < len(b):  # drop empty classes, relabel densely
            remap = -np.ones(len(b), np.int64)
            remap[used] = np.arange(len(used))
            b, lab = b[used], remap[lab]
            prev = None
        b = fit_canonical(a, lab, b, oriented, steps=1)
        if prev is not None and np.array_equal(lab, prev):
            break
        prev = lab
    lab, D, code = assign(a, b, oriented, prev)
    used = used_classes(lab, len(b))
    if len(used) < len(b):
        remap = -np.ones(len(b), np.int64)
        remap[used] = np.arange(len(used))
        b, lab = b[used], remap[lab]
        lab, D, code = assign(a, b, oriented)
    return b, lab, D, code


def initial_class(a: np.ndarray, oriented: bool) -> np.ndarray:
    """One class fitted to all faces, started from the face nearest the mean shape (deterministic)."""
    scale = (np.abs(a) ** 2).sum(1)
    start = int(np.argmin(np.abs(scale - np.median(scale))))
    b = outline_coords(normal_form(a[start:start + 1], oriented))
    return fit_canonical(a, np.zeros(len(a), np.int64), b, oriented, steps=3)


def add_class_at_worst(a: np.ndarray, b: np.ndarray, D: np.ndarray, oriented: bool,
                       score=None) -> np.ndarray:
    """Append a class shaped like the face with the worst error (section 3.1 / section 4)."""
    s = D if score is None else score
    worst = int(np.argmax(s))
    nb = outline_coords(normal_form(a[worst:worst + 1], oriented))
    return np.concatenate([b, nb], axis=0)


def seed_clusters(a: np.ndarray, n: int, oriented: bool):
    """Deterministic seeding: 1 cluster, k-means, add at the worst face, ... up to n clusters."""
    b = initial_class(a, oriented)
    b, lab, D, code = kmeans(a, b, oriented)
    while len(b) < n and len(b) < len(a):
        b = add_class_at_worst(a, b, D, oriented)
        b, lab, D, code = kmeans(a, b, oriented)
        if D.max() <= 1e-12 * max((np.abs(a) ** 2).sum(1).mean(), 1e-300):
            break
    return b, lab, D, code
