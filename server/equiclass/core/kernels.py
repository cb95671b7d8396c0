"""Compiled kernels of the triangle engine (numba), with the numpy code as their reference.

The numpy forms in ``assign``, ``clustering`` and ``congruence`` are vectorized over faces, but at
the sizes of real meshes (1k-10k faces, 10-200 classes) most of their time is spent creating small
temporary arrays, not computing.  The kernels here do the same arithmetic one face at a time:

  pair_distance(a, b, oriented)            D and code of paired rows (face i, class i)
  pair_gap(a, b, oriented)                 the panel gap of paired rows
  nearest(a, b, s_b, order, hint, ...)     exact nearest class by D (branch and bound)
  smallest_gap(a, b, s_b, order, lab, ...) exact smallest-gap class (certification)
  second_nearest(a, b, s_b, order, lab)    D to the nearest class other than the face's own
  fit_step(a, labels, b, oriented)         one generalized-Procrustes accumulation
  frames(T)                                the triangles' local 2D frames
  targets(a, b, lab, code, ...)            placed canonical triangles, turned toward a normal
  closest_walk(V, F, ..., P, hint)         closest points on the surface from a previous answer
  compressed(major, minor, n_major)        a sparse pattern with duplicates summed (the solver's
                                           fixed pattern, ``solve._compressed``)

The searches use the two bounds of ``assign`` (|sort e_A - sort e_B|^2 <= 3 D and
|sort e_A - sort e_B|_inf <= 2 gap) over the classes sorted by their largest side: a face scans
outward from its own largest side and stops when that coordinate alone leaves the ball, whose
radius shrinks with the best class found so far.  Ties go to the lower class index, as in the
numpy form, so the answers are those of brute force (``tests/test_core_kernels.py``).

numba is a dependency; when it cannot be imported (a platform without wheels) or
``EQUICLASS_NO_COMPILE=1`` is set, ``AVAILABLE`` is False and the callers use the numpy forms:
each wrapper is declared with ``compiled_or(its numpy form)``, the one place the choice is made
(the polygon kernels: ``backend``).
Compiled code is cached on disk (``cache=True``): the first run on a machine compiles for a few
seconds, later processes load it in milliseconds.
"""
from __future__ import annotations

import logging
import os
import subprocess
import sys
import time
from typing import Callable, Optional

import numpy as np

AVAILABLE = False
if os.environ.get("EQUICLASS_NO_COMPILE", "").strip() not in ("1", "true", "yes"):
    try:  # pragma: no branch
        import numba as _nb
        AVAILABLE = True
    except Exception:  # no wheel for this platform: the numpy forms are used
        AVAILABLE = False


def compiled_or(reference: Callable) -> Callable:
    """The backend, chosen once, here, for every kernel: decorates the wrapper of a compiled
    kernel, which is what the name means when the kernels are available (``AVAILABLE``), and
    ``reference`` (its numpy form) when they are not.  The callers call the name; no call site
    asks which backend runs.

        @compiled_or(pair_distance_np)
        def pair_distance(a, b, oriented):
            return pair_distance_k(...)
    """
    def choose(compiled: Callable) -> Callable:
        return compiled if AVAILABLE else reference
    return choose

# the correspondences of ``congruence.PERMS`` (cyclic ones first, then reversed; congruence
# imports this module, so the table stands here again: a test checks the two are equal)
_PERMS = np.array([[0, 1, 2], [1, 2, 0], [2, 0, 1], [0, 2, 1], [2, 1, 0], [1, 0, 2]], dtype=np.int64)

#: -1 ("no class") read from an array inside the kernels, so numba types it int64 rather than
#: compiling a second specialization for the literal
_NONE = np.array([-1], dtype=np.int64)

#: the same slack and rounding allowances as ``assign``
SLACK = 1e-9
ROUND = 1e-12


if AVAILABLE:
    njit = _nb.njit(cache=True, nogil=True, error_model="numpy")
    #: small helpers of the polygon kernels, inlined into their callers by numba (called, they
    #: cost 3x: the polygon distance took 750 ns a quad, 235 ns inlined)
    njit_inline = _nb.njit(inline="always", cache=True, nogil=True, error_model="numpy")

    @njit
    def _d_one(a, i, b, j, nperm):
        """D and code of face a[i] against class b[j] (the interleaved rot/ref order of the
        numpy pair kernel: the first maximum wins)."""
        best = -1.0
        code = 0
        for p in range(nperm):
            sr = 0.0
            si = 0.0
            fr = 0.0
            fi = 0.0
            for l in range(3):
                x = a[i, l]
                y = b[j, _PERMS[p, l]]
                # a conj(y) and a y
                sr += x.real * y.real + x.imag * y.imag
                si += x.imag * y.real - x.real * y.imag
                fr += x.real * y.real - x.imag * y.imag
                fi += x.imag * y.real + x.real * y.imag
            rot = sr * sr + si * si
            if rot > best:
                best = rot
                code = 2 * p
            if nperm == 6:
                ref = fr * fr + fi * fi
                if ref > best:
                    best = ref
                    code = 2 * p + 1
        base = 0.0
        for l in range(3):
            x = a[i, l]
            y = b[j, l]
            base += x.real * x.real + x.imag * x.imag + y.real * y.real + y.imag * y.imag
        d = base - 2.0 * np.sqrt(best)
        if d < 0.0:
            d = 0.0
        return d, code

    @njit
    def _turn(a, i, b, j, p, refl):
        """The best rotation (cos, sin) in the plane of class b[j], its vertices in the order of
        correspondence p (mirrored when ``refl``), onto face a[i] (eq. 1 in closed form; 1, 0
        for a degenerate pair)."""
        sr = 0.0
        si = 0.0
        for l in range(3):
            x = a[i, l]
            y = b[j, _PERMS[p, l]]
            yi = -y.imag if refl else y.imag
            sr += x.real * y.real + x.imag * yi
            si += x.imag * y.real - x.real * yi
        ns = np.sqrt(sr * sr + si * si)
        if ns > 0.0:
            return sr / ns, si / ns
        return 1.0, 0.0

    @njit
    def _placed(a, i, b, j, p, refl, cr, ci):
        """Squared max vertex distance and sum of squared distances of class b[j] placed on
        face a[i] by correspondence p (mirrored when ``refl``) and rotation (cr, ci)."""
        g = 0.0
        d = 0.0
        for l in range(3):
            x = a[i, l]
            y = b[j, _PERMS[p, l]]
            yi = -y.imag if refl else y.imag
            dr = cr * y.real - ci * yi - x.real
            di = cr * yi + ci * y.real - x.imag
            e = dr * dr + di * di
            d += e
            if e > g:
                g = e
        return g, d

    @njit
    def _gap_one(a, i, b, j, nperm):
        """Panel gap of face a[i] with class b[j]: over the allowed correspondences, the
        least-squares rigid placement with the smallest max vertex distance (ties: the lower
        code).  Returns gap, sum of squared distances, code."""
        best_g = np.inf
        best_d = np.inf
        best_c = 0
        nref = 2 if nperm == 6 else 1
        for p in range(nperm):
            for refl in range(nref):
                cr, ci = _turn(a, i, b, j, p, refl == 1)
                g, d = _placed(a, i, b, j, p, refl == 1, cr, ci)
                if g < best_g:
                    best_g = g
                    best_d = d
                    best_c = 2 * p + refl
        return np.sqrt(best_g), best_d, best_c

    @njit
    def _sides(a, i, out):
        z = a[i, 1] - a[i, 0]
        s0 = np.sqrt(z.real * z.real + z.imag * z.imag)
        z = a[i, 2] - a[i, 1]
        s1 = np.sqrt(z.real * z.real + z.imag * z.imag)
        z = a[i, 0] - a[i, 2]
        s2 = np.sqrt(z.real * z.real + z.imag * z.imag)
        # sort three values
        if s0 > s1:
            s0, s1 = s1, s0
        if s1 > s2:
            s1, s2 = s2, s1
        if s0 > s1:
            s0, s1 = s1, s0
        out[0] = s0
        out[1] = s1
        out[2] = s2

    @njit
    def _start(skey, v):
        """First position in the ascending keys skey with skey[pos] >= v."""
        lo = 0
        hi = len(skey)
        while lo < hi:
            mid = (lo + hi) // 2
            if skey[mid] < v:
                lo = mid + 1
            else:
                hi = mid
        return lo

    @njit
    def _step(key, v, lo, hi):
        """One step of the outward scan of the ascending keys around v: the nearer of positions
        lo (below) and hi (above).  Returns the position, its distance |key - v| (inf when both
        sides are exhausted) and the new lo, hi."""
        dl = v - key[lo] if lo >= 0 else np.inf
        dh = key[hi] - v if hi < len(key) else np.inf
        if dl <= dh:
            return lo, dl, lo - 1, hi
        return hi, dh, lo, hi + 1

    @njit
    def pair_distance_k(a, b, oriented):
        m = a.shape[0]
        nperm = 3 if oriented else 6
        D = np.empty(m)
        code = np.empty(m, np.int64)
        for i in range(m):
            D[i], code[i] = _d_one(a, i, b, i, nperm)
        return D, code

    @njit
    def pair_gap_k(a, b, oriented):
        m = a.shape[0]
        nperm = 3 if oriented else 6
        gap = np.empty(m)
        d = np.empty(m)
        code = np.empty(m, np.int64)
        for i in range(m):
            gap[i], d[i], code[i] = _gap_one(a, i, b, i, nperm)
        return gap, d, code

    @njit
    def _nearest_one(a, i, b, s_sorted, order, key, h, skip, nperm, sa):
        """Nearest class by D of face a[i], never ``skip``, starting from class ``h`` (-1: from
        the class nearest in largest side).  Returns label (-1 when no class is allowed), D,
        code and the number of exact D computed."""
        k = b.shape[0]
        _sides(a, i, sa)
        rnd = ROUND * (sa[0] * sa[0] + sa[1] * sa[1] + sa[2] * sa[2])
        pos = _start(key, sa[2])
        bj = -1
        bd = np.inf
        bc = 0
        n = 0
        if h >= 0 and h < k and h != skip:
            bd, bc = _d_one(a, i, b, h, nperm)
            bj = h
            n += 1
        lo = pos - 1
        hi = pos
        while True:
            r2 = (3.0 * bd + rnd) * (1.0 + SLACK) ** 2
            t, dist, lo, hi = _step(key, sa[2], lo, hi)
            if dist == np.inf or dist * dist > r2:
                break
            j = order[t]
            if j == bj or j == skip:
                continue
            e0 = sa[0] - s_sorted[t, 0]
            e1 = sa[1] - s_sorted[t, 1]
            e2 = sa[2] - s_sorted[t, 2]
            if e0 * e0 + e1 * e1 + e2 * e2 > r2:
                continue
            dj, cj = _d_one(a, i, b, j, nperm)
            n += 1
            if dj < bd or (dj == bd and j < bj):
                bd = dj
                bc = cj
                bj = j
        return bj, bd, bc, n

    @njit
    def nearest_k(a, b, s_sorted, order, hint, oriented):
        """Exact nearest class by D of every face.  s_sorted (k, 3): the classes' sorted side
        lengths in the order ``order`` (ascending largest side); hint (m,) int (-1: none)."""
        m = a.shape[0]
        nperm = 3 if oriented else 6
        lab = np.empty(m, np.int64)
        D = np.empty(m)
        code = np.empty(m, np.int64)
        sa = np.empty(3)
        key = s_sorted[:, 2].copy()
        none = _NONE[0]   # -1 as a value, not a literal: one compiled _nearest_one, not two
        evaluated = 0
        for i in range(m):
            lab[i], D[i], code[i], n = _nearest_one(a, i, b, s_sorted, order, key, hint[i], none,
                                                    nperm, sa)
            evaluated += n
        return lab, D, code, evaluated

    @njit
    def smallest_gap_k(a, b, s_sorted, order, lab0, oriented):
        """Exact smallest panel gap of every face over all classes (ties: smaller sum of squared
        distances, then the lower class index), started from the classes lab0 (e.g. nearest by
        D)."""
        m = a.shape[0]
        nperm = 3 if oriented else 6
        lab = np.empty(m, np.int64)
        gap = np.empty(m)
        code = np.empty(m, np.int64)
        sa = np.empty(3)
        key = s_sorted[:, 2].copy()
        for i in range(m):
            _sides(a, i, sa)
            rnd = ROUND * (sa[0] * sa[0] + sa[1] * sa[1] + sa[2] * sa[2])
            h = lab0[i]
            bg, bd, bc = _gap_one(a, i, b, h, nperm)
            bj = h
            pos = _start(key, sa[2])
            lo = pos - 1
            hi = pos
            while True:
                r = 2.0 * np.sqrt(bg * bg + rnd) * (1.0 + SLACK)
                t, dist, lo, hi = _step(key, sa[2], lo, hi)
                if dist > r:
                    break
                j = order[t]
                if j == h:
                    continue
                if abs(sa[0] - s_sorted[t, 0]) > r or abs(sa[1] - s_sorted[t, 1]) > r:
                    continue
                gj, dj, cj = _gap_one(a, i, b, j, nperm)
                if gj < bg or (gj == bg and (dj < bd or (dj == bd and j < bj))):
                    bg = gj
                    bd = dj
                    bc = cj
                    bj = j
            lab[i] = bj
            gap[i] = bg
            code[i] = bc
        return lab, gap, code

    @njit
    def second_nearest_k(a, b, s_sorted, order, labels, oriented):
        """D of every face to its nearest class other than labels[i] (inf with one class)."""
        m = a.shape[0]
        nperm = 3 if oriented else 6
        out = np.empty(m)
        sa = np.empty(3)
        key = s_sorted[:, 2].copy()
        none = _NONE[0]
        for i in range(m):
            _, out[i], _, _ = _nearest_one(a, i, b, s_sorted, order, key, none, labels[i], nperm,
                                           sa)
        return out

    @njit
    def fit_step_k(a, labels, b, w, oriented):
        """One generalized-Procrustes step: each member brought into its class's frame (best
        correspondence, then the best rotation or reflection), weighted sums per class vertex.
        Returns acc (k, 3) complex and the weights per class (k,)."""
        m = a.shape[0]
        k = b.shape[0]
        nperm = 3 if oriented else 6
        acc = np.zeros((k, 3), np.complex128)
        cnt = np.zeros(k)
        for i in range(m):
            j = labels[i]
            _, c = _d_one(a, i, b, j, nperm)
            p = c // 2
            refl = c % 2 == 1
            cr, ci = _turn(a, i, b, j, p, refl)
            rr = complex(cr, ci)
            wi = w[i]
            for l in range(3):
                if refl:
                    est = rr * np.conj(a[i, l])
                else:
                    est = np.conj(rr) * a[i, l]
                acc[j, _PERMS[p, l]] += wi * est
            cnt[j] += wi
        return acc, cnt

    @njit
    def frames_k(T):
        """Local 2D frames of the triangles T (m, 3, 3): centroid, e1, e2, unit normal (m, 3)
        each and the centred complex coordinates a (m, 3) (``congruence.face_frames``)."""
        m = T.shape[0]
        c = np.empty((m, 3))
        e1 = np.empty((m, 3))
        e2 = np.empty((m, 3))
        nn = np.empty((m, 3))
        a = np.empty((m, 3), np.complex128)
        for i in range(m):
            p0 = T[i, 0]
            p1 = T[i, 1]
            p2 = T[i, 2]
            for k in range(3):
                c[i, k] = (p0[k] + p1[k] + p2[k]) / 3.0
            d1x = p1[0] - p0[0]
            d1y = p1[1] - p0[1]
            d1z = p1[2] - p0[2]
            d2x = p2[0] - p0[0]
            d2y = p2[1] - p0[1]
            d2z = p2[2] - p0[2]
            l1 = np.sqrt(d1x * d1x + d1y * d1y + d1z * d1z)
            ux = d1x / l1
            uy = d1y / l1
            uz = d1z / l1
            nx = d1y * d2z - d1z * d2y
            ny = d1z * d2x - d1x * d2z
            nz = d1x * d2y - d1y * d2x
            ln = np.sqrt(nx * nx + ny * ny + nz * nz)
            nx /= ln
            ny /= ln
            nz /= ln
            vx = ny * uz - nz * uy
            vy = nz * ux - nx * uz
            vz = nx * uy - ny * ux
            e1[i, 0] = ux
            e1[i, 1] = uy
            e1[i, 2] = uz
            e2[i, 0] = vx
            e2[i, 1] = vy
            e2[i, 2] = vz
            nn[i, 0] = nx
            nn[i, 1] = ny
            nn[i, 2] = nz
            for l in range(3):
                q = T[i, l]
                rx = q[0] - c[i, 0]
                ry = q[1] - c[i, 1]
                rz = q[2] - c[i, 2]
                a[i, l] = complex(rx * ux + ry * uy + rz * uz, rx * vx + ry * vy + rz * vz)
        return c, e1, e2, nn, a

    @njit
    def targets_k(a, b, lab, code, keep, c, e1, e2, nrm, n0, nc, base, adaptive, start_deg,
                  full_deg):
        """The placed canonical triangles in 3D (eq. 1), rotated about their centroids toward a
        target normal (section 3.2): ``solve.placed_targets``.  Returns (m, 3, 3)."""
        m = a.shape[0]
        out = np.empty((m, 3, 3))
        q = np.empty(3, np.complex128)
        for i in range(m):
            if keep[i]:
                j = lab[i]
                p = code[i] // 2
                refl = code[i] % 2 == 1
                cr, ci = _turn(a, i, b, j, p, refl)
                for l in range(3):
                    y = b[j, _PERMS[p, l]]
                    yi = -y.imag if refl else y.imag
                    q[l] = complex(cr * y.real - ci * yi, cr * yi + ci * y.real)
            else:
                for l in range(3):
                    q[l] = a[i, l]
            mx = nrm[i, 0]
            my = nrm[i, 1]
            mz = nrm[i, 2]
            if adaptive:
                own = mx * n0[i, 0] + my * n0[i, 1] + mz * n0[i, 2] < \
                    mx * nc[i, 0] + my * nc[i, 1] + mz * nc[i, 2]
                t = n0[i] if own else nc[i]
            else:
                t = nc[i]
            dot = mx * t[0] + my * t[1] + mz * t[2]
            if dot > 1.0:
                dot = 1.0
            elif dot < -1.0:
                dot = -1.0
            frac = base
            if adaptive:
                ang = np.degrees(np.arccos(dot))
                ramp = (ang - start_deg) / (full_deg - start_deg)
                if ramp < 0.0:
                    ramp = 0.0
                elif ramp > 1.0:
                    ramp = 1.0
                frac = base + (1.0 - base) * ramp
            ax = my * t[2] - mz * t[1]
            ay = mz * t[0] - mx * t[2]
            az = mx * t[1] - my * t[0]
            s = np.sqrt(ax * ax + ay * ay + az * az)
            theta = np.arctan2(s, dot) * frac
            if s > 1e-15:
                kx = ax / s
                ky = ay / s
                kz = az / s
            else:
                kx = 0.0
                ky = 0.0
                kz = 0.0
            ct = np.cos(theta)
            st = np.sin(theta)
            # the placed triangle in 3D, its centroid, then Rodrigues about it
            px = np.empty(3)
            py = np.empty(3)
            pz = np.empty(3)
            for l in range(3):
                px[l] = c[i, 0] + q[l].real * e1[i, 0] + q[l].imag * e2[i, 0]
                py[l] = c[i, 1] + q[l].real * e1[i, 1] + q[l].imag * e2[i, 1]
                pz[l] = c[i, 2] + q[l].real * e1[i, 2] + q[l].imag * e2[i, 2]
            cx = (px[0] + px[1] + px[2]) / 3.0
            cy = (py[0] + py[1] + py[2]) / 3.0
            cz = (pz[0] + pz[1] + pz[2]) / 3.0
            for l in range(3):
                vx = px[l] - cx
                vy = py[l] - cy
                vz = pz[l] - cz
                kvx = ky * vz - kz * vy
                kvy = kz * vx - kx * vz
                kvz = kx * vy - ky * vx
                kdv = kx * vx + ky * vy + kz * vz
                out[i, l, 0] = cx + vx * ct + kvx * st + kx * kdv * (1.0 - ct)
                out[i, l, 1] = cy + vy * ct + kvy * st + ky * kdv * (1.0 - ct)
                out[i, l, 2] = cz + vz * ct + kvz * st + kz * kdv * (1.0 - ct)
        return out


    @njit
    def _to(p0, p1, p2, x, y, z, out):
        """Writes (x, y, z) into out; returns its squared distance to (p0, p1, p2)."""
        out[0], out[1], out[2] = x, y, z
        return (p0 - x) ** 2 + (p1 - y) ** 2 + (p2 - z) ** 2

    @njit
    def _pt_tri(p, V, F, f, out):
        """Closest point of triangle f to p (the Voronoi-region tests of Ericson, Real-Time
        Collision Detection, 5.1.5).  Writes the point into out and returns (squared distance,
        feature): 0 the interior, 1..3 the vertex F[f, feature - 1], 4..6 the edge from
        F[f, e] to F[f, e + 1] with e = feature - 4."""
        ia = F[f, 0]
        ib = F[f, 1]
        ic = F[f, 2]
        a0, a1, a2 = V[ia, 0], V[ia, 1], V[ia, 2]
        b0, b1, b2 = V[ib, 0], V[ib, 1], V[ib, 2]
        c0, c1, c2 = V[ic, 0], V[ic, 1], V[ic, 2]
        p0, p1, p2 = p[0], p[1], p[2]
        abx, aby, abz = b0 - a0, b1 - a1, b2 - a2
        acx, acy, acz = c0 - a0, c1 - a1, c2 - a2
        apx, apy, apz = p0 - a0, p1 - a1, p2 - a2
        d1 = abx * apx + aby * apy + abz * apz
        d2 = acx * apx + acy * apy + acz * apz
        if d1 <= 0.0 and d2 <= 0.0:
            return _to(p0, p1, p2, a0, a1, a2, out), 1
        bpx, bpy, bpz = p0 - b0, p1 - b1, p2 - b2
        d3 = abx * bpx + aby * bpy + abz * bpz
        d4 = acx * bpx + acy * bpy + acz * bpz
        if d3 >= 0.0 and d4 <= d3:
            return _to(p0, p1, p2, b0, b1, b2, out), 2
        vc = d1 * d4 - d3 * d2
        if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0 and d1 - d3 > 0.0:
            v = d1 / (d1 - d3)
            return _to(p0, p1, p2, a0 + v * abx, a1 + v * aby, a2 + v * abz, out), 4
        cpx, cpy, cpz = p0 - c0, p1 - c1, p2 - c2
        d5 = abx * cpx + aby * cpy + abz * cpz
        d6 = acx * cpx + acy * cpy + acz * cpz
        if d6 >= 0.0 and d5 <= d6:
            return _to(p0, p1, p2, c0, c1, c2, out), 3
        vb = d5 * d2 - d1 * d6
        if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0 and d2 - d6 > 0.0:
            w = d2 / (d2 - d6)
            return _to(p0, p1, p2, a0 + w * acx, a1 + w * acy, a2 + w * acz, out), 6
        va = d3 * d6 - d5 * d4
        if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0 and (d4 - d3) + (d5 - d6) > 0.0:
            w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            return _to(p0, p1, p2, b0 + w * (c0 - b0), b1 + w * (c1 - b1), b2 + w * (c2 - b2),
                       out), 5
        den = va + vb + vc
        if den != 0.0 and np.isfinite(den):
            v = vb / den
            w = vc / den
            return _to(p0, p1, p2, a0 + abx * v + acx * w, a1 + aby * v + acy * w,
                       a2 + abz * v + acz * w, out), 0
        return _to(p0, p1, p2, a0, a1, a2, out), 1   # a degenerate triangle: its first vertex

    @njit
    def _copy3(src, dst):
        # three stores, not ``dst[:] = src``: a slice assignment pulls numba's broadcasting and
        # error-message machinery into the compile (most of closest_walk_k's first-run time)
        dst[0] = src[0]
        dst[1] = src[1]
        dst[2] = src[2]

    @njit
    def closest_walk_k(V, F, vf_ptr, vf_idx, TT, P, hint, max_steps):
        """Closest points on the surface (V, F) by a walk from each query's previous closest
        face: a face whose closest point is interior is compared with its three edge
        neighbours, one whose closest point is an edge or a vertex with every face around that
        feature's vertices; the walk moves to a strictly closer face until none is.  Every answer
        is a point of the surface (its distance bounds the true one from above).  ok[i] is False
        where the walk did not settle within max_steps (the caller asks the AABB tree)."""
        q = P.shape[0]
        d2 = np.empty(q)
        C = np.empty((q, 3))
        fi = np.empty(q, np.int64)
        ok = np.ones(q, np.bool_)
        cp = np.empty(3)   # the closest point so far
        cg = np.empty(3)   # a candidate's
        cn = np.empty(3)   # the best candidate's of this step
        for i in range(q):
            p = P[i]
            f = hint[i]
            best, feat = _pt_tri(p, V, F, f, cp)
            settled = False
            for step in range(max_steps):
                nf = f
                nb = best
                nfeat = feat
                if feat == 0:   # interior foot: the three faces across the edges
                    for e in range(3):
                        g = TT[f, e]
                        if g < 0:
                            continue
                        dg, fg = _pt_tri(p, V, F, g, cg)
                        if dg < nb:
                            nb, nf, nfeat = dg, g, fg
                            _copy3(cg, cn)
                else:           # a vertex or an edge: every face around its vertices
                    e = feat - 4
                    v0 = F[f, feat - 1] if feat <= 3 else F[f, e]
                    v1 = v0 if feat <= 3 else F[f, (e + 1) % 3]
                    for vv in range(1 if v1 == v0 else 2):
                        v = v0 if vv == 0 else v1
                        for t in range(vf_ptr[v], vf_ptr[v + 1]):
                            g = vf_idx[t]
                            if g == f:
                                continue
                            dg, fg = _pt_tri(p, V, F, g, cg)
                            if dg < nb:
                                nb, nf, nfeat = dg, g, fg
                                _copy3(cg, cn)
                if nf == f:
                    settled = True
                    break
                f, best, feat = nf, nb, nfeat
                _copy3(cn, cp)
            _copy3(cp, C[i])
            d2[i] = best
            fi[i] = f
            ok[i] = settled
        return d2, C, fi, ok


    @njit
    def gap_of_code_k(a, b, code, eps, oriented):
        """Panel gap of paired rows: the least-squares placement's (correspondence ``code``) when
        it is within eps (the best placement can only be closer, so the face is within the
        tolerance either way), the exact smallest over every correspondence otherwise."""
        m = a.shape[0]
        nperm = 3 if oriented else 6
        gap = np.empty(m)
        for i in range(m):
            p = code[i] // 2
            refl = code[i] % 2 == 1
            cr, ci = _turn(a, i, b, i, p, refl)
            g, _ = _placed(a, i, b, i, p, refl, cr, ci)
            g = np.sqrt(g)
            if g > eps:
                g, _, _ = _gap_one(a, i, b, i, nperm)
            gap[i] = g
        return gap


    @njit
    def compressed_k(major, minor, n_major):
        """The compressed pattern of the entries (major, minor), duplicates summed, minor indices
        ascending within each major: (position of every entry in the data array, minor index of
        every stored entry, pointers).  A counting sort by major, then an insertion sort of each
        major's few entries: linear where ``np.unique`` sorts every key."""
        N = major.shape[0]
        cnt = np.zeros(n_major + 1, np.int64)
        for e in range(N):
            cnt[major[e] + 1] += 1
        for j in range(n_major):
            cnt[j + 1] += cnt[j]
        fill = cnt[:-1].copy()
        perm = np.empty(N, np.int64)
        for e in range(N):
            perm[fill[major[e]]] = e
            fill[major[e]] += 1
        inv = np.empty(N, np.int64)
        idx = np.empty(N, np.int32)
        ptr = np.zeros(n_major + 1, np.int32)
        nnz = 0
        for j in range(n_major):
            lo, hi = cnt[j], cnt[j + 1]
            for q in range(lo + 1, hi):     # insertion sort of the segment by minor
                e = perm[q]
                r = q - 1
                while r >= lo and minor[perm[r]] > minor[e]:
                    perm[r + 1] = perm[r]
                    r -= 1
                perm[r + 1] = e
            prev = -1
            for q in range(lo, hi):
                e = perm[q]
                if minor[e] != prev:
                    idx[nnz] = minor[e]
                    nnz += 1
                    prev = minor[e]
                inv[e] = nnz - 1
            ptr[j + 1] = nnz
        return inv, idx[:nnz].copy(), ptr


def class_keys(b: np.ndarray):
    """The classes' sorted side lengths in ascending order of the largest side, and that order."""
    z = np.asarray(b, complex)
    s = np.sort(np.abs(z[:, [1, 2, 0]] - z), axis=1)
    order = np.argsort(s[:, 2], kind="stable").astype(np.int64)
    return np.ascontiguousarray(s[order]), order


def _samples() -> dict:
    """name -> a call of that kernel on a tiny input of the types the engine passes (both
    orientations where the kernel takes one)."""
    rng = np.random.default_rng(0)
    a = np.ascontiguousarray(rng.normal(size=(4, 3)) + 1j * rng.normal(size=(4, 3)))
    a -= a.mean(1, keepdims=True)
    b = a[:2].copy()
    s, order = class_keys(b)
    lab = np.array([0, 1, 1, 0], np.int64)
    none = np.full(4, -1, np.int64)
    X = rng.normal(size=(4, 3))
    F = np.array([[0, 1, 2], [0, 2, 3]], np.int64)
    vf_ptr = np.array([0, 2, 3, 5, 6], np.int64)
    vf_idx = np.array([0, 1, 0, 0, 1, 1], np.int64)
    TT = np.array([[-1, -1, 1], [0, -1, -1]], np.int64)
    both = (False, True)

    def frames():
        return frames_k(X[F])

    def targets():
        c, e1, e2, nrm, fa = frames_k(X[F])
        for adaptive in both:
            targets_k(fa, fa, np.array([0, 1]), np.array([0, 0]), np.array([True, False]), c, e1,
                      e2, nrm, nrm, nrm, 0.1, adaptive, 4.0, 10.0)
    return {
        "pair_distance_k": lambda: [pair_distance_k(a, a, o) for o in both],
        "pair_gap_k": lambda: [pair_gap_k(a, a, o) for o in both],
        "gap_of_code_k": lambda: [gap_of_code_k(a, a, np.zeros(4, np.int64), 0.0, o) for o in both],
        "nearest_k": lambda: [nearest_k(a, b, s, order, none, o) for o in both],
        "second_nearest_k": lambda: [second_nearest_k(a, b, s, order, lab, o) for o in both],
        "smallest_gap_k": lambda: [smallest_gap_k(a, b, s, order, lab, o) for o in both],
        "fit_step_k": lambda: [fit_step_k(a, lab, b, np.ones(4), o) for o in both],
        "frames_k": frames,
        "targets_k": targets,
        "closest_walk_k": lambda: closest_walk_k(X, F, vf_ptr, vf_idx, TT, X[:2] + 0.01,
                                                 np.array([0, 1], np.int64), 8),
        "compressed_k": lambda: compressed_k(np.array([1, 0, 1], np.int64),
                                             np.array([2, 0, 2], np.int64), 2),
    }


#: the kernels warm_up compiles, with the seconds each took to compile (numba 0.68, one busy
#: core); the kernels of one line share helpers and compile in the same process
_COMPILE_GROUPS = ((("nearest_k", "second_nearest_k"), 7.5), (("closest_walk_k",), 5.8),
                   (("pair_gap_k", "gap_of_code_k", "smallest_gap_k"), 7.0),
                   (("fit_step_k",), 4.6), (("pair_distance_k",), 4.4), (("compressed_k",), 4.4),
                   (("targets_k", "frames_k"), 6.7))
KERNELS = tuple(n for names, _ in _COMPILE_GROUPS for n in names)


def on_disk() -> Optional[bool]:
    """Whether numba's disk cache holds every kernel for this source file: True (warm_up only
    loads them), False (warm_up compiles: the first run on a machine, or after an upgrade), None
    (cannot tell: no numba, or a numba whose cache reads differently)."""
    return cached(*(globals()[n] for n in KERNELS))


def cached(*dispatchers) -> Optional[bool]:
    """:func:`on_disk` for any compiled functions of the package (``fab.shelves``' packer)."""
    if not AVAILABLE:
        return None
    try:
        return all(bool(d._cache._cache_file._load_index()) for d in dispatchers)
    except Exception:  # noqa: BLE001 - a private numba API: unknown rather than wrong
        return None


def _compile(names) -> None:
    calls = _samples()
    for n in names:
        calls[n]()


def _plan(jobs: int) -> list:
    """The compile groups dealt into ``jobs`` lists of kernel names, longest first (LPT)."""
    bins = [[0.0, []] for _ in range(max(1, jobs))]
    for names, cost in sorted(_COMPILE_GROUPS, key=lambda g: -g[1]):
        b = min(bins, key=lambda x: x[0])
        b[0] += cost
        b[1].extend(names)
    return [names for _, names in bins if names]


class _CompileLock:
    """A lock file beside numba's cache, so that worker processes started together (a server's
    solvers, a batch's pool) compile once and the others load: a file created exclusively, taken
    over when older than ``stale`` seconds (a process killed while compiling)."""

    def __init__(self, stale: float = 900.0):
        self.path = None
        self.stale = stale
        try:
            self.path = os.path.join(pair_distance_k._cache._cache_path, "equiclass-compile.lock")
        except Exception:  # noqa: BLE001 - no lock: at worst two processes compile
            pass

    def __enter__(self):
        while self.path:
            try:
                os.close(os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
                return self
            except FileExistsError:
                try:
                    if time.time() - os.path.getmtime(self.path) > self.stale:
                        os.unlink(self.path)
                except OSError:
                    pass
                time.sleep(0.2)
            except OSError:      # a read-only cache folder: numba caches elsewhere or not at all
                self.path = None
        return self

    def __exit__(self, *exc):
        if self.path:
            try:
                os.unlink(self.path)
            except OSError:
                pass


def compile_lock() -> _CompileLock:
    """The lock file beside numba's cache that processes compiling together share (a context
    manager): the first compiles, the others wait and then load from the cache."""
    return _CompileLock()


def warm_up(notify: Optional[Callable[[str], None]] = None, jobs: Optional[int] = None) -> None:
    """Load every kernel from numba's disk cache (compiling them first when it lacks them, see
    :func:`ensure_compiled`), e.g. in a server worker or a batch worker before its first mesh, or
    in the CLI before the solve."""
    global _WARM
    if not AVAILABLE or _WARM:
        return
    ensure_compiled(notify, jobs)
    _compile(KERNELS)
    _WARM = True


_WARM = False   # every kernel loaded in this process


def ensure_compiled(notify: Optional[Callable[[str], None]] = None,
                    jobs: Optional[int] = None) -> bool:
    """Compile the kernels into numba's disk cache when it lacks them (the first run on a
    machine, or after an upgrade); True when it did.

    ``notify(message)`` is told before and after.  The compile is spread over ``jobs`` processes,
    this one included (default: the cores, at most 4); this one keeps its share loaded.
    Processes that get here at the same time compile once (a lock file beside the cache): the
    others wait and then load."""
    if not AVAILABLE or on_disk() is not False:
        return False
    with _CompileLock():
        if on_disk() is not False:   # compiled meanwhile by the holder of the lock
            return False
        t0 = time.perf_counter()
        if notify:
            told()
            notify("first run on this machine: compiling the engine's kernels (once; later "
                   "runs load them from the disk cache)")
        _compile_spread(jobs)
        if notify:
            notify(f"kernels compiled in {time.perf_counter() - t0:.1f} s")
    return True


def _compile_spread(jobs: Optional[int]) -> None:
    """Compile the kernels into the disk cache in ``jobs`` processes at once, this one
    included.  A helper process that fails only leaves its kernels to this one."""
    n = max(1, min(int(jobs or os.cpu_count() or 1), 4))
    plan = _plan(n)
    procs = []
    if len(plan) > 1 and sys.executable:
        root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [root] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
        code = "import sys\nfrom equiclass.core import kernels\nkernels._compile(sys.argv[1:])"
        for names in plan[1:]:
            try:
                procs.append(subprocess.Popen([sys.executable, "-c", code, *names], env=env,
                                              stdin=subprocess.DEVNULL,
                                              stdout=subprocess.DEVNULL,
                                              stderr=subprocess.DEVNULL))
            except OSError:
                break
    _compile(plan[0])
    for p in procs:
        try:
            p.wait(timeout=900)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


# ------------------------------------------------------------------------------------------
# the notice of a compile nobody announced (the Python API's first discretize, the first nesting)

#: called once a process with a sentence when one of the package's compiled functions starts
#: compiling and no warm-up has said so (:func:`ensure_compiled` with ``notify``): the Python
#: API's first ``discretize`` on a machine, the nesting's first packing.  None: a warning on the
#: ``equiclass`` logger (one line on stderr unless logging is configured otherwise, as matplotlib
#: does when it builds its font cache).  The CLI sets its own line, or silence with ``--quiet``.
compile_notice: Optional[Callable[[str], None]] = None
_TOLD = False
COMPILE_MESSAGE = ("compiling equiclass's kernels on first use (once on this machine, a minute or "
                   "so; later runs load them from the disk cache)")


def told() -> None:
    """Mark the compile of this process as announced (a warm-up's own note said it)."""
    global _TOLD
    _TOLD = True


def _first_compile(dispatcher) -> None:
    global _TOLD
    func = getattr(dispatcher, "py_func", None)
    if _TOLD or not str(getattr(func, "__module__", "")).startswith("equiclass."):
        return
    _TOLD = True
    if compile_notice is not None:
        compile_notice(COMPILE_MESSAGE)
    else:
        logging.getLogger("equiclass").warning(COMPILE_MESSAGE)


if AVAILABLE:
    try:
        from numba.core import event as _event

        class _CompileWatch(_event.Listener):
            """numba's "numba:compile" event starts only on a disk-cache miss: a real compile."""

            def on_start(self, event):
                try:
                    _first_compile(event.data["dispatcher"])
                except Exception:  # noqa: BLE001 - a notice must never break a compile
                    pass

            def on_end(self, event):
                pass

        _event.register("numba:compile", _CompileWatch())
    except Exception:  # noqa: BLE001 - a numba without the event API: no notice
        pass
