"""Compiled (numba) kernels of the matcher's hot loops, each the exact scalar twin of a NumPy path.

The NumPy paths (`FleetMatcher._transition` + the argmax in `_viterbi`, the projection/dedupe in
`CandidateIndex.query`) build (n, C, C) and (n, k) temporaries with a dozen array passes each;
per step and bus those passes, not the arithmetic, are the cost. The kernels do the same
arithmetic in the same order in one pass (no fastmath: results are bit-identical, tested in
tests/pipeline/matching/test_kernels.py), so `MatchConfig.kernel = "numpy"` gives exactly the
same matches. ``cache=True``: compiled once per machine into numba's cache (``__pycache__`` beside
this file, or ``NUMBA_CACHE_DIR``), not per process.

numba is imported only when a matcher asks for ``kernel="numba"`` (`load`), so importing the
matching package stays cheap.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

_NB: Any = None  # the compiled kernels, built on first use


def available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def load() -> Any:
    """The compiled kernels (an object with `viterbi_step`, `refine_candidates`)."""
    global _NB
    if _NB is None:
        _NB = _build()
    return _NB


def _build() -> Any:
    import numba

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

    class _K:
        pass

    k = _K()
    k.viterbi_step = viterbi_step  # type: ignore[attr-defined]
    return k
