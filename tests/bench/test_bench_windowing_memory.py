"""bench/bench_windowing_memory.py: runs, and the windowing's memory per bus at plateau is its raw
record plus a small overhead (issue 13) — not per-sample prefix sums, which were 16× the (int16) raw record."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_memory_per_bus_at_plateau_is_the_raw_record_plus_little(tmp_path: Path) -> None:
    out = tmp_path / "mem.json"
    p = subprocess.run([sys.executable, str(ROOT / "bench" / "bench_windowing_memory.py"), "--buses", "20",
                        "--seconds", "90", "--retain-s", "30", "--json", str(out)],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["chunks_per_bus"] >= 30                        # past the retention window: a plateau
    raw_mb = r["chunks_per_bus"] * r["rate_hz"] * 2 / 1e6   # int16 raw samples of the kept chunks
    # measured 1.5× (chunk objects, states, time lists, GPS; 1.3× with 200 buses); float64
    # per-sample prefix sums made it ≈ 18×, float32 raw samples 2×
    assert raw_mb <= r["traced_mb_per_bus"] <= 1.8 * raw_mb, (r, raw_mb)
