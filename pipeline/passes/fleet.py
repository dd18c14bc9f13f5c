"""The fleet cross-calibration on a segment store: per-bus gains, drift alarms, health flags, the
per-bus table, and the map recomputed with the gains (docs/calibration.md §Fleet cross-calibration).

`calibrate_fleet(store, summarizer)` is the one implementation behind `busride calibrate fleet` and
the `busride run` aggregator's cadence (`[aggregator] fleet_gains_s`). Everything is recomputed from
the stored passes (raw values, never rewritten), so the result depends only on the pass set: replay
and live give the same table and the same map.

Steps: (1) `fleet_gains.fit_fleet_gains` on the usable passes' log IRI; (2) per bus, a CUSUM on its
offsets against the fleet in time order (`drift.cusum`); (3) a bus with an alarm is split at the
estimated change into two pseudo-buses (before / since) and the gains are fitted again, so the
bus's passes since the change are **corrected with its post-change gain** (not held back: the map
keeps the bus's coverage) and its passes before with the old one; (4) health flags; (5) the table is
replaced and every segment's aggregate recomputed with the gains (`Summarizer`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from busride.pipeline.passes.aggregate import BusGain, Summarizer
from busride.pipeline.science.drift import DEFAULT_H, DEFAULT_K, DEFAULT_WARMUP, cusum
from busride.core.csvinput import DEFAULT_SURVEY_SE
from busride.pipeline.science.fleet_gains import fit_fleet_gains
from busride.pipeline.passes.sensor_health import SAMPLE_FLAGS, SensorHealth
from busride.storage.segments import BusRecord

log = logging.getLogger(__name__)

#: A bus needs this many segments shared with other buses before its gain is applied (else gain 1,
#: health flag ``few_shared_segments``).
DEFAULT_MIN_SHARED = 10
_SINCE = "\x00since"   # pseudo-bus suffix for the passes after a detected change (never a real bus id)
_MAD = 1.4826

# Health flags from what the store already holds (docs/calibration.md §Sensor health). A flag rate is
# judged against the fleet's, because GPS and coverage problems are mostly the routes' (urban canyons,
# stops), not the bus's: a bus is flagged when its rate exceeds both the floor and RELATIVE × the
# fleet's median rate, with at least MIN_FLAGGED such passes.
HEALTH_RULES: dict[str, tuple[str, float]] = {
    "dropouts": ("accel_gap", 0.05),         # acceleration gaps (spool discards, quarantined blocks, NaN runs)
    "gps_poor": ("poor_gps", 0.10),          # poor GPS (hdop, map-matching quality)
    "partial_coverage": ("partial_coverage", 0.10),
}
HEALTH_RELATIVE = 2.5
MIN_FLAGGED = 5
#: ``noisy``: the bus's residuals against the fleet spread more than NOISY_RATIO × the fleet's σ (a
#: loose mount, a failing sensor: the same road reads differently pass after pass).
NOISY_RATIO = 2.0


@dataclass
class FleetReport:
    buses: list[BusRecord]
    sigma: float
    segments_recomputed: int
    alarms: list[str] = field(default_factory=list)
    anchored_by: dict[str, str] = field(default_factory=dict)   # bus → "buses" | "reference" | "median"


def gains_from_store(store: Any) -> dict[str, BusGain]:
    """The per-bus table as aggregation corrections (empty if the store has none yet)."""
    rows = store.buses() if hasattr(store, "buses") else []
    return {b.bus_id: bus_gain(b) for b in rows}


class GainsWatch:
    """Keeps a process's `Summarizer` on the per-bus table in force: another process (`busride
    calibrate fleet`, the aggregator's cadence) may replace it while this one writes aggregates.
    ``refresh()`` re-reads the table at most every ``every_s`` seconds and swaps the gains in when the
    table changed (its rows' stamps), so a touched segment is never rewritten with stale gains for
    longer than that."""

    def __init__(self, store: Any, summarizer: Summarizer, every_s: float = 30.0,
                 clock: Any = None) -> None:
        import time
        self.store, self.summarizer, self.every_s = store, summarizer, float(every_s)
        self._clock = clock or time.monotonic
        self._next = self._clock() + self.every_s
        self._stamp = self._read()[0]

    def _read(self) -> tuple[tuple, list[BusRecord]]:
        rows = self.store.buses() if hasattr(self.store, "buses") else []
        return tuple((b.bus_id, b.updated_at) for b in rows), rows

    def refresh(self, force: bool = False) -> bool:
        if not force and self._clock() < self._next:
            return False
        self._next = self._clock() + self.every_s
        stamp, rows = self._read()
        if stamp == self._stamp:
            return False
        self._stamp = stamp
        self.summarizer.gains = {b.bus_id: bus_gain(b) for b in rows}
        return True


def bus_gain(b: BusRecord) -> BusGain:
    se = 0.0
    if b.gain_ci_low > 0 and b.gain_ci_high > 0 and math.isfinite(b.gain_ci_low) and math.isfinite(b.gain_ci_high):
        se = (math.log(b.gain_ci_high) - math.log(b.gain_ci_low)) / (2 * 1.959964)
    before = b.gain_before if b.drift_alarm and math.isfinite(b.gain_before) else None
    return BusGain(float(b.gain) if math.isfinite(b.gain) and b.gain > 0 else 1.0, se, before,
                   b.drift_at_ns if before is not None else None)


def _health(passes: list[Any]) -> dict[str, tuple[str, ...]]:
    """Flag-rate health flags per bus (rules above)."""
    buses = sorted({p.bus_id for p in passes})
    total = {b: 0 for b in buses}
    counts = {name: {b: 0 for b in buses} for name in HEALTH_RULES}
    for p in passes:
        total[p.bus_id] += 1
        for name, (flag, _) in HEALTH_RULES.items():
            if flag in p.flags:
                counts[name][p.bus_id] += 1
    out: dict[str, list[str]] = {b: [] for b in buses}
    for name, (_, floor) in HEALTH_RULES.items():
        rates = np.array([counts[name][b] / total[b] for b in buses]) if buses else np.array([])
        limit = max(floor, HEALTH_RELATIVE * float(np.median(rates))) if rates.size else floor
        for b, r in zip(buses, rates):
            if r > limit and counts[name][b] >= MIN_FLAGGED:
                out[b].append(name)
    return {b: tuple(f) for b, f in out.items()}


def calibrate_fleet(store: Any, summarizer: Summarizer | None = None, *, anchor_buses: Sequence[str] = (),
                    min_shared: int = DEFAULT_MIN_SHARED, bootstrap: int = 200, seed: int = 0,
                    k: float | None = DEFAULT_K, h: float | None = DEFAULT_H, warmup: int = DEFAULT_WARMUP,
                    recompute: bool = True, reference: Mapping[str, float] | None = None,
                    reference_rel_se: float = DEFAULT_SURVEY_SE) -> FleetReport:
    """Fit, detect, store the per-bus table and (``recompute``) re-aggregate every segment (module doc).
    ``reference``: a profiler survey (segment id → IRI) that anchors each group of buses driving
    surveyed segments (`fleet_gains` module doc), its relative SE per segment ``reference_rel_se``."""
    ref = dict(reference_rel_se=reference_rel_se, reference=reference)
    all_passes = store.passes()
    usable = [p for p in all_passes if not p.flags and p.iri_m_per_km > 0 and math.isfinite(p.iri_m_per_km)]
    usable.sort(key=lambda p: (p.bus_id, p.t_enter_ns, p.segment_id))
    bus = np.array([p.bus_id for p in usable], dtype=object)
    seg = [p.segment_id for p in usable]
    t = np.array([p.t_enter_ns for p in usable], np.int64)
    y = np.log(np.array([p.iri_m_per_km for p in usable], float))
    health = _health(all_passes)
    records: list[BusRecord] = []
    alarms: list[str] = []
    anchored_by: dict[str, str] = {}
    sigma = float("nan")
    if usable:
        fit = fit_fleet_gains(bus, seg, y, anchor_buses=anchor_buses, bootstrap=0, seed=seed, **ref)
        shared0 = dict(zip(fit.bus_ids, fit.shared_segments.tolist()))   # distinct segments, before any split
        order = {b: np.flatnonzero(bus == b) for b in fit.bus_ids}          # each in time order (sorted above)
        # Detect, split the alarmed buses, refit, detect again on the cleaner segment effects: a stepping
        # bus inflates the effects of the segments it drives, which can push the buses sharing them over
        # the threshold in the first round; an alarm stands only if it is still raised after the split.
        changes: dict[str, tuple[int, Any]] = {}
        for _ in range(4):
            found: dict[str, tuple[int, Any]] = {}
            for b, sel in order.items():
                d = cusum(fit.pass_offset[sel], fit.sigma, k=k, h=h, warmup=warmup)
                if d.alarm and d.change_index is not None:
                    found[b] = (int(t[sel][d.change_index]), d)
            if {b: c[0] for b, c in found.items()} == {b: c[0] for b, c in changes.items()}:
                break
            changes = found
            split = bus.copy()
            for b, (at, _d) in changes.items():
                split[(bus == b) & (t >= at)] = b + _SINCE
            fit = fit_fleet_gains(split, seg, y, anchor_buses=anchor_buses, bootstrap=0, seed=seed, **ref)
        sigma = fit.sigma
        for b, (at, d) in sorted(changes.items()):
            alarms.append(b)
            log.warning("drift alarm: bus %s reads %s than the fleet since %s (alarm after %d passes of it)",
                        b, "higher" if d.direction > 0 else "lower", _iso(at), int(d.alarm_index - d.change_index + 1))
        changes_at = {b: c[0] for b, c in changes.items()}
        split = bus.copy()
        for b, at in changes_at.items():
            split[(bus == b) & (t >= at)] = b + _SINCE
        fit = fit_fleet_gains(split, seg, y, anchor_buses=anchor_buses, bootstrap=bootstrap, seed=seed, **ref)
        idx = {b: i for i, b in enumerate(fit.bus_ids)}
        pos = np.searchsorted(np.array(fit.bus_ids, dtype=object), split)
        resid = fit.pass_offset - fit.log_gain[pos]          # per pass: y − s_seg − g_bus
        for b in sorted({str(x) for x in bus}):
            now = idx[b + _SINCE] if b in changes else idx[b]
            before = idx[b] if b in changes else None
            # a group not linked to the main fleet is anchored to its own median bus: applied, but flagged
            ok = int(fit.shared_segments[now]) >= min_shared
            flags = list(health.get(b, ()))
            if not ok:
                flags.append("few_shared_segments")
            elif fit.group[now] != 0:
                flags.append("isolated_group")
            anchored_by[b] = fit.anchored_by[now]
            sel = bus == b
            spread = _MAD * float(np.median(np.abs(resid[sel] - np.median(resid[sel])))) if sel.any() else 0.0
            if sel.sum() >= 2 * MIN_FLAGGED and spread > NOISY_RATIO * fit.sigma:
                flags.append("noisy")
            records.append(BusRecord(
                b, float(fit.gain[now]) if ok else 1.0,
                float(fit.gain_ci_low[now]) if ok else float("nan"), float(fit.gain_ci_high[now]) if ok else float("nan"),
                int(np.sum(bus == b)), int(shared0[b]),
                b in changes, changes_at.get(b), tuple(sorted(flags)),
                float(fit.gain[before]) if before is not None and fit.shared_segments[before] >= min_shared else float("nan")))
    for b in sorted(set(health) - {r.bus_id for r in records}):   # buses with flagged passes only
        records.append(BusRecord(b, 1.0, health=tuple(sorted(health[b] + ("few_shared_segments",)))))
    records = _keep_sensor_flags(store, records)
    store.replace_buses(records)
    n = 0
    if recompute:
        n = recompute_aggregates(store, summarizer or Summarizer(), gains={r.bus_id: bus_gain(r) for r in records})
    return FleetReport(records, sigma, n, alarms, anchored_by)


def _keep_sensor_flags(store: Any, records: list[BusRecord]) -> list[BusRecord]:
    """The table's sensor-health flags from the samples (`sensor_health.SAMPLE_FLAGS`: the
    pipeline stage merges them in as it judges them) carried into the recomputed rows, read just
    before the table is replaced; a bus with such flags and no usable pass keeps a row of its own."""
    from dataclasses import replace

    kept = {b.bus_id: tuple(f for f in b.health if f in SAMPLE_FLAGS) for b in store.buses()}
    kept = {b: f for b, f in kept.items() if f}
    out = [replace(r, health=tuple(sorted(set(r.health) | set(kept.get(r.bus_id, ()))))) for r in records]
    have = {r.bus_id for r in records}
    out += [BusRecord(b, 1.0, health=f) for b, f in sorted(kept.items()) if b not in have]
    return sorted(out, key=lambda r: r.bus_id)


def store_sensor_health(store: Any, flags: dict[str, tuple[str, ...]]) -> None:
    """The stage's sensor-health flags of these buses into the per-bus table (their other flags kept)."""
    if hasattr(store, "merge_bus_health"):
        store.merge_bus_health(flags, SAMPLE_FLAGS)


class SensorHealthSync:
    """The pipeline stage's sensor-health hook (`PipelineStage` calls ``observe`` with every
    record): a bus whose flags changed is logged (WARNING when it turns unhealthy, INFO when back
    to normal) and its flags merged into the store's per-bus table; every ``resync_s`` the table is
    checked against what this stage judged (a fleet recalibration elsewhere may have raced us)."""

    def __init__(self, store: Any, resync_s: float = 60.0, clock: Any = None) -> None:
        import time
        self.store, self.health, self.resync_s = store, SensorHealth(), float(resync_s)
        self._clock = clock or time.monotonic
        self._next = self._clock() + self.resync_s

    def _changed(self, bus: str, flags: tuple[str, ...]) -> None:
        m = self.health.metrics(bus)
        if flags:
            log.warning("bus %s: sensor health %s (jitter %.2f samples RMS, dropouts %.2f%%, clipped %.3f%%, "
                        "resonance ×%.1f at %.1f Hz, GPS gaps %.1f%%, outliers %.1f%%, HDOP %.1f)", bus, ", ".join(flags),
                        m["jitter_samples_rms"], 100 * m["dropout_share"], 100 * m["clip_share"], m["resonance_ratio"],
                        m["resonance_hz"], 100 * m["gps_gap_share"], 100 * m["gps_outlier_share"], m["gps_hdop_median"])
        else:
            log.info("bus %s: sensor health back to normal", bus)

    def flush(self) -> None:
        """The end of a stream (the stage's flush): every bus judged once more on the whole fleet's
        spectra (`SensorHealth.evaluate_all`), the changes logged and stored — so the table a demo or a
        replay ends with does not depend on the order its records arrived in."""
        changed = self.health.evaluate_all()
        for bus, flags in changed.items():
            self._changed(bus, flags)
        if self.store is not None and changed:
            store_sensor_health(self.store, changed)

    def observe(self, record: Any) -> None:
        if self.health.observe(record):
            bus = record.bus_id
            flags = self.health.judged()[bus]
            self._changed(bus, flags)
            if self.store is not None:
                store_sensor_health(self.store, {bus: flags})
        if self.store is not None and self._clock() >= self._next:
            self._next = self._clock() + self.resync_s
            judged = self.health.judged()
            if judged:
                stored = {b.bus_id: tuple(f for f in b.health if f in SAMPLE_FLAGS) for b in self.store.buses()}
                stale = {b: f for b, f in judged.items() if stored.get(b, ()) != f}
                if stale:
                    store_sensor_health(self.store, stale)


def recompute_aggregates(store: Any, summarizer: Summarizer, gains: dict[str, BusGain] | None = None,
                         chunk: int = 500) -> int:
    """Every segment's aggregate from all its stored passes with ``summarizer`` (after new gains),
    through the store's `recompute_segments` (PostgreSQL: under the per-segment locks the workers take,
    so a pass committed meanwhile is never overwritten by a stale aggregate), ``chunk`` segments per
    transaction."""
    if gains is not None:
        summarizer.gains = gains
    if not summarizer.lengths_m:
        summarizer.lengths_m.update((s.segment_id, s.length_m) for s in store.segments())
    ids = sorted({a.segment_id for a in store.aggregates()} | {p.segment_id for p in store.passes()})
    for i in range(0, len(ids), chunk):
        store.recompute_segments(ids[i:i + chunk], summarizer)
    return len(ids)


def _iso(t_ns: int) -> str:
    from datetime import datetime, timezone
    return datetime.fromtimestamp(t_ns / 1e9, tz=timezone.utc).isoformat().replace("+00:00", "Z")
