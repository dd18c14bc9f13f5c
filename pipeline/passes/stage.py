"""The pipeline stage: typed records in, passes and aggregates out.

    on_message ─┬─ AccelChunk ─► Windowing.add_accel ──────────────┐
                └─ GpsFix ─────► Windowing.add_gps + matcher.push ─┴─► crossings ─► passes
                                                              ─► store.upsert_passes ─► aggregates

Every record also goes to the sensor-health hook (`fleet.SensorHealthSync`: per-bus sample
statistics, flags into the per-bus table and the log; docs/calibration.md §Sensor health).

Input is `busride.wire.AccelChunk` / `GpsFix`, whoever made them: ingest (a received message's
``Decoded.record``, with its seq), a replay of the archive, or a source directly (``busride survey``,
no seq). The stage dispatches on the type; anything else is counted as ``ignored``.

Per-segment aggregate state lives in memory (`SegmentAggregate`, seeded from the store the first
time a segment is touched, so a restarted worker continues where the store is) and is written back
to the store's aggregates table whenever a pass lands on that segment. A shared store (PostgreSQL,
``store.shared``: several workers write it) recomputes a touched segment's aggregate from all its
stored passes inside the store's transaction (`record_passes`) instead.
"""

from __future__ import annotations

import logging
from typing import Any, Callable, Iterable, Mapping

import numpy as np

from busride.wire.records import AccelChunk, GpsFix, Record
from busride.pipeline.passes.aggregate import DEFAULT_MIN_PASSES, SegmentAggregate, Summarizer
from busride.pipeline.passes.pass_ import FlagRules, Pass
from busride.pipeline.passes.windowing import Windowing
from busride.pipeline.science.estimators import DEFAULT_ESTIMATOR
from busride.storage.segments import AggregateRecord, SegmentRecord, SegmentStoreProtocol

log = logging.getLogger(__name__)


def _segment_objects(network: Any) -> list[Any]:
    """The segments of a pipeline.network Network (``.segments()`` → Segmentation), a Segmentation,
    or any iterable/mapping of segment objects."""
    segs = getattr(network, "segments", None)
    if segs is not None:
        segs = segs() if callable(segs) else segs
    elif hasattr(network, "__iter__"):
        segs = network
    if isinstance(segs, Mapping):
        segs = segs.values()
    return list(segs or [])


def segments_from_network(network: Any) -> list[SegmentRecord]:
    """Adapter onto pipeline.network segments (``Segment``: segment_id, road_name, road_class,
    direction, chainage_from_m/to_m, length_m, lonlat (n, 2) WGS84)."""
    out = []
    for s in _segment_objects(network):
        geom = getattr(s, "lonlat", None)
        if geom is None:
            geom = getattr(s, "geometry_wgs84", None) or getattr(s, "geometry", None)
        if geom is not None and not isinstance(geom, dict):
            coords = np.asarray(getattr(geom, "coords", geom), float)  # (n, 2) lon, lat
            geom = {"type": "LineString", "coordinates": [[round(float(x), 7), round(float(y), 7)] for x, y in coords[:, :2]]}
        out.append(SegmentRecord(
            segment_id=str(s.segment_id), road_name=str(getattr(s, "road_name", "") or ""),
            road_class=str(getattr(s, "road_class", "") or ""), direction=str(getattr(s, "direction", "") or ""),
            chainage_from_m=float(getattr(s, "chainage_from_m", 0.0)), chainage_to_m=float(getattr(s, "chainage_to_m", 0.0)),
            length_m=float(getattr(s, "length_m", 0.0)), geometry=geom,
        ))
    return out


class PipelineStage:
    """Windowing + map matching + pass building + store + aggregation, for many buses.

    ``matcher_factory(network)`` builds the matcher (default: ``pipeline.matching.FleetMatcher``);
    ``calibration_tables`` maps bus type → CalibrationTable; ``bus_types`` maps bus id → type.
    ``on_passes`` (optional) is called with every batch of new passes (e.g. the survey command).
    """

    def __init__(
        self,
        network: Any,
        calibration_tables: Mapping[str, Any] | None,
        store: SegmentStoreProtocol | None,
        matcher_factory: Callable[[Any], Any] | None = None,
        bus_types: Mapping[str, str] | None = None,
        min_passes: int = DEFAULT_MIN_PASSES,
        lateness_s: float = 30.0,
        rules: FlagRules = FlagRules(),
        on_passes: Callable[[list[Pass]], None] | None = None,
        estimator: str = DEFAULT_ESTIMATOR,
        noise_m_s2: float = 0.02,
        seat_ahead_m: float = 0.0,
        wheelbase_m: float = 0.0,
    ) -> None:
        self.network = network
        self.store = store
        self.min_passes = int(min_passes)
        self.on_passes = on_passes
        if matcher_factory is None:
            from busride.pipeline.matching import FleetMatcher  # type: ignore[import-not-found]
            matcher_factory = FleetMatcher
        self.matcher = matcher_factory(network)
        # ``estimator`` drives each pass's iri_m_per_km (every estimator's result is kept beside it);
        # ``noise_m_s2``: the seat sensor's white-noise RMS, which sets the reconstruction's band;
        # ``seat_ahead_m``/``wheelbase_m``: where the sensor sits on the bus (the reconstruction inverts it)
        self.windowing = Windowing(calibration_tables, bus_types, lateness_s=lateness_s, rules=rules,
                                   estimator=estimator, noise_m_s2=noise_m_s2, seat_ahead_m=seat_ahead_m,
                                   wheelbase_m=wheelbase_m)
        self._aggs: dict[str, SegmentAggregate] = {}
        self._known_segments: set[str] = set()
        # one summarizer: the segment interval's context (lengths, calibration SE, fleet gains)
        self.summarizer = Summarizer(self.min_passes, calibration=dict(calibration_tables or {}) or None)
        if store is not None and network is not None:
            segs = segments_from_network(network)
            store.upsert_segments(segs)
            self._known_segments.update(s.segment_id for s in segs)
            self.summarizer.lengths_m.update((s.segment_id, s.length_m) for s in segs)
        self._gains_watch = None
        if store is not None:
            from busride.pipeline.passes.fleet import GainsWatch, gains_from_store
            self.summarizer.gains = gains_from_store(store)  # a fleet calibration already in the store applies
            self._gains_watch = GainsWatch(store, self.summarizer)   # … and one written later, within 30 s
        self.stats = {"messages": 0, "ignored": 0, "passes": 0}
        # sensor health from the samples (docs/calibration.md §Sensor health): fed every record
        from busride.pipeline.passes.fleet import SensorHealthSync
        self._health_sync = SensorHealthSync(store)
        self.health = self._health_sync.health
        self._observe_health = self._health_sync.observe

    # --- input ----------------------------------------------------------------------------
    def on_message(self, record: Record) -> None:
        """One `AccelChunk` or `GpsFix` (anything else is counted as ignored)."""
        self.stats["messages"] += 1
        self._observe_health(record)
        if isinstance(record, AccelChunk):
            self.windowing.add_accel(record.bus_id, record.t0_ns / 1e9, record.rate_hz, record.samples, seq=record.seq,
                                     gravity_included=record.gravity_included)
            self._commit(self.windowing.poll())
        elif isinstance(record, GpsFix):
            self._gps(record.bus_id, record.t_ns / 1e9, record.lat_deg, record.lon_deg, record.speed_mps, record.hdop)
        else:
            self.stats["ignored"] += 1

    def on_records(self, records: Iterable[Record]) -> None:
        for r in records:
            self.on_message(r)

    def on_messages(self, batch: Iterable[Record]) -> None:
        """A batch of records (e.g. everything ingest received in the last 100 ms): the accel blocks
        of many buses with the same rate and length are W_k-filtered in one call, and all GPS fixes
        go to the matcher in one push, in event-time order. Same passes as one by one."""
        groups: dict[tuple[float, int], list[AccelChunk]] = {}
        gps: list[GpsFix] = []
        rest: list[Any] = []
        for r in batch:
            if not isinstance(r, AccelChunk) or r.gravity_included is False:
                self._observe_health(r)   # (gravity-included blocks go through on_message, which observes them)
            if isinstance(r, AccelChunk):
                groups.setdefault((float(r.rate_hz), len(r.samples)), []).append(r)
            elif isinstance(r, GpsFix):
                gps.append(r)
            else:
                rest.append(r)
        for (rate, n), blocks in sorted(groups.items()):
            blocks.sort(key=lambda b: (b.t0_ns, b.bus_id))
            while blocks:  # one block per bus per call (a bus's blocks must go in order)
                seen, now, later = set(), [], []
                for b in blocks:
                    (later if b.bus_id in seen else now).append(b)
                    seen.add(b.bus_id)
                if any(b.gravity_included for b in now):
                    for b in now:
                        self.on_message(b)
                else:
                    self.stats["messages"] += len(now)
                    self.windowing.add_accel_many([b.bus_id for b in now], np.array([b.t0_ns / 1e9 for b in now]), rate,
                                                  np.stack([b.samples for b in now]), seqs=[b.seq for b in now])
                blocks = later
        self._commit(self.windowing.poll())
        if gps:  # all fixes of the batch in ONE matcher call, in event-time order (stable: per bus kept)
            gps.sort(key=lambda f: f.t_ns)
            bus = [f.bus_id for f in gps]
            t = np.array([f.t_ns / 1e9 for f in gps])
            lat, lon = np.array([f.lat_deg for f in gps]), np.array([f.lon_deg for f in gps])
            spd, hd = np.array([f.speed_mps for f in gps]), np.array([f.hdop for f in gps])
            rows: dict[str, list[int]] = {}  # fixes of each bus, in batch order (one pass: linear in the batch)
            for i, b in enumerate(bus):
                rows.setdefault(b, []).append(i)
            for b in sorted(rows):
                k = np.array(rows[b])
                self.windowing.add_gps(b, t[k], spd[k], hd[k], lat[k], lon[k])
            self.stats["messages"] += len(gps)
            crossings = self.matcher.push(bus, t, lat, lon, speed=spd, hdop=hd)
            if crossings:
                self._commit(self.windowing.add_crossings(crossings))
        for r in rest:
            self.on_message(r)  # counted as ignored

    def _gps(self, bus: str, t: float, lat: float, lon: float, speed: float, hdop: float) -> None:
        self.windowing.add_gps(bus, t, speed, hdop, lat, lon)
        crossings = self.matcher.push([bus], np.array([t]), np.array([lat]), np.array([lon]),
                                      speed=np.array([speed]), hdop=np.array([hdop]))
        if crossings:
            self._commit(self.windowing.add_crossings(crossings))

    def on_gap(self, bus: str, *args: Any, **kwargs: Any) -> None:
        """Data of ``bus`` is known to be missing (spool discard, quarantined block): reset now."""
        self.windowing.on_gap(bus)
        self._commit(self.windowing.poll())

    def flush(self) -> list[Pass]:
        crossings = self.matcher.flush()
        passes = self.windowing.add_crossings(crossings) + self.windowing.flush()
        self._commit(passes)
        self._health_sync.flush()   # every bus judged on the whole fleet's spectra (order-independent)
        return passes

    # --- output ---------------------------------------------------------------------------
    def _commit(self, passes: list[Pass]) -> None:
        if not passes:
            return
        self.stats["passes"] += len(passes)
        if self.on_passes is not None:
            self.on_passes(passes)
        if self.store is None:
            return
        self._ensure_segments(passes)
        if self._gains_watch is not None:
            self._gains_watch.refresh()
        if getattr(self.store, "shared", False):
            # other workers write the same segments (PostgreSQL): the aggregate is recomputed from
            # all stored passes in the store's transaction, under its per-segment lock
            self.store.record_passes(passes, self._summarize)
            return
        self.store.upsert_passes(passes)
        touched: dict[str, SegmentAggregate] = {}
        for p in passes:
            agg = self._aggs.get(p.segment_id)
            if agg is None:
                agg = self._aggs[p.segment_id] = SegmentAggregate(p.segment_id)
                for old in self.store.passes(p.segment_id):
                    agg.add(old)
            agg.add(p)
            touched[p.segment_id] = agg
        self.store.upsert_aggregates(AggregateRecord(sid, self.summarizer.finalize(a)) for sid, a in sorted(touched.items()))

    def _summarize(self, segment_id: str, passes: list[Any]) -> dict[str, Any]:
        agg = SegmentAggregate(segment_id)
        for p in passes:
            agg.add(p)
        self._aggs[segment_id] = agg
        return self.summarizer.finalize(agg)

    def _ensure_segments(self, passes: list[Pass]) -> None:
        """Along-track (survey) matchers invent segments as they go: store their geometry too."""
        new = {p.segment_id for p in passes} - self._known_segments
        if not new:
            return
        known = getattr(self.matcher, "segments", {}) or {}
        recs = segments_from_network([known[s] for s in sorted(new) if s in known])
        if recs:
            self.store.upsert_segments(recs)
            self.summarizer.lengths_m.update((r.segment_id, r.length_m) for r in recs)
        self._known_segments.update(new)

    def aggregate_properties(self, segment_id: str) -> dict[str, Any] | None:
        a = self._aggs.get(segment_id)
        return self.summarizer.finalize(a) if a else None


