"""Before/after CPU of the pipeline on one archive: two trees side by side, in pairs.

    .venv/bin/python bench/ab_replay.py --base REV --demo DIR [--pairs 3] [--json FILE]

Why: on this machine the live benchmark's figures move by up to 20 % between runs of the same
code, and the same replay took 42–67 s minutes apart (docs/performance.md, "Where a worker's CPU
goes"): a 5–10 % optimisation cannot be seen in one run after another. Here one deterministic job —
``busride -q replay DIR/archive --pipeline`` with the demo's network and calibration, no fleet
gains — runs for the tree at REV (a temporary ``git worktree``, removed afterwards) and for this
tree *at the same time*, one per core, ``--pairs`` times; each pair's ratio cancels the machine's
drift. Prints user + system CPU of each run, the ratio per pair and their median, and checks that
both stores hold the same passes (an optimisation must not change results: a difference is
reported, and the exit status is 1; ``--compare usable`` checks the usable passes only).

The worktree imports itself, not this tree: the venv's editable install maps ``busride.pipeline``
etc. to this checkout, so the worktree gets a ``sitecustomize.py`` that points that mapping at it
(``PYTHONPATH`` = the tree, as `bench_fleet.py` sets it).
"""

from __future__ import annotations

import argparse
import json
import os
import sqlite3
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

_REDIRECT = '''# written by bench/ab_replay.py: this worktree's busride, not the checkout the venv points at
import sys
for _name, _mod in list(sys.modules.items()):
    if _name.startswith("__editable___busride") and _name.endswith("_finder"):
        for _k, _v in list(_mod.MAPPING.items()):
            _mod.MAPPING[_k] = _v.replace({repo!r}, {tree!r})
'''


def _start(tree: Path, demo: Path, store: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "busride", "-q", "replay", str(demo / "archive"), "--pipeline",
           "--network", str(demo / "network.net"), "--store", str(store),
           "--calibration", str(demo / "calibration.json"), "--no-fleet-gains"]
    env = dict(os.environ, PYTHONPATH=str(tree))
    return subprocess.Popen(cmd, cwd=tree, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _imports_from(tree: Path) -> str:
    """Where ``busride.pipeline`` comes from when run as `_start` runs the replay."""
    out = subprocess.run([sys.executable, "-c", "import busride.pipeline as p; print(list(p.__path__)[0])"],
                         cwd=tree, env=dict(os.environ, PYTHONPATH=str(tree)), capture_output=True, text=True, check=True)
    return out.stdout.strip()


def _cpu(p: subprocess.Popen) -> float:
    """Wait for the replay; its user + system CPU seconds (raises if it failed)."""
    _, status, ru = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode != 0:
        err = p.stderr.read().decode(errors="replace") if p.stderr else ""
        raise SystemExit(f"replay failed ({p.returncode}): {err[-2000:]}")
    return ru.ru_utime + ru.ru_stime


def _passes(db: Path, usable_only: bool = False) -> list[tuple]:
    with sqlite3.connect(db) as c:
        cols = [r[1] for r in c.execute("PRAGMA table_info(passes)") if r[1] != "updated_at"]
        where = " WHERE flags = ''" if usable_only else ""
        return sorted(c.execute(f"SELECT {', '.join(cols)} FROM passes{where}").fetchall())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--base", required=True, help="the git revision to compare against (e.g. HEAD~3, a commit)")
    ap.add_argument("--demo", type=Path, required=True,
                    help="a `busride demo --out DIR` folder (its archive/, network.net, calibration.json)")
    ap.add_argument("--pairs", type=int, default=3, help="runs of each tree, side by side (default 3)")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    ap.add_argument("--compare", choices=("all", "usable"), default="all",
                    help="which passes must be identical: all (default) or the usable ones only (a change that "
                         "leaves the flagged passes' values out on purpose)")
    a = ap.parse_args(argv)
    for need in ("archive", "network.net", "calibration.json"):
        if not (a.demo / need).exists():
            raise SystemExit(f"{a.demo}: no {need} (run `busride demo --out {a.demo}` first)")
    with tempfile.TemporaryDirectory(prefix="busride-ab-") as tmp:
        tree = Path(tmp) / "base"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "-q", str(tree), a.base], check=True)
        try:
            (tree / "sitecustomize.py").write_text(_REDIRECT.format(repo=str(REPO), tree=str(tree)))
            where = {"base": _imports_from(tree), "head": _imports_from(REPO)}
            if where["base"] == where["head"] or not where["base"].startswith(str(tree)):
                raise SystemExit(f"both trees would import busride.pipeline from {where['head']} (needs the venv's "
                                 "editable install, `make install`): no comparison")
            rows = []
            for i in range(a.pairs):
                stores = {k: Path(tmp) / f"{k}{i}.sqlite" for k in ("base", "head")}
                procs = {"base": _start(tree, a.demo, stores["base"]), "head": _start(REPO, a.demo, stores["head"])}
                cpu = {k: _cpu(p) for k, p in procs.items()}
                usable = a.compare == "usable"
                same = _passes(stores["base"], usable) == _passes(stores["head"], usable)
                rows.append({"base_cpu_s": cpu["base"], "head_cpu_s": cpu["head"], "ratio": cpu["head"] / cpu["base"],
                             "same_passes": same})
                print(f"pair {i + 1}: {a.base} {cpu['base']:.1f} s, this tree {cpu['head']:.1f} s of CPU, "
                      f"ratio {cpu['head'] / cpu['base']:.3f}" + ("" if same else "  — THE PASSES DIFFER"))
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tree)], check=False)
    ratios = [r["ratio"] for r in rows]
    med = statistics.median(ratios)
    print(f"this tree ÷ {a.base}: median {med:.3f} ({(med - 1) * 100:+.1f} %), range {min(ratios):.3f}–{max(ratios):.3f} "
          f"over {len(rows)} pairs; {'usable ' if a.compare == 'usable' else ''}passes "
          f"{'identical' if all(r['same_passes'] for r in rows) else 'DIFFER'}")
    if a.json:
        a.json.write_text(json.dumps({"base": a.base, "compare": a.compare, "pairs": rows, "median_ratio": med}, indent=1))
    return 0 if all(r["same_passes"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
