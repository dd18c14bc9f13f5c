"""How many buses one machine carries in real time: router + ingest + archive + pipeline + store.

    .venv/bin/python bench/bench_fleet.py --json FILE          # full: ramp, 2 workers, latency, plateau, raw
    .venv/bin/python bench/bench_fleet.py --quick --json FILE  # a couple of minutes
    .venv/bin/python bench/bench_fleet.py --wiring inproc --profile --fleets 2000   # cProfile of ingest + pipeline

Topology (separate processes, loopback TCP only; bench/fleet_run.py):

    load generator ──put──▶ busride router ──▶ `busride run w1.toml` (ingest: decode, validate, dedupe,
    (pre-encoded,            (process)          MCAP archive, acks → batched hand-off → pipeline: W_k
     paced in real time)                        windowing, FleetMatcher, passes → SQLite segment store)
                                           or ▶ `busride run w1.toml` + `w2.toml` on key-space shards,
                                                publishing passes ──▶ `busride run agg.toml` (aggregator)

Each step: fresh `busride run` processes + load generator; warm-up, then a measured window. A step
is *sustained* when nothing is lost (every message sent is archived and handed to the pipeline, no
back-pressure drops, nothing quarantined), the load generator kept its schedule, the pipeline lag
stayed bounded (it did not grow over the window) and the backlog drained within 5 s. Ramp with one
worker, then with two (``speedup_2_workers``); latency runs at 50 % and 90 % of the largest
sustained fleet; a memory-plateau step past the retention window; raw limits in the same run:
Zenoh (same bytes, a plain counting subscriber), mcap Writer (same bytes), scipy sosfilt with W_k
(same samples). Figures from the processes' status queryable (busride.app.stagetimes) and /proc.
``--json FILE`` keys: largest_sustained_buses, memory_per_bus_mb_plateau (+ memory_plateau_measured),
latency_p50_s / latency_p99_s (at 90 %), window_s, cpu_us_per_bus_second {ingest, archive, pipeline,
store}, raw_limits {zenoh, mcap, sosfilt} (bus-equivalents), speedup_2_workers, machine {cores,
load averages}; every step in steps / steps_2_workers / latency.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import numpy as np  # noqa: E402

CLK_TCK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")


# ------------------------------------------------------------------------------------------ utils
def proc_cpu_s(pid: int | str = "self") -> float:
    f = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / CLK_TCK


def proc_rss_mb(pid: int | str = "self") -> float:
    return int(open(f"/proc/{pid}/statm").read().split()[1]) * PAGE / 1e6


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pct(xs, q) -> float:
    return float(np.percentile(xs, q)) if len(xs) else float("nan")


# -------------------------------------------------------------------------------- load generator
def role_loadgen(args) -> None:
    """Publish pre-encoded traffic paced in real time. Prints 'ready', waits for a start time on
    stdin, then sends, then prints one JSON summary."""
    import zenoh

    import fleet_traffic as ft
    from busride import wire
    from busride.edge.session import client_config

    n, block_s = args.buses, args.block_s
    acc = ft.AccelTemplates(block_s=block_s)
    acc.check_splice()
    net = ft.load_network()
    traces = ft.make_traces(net)
    total_s = args.seconds
    rng = np.random.default_rng(1)
    trace_of = np.arange(n) % len(traces)
    # any phase of the there-and-back loop (fleet_traffic.trace_index): every bus keeps moving, whatever the step's length
    phase = np.array([rng.integers(0, max(1, 2 * (len(traces[k]) - 1))) for k in trace_of])
    buses = [ft.bus_id(b) for b in range(n)]
    kacc = [wire.key(ft.FLEET, b, "accel") for b in buses]
    kgps = [wire.key(ft.FLEET, b, "gps") for b in buses]
    slots = 10  # buses are spread over 10 send slots per block period (real buses are not synchronised)
    groups = [np.arange(g, n, slots) for g in range(slots)]
    s = zenoh.open(client_config([args.connect]))
    block = zenoh.CongestionControl.BLOCK
    print("ready", flush=True)
    t_start = float(sys.stdin.readline())  # wall-clock second to start at
    cpu0, sent, nbytes, max_late = proc_cpu_s(), 0, 0, 0.0
    gps_every = max(1, int(round(1.0 / block_s)))  # 1 Hz GPS
    k = 0
    while True:
        tick_wall = t_start + k * block_s / slots
        period, g = divmod(k, slots)
        if (period + 1) * block_s > total_s:
            break
        now = time.time()
        if tick_wall > now:
            time.sleep(tick_wall - now)
        else:
            max_late = max(max_late, now - tick_wall)
        t_end_ns = int(tick_wall * 1e9)  # the block [t_end - block_s, t_end) is complete now
        t0_ns = t_end_ns - int(block_s * 1e9)
        seq = period + 1
        do_gps = period % gps_every == 0
        gi = period // gps_every
        for b in groups[g]:
            bus = buses[b]
            p = acc.payload(b + period, bus, seq, t0_ns)
            s.put(kacc[b], p, attachment=wire.attachment("accel", seq, t0_ns), congestion_control=block)
            sent += 1
            nbytes += len(p)
            if do_gps:
                tr = traces[trace_of[b]]
                p = ft.gps_payload(tr, int(phase[b]) + gi, bus, gi + 1, t_end_ns)
                s.put(kgps[b], p, attachment=wire.attachment("gps", gi + 1, t_end_ns), congestion_control=block)
                sent += 1
                nbytes += len(p)
        k += 1
    wall = time.time() - t_start
    cpu = proc_cpu_s() - cpu0
    time.sleep(1.0)  # let the session's last batch leave before closing (close does not wait for it)
    s.close()
    print(json.dumps({"sent": sent, "bytes": nbytes, "cpu_s": cpu, "wall_s": wall, "max_late_s": max_late}), flush=True)


# --------------------------------------------------------------------------- raw zenoh counter
def role_counter(args) -> None:
    import zenoh

    from busride.edge.session import client_config

    s = zenoh.open(client_config([args.connect]))
    cnt = [0, 0, 0.0]

    def on(x):
        cnt[0] += 1
        cnt[1] += len(x.payload.to_bytes())
        cnt[2] = time.time()

    sub = s.declare_subscriber("busride/v1/**", on)  # noqa: F841
    print("ready", flush=True)
    for _ in sys.stdin:
        print(json.dumps(cnt), flush=True)


# --------------------------------------------------------------------------- system under test
class Handoff:
    """Ingest → pipeline hand-off. ``single``: PipelineStage.on_message per message (the plain
    wiring). ``batch``: messages are collected and handed on with PipelineStage.on_messages at most
    every ``period_s`` (W_k of all buses' blocks in one sosfilt, all GPS in one matcher push)."""

    def __init__(self, stage, mode: str, period_s: float = 0.1, max_n: int = 5000) -> None:
        self.stage, self.mode, self.period_s, self.max_n = stage, mode, period_s, max_n
        self.buf: list = []
        self.lock = threading.Lock()
        self.last = time.monotonic()
        self.busy_s = 0.0
        self.delivered = 0
        self.max_event_ns = 0
        self.batch_wall = 0.0  # wall time the message that completed the current batch's oldest entry arrived
        self.first_mono = time.monotonic()
        self._stop = threading.Event()
        if mode == "batch":
            threading.Thread(target=self._timer, daemon=True).start()

    def on_message(self, m) -> None:
        self.delivered += 1
        if m.t_ns > self.max_event_ns:
            self.max_event_ns = m.t_ns
        if self.mode == "single":
            self.batch_wall = time.time()
            t = time.perf_counter()
            self.stage.on_message(m)
            self.busy_s += time.perf_counter() - t
            return
        with self.lock:
            if not self.buf:
                self.first_mono = time.monotonic()
            self.buf.append(m)
            if len(self.buf) >= self.max_n or time.monotonic() - self.last >= self.period_s:
                self._flush_locked()

    def _flush_locked(self) -> None:
        self.last = time.monotonic()
        if not self.buf:
            return
        batch, self.buf = self.buf, []
        t = time.perf_counter()
        self.batch_wall = time.time() - (time.monotonic() - self.first_mono)  # when the batch's first message arrived
        self.stage.on_messages(batch)
        self.busy_s += time.perf_counter() - t

    def _timer(self) -> None:
        while not self._stop.wait(self.period_s):
            with self.lock:
                if time.monotonic() - self.last >= self.period_s:
                    self._flush_locked()

    def close(self) -> None:
        self._stop.set()
        with self.lock:
            self._flush_locked()


class LatencyStore:
    """The SegmentStore, plus: when the aggregates of a batch of passes are committed (queryable by
    the map from now on), record now − t_exit of each of those passes (event time = wall time)."""

    def __init__(self, store) -> None:
        self._s = store
        self.pending: list[float] = []
        self.lat: list[float] = []
        self.proc: list[float] = []  # commit − arrival at the hand-off of the batch that completed the pass
        self.hand = None
        self.busy_s = 0.0

    def on_passes(self, passes) -> None:
        self.pending.extend(p.t_exit_s for p in passes)

    def upsert_passes(self, recs):
        t = time.perf_counter()
        r = self._s.upsert_passes(recs)
        self.busy_s += time.perf_counter() - t
        return r

    def upsert_aggregates(self, recs):
        t = time.perf_counter()
        r = self._s.upsert_aggregates(recs)
        now = time.time()
        self.busy_s += time.perf_counter() - t
        self.lat.extend(now - te for te in self.pending)
        if self.hand is not None:
            self.proc.extend([now - self.hand.batch_wall] * len(self.pending))
        self.pending.clear()
        return r

    def __getattr__(self, name):
        return getattr(self._s, name)


class Timed:
    """Wraps one method of an object, adding its wall time (same thread: ≈ CPU) to ``busy_s``."""

    def __init__(self, obj, *names: str) -> None:
        self.busy_s = 0.0
        for name in names:
            f = getattr(obj, name)

            def w(*a, _f=f, **kw):
                t = time.perf_counter()
                try:
                    return _f(*a, **kw)
                finally:
                    self.busy_s += time.perf_counter() - t
            setattr(obj, name, w)


def role_sut(args) -> None:
    import zenoh

    import fleet_traffic as ft
    from busride.edge.session import client_config
    from busride.ingest.service import IngestService
    from busride.pipeline.passes.stage import PipelineStage
    from busride.storage.archive import ArchiveWriter
    from busride.storage.segments import SegmentStore

    d = Path(args.dir)
    rss0 = proc_rss_mb()
    net = ft.load_network()
    store = LatencyStore(SegmentStore(d / "segments.db"))
    mf = None
    if args.matcher_lag is not None:
        from busride.pipeline.matching import FleetMatcher

        mf = lambda n: FleetMatcher(n, lag_s=args.matcher_lag)  # noqa: E731
    stage = PipelineStage(net, None, store, matcher_factory=mf, on_passes=store.on_passes)
    if args.retain_s is not None:
        stage.windowing.retain_s = args.retain_s
    hand = Handoff(stage, args.handoff)
    store.hand = hand
    archive = ArchiveWriter(d / "archive", compression="zstd")
    arch_t = Timed(archive, "write", "flush_durable")
    s = zenoh.open(client_config([args.connect]))
    kw = {} if args.state_save_s is None else {"state_save_s": args.state_save_s}
    svc = IngestService(s, f"busride/v1/{ft.FLEET}/**", archive, on_message=hand.on_message, state_dir=str(d / "state"), **kw)
    ack_t = Timed(svc, "_send_ack")
    prof = None
    if args.profile:
        import cProfile

        prof = cProfile.Profile()
        run = svc._run

        def prun():
            prof.enable()
            try:
                run()
            finally:
                prof.disable()
        svc._run = prun
    svc.start()
    rss_ready = proc_rss_mb()
    print("ready", flush=True)
    stop = threading.Event()
    snaps: list = []          # --tracemalloc: (time, snapshot) every 60 s, the last three kept
    if args.tracemalloc:
        import tracemalloc

        tracemalloc.start(4)

        def snapper():
            while not stop.wait(60.0):
                snaps.append((time.time(), tracemalloc.take_snapshot()))
                del snaps[:-3]
        threading.Thread(target=snapper, daemon=True).start()

    def report():
        while not stop.is_set():
            c = svc.stats()["counters"]
            print(json.dumps({
                "t": time.time(), "cpu_s": proc_cpu_s(), "rss_mb": proc_rss_mb(), "received": c.get("received", 0),
                "archived": c.get("archived_accel", 0) + c.get("archived_gps", 0), "queue_full": c.get("queue_full", 0),
                "queued": c.get("queued", 0), "quarantined": sum(svc.stats()["quarantined"].values()),
                "delivered": hand.delivered, "max_event_ns": hand.max_event_ns, "passes": stage.stats["passes"],
                "pipe_s": hand.busy_s, "store_s": store.busy_s, "archive_s": arch_t.busy_s, "ack_s": ack_t.busy_s,
                "ignored_acks": c.get("ignored_acks", 0), "errors": c.get("on_message_errors", 0),
                "n_lat": len(store.lat),
            }), flush=True)
            stop.wait(0.5)

    threading.Thread(target=report, daemon=True).start()
    sys.stdin.readline()  # "stop"
    stop.set()
    svc.stop()
    hand.close()
    c = svc.stats()["counters"]
    out = {"final": True, "rss_base_mb": rss0, "rss_ready_mb": rss_ready, "rss_mb": proc_rss_mb(),
           "archived": c.get("archived_accel", 0) + c.get("archived_gps", 0), "delivered": hand.delivered,
           "queue_full": c.get("queue_full", 0), "quarantined": svc.stats()["quarantined"], "passes": stage.stats["passes"],
           "lat": store.lat, "proc": store.proc, "matcher": dict(stage.matcher.stats),
           "archive_mb": sum(f.stat().st_size for f in (d / "archive").glob("*.mcap")) / 1e6}
    if args.tracemalloc and snaps:
        import tracemalloc

        t1, last = time.time(), tracemalloc.take_snapshot()
        t0, first = snaps[0] if len(snaps) < 2 else snaps[-2]
        lines = [f"allocations grown over the last {t1 - t0:.0f} s (tracemalloc, 4 frames; top 15 by growth):"]
        for st in last.compare_to(first, "traceback")[:15]:
            lines.append(f"{st.size_diff / 1e3:+10.1f} kB ({st.count_diff:+d} blocks)  " +
                         " <- ".join(f"{fr.filename.rsplit('/', 2)[-1]}:{fr.lineno}" for fr in st.traceback))
        out["tracemalloc"] = "\n".join(lines)
    if prof is not None:
        import io
        import pstats

        buf = io.StringIO()
        pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(18)
        pstats.Stats(prof, stream=buf).sort_stats("cumulative").print_stats(30)   # where each stage's time goes
        if args.profile_out:
            prof.dump_stats(args.profile_out)
        out["profile"] = buf.getvalue()
    print(json.dumps(out), flush=True)
    s.close()


# ---------------------------------------------------------------------------------- orchestrator
def _spawn(role: str, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen([sys.executable, __file__, "--role", role, *extra], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         text=True, env=env)
    line = p.stdout.readline()
    if line.strip() != "ready":
        p.kill()
        raise RuntimeError(f"{role} did not start: {line!r}")
    return p


def _reader(p: subprocess.Popen) -> queue.Queue:
    q: queue.Queue = queue.Queue()

    def run():
        for line in p.stdout:
            q.put(json.loads(line))
        q.put(None)
    threading.Thread(target=run, daemon=True).start()
    return q


SUT_OPTS: list[str] = []  # options the orchestrator passes through to the system under test
PROFILE_OUT: str | None = None  # --profile-out, for the profiled step


def run_step(ep: str, router_pid: int, n: int, seconds: float, warm: float, block_s: float, handoff: str,
             profile: bool = False, trace: bool = False) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench-fleet-") as td:
        sut = _spawn("sut", "--connect", ep, "--dir", td, "--handoff", handoff, *(["--profile"] if profile else []),
                     *(["--profile-out", os.path.abspath(PROFILE_OUT)] if profile and PROFILE_OUT else []),
                     *(["--tracemalloc"] if trace else []), *SUT_OPTS)
        sq = _reader(sut)
        gen = _spawn("loadgen", "--connect", ep, "--buses", str(n), "--seconds", str(warm + seconds), "--block-s", str(block_s))
        time.sleep(1.0)  # let the subscriber / publisher interest settle
        t_start = float(int(time.time()) + 1)
        gen.stdin.write(f"{t_start}\n")
        gen.stdin.flush()
        r_cpu0 = proc_cpu_s(router_pid)
        reports = []
        gsum = None
        gq = _reader(gen)
        while gsum is None:
            try:
                gsum = gq.get(timeout=0.05)
            except queue.Empty:
                pass
            while not sq.empty():
                reports.append(sq.get())
            if time.time() > t_start + warm + seconds + 120:
                raise RuntimeError("load generator did not finish")
        t_gen_end = time.time()
        r_cpu = proc_cpu_s(router_pid) - r_cpu0
        drained_at = None
        while time.time() < t_gen_end + 15:  # drain: wait until everything sent is archived
            try:
                r = sq.get(timeout=1.0)
            except queue.Empty:
                continue
            reports.append(r)
            if r["archived"] + r["queue_full"] + r["quarantined"] >= gsum["sent"] and r["delivered"] >= r["archived"]:
                drained_at = r["t"]
                break
        sut.stdin.write("stop\n")
        sut.stdin.flush()
        final = None
        while final is None:
            r = sq.get(timeout=60)
            if r is None:
                raise RuntimeError("SUT died")
            if r.get("final"):
                final = r
        sut.wait(30)
        gen.wait(30)
    # measured window: [t_start + warm, end of sending]
    win = [r for r in reports if t_start + warm <= r["t"] <= t_gen_end]
    a, b = win[0], win[-1]
    wall = b["t"] - a["t"]
    lag = [r["t"] - r["max_event_ns"] / 1e9 for r in win if r["max_event_ns"]]  # newest event handed to the pipeline, behind real time
    half = len(lag) // 2
    lat = np.array(final["lat"])
    sent = gsum["sent"]
    lost = sent - final["archived"]
    res = {
        "buses": n, "sent": sent, "archived": final["archived"], "delivered": final["delivered"], "lost": lost,
        "queue_full": final["queue_full"], "quarantined": sum(final["quarantined"].values()),
        "gen_cpu_core": gsum["cpu_s"] / gsum["wall_s"], "gen_max_late_s": gsum["max_late_s"],
        "router_cpu_core": r_cpu / (t_gen_end - t_start),
        "sut_cpu_core": (b["cpu_s"] - a["cpu_s"]) / wall,
        "rss_mb": b["rss_mb"], "rss_ready_mb": final["rss_ready_mb"],
        "rss_growth_kb_per_bus_s": (b["rss_mb"] - a["rss_mb"]) / wall / n * 1e3,
        "traffic_s": b["t"] - t_start,
        "rss_per_bus_mb_by_process": {"sut": (b["rss_mb"] - final["rss_ready_mb"]) / n},
        "rss_growth_last_kb_per_bus_s": _late_growth([dict(r, rss_by={"sut": r["rss_mb"]}) for r in win], n),
        "lag_p50_s": pct(lag, 50), "lag_max_s": max(lag) if lag else float("nan"),
        "lag_growth_s": (np.mean(lag[half:]) - np.mean(lag[:half])) if half else 0.0,
        "drain_s": (drained_at - t_gen_end) if drained_at else float("inf"),
        "msgs_per_s": (b["archived"] - a["archived"]) / wall, "mb_per_s": gsum["bytes"] / gsum["wall_s"] / 1e6,
        "share": {k: (b[k] - a[k]) / wall for k in ("pipe_s", "store_s", "archive_s", "ack_s")},
        "passes": final["passes"], "lat_n": int(len(lat)),
        "lat_p50_s": pct(lat, 50), "lat_p90_s": pct(lat, 90), "lat_p99_s": pct(lat, 99),
        "lat_le5_frac": float(np.mean(lat <= 5.0)) if len(lat) else float("nan"),
        "proc_p50_s": pct(final["proc"], 50), "proc_p99_s": pct(final["proc"], 99), "archive_mb": final["archive_mb"],
        "matcher": final["matcher"], "profile": final.get("profile"), "tracemalloc": final.get("tracemalloc"),
    }
    res["sustained"] = bool(lost == 0 and res["queue_full"] == 0 and res["quarantined"] == 0 and final["delivered"] >= final["archived"]
                            and res["gen_max_late_s"] < 0.5 and res["lag_growth_s"] < 0.5 and res["drain_s"] <= 5.0)
    return res


def _sum_counters(st: dict, names: list[str]) -> dict:
    """Fleet-wide counters of the workers' status replies."""
    out = {"received": 0, "archived": 0, "queue_full": 0, "quarantined": 0, "messages": 0, "passes": 0,
           "archive_s": 0.0, "pipeline_s": 0.0, "store_s": 0.0, "lag_s": 0.0, "published": 0}
    for name in names:
        s = st.get(name)
        if s is None or "ingest" not in s:
            continue
        c = s["ingest"]["counters"]
        out["received"] += c.get("received", 0)
        out["archived"] += c.get("archived_accel", 0) + c.get("archived_gps", 0)
        out["queue_full"] += c.get("queue_full", 0)
        out["quarantined"] += sum(s["ingest"]["quarantined"].values())
        p = s.get("pipeline", {})
        out["messages"] += p.get("messages", 0) + p.get("ignored", 0)
        out["passes"] += p.get("passes", 0)
        out["lag_s"] = max(out["lag_s"], p.get("lag_s") or 0.0)
        out["published"] += s.get("publisher", {}).get("passes", 0)
        b = s["timing"]["busy_s"]
        out["archive_s"] += b["archive"]
        out["pipeline_s"] += b["pipeline"]
        out["store_s"] += b["store"]
    return out


def _map_timing(st: dict, workers: int) -> dict | None:
    """The timing of the process whose store the map is made from (the worker's, or the aggregator's)."""
    s = st.get("agg" if workers > 1 else "w1")
    if s is None:
        return None
    return s["aggregator"]["timing"] if workers > 1 else s.get("timing")


def run_step_run(ep: str, router_pid: int, n: int, seconds: float, warm: float, block_s: float, net: Path,
                 workers: int = 1) -> dict:
    """One step against ``busride run`` processes (bench/fleet_run.py): the production wiring."""
    import fleet_run as fr
    import fleet_traffic as ft
    from busride.app.stagetimes import latency_percentile

    with tempfile.TemporaryDirectory(prefix="bench-fleet-run-") as td:
        cfgs = fr.write_configs(Path(td), ep, net, ft.FLEET, workers)
        procs = fr.RunProcs(cfgs, ep)
        try:
            procs.wait_ready()
            names = [p.stem for p in cfgs if p.stem != "agg"]
            rss_ready = sum(proc_rss_mb(p.pid) for p in procs.procs)
            # per process (worker(s), aggregator, and the shared router) — the router's own baseline is
            # taken here, at this step's start, as it outlives the steps
            rss_ready_by = {**{p.stem: proc_rss_mb(q.pid) for p, q in zip(cfgs, procs.procs)}, "router": proc_rss_mb(router_pid)}
            gen = _spawn("loadgen", "--connect", ep, "--buses", str(n), "--seconds", str(warm + seconds), "--block-s", str(block_s))
            time.sleep(1.0)  # let the subscriber / publisher interest settle
            t_start = float(int(time.time()) + 1)
            gen.stdin.write(f"{t_start}\n")
            gen.stdin.flush()
            r_cpu0 = proc_cpu_s(router_pid)
            gq = _reader(gen)
            snaps: list[dict] = []

            def snap() -> dict:
                st = procs.status(2.0)
                r = {"t": time.time(), "cpu_s": [proc_cpu_s(p.pid) for p in procs.procs],
                     "rss_mb": sum(proc_rss_mb(p.pid) for p in procs.procs), "st": st,
                     "rss_by": {**{p.stem: proc_rss_mb(q.pid) for p, q in zip(cfgs, procs.procs)}, "router": proc_rss_mb(router_pid)}}
                r.update(_sum_counters(st, names))
                snaps.append(r)
                return r

            gsum = None
            while gsum is None:
                snap()
                try:
                    gsum = gq.get(timeout=0.5)
                except queue.Empty:
                    pass
                if time.time() > t_start + warm + seconds + 120:
                    raise RuntimeError("load generator did not finish")
            t_gen_end = time.time()
            r_cpu = proc_cpu_s(router_pid) - r_cpu0
            drained_at = None
            while time.time() < t_gen_end + 15:  # drain: everything sent archived and handed to the pipeline
                r = snap()
                if r["archived"] + r["queue_full"] + r["quarantined"] >= gsum["sent"] and r["messages"] >= r["archived"]:
                    drained_at = r["t"]
                    break
                time.sleep(0.3)
            final = snap()
            gen.wait(30)
        finally:
            procs.stop()
    win = [r for r in snaps if t_start + warm <= r["t"] <= t_gen_end]
    if len(win) < 2:
        raise RuntimeError("too few status snapshots in the window")
    a, b = win[0], win[-1]
    wall = b["t"] - a["t"]
    lag = [r["lag_s"] for r in win]
    half = len(lag) // 2
    sent = gsum["sent"]
    lost = sent - final["archived"]
    cpu = [(y - x) / wall for x, y in zip(a["cpu_s"], b["cpu_s"])]
    bus_s = n * wall
    d = {k: b[k] - a[k] for k in ("archive_s", "pipeline_s", "store_s")}
    worker_cpu = sum(c for c, p in zip(cpu, cfgs) if p.stem != "agg") * wall
    agg_cpu = sum(c for c, p in zip(cpu, cfgs) if p.stem == "agg") * wall
    # the store stage: the worker's own store writes (1 worker) or the whole aggregator process (2)
    store_s = d["store_s"] if workers == 1 else agg_cpu
    per_stage = {
        "ingest": (worker_cpu - d["archive_s"] - d["pipeline_s"]) / bus_s * 1e6,
        "archive": d["archive_s"] / bus_s * 1e6,
        "pipeline": (d["pipeline_s"] - d["store_s"]) / bus_s * 1e6,
        "store": store_s / bus_s * 1e6,
    }
    ta, tb = _map_timing(a["st"], workers), _map_timing(final["st"], workers)
    hist = [y - x for x, y in zip(ta["map_latency_hist"], tb["map_latency_hist"])] if ta and tb else []
    res = {
        "buses": n, "workers": workers, "sent": sent, "archived": final["archived"], "delivered": final["messages"], "lost": lost,
        "queue_full": final["queue_full"], "quarantined": final["quarantined"],
        "gen_cpu_core": gsum["cpu_s"] / gsum["wall_s"], "gen_max_late_s": gsum["max_late_s"],
        "router_cpu_core": r_cpu / (t_gen_end - t_start), "sut_cpu_core": sum(cpu), "proc_cpu_core": dict(zip([p.stem for p in cfgs], cpu)),
        "rss_mb": b["rss_mb"], "rss_ready_mb": rss_ready,
        "rss_growth_kb_per_bus_s": (b["rss_mb"] - a["rss_mb"]) / wall / n * 1e3,
        "rss_by_process_mb": b["rss_by"], "rss_ready_by_process_mb": rss_ready_by,
        "rss_per_bus_mb_by_process": {k: (b["rss_by"][k] - rss_ready_by[k]) / n for k in rss_ready_by},
        "rss_growth_last_kb_per_bus_s": _late_growth(win, n),
        "traffic_s": b["t"] - t_start,
        "lag_p50_s": pct(lag, 50), "lag_max_s": max(lag) if lag else float("nan"),
        "lag_growth_s": (float(np.mean(lag[half:]) - np.mean(lag[:half]))) if half else 0.0,
        "drain_s": (drained_at - t_gen_end) if drained_at else float("inf"),
        "msgs_per_s": (b["archived"] - a["archived"]) / wall, "mb_per_s": gsum["bytes"] / gsum["wall_s"] / 1e6,
        "cpu_us_per_bus_second": per_stage,
        "passes": final["passes"], "lat_n": int(sum(hist)),
        "lat_p50_s": latency_percentile(hist, 50) if hist else float("nan"),
        "lat_p90_s": latency_percentile(hist, 90) if hist else float("nan"),
        "lat_p99_s": latency_percentile(hist, 99) if hist else float("nan"),
        "lat_le5_frac": (sum(hist[:50]) / sum(hist)) if hist and sum(hist) else float("nan"),
    }
    res["sustained"] = bool(lost == 0 and res["queue_full"] == 0 and res["quarantined"] == 0
                            and res["gen_max_late_s"] < 0.5 and res["lag_growth_s"] < 0.5 and res["drain_s"] <= 5.0)
    return res


def _late_growth(win: list[dict], n: int, last_s: float = 60.0) -> dict[str, float]:
    """RSS growth per process over the window's last ``last_s`` (kB per bus per second): ≈ 0 at a
    plateau. A step shorter than 2 × last_s has no separate late part (NaN)."""
    b = win[-1]
    early = [r for r in win if r["t"] <= b["t"] - last_s]
    if not early or b["t"] - win[0]["t"] < 2 * last_s:
        return {k: float("nan") for k in b["rss_by"]}
    a = early[-1]
    return {k: (b["rss_by"][k] - a["rss_by"][k]) / (b["t"] - a["t"]) / n * 1e3 for k in b["rss_by"]}


def raw_limits(ep: str, block_s: float, n_buses: int = 1000, seconds: float = 6.0) -> dict:
    """Raw ceilings on the same bytes/samples, in bus-equivalents (messages per bus-second = 1/block_s + 1)."""
    import fleet_traffic as ft
    from mcap.writer import CompressionType, Writer
    from scipy.signal import sosfilt

    from busride import wire
    from busride.pipeline.science.wk import wk_sos

    per_bus = 1.0 / block_s + 1.0
    out = {}
    # 1. Zenoh: the load generator unpaced (--seconds of traffic as fast as it can), a plain counting subscriber
    cnt = _spawn("counter", "--connect", ep)
    gen = _spawn("loadgen", "--connect", ep, "--buses", str(n_buses), "--seconds", str(seconds), "--block-s", str(block_s))
    time.sleep(1.0)
    t0 = time.time()
    gen.stdin.write(f"{t0 - 3600}\n")  # a start time in the past: no pacing, as fast as possible
    gen.stdin.flush()
    gsum = json.loads(gen.stdout.readline())
    time.sleep(1.0)
    cnt.stdin.write("\n")
    cnt.stdin.flush()
    got, nbytes, t_last = json.loads(cnt.stdout.readline())
    cnt.kill()
    gen.wait(10)
    dt = t_last - t0
    out["zenoh"] = {"msgs_per_s": got / dt, "mb_per_s": nbytes / dt / 1e6, "received": got, "sent": gsum["sent"],
                    "gen_cpu_per_msg_us": gsum["cpu_s"] / gsum["sent"] * 1e6, "buses": got / dt / per_bus}
    # 2. raw MCAP write of the same bytes
    acc = ft.AccelTemplates(block_s=block_s)
    net = ft.load_network()
    tr = ft.make_traces(net, seeds=1)
    msgs = []
    t_ns = 1_700_000_000_000_000_000
    for sec in range(4):
        for b in range(n_buses):
            bus = ft.bus_id(b)
            msgs.append((wire.key(ft.FLEET, bus, "accel"), "accel", sec + 1, acc.payload(b + sec, bus, sec + 1, t_ns + sec * 10**9)))
            msgs.append((wire.key(ft.FLEET, bus, "gps"), "gps", sec + 1, ft.gps_payload(tr[b % len(tr)], sec, bus, sec + 1, t_ns + sec * 10**9)))
    with tempfile.TemporaryDirectory() as td:
        t = time.perf_counter()
        with open(Path(td) / "raw.mcap", "wb") as f:
            w = Writer(f, chunk_size=128 * 1024, compression=CompressionType.ZSTD)
            w.start()
            sch = {st: w.register_schema(*wire.schema_for(st)) for st in ("accel", "gps")}
            ch = {}
            for key, st, seq, p in msgs:
                c = ch.get(key)
                if c is None:
                    c = ch[key] = w.register_channel("/" + key, "protobuf", sch[st])
                w.add_message(c, t_ns, p, t_ns, seq)
            w.finish()
        dt = time.perf_counter() - t
    # the accel/gps mix here is 1:1 (1 s blocks); reweight to per_bus messages of the run's mix
    out["mcap"] = {"msgs_per_s": len(msgs) / dt, "mb_per_s": sum(len(m[3]) for m in msgs) / dt / 1e6,
                   "buses": len(msgs) / dt / 2.0 if block_s == 1.0 else len(msgs) / dt / per_bus}
    # 3. raw sosfilt with the W_k sections over the same samples: all buses' blocks in one call
    sos = wk_sos(ft.RATE_HZ)
    x = np.stack([acc.blocks[b % len(acc.blocks)] for b in range(n_buses)]).astype(np.float64)
    zi = np.zeros((sos.shape[0], n_buses, 2))
    t = time.perf_counter()
    reps = 5
    for _ in range(reps):
        _, zi = sosfilt(sos, x, axis=-1, zi=zi)
    dt = time.perf_counter() - t
    samples_per_s = reps * x.size / dt
    out["sosfilt"] = {"msamples_per_s": samples_per_s / 1e6, "buses": samples_per_s / ft.RATE_HZ}
    return out


def _fmt_step(r: dict) -> str:
    return (f"{r['buses']:>6} {'yes' if r['sustained'] else 'NO':>4} {r['msgs_per_s']:8.0f} {r['lost']:6d} {r['queue_full']:6d} "
            f"{r['lag_p50_s']:6.2f} {r['lag_growth_s']:+6.2f} {r['drain_s']:6.1f} {r['sut_cpu_core']:5.2f} {r['router_cpu_core']:5.2f} "
            f"{r['gen_cpu_core']:5.2f} {r['gen_max_late_s']:5.2f} {r['rss_mb']:7.0f} "
            f"{r['sut_cpu_core'] / r['buses'] * 1e5:7.2f} {(r['rss_mb'] - r['rss_ready_mb']) / r['buses'] * 1e3:7.1f} "
            f"{r['lat_p50_s']:5.2f} {r['lat_p99_s']:5.2f} {r['passes']:6d}")


HEADER = (f"{'buses':>6} {'ok':>4} {'msg/s':>8} {'lost':>6} {'qfull':>6} {'lag50':>6} {'lag+':>6} {'drain':>6} {'sut':>5} "
          f"{'rtr':>5} {'gen':>5} {'late':>5} {'rss_MB':>7} {'cpu/bus':>7} {'kB/bus':>7} {'l50':>5} {'l99':>5} {'passes':>6}\n"
          f"{'':>6} {'':>4} {'':>8} {'':>6} {'':>6} {'s':>6} {'s':>6} {'s':>6} {'core':>5} {'core':>5} {'core':>5} {'s':>5} "
          f"{'':>7} {'1e-5core':>7} {'':>7} {'s':>5} {'s':>5} {'':>6}")


def _plateau(steps: list[dict], retain_s: float) -> tuple[float, bool]:
    """Memory per bus at plateau (MB): measured when a step ran past the retention window, else the
    largest sustained step's per-bus RSS extrapolated with its growth rate to ``retain_s`` + its window."""
    # past the retention window + one trim period (32 blocks), when the windowing stops growing
    long = [s for s in steps if s.get("traffic_s", 0.0) >= retain_s + 32.0 + 30.0]
    if long:
        s = long[-1]
        return (s["rss_mb"] - s["rss_ready_mb"]) / s["buses"], True
    ok = [s for s in steps if s["sustained"]] or steps
    s = max(ok, key=lambda x: x["buses"])
    per_bus = (s["rss_mb"] - s["rss_ready_mb"]) / s["buses"]
    extra_s = max(0.0, retain_s + 32.0 - s["traffic_s"])  # (+ up to 32 blocks before a trim)
    return per_bus + s["rss_growth_kb_per_bus_s"] * extra_s / 1e3, False


def _plateau_step(args, best: dict | None, retain_s: float, step, results: dict) -> None:
    """The memory-plateau step (traffic past the retention window), then memory_per_bus_mb_plateau:
    RSS growth of the system's processes since ready, per bus; per process too (+ the router)."""
    ps = args.plateau_seconds or retain_s + 120.0
    n_p = args.plateau_buses or (max(10, int(best["buses"] * 0.25)) if best else 300)
    w = args.plateau_workers
    print(f"\nmemory plateau: {n_p} buses × {w} worker(s) for {ps:g} s (retention window {retain_s:g} s)", flush=True)
    r = step(n_p, w, ps)
    r["plateau_step"] = True
    results["steps" if w == 1 else "steps_2_workers"].append(r)
    print(_fmt_step(r), flush=True)
    if r.get("tracemalloc"):
        print(r["tracemalloc"], flush=True)
    mb, measured = _plateau([r], retain_s)
    results["memory_per_bus_mb_plateau"] = mb
    results["memory_plateau_measured"] = measured
    results["memory_per_bus_mb_by_process"] = r["rss_per_bus_mb_by_process"]
    results["memory_growth_last_60s_kb_per_bus_s"] = r["rss_growth_last_kb_per_bus_s"]
    # a plateau only if the step kept up (a lagging pipeline holds its backlog: memory grows with the
    # lag) and the RSS stopped growing (< 0.5 kB per bus-second over the last 60 s: < 30 kB per bus)
    growth = max(r["rss_growth_last_kb_per_bus_s"].values())
    flat = growth < 0.5
    results["memory_plateau_valid"] = bool(measured and r["sustained"] and flat)
    if not results["memory_plateau_valid"]:
        print(f"WARNING: not a plateau: {'' if r['sustained'] else 'the step was not sustained (lag or loss); '}"
              f"{'' if flat else f'RSS still grew {growth:.2f} kB per bus-second at the end; '}"
              f"{'' if measured else 'shorter than the retention window; '}try fewer buses or a longer --plateau-seconds",
              flush=True)
    print(f"memory per bus at plateau: {mb:.3f} MB ({'measured' if measured else 'extrapolated from the growth rate'}; "
          f"{r['traffic_s']:.0f} s of traffic); per process (RSS growth since ready / buses, MB): "
          + ", ".join(f"{k} {v:.3f}" for k, v in r["rss_per_bus_mb_by_process"].items())
          + "; growth over the last 60 s (kB/bus/s): "
          + ", ".join(f"{k} {v:+.2f}" for k, v in r["rss_growth_last_kb_per_bus_s"].items()), flush=True)
    if args.plateau_marginal:
        # The same step at half the fleet: the difference is what one more bus costs, without the
        # processes' own growth (the aggregator's and the router's do not grow with the fleet; a
        # fixed growth divided by a small fleet overstates a bus).
        n_h = max(5, n_p // 2)
        print(f"memory plateau, marginal: the same step with {n_h} buses", flush=True)
        h = step(n_h, w, ps)
        h["plateau_step"] = True
        results["steps" if w == 1 else "steps_2_workers"].append(h)
        print(_fmt_step(h), flush=True)
        grow = lambda x: x["rss_mb"] - x["rss_ready_mb"]   # noqa: E731 — the system's processes, since ready
        marginal = (grow(r) - grow(h)) / (n_p - n_h)
        results["memory_per_bus_mb_marginal"] = marginal
        results["memory_marginal_valid"] = bool(results["memory_plateau_valid"] and h["sustained"])
        print(f"memory per bus, marginal ({n_h} → {n_p} buses): {marginal:.3f} MB "
              f"(RSS growth since ready {grow(h):.0f} → {grow(r):.0f} MB)", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--role", choices=["sut", "loadgen", "counter"], help=argparse.SUPPRESS)
    ap.add_argument("--connect", help=argparse.SUPPRESS)
    ap.add_argument("--dir", help=argparse.SUPPRESS)
    ap.add_argument("--buses", type=int, default=100, help=argparse.SUPPRESS)
    ap.add_argument("--wiring", choices=["run", "inproc"], default="run",
                    help="run = `busride run` processes with TOML configs (the production wiring, default); inproc = "
                         "one benchmark process wiring IngestService + PipelineStage itself (needed for --profile)")
    ap.add_argument("--tracemalloc", action="store_true",
                    help="(--wiring inproc) the plateau step's allocations that grew over its last 60–120 s, by traceback")
    ap.add_argument("--profile", action="store_true", help="cProfile the ingest worker thread (ingest + pipeline) at the "
                    "largest step tried and print its top functions (implies --wiring inproc)")
    ap.add_argument("--profile-out", metavar="FILE", help="(--profile) also write the profile's raw pstats to FILE "
                    "(python -m pstats FILE, snakeviz)")
    ap.add_argument("--quick", action="store_true", help="short ramp (200, 600 buses; 8 s windows; no refinement; memory "
                    "plateau extrapolated): a couple of minutes")
    ap.add_argument("--fleets", type=int, nargs="+", help="fleet sizes to ramp through with one worker (default 100 300 1000 "
                    "2000 3000 5000 10000)")
    ap.add_argument("--seconds", type=float, help="measured window per step, s (default 25; --quick 8)")
    ap.add_argument("--latency-seconds", type=float, help="window of the latency runs, s (default 60: longer than a dwell; "
                    "--quick: --seconds)")
    ap.add_argument("--plateau-seconds", type=float, help="traffic of the memory-plateau step (default: the retention "
                    "window + 60 s; --quick: no plateau step, extrapolated)")
    ap.add_argument("--plateau-buses", type=int, help="fleet of the memory-plateau step (default: 25 %% of the largest "
                    "sustained one-worker step)")
    ap.add_argument("--plateau-workers", type=int, choices=[1, 2], default=1,
                    help="worker processes of the plateau step (2: + the aggregator, RSS reported per process)")
    ap.add_argument("--plateau-marginal", action="store_true",
                    help="also the plateau step at half the fleet: memory_per_bus_mb_marginal = the RSS growth "
                         "difference per added bus (the processes' fixed growth cancels)")
    ap.add_argument("--plateau-only", action="store_true", help="only the memory-plateau step (--plateau-buses, default 300): "
                    "no ramp, latency or raw limits")
    ap.add_argument("--warm", type=float, default=6.0, help="warm-up before the window, s (ingest start hold, matcher lag)")
    ap.add_argument("--block-s", type=float, default=1.0, help="accel block length, s (edge --block-s; default 1.0)")
    ap.add_argument("--handoff", choices=["batch", "single"], default="batch",
                    help="(--wiring inproc) ingest→pipeline hand-off: batch = on_messages every 0.1 s; single = on_message each")
    ap.add_argument("--state-save-s", type=float, default=None, help="(--wiring inproc) IngestService(state_save_s=…)")
    ap.add_argument("--retain-s", type=float, default=None, help="(--wiring inproc) Windowing.retain_s")
    ap.add_argument("--matcher-lag", type=int, default=None, help="(--wiring inproc) FleetMatcher lag in fixes")
    ap.add_argument("--no-two", action="store_true", help="skip the two-worker ramp (speedup_2_workers = null)")
    ap.add_argument("--no-refine", action="store_true", help="no bisection step between the last sustained and the first failed size")
    ap.add_argument("--no-latency", action="store_true", help="skip the latency runs at 50 %% and 90 %% of the maximum")
    ap.add_argument("--no-raw", action="store_true", help="skip the raw-limit baselines")
    ap.add_argument("--json", help="also write every figure to this JSON file")
    args = ap.parse_args()
    if args.role == "loadgen":
        return role_loadgen(args)
    if args.role == "counter":
        return role_counter(args)
    if args.role == "sut":
        return role_sut(args)
    if args.profile:
        args.wiring = "inproc"
    global PROFILE_OUT
    PROFILE_OUT = args.profile_out
    if args.wiring == "inproc":
        args.no_two = True
    if args.state_save_s is not None:
        SUT_OPTS.extend(["--state-save-s", str(args.state_save_s)])
    if args.matcher_lag is not None:
        SUT_OPTS.extend(["--matcher-lag", str(args.matcher_lag)])
    if args.retain_s is not None:
        SUT_OPTS.extend(["--retain-s", str(args.retain_s)])
    if args.plateau_only:
        args.no_two = args.no_latency = args.no_raw = True
    fleets = args.fleets or ([200, 600] if args.quick else [100, 300, 1000, 2000, 3000, 5000, 10000])
    seconds = args.seconds or (8.0 if args.quick else 25.0)
    lat_seconds = args.latency_seconds or (seconds if args.quick else 60.0)
    if args.quick:
        args.no_refine = True
        args.warm = min(args.warm, 5.0)
    import inspect

    from busride.pipeline.passes.windowing import Windowing

    retain_s = float(args.retain_s if args.retain_s is not None else inspect.signature(Windowing).parameters["retain_s"].default)
    t_bench = time.time()
    ep = f"tcp/127.0.0.1:{free_port()}"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    router = subprocess.Popen([sys.executable, "-m", "busride", "-q", "router", "--listen", ep], stdout=subprocess.PIPE, text=True, env=env)
    router.stdout.readline()
    tmp = tempfile.TemporaryDirectory(prefix="bench-fleet-net-")
    net = None
    if args.wiring == "run":
        import fleet_run

        net = fleet_run.build_net(Path(tmp.name) / "bench.net")
    results: dict = {"machine": {"cores": os.cpu_count(), "load_avg_at_start": os.getloadavg()}, "wiring": args.wiring,
                     "block_s": args.block_s, "window_s": seconds, "latency_window_s": lat_seconds, "retain_s": retain_s,
                     "steps": [], "steps_2_workers": [], "latency": []}

    def step(n: int, workers: int = 1, secs: float = seconds, profile: bool = False) -> dict:
        if args.wiring == "inproc":
            r = run_step(ep, router.pid, n, secs, args.warm, args.block_s, args.handoff, profile=profile,
                         trace=args.tracemalloc and secs > seconds)   # the plateau step only
            r["workers"] = 1
            return r
        return run_step_run(ep, router.pid, n, secs, args.warm, args.block_s, net, workers)

    def ramp(sizes: list[int], workers: int, into: list) -> dict | None:
        best = None
        for i, n in enumerate(sizes):
            last = i == len(sizes) - 1
            r = step(n, workers, profile=args.profile and last)
            into.append(r)
            print(_fmt_step(r) + f"   ({workers} worker{'s' if workers > 1 else ''})", flush=True)
            if not r["sustained"] and best is not None and not args.no_refine and n > 1.3 * best["buses"]:
                mid = int(round((n * best["buses"]) ** 0.5 / 50.0) * 50)  # one bisection step (geometric mean)
                rm = step(mid, workers)
                into.append(rm)
                print(_fmt_step(rm) + "   (refinement)", flush=True)
                if rm["sustained"]:
                    best = rm
            if not r["sustained"]:
                if args.profile and not last:  # profile the saturated step once more
                    rp = step(n, workers, min(seconds, 10), profile=True)
                    into[-1]["profile"] = rp.get("profile")
                break
            best = r
        return best

    try:
        print(f"ramp: {fleets} buses, {args.warm:g} s warm-up + {seconds:g} s window each; 750 Hz accel in {args.block_s:g} s blocks "
              f"+ 1 Hz GPS; wiring {args.wiring}; {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}", flush=True)
        print(HEADER, flush=True)
        best = None if args.plateau_only else ramp(fleets, 1, results["steps"])
        best2 = None
        if not args.no_two:
            # two workers: from the one-worker maximum upwards (the smaller sizes say nothing new)
            b1 = best["buses"] if best else fleets[0]
            # ×1.4 steps until one fails (a sustained ×2.5 is not the ceiling: the ramp used to stop there)
            sizes2 = [b1] + [s for s in fleets if s > b1] if args.quick else \
                [int(b1 * 1.4 ** k) for k in range(12) if b1 * 1.4 ** k <= 12000]
            best2 = ramp(sizes2, 2, results["steps_2_workers"])
        allsteps = results["steps"] + results["steps_2_workers"]
        if args.plateau_only:
            _plateau_step(args, best, retain_s, step, results)
        print("\nSUT memory growth during the window (kB per bus per second of traffic): "
              + ", ".join(f"{s['buses']}×{s['workers']}w: {s['rss_growth_kb_per_bus_s']:.1f}" for s in allsteps), flush=True)
        prof = next((s["profile"] for s in reversed(results["steps"]) if s.get("profile")), None)
        if prof:
            print("\ncProfile of the ingest worker (ingest + hand-off + pipeline) at the last step, top by own time:\n" + prof)
        top = max([x for x in (best, best2) if x is not None], key=lambda x: x["buses"], default=None)
        results["largest_sustained_by_workers"] = {"1": best["buses"] if best else 0, "2": best2["buses"] if best2 else None}
        results["largest_sustained_buses"] = top["buses"] if top else 0
        results["speedup_2_workers"] = (best2["buses"] / best["buses"]) if best and best2 else None
        if best is not None:
            results["cpu_us_per_bus_second"] = best["cpu_us_per_bus_second"] if "cpu_us_per_bus_second" in best else None
        if top is None:
            if not args.plateau_only:
                print("no step sustained")
        else:
            nmax = top["buses"]
            print(f"\nlargest sustained fleet: {nmax} buses with {top['workers']} worker(s) ({top['msgs_per_s']:.0f} msg/s); "
                  f"speedup with 2 workers: {results['speedup_2_workers']}")
            if not args.no_latency:
                print(f"\nlatency (bus leaves a segment → its aggregate committed in the store, queryable), {lat_seconds:g} s windows:")
                print(HEADER)
                for frac in ((0.9,) if args.quick else (0.5, 0.9)):
                    r = step(max(10, int(nmax * frac)), top["workers"], lat_seconds)
                    r["fraction"] = frac
                    results["latency"].append(r)
                    print(_fmt_step(r) + f"   ({frac:.0%} of max, {top['workers']} worker(s))", flush=True)
                for r in results["latency"]:
                    print(f"  {r['buses']} buses: bus leaves segment → map p50 {r['lat_p50_s']:.2f} s, p90 {r['lat_p90_s']:.2f} s, "
                          f"p99 {r['lat_p99_s']:.2f} s ({r['lat_le5_frac']:.0%} within 5 s, {r['lat_n']} passes)")
                l90 = results["latency"][-1]
                results["latency_p50_s"], results["latency_p99_s"] = l90["lat_p50_s"], l90["lat_p99_s"]
            if not args.quick and best is not None:
                _plateau_step(args, best, retain_s, step, results)
            else:  # --quick: no step past the retention window; extrapolated (and said so)
                mb, measured = _plateau(results["steps"], retain_s)
                results["memory_per_bus_mb_plateau"] = mb
                results["memory_plateau_measured"] = measured
                print(f"memory per bus at plateau: {mb:.2f} MB ({'measured' if measured else 'extrapolated from the growth rate'})")
        if not args.no_raw:
            raw = raw_limits(ep, args.block_s, *((300, 3.0) if args.quick else ()))
            results["raw"] = raw
            results["raw_limits"] = {k: raw[k]["buses"] for k in ("zenoh", "mcap", "sosfilt")}
            print("\nraw limits, same bytes / samples (bus-equivalents at this block length):")
            z, m, f = raw["zenoh"], raw["mcap"], raw["sosfilt"]
            print(f"  zenoh put→router→plain subscriber: {z['msgs_per_s']:8.0f} msg/s {z['mb_per_s']:6.1f} MB/s → {z['buses']:8.0f} buses "
                  f"(load generator {z['gen_cpu_per_msg_us']:.1f} µs CPU per message)")
            print(f"  mcap Writer (zstd, 128 KiB chunks): {m['msgs_per_s']:8.0f} msg/s {m['mb_per_s']:6.1f} MB/s → {m['buses']:8.0f} buses")
            print(f"  sosfilt W_k, all buses in one call: {f['msamples_per_s']:8.1f} M samples/s       → {f['buses']:8.0f} buses")
            if top is not None:
                print(f"  largest sustained fleet {top['buses']} = " + ", ".join(
                    f"{top['buses'] / raw[k]['buses']:.3f} × {k}" for k in ("zenoh", "mcap", "sosfilt")))
        if best is not None and "cpu_us_per_bus_second" in best:
            print("\nCPU per bus-second at the largest sustained one-worker step (µs): "
                  + ", ".join(f"{k} {v:.0f}" for k, v in best["cpu_us_per_bus_second"].items()))
        results["machine"]["load_avg_at_end"] = os.getloadavg()
        print(f"\nbench took {time.time() - t_bench:.0f} s; load average at the end {os.getloadavg()[0]:.2f}")
    finally:
        router.terminate()
        router.wait(10)
        tmp.cleanup()
        if args.json:
            for k in ("largest_sustained_buses", "memory_per_bus_mb_plateau", "latency_p50_s", "latency_p99_s",
                      "cpu_us_per_bus_second", "raw_limits", "speedup_2_workers"):
                results.setdefault(k, None)
            Path(args.json).write_text(json.dumps(results, indent=1, default=str))


if __name__ == "__main__":
    main()
