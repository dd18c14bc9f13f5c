"""Sensor faults injected into simulated buses, to test the sensor-health flags (docs/simulator.md §Faults).

``--fault BUS:KIND@VALUE`` (repeatable; one fault of each kind per bus):

* ``clip@A``: the accelerometer saturates at ±A m/s² (its full scale): every published sample is
  clipped to [−A, A] (gravity included, when the samples carry it).
* ``resonance@F``: the sensor sits on a loose mount with a resonance at F Hz — a base-excited
  single-degree-of-freedom mount, H(s) = (2ζωs + ω²) / (s² + 2ζωs + ω²), ζ = RESONANCE_ZETA (a peak of
  ≈ 1/(2ζ) = 10× at F), between the seat and the sensor (the sensor's own noise is added after it).
  Bilinear with pre-warping at F; the filter state runs on across blocks.
* ``jitter@PCT``: each chunk header's start time is off by a random error of RMS PCT % of the chunk's
  duration (a sensor whose blocks are stamped from a jittery timer), bounded to ±45 % of a chunk;
  the samples themselves stay regular.
* ``dropout@PCT``: each chunk is lost with probability PCT % (never published).

Every random draw has its own stream (``rng_for(seed, "fault", kind, bus, …)``), so a fault changes
no other draw of the run: the other buses' records are byte-identical with and without it. The
truth BRI stays the true seat BRI (what the pipeline should recover, or flag as unreliable).

Parsing is plain Python (the command line checks options before heavy imports).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

KINDS = ("clip", "resonance", "jitter", "dropout")
RESONANCE_ZETA = 0.05
_UNITS = {"clip": ("m/s2", "m/s²"), "resonance": ("hz",), "jitter": ("%",), "dropout": ("%",)}
_FAULT = re.compile(r"^\s*(?P<bus>[^:@\s]+)\s*:\s*(?P<kind>[a-z_]+)\s*@\s*(?P<v>[+-]?[0-9.]+(?:[eE][+-]?\d+)?)\s*(?P<unit>[^\s]*)\s*$")
_SYNTAX = ("expected BUS:KIND@VALUE with KIND clip (full scale, m/s²), resonance (Hz), jitter (% of a chunk) "
           "or dropout (% of chunks), e.g. bus003:clip@4, bus003:resonance@35, bus003:jitter@1, bus003:dropout@5")


@dataclass(frozen=True)
class Fault:
    bus_id: str
    kind: str
    value: float

    def to_text(self) -> str:
        unit = {"clip": "", "resonance": "", "jitter": "%", "dropout": "%"}[self.kind]
        return f"{self.bus_id}:{self.kind}@{self.value:g}{unit}"


def parse_fault(text: str) -> Fault:
    """``bus003:clip@4`` → Fault(bus003, clip, 4.0); ValueError naming the option on anything else."""
    m = _FAULT.match(text)
    if m is None:
        raise ValueError(f"--fault {text!r}: {_SYNTAX}")
    kind = m["kind"]
    if kind not in KINDS:
        raise ValueError(f"--fault {text!r}: unknown fault {kind!r} (one of {', '.join(KINDS)})")
    unit = m["unit"].lower()
    if unit and unit not in _UNITS[kind]:
        raise ValueError(f"--fault {text!r}: {kind} takes {' or '.join(_UNITS[kind])}, not {m['unit']!r}")
    try:
        v = float(m["v"])
    except ValueError:
        raise ValueError(f"--fault {text!r}: the value {m['v']!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"--fault {text!r}: the value must be finite")
    if kind == "clip" and not v > 0:
        raise ValueError(f"--fault {text!r}: the full scale must be > 0 m/s², got {v:g}")
    if kind == "resonance" and not v > 0:
        raise ValueError(f"--fault {text!r}: the resonance must be > 0 Hz, got {v:g}")
    if kind in ("jitter", "dropout") and not 0 < v < 100:
        raise ValueError(f"--fault {text!r}: the {kind} must be in (0, 100) %, got {v:g}")
    return Fault(m["bus"], kind, v)


def check_faults(faults: tuple[Fault, ...], bus_ids: list[str], rate_hz: float) -> None:
    """Every fault names a bus of the run, one fault of each kind per bus, a resonance below Nyquist."""
    seen: set[tuple[str, str]] = set()
    for f in faults:
        if f.bus_id not in bus_ids:
            shown = ", ".join(bus_ids[:3]) + (f" … {bus_ids[-1]}" if len(bus_ids) > 3 else "")
            raise ValueError(f"--fault {f.to_text()}: no bus {f.bus_id!r} in this run (buses: {shown})")
        if (f.bus_id, f.kind) in seen:
            raise ValueError(f"--fault {f.to_text()}: a second {f.kind} fault for {f.bus_id} (one of each kind per bus)")
        seen.add((f.bus_id, f.kind))
        if f.kind == "resonance" and not f.value < 0.45 * rate_hz:
            raise ValueError(f"--fault {f.to_text()}: the resonance must be below 0.45 × the rate "
                             f"({0.45 * rate_hz:g} Hz at {rate_hz:g} Hz)")


def faults_text(faults: tuple[Fault, ...], bus_id: str) -> str:
    """truth/buses.csv ``faults`` column: ``clip@4;resonance@35`` (empty for a healthy sensor)."""
    return ";".join(f.to_text().split(":", 1)[1] for f in faults if f.bus_id == bus_id)


class FaultBank:
    """Applies the faults of one run, bus by bus, block by block (state across blocks)."""

    def __init__(self, faults: tuple[Fault, ...], bus_ids: list[str], rate_hz: float, seed: int) -> None:
        self.by_bus: dict[int, dict[str, float]] = {}
        for f in faults:
            self.by_bus.setdefault(bus_ids.index(f.bus_id), {})[f.kind] = f.value
        self.rate_hz, self.seed = float(rate_hz), int(seed)
        self._sos: dict[int, Any] = {}
        self._zi: dict[int, Any] = {}

    def __bool__(self) -> bool:
        return bool(self.by_bus)

    def mount(self, b: int, seat: Any) -> Any:
        """The seat's motion as the sensor on its mount feels it (resonance), float64 block."""
        f = self.by_bus.get(b, {}).get("resonance")
        if f is None:
            return seat
        import numpy as np
        from scipy import signal

        if b not in self._sos:
            w = 2 * self.rate_hz * math.tan(math.pi * f / self.rate_hz)     # pre-warped at F
            z, p, k = signal.bilinear_zpk(*signal.tf2zpk([2 * RESONANCE_ZETA * w, w * w], [1.0, 2 * RESONANCE_ZETA * w, w * w]),
                                          self.rate_hz)
            self._sos[b] = signal.zpk2sos(z, p, k)
            self._zi[b] = np.zeros((self._sos[b].shape[0], 2))
        y, self._zi[b] = signal.sosfilt(self._sos[b], seat, zi=self._zi[b])
        return y

    def saturate(self, b: int, sig: Any) -> Any:
        """The published samples clipped at the sensor's full scale (``clip``)."""
        a = self.by_bus.get(b, {}).get("clip")
        if a is None:
            return sig
        import numpy as np

        return np.clip(sig, -a, a).astype(sig.dtype, copy=False)

    def chunk(self, b: int, k: int, chunk_s: float) -> tuple[bool, int]:
        """(published?, header time error in ns) of chunk number ``k`` of bus ``b``."""
        fb = self.by_bus.get(b)
        if not fb:
            return True, 0
        from busride.edge.sim.rng import rng_for

        if "dropout" in fb and rng_for(self.seed, "fault", "dropout", b, k).random() < fb["dropout"] / 100.0:
            return False, 0
        if "jitter" in fb:
            e = float(rng_for(self.seed, "fault", "jitter", b, k).standard_normal()) * fb["jitter"] / 100.0
            return True, int(round(max(-0.45, min(0.45, e)) * chunk_s * 1e9))
        return True, 0
