"""Fleet cross-calibration: each bus's gain from the segments it shares with other buses.

Model (docs/calibration.md §Fleet cross-calibration): for a usable pass i of bus b over segment s,

    y_i = log IRI_i = s_seg + g_bus + e_i

IRI rather than BRI: IRI = BRI / b1(v) has the speed dependence of BRI removed, so what is left per
bus is its gain (seat pad, mount, sensor). The segment effects absorb the road; a bus's gain is
identified only through segments it shares with other buses (a segment one bus alone drives says
nothing about that bus), and only up to a constant per connected group of buses: each group is
anchored so that its median bus has gain 1 (or the mean of given anchor buses — e.g. field-calibrated
ones — is 1).

Solve: passes are pooled per (bus, segment) cell (mean y, weight = passes); the segment effects are
eliminated in closed form (per segment a weighted mean), leaving the sparse bus × bus system
``A g = r`` with ``A = diag(W_b) − W diag(1/W_s) Wᵀ`` (scipy.sparse; one bus per group pinned, then
re-anchored). Outlying cells are down-weighted by Huber IRLS (three rounds, c = 1.345 robust σ).
The 95 % interval per bus is a percentile bootstrap over *segments* (a segment's passes stay
together: they share its road error), with the final weights, seeded, widened by the **anchor's own
uncertainty**: a group anchored to its median bus is right only if that bus's reading is exact; the
median of n buses drawn from the fleet's spread of readings s (robust SD of the fitted log gains
around their group's median, pooled over the groups) errs by ≈ 1.2533 · s / √n (one bus alone: s).
That error is shared by every bus of the group — so by every pass of a segment, whose buses are all of
one group (a shared segment is what links them). Anchor buses (field-calibrated ones) are taken as
exact: no anchor term for their group.

**Reference segments** (a profiler survey: segment → IRI) anchor a group from outside instead: its
level is set so that the median over its surveyed segments of (segment effect − log reference IRI)
is 0 — the group's buses' whole reading (sensor gain *and* what their mechanics add on those roads)
is then tied to the survey, which its median bus cannot be (an isolated route group of three light
seats reads ≈ 5 % high together; docs/estimators.md). Order of precedence per group: anchor buses,
then reference segments (≥ 1 driven by the group), then the median bus. The anchor SE of a
referenced group is 1.2533 · σ / √m for m surveyed segments, σ the pooled SD of a surveyed segment's
offset about its group's (the survey's error and the estimator's own error on that road: a group
tied to three roads inherits their errors; at least the survey's stated SE).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
from scipy import sparse, stats
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import spsolve

from busride.core.csvinput import DEFAULT_SURVEY_SE

HUBER_C = 1.345
_MAD = 1.4826


@dataclass(frozen=True)
class FleetFit:
    """Per bus (index order of ``bus_ids``): log gain, 95 % CI of the gain, passes, shared segments,
    group (connected component; 0 = the largest); per segment its effect; per pass its residual
    against the fleet without the bus's gain (``y − s_seg``, what drift detection watches)."""

    bus_ids: list[str]
    log_gain: np.ndarray
    gain_ci_low: np.ndarray
    gain_ci_high: np.ndarray
    passes: np.ndarray
    shared_segments: np.ndarray
    group: np.ndarray
    segment_ids: list[str]
    segment_effect: np.ndarray
    pass_offset: np.ndarray      # y_i − s_seg(i), per input pass
    sigma: float                 # robust σ of one pass's residual y − s − g (log units)
    anchor_se: np.ndarray | None = None   # per bus: SE of its group's anchor (log units; module doc)
    anchored_by: tuple[str, ...] = ()     # per bus: "buses", "reference" or "median" (module doc)
    reference_segments: np.ndarray | None = None   # per bus: surveyed segments anchoring its group

    @property
    def gain(self) -> np.ndarray:
        return np.exp(self.log_gain)


def _solve(bi: np.ndarray, si: np.ndarray, ybar: np.ndarray, w: np.ndarray, n_bus: int, n_seg: int,
           groups: np.ndarray, anchor: np.ndarray | None,
           ref_log: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Weighted LS of cell means on bus + segment effects; anchored per group (module doc).
    ``ref_log``: per segment the log reference IRI (NaN: not surveyed)."""
    W = sparse.csr_matrix((w, (bi, si)), shape=(n_bus, n_seg))
    WY = sparse.csr_matrix((w * ybar, (bi, si)), shape=(n_bus, n_seg))
    ws = np.asarray(W.sum(axis=0)).ravel()
    inv_ws = np.divide(1.0, ws, out=np.zeros_like(ws), where=ws > 0)
    wb = np.asarray(W.sum(axis=1)).ravel()
    seg_mean = np.asarray(WY.sum(axis=0)).ravel() * inv_ws
    A = (sparse.diags(wb) - W @ sparse.diags(inv_ws) @ W.T).tocsr()
    r = np.asarray(WY.sum(axis=1)).ravel() - W @ seg_mean
    g = np.zeros(n_bus)
    pinned = np.zeros(n_bus, bool)
    for k in np.unique(groups):  # pin the first bus of each group (the system is singular per group)
        pinned[np.flatnonzero(groups == k)[0]] = True
    free = np.flatnonzero(~pinned)
    if free.size:
        g[free] = spsolve(A[free][:, free].tocsc(), r[free]) if free.size > 1 else r[free] / A[free[0], free[0]]
    for k in np.unique(groups):  # re-anchor each group: median bus (or the anchors' mean) at gain 1
        sel = groups == k
        ref = sel & anchor if anchor is not None and (sel & anchor).any() else None
        g[sel] -= g[ref].mean() if ref is not None else np.median(g[sel])
    s = (np.asarray(WY.sum(axis=0)).ravel() - W.T @ g) * inv_ws
    if ref_log is not None:      # groups without anchor buses: tied to their surveyed segments
        seg_group = np.full(n_seg, -1)
        seg_group[si] = groups[bi]
        surveyed = np.isfinite(ref_log) & (ws > 0)
        for k in np.unique(groups):
            sel = groups == k
            on = surveyed & (seg_group == k)
            if (anchor is not None and (sel & anchor).any()) or not on.any():
                continue
            c = float(np.median(s[on] - ref_log[on]))
            g[sel] += c
            s[seg_group == k] -= c
    return g, s


def fit_fleet_gains(bus: Sequence[str], segment: Sequence[str], log_iri: np.ndarray, *,
                    anchor_buses: Sequence[str] = (), bootstrap: int = 200, seed: int = 0,
                    confidence: float = 0.95, reference: Mapping[str, float] | None = None,
                    reference_rel_se: float = DEFAULT_SURVEY_SE) -> FleetFit:
    """Gains of every bus in ``bus`` from passes (bus, segment, log IRI), vectorised (module doc).
    ``reference``: segment id → surveyed IRI (m/km, > 0), with the survey's relative SE per segment
    ``reference_rel_se``; surveyed segments no bus drove are ignored."""
    y = np.asarray(log_iri, float)
    if not (len(bus) == len(segment) == y.size):
        raise ValueError("bus, segment and log_iri must have the same length")
    if not np.all(np.isfinite(y)):
        raise ValueError("log_iri must be finite (leave out passes with IRI ≤ 0 or NaN)")
    bus_ids, pb = np.unique(np.asarray(bus, dtype=object).astype(str), return_inverse=True)
    seg_ids, ps = np.unique(np.asarray(segment, dtype=object).astype(str), return_inverse=True)
    nb, ns = bus_ids.size, seg_ids.size
    cell, pc = np.unique(pb.astype(np.int64) * ns + ps, return_inverse=True)
    bi, si = (cell // ns).astype(np.int64), (cell % ns).astype(np.int64)
    cnt = np.bincount(pc, minlength=cell.size).astype(float)
    ybar = np.bincount(pc, weights=y, minlength=cell.size) / cnt
    buses_on_seg = np.bincount(si, minlength=ns)
    shared = np.bincount(bi, weights=(buses_on_seg[si] >= 2).astype(float), minlength=nb).astype(int)
    passes = np.bincount(pb, minlength=nb)
    # groups: buses linked through a segment two of them drive
    multi = buses_on_seg[si] >= 2
    link = sparse.csr_matrix((np.ones(int(multi.sum())), (bi[multi], si[multi])), shape=(nb, ns))
    _, comp = connected_components(link @ link.T, directed=False)
    sizes = np.bincount(comp)
    order = np.argsort(-sizes, kind="stable")        # group 0 = the largest
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    groups = rank[comp]
    anchor = np.isin(bus_ids, list(anchor_buses)) if anchor_buses else None
    ref_log = _reference_log(seg_ids, reference)
    w = cnt.copy()
    for _ in range(3):  # Huber IRLS on the cells
        g, s = _solve(bi, si, ybar, w, nb, ns, groups, anchor, ref_log)
        e = ybar - s[si] - g[bi]
        u = e * np.sqrt(cnt)
        info = multi & (cnt > 0)
        sig = _MAD * np.median(np.abs(u[info])) if info.any() else 1.0
        sig = sig if sig > 0 else 1.0
        w = cnt * np.minimum(1.0, HUBER_C * sig / np.maximum(np.abs(u), 1e-12))
    g, s = _solve(bi, si, ybar, w, nb, ns, groups, anchor, ref_log)
    resid = y - s[ps] - g[pb]
    sigma = float(_MAD * np.median(np.abs(resid - np.median(resid)))) if y.size else float("nan")
    lo = np.full(nb, np.nan)
    hi = np.full(nb, np.nan)
    n_ref = _reference_count(si, bi, groups, ref_log, nb)
    anchor_se = _anchor_se(g, groups, anchor, n_ref, _reference_spread(s, ref_log, si, bi, groups, reference_rel_se))
    if bootstrap > 0 and ns > 1:
        rng = np.random.default_rng(seed)
        draws = np.empty((bootstrap, nb))
        for k in range(bootstrap):  # resample segments with all their passes
            m = rng.multinomial(ns, np.full(ns, 1.0 / ns)).astype(float)
            wk = w * m[si]
            keep = wk > 0
            draws[k], _ = _solve(bi[keep], si[keep], ybar[keep], wk[keep], nb, ns, groups, anchor, ref_log)
        a = (1 - confidence) / 2
        q_lo, q_hi = np.minimum(np.quantile(draws, a, axis=0), g), np.maximum(np.quantile(draws, 1 - a, axis=0), g)
        z = float(stats.norm.ppf(1 - a))
        lo = np.exp(g - np.hypot(g - q_lo, z * anchor_se))
        hi = np.exp(g + np.hypot(q_hi - g, z * anchor_se))
    by = tuple("buses" if anchor is not None and (anchor & (groups == groups[b])).any()
               else "reference" if n_ref[b] > 0 else "median" for b in range(nb))
    return FleetFit(list(bus_ids), g, lo, hi, passes, shared, groups, list(seg_ids), s, y - s[ps], sigma, anchor_se,
                    by, n_ref)


def _reference_log(seg_ids: np.ndarray, reference: Mapping[str, float] | None) -> np.ndarray | None:
    """Per segment (index order) the log surveyed IRI, NaN where not surveyed; None without a survey."""
    if not reference:
        return None
    vals = np.array([float(v) for v in reference.values()], float)
    if not np.all(np.isfinite(vals) & (vals > 0)):
        raise ValueError("reference IRIs must be finite and > 0")
    ref = dict(zip((str(k) for k in reference), np.log(vals)))
    return np.array([ref.get(str(sid), np.nan) for sid in seg_ids], float)


def _reference_count(si: np.ndarray, bi: np.ndarray, groups: np.ndarray, ref_log: np.ndarray | None,
                     nb: int) -> np.ndarray:
    """Per bus, how many surveyed segments its group's buses drove (the references anchoring it)."""
    out = np.zeros(nb, int)
    if ref_log is None:
        return out
    cells = np.isfinite(ref_log[si])
    for k in np.unique(groups):
        out[groups == k] = np.unique(si[cells & (groups[bi] == k)]).size
    return out


def _reference_spread(s: np.ndarray, ref_log: np.ndarray | None, si: np.ndarray, bi: np.ndarray, groups: np.ndarray,
                      reference_rel_se: float) -> float:
    """The SD (log units) of one surveyed segment's offset, segment effect − log surveyed IRI, about
    its group's mean, pooled over the groups with ≥ 2 surveyed segments (n − 1 per group): the
    survey's own error *and* the estimator's error on that road, which the group's level inherits
    from the few segments it is tied to. At least the survey's stated SE."""
    if ref_log is None:
        return reference_rel_se
    seg_group = np.full(s.size, -1)
    seg_group[si] = groups[bi]
    on = np.isfinite(ref_log) & (seg_group >= 0)
    d, k = s[on] - ref_log[on], seg_group[on]
    ss = dof = 0.0
    for grp in np.unique(k):
        x = d[k == grp]
        if x.size >= 2:
            ss += float(np.sum((x - x.mean()) ** 2))
            dof += x.size - 1
    return max(float(np.sqrt(ss / dof)) if dof else 0.0, reference_rel_se)


def _anchor_se(g: np.ndarray, groups: np.ndarray, anchor: np.ndarray | None, n_ref: np.ndarray | None = None,
               reference_spread: float = 0.0) -> np.ndarray:
    """Per bus, the SE (log units) of its group's anchor (module doc): 1.2533 · s / √n for a group of n
    buses anchored to its median, s the robust SD of the log gains around their groups' medians (pooled
    over the groups of ≥ 2 buses); 0 for a group anchored to given buses; s for a one-bus group;
    1.2533 · σ / √m for a group anchored to the median of m surveyed segments (σ: `_reference_spread`)."""
    out = np.zeros(g.size)
    dev = np.concatenate([g[groups == k] - np.median(g[groups == k]) for k in np.unique(groups)
                          if np.sum(groups == k) >= 2] or [np.zeros(0)])
    spread = _MAD * float(np.median(np.abs(dev))) if dev.size else 0.0
    for k in np.unique(groups):
        sel = groups == k
        if anchor is not None and (sel & anchor).any():
            continue
        m = int(n_ref[sel][0]) if n_ref is not None else 0
        if m > 0:
            out[sel] = (1.2533 if m > 2 else 1.0) * reference_spread / np.sqrt(m)   # the median of 1 or 2 is their mean
            continue
        n = int(sel.sum())
        out[sel] = spread if n == 1 else 1.2533 * spread / np.sqrt(n)
    return out
