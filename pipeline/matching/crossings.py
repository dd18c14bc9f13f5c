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

A bus standing just past a junction node whose branch the matcher cannot tell yet
(`standing_at_node`): every branch starts at the node, so the boundary at the node — the exit of
the segment before the fork — is crossed at the same chainage on all of them; it is timed at once
(the held fix at the node's chainage plus the best branch's offset), and the record after it waits
with no segment (``seg = -1``) until the decided position names the branch.

A bus the matcher reports standing (`standing`: it decided the bus's stop while the bus is still
there) will next get a position at the same chainage, so every window still waiting for positions
after a boundary will hold a standstill and be timed by the interpolation: such a boundary is
timed at once, with the result it would get later, instead of after the dwell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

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
    """A segment boundary a bus passed: chainage ``sb``, ring index ``idx`` of the first position
    after it; ``t``/``sigma`` are None until enough positions after it are known."""

    __slots__ = ("sb", "idx", "t", "sigma")

    def __init__(self, sb: float, idx: int) -> None:
        self.sb, self.idx = sb, idx
        self.t: float | None = None
        self.sigma: float | None = None


# A record's entry or exit: a boundary, the time of a run's first/last position (no boundary, an
# incomplete pass), or None while the record is open.
_End = _Boundary | float | None


def _end_time(end: _End) -> tuple[float, float] | None:
    """(time, σ) of a record's entry or exit, None while it is not known yet."""
    if isinstance(end, _Boundary):
        return None if end.t is None or end.sigma is None else (end.t, end.sigma)
    return None if end is None else (end, 0.0)


class _Rec:
    """One bus's (future) pass over one segment, open until its exit is timed."""

    __slots__ = ("seg", "enter", "exit", "complete_in", "complete_out", "n", "sum_d2", "s_in", "s_out")

    def __init__(self, seg: int, enter: _Boundary | float, complete_in: bool, s_in: float) -> None:
        self.seg = seg
        self.enter: _End = enter
        self.exit: _End = None
        self.complete_in, self.complete_out = complete_in, False
        self.n, self.sum_d2, self.s_in, self.s_out = 0, 0.0, s_in, s_in


@dataclass
class TrackerState:
    """Per-bus state of the tracker, a struct of arrays over bus slots (B = capacity; the
    matcher's slots). The open records and pending boundaries of a bus are Python objects in
    ``CrossingTracker.chains`` (few per bus, irregular); everything per position is here."""

    active: np.ndarray   # (B,) bool     a run is open
    sec: np.ndarray      # (B,) int64    section of the last position (-1 = none)
    off: np.ndarray      # (B,) float64  its chainage on that section (m), clamped monotone
    cur_seg: np.ndarray  # (B,) int64    segment index of the last position (-1 = none)
    s: np.ndarray        # (B,) float64  along-path chainage s(t) of the run (m)
    last_t: np.ndarray   # (B,) float64  time of the last position (s)
    count: np.ndarray    # (B,) int64    positions pushed into the ring in this run
    rt: np.ndarray       # (B, W) float64  ring of the last W position times
    rs: np.ndarray       # (B, W) float64  … and their chainages s
    open_n: np.ndarray   # (B,) int64    fixes on the open record so far
    open_d2: np.ndarray  # (B,) float64  sum of squared fix-to-road offsets on the open record
    due: np.ndarray      # (B,) int64    ring count at which the oldest pending boundary can be timed

    @classmethod
    def empty(cls, cap: int) -> TrackerState:
        B = cap
        return cls(active=np.zeros(B, bool), sec=np.full(B, -1, np.int64), off=np.zeros(B),
                   cur_seg=np.full(B, -1, np.int64), s=np.zeros(B), last_t=np.zeros(B),
                   count=np.zeros(B, np.int64), rt=np.zeros((B, W)), rs=np.zeros((B, W)),
                   open_n=np.zeros(B, np.int64), open_d2=np.zeros(B),
                   due=np.full(B, np.iinfo(np.int64).max, np.int64))

    @property
    def capacity(self) -> int:
        return len(self.active)

    def grown(self, cap: int) -> TrackerState:
        """A copy with room for ``cap`` buses: the existing rows kept, the new ones empty."""
        new = TrackerState.empty(cap)
        n = self.capacity
        for f in fields(self):
            getattr(new, f.name)[:n] = getattr(self, f.name)
        return new

    @property
    def nbytes(self) -> int:
        return sum(getattr(self, f.name).nbytes for f in fields(self))


class CrossingTracker:
    """Per-bus state from decided positions to :class:`Crossing` records (fleet arrays + events)."""

    def __init__(self, seg, graph, sigma_m: float = 7.0) -> None:
        self.seg, self.graph, self.sigma_m = seg, graph, float(sigma_m)
        self.state = TrackerState.empty(64)
        self.chains: dict[int, list[_Rec]] = {}
        self.bus_names: list[str] = []
        self.fork: dict[int, tuple[int, float, float]] = {}  # slot -> (node, time, s) of a boundary timed at a fork

    @property
    def cap(self) -> int:
        return self.state.capacity

    def ensure(self, n: int) -> None:
        """Room for bus slots 0 … n-1."""
        if n > self.cap:
            self.state = self.state.grown(max(n, 2 * self.cap))

    # ---- feeding ---------------------------------------------------------------------------------
    def feed(self, slot: np.ndarray, t: np.ndarray, sec: np.ndarray, off: np.ndarray, dist: np.ndarray,
             start: np.ndarray, n: np.ndarray | int = 1) -> list[Crossing]:
        """Decided positions, at most one per bus (``start``: first position of a new run;
        ``n``: how many fixes the position stands for, >1 for a standstill)."""
        out: list[Crossing] = []
        if len(slot) == 0:
            return out
        forked = np.zeros(len(slot), bool)
        if self.fork:  # buses waiting past a fork for the branch (few): one by one, before the rest
            for i in np.nonzero(np.isin(slot, list(self.fork)))[0]:
                if not start[i]:
                    forked[i] = True
                    out += self._fork_resolve(int(slot[i]), float(t[i]), int(sec[i]), float(off[i]))
        # new runs: close what was open, open at this fix
        for i in np.nonzero((start | ~self.state.active[slot]) & ~forked)[0]:
            out += self._end_run(int(slot[i]))
            self._begin_run(int(slot[i]), float(t[i]), int(sec[i]), float(off[i]))
        cont = (self.state.last_t[slot] < t) & ~forked  # (a run begun just now has last_t == t)
        b = slot[cont]
        ns, no, nt = sec[cont], off[cont], t[cont]
        same = self.state.sec[b] == ns
        no_c = np.where(same, np.maximum(no, self.state.off[b]), no)
        newseg = self.seg.segment_index(ns, no_c)
        quiet = same & (newseg == self.state.cur_seg[b])
        # fast path: same segment
        qb = b[quiet]
        self.state.s[qb] += no_c[quiet] - self.state.off[qb]
        self.state.off[qb] = no_c[quiet]
        self.state.sec[qb] = ns[quiet]
        self._push_ring(qb, nt[quiet])
        for i in np.nonzero(~quiet)[0]:
            out += self._event(int(b[i]), float(nt[i]), int(ns[i]), float(no_c[i]), same[i])
        # fix counts / residuals of the open record, for all buses at once
        self.state.open_n[slot] += n
        self.state.open_d2[slot] += n * np.where(np.isfinite(dist), dist, 0.0) ** 2
        due = slot[self.state.count[slot] >= self.state.due[slot]]
        out += self._resolve(due)
        return out

    def _push_ring(self, b: np.ndarray, t: np.ndarray) -> None:
        if len(b) == 0:
            return
        pos = self.state.count[b] % W
        self.state.rt[b, pos] = t
        self.state.rs[b, pos] = self.state.s[b]
        self.state.count[b] += 1
        self.state.last_t[b] = t

    def _begin_run(self, b: int, t: float, sec: int, off: float) -> None:
        self.state.active[b] = True
        self.state.sec[b], self.state.off[b] = sec, off
        self.state.cur_seg[b] = int(self.seg.sec_seg0[sec]) + self.seg.cur_k(sec, off)
        self.state.s[b] = 0.0
        self.state.count[b] = 0
        self.state.open_n[b], self.state.open_d2[b] = 0, 0.0
        self._push_one(b, t)
        self.chains.setdefault(b, []).append(_Rec(int(self.state.cur_seg[b]), t, False, 0.0))

    def _event(self, b: int, t: float, ns: int, no: float, same: bool) -> list[Crossing]:
        seg = self.seg
        ps, po = int(self.state.sec[b]), float(self.state.off[b])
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
                        self.state.s[b] -= po
                        self.state.sec[b], self.state.off[b] = first, 0.0
                        self.state.cur_seg[b] = r.seg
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
        s0 = float(self.state.s[b])
        idx = int(self.state.count[b])  # ring index the new position will get
        ch = self.chains[b]
        if entered:
            self._close_counts(b)
            self.state.due[b] = min(int(self.state.due[b]), idx + H_AFTER + 1)
        self._enter(ch, entered, s0, idx)
        self.state.s[b] = s0 + max(total, 0.0)
        self.state.sec[b], self.state.off[b] = ns, no
        self.state.cur_seg[b] = int(seg.sec_seg0[ns]) + seg.cur_k(ns, no)
        self._push_one(b, t)
        return []

    @staticmethod
    def _enter(ch: list, entered: list[tuple[int, float]], s0: float, idx: int) -> None:
        """Close the chain's open record at each boundary (segment, distance past s0) and open the next."""
        for sg, d in entered:
            bd = _Boundary(s0 + d, idx)
            ch[-1].exit = bd
            ch[-1].complete_out = True
            ch[-1].s_out = s0 + d
            ch.append(_Rec(sg, bd, True, s0 + d))

    def _push_one(self, b: int, t: float) -> None:
        pos = int(self.state.count[b]) % W
        self.state.rt[b, pos] = t
        self.state.rs[b, pos] = self.state.s[b]
        self.state.count[b] += 1
        self.state.last_t[b] = t

    def _close_counts(self, b: int) -> None:
        r = self.chains[b][-1]
        r.n, r.sum_d2 = int(self.state.open_n[b]), float(self.state.open_d2[b])
        self.state.open_n[b], self.state.open_d2[b] = 0, 0.0

    # ---- a stop just past a fork ----------------------------------------------------------------------
    def standing_at_node(self, b: int, node: int, t: float, ds: float) -> list[Crossing]:
        """Bus slot ``b`` stands just past junction ``node`` (its last position is on a section
        ending there), first past it at ``t``, ``ds`` m beyond it on the best branch: time the
        boundaries up to the node now (see module doc); the branch comes with a later position."""
        st, seg = self.state, self.seg
        ps = int(st.sec[b])
        if not st.active[b] or b in self.fork or ps < 0 or seg.sec_end[ps] != node or t <= st.last_t[b]:
            return []
        po, s0 = float(st.off[b]), float(st.s[b])
        idx = int(st.count[b])
        ch = self.chains[b]
        self._close_counts(b)
        entered = [(int(seg.sec_seg0[ps] + k), seg.bin_edge(ps, k) - po)
                   for k in range(int(seg.cur_k(ps, po)) + 1, int(seg.sec_nbins[ps]))]
        entered.append((-1, float(seg.sec_length[ps]) - po))  # the node; the next segment is the branch's
        self._enter(ch, entered, s0, idx)
        s_node = s0 + float(seg.sec_length[ps]) - po
        st.s[b] = s_node + max(ds, 0.0)
        st.off[b] = float(seg.sec_length[ps])
        self._push_one(b, t)  # the best branch's position: the one the boundary is timed with
        self.fork[b] = (node, t, s_node)
        return self._resolve(np.array([b]), standing=True)

    def _fork_resolve(self, b: int, t: float, ns: int, no: float) -> list[Crossing]:
        """The next decided position of a bus waiting past a fork. On the section before the node
        (decided to stand at its end, the same place): nothing changes. Reached from the node: the
        waiting record gets the first section out of the node, and the position goes on as any
        other from the node (a position at or before the one the node was timed with replaces
        it in the ring). Not reachable: the run ends (the passes up to the node stand), a new one
        starts here."""
        st, seg = self.state, self.seg
        node, t_node, s_node = self.fork[b]
        if ns == st.sec[b]:
            return []
        secs = [] if seg.sec_start[ns] == node else self.graph.path_sections(node, int(seg.sec_start[ns]))
        if secs is None:
            out = self._end_run(b)
            self._begin_run(b, t, ns, no)
            return out
        del self.fork[b]
        first = secs[0] if secs else ns
        self.chains[b][-1].seg = int(seg.sec_seg0[first])
        if t <= t_node:
            st.count[b] -= 1
        st.sec[b], st.off[b], st.s[b], st.cur_seg[b] = first, 0.0, s_node, int(seg.sec_seg0[first])
        return self._event(b, t, ns, no, first == ns)

    # ---- boundary times -------------------------------------------------------------------------
    def standing(self, b: int) -> list[Crossing]:
        """Bus slot ``b`` stands at its last position (see module doc): time its boundaries now."""
        return self._resolve(np.array([b]), standing=True)

    def _boundary_time(self, b: int, bd: _Boundary, final: bool, standing: bool = False) -> None:
        # plain floats: the window has at most W points, numpy's per-call cost would dominate
        n = int(self.state.count[b])
        lo = max(0, bd.idx - H_AFTER - 1, n - W)
        hi = min(n, bd.idx + H_AFTER + 1)
        rt, rs = self.state.rt[b].tolist(), self.state.rs[b].tolist()
        t = [rt[i % W] for i in range(lo, hi)]
        s = [rs[i % W] for i in range(lo, hi)]
        m = len(t)
        j = bd.idx - lo  # position of the first fix after the boundary in the window
        if m == 0:
            bd.t, bd.sigma = float(self.state.last_t[b]), 1.0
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
        if standing and hi < bd.idx + H_AFTER + 1:
            moving = False  # the window's next position is the standstill's last one, at the same s
        if moving:
            tb = tm + (bd.sb - sm) / v
            bd.t = float(min(max(tb, t0), t1))
            bd.sigma = float(min(self.sigma_m / math.sqrt(m) / v, dt))
        else:
            f = (bd.sb - s0) / (s1 - s0) if s1 > s0 else 1.0
            bd.t = float(t0 + min(max(f, 0.0), 1.0) * dt)
            vv = max((s1 - s0) / dt, 0.5)
            bd.sigma = float(min(max(dt / math.sqrt(12.0), self.sigma_m / vv), dt))

    def _resolve(self, slots: np.ndarray, final: bool = False, standing: bool = False) -> list[Crossing]:
        out: list[Crossing] = []
        for b in np.atleast_1d(slots).tolist():
            ch = self.chains.get(b)
            if not ch:
                continue
            n = int(self.state.count[b])
            due = np.iinfo(np.int64).max
            for r in ch:
                for bd in (r.enter, r.exit):
                    if isinstance(bd, _Boundary) and bd.t is None:
                        if final or n >= bd.idx + H_AFTER + 1 or (standing and n > bd.idx):
                            self._boundary_time(b, bd, final, standing)
                        else:
                            due = min(due, bd.idx + H_AFTER + 1)
            self.state.due[b] = due
            while len(ch) > 1 or (final and ch):
                r = ch[0]
                enter, exit_ = _end_time(r.enter), _end_time(r.exit)
                if enter is None or exit_ is None:
                    break
                out.append(self._crossing(b, r, enter, exit_))
                ch.pop(0)
        return out

    def _crossing(self, b: int, r: _Rec, enter: tuple[float, float], exit_: tuple[float, float]) -> Crossing:
        (te, se), (tx, sx) = enter, exit_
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
        if not self.state.active[b]:
            return []
        ch = self.chains.get(b, [])
        if self.fork.pop(b, None) is not None:
            ch.pop()  # the record after a fork whose branch never came: its entry is the last boundary
        elif ch:
            self._close_counts(b)
            r = ch[-1]
            r.exit = float(self.state.last_t[b])
            r.s_out = float(self.state.s[b])
            r.complete_out = False
        out = self._resolve(np.array([b]), final=True)
        self.state.active[b] = False
        return out

    def end(self, slots) -> list[Crossing]:
        out = []
        for b in np.atleast_1d(slots).tolist():
            out += self._end_run(int(b))
        return out
