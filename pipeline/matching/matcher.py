"""Online fleet map matching: an HMM (Newson & Krumm 2009) with a fixed-lag Viterbi, vectorised
over all buses that sent a fix.

Per fix: candidates = road positions within ``radius`` (cKDTree, :mod:`candidates`); emission
``-½(d/σ)²``; transition ``-|route distance − great-circle distance|/β`` with route distances from
the bounded shortest-path table (:mod:`graph`): along the same section when moving forward (or
back by less than ``back_tol_m``, GPS jitter), via the junction graph otherwise, a mid-block U-turn
onto the twin section costs ``uturn_penalty_m`` extra. The Viterbi decision for a fix is emitted
``lag`` fixes later (backtracking from the newest best state) — or as soon as the paths of every
candidate within ``converge_margin`` nats of the best have merged at it (the on-line Viterbi's
convergence point, `_decide_converged`): on a plain road that is one fix behind the newest.

Robustness. A fix with no road within ``radius`` or implying a speed above ``vmax`` is an outlier
(skipped; after ``max_outliers`` in a row the run restarts at the next fix). A time gap above
``max_gap_s`` or a step with no feasible transition ends the run (all its pending decisions are
flushed) and starts a new one. Standstill: when the speed is below ``stand_speed_mps`` or (no
speed given) the last ``stand_window`` fixes lie within 3σ of their mean, the HMM state is held
(identity step), so jitter at a stop or signal cannot move the bus.

Lag in time at a standstill. A held step absorbs every fix of a stop, so a lag counted in steps
would only run out once the bus moves on: a bus that stops just after a segment end (a bus stop)
would keep that segment's pass back for the whole dwell. Once a bus has been held for
``hold_decide_s`` seconds its pending steps are decided at once (if the held step's best candidate
leads every candidate elsewhere — the other direction, another branch — by ``hold_decide_margin``
nats; a standing bus has no heading, so an ambiguous stop waits for the fixes after it),
backtracking from the held step
(held fixes add nothing to the HMM, so this is the decision the bus's next moving fix would start
from, minus the up to ``lag`` moving fixes after the stop that a count-based lag would have
waited for); the held step is handed to the crossing tracker at its first fix now and at its last
fix when the bus moves on, and the tracker is told the bus stands (`CrossingTracker.standing`),
so a boundary just before the stop is timed now — by the rule it would get anyway. An ambiguous
stop still has what every plausible path agrees on decided then (`_decide_fork`), including the
boundary at a junction node the bus crossed as it stopped, whatever branch it is on.

Route-aware mode: ``set_route(bus, route_path(network, route_id))``; candidates not on the route's sections pay
``off_route_penalty`` nats, so the route wins ties, but a real detour (fixes far from the route)
still matches the roads actually driven.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from busride.pipeline.matching import kernels as _kernels
from busride.pipeline.matching.cache import shared as _shared
from busride.pipeline.matching.candidates import CandidateIndex
from busride.pipeline.matching.crossings import Crossing, CrossingTracker
from busride.pipeline.matching.graph import SectionGraph
from busride.pipeline.matching.state import MatcherState
from busride.pipeline.network.model import Network
from busride.pipeline.network.segments import Segmentation


@dataclass
class MatchConfig:
    sigma_m: float = 7.0            # GPS σ when no hdop is given
    sigma_per_hdop_m: float = 5.0   # σ = hdop × this (clipped to [3, 50] m) when hdop is given
    beta_m: float = 10.0            # transition scale
    lag: int = 4                    # decisions are emitted this many fixes behind the newest
    radius_m: float = 60.0          # candidate search radius (at least 5σ is used)
    max_cand: int = 6               # distinct road lines per fix (×2 with the twin directions)
    max_gap_s: float = 30.0
    vmax_mps: float = 25.0          # 90 km/h: faster implied moves are outliers / infeasible
    outlier_sigmas: float = 4.0     # a fix farther than this many σ from every road is an outlier
    back_tol_m: float = 30.0
    uturn_penalty_m: float = 60.0
    off_route_penalty: float = 3.0
    heading_weight: float = 2.0     # nats for driving against a candidate road's direction
    stand_speed_mps: float = 0.5
    stand_window: int = 10          # fixes in the standstill test; 0 disables the hold
    hold_decide_s: float = 3.0      # a bus held this long (s) has its pending steps decided now; 0 = wait for `lag` moving fixes
    hold_decide_margin: float = 6.0  # … if its best candidate leads every one elsewhere by this many nats
    hold_twin_margin: float = 3.0   # … and the other direction of its road by this many
    hold_same_place_m: float = 20.0  # … elsewhere = farther than this along the road (a section end = the next one's start)
    hold_average_fixes: int = 4     # a standstill's position: the mean of its fixes, weighted as at most this many independent ones; 0 = its first fix alone
    converge_margin: float = 10.0   # decide a step before its lag once every candidate within this many nats of the best descends from one candidate there; 0 = the fixed lag alone
    converge_min_lag: int = 1       # … at least this many steps behind the newest (≥ 1: the newest may still absorb a standstill)
    max_outliers: int = 4
    graph_radius_m: float = 1000.0
    kernel: str = "numba"           # "numba": compiled kernels (kernels.py); "numpy": the reference path, same results


@dataclass
class Matched:
    """Decided positions (arrays of equal length)."""

    bus_id: list
    t_s: np.ndarray
    section: np.ndarray
    offset_m: np.ndarray
    dist_m: np.ndarray
    segment: np.ndarray
    x: np.ndarray
    y: np.ndarray
    held: np.ndarray
    run_start: np.ndarray  # True where a new run (after a gap / break) begins


@dataclass
class _Fixes:
    """The fixes of one round (at most one per bus) as parallel arrays; each phase narrows them."""

    slot: np.ndarray            # (n,) int64    bus slot
    t: np.ndarray               # (n,) float64  s
    xy: np.ndarray              # (n, 2)        metric
    speed: np.ndarray | None    # (n,) m/s, or None when the call gave no speeds
    sigma: np.ndarray           # (n,)          GPS σ (m)
    sec: np.ndarray             # (n, C) int64  candidate sections
    off: np.ndarray             # (n, C)        candidate chainage (m)
    dist: np.ndarray            # (n, C)        fix-to-candidate distance (m), inf = none
    # set once the gaps are handled (_gate); before that: placeholders of the right length
    running: np.ndarray         # (n,) bool     the bus has a previous fix in its current run
    dt: np.ndarray              # (n,)          s since that fix (1 where none)
    dgc: np.ndarray             # (n,)          straight-line distance from that fix (m)

    def __len__(self) -> int:
        return len(self.slot)

    def take(self, m: np.ndarray) -> _Fixes:
        return _Fixes(self.slot[m], self.t[m], self.xy[m], None if self.speed is None else self.speed[m],
                      self.sigma[m], self.sec[m], self.off[m], self.dist[m], self.running[m], self.dt[m],
                      self.dgc[m])


class FleetMatcher:
    """Online HMM map matcher for many buses at once (see module doc)."""

    def __init__(self, network: Network, lag_s: float | None = None, route_aware: bool = True,
                 segment_length: float | None = None, config: MatchConfig | None = None,
                 keep_matched: bool = False, **overrides: float) -> None:
        self.cfg = config or MatchConfig()
        for k, v in overrides.items():
            if not hasattr(self.cfg, k):
                raise TypeError(f"unknown matcher option {k!r}")
            setattr(self.cfg, k, v)
        if lag_s is not None:
            self.cfg.lag = max(1, int(round(lag_s)))  # 1 Hz fixes: one step per second
        self.network = network
        self.seg: Segmentation = network.segments(segment_length or network.default_segment_length)
        seg, radius = self.seg, self.cfg.graph_radius_m
        self.index: CandidateIndex = _shared(seg, "cand", lambda: CandidateIndex(seg))
        self.graph: SectionGraph = _shared(seg, f"graph{radius}", lambda: SectionGraph(seg, radius))
        self.tracker = CrossingTracker(self.seg, self.graph, self.cfg.sigma_m)
        if self.cfg.kernel not in ("numba", "numpy"):
            raise ValueError(f"matcher kernel must be 'numba' or 'numpy', not {self.cfg.kernel!r}")
        # the compiled kernels when numba is there (a pinned dependency); the NumPy path otherwise
        self.kernel = "numba" if self.cfg.kernel == "numba" and _kernels.available() else "numpy"
        self._nb: Any = _kernels.load() if self.kernel == "numba" else None
        self.route_aware = route_aware
        self.keep_matched = keep_matched
        self._matched: list[tuple[np.ndarray, ...]] = []
        self._slot: dict[Hashable, int] = {}
        self.bus_names: list[str] = []
        self.tracker.bus_names = self.bus_names
        self._route_ids: list[str] = []
        self._route_masks = np.zeros((0, self.seg.n_sections), bool)
        self.C = 2 * self.cfg.max_cand
        self.H = self.cfg.lag + 1
        self.state = MatcherState.empty(16, self.C, self.H, self.cfg.stand_window)
        self.tracker.ensure(16)
        self.stats = {"fixes": 0, "outliers": 0, "breaks": 0, "held": 0, "out_of_order": 0, "gaps": 0,
                      "dead_ends": 0, "fork_decided": 0, "standstills_averaged": 0}

    # ---- state ---------------------------------------------------------------------------------
    @property
    def cap(self) -> int:
        return self.state.capacity

    def _slots(self, bus_ids: list[Hashable]) -> np.ndarray:
        out = np.empty(len(bus_ids), np.int64)
        for i, b in enumerate(bus_ids):  # one dict lookup per fix; everything after is numpy
            s = self._slot.get(b)
            if s is None:
                s = self._slot[b] = len(self.bus_names)
                self.bus_names.append(str(b))
            out[i] = s
        if len(self.bus_names) > self.cap:
            cap = max(len(self.bus_names), 2 * self.cap)
            self.state = self.state.grown(cap)
            self.tracker.ensure(cap)
        return out

    @property
    def state_bytes_per_bus(self) -> float:
        return (self.state.nbytes + self.tracker.state.nbytes) / self.cap

    # ---- routes --------------------------------------------------------------------------------
    def set_route(self, bus_id: Hashable, route) -> None:
        """Prefer this route's sections for this bus: a :class:`~busride.pipeline.matching.RoutePath`
        (``route_path(network, route_id)`` makes one; build it once per route, not per bus), or None.

        A route id is not accepted here: matching a route line runs a matcher itself
        (`routes.route_path`), so that step lives above this class, not inside it.
        """
        s = self._slots([bus_id])[0]
        if route is None:
            self.state.route[s] = -1
            return
        if not hasattr(route, "sections"):
            raise TypeError(f"set_route: expected a RoutePath (see route_path) or None, got {route!r}")
        rp = route
        key = rp.route_id
        if key not in self._route_ids:
            mask = np.zeros(self.seg.n_sections, bool)
            mask[rp.all_sections if rp.all_sections is not None else rp.sections] = True
            self._route_ids.append(key)
            self._route_masks = np.vstack([self._route_masks, mask[None]])
        self.state.route[s] = self._route_ids.index(key)

    # ---- the online step -----------------------------------------------------------------------
    def push(self, bus_ids: str | int | Iterable[Hashable], t_s: ArrayLike, lat: ArrayLike, lon: ArrayLike,
             speed: ArrayLike | None = None, hdop: ArrayLike | None = None) -> list[Crossing]:
        """Newest fixes of any number of buses (a bus may appear several times, in time order)."""
        t_s = np.atleast_1d(np.asarray(t_s, float))
        n = len(t_s)
        ids: list[Hashable] = [bus_ids] * n if isinstance(bus_ids, (str, int)) else list(bus_ids)
        if len(ids) != n:
            raise ValueError(f"push: {len(ids)} bus ids for {n} fixes")
        lat = np.broadcast_to(np.asarray(lat, float), (n,))
        lon = np.broadcast_to(np.asarray(lon, float), (n,))
        spd = None if speed is None else np.broadcast_to(np.asarray(speed, float), (n,))
        hd = None if hdop is None else np.broadcast_to(np.asarray(hdop, float), (n,))
        ok = np.isfinite(t_s) & np.isfinite(lat) & np.isfinite(lon)
        self.stats["outliers"] += int((~ok).sum())
        slots = self._slots(ids)
        xy = self.network.to_xy(np.where(ok, lon, 0.0), np.where(ok, lat, 0.0))
        sig = np.full(n, self.cfg.sigma_m) if hd is None else np.clip(np.nan_to_num(hd, nan=self.cfg.sigma_m / self.cfg.sigma_per_hdop_m) * self.cfg.sigma_per_hdop_m, 3.0, 50.0)
        # rounds: the k-th fix of each bus in this call goes in round k
        order = np.argsort(slots, kind="stable")
        ss = slots[order]
        first = np.r_[True, ss[1:] != ss[:-1]]
        grp_start = np.maximum.accumulate(np.where(first, np.arange(n), 0))
        rank = np.empty(n, np.int64)
        rank[order] = np.arange(n) - grp_start
        # candidate search for every fix of the call at once (one tree query)
        cand = self.index.query(xy, max(self.cfg.radius_m, 5 * self.cfg.sigma_m), max_cand=self.cfg.max_cand, nb=self._nb)
        out: list[Crossing] = []
        for k in range(int(rank.max()) + 1 if n else 0):
            m = (rank == k) & ok
            if m.any():
                nm = int(m.sum())
                fx = _Fixes(slots[m], t_s[m], xy[m], None if spd is None else spd[m], sig[m],
                            cand[0][m], cand[1][m], cand[2][m], np.zeros(nm, bool), np.ones(nm), np.zeros(nm))
                out += self._step(fx)
        return out

    def _step(self, fx: _Fixes) -> list[Crossing]:
        """One HMM step for a round of fixes (at most one per bus). Each phase returns the fixes
        that go on (an outlier or a standing bus stops early); crossings come out in the order the
        phases produce them (runs ended by gaps, by outliers, by dead ends, then the decisions)."""
        self.stats["fixes"] += len(fx)
        out: list[Crossing] = []
        fx = self._drop_out_of_order(fx)
        if len(fx):
            fx = self._gate(fx, out)
            fx = self._drop_outliers(fx, out)
        if len(fx):
            self._record_window(fx)
            fx = self._hold_standstill(fx, out)
        if len(fx):
            out += self._emit_tails(fx.slot)
            loge = self._emission(fx)
            score, bp = self._viterbi(fx, loge, out)
            self._commit(fx, score, bp)
            out += self._decide(fx.slot)
        return out

    # ---- phases of a step ----------------------------------------------------------------------
    def _drop_out_of_order(self, fx: _Fixes) -> _Fixes:
        """A fix not newer than the bus's last one is dropped (and counted): the HMM only moves
        forward in time, and a re-sent or reordered fix must not rewind a bus."""
        st = self.state
        bad = st.has_last[fx.slot] & (fx.t <= st.last_t[fx.slot])
        self.stats["out_of_order"] += int(bad.sum())
        return fx.take(~bad)

    def _gate(self, fx: _Fixes, out: list[Crossing]) -> _Fixes:
        """End the run of each bus whose fix follows a gap above ``max_gap_s`` (too long for a
        transition to mean anything), then measure every fix against the bus's previous one."""
        st = self.state
        gap = st.has_last[fx.slot] & (fx.t - st.last_t[fx.slot] > self.cfg.max_gap_s)
        for s in fx.slot[gap]:
            self.stats["gaps"] += 1
            out += self._break(int(s))
        fx.running = st.has_last[fx.slot]
        fx.dt = np.where(fx.running, fx.t - st.last_t[fx.slot], 1.0)
        fx.dgc = np.hypot(*(fx.xy - st.last_xy[fx.slot]).T)
        return fx

    def _drop_outliers(self, fx: _Fixes, out: list[Crossing]) -> _Fixes:
        """A fix with no road within ``outlier_sigmas`` σ, or implying a move faster than
        ``vmax``, is skipped, not matched (one bad fix must not drag the path); after
        ``max_outliers`` in a row the bus's run ends (it is somewhere the HMM cannot follow)."""
        cfg, st = self.cfg, self.state
        none = ~(np.min(fx.dist, axis=1) <= cfg.outlier_sigmas * fx.sigma)
        jump = fx.running & (fx.dgc > cfg.vmax_mps * fx.dt + 3 * fx.sigma + 10.0)
        outl = none | jump
        if outl.any():
            self.stats["outliers"] += int(outl.sum())
            bo = fx.slot[outl]
            st.n_out[bo] += 1
            for s in bo[st.n_out[bo] > cfg.max_outliers]:
                out += self._break(int(s))
        fx = fx.take(~outl)
        st.n_out[fx.slot] = 0
        return fx

    def _record_window(self, fx: _Fixes) -> None:
        """Write the accepted fixes into each bus's window of the last ``stand_window`` positions
        (the evidence of the standstill test and of the heading term)."""
        Wn, st = self.cfg.stand_window, self.state
        if Wn > 0:
            st.w_xy[fx.slot, st.w_n[fx.slot] % Wn] = fx.xy
            st.w_n[fx.slot] += 1

    def _window(self, b: np.ndarray) -> np.ndarray:
        """The window of buses ``b``, oldest to newest: (n, W, 2)."""
        Wn, st = self.cfg.stand_window, self.state
        order = (st.w_n[b][:, None] + np.arange(Wn)[None, :]) % Wn
        return np.take_along_axis(st.w_xy[b], order[:, :, None], 1)

    def _standing(self, fx: _Fixes) -> np.ndarray:
        """Which buses stand: by the speed when every fix has one, else by the window (the mean of
        its older half vs its newer half: noise moves it by ~σ·sqrt(4/W), 2.3× that is the 99.9 %
        level, a bus at v by ~v·W/2); a fix's own speed, where given, overrides the window."""
        cfg, st, Wn = self.cfg, self.state, self.cfg.stand_window
        if Wn <= 0:
            return np.zeros(len(fx), bool)
        if fx.speed is not None and np.isfinite(fx.speed).all():
            return fx.speed < cfg.stand_speed_mps
        wx = self._window(fx.slot)
        h = Wn // 2
        disp = np.hypot(*(wx[:, h:].mean(axis=1) - wx[:, :h].mean(axis=1)).T)
        stand = (st.w_n[fx.slot] >= Wn) & (disp < 2.3 * fx.sigma * np.sqrt(4.0 / Wn))
        if fx.speed is not None:
            stand = np.where(np.isfinite(fx.speed), fx.speed < cfg.stand_speed_mps, stand)
        return stand

    def _hold_standstill(self, fx: _Fixes, out: list[Crossing]) -> _Fixes:
        """A standing bus makes no new HMM step: its current step absorbs the fix (held), so
        jitter at a stop or signal cannot move it; the step's decision covers the whole stop with
        one position (after ``hold_decide_s``, the mean of its fixes: `_average_standstill`).
        Returns the moving buses' fixes."""
        st = self.state
        stand = self._standing(fx) & fx.running & (st.nstep[fx.slot] > 0)
        if not stand.any():
            return fx
        self.stats["held"] += int(stand.sum())
        bs, ts = fx.slot[stand], fx.t[stand]
        ps = (st.nstep[bs] - 1) % self.H
        st.r_t2[bs, ps] = ts
        st.r_nh[bs, ps] += 1
        st.r_sxy[bs, ps] += fx.xy[stand]
        st.r_held[bs, ps] = True
        st.last_t[bs] = ts
        st.last_xy[bs] = fx.xy[stand]
        if self.cfg.hold_decide_s > 0:
            due = ((ts - st.r_t[bs, ps] >= self.cfg.hold_decide_s) & ~st.r_early[bs, ps]
                   & (st.ndec[bs] < st.nstep[bs]))
            averaging = self.cfg.hold_average_fixes > 0
            if not averaging:
                due &= ~st.r_fork[bs, ps]  # the scores of a stop placed by its first fix do not change: one try
            if due.any():
                if averaging:
                    self._average_standstill(bs[due], ps[due])
                decisive = self._decisive(bs[due], ps[due])
                for s, p, d in zip(bs[due].tolist(), ps[due].tolist(), decisive.tolist()):
                    if d:
                        out += self._decide_standing(s)
                    elif not st.r_fork[s, p]:  # the fork rule: once per held step
                        out += self._decide_fork(s, p)
        return fx.take(~stand)

    def _average_standstill(self, b: np.ndarray, p: np.ndarray) -> None:
        """Buses ``b`` stand at their newest step (ring position ``p``): place it by the mean of the
        fixes it absorbed instead of its first fix alone. Every candidate keeps its road section
        and moves to the mean's projection on it; its emission's distance term becomes that of the
        mean, weighted as min(n, ``hold_average_fixes``) fixes (a receiver's errors at a standstill
        are correlated over seconds to minutes: n fixes are not n independent ones). A candidate
        whose section is not among the mean's candidates drops out. Its transition from the step
        before is kept (computed with the first fix's projection, a few metres away)."""
        cfg, st = self.cfg, self.state
        n = st.r_nh[b, p] + 1
        mean = st.r_sxy[b, p] / n[:, None]
        w = np.minimum(n, cfg.hold_average_fixes).astype(float)
        sec, off, dist = st.r_sec[b, p], st.r_off[b, p], st.r_dist[b, p]
        qs, qo, qd = self.index.query(mean, max(cfg.radius_m, 5 * cfg.sigma_m), max_cand=cfg.max_cand, nb=self._nb)
        # each candidate's section among the mean's candidates (one entry per section and direction)
        hit = (qs[:, None, :] == sec[:, :, None]) & np.isfinite(qd)[:, None, :]
        k = np.argmax(hit, axis=2)
        found = hit.any(axis=2) & np.isfinite(dist)
        sig = st.r_sig[b, p][:, None]
        d2 = np.where(found, np.take_along_axis(qd, k, 1), np.inf)
        e1 = -0.5 * st.r_w[b, p][:, None] * (np.where(found, dist, 0.0) / sig) ** 2   # the term in the scores now
        sc = np.where(found, st.score[b] - e1 - 0.5 * w[:, None] * (d2 / sig) ** 2, -np.inf)
        mx = sc.max(axis=1, keepdims=True)
        st.score[b] = sc - np.where(np.isfinite(mx), mx, 0.0)
        st.r_w[b, p] = w
        st.r_off[b, p] = np.where(found, np.take_along_axis(qo, k, 1), off)
        st.r_dist[b, p] = d2
        st.r_xy[b, p] = mean
        self.stats["standstills_averaged"] += len(b)

    def _decisive(self, b: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Whether the held step's best candidate leads every candidate *elsewhere* by
        ``hold_decide_margin`` nats. Elsewhere = not within ``hold_same_place_m`` of it along the
        road in either direction: the end of one section and the start of the next are the same
        place (the crossing tracker times that boundary either way), a branch out of a junction is
        not — a standing bus has no heading, so such a stop waits for the fixes after it. The
        other direction of the same road needs only ``hold_twin_margin``: the bus drove in, its
        direction is in the moving fixes before the stop, and turning round at a stop costs the
        U-turn penalty anyway."""
        cfg, seg, st = self.cfg, self.seg, self.state
        sc, sec, off = st.score[b], st.r_sec[b, p], st.r_off[b, p]
        j = np.argmax(sc, axis=1)
        bs = np.take_along_axis(sec, j[:, None], 1)
        bo = np.take_along_axis(off, j[:, None], 1)
        L = seg.sec_length

        def node_d(u: np.ndarray, v: np.ndarray) -> np.ndarray:
            return np.where(u == v, 0.0, self.graph.lookup(u, v))

        d_ab = (L[sec] - off) + node_d(seg.sec_end[sec], np.broadcast_to(seg.sec_start[bs], sec.shape)) + bo
        d_ba = (L[bs] - bo) + node_d(np.broadcast_to(seg.sec_end[bs], sec.shape), seg.sec_start[sec]) + off
        same = np.where(sec == bs, np.abs(off - bo), np.minimum(d_ab, d_ba)) <= cfg.hold_same_place_m
        twin = sec == seg.sec_reverse[bs]
        other = np.where(same | twin, -np.inf, sc).max(axis=1)
        other_dir = np.where(twin & ~same, sc, -np.inf).max(axis=1)
        # scores are normalised: the best is 0
        return (other <= -cfg.hold_decide_margin) & (other_dir <= -cfg.hold_twin_margin)

    def _decide_standing(self, s: int) -> list[Crossing]:
        """Bus ``s`` has stood ``hold_decide_s`` at its newest step: decide its pending steps now,
        the held one at its first fix (its last fix follows in `_emit_tails`), and let the tracker
        time the boundaries before the stop (see module doc)."""
        st, H = self.state, self.H
        n, first = int(st.nstep[s]), int(st.ndec[s])
        j = int(np.argmax(st.score[s]))
        cols = []
        for step in range(n - 1, first - 1, -1):
            cols.append(j)
            if step > first:
                j = int(st.r_bp[s, step % H, j])
        out: list[Crossing] = []
        for step, jj in zip(range(first, n), reversed(cols)):
            out += self._emit(np.array([s]), np.array([step % H]), np.array([jj]), tail=step < n - 1)
        p = (n - 1) % H
        st.r_early[s, p] = True
        st.r_j[s, p] = cols[0]
        st.tail_p[s] = p
        return out + self.tracker.standing(s)

    def _decide_fork(self, s: int, p: int) -> list[Crossing]:
        """Bus ``s`` has stood ``hold_decide_s`` and its stop is not decisive (ambiguous, e.g.
        between the branches out of a junction): decide what every candidate still in play (within
        ``hold_decide_margin`` of the best) agrees on. Their paths, backtracked, share a prefix and
        then part: the prefix is decided now. If every position after it, on every path, lies past
        the end node of the prefix's last section (on a section reached through the node; a moving
        fix may also be at that section's end within ``hold_same_place_m``) and the best path
        crosses the node between its last moving fix and the standstill, the tracker times the
        boundary at the node now (`CrossingTracker.standing_at_node`): the segment before the fork
        is passed on every branch. Not when the bus may stand before the node (its exit is then at
        departure), nor when the best path crosses it at a moving fix (its time needs the line fit
        over fixes not decided yet). The rest waits for the fixes after the stop, which choose the
        branch. Tried once per held step (the decisive test is retried at every held fix, as the
        mean of the stop's fixes moves its scores; docs/matching.md has the measurements)."""
        cfg, seg, st, H = self.cfg, self.seg, self.state, self.H
        st.r_fork[s, p] = True
        n, first = int(st.nstep[s]), int(st.ndec[s])
        comp = np.nonzero(st.score[s] > -cfg.hold_decide_margin)[0]
        npend = n - first
        cols = np.empty((len(comp), npend), np.int64)  # cols[h, i]: path h's column at step first + i
        j = comp
        for i in range(npend - 1, -1, -1):
            cols[:, i] = j
            if i > 0:
                j = st.r_bp[s, (first + i) % H, j]
        agree = (cols == cols[:1]).all(axis=0)
        if agree.all():
            return []
        k = int(np.argmin(agree))  # the first step where the paths part
        out: list[Crossing] = []
        for q in range(k):  # the steps every path agrees on: decided now
            out += self._emit(np.array([s]), np.array([(first + q) % H]), np.array([cols[0, q]]))
        tr = self.tracker.state
        if k > 0:
            ps = int(st.r_sec[s, (first + k - 1) % H, cols[0, k - 1]])
        else:  # they part at the first undecided step: they must come from the decided one before it
            if first == 0 or not tr.active[s]:
                return out
            jp = st.r_bp[s, first % H, cols[:, 0]]
            ps = int(tr.sec[s])
            if not (st.r_sec[s, (first - 1) % H, jp] == ps).all():
                return out
        steps = (first + np.arange(k, npend)) % H
        sec = st.r_sec[s, steps[None, :], cols[:, k:]]
        off = st.r_off[s, steps[None, :], cols[:, k:]]
        node = int(seg.sec_end[ps])
        beyond = (sec != ps) & (sec != seg.sec_reverse[ps])
        at_end = (sec == ps) & (off >= seg.sec_length[ps] - cfg.hold_same_place_m)
        at_end[:, -1] = False  # where the bus stands, every path must be past the node: before it, the exit is at departure
        if seg.sec_start[ps] != node and (beyond | at_end).all():
            # the node's time on the best path: its first position past the node (or at it)
            h = int(np.nonzero(comp == np.argmax(st.score[s]))[0][0])
            i = int(np.nonzero(sec[h] != ps)[0][0])
            if i != npend - 1 - k:
                # the best path passes the node before the stop, at a moving fix: its time there
                # needs the moving fixes after it (the line fit); they are not decided yet
                return out
            start = int(seg.sec_start[sec[h, i]])
            ds = float(off[h, i]) + (0.0 if start == node else float(self.graph.lookup(np.array([node]), np.array([start]))[0]))
            out += self.tracker.standing_at_node(s, node, float(st.r_t[s, steps[i]]), ds)
            self.stats["fork_decided"] += s in self.tracker.fork
        return out

    def _emit_tails(self, b: np.ndarray) -> list[Crossing]:
        """Buses ``b`` left an early-decided standstill (or their run ends): hand on its last fix."""
        st = self.state
        bt = b[st.tail_p[b] >= 0]
        if not len(bt):
            return []
        p = st.tail_p[bt]
        st.tail_p[bt] = -1
        return self._emit_tail(bt, p, st.r_j[bt, p])

    def _emission(self, fx: _Fixes) -> np.ndarray:
        """Log emission (n, C) of every candidate: ``-½(d/σ)²``, minus ``off_route_penalty`` off
        the bus's route (the route wins ties, a real detour still wins on distance), minus the
        heading term; -inf where there is no candidate."""
        cfg, st = self.cfg, self.state
        b, sec, dist = fx.slot, fx.sec, fx.dist
        loge = -0.5 * (dist / fx.sigma[:, None]) ** 2
        if self.route_aware and len(self._route_ids):
            r = st.route[b]
            on = np.where((r >= 0)[:, None], self._route_masks[np.maximum(r, 0)[:, None], sec], True)
            loge = loge - np.where(on, 0.0, cfg.off_route_penalty)
        # heading: the motion over the standstill window (several seconds, so GPS noise averages
        # out) against the road's direction at the candidate; breaks ties at junctions, where
        # several sections start at the same point, and between the two directions of a road
        Wn = cfg.stand_window
        if cfg.heading_weight > 0 and Wn > 0:
            wx = self._window(b)
            nvalid = np.minimum(st.w_n[b], Wn)
            oldest = wx[np.arange(len(b)), Wn - nvalid]
            mvec = fx.xy - oldest
            mlen = np.hypot(mvec[:, 0], mvec[:, 1])
            use = mlen > 3.0 * fx.sigma
            if use.any():
                u = mvec[use] / mlen[use, None]
                dirs = self.index.direction(sec[use], fx.off[use])
                cosang = np.einsum("qci,qi->qc", dirs, u)
                loge[use] -= cfg.heading_weight * 0.5 * (1.0 - cosang)
        return np.where(np.isfinite(dist), loge, -np.inf)

    def _transition(self, fx: _Fixes, prev: np.ndarray) -> np.ndarray:
        """Log transition (n, C_prev, C) from the buses' previous step (ring position ``prev``) to
        this one: ``-|d_route - d_gc|/β``, d_route along the section when moving forward (or back
        by less than ``back_tol_m``, jitter), via the junction graph otherwise, or a mid-block
        U-turn onto the twin (``uturn_penalty_m`` extra); -inf where d_route is too far for dt."""
        cfg, seg, st = self.cfg, self.seg, self.state
        b = fx.slot
        ps, po = st.r_sec[b, prev], st.r_off[b, prev]
        pvalid = np.isfinite(st.r_dist[b, prev])
        ns, no = fx.sec, fx.off
        Lp = seg.sec_length[ps]
        fwd = no[:, None, :] - po[:, :, None]
        same = ps[:, :, None] == ns[:, None, :]
        twin = seg.sec_reverse[ps][:, :, None] == ns[:, None, :]
        along = same & (fwd >= -cfg.back_tol_m)
        # network distances only for the pairs that can matter (both ends real candidates)
        need = pvalid[:, :, None] & np.isfinite(fx.dist)[:, None, :] & ~along
        src = np.broadcast_to(seg.sec_end[ps][:, :, None], need.shape)[need]
        dst = np.broadcast_to(seg.sec_start[ns][:, None, :], need.shape)[need]
        D = np.full(need.shape, np.inf)
        D[need] = self.graph.lookup(src, dst)
        dgraph = (Lp - po)[:, :, None] + D + no[:, None, :]
        dtwin = np.abs(no[:, None, :] - (Lp - po)[:, :, None])
        use_twin = twin & (dtwin + cfg.uturn_penalty_m < dgraph)
        d = np.where(along, np.abs(fwd), np.where(use_twin, dtwin, dgraph))
        feasible = pvalid[:, :, None] & (d <= cfg.vmax_mps * fx.dt[:, None, None] + 2 * cfg.back_tol_m)
        pen = np.where(use_twin, cfg.uturn_penalty_m, 0.0)
        return np.where(feasible, -(np.abs(d - fx.dgc[:, None, None]) + pen) / cfg.beta_m, -np.inf)

    def _viterbi_nb(self, fx: _Fixes, prev: np.ndarray, loge: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`_transition` + the max over the previous step, as one compiled pass (kernels.py)."""
        cfg, seg, st, g = self.cfg, self.seg, self.state, self.graph
        b = fx.slot
        return self._nb.viterbi_step(
            st.score[b], st.r_sec[b, prev], st.r_off[b, prev], np.isfinite(st.r_dist[b, prev]), fx.sec, fx.off,
            np.isfinite(fx.dist), fx.dt, fx.dgc, loge, seg.sec_length, seg.sec_start, seg.sec_end, seg.sec_reverse,
            g.keys, g.dist, g.n_nodes, float(cfg.back_tol_m), float(cfg.uturn_penalty_m), float(cfg.vmax_mps),
            float(cfg.beta_m))

    def _viterbi(self, fx: _Fixes, loge: np.ndarray, out: list[Crossing]) -> tuple[np.ndarray, np.ndarray]:
        """The Viterbi update: new scores (n, C) and back-pointers (n, C) for every bus. A bus
        that starts a run scores its emission alone (back-pointer -1); a moving bus whose every
        transition is infeasible (a dead end) ends its run and starts a new one at this fix."""
        st = self.state
        b = fx.slot
        mv = fx.running & (st.nstep[b] > 0)
        new_score = loge.copy()
        bp = np.tile(np.arange(self.C), (len(b), 1))
        if mv.any():
            bm = b[mv]
            if self._nb is not None:
                new_score[mv], bp[mv] = self._viterbi_nb(fx.take(mv), (st.nstep[bm] - 1) % self.H, loge[mv])
            else:
                logt = self._transition(fx.take(mv), (st.nstep[bm] - 1) % self.H)
                tot = st.score[bm][:, :, None] + logt
                j = np.argmax(tot, axis=1)
                best = np.take_along_axis(tot, j[:, None, :], 1)[:, 0, :]
                new_score[mv] = best + loge[mv]
                bp[mv] = j
            dead = ~np.isfinite(new_score[mv]).any(axis=1)
            if dead.any():  # no feasible transition: end the run, start a new one here
                self.stats["dead_ends"] += int(dead.sum())
                for s in bm[dead]:
                    out += self._break(int(s), keep_last=True)
                new_score[np.nonzero(mv)[0][dead]] = loge[np.nonzero(mv)[0][dead]]
        # a run starts: no previous fix, or (a break above) no step yet
        bp[~fx.running | (st.nstep[b] == 0)] = -1
        return new_score, bp

    def _commit(self, fx: _Fixes, score: np.ndarray, bp: np.ndarray) -> None:
        """Write the step into each bus's ring (scores normalised to a max of 0, so they never
        overflow however long the run) and make the fix the bus's last one."""
        st = self.state
        b = fx.slot
        pos = st.nstep[b] % self.H  # (after any break of this step, which reset nstep)
        mx = score.max(axis=1, keepdims=True)
        st.score[b] = score - np.where(np.isfinite(mx), mx, 0.0)
        st.r_sec[b, pos] = fx.sec
        st.r_off[b, pos] = fx.off
        st.r_dist[b, pos] = fx.dist
        st.r_bp[b, pos] = bp
        st.r_t[b, pos] = fx.t
        st.r_xy[b, pos] = fx.xy
        st.r_sxy[b, pos] = fx.xy
        st.r_sig[b, pos] = fx.sigma
        st.r_w[b, pos] = 1.0
        st.r_held[b, pos] = False
        st.r_t2[b, pos] = fx.t
        st.r_nh[b, pos] = 0
        st.r_early[b, pos] = False
        st.r_fork[b, pos] = False
        st.nstep[b] += 1
        st.has_last[b] = True
        st.last_t[b] = fx.t
        st.last_xy[b] = fx.xy

    def _decide(self, b: np.ndarray) -> list[Crossing]:
        """Fixed-lag decisions: for each bus with more than ``lag`` steps, backtrack ``lag`` steps
        from its newest best state and hand the state reached to the crossing tracker (unless that
        step was decided early, at a standstill, or by convergence)."""
        st, lag, H = self.state, self.cfg.lag, self.H
        out = self._decide_converged(b) if self.cfg.converge_margin > 0 else []
        bd = b[st.nstep[b] > lag]
        bd = bd[st.nstep[bd] - 1 - lag >= st.ndec[bd]]
        if not len(bd):
            return out
        j = np.argmax(st.score[bd], axis=1)
        for k in range(lag):
            p = (st.nstep[bd] - 1 - k) % H
            j = st.r_bp[bd, p, j]
        return out + self._emit(bd, (st.nstep[bd] - 1 - lag) % H, j)

    def _decide_converged(self, b: np.ndarray) -> list[Crossing]:
        """Decide what no plausible future can change (the on-line Viterbi's convergence point,
        Šrámek et al. 2007): the best path of any later step runs through a candidate of the
        newest step, so where the paths of all candidates still in play — within
        ``converge_margin`` nats of the best — have merged, the steps up to there are decided now
        instead of ``lag`` fixes later. Exact with an infinite margin; with a finite one it
        assumes, as the fixed lag and the standstill rule do, that a candidate that far behind does
        not win. At least ``converge_min_lag`` steps behind the newest, which may still absorb a
        standstill (its last fix is handed on with it)."""
        cfg, st, H = self.cfg, self.state, self.H
        n, first = st.nstep[b], st.ndec[b]
        last = n - 1 - max(1, cfg.converge_min_lag)  # the newest step that may be decided
        go = last >= first
        if not go.any():
            return []
        b, n, first, last = b[go], n[go], first[go], last[go]
        plaus = st.score[b] > -cfg.converge_margin  # (B, C) the candidates in play; the best scores 0
        j = np.tile(np.arange(self.C), (len(b), 1))  # every column's path, backtracked step by step
        jb = np.argmax(st.score[b], axis=1)          # … and the best path's, the one decided
        npend = int((n - first).max())
        cols = np.zeros((len(b), npend), np.int64)   # cols[:, k]: the best path's column at step n-1-k
        upto = np.full(len(b), -1, np.int64)          # newest step where every plausible path agrees
        big = np.iinfo(np.int64).max
        for k in range(npend):
            step = n - 1 - k
            live = step >= first
            cols[live, k] = jb[live]
            agree = (np.where(plaus, j, -1).max(axis=1) == np.where(plaus, j, big).min(axis=1))
            upto = np.where(live & (step <= last) & agree & (upto < 0), step, upto)
            back = live & (step > first)
            if not back.any():
                break
            bpk = st.r_bp[b, step % H]
            j = np.where(back[:, None], np.take_along_axis(bpk, np.maximum(j, 0), 1), j)
            jb = np.where(back, bpk[np.arange(len(b)), jb], jb)
        d = upto >= first
        if not d.any():
            return []
        b, n, first, upto, cols = b[d], n[d], first[d], upto[d], cols[d]
        out: list[Crossing] = []
        for i in range(int((upto - first).max()) + 1):  # forward, one round per step
            step = first + i
            m = step <= upto
            out += self._emit(b[m], step[m] % H, cols[m, (n - 1 - step)[m]])
        return out

    def _emit(self, b: np.ndarray, p: np.ndarray, j: np.ndarray, tail: bool = True) -> list[Crossing]:
        """Hand decided states (bus slots, ring positions, candidate columns) to the crossing tracker.
        A step that absorbed a standstill is handed over twice: at its first and its last fix
        (``tail=False``: the first only; `_emit_tail` hands on the last later)."""
        st = self.state
        sec = st.r_sec[b, p, j]
        off = st.r_off[b, p, j]
        dist = st.r_dist[b, p, j]
        t = st.r_t[b, p]
        start = st.new_run[b].copy()
        st.new_run[b] = False
        st.ndec[b] += 1
        if self.keep_matched:
            self._matched.append((b.copy(), t.copy(), sec.copy(), off.copy(), dist.copy(), st.r_xy[b, p].copy(),
                                  st.r_held[b, p].copy(), start.copy()))
        out = self.tracker.feed(b, t, sec, off, dist, start)
        if tail:
            out += self._emit_tail(b, p, j)
        return out

    def _emit_tail(self, b: np.ndarray, p: np.ndarray, j: np.ndarray) -> list[Crossing]:
        """The last fix of each decided step that absorbed a standstill (same position, later time)."""
        st = self.state
        h = st.r_nh[b, p] > 0
        if not h.any():
            return []
        b, p, j = b[h], p[h], j[h]
        sec, off, dist = st.r_sec[b, p, j], st.r_off[b, p, j], st.r_dist[b, p, j]
        t2, nh = st.r_t2[b, p], st.r_nh[b, p]
        if self.keep_matched:
            self._matched.append((b.copy(), t2.copy(), sec.copy(), off.copy(), dist.copy(),
                                  st.r_xy[b, p].copy(), np.ones(len(b), bool), np.zeros(len(b), bool)))
        return self.tracker.feed(b, t2, sec, off, dist, np.zeros(len(b), bool), n=nh)

    def _break(self, s: int, keep_last: bool = False) -> list[Crossing]:
        """End bus ``s``'s run: decide every pending step, close its open segment."""
        self.stats["breaks"] += 1
        out = self._flush_pending(s)
        out += self.tracker.end(s)
        st = self.state
        st.nstep[s] = 0
        st.ndec[s] = 0
        st.tail_p[s] = -1
        st.new_run[s] = True
        st.score[s] = -np.inf
        if not keep_last:
            st.has_last[s] = False
        st.w_n[s] = 0
        st.n_out[s] = 0
        return out

    def _flush_pending(self, s: int) -> list[Crossing]:
        n, H = int(self.state.nstep[s]), self.H
        tails = self._emit_tails(np.array([s]))
        first_undecided = int(self.state.ndec[s])  # = max(0, n - lag) unless decided early at a standstill
        if n == 0 or first_undecided >= n:
            return tails
        j = int(np.argmax(self.state.score[s]))
        cols = []
        for step in range(n - 1, first_undecided - 1, -1):
            cols.append(j)
            p = step % H
            j = int(self.state.r_bp[s, p, j]) if step > first_undecided else j
        out = tails
        for step, jj in zip(range(first_undecided, n), reversed(cols)):
            out += self._emit(np.array([s]), np.array([step % H]), np.array([jj]))
        return out

    def flush(self, bus_id: Hashable | None = None) -> list[Crossing]:
        """End the run of one bus (or all): every pending decision and open segment comes out."""
        if bus_id is None:
            return self._flush_all()
        s = self._slot.get(bus_id)
        return self._break(s) if s is not None and self.state.has_last[s] else []

    def _flush_all(self) -> list[Crossing]:
        """`_break` for every bus with a run, vectorised over buses (one backtrack and one tracker
        call per pending step, not per bus and step); the crossings in the order of the per-bus
        loop (bus by bus, in slot order)."""
        st, H = self.state, self.H
        S = np.nonzero(st.has_last[: len(self.bus_names)])[0]
        if not len(S):
            return []
        self.stats["breaks"] += len(S)
        out = self._emit_tails(S)
        first, n = st.ndec[S].copy(), st.nstep[S].copy()
        npend = int((n - first).max(initial=0))
        cols = np.zeros((len(S), max(npend, 1)), np.int64)
        j = np.argmax(st.score[S], axis=1)
        for k in range(npend):  # backtrack from the newest step: cols[:, k] is step n-1-k
            step = n - 1 - k
            ok = step >= first
            cols[ok, k] = j[ok]
            go = ok & (step > first)
            j = np.where(go, st.r_bp[S, step % H, j], j)
        for i in range(npend):  # emit forward: step first+i of every bus that has it
            step = first + i
            m = step < n
            if m.any():
                out += self._emit(S[m], step[m] % H, cols[m, (n - 1 - step)[m]])
        out += self.tracker.end(S)
        st.nstep[S] = 0
        st.ndec[S] = 0
        st.tail_p[S] = -1
        st.new_run[S] = True
        st.score[S] = -np.inf
        st.has_last[S] = False
        st.w_n[S] = 0
        st.n_out[S] = 0
        slot = {name: i for i, name in enumerate(self.bus_names)}
        return sorted(out, key=lambda c: slot[c.bus_id])  # stable: each bus's own order kept

    def pop_matched(self) -> Matched:
        """Decided positions since the last call (``keep_matched=True``)."""
        rows = self._matched
        self._matched = []
        if not rows:
            z = np.zeros(0)
            return Matched([], z, z.astype(np.int64), z, z, z.astype(np.int64), z, z, z.astype(bool), z.astype(bool))
        b, t, sec, off, dist, xy, held, start = (np.concatenate(c) for c in zip(*rows))
        segi = self.seg.segment_index(sec, off)
        # matched point on the road (metric), from section chainage
        px = np.empty(len(sec))
        py = np.empty(len(sec))
        for s in np.unique(sec):
            m = sec == s
            sxy, cum = self.seg.section_xy(s), self.seg.section_cum(s)
            px[m] = np.interp(off[m], cum, sxy[:, 0])
            py[m] = np.interp(off[m], cum, sxy[:, 1])
        return Matched([self.bus_names[i] for i in b], t, sec, off, dist, segi, px, py, held, start)

