"""Stream identity over real Zenoh with real processes: a hostile or broken message never takes a
bus's later traffic with it, a replaced spool is a new sequence, a conflicting payload is kept.

The hostile publisher is a plain Zenoh client on loopback; ingest is `busride ingest` (a process);
the fresh-spool case runs the edge's real `FleetPublisher` (SQLite spool, resend, acks)."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
import threading
import time
from collections import Counter

import numpy as np
import pytest

from _ingest_helpers import Fleet, Ingest, client, env, put_all, quarantined, router, wait_acked, wait_for
from busride import wire
from conftest import free_tcp_port, run_cli
from busride.storage.archive import ArchiveReader

pytestmark = pytest.mark.timeout(240)


@pytest.fixture
def net():
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    with router(ep):
        yield ep


class Acks:
    """Every ack ingest sends: (bus, stream) -> every seq any of them confirmed (ranges and through)."""

    def __init__(self) -> None:
        self.named: dict[tuple[str, str], int] = Counter()
        self.lock = threading.Lock()

    def on_ack(self, sample) -> None:
        info = wire.decode_ack(sample.payload.to_bytes())
        with self.lock:
            for stream, sa in info.streams.items():
                top = max([sa.durable_through] + [b for _, b in sa.durable])
                self.named[(info.bus_id, stream)] = max(self.named[(info.bus_id, stream)], top)


def _archived(arch) -> Counter:
    return Counter((m.bus, m.stream, m.sequence) for m in ArchiveReader([arch]))


def test_one_huge_seq_old_time_block_takes_nothing_of_the_bus_with_it(net, tmp_path):
    """Before: a well-formed block with seq 10^9 and a 10-day-old time was accepted; all later
    traffic of the bus was quarantined `time_not_monotonic` and confirmed, i.e. deleted at the bus."""
    arch = tmp_path / "archive"
    fleet = Fleet(buses=1, seed=11, t0_ns=time.time_ns() - 900 * 10**9)
    ing = Ingest(net, arch)
    s = client(net)
    acks = Acks()
    try:
        subs = [s.declare_subscriber(wire.ack_expr("t"), fleet.on_ack), s.declare_subscriber(wire.ack_expr("t"), acks.on_ack)]
        put_all(s, fleet.messages(range(1, 21)))
        assert wait_acked(fleet, s, 40)
        k = wire.key("t", "bus00", "accel")
        old = time.time_ns() - 10 * 86400 * 10**9  # inside the 30-day window: only identity can tell
        huge = 10**9
        hostile = [
            (k, wire.encode_accel("bus00", huge, old, 750.0, np.zeros(750, np.float32)), wire.attachment("accel", huge, old)),
            # a near seq with a time before its predecessor's: also identity, also never confirmed
            (k, wire.encode_accel("bus00", 25, old, 750.0, np.zeros(750, np.float32)), wire.attachment("accel", 25, old)),
        ]
        put_all(s, hostile)
        put_all(s, fleet.messages(range(21, 201)))  # the bus's normal traffic (genuine seq 25 among it)
        assert wait_acked(fleet, s, 400, timeout=60)
        # re-sent (a real bus keeps what is unconfirmed): quarantined again, still unconfirmed; seq 25
        # is archived by now (the genuine one), so the forged 25 is a conflict
        put_all(s, hostile)
        assert wait_for(lambda: len(quarantined(arch)) == 4)
        for sub in subs:
            sub.undeclare()
    finally:
        s.close()
        assert ing.terminate() == 0
    counts = _archived(arch)
    assert set(counts.values()) == {1}
    for stream in ("accel", "gps"):  # nothing of the normal traffic lost
        assert sorted(q for (_, st, q) in counts if st == stream) == list(range(1, 201))
    q = quarantined(arch)
    assert Counter(r.reason for r in q) == {"seq_implausible": 2, "time_implausible": 1, "conflict": 1}
    assert {r.payload for r in q} == {hostile[0][1], hostile[1][1]}
    assert acks.named[("bus00", "accel")] == 200  # no ack ever named seq 10^9
    info = json.loads(run_cli("archive", "info", str(arch), "--format", "json").stdout)
    assert info["gaps"] == []  # and it moved nothing: no gap up to it, none for it
    stats = ing.stats()
    assert stats["counters"]["archived_accel"] == 200 and stats["quarantined"] == {"seq_implausible": 2, "time_implausible": 1, "conflict": 1}


def test_a_different_payload_under_a_seen_seq_is_a_conflict_with_both_hashes(net, tmp_path):
    arch = tmp_path / "archive"
    fleet = Fleet(buses=1, seed=12, t0_ns=time.time_ns() - 900 * 10**9)
    ing = Ingest(net, arch)
    s = client(net)
    try:
        sub = s.declare_subscriber(wire.ack_expr("t"), fleet.on_ack)
        put_all(s, fleet.messages(range(1, 11)))
        assert wait_acked(fleet, s, 20)
        key, original, att = fleet.sent[("bus00", "accel", 3)]
        t3 = wire.unpack_header(att).t_ns
        other = wire.encode_accel("bus00", 3, t3, 750.0, np.ones(750, np.float32))
        put_all(s, [(key, original, att), (key, other, att)])  # a plain duplicate, then a conflict
        assert wait_for(lambda: len(quarantined(arch)) == 1)
        sub.undeclare()
    finally:
        s.close()
        assert ing.terminate() == 0
    (q,) = quarantined(arch)
    h_old, h_new = hashlib.sha256(original).hexdigest()[:16], hashlib.sha256(other).hexdigest()[:16]
    assert q.reason == "conflict" and h_old in q.detail and h_new in q.detail and q.payload == other
    archived = [m.payload for m in ArchiveReader([arch]) if m.stream == "accel" and m.sequence == 3]
    assert archived == [original]
    assert ing.stats()["counters"]["duplicate"] >= 1


def test_a_fresh_spool_is_a_new_sequence_archived_not_dropped(tmp_path):
    """Before: delete the bus's spool and restart the edge: seqs restart at 1, ingest dropped the new
    data as `duplicate` (overlapping times) or quarantined it (later times), and the edge deleted it
    as confirmed. Now the new spool's epoch makes it a new sequence: all archived, one WARNING."""
    from busride.edge.publisher import FleetPublisher
    from busride.edge.sources.base import AccelChunk, GpsFix

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    arch = tmp_path / "archive"
    spool = tmp_path / "spool"
    rng = np.random.default_rng(4)
    t0 = time.time_ns() - 600 * 10**9
    sent = 0

    def record(pub, sec0: int, n_s: int) -> None:
        nonlocal sent
        recs = []
        for sec in range(sec0, sec0 + n_s):
            recs.append(AccelChunk("e1", t0 + sec * 10**9, 750.0, (0.2 * rng.standard_normal(750)).astype(np.float32)))
            recs.append(GpsFix("e1", t0 + sec * 10**9, 1.3 + sec * 1e-5, 103.8, speed_mps=5.0, hdop=1.0))
            sent += 750
        pub.publish_batch(recs)

    with router(ep):
        ing = Ingest(ep, arch)
        try:
            pub = FleetPublisher([ep], "t", spool, ack_timeout_s=1.0, ack_timeout_max_s=2.0, status_period_s=1.0)
            try:
                record(pub, 0, 10)
                assert pub.wait_confirmed(30), pub.stats()
                epoch1 = pub.spool.epoch
            finally:
                pub.close()
            shutil.rmtree(spool)  # new SD card / reinstall
            pub = FleetPublisher([ep], "t", spool, ack_timeout_s=1.0, ack_timeout_max_s=2.0, status_period_s=1.0)
            try:
                assert pub.spool.epoch != epoch1
                record(pub, 5, 10)  # times overlapping the old spool's (seqs 1..10 again)
                record(pub, 30, 5)  # and later ones
                assert pub.wait_confirmed(30), pub.stats()
            finally:
                pub.close()
        finally:
            assert ing.terminate() == 0
    msgs = [m for m in ArchiveReader([arch]) if m.stream in ("accel", "gps")]
    by_epoch = Counter((m.channel_metadata.get("epoch"), m.stream) for m in msgs)
    e1, e2 = f"{epoch1:016x}", f"{pub.spool.epoch:016x}"
    assert set(by_epoch) == {(e1, "accel"), (e1, "gps"), (e2, "accel"), (e2, "gps")}, by_epoch
    assert by_epoch[(e1, "gps")] == 10 and by_epoch[(e2, "gps")] == 15  # one fix per second recorded
    assert by_epoch[(e1, "accel")] * 15 == by_epoch[(e2, "accel")] * 10  # blocks: the same per second
    assert sum(len(wire.accel_samples(wire.decode(m.topic[1:], m.payload, None).message)) for m in msgs if m.stream == "accel") == sent
    warnings = [ln for ln in ing.err if "new spool epoch" in ln]
    assert len(warnings) == 2 and all("WARNING" in ln for ln in warnings), warnings  # once per stream (accel, gps)
    assert any("bus e1 stream accel: new spool epoch" in ln and "sequence restarts" in ln for ln in warnings)
    stats = ing.stats()
    assert stats["quarantined"] == {}
    assert stats["counters"]["archived_accel"] == by_epoch[(e1, "accel")] + by_epoch[(e2, "accel")]
    info = json.loads(run_cli("archive", "info", str(arch), "--format", "json").stdout)
    assert info["gaps"] == []


def test_two_ingests_on_one_state_directory_second_refused(net, tmp_path):
    state = tmp_path / "state"
    first = Ingest(net, tmp_path / "a1", extra=("--state", str(state)))
    try:
        r = subprocess.run([sys.executable, "-m", "busride", "ingest", "--connect", net, "--fleet", "t", "--archive",
                            str(tmp_path / "a2"), "--state", str(state)], capture_output=True, text=True, env=env(), timeout=60)
        assert r.returncode == 2, r.stderr
        err = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert len(err) == 1 and "Traceback" not in r.stderr, r.stderr
        assert f"is in use by another ingest (pid {first.proc.pid})" in err[0] and str(state) in err[0]
    finally:
        assert first.terminate() == 0


def test_ingest_killed_9_repeatedly_restarts_from_its_state_no_duplicate_no_loss(net, tmp_path):
    """SIGKILL of `busride ingest` at random moments under steady traffic; each restart reads the
    incremental state (not the whole archive), the sender re-sends what is unconfirmed: at the end
    every message is archived exactly once."""
    import random

    arch = tmp_path / "archive"
    fleet = Fleet(buses=4, seed=13, t0_ns=time.time_ns() - 3000 * 10**9)
    s = client(net)
    rng = random.Random(2)
    sub = s.declare_subscriber(wire.ack_expr("t"), fleet.on_ack)
    total = 0
    try:
        for rnd in range(3):
            ing = Ingest(net, arch)
            seqs = range(1 + rnd * 100, 101 + rnd * 100)
            total += 8 * len(seqs)
            put_all(s, fleet.unacked())  # what the last run never confirmed
            msgs = fleet.messages(seqs)
            cut = rng.randrange(len(msgs) // 3, len(msgs))
            put_all(s, msgs[:cut])
            assert wait_for(lambda: fleet.acked_count() > 0)
            ing.kill()  # mid-stream
            put_all(s, msgs[cut:])  # lost: nobody listens; the sender re-sends next round
        ing = Ingest(net, arch)
        assert wait_acked(fleet, s, total, timeout=60)
        sub.undeclare()
    finally:
        s.close()
        assert ing.terminate() == 0
    counts = _archived(arch)
    assert len(counts) == total and set(counts.values()) == {1}
    c = ing.stats()["counters"]
    # The restart used the state, not a whole-archive scan (which re-reads all `total`): what it re-reads
    # is the tail archived after the state's last save before the kill — up to one round's burst of
    # 800 puts on a loaded machine (675 seen on 2 cores), so the bound is half the archive.
    assert c["state_messages_rescanned"] < total // 2
