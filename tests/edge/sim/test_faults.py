"""Injected sensor faults (edge/sim/faults.py): parsing, checks, and what each does to the records."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from busride.edge.sim.faults import RESONANCE_ZETA, Fault, FaultBank, check_faults, faults_text, parse_fault
from busride.edge.sim.fleet import FleetSim
from busride.wire.records import AccelChunk


@pytest.mark.parametrize("text, want", [
    ("bus003:clip@4", Fault("bus003", "clip", 4.0)),
    ("bus003:clip@4m/s2", Fault("bus003", "clip", 4.0)),
    (" sg-1 : resonance @ 35.5Hz ", Fault("sg-1", "resonance", 35.5)),
    ("b:jitter@1%", Fault("b", "jitter", 1.0)),
    ("b:dropout@2.5", Fault("b", "dropout", 2.5)),
])
def test_parse_fault(text: str, want: Fault):
    assert parse_fault(text) == want


@pytest.mark.parametrize("text, says", [
    ("bus003", "expected BUS:KIND@VALUE"), ("bus003:clip", "expected BUS:KIND@VALUE"), ("bus003@clip:4", "expected"),
    ("bus003:melt@4", "unknown fault 'melt'"), ("bus003:clip@0", "> 0 m/s²"), ("bus003:resonance@-3", "> 0 Hz"),
    ("bus003:jitter@100", "(0, 100) %"), ("bus003:dropout@0", "(0, 100) %"), ("bus003:clip@4Hz", "takes m/s2"),
    ("bus003:jitter@inf", "expected BUS:KIND@VALUE"), ("bus003:clip@1e999", "finite"),
])
def test_parse_fault_errors_name_the_option(text: str, says: str):
    with pytest.raises(ValueError, match="--fault") as e:
        parse_fault(text)
    assert says in str(e.value)


def test_check_faults():
    ids = ["bus000", "bus001"]
    check_faults((Fault("bus001", "clip", 4.0), Fault("bus001", "jitter", 1.0)), ids, 750.0)
    with pytest.raises(ValueError, match="no bus 'bus009'"):
        check_faults((Fault("bus009", "clip", 4.0),), ids, 750.0)
    with pytest.raises(ValueError, match="second clip fault"):
        check_faults((Fault("bus001", "clip", 4.0), Fault("bus001", "clip", 3.0)), ids, 750.0)
    with pytest.raises(ValueError, match="below 0.45"):
        check_faults((Fault("bus001", "resonance", 400.0),), ids, 750.0)
    assert faults_text((Fault("bus001", "clip", 4.0), Fault("bus001", "jitter", 1.0), Fault("bus000", "dropout", 5.0)),
                       "bus001") == "clip@4;jitter@1%"


def test_mount_filter_is_the_base_excited_oscillator():
    """Against the analytic transmissibility of the SDOF mount, H(s) = (2ζωs + ω²)/(s² + 2ζωs + ω²):
    at F the physical one (bilinear pre-warped there: peak ≈ 1/(2ζ) = 10×); elsewhere the same
    oscillator seen through the bilinear's frequency warp Ω = 2fs·tan(πf/fs) (exact)."""
    fs, f0 = 750.0, 40.0
    bank = FaultBank((Fault("b", "resonance", f0),), ["b"], fs, 0)
    t = np.arange(int(20 * fs)) / fs

    def analog(w0: float, w: float) -> float:
        _, h = signal.freqs([2 * RESONANCE_ZETA * w0, w0 * w0], [1, 2 * RESONANCE_ZETA * w0, w0 * w0], [w])
        return float(abs(h[0]))

    for f in (5.0, f0, 80.0):
        y = bank.mount(0, np.sin(2 * np.pi * f * t))
        got = np.sqrt(2 * np.mean(y[len(y) // 2:] ** 2))
        warp = lambda x: 2 * fs * np.tan(np.pi * x / fs)  # noqa: E731
        assert got == pytest.approx(analog(warp(f0), warp(f)), rel=2e-3), f
    peak = np.sqrt(2 * np.mean(bank.mount(0, np.sin(2 * np.pi * f0 * t))[len(t) // 2:] ** 2))
    assert peak == pytest.approx(analog(2 * np.pi * f0, 2 * np.pi * f0), rel=0.01) and peak > 9.9


def _chunks(faults: tuple = ()) -> dict[str, list[AccelChunk]]:
    sim = FleetSim(n_buses=3, duration_s=120, seed=5, faults=faults)
    out: dict[str, list[AccelChunk]] = {}
    for r in sim.records():
        if isinstance(r, AccelChunk):
            out.setdefault(r.bus_id, []).append(r)
    return out


def test_faults_change_only_their_bus_and_do_what_they_say():
    clean = _chunks()
    faulty = _chunks((Fault("bus001", "clip", 0.5), Fault("bus002", "dropout", 10.0), Fault("bus002", "jitter", 1.0)))
    # bus000: byte-identical records
    assert [(c.t0_ns, c.samples.tobytes()) for c in clean["bus000"]] == [(c.t0_ns, c.samples.tobytes()) for c in faulty["bus000"]]
    # clip: samples within ±0.5, equal to the clean ones where they were inside
    a, b = np.concatenate([c.samples for c in clean["bus001"]]), np.concatenate([c.samples for c in faulty["bus001"]])
    assert np.abs(b).max() == pytest.approx(0.5) and (np.abs(a) > 0.5).any()
    np.testing.assert_array_equal(b, np.clip(a, -0.5, 0.5))
    # dropout: ≈ 10 % of the 120 chunks missing; jitter: the kept ones' times off by ≈ 1 % of a chunk (10 ms) RMS
    kept = faulty["bus002"]
    assert 4 <= 120 - len(kept) <= 22
    t_clean = {round(c.samples[0].item(), 7): c.t0_ns for c in clean["bus002"]}
    err = np.array([(c.t0_ns - t_clean[round(c.samples[0].item(), 7)]) / 1e9 for c in kept])
    assert 0.007 < np.sqrt(np.mean(err ** 2)) < 0.013 and np.abs(err).max() <= 0.45


def test_truth_records_the_faults(tmp_path):
    sim = FleetSim(n_buses=2, duration_s=30, seed=5, faults=(Fault("bus001", "resonance", 12.0),))
    sim.write_truth(tmp_path)
    import csv
    rows = list(csv.DictReader(open(tmp_path / "buses.csv")))
    assert list(rows[0])[-1] == "faults" and [r["faults"] for r in rows] == ["", "resonance@12"]
