"""The compiled matcher kernels (numba) against the NumPy path they replace: bit-identical scores,
back-pointers, candidates and crossings (`MatchConfig.kernel`), on the real Singapore extract."""

from __future__ import annotations

import numpy as np

from busride.pipeline.matching import FleetMatcher, kernels
from busride.pipeline.matching.synth import make_trace
from tests.network_helpers import path, singapore

ROUTES = ["315-1", "317-1", "73-1", "136-1"]


def _fleet_run(kernel: str):
    """Eight buses on four routes (outliers, a stop, a dropout), pushed together second by second."""
    net = singapore()
    traces = [make_trace(net, path(r), sigma_m=7.0, outlier_frac=0.02, stops=((300.0, 15.0),),
                         dropouts=((100.0, 140.0),), seed=70 + i) for i, r in enumerate(ROUTES * 2)]
    m = FleetMatcher(net, keep_matched=True, kernel=kernel)
    out = []
    for k in range(max(len(tr.t_s) for tr in traces)):
        ids = [f"bus{i}" for i, tr in enumerate(traces) if k < len(tr.t_s)]
        tr_k = [traces[int(b[3:])] for b in ids]
        out += m.push(ids, [tr.t_s[k] for tr in tr_k], [tr.lat[k] for tr in tr_k], [tr.lon[k] for tr in tr_k])
    out += m.flush()
    return m, out


def test_numba_kernels_give_exactly_the_numpy_matches():
    assert kernels.available()  # a pinned dependency: the default path must be the compiled one
    (mn, cn), (mp, cp) = _fleet_run("numba"), _fleet_run("numpy")
    assert mn.kernel == "numba" and mp.kernel == "numpy"
    assert len(cn) >= 100
    assert repr(cn) == repr(cp)  # repr: NaN fields (speed of a one-fix pass) compare equal as text
    a, b = mn.pop_matched(), mp.pop_matched()
    assert a.bus_id == b.bus_id and len(a.t_s) > 1000
    for f in ("t_s", "section", "offset_m", "dist_m", "segment", "held", "run_start"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert mn.stats == mp.stats


def test_viterbi_kernel_equals_transition_and_argmax_on_random_steps():
    """Random previous/next candidate sets on real sections (some missing, some on the same section,
    some on the twin, some -inf scores): the fused kernel = `_transition` + max over the previous step."""
    net = singapore()
    m = FleetMatcher(net, kernel="numba")
    seg, C, rng = m.seg, m.C, np.random.default_rng(5)
    n = 300
    base = rng.integers(0, seg.n_sections, n)
    near = np.array([np.nonzero(seg.sec_start == seg.sec_end[s])[0][:1].tolist() or [s] for s in base])[:, 0]
    pick = rng.integers(0, 3, (n, C))
    twin = np.where(seg.sec_reverse[base] >= 0, seg.sec_reverse[base], base)
    ns = np.where(pick == 0, base[:, None], np.where(pick == 1, near[:, None], twin[:, None]))
    ps = np.where(rng.random((n, C)) < 0.5, base[:, None], ns[:, ::-1])
    po = rng.random((n, C)) * seg.sec_length[ps]
    no = rng.random((n, C)) * seg.sec_length[ns]
    pdist = np.where(rng.random((n, C)) < 0.1, np.inf, rng.random((n, C)) * 20)
    ndist = np.where(rng.random((n, C)) < 0.1, np.inf, rng.random((n, C)) * 20)
    score = np.where(rng.random((n, C)) < 0.1, -np.inf, -rng.random((n, C)) * 5)
    loge = np.where(np.isfinite(ndist), -rng.random((n, C)) * 3, -np.inf)
    slots = np.arange(n)
    m._slots([f"b{i}" for i in range(n)])
    st, prev = m.state, np.zeros(n, np.int64)
    st.r_sec[slots, 0], st.r_off[slots, 0], st.r_dist[slots, 0], st.score[slots] = ps, po, pdist, score
    from busride.pipeline.matching.matcher import _Fixes

    fx = _Fixes(slots, np.full(n, 10.0), np.zeros((n, 2)), None, np.full(n, 7.0), ns, no, ndist,
                np.ones(n, bool), rng.random(n) * 3 + 0.5, rng.random(n) * 40)
    new, bp = m._viterbi_nb(fx, prev, loge)
    tot = score[:, :, None] + m._transition(fx, prev)
    j = np.argmax(tot, axis=1)
    np.testing.assert_array_equal(bp, j)
    np.testing.assert_array_equal(new, np.take_along_axis(tot, j[:, None, :], 1)[:, 0, :] + loge)
    assert np.isfinite(new).mean() > 0.3  # the cases are not all infeasible
