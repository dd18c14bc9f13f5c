"""Pre-generated fleet traffic for bench_fleet.py: the expensive encoding is done once.

* Acceleration: M (64) distinct 1 s (or block_s) blocks of 750 Hz float32 samples. An ``AccelBlock``
  serialises its fields in field-number order and the per-message fields (timestamp, bus_id, seq,
  t0_ns: numbers 1–6) all come before ``samples`` (10) and the block statistics (11–14), so a
  payload is ``head(bus, seq, t0) + tail(block)``: the tail (3 kB) is encoded once per block, the head
  (≈ 40 B) per message. ``check_splice`` asserts the result is byte-identical to
  `busride.wire.encode_accel` — ingest sees exactly what a real edge sends.
* GPS: traces along real bus routes of the Singapore extract fixture (busride.pipeline.matching.synth:
  speed profile with stops, 7 m GPS noise), several noise seeds per route. Bus b drives trace
  ``b % K`` from its own phase, **there and back** (`trace_index`: at the trace's end the bus turns
  and drives it in reverse, then again forward), so a step longer than a trace (230–679 s) measures
  a moving fleet: before, a bus parked at its trace's last fix and, standing, kept the windowing's
  whole retention window of samples — the memory-plateau step measured parked buses. The fix payload
  is encoded per message (≈ 15 µs).
"""

from __future__ import annotations

import glob
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from busride import wire
from busride.wire.schema import SCHEMA_MINOR, AccelBlock

ROOT = Path(__file__).resolve().parents[1]
SINGAPORE = ROOT / "busride" / "data" / "singapore"  # the shipped extract (tests/fixtures/singapore links here)
FLEET = "bench"
RATE_HZ = 750.0


def network_paths() -> list[str]:
    return [str(SINGAPORE / "serangoon_gardens_roads_overpass_2019-06-23.json")] + sorted(glob.glob(str(SINGAPORE / "routes" / "*.geojson")))


def load_network():
    from busride.pipeline.network import load_network as _load

    return _load(network_paths())


def bus_id(b: int) -> str:
    return f"b{b:05d}"


def _head(bus: str, seq: int, t0_ns: int) -> bytes:
    m = AccelBlock(schema_minor=SCHEMA_MINOR, bus_id=bus, sensor_id="seat0", seq=int(seq), t0_ns=int(t0_ns),
                   rate_hz=RATE_HZ, axis="z", gravity_included=False)
    m.timestamp.seconds, m.timestamp.nanos = divmod(int(t0_ns), 1_000_000_000)
    return m.SerializeToString()


class AccelTemplates:
    """M pre-encoded sample blocks; ``payload(k, bus, seq, t0_ns)`` splices a full AccelBlock."""

    # 64, not 16: a bus cycles through the templates and the sensor-health spectrum takes every second
    # block, so each bus's spectrum is the mean of m / 2 fixed noise draws — with 8 draws its random
    # peaks reached ×3 over the fleet's median and raised mount_resonance on half the bench fleet.
    def __init__(self, m: int = 64, block_s: float = 1.0, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        n = int(round(block_s * RATE_HZ))
        # seat-like vertical vibration: a few body/wheel-hop tones + broadband noise, ~0.3–0.6 m/s² rms
        t = np.arange(n) / RATE_HZ
        self.blocks = []
        self.tails = []
        for k in range(m):
            x = (rng.uniform(0.2, 0.5) * rng.standard_normal(n) + 0.3 * np.sin(2 * np.pi * rng.uniform(1.2, 2.0) * t + k)
                 + 0.1 * np.sin(2 * np.pi * rng.uniform(8, 12) * t)).astype(np.float32)
            full = wire.encode_accel("x", 1, 1, RATE_HZ, x)
            head = _head("x", 1, 1)
            assert full.startswith(head), "AccelBlock field order changed: the splice no longer holds"
            self.blocks.append(x)
            self.tails.append(full[len(head):])
        self.n = n
        self.block_s = block_s

    def payload(self, k: int, bus: str, seq: int, t0_ns: int) -> bytes:
        return _head(bus, seq, t0_ns) + self.tails[k % len(self.tails)]

    def check_splice(self) -> None:
        for k, (bus, seq, t0) in enumerate([("b00001", 1, 1_700_000_000_000_000_000), ("b99999", 123_456, 1_800_000_000_123_456_789)]):
            assert self.payload(k, bus, seq, t0) == wire.encode_accel(bus, seq, t0, RATE_HZ, self.blocks[k]), "splice != encode_accel"


@dataclass
class Trace:
    lat: np.ndarray
    lon: np.ndarray
    speed: np.ndarray
    course: np.ndarray

    def __len__(self) -> int:
        return len(self.lat)


def make_traces(net, seeds: int = 3, v_mps: float = 9.0) -> list[Trace]:
    """Every route of the extract, each direction as given, ``seeds`` GPS-noise realisations each."""
    from busride.pipeline.matching import route_path
    from busride.pipeline.matching.synth import make_trace

    out = []
    for rid in sorted(net.routes):
        rp = route_path(net, rid)
        stops = tuple((s, 20.0) for s in np.arange(400.0, rp.length_m - 100.0, 600.0))  # a 20 s stop every 600 m
        for seed in range(seeds):
            tr = make_trace(net, rp, v_mps=v_mps, stops=stops, seed=seed)
            xy = net.to_xy(tr.lon, tr.lat)
            d = np.diff(xy, axis=0, append=xy[-1:] + (xy[-1:] - xy[-2:-1]))
            course = np.degrees(np.arctan2(d[:, 0], d[:, 1])) % 360.0
            out.append(Trace(np.asarray(tr.lat), np.asarray(tr.lon), np.asarray(tr.speed), course))
    return out


def trace_index(n: int, i: int) -> tuple[int, bool]:
    """Fix ``i`` of a bus driving an ``n``-fix trace there and back: (index into the trace, reversed?)."""
    if n < 2:
        return 0, False
    j = int(i) % (2 * (n - 1))
    return (j, False) if j < n else (2 * (n - 1) - j, True)


def gps_payload(tr: Trace, i: int, bus: str, seq: int, t_ns: int) -> bytes:
    k, back = trace_index(len(tr), i)
    course = float(tr.course[k])
    if math.isfinite(course) and back:
        course = (course + 180.0) % 360.0
    return wire.encode_gps(bus, seq, t_ns, float(tr.lat[k]), float(tr.lon[k]), speed_mps=float(tr.speed[k]),
                           course_deg=course if math.isfinite(course) else math.nan, hdop=0.9)
