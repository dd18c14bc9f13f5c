"""A bus route as a path over the network: the route polyline (GTFS shape / LTA line) matched
offline onto directed sections, giving the sequence of sections and segments with route chainage.
This is what the simulator drives along and what route-aware matching prefers.

Layering inside `busride.pipeline.matching`: this module sits above the matcher — `route_path`
matches the route line with a :class:`FleetMatcher` — and the matcher takes the finished
:class:`RoutePath` (``FleetMatcher.set_route``), never a route id, so the two never import each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from busride.pipeline.matching.cache import shared
from busride.pipeline.matching.candidates import CandidateIndex
from busride.pipeline.matching.matcher import FleetMatcher
from busride.pipeline.network.geom import cumlen, densify


@dataclass
class RoutePath:
    route_id: str
    sections: np.ndarray          # section indices in travel order (a section may repeat on loops)
    legs: list[tuple[int, float, float]]   # (section index, chainage from, chainage to) in travel order
    xy: np.ndarray                # (n, 2) metric polyline of the path on the network
    cum: np.ndarray               # chainage (m) at each vertex of xy
    segments: list[tuple[str, float, float]]   # (segment_id, route chainage from, to)
    all_sections: np.ndarray | None = None     # every section the route uses (all its pieces on the network)
    edges: list[tuple[int, float, float]] | None = None  # (network edge index, route chainage from, to)

    @property
    def length_m(self) -> float:
        return float(self.cum[-1]) if len(self.cum) else 0.0

    def point_at(self, s) -> np.ndarray:
        """Metric (x, y) at route chainage(s) s."""
        s = np.clip(np.asarray(s, float), 0.0, self.length_m)
        return np.column_stack([np.interp(s, self.cum, self.xy[:, 0]), np.interp(s, self.cum, self.xy[:, 1])])

    def segment_at(self, s) -> list[str]:
        starts = np.array([a for _, a, _ in self.segments])
        i = np.clip(np.searchsorted(starts, np.asarray(s, float), side="right") - 1, 0, len(starts) - 1)
        return [self.segments[k][0] for k in np.atleast_1d(i)]


def _edge_legs(seg, legs) -> list[tuple[int, float, float]]:
    """The directed network edges under section legs, with route chainage."""
    out, acc = [], 0.0
    for s, a, b in legs:
        for e in seg.sec_edges[s]:
            e0 = float(seg.edge_offset[e])
            e1 = e0 + float(seg.network.edge_length[e])
            x0, x1 = max(a, e0), min(b, e1)
            if x1 > x0:
                out.append((int(e), acc + x0 - a, acc + x1 - a))
        acc += b - a
    out.sort(key=lambda r: r[1])
    return out


def path_from_sections(seg, sections, route_id: str = "path") -> RoutePath:
    """A :class:`RoutePath` driving whole sections in the given order (each must end where the
    next starts), e.g. a loop round a block for tests or a simulator's own itinerary."""
    sections = [int(s) for s in sections]
    for a, b in zip(sections[:-1], sections[1:]):
        if seg.sec_end[a] != seg.sec_start[b]:
            raise ValueError(f"sections {seg.sec_id[a]} and {seg.sec_id[b]} are not connected")
    parts: list[np.ndarray] = []
    segs: list[tuple[str, float, float]] = []
    acc = 0.0
    for s in sections:
        xy = seg.section_xy(s)
        parts.append(xy if not parts else xy[1:])
        n = int(seg.sec_nbins[s])
        for k in range(n):
            hi = seg.bin_edge(s, k + 1) if k + 1 < n else float(seg.sec_length[s])
            segs.append((seg.seg_id[seg.sec_seg0[s] + k], acc + seg.bin_edge(s, k), acc + hi))
        acc += float(seg.sec_length[s])
    pxy = np.vstack(parts)
    legs = [(s, 0.0, float(seg.sec_length[s])) for s in sections]
    return RoutePath(route_id, np.array(sections, np.int64), legs, pxy, cumlen(pxy), segs,
                     np.unique(np.array(sections, np.int64)), _edge_legs(seg, legs))


def route_path(network, route, segment_length: float | None = None, step_m: float = 5.0) -> RoutePath:
    """Match a route polyline (``network.routes`` id or an (n, 2) lon/lat array) onto the network.

    Points every ``step_m`` along the polyline are matched with a tight σ (route lines follow the
    road centre lines to a few metres) and the decided positions are joined by their graph paths.
    Parts of the route with no road nearby (outside the extract) are left out.
    """
    if isinstance(route, str):
        rid, ll = route, network.routes[route].lonlat
    else:
        rid, ll = "route", np.asarray(route, float)
    xy = network.to_xy(ll[:, 0], ll[:, 1])
    pts, _ = densify(xy, step_m)
    seg = None
    # only the parts of the route over the network (route lines often run past an extract's edge);
    # time = point index, so a stretch off the network is a time gap that splits the run
    d, _ = m_index(network, segment_length).tree.query(pts, k=1, distance_upper_bound=30.0)
    t = np.nonzero(np.isfinite(d))[0].astype(float)
    pts = pts[np.isfinite(d)]
    if len(pts) < 2:
        raise ValueError(f"route {rid}: no part of it lies on the network")
    m = FleetMatcher(network, route_aware=False, segment_length=segment_length, keep_matched=True,
                     sigma_m=4.0, beta_m=3.0, lag=8, stand_window=0, max_gap_s=3.0, back_tol_m=5.0,
                     vmax_mps=step_m * 8, uturn_penalty_m=200.0, max_outliers=2, max_cand=12,
                     converge_margin=0.0)  # offline: nothing to gain from deciding early
    ll2 = network.to_lonlat(pts[:, 0], pts[:, 1])
    m.push(["r"] * len(pts), t, ll2[:, 1], ll2[:, 0])
    m.flush()
    mt = m.pop_matched()
    seg = m.seg
    # legs: runs of the same section; consecutive runs joined by graph paths
    runs: list[list[list]] = []
    for s, o, st in zip(mt.section.tolist(), mt.offset_m.tolist(), mt.run_start.tolist()):
        legs = runs[-1] if runs and not st else None
        if legs is None:
            runs.append([[s, o, o]])
            continue
        if legs[-1][0] == s:  # same section: never "go round the block" for a small step back
            legs[-1][2] = max(legs[-1][2], o)
            continue
        ps = legs[-1][0]
        via = m.graph.path_sections(int(seg.sec_end[ps]), int(seg.sec_start[s]))
        if via is None or seg.sec_reverse[ps] == s:
            runs.append([[s, o, o]])
            continue
        legs[-1][2] = float(seg.sec_length[ps])
        for v in via:
            legs.append([v, 0.0, float(seg.sec_length[v])])
        legs.append([s, 0.0, o])
    all_sections = np.unique([lg[0] for r in runs for lg in r]).astype(np.int64)
    # the path the simulator drives: the longest continuous run
    legs = max(runs, key=lambda r: sum(lg[2] - lg[1] for lg in r)) if runs else []
    legs = [lg for lg in legs if lg[2] - lg[1] > 0.5]
    parts: list[np.ndarray] = []
    segs: list[tuple[str, float, float]] = []
    acc = 0.0
    for s, a, b in legs:
        sxy, cum = seg.section_xy(s), seg.section_cum(s)
        inner = (cum > a) & (cum < b)
        p = np.vstack([[np.interp(a, cum, sxy[:, 0]), np.interp(a, cum, sxy[:, 1])], sxy[inner],
                       [np.interp(b, cum, sxy[:, 0]), np.interp(b, cum, sxy[:, 1])]])
        parts.append(p if not parts else p[1:] if np.allclose(p[0], parts[-1][-1]) else p)
        n = int(seg.sec_nbins[s])
        for k in range(n):
            lo, hi = seg.bin_edge(s, k), seg.bin_edge(s, k + 1) if k + 1 < n else float(seg.sec_length[s])
            x0, x1 = max(lo, a), min(hi, b)
            if x1 > x0:
                segs.append((seg.seg_id[seg.sec_seg0[s] + k], acc + x0 - a, acc + x1 - a))
        acc += b - a
    pxy = np.vstack(parts) if parts else np.zeros((0, 2))
    return RoutePath(rid, np.array([lg[0] for lg in legs], np.int64), [tuple(lg) for lg in legs], pxy,
                     cumlen(pxy) if len(pxy) else np.zeros(0), segs, all_sections, _edge_legs(seg, legs))


def m_index(network, segment_length):
    seg = network.segments(segment_length or getattr(network, "default_segment_length", 100.0))
    return shared(seg, "cand", lambda: CandidateIndex(seg))
