"""Run every benchmark script in bench/ one after another (`make bench`); each prints its figures.

Benchmarks are not tests: they print numbers (as ratios against raw baselines measured in the same
run) and never fail because the machine is slow. `python bench/run_all.py --list` names them.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> int:
    scripts = sorted(p for p in HERE.glob("bench_*.py"))
    if "--list" in sys.argv:
        print("\n".join(p.name for p in scripts))
        return 0
    env = dict(os.environ, PYTHONPATH=str(HERE.parent) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    failed = []
    for p in scripts:
        print(f"\n===== {p.name} =====", flush=True)
        rc = subprocess.call([sys.executable, str(p)], env=env, cwd=HERE.parent)
        if rc != 0:
            failed.append(p.name)
    if failed:
        print(f"\nbenchmarks that did not complete: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
