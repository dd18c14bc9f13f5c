"""Windowing: per-pass BRI vs direct references, event-time ordering, gaps, trimming."""

from __future__ import annotations

import math

import numpy as np
import pytest

from busride.pipeline.passes._science import wk_weight
from busride.pipeline.matching.crossings import Crossing
from busride.pipeline.passes.windowing import Windowing
from tests.passes_synth import feed_blocks, make_run


def _crossings(bus, t0, n, dur=10.0, start=10.0, speed=10.0):
    return [Crossing(bus, f"s{k:02d}", t0 + start + k * dur, t0 + start + (k + 1) * dur, 0.1, 0.1, speed, 10, 1.0, True)
            for k in range(n)]


def test_bri_equals_weighted_rms_of_same_samples():
    run = make_run(duration_s=120, fs=100, seed=1)
    w = Windowing()
    feed_blocks(w, "b", run)
    w.add_gps("b", run.t_gps, run.speed, 1.0)
    passes = w.add_crossings(_crossings("b", run.t_accel[0], 9)) + w.flush()
    y = wk_weight(run.accel, run.fs)
    assert len(passes) == 9
    for p in passes:
        m = (run.t_accel >= p.t_enter_s - 1e-9) & (run.t_accel < p.t_exit_s - 1e-9)
        ref = math.sqrt(np.mean(y[m] ** 2))
        assert p.bri_m_s2 == pytest.approx(ref, rel=1e-9)
        ref_vdv = (np.sum(y[m] ** 4) / run.fs) ** 0.25
        assert p.vdv_m_s175 == pytest.approx(ref_vdv, rel=1e-9)
        assert p.flags == () and p.coverage == pytest.approx(1.0)


def test_sine_gives_analytic_a_wz():
    """4 Hz sine, amplitude A: a_wz = |W_k(4 Hz)|·A/√2 with the ISO 2631-1 table value 0.967."""
    fs, A, f = 400.0, 1.5, 4.0
    t0 = 1000.0
    t = np.arange(0, 60, 1 / fs)
    x = A * np.sin(2 * np.pi * f * t)
    w = Windowing()
    for i in range(0, t.size, 200):
        w.add_accel("b", t0 + t[i], fs, x[i:i + 200])
    w.add_gps("b", t0 + np.arange(60.0), 11.0, 1.0)
    (p,) = w.add_crossings([Crossing("b", "s", t0 + 20.0, t0 + 30.0, 0.1, 0.1, 11.0, 10, 1.0, True)])
    assert p.bri_m_s2 == pytest.approx(0.967 * A / math.sqrt(2), rel=0.01)
    # VDV of a sine: (3/8 · (|W|A)^4 · T)^(1/4)
    assert p.vdv_m_s175 == pytest.approx((3 / 8 * (0.967 * A) ** 4 * 10.0) ** 0.25, rel=0.02)


def test_out_of_order_and_resent_blocks_give_same_passes():
    run = make_run(duration_s=90, fs=100, seed=2)
    rng = np.random.default_rng(5)

    def go(order):
        w = Windowing(lateness_s=30.0)
        feed_blocks(w, "b", run, order=order)
        w.add_gps("b", run.t_gps, run.speed, 1.0)
        return w.add_crossings(_crossings("b", run.t_accel[0], 7)) + w.flush(), w

    ref, _ = go(None)
    n = 90
    shuffled = []
    for start in range(0, n, 10):  # shuffle within 10 s windows (< lateness), re-send some
        chunk = list(range(start, min(start + 10, n)))
        rng.shuffle(chunk)
        shuffled += chunk + chunk[:3]
    got, w = go(shuffled)
    assert w.stats["duplicates"] >= 27
    assert [(p.segment_id, p.bri_m_s2, p.flags) for p in got] == [(p.segment_id, p.bri_m_s2, p.flags) for p in ref]


def test_missing_block_resets_filter_and_flags_gap_and_settling():
    run = make_run(duration_s=90, fs=100, seed=3)
    w = Windowing()
    order = [k for k in range(90) if k != 35]  # block 35 (t0+35 s) lost
    feed_blocks(w, "b", run, order=order)
    w.add_gps("b", run.t_gps, run.speed, 1.0)
    passes = {p.segment_id: p for p in w.add_crossings(_crossings("b", run.t_accel[0], 7)) + w.flush()}
    assert w.stats["resets"] == 2
    assert "accel_gap" in passes["s02"].flags  # 30–40 s contains the hole
    assert "filter_settling" in passes["s02"].flags or "filter_settling" in passes["s03"].flags
    assert passes["s01"].flags == () and passes["s05"].flags == ()
    # the pass after the gap uses only settled samples: compare to a fresh filter from 36 s
    y = wk_weight(run.accel[3600:], run.fs)
    t = run.t_accel[3600:]
    from busride.pipeline.passes._science import SETTLE_S as settle
    m = (t >= t[0] + settle) & (t >= run.t_accel[0] + 40) & (t < run.t_accel[0] + 50)
    assert passes["s03"].bri_m_s2 == pytest.approx(math.sqrt(np.mean(y[m] ** 2)), rel=1e-9)


def test_nan_samples_are_a_gap_not_poison():
    run = make_run(duration_s=60, fs=100, seed=4)
    acc = run.accel.copy()
    acc[2500:2550] = np.nan
    run.accel[:] = acc
    w = Windowing()
    feed_blocks(w, "b", run)
    w.add_gps("b", run.t_gps, run.speed, 1.0)
    passes = w.add_crossings(_crossings("b", run.t_accel[0], 4)) + w.flush()
    assert all(math.isfinite(p.bri_m_s2) for p in passes)
    assert "accel_gap" in passes[1].flags


def test_late_block_beyond_lateness_is_counted_not_merged():
    run = make_run(duration_s=80, fs=100, seed=6)
    w = Windowing(lateness_s=5.0)
    feed_blocks(w, "b", run, order=[k for k in range(80) if k != 20] + [20])
    assert w.stats["late_dropped"] == 1


def test_passes_wait_for_accel_and_state_is_trimmed():
    run = make_run(duration_s=400, fs=100, seed=7)
    w = Windowing(retain_s=60.0)
    w.add_gps("b", run.t_gps, run.speed, 1.0)
    cs = _crossings("b", run.t_accel[0], 30)
    assert w.add_crossings(cs) == []  # no accel yet: nothing ready
    blocks = feed_blocks(w, "b", run, order=range(0, 100))
    ready = w.poll()
    # exit + the 20 m trailing record (2 s at 10 m/s) ≤ 100 s: the reconstruction's record is complete
    assert [p.segment_id for p in ready] == [f"s{k:02d}" for k in range(8)]
    feed_blocks(w, "b", run, order=range(100, 400))
    ready += w.poll()
    assert len(ready) == 30
    assert w.retained_chunks("b") <= 62  # ~retain_s of 1 s blocks
    assert len(blocks) == 400


def test_bad_rate_is_an_error():
    with pytest.raises(ValueError, match="bad rate_hz"):
        Windowing().add_accel("b", 0.0, 0.0, np.zeros(10))


def test_unsupported_rate_is_counted_as_gap_not_crash():
    w = Windowing()
    w.add_accel("b", 0.0, 10.0, np.zeros(10))  # 10 Hz: too slow for W_k up to 80 Hz
    w.flush()
    assert w.stats["rejected"] == 1
    w.add_accel("b", 1.0, 100.0, np.zeros(100))
    w.flush()
    assert w.stats["blocks"] == 2 and w.retained_chunks("b") == 1


def test_many_bus_batch_path_equals_per_bus_path():
    runs = [make_run(duration_s=60, fs=100, seed=s) for s in range(5)]
    t0 = runs[0].t_accel[0]

    def crossings(w):
        for b, run in enumerate(runs):
            w.add_gps(f"b{b}", run.t_gps, run.speed, 1.0)
        return w.add_crossings([c for b in range(5) for c in _crossings(f"b{b}", t0, 4)])

    ref = Windowing()
    for b, run in enumerate(runs):
        feed_blocks(ref, f"b{b}", run, order=[k for k in range(60) if not (b == 2 and k == 20)])
    ref_p = crossings(ref) + ref.flush()

    w = Windowing()
    for k in range(60):
        ids = [f"b{b}" for b in range(5) if not (b == 2 and k == 20)]  # bus 2 loses a block: slow path
        rows = np.stack([runs[int(i[1])].accel[k * 100:(k + 1) * 100] for i in ids])
        w.add_accel_many(ids, np.full(len(ids), t0 + k), 100.0, rows, seqs=[k + 1] * len(ids))
    got = crossings(w) + w.flush()
    key = lambda p: (p.bus_id, p.segment_id)  # noqa: E731
    assert [(key(p), p.bri_m_s2, p.vdv_m_s175, p.flags) for p in sorted(got, key=key)] == \
           [(key(p), p.bri_m_s2, p.vdv_m_s175, p.flags) for p in sorted(ref_p, key=key)]
    assert w.stats["resets"] == 6  # five starts + bus 2's gap


def test_gps_lagging_far_behind_acceleration_loses_no_samples():
    """Acceleration of a whole 15 min run arrives before any GPS (a replay as fast as possible, a
    congested link) and the crossings come with the GPS: their samples are still there — the same
    passes as with no trimming at all."""
    run = make_run(duration_s=900, fs=100, seed=4)
    crossings = _crossings("b", run.t_accel[0], 80)

    def go(retain_s: float):
        w = Windowing(retain_s=retain_s)
        feed_blocks(w, "b", run)
        w.add_gps("b", run.t_gps, run.speed, 1.0)
        return w.add_crossings(crossings) + w.flush()

    lagging, untrimmed = go(300.0), go(1e9)
    assert len(lagging) == 80
    assert all(p.coverage == pytest.approx(1.0) for p in lagging)
    assert [p.bri_m_s2 for p in lagging] == [p.bri_m_s2 for p in untrimmed]


def _bus_over_profile(speed_of_x, seed=11, fs=750.0, length_m=760.0, noise=0.02):
    """A quarter-bus (±3 % off the estimator's nominal bus: no inverse crime) over a generated ISO
    8608 road at a speed that varies along it; the golden car's IRI of the true profile per 100 m."""
    from dataclasses import replace

    from busride.pipeline.science import iso8608
    from busride.pipeline.science.iri import iri_intervals
    from busride.pipeline.science.quarter_bus import QuarterBusParams, seat_acceleration
    rng = np.random.default_rng(seed)
    dx = 0.025
    elev = iso8608.generate_profile(length_m, dx, gd_n0=64e-6, waviness=2.0, seed=rng)
    nominal = QuarterBusParams.paper()
    bus = replace(nominal, **{f: getattr(nominal, f) * (1 + rng.uniform(-0.03, 0.03))
                              for f in ("m_p", "k_p", "c_p", "k2", "c", "mu", "k1")})
    v0 = float(speed_of_x(0.0))
    acc = seat_acceleration(elev, dx, v0, fs, bus)   # constant speed for the dynamics (the seat path)
    t = np.arange(acc.size) / fs
    x = v0 * t
    acc = acc + rng.normal(0.0, noise, acc.size)
    truth = [iv.iri_m_per_km for iv in iri_intervals(elev, dx, 100.0, start_index=int(round(100.0 / dx))).intervals]
    return t, x, acc.astype(np.float32), v0, truth


def test_reconstruction_per_pass_from_the_kept_raw_samples_matches_the_golden_car():
    """The windowing keeps each pass's raw record (lead-in and trailing margin) and the
    reconstruction IRI of every pass agrees with the golden car on the true road — and with the
    library called directly on the same samples; the ratio's IRI rides along unchanged."""
    from busride.pipeline.science.calibration import PAPER_TABLE8
    from busride.pipeline.science.estimators import PassSignal, RatioEstimator, ReconstructionEstimator
    t0 = 1_700_000_000.0
    t, x, acc, v, truth = _bus_over_profile(lambda _x: 9.0)
    fs = 750.0
    w = Windowing(retain_s=30.0)   # short retention: the lead-in must survive trimming
    tg = np.arange(0.0, t[-1], 1.0)
    w.add_gps("b", t0 + tg, np.full(tg.size, v), 1.0)
    cs = [Crossing("b", f"s{k}", t0 + (100.0 + 100 * k) / v, t0 + (200.0 + 100 * k) / v, 0.05, 0.05, v, 11, 1.0, True)
          for k in range(5)]
    assert w.add_crossings(cs) == []
    n = int(fs)
    out = []
    for k, i in enumerate(range(0, acc.size, n)):
        w.add_accel("b", t0 + t[i], fs, acc[i:i + n], seq=k + 1)
        out += w.poll()
    out += w.flush()
    assert [p.segment_id for p in out] == [f"s{k}" for k in range(5)]
    for k, p in enumerate(out):
        assert p.estimator == "reconstruction" and p.iri_m_per_km == p.iri_reconstruction_m_per_km
        assert p.iri_reconstruction_m_per_km == pytest.approx(truth[k], rel=0.06)   # measured: ≤ 3 %
        a, b = 100.0 + 100 * k, 200.0 + 100 * k
        s = (x >= a - 30.0) & (x <= b + 20.0)
        direct = ReconstructionEstimator().estimate(PassSignal(p.bri_m_s2, p.speed_kmh, 0.0, acc[s].astype(float), fs,
                                                               x[s], a, b))
        assert p.iri_reconstruction_m_per_km == pytest.approx(direct.iri_m_per_km, rel=0.01)
        assert 0 < p.iri_reconstruction_sigma < 0.2 * p.iri_reconstruction_m_per_km
        ratio = RatioEstimator(PAPER_TABLE8).estimate(PassSignal(p.bri_m_s2, p.speed_kmh, p.speed_sd_kmh))
        assert (p.iri_ratio_m_per_km, p.iri_ratio_sigma) == ratio


def test_a_gap_inside_the_pass_means_no_reconstruction_not_a_guess():
    t0 = 1_700_000_000.0
    t, x, acc, v, _ = _bus_over_profile(lambda _x: 9.0, length_m=400.0)
    acc = acc.copy()
    fs = 750.0
    acc[int(150.0 / v * fs):int(150.0 / v * fs) + 40] = np.nan      # 53 ms lost in the middle of s0
    w = Windowing(estimator="ratio")
    tg = np.arange(0.0, t[-1], 1.0)
    w.add_gps("b", t0 + tg, np.full(tg.size, v), 1.0)
    w.add_crossings([Crossing("b", "s0", t0 + 100.0 / v, t0 + 200.0 / v, 0.05, 0.05, v, 11, 1.0, True)])
    for k, i in enumerate(range(0, acc.size, 750)):
        w.add_accel("b", t0 + t[i], fs, acc[i:i + 750], seq=k + 1)
    (p,) = w.flush()
    assert math.isnan(p.iri_reconstruction_m_per_km) and math.isnan(p.iri_reconstruction_sigma)
    assert p.estimator == "ratio" and p.iri_m_per_km == p.iri_ratio_m_per_km > 0


def test_a_flagged_pass_gets_the_ratio_but_no_reconstruction():
    """The reconstruction runs for usable passes only (docs/estimators.md): the same record, one
    crossing clean and one marked incomplete, gives the clean one its reconstruction and the flagged
    one the same BRI and ratio IRI, with the reconstruction (the default estimator's IRI) empty."""
    t0 = 1_700_000_000.0
    t, x, acc, v, _ = _bus_over_profile(lambda _x: 9.0, length_m=400.0)
    fs = 750.0
    tg = np.arange(0.0, t[-1], 1.0)

    def build(complete: bool):
        w = Windowing()
        w.add_gps("b", t0 + tg, np.full(tg.size, v), 1.0)
        w.add_crossings([Crossing("b", "s0", t0 + 100.0 / v, t0 + 200.0 / v, 0.05, 0.05, v, 11, 1.0, complete)])
        for k, i in enumerate(range(0, acc.size, 750)):
            w.add_accel("b", t0 + t[i], fs, acc[i:i + 750], seq=k + 1)
        (p,) = w.flush()
        return p

    clean, flagged = build(True), build(False)
    assert clean.flags == () and math.isfinite(clean.iri_reconstruction_m_per_km)
    assert clean.iri_m_per_km == clean.iri_reconstruction_m_per_km
    assert flagged.flags == ("partial_coverage",)
    assert math.isnan(flagged.iri_reconstruction_m_per_km) and math.isnan(flagged.iri_reconstruction_sigma)
    assert math.isnan(flagged.iri_m_per_km) and flagged.lta_class == ""
    assert (flagged.bri_m_s2, flagged.iri_ratio_m_per_km, flagged.iri_ratio_sigma) == \
        (clean.bri_m_s2, clean.iri_ratio_m_per_km, clean.iri_ratio_sigma)


def test_the_reconstruction_does_not_depend_on_arrival_order():
    """Live, GPS trails the acceleration by a few seconds; a replay may deliver either first. The
    pass's record is a fixed window and it waits for the GPS that places it: the same values."""
    t0 = 1_700_000_000.0
    t, x, acc, v, _ = _bus_over_profile(lambda _x: 9.0, seed=5, length_m=560.0)
    tg = np.arange(0.0, t[-1], 1.0)
    vg = v * (1 + 0.03 * np.sin(2 * np.pi * tg / 7.0))   # reported speed wanders: the positions depend on every fix
    cs = [Crossing("b", f"s{k}", t0 + (100.0 + 100 * k) / v, t0 + (200.0 + 100 * k) / v, 0.05, 0.05, v, 11, 1.0, True)
          for k in range(3)]

    def run(gps_lag_s):
        w = Windowing()
        out, given, sent = [], 0, set()
        for k, i in enumerate(range(0, acc.size, 750)):
            w.add_accel("b", t0 + t[i], 750.0, acc[i:i + 750], seq=k + 1)
            now = t[i] + 1.0 - gps_lag_s
            sel = (tg <= now) & (tg >= given)
            new = tg[sel]
            if new.size:
                w.add_gps("b", t0 + new, vg[sel], 1.0)
                given = new[-1] + 0.5
            ready = [c for c in cs if c.segment_id not in sent and c.t_exit_s - t0 + 1.0 <= now]   # the matcher: a fix past the exit
            sent.update(c.segment_id for c in ready)
            out += w.add_crossings(ready) + w.poll()
        w.add_gps("b", t0 + tg[tg >= given], vg[tg >= given], 1.0)
        out += w.add_crossings([c for c in cs if c.segment_id not in sent]) + w.flush()
        return sorted((p.segment_id, p.bri_m_s2, p.iri_reconstruction_m_per_km, p.iri_reconstruction_sigma) for p in out)

    live, lagging = run(0.0), run(8.0)
    assert len(live) == 3 and all(math.isfinite(p[2]) for p in live)
    assert live == lagging


def test_bri_and_vdv_over_random_spans_equal_the_wk_rms_of_the_whole_record():
    """Issue 13: the chunks keep no per-sample prefix sums (only their start totals, the filter
    state and the float32 raw samples). Every span — inside one block, across block boundaries,
    across a missing block and a NaN run (filter resets) — must still give the W_k RMS and VDV of
    the same samples: reference = the science core's one-shot W_k over each contiguous record,
    then the RMS over the span (partial samples weighted by their overlap, the SETTLE_S after
    each reset excluded, as documented)."""
    from busride.pipeline.passes._science import SETTLE_S
    fs, dur, t0 = 750.0, 120, 1_700_000_000.0
    dt = 1.0 / fs
    n = int(fs)
    rng = np.random.default_rng(13)
    buses = ["a", "b", "c"]
    tt = np.arange(dur * n) * dt
    # coloured, non-stationary seat acceleration, not representable in float32 (the rounding is exercised)
    acc = {b: (0.3 + 0.2 * np.sin(2 * np.pi * tt / (17.0 + i))) * signal_lowpass(rng.normal(0, 1, tt.size), fs)
           for i, b in enumerate(buses)}
    missing_block = 40                       # block 40 never arrives: a reset at block 41
    nan_block, nan_i0, nan_i1 = 80, 100, 250  # NaN samples inside block 80: a reset after them
    for b in buses:
        acc[b][nan_block * n + nan_i0: nan_block * n + nan_i1] = np.nan
    w = Windowing()
    for k in range(dur):
        if k == missing_block:
            continue
        rows = np.stack([acc[b][k * n:(k + 1) * n] for b in buses])
        w.add_accel_many(buses, np.full(len(buses), t0 + k), fs, rows, seqs=[k + 1] * len(buses))
        for b in buses:
            w.add_gps(b, t0 + k + 0.5, 10.0, 1.0)
    # independent reference: each contiguous record weighted in one go
    present = np.ones(tt.size, bool)
    present[missing_block * n:(missing_block + 1) * n] = False
    excluded = ~present
    resets = [0, (missing_block + 1) * n, nan_block * n + nan_i1]
    excluded[nan_block * n + nan_i0: nan_block * n + nan_i1] = True
    for r in resets:
        excluded[r:r + int(round(SETTLE_S * fs))] = True
    bounds = [0, missing_block * n, (missing_block + 1) * n, nan_block * n + nan_i0, nan_block * n + nan_i1, tt.size]
    y = {}
    for b in buses:
        yb = np.zeros(tt.size)
        for a, e in zip(bounds[:-1], bounds[1:]):
            if present[a] and np.isfinite(acc[b][a]):
                yb[a:e] = wk_weight(acc[b][a:e], fs)
        y[b] = yb
    spans = []
    for i in range(60):
        length = rng.choice([0.3, 2.5, 7.0, 18.0])   # inside one block … across many, gaps included
        ta = rng.uniform(1.0, dur - length - 11.0)
        spans.append((ta, ta + length))
    spans += [(missing_block - 3.3, missing_block + 6.1), (nan_block - 0.7, nan_block + 4.2), (10.0, 11.0)]
    cs = [Crossing(b, f"{b}{i:02d}", t0 + ta, t0 + tb, 0.05, 0.05, 10.0, 10, 1.0, True)
          for b in buses for i, (ta, tb) in enumerate(spans)]
    passes = {p.segment_id: p for p in w.add_crossings(cs) + w.flush()}
    assert len(passes) == len(cs)
    worst, checked = 0.0, 0
    for b in buses:
        for i, (ta, tb) in enumerate(spans):
            ov = np.clip(np.minimum(tt + dt, tb) - np.maximum(tt, ta), 0.0, None) / dt   # overlap of each sample
            wt = np.where(excluded, 0.0, ov)
            p = passes[f"{b}{i:02d}"]
            if wt.sum() * dt < 0.1:
                assert not math.isfinite(p.bri_m_s2)   # nothing valid in the span: no BRI
                continue
            ref_bri = math.sqrt(np.sum(wt * y[b] ** 2) / np.sum(wt))
            ref_vdv = (np.sum(wt * y[b] ** 4) * dt) ** 0.25
            for got, ref in ((p.bri_m_s2, ref_bri), (p.vdv_m_s175, ref_vdv)):
                worst = max(worst, abs(got / ref - 1.0))
            checked += 1
    assert checked > 150
    assert worst <= 1e-3, worst   # the contract (issue 13)
    # … and far inside it (1.4e-6 here, as with the former float64 per-sample prefix sums: the
    # residual of the reset transients after SETTLE_S); sums at a coarse step would show here
    assert worst <= 1e-5, worst


def signal_lowpass(x, fs):
    from scipy import signal
    sos = signal.butter(4, 40.0, fs=fs, output="sos")
    return signal.sosfilt(sos, x)


def test_int16_codes_decode_within_half_a_step_of_the_samples():
    """The raw record is kept as int16 codes with a per-block offset and step: every sample decodes
    to within step / 2 (step = the block's range / 65534) — at any level (a sensor offset, gravity
    not removed) and spread — and a constant block decodes exactly."""
    from busride.pipeline.passes.windowing import QMAX, quantise
    rng = np.random.default_rng(3)
    x = np.stack([rng.normal(0.0, 0.5, 750), 9.80665 + rng.normal(0.0, 0.05, 750),
                  np.r_[rng.normal(0.0, 0.2, 749), 40.0], np.full(750, -1.25)])
    codes, offset, step = quantise(x)
    assert codes.dtype == np.int16 and np.abs(codes).max() == QMAX
    assert step == pytest.approx((x.max(axis=1) - x.min(axis=1)) / (2 * QMAX), rel=1e-12)
    err = np.abs(offset[:, None] + step[:, None] * codes - x)
    assert np.all(err <= 0.5 * step[:, None] * (1 + 1e-9) + 1e-15)
    assert step[3] == 0.0 and np.all(offset[3] + step[3] * codes[3] == x[3])
    # a uniform rounding error: RMS step/√12 (the quantisation noise the accuracy tests see)
    assert np.sqrt(np.mean(err[0] ** 2)) == pytest.approx(step[0] / math.sqrt(12), rel=0.1)


def test_a_moving_bus_keeps_only_the_records_its_next_crossings_can_need():
    """Crossings come in time order per bus: behind the newest exit seen (less ORDER_SLACK_S) only
    the LEAD_MAX_S lead-in of the next pass can still be needed. Handed over as a live matcher does
    (a few seconds after each exit), the passes equal those of a windowing that was told every
    crossing in advance (so kept everything), and far fewer blocks are kept than retain_s."""
    from busride.pipeline.passes.windowing import LEAD_MAX_S, ORDER_SLACK_S
    fs, dur = 100.0, 400
    run = make_run(duration_s=dur, fs=fs, seed=9, stop_at_s=(170.0, 200.0))
    cs = _crossings("b", run.t_accel[0], 38)
    # no GPS fixes for 45 s before one entry (a bus stopping, standing: its edge sends none): the record's
    # speed still comes from the fixes around its start, so those must survive the trimming
    quiet = (run.t_gps >= cs[20].t_enter_s - 50.0) & (run.t_gps < cs[20].t_enter_s - 5.0)

    def go(live: bool):
        w = Windowing(retain_s=300.0)
        out, sent, kept = [], 0, []
        if not live:
            out += w.add_crossings(cs)
        n = int(fs)
        for k in range(dur):
            w.add_accel("b", float(run.t_accel[k * n]), fs, run.accel[k * n:(k + 1) * n], seq=k + 1)
            now = float(run.t_accel[k * n]) + 1.0
            sel = (run.t_gps < now) & (run.t_gps >= now - 1.0) & ~quiet
            w.add_gps("b", run.t_gps[sel], run.speed[sel], 1.0)
            if live:
                ready = [c for c in cs[sent:] if c.t_exit_s + 7.0 <= now]   # the matcher's decision lag
                sent += len(ready)
                out += w.add_crossings(ready)
            out += w.poll()
            kept.append(w.retained_chunks("b"))
        out += w.flush()
        return sorted((p.segment_id, p.bri_m_s2, p.vdv_m_s175, p.iri_reconstruction_m_per_km) for p in out), kept, w

    live, kept, w = go(True)
    ahead, _, _ = go(False)
    assert len(live) == 38 and all(math.isfinite(p[3]) for p in live)
    assert live == ahead
    assert w.stats["crossings_out_of_order"] == 0
    # newest exit ≈ 7–8 s behind; + slack + lead-in + up to 8 blocks between trims
    assert max(kept[250:]) <= 8 + ORDER_SLACK_S + LEAD_MAX_S + 8 + 2, max(kept[250:])   # after the quiet GPS: crossings waited for it
    # a crossing that enters before an exit already seen is counted (its record may be gone)
    late = Crossing("b", "old", cs[3].t_enter_s, cs[3].t_exit_s, 0.1, 0.1, 10.0, 10, 1.0, True)
    w.add_crossings([late])
    assert w.stats["crossings_out_of_order"] == 1


def _at_reference(c, t: float) -> np.ndarray:
    """`_Chunk.at` with the settling masks on every sample (its general path, as first written)."""
    from scipy import signal

    from busride.pipeline.passes.windowing import sos_and_zi

    n, base = c.codes.size, c.state[:4]
    f = min(max((t - c.t0) / c.dt, 0.0), float(n))
    if n == 0 or f <= 0.0:
        return base.copy()
    k = min(int(f), n - 1)
    w = f - k
    m = k + 1 if w > 0.0 else k
    sos, _ = sos_and_zi(c.rate_hz)
    y = signal.sosfilt(sos, c.state[5] + c.state[6] * c.codes[:m], zi=c.state[7:].reshape(sos.shape[0], 2))[0]
    settling = (c.t0 + c.dt * np.arange(m)) < c.state[4]
    valid = ~settling
    y2 = y * y
    parts = np.stack((np.where(valid, y2 * c.dt, 0.0), np.where(valid, y2 * y2 * c.dt, 0.0), valid * c.dt, settling * c.dt))
    out = base + parts[:, :k].sum(axis=1)
    if w > 0.0:
        out += w * parts[:, k]
    return out


def test_a_chunks_running_totals_are_the_general_paths_bit_for_bit():
    from busride.pipeline.passes.windowing import _Chunk, sos_and_zi

    rng = np.random.default_rng(11)
    _, zi_unit = sos_and_zi(750.0)
    for trial in range(1500):
        n = int(rng.choice([750, 400, 37, 2, 1]))
        t0, dt = rng.uniform(0, 1e5), 1 / 750
        settle = t0 - rng.uniform(0, 10) if trial % 3 else t0 + rng.uniform(0, n * dt)   # none / some settling
        state = np.concatenate((rng.uniform(0, 10, 4), [settle, rng.normal(), 1e-4], (zi_unit * rng.normal()).ravel()))
        c = _Chunk(t0, dt, 750.0, state, rng.integers(-30000, 30000, n).astype(np.int16))
        for t in (t0 + rng.uniform(-0.1, n * dt + 0.1), t0 + int(rng.integers(0, n + 1)) * dt):
            np.testing.assert_array_equal(c.at(t), _at_reference(c, t))
