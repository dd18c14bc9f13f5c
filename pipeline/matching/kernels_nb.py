"""The numba kernels themselves (see kernels.py: why, and the NumPy paths they equal bit for bit).

Module-level functions, so that numba can cache them (``cache=True``: compiled once per machine,
loaded from the cache by every later process); imported only through `kernels.load`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

njit = numba.njit(cache=True, nogil=True)


@njit
def _lookup(keys: np.ndarray, dist: np.ndarray, q: np.int64) -> float:
    # = SectionGraph.lookup for one pair: np.searchsorted (left) + clip + equality
    n = keys.shape[0]
    if n == 0:
        return math.inf
    lo, hi = 0, n
    while lo < hi:
        mid = (lo + hi) >> 1
        if keys[mid] < q:
            lo = mid + 1
        else:
            hi = mid
    i = min(lo, n - 1)
    return dist[i] if keys[i] == q else math.inf

@njit
def viterbi_step(score, ps, po, pvalid, ns, no, nfinite, dt, dgc, loge, sec_length, sec_start, sec_end,
                 sec_reverse, keys, gdist, n_nodes, back_tol, uturn, vmax, beta):
    """New scores and back-pointers (n, C) of the moving buses: the transition of
    `FleetMatcher._transition` and the max over the previous step of `_viterbi`, fused."""
    n, C = ns.shape
    new = np.empty((n, C))
    bp = np.empty((n, C), np.int64)
    for b in range(n):
        lim = vmax * dt[b] + 2 * back_tol
        for c in range(C):
            best = -math.inf
            jb = 0
            for p in range(C):
                s_p = ps[b, p]
                Lp = sec_length[s_p]
                fwd = no[b, c] - po[b, p]
                same = s_p == ns[b, c]
                along = same and fwd >= -back_tol
                if pvalid[b, p] and nfinite[b, c] and not along:
                    D = _lookup(keys, gdist, np.int64(sec_end[s_p]) * n_nodes + np.int64(sec_start[ns[b, c]]))
                else:
                    D = math.inf
                dgraph = (Lp - po[b, p]) + D + no[b, c]
                dtwin = abs(no[b, c] - (Lp - po[b, p]))
                use_twin = sec_reverse[s_p] == ns[b, c] and dtwin + uturn < dgraph
                if along:
                    d = abs(fwd)
                elif use_twin:
                    d = dtwin
                else:
                    d = dgraph
                if pvalid[b, p] and d <= lim:
                    pen = uturn if use_twin else 0.0
                    lt = -(abs(d - dgc[b]) + pen) / beta
                else:
                    lt = -math.inf
                t = score[b, p] + lt
                if t > best:
                    best = t
                    jb = p
            new[b, c] = best + loge[b, c]
            bp[b, c] = jb
    return new, bp

@njit
def _isort(key, order, n):
    # stable insertion sort of order[:n] by key (= np.argsort(kind="stable") on n ≤ ~30 items)
    for a in range(n):
        order[a] = a
    for a in range(1, n):
        v = order[a]
        kv = key[v]
        b = a - 1
        while b >= 0 and key[order[b]] > kv:
            order[b + 1] = order[b]
            b -= 1
        order[b + 1] = v

@njit
def refine_candidates(q, d, j, pt_sec, pt_piece, n_pieces, sec_ptr, sec_xy, sec_cum, sec_reverse, sec_length,
                      radius, max_cand):
    """`CandidateIndex.query` after the tree query: project each hit onto its polyline piece
    and the one before, keep one entry per section (the nearest), the ``max_cand`` nearest,
    then their twin directions — the NumPy path's operations, one fix at a time."""
    Q, kk = d.shape
    mc = min(max_cand, kk)
    out_s = np.empty((Q, 2 * mc), np.int64)
    out_c = np.empty((Q, 2 * mc))
    out_d = np.empty((Q, 2 * mc))
    s = np.empty(kk, np.int64)
    bd = np.empty(kk)
    bc = np.empty(kk)
    key = np.empty(kk)
    o1 = np.empty(kk, np.int64)
    o2 = np.empty(kk, np.int64)
    s1 = np.empty(kk, np.int64)
    d1 = np.empty(kk)
    c1 = np.empty(kk)
    for i in range(Q):
        qx, qy = q[i, 0], q[i, 1]
        for m in range(kk):
            ok = np.isfinite(d[i, m])
            jj = j[i, m] if ok else 0
            sm = pt_sec[jj]
            p0 = pt_piece[jj]
            best_d = np.inf
            best_c = 0.0
            hi = max(n_pieces[sm] - 1, 0)
            for dp in (-1, 0):
                p = min(max(p0 + dp, 0), hi)
                gi = sec_ptr[sm] + p
                gb = min(gi + 1, sec_ptr[sm + 1] - 1)
                ax, ay = sec_xy[gi, 0], sec_xy[gi, 1]
                abx, aby = sec_xy[gb, 0] - ax, sec_xy[gb, 1] - ay
                L2 = abx * abx + aby * aby
                t = ((qx - ax) * abx + (qy - ay) * aby) / (L2 if L2 > 0 else 1.0)
                t = min(max(t, 0.0), 1.0)
                dist = np.hypot(qx - (ax + t * abx), qy - (ay + t * aby))
                if dist < best_d:
                    best_d = dist
                    best_c = sec_cum[gi] + t * np.sqrt(L2)
            if not (ok and best_d <= radius):
                best_d = np.inf
            s[m], bd[m], bc[m] = sm, best_d, best_c
            key[m] = sm * 1e7 + min(best_d, 9e6)
        _isort(key, o1, kk)  # by section, then distance
        for m in range(kk):
            s1[m], d1[m], c1[m] = s[o1[m]], bd[o1[m]], bc[o1[m]]
        for m in range(kk - 1, 0, -1):
            if s1[m] == s1[m - 1]:
                d1[m] = np.inf  # one entry per section: its nearest
        _isort(d1, o2, kk)
        for m in range(mc):
            sm, dd, cc = s1[o2[m]], d1[o2[m]], c1[o2[m]]
            out_s[i, m], out_c[i, m], out_d[i, m] = sm, cc, dd
            r = sec_reverse[sm]
            if r >= 0 and np.isfinite(dd):
                out_s[i, mc + m], out_c[i, mc + m], out_d[i, mc + m] = r, sec_length[r] - cc, dd
            else:
                out_s[i, mc + m], out_c[i, mc + m], out_d[i, mc + m] = sm, cc, np.inf
    return out_s, out_c, out_d
