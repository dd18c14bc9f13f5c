"""Sensor health from the samples (pipeline/passes/sensor_health.py): each figure on constructed
streams with a known answer, then each simulator fault flagged on its bus and on no other."""

from __future__ import annotations

import numpy as np
import pytest

from busride.pipeline.passes import sensor_health as sh
from busride.pipeline.passes.sensor_health import SensorHealth
from busride.wire.records import AccelChunk, GpsFix

FS = 750.0


def _feed(mon: SensorHealth, bus: str, x: np.ndarray, *, chunk: int = 750, t_err_s=None, drop=()) -> None:
    for k in range(x.size // chunk):
        if k in drop:
            continue
        t0 = k * chunk / FS + (0.0 if t_err_s is None else float(t_err_s[k]))
        mon.observe(AccelChunk(bus, int(round(t0 * 1e9)), FS, x[k * chunk:(k + 1) * chunk].astype(np.float32)))


def _noise(seed: int, seconds: float) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal(int(seconds * FS)) * 0.3


def test_jitter_is_the_rms_boundary_error_in_samples():
    mon = SensorHealth()
    err = np.random.default_rng(1).standard_normal(200) * 2e-3          # 2 ms RMS per header
    _feed(mon, "b", _noise(0, 200), t_err_s=err)
    m = mon.metrics("b")
    # an interval's error is e[k+1] − e[k]: RMS √2 · 2 ms = 2.12 samples at 750 Hz
    want = np.sqrt(np.mean(np.diff(err) ** 2)) * FS
    assert m["jitter_samples_rms"] == pytest.approx(want, rel=1e-3) and m["dropout_share"] == 0
    assert "rate_jitter" in mon.flags("b")


def test_just_judged_is_true_for_the_records_that_trigger_a_judgement():
    mon = SensorHealth()
    x = _noise(2, 3 * sh.EVAL_EVERY + 5).astype(np.float32)
    judged = []
    for k in range(x.size // 750):
        mon.observe(AccelChunk("b", int(round(k * 1e9)), FS, x[k * 750:(k + 1) * 750]))
        judged.append(mon.just_judged("b"))
    assert [k + 1 for k, j in enumerate(judged) if j] == [sh.EVAL_EVERY, 2 * sh.EVAL_EVERY, 3 * sh.EVAL_EVERY]
    assert not mon.just_judged("never-seen")


def test_dropouts_count_the_missing_chunks_and_nan_samples():
    mon = SensorHealth()
    x = _noise(0, 200)
    x[5000:5075] = np.nan                                                # 75 NaN samples
    _feed(mon, "b", x, drop={10, 11, 50})                                # 3 chunks lost
    m = mon.metrics("b")
    assert m["dropout_share"] == pytest.approx((3 * 750 + 75) / (200 * 750), rel=1e-6)
    assert m["jitter_samples_rms"] == pytest.approx(0.0, abs=1e-3)
    assert mon.flags("b") == ("sample_dropouts",)


def _equal_runs(x: np.ndarray, a: float, chunk: int = 750) -> int:
    """Reference count, plainly: samples in runs of ≥ 3 equal values at ±a, within each chunk."""
    n = 0
    for c in range(0, x.size, chunk):
        y = x[c:c + chunk]
        k = 0
        while k < y.size:
            j = k
            while j + 1 < y.size and y[j + 1] == y[k]:
                j += 1
            if j - k + 1 >= 3 and abs(y[k]) == np.float32(a):
                n += j - k + 1
            k = j + 1
    return n


def test_a_late_chunk_fills_its_gap():
    mon = SensorHealth()
    x = _noise(0, 200)
    _feed(mon, "b", x, drop={10})
    assert mon.metrics("b")["dropout_share"] == pytest.approx(750 / (200 * 750))
    mon.observe(AccelChunk("b", int(10 * 1e9), FS, x[7500:8250].astype(np.float32)))   # re-sent, arrives last
    assert mon.metrics("b")["dropout_share"] == 0


def test_clipping_counts_the_runs_at_full_scale_only():
    from scipy import signal

    x = signal.sosfilt(signal.butter(2, 3.0, fs=FS, output="sos"), _noise(0, 200)) * 8   # seat-like, slow
    clean = SensorHealth()
    _feed(clean, "b", x)
    assert clean.metrics("b")["clip_share"] == 0                          # continuous samples never repeat at a peak
    a = 2 * float(np.std(x))
    y = np.clip(x, -a, a).astype(np.float32)
    clipped = SensorHealth()
    _feed(clipped, "b", y)
    want = _equal_runs(y, a)
    assert want > 0.01 * y.size
    assert clipped.metrics("b")["clip_share"] * y.size == pytest.approx(want, rel=0.01)
    assert "clipping" in clipped.flags("b")


def _mount(x: np.ndarray, f0: float) -> np.ndarray:
    from busride.edge.sim.faults import Fault, FaultBank
    return FaultBank((Fault("b", "resonance", f0),), ["b"], FS, 0).mount(0, x)


def test_resonance_stands_out_against_the_fleet_and_broad_differences_do_not():
    from scipy import signal

    sos = signal.butter(4, 15.0, fs=FS, output="sos")                   # a seat-like spectrum falling above 15 Hz
    mon = SensorHealth()
    for i in range(6):
        x = signal.sosfilt(sos, _noise(10 + i, 400)) * (0.9 + 0.04 * i)  # gains differ: normalised away
        if i == 4:
            x = signal.sosfilt(signal.butter(2, 25.0, fs=FS, output="sos"), x)   # a broad tilt: not a resonance
        if i == 5:
            x = _mount(x, 16.0)
        _feed(mon, f"b{i}", x + np.random.default_rng(i).standard_normal(x.size) * 0.002)
    ratios = {b: mon.metrics(b)["resonance_ratio"] for b in mon.bus_ids()}
    assert ratios["b5"] > 2 * sh.RESONANCE_RATIO and mon.metrics("b5")["resonance_hz"] == pytest.approx(16.0, abs=1.5)
    assert max(v for b, v in ratios.items() if b != "b5") < sh.RESONANCE_RATIO / 2
    assert [b for b in mon.bus_ids() if "mount_resonance" in mon.flags(b)] == ["b5"]


def test_gps_gaps_outliers_and_hdop():
    mon = SensorHealth()
    t = np.arange(0, 2000.0)
    keep = ~(((t % 100) >= 10) & ((t % 100) < 50))                       # 40 s of every 100 s without a fix
    for i in np.flatnonzero(keep):
        lat = 1.35 + t[i] * 1e-5 + (0.01 if i % 97 == 0 else 0.0)       # every 97th fix 1.1 km off
        mon.observe(GpsFix("g", int(t[i] * 1e9), lat, 103.8, hdop=5.0))
    m = mon.metrics("g")
    assert m["gps_gap_share"] == pytest.approx(0.4, abs=0.02)
    assert m["gps_hdop_median"] == pytest.approx(5.25, abs=0.26) and m["gps_outlier_share"] > 0.01
    assert mon.flags("g") == ("gps_fix_gaps", "gps_hdop", "gps_outliers")


def test_memory_per_bus_is_constant():
    mon = SensorHealth()
    _feed(mon, "b", _noise(0, 60))
    _feed(mon, "b", _noise(1, 600))
    assert mon.nbytes("b") <= 200 + (NB := (sh.NPERSEG // 2 + 1) * 8) + sh.NPERSEG * 4 + 21 * 8 and NB < 2100


def test_injected_faults_are_flagged_on_their_bus_and_nowhere_else():
    """The simulator's realistic buses (half-bus each, gains ±10 %, one drifting) with a fault on four."""
    from busride.edge.sim.faults import parse_fault
    from busride.edge.sim.fleet import FleetSim, SimParams
    from busride.edge.sim.scenario import apply_scenario

    faults = ("bus001:clip@1.5", "bus002:resonance@12", "bus003:jitter@0.2", "bus004:dropout@5")
    params = apply_scenario(SimParams(n_buses=7, duration_s=360, seed=3), "realistic",
                            faults=tuple(parse_fault(f) for f in faults))
    mon = SensorHealth()
    for rec in FleetSim(params=params).records():
        mon.observe(rec)
    got = mon.flags()
    assert got == {"bus000": (), "bus001": ("clipping",), "bus002": ("mount_resonance",), "bus003": ("rate_jitter",),
                   "bus004": ("sample_dropouts",), "bus005": (), "bus006": ()}, {b: mon.metrics(b) for b in got}


def test_the_end_of_a_stream_judges_every_bus_whatever_order_its_records_came_in(tmp_path):
    """Bus by bus (bus002's records all before the others'): its judgements ran before there was a fleet
    reference, so no resonance; the stream's end (the stage's flush) judges it on the whole fleet and
    stores it — the table equals the interleaved stream's (a CI run of the demo test once lost it so)."""
    from busride.edge.sim.faults import parse_fault
    from busride.edge.sim.fleet import FleetSim, SimParams
    from busride.edge.sim.scenario import apply_scenario
    from busride.pipeline.passes.fleet import SensorHealthSync
    from busride.storage.segments import SegmentStore

    params = apply_scenario(SimParams(n_buses=7, duration_s=360, seed=3), "realistic",
                            faults=(parse_fault("bus002:resonance@12"),))
    recs = sorted(FleetSim(params=params).records(), key=lambda r: r.bus_id != "bus002")   # stable: per bus in order
    st = SegmentStore(tmp_path / "s.db")
    sync = SensorHealthSync(st)
    for rec in recs:
        sync.observe(rec)
    assert "mount_resonance" not in sync.health.judged()["bus002"]       # judged before any reference existed
    sync.flush()
    assert sync.health.judged() == {**{f"bus00{i}": () for i in range(7)}, "bus002": ("mount_resonance",)}
    assert {b.bus_id: b.health for b in st.buses()} == {"bus002": ("mount_resonance",)}


def test_sync_stores_the_flags_and_reasserts_them_after_a_racing_recalibration(tmp_path):
    from busride.pipeline.passes.fleet import SensorHealthSync
    from busride.storage.segments import BusRecord, SegmentStore

    st = SegmentStore(tmp_path / "s.db")
    now = [0.0]
    sync = SensorHealthSync(st, resync_s=60.0, clock=lambda: now[0])
    x = _noise(0, 200)
    for k in range(200):
        if k not in (5, 6, 7, 8, 9):   # 2.5 % of the samples lost
            sync.observe(AccelChunk("b", int(k * 1e9), FS, x[k * 750:(k + 1) * 750].astype(np.float32)))
    assert [(b.bus_id, b.health) for b in st.buses()] == [("b", ("sample_dropouts",))]
    st.replace_buses([BusRecord("b", 1.02, health=("noisy",))])      # a recalibration that read the table before us
    now[0] = 61.0
    sync.observe(AccelChunk("b", int(200 * 1e9), FS, x[:750].astype(np.float32)))
    assert st.buses()[0].health == ("noisy", "sample_dropouts") and st.buses()[0].gain == 1.02
