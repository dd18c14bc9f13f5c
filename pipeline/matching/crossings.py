"""Segment crossings from the matcher's decided positions: when did each bus enter and leave each
segment, with an uncertainty.

The decided positions are turned into a monotone along-path chainage ``s(t)`` per bus (backward
jitter on the same section is clamped: a bus does not reverse on a section; a U-turn is a move to
the twin section). Where ``s`` passes a segment boundary ``s_b``, the crossing time is estimated
once ``H_AFTER`` more positions are known: a constant-velocity least-squares line through the fixes
around the boundary (``H_AFTER + 1`` each side) gives ``t_b = t_m + (s_b - a)/v``, kept between
the two fixes that straddle the boundary; when the bus is (nearly) standing there (v < 0.5 m/s),
linear interpolation between the straddling fixes is used instead (standstill-aware: the plateau of
a stop is never smeared across the boundary). Uncertainty: σ_t = (σ_gps/√n)/v for the line,
σ_t = max(Δt/√12, σ_gps/v) (≤ Δt) for the interpolation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

H_AFTER = 2          # positions needed after a boundary before its time is estimated
W = 2 * H_AFTER + 4  # ring buffer of (t, s) per bus
RELABEL_M = 15.0     # a position this close after a junction node may be relabelled to a sibling section
LOOP_FACTOR, LOOP_SLACK_M = 2.0, 60.0  # path vs straight line between consecutive positions


@dataclass(frozen=True)
class Crossing:
    """One bus's pass over one segment. ``complete`` = both the entry and the exit boundary were
    observed on a continuous matched path (False when the run started or ended inside it)."""

    bus_id: str
    segment_id: str
    t_enter_s: float
    t_exit_s: float
    sigma_enter_s: float = 0.0
    sigma_exit_s: float = 0.0
    mean_speed_mps: float = math.nan
    n_fixes: int = 0
    gps_quality: float = 1.0  # 1/(1+(rms fix-to-road offset / 10 m)²): 1 on the line, 0.5 at 10 m rms
    complete: bool = True     # (defaults: a hand-made crossing, e.g. in tests, is a clean full pass)
    length_m: float = math.nan
    rms_offset_m: float = math.nan


class _Boundary:
    __slots__ = ("sb", "idx", "t", "sigma")

    def __init__(self, sb: float, idx: int) -> None:
        self.sb, self.idx, self.t, self.sigma = sb, idx, None, None


class _Rec:
    __slots__ = ("seg", "enter", "exit", "complete_in", "complete_out", "n", "sum_d2", "s_in", "s_out")

    def __init__(self, seg: int, enter, complete_in: bool, s_in: float) -> None:
        self.seg, self.enter, self.exit = seg, enter, None
        self.complete_in, self.complete_out = complete_in, False
        self.n, self.sum_d2, self.s_in, self.s_out = 0, 0.0, s_in, s_in


class CrossingTracker:
    """Per-bus state from decided positions to :class:`Crossing` records (fleet arrays + events)."""

    def __init__(self, seg, graph, sigma_m: float = 7.0) -> None:
        self.seg, self.graph, self.sigma_m = seg, graph, float(sigma_m)
        self.cap = 0
        self._alloc(64)
        self.chains: dict[int, list[_Rec]] = {}
        self.bus_names: list[str] = []

    def _alloc(self, cap: int) -> None:
        def grow(a, fill, shape=()):
            new = np.full((cap,) + shape, fill, dtype=np.asarray(fill).dtype if a is None else a.dtype)
            if a is not None:
                new[: len(a)] = a
            return new

        g = lambda name, fill, shape=(): setattr(self, name, grow(getattr(self, name, None), fill, shape))
        g("active", False)
        g("sec", -1)
        g("off", 0.0)
        g("cur_seg", -1)
        g("s", 0.0)
        g("last_t", 0.0)
        g("count", 0)
        g("rt", 0.0, (W,))
        g("rs", 0.0, (W,))
        g("open_n", 0)          # fixes on the open record so far
        g("open_d2", 0.0)       # sum of squared fix-to-road offsets on the open record
        g("due", np.iinfo(np.int64).max)  # ring count at which the oldest pending boundary can be timed
        self.cap = cap

    def ensure(self, n: int) -> None:
        if n > self.cap:
            self._alloc(max(n, 2 * self.cap))

    # ---- feeding ---------------------------------------------------------------------------------
    def feed(self, slot: np.ndarray, t: np.ndarray, sec: np.ndarray, off: np.ndarray, dist: np.ndarray,
             start: np.ndarray, n: np.ndarray | int = 1) -> list[Crossing]:
        """Decided positions, at most one per bus (``start``: first position of a new run;
        ``n``: how many fixes the position stands for, >1 for a standstill)."""
        out: list[Crossing] = []
        if len(slot) == 0:
            return out
        # new runs: close what was open, open at this fix
        for i in np.nonzero(start | ~self.active[slot])[0]:
            out += self._end_run(int(slot[i]))
            self._begin_run(int(slot[i]), float(t[i]), int(sec[i]), float(off[i]))
        cont = self.last_t[slot] < t  # (a run begun just now has last_t == t)
        b = slot[cont]
        ns, no, nt = sec[cont], off[cont], t[cont]
        same = self.sec[b] == ns
        no_c = np.where(same, np.maximum(no, self.off[b]), no)
        newseg = self.seg.segment_index(ns, no_c)
        quiet = same & (newseg == self.cur_seg[b])
        # fast path: same segment
        qb = b[quiet]
        self.s[qb] += no_c[quiet] - self.off[qb]
        self.off[qb] = no_c[quiet]
        self.sec[qb] = ns[quiet]
        self._push_ring(qb, nt[quiet])
        for i in np.nonzero(~quiet)[0]:
            out += self._event(int(b[i]), float(nt[i]), int(ns[i]), float(no_c[i]), same[i])
        # fix counts / residuals of the open record, for all buses at once
        self.open_n[slot] += n
        self.open_d2[slot] += n * np.where(np.isfinite(dist), dist, 0.0) ** 2
        due = slot[self.count[slot] >= self.due[slot]]
        out += self._resolve(due)
        return out

    def _push_ring(self, b: np.ndarray, t: np.ndarray) -> None:
        if len(b) == 0:
            return
        pos = self.count[b] % W
        self.rt[b, pos] = t
        self.rs[b, pos] = self.s[b]
        self.count[b] += 1
        self.last_t[b] = t

    def _begin_run(self, b: int, t: float, sec: int, off: float) -> None:
        self.active[b] = True
        self.sec[b], self.off[b] = sec, off
        self.cur_seg[b] = int(self.seg.sec_seg0[sec]) + self.seg.cur_k(sec, off)
        self.s[b] = 0.0
        self.count[b] = 0
        self.open_n[b], self.open_d2[b] = 0, 0.0
        self._push_one(b, t)
        self.chains.setdefault(b, []).append(_Rec(int(self.cur_seg[b]), t, False, 0.0))

    def _event(self, b: int, t: float, ns: int, no: float, same: bool) -> list[Crossing]:
        seg = self.seg
        ps, po = int(self.sec[b]), float(self.off[b])
        entered: list[tuple[int, float]] = []  # (segment, path distance from the previous position)
        if same:
            total = no - po
            for k in range(int(seg.cur_k(ps, po)) + 1, int(seg.cur_k(ps, no)) + 1):
                entered.append((int(seg.sec_seg0[ps] + k), seg.bin_edge(ps, k) - po))
        else:
            secs = self.graph.path_sections(int(seg.sec_end[ps]), int(seg.sec_start[ns]))
            if po < RELABEL_M and seg.cur_k(ps, po) == 0 and self.chains[b] and self.chains[b][-1].seg == seg.sec_seg0[ps]:
                # the bus was put on ps just after a junction node, but what came next shows it
                # took another section out of that node: relabel instead of driving round the block
                alt = self.graph.path_sections(int(seg.sec_start[ps]), int(seg.sec_start[ns]))
                if alt is not None:
                    d_alt = float(sum(seg.sec_length[x] for x in alt))
                    d_cur = (float(seg.sec_length[ps]) - po + float(sum(seg.sec_length[x] for x in secs))) if secs is not None else math.inf
                    if d_alt + 1.0 < d_cur - po:
                        first = alt[0] if alt else ns
                        r = self.chains[b][-1]
                        r.seg = int(seg.sec_seg0[first])
                        self.s[b] -= po
                        self.sec[b], self.off[b] = first, 0.0
                        self.cur_seg[b] = r.seg
                        return self._event(b, t, ns, no, first == ns)
            if secs is None or seg.sec_reverse[ps] == ns:
                # not connected within the radius (or a U-turn in mid-block): end the run here, start anew
                out = self._end_run(b)
                self._begin_run(b, t, ns, no)
                return out
            acc = seg.sec_length[ps] - po
            for k in range(int(seg.cur_k(ps, po)) + 1, int(seg.sec_nbins[ps])):
                entered.append((int(seg.sec_seg0[ps] + k), seg.bin_edge(ps, k) - po))
            for s2 in secs + [ns]:
                upto = int(seg.sec_nbins[s2]) if s2 != ns else int(seg.cur_k(ns, no)) + 1
                for k in range(upto):
                    entered.append((int(seg.sec_seg0[s2] + k), acc + seg.bin_edge(s2, k)))
                if s2 != ns:
                    acc += seg.sec_length[s2]
            total = acc + no
            # a path much longer than the straight line between the two positions is not what a
            # bus does between two fixes (an inconsistent fixed-lag decision): no bogus crossings
            a = seg.section_xy(ps)
            c = seg.section_cum(ps)
            p0 = np.array([np.interp(po, c, a[:, 0]), np.interp(po, c, a[:, 1])])
            a = seg.section_xy(ns)
            c = seg.section_cum(ns)
            p1 = np.array([np.interp(no, c, a[:, 0]), np.interp(no, c, a[:, 1])])
            straight = float(np.hypot(*(p1 - p0)))
            if total > LOOP_FACTOR * straight + LOOP_SLACK_M:
                out = self._end_run(b)
                self._begin_run(b, t, ns, no)
                return out
        s0 = float(self.s[b])
        idx = int(self.count[b])  # ring index the new position will get
        ch = self.chains[b]
        if entered:
            self._close_counts(b)
            self.due[b] = min(int(self.due[b]), idx + H_AFTER + 1)
        for sg, d in entered:
            bd = _Boundary(s0 + d, idx)
            ch[-1].exit = bd
            ch[-1].complete_out = True
            ch[-1].s_out = s0 + d
            ch.append(_Rec(sg, bd, True, s0 + d))
        self.s[b] = s0 + max(total, 0.0)
        self.sec[b], self.off[b] = ns, no
        self.cur_seg[b] = int(seg.sec_seg0[ns]) + seg.cur_k(ns, no)
        self._push_one(b, t)
        return []

    def _push_one(self, b: int, t: float) -> None:
        pos = int(self.count[b]) % W
        self.rt[b, pos] = t
        self.rs[b, pos] = self.s[b]
        self.count[b] += 1
        self.last_t[b] = t

    def _close_counts(self, b: int) -> None:
        r = self.chains[b][-1]
        r.n, r.sum_d2 = int(self.open_n[b]), float(self.open_d2[b])
        self.open_n[b], self.open_d2[b] = 0, 0.0

    # ---- boundary times -------------------------------------------------------------------------
    def _boundary_time(self, b: int, bd: _Boundary, final: bool) -> None:
        # plain floats: the window has at most W points, numpy's per-call cost would dominate
        n = int(self.count[b])
        lo = max(0, bd.idx - H_AFTER - 1, n - W)
        hi = min(n, bd.idx + H_AFTER + 1)
        rt, rs = self.rt[b].tolist(), self.rs[b].tolist()
        t = [rt[i % W] for i in range(lo, hi)]
        s = [rs[i % W] for i in range(lo, hi)]
        m = len(t)
        j = bd.idx - lo  # position of the first fix after the boundary in the window
        if m == 0:
            bd.t, bd.sigma = float(self.last_t[b]), 1.0
            return
        if j <= 0 or j >= m:
            bd.t, bd.sigma = float(t[min(max(j, 0), m - 1)]), 1.0
            return
        t0, t1, s0, s1 = t[j - 1], t[j], s[j - 1], s[j]
        dt = max(t1 - t0, 1e-6)
        tm, sm = sum(t) / m, sum(s) / m
        if m >= 3:
            stt = sum((x - tm) ** 2 for x in t)
            v = sum((x - tm) * (y - sm) for x, y in zip(t, s)) / max(stt, 1e-9)
        else:
            v = (s1 - s0) / dt
        # a constant-velocity line is only right if the bus really moves through the whole window
        moving = m >= 3 and v > 0.5 and all(s[i + 1] - s[i] > 0.2 * v * (t[i + 1] - t[i]) for i in range(m - 1))
        if moving:
            tb = tm + (bd.sb - sm) / v
            bd.t = float(min(max(tb, t0), t1))
            bd.sigma = float(min(self.sigma_m / math.sqrt(m) / v, dt))
        else:
            f = (bd.sb - s0) / (s1 - s0) if s1 > s0 else 1.0
            bd.t = float(t0 + min(max(f, 0.0), 1.0) * dt)
            vv = max((s1 - s0) / dt, 0.5)
            bd.sigma = float(min(max(dt / math.sqrt(12.0), self.sigma_m / vv), dt))

    def _resolve(self, slots: np.ndarray, final: bool = False) -> list[Crossing]:
        out: list[Crossing] = []
        for b in np.atleast_1d(slots).tolist():
            ch = self.chains.get(b)
            if not ch:
                continue
            n = int(self.count[b])
            due = np.iinfo(np.int64).max
            for r in ch:
                for bd in (r.enter, r.exit):
                    if isinstance(bd, _Boundary) and bd.t is None:
                        if final or n >= bd.idx + H_AFTER + 1:
                            self._boundary_time(b, bd, final)
                        else:
                            due = min(due, bd.idx + H_AFTER + 1)
            self.due[b] = due
            while len(ch) > 1 or (final and ch):
                r = ch[0]
                te = r.enter if not isinstance(r.enter, _Boundary) else r.enter.t
                tx = r.exit.t if isinstance(r.exit, _Boundary) else r.exit
                if te is None or tx is None:
                    break
                out.append(self._crossing(b, r))
                ch.pop(0)
        return out

    def _crossing(self, b: int, r: _Rec) -> Crossing:
        te = r.enter.t if isinstance(r.enter, _Boundary) else r.enter
        se = r.enter.sigma if isinstance(r.enter, _Boundary) else 0.0
        tx = r.exit.t if isinstance(r.exit, _Boundary) else r.exit
        sx = r.exit.sigma if isinstance(r.exit, _Boundary) else 0.0
        L = float(self.seg.seg_length[r.seg])
        complete = r.complete_in and r.complete_out
        dist = L if complete else max(r.s_out - r.s_in, 0.0)
        dur = tx - te
        rms = math.sqrt(r.sum_d2 / r.n) if r.n else math.nan
        q = 1.0 / (1.0 + (rms / 10.0) ** 2) if r.n else math.nan
        return Crossing(self.bus_names[b], self.seg.seg_id[r.seg], float(te), float(tx), float(se), float(sx),
                        float(dist / dur) if dur > 0 else math.nan, int(r.n), float(q), bool(complete), L, float(rms))

    def _end_run(self, b: int) -> list[Crossing]:
        """Close the open record at the last position (an incomplete exit)."""
        if not self.active[b]:
            return []
        ch = self.chains.get(b, [])
        if ch:
            self._close_counts(b)
            r = ch[-1]
            r.exit = float(self.last_t[b])
            r.s_out = float(self.s[b])
            r.complete_out = False
        out = self._resolve(np.array([b]), final=True)
        self.active[b] = False
        return out

    def end(self, slots) -> list[Crossing]:
        out = []
        for b in np.atleast_1d(slots).tolist():
            out += self._end_run(int(b))
        return out
