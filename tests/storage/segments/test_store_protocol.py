"""The store protocol on both backends (a real SQLite file; a real PostgreSQL + PostGIS database):
upsert by natural key, NaN, flags, segments, aggregates, worst, changed_since, record_passes; plus the
PostgreSQL-only parts (schema, geometry, views, URL rules)."""

from __future__ import annotations

import math
from dataclasses import asdict

import pytest

from busride.core.errors import UserError
from busride.storage.segments import (PASS_COLUMNS, AggregateRecord, PassRecord, SegmentRecord, SegmentStore,
                                      open_store)


def _pass(seg="s1", bus="b1", t=1_000_000_000, iri=3.0, flags=()):
    return PassRecord(seg, bus, t, t + 10**10, "default", 40.0, 1.0, 1.0, 1.0, 0.1, iri * 0.14, 0.5, iri, 0.4,
                      "good-fair", "average", tuple(flags), iri * 1.05, 0.4, iri, 0.08, "reconstruction")


@pytest.fixture(params=["sqlite", "postgresql"])
def backend(request, tmp_path):
    """``open(clock=None)`` → a store of the backend under test (the same location each call)."""
    spec = str(tmp_path / "s.db") if request.param == "sqlite" else request.getfixturevalue("pg_url")
    opened = []

    def open_(clock=None):
        st = open_store(spec, clock=clock)
        opened.append(st)
        return st

    yield open_
    for st in opened:
        st.close()


def test_upsert_passes_by_natural_key(backend):
    st = backend()
    assert st.upsert_passes([_pass(), _pass(t=2_000_000_000)]) == {"s1"}
    st.upsert_passes([_pass(iri=4.0)])  # re-sent, recomputed: same row, new values
    rows = st.passes("s1")
    assert len(rows) == 2 and st.pass_count() == 2
    assert rows[0].iri_m_per_km == 4.0
    st.upsert_passes([_pass(bus="b2"), _pass(seg="s0", flags=("stop_inside", "poor_gps"))])
    assert [(r.segment_id, r.bus_id, r.t_enter_ns) for r in st.passes()] == [
        ("s0", "b1", 1_000_000_000), ("s1", "b1", 1_000_000_000), ("s1", "b2", 1_000_000_000), ("s1", "b1", 2_000_000_000)]
    assert st.passes("s0")[0].flags == ("stop_inside", "poor_gps")
    assert len(st.passes(usable_only=True)) == 3
    assert [r.t_enter_ns for r in st.history("s1")] == sorted(r.t_enter_ns for r in st.history("s1"))


def test_a_batch_carrying_a_pass_twice_keeps_the_later(backend):
    st = backend()
    st.upsert_passes([_pass(iri=3.0), _pass(iri=5.0)])
    assert st.pass_count() == 1 and st.passes()[0].iri_m_per_km == 5.0


def test_text_orders_by_bytes_whatever_the_locale(backend):
    st = backend()
    st.upsert_passes([_pass(seg=s) for s in ("b", "B", "a", "_", "a-2", "a_1")])
    assert [p.segment_id for p in st.passes()] == sorted(["b", "B", "a", "_", "a-2", "a_1"])


def test_nan_and_every_field_round_trip(backend):
    st = backend()
    st.upsert_passes([PassRecord("s", "b", 1, 2)])
    back = st.passes()[0]
    assert math.isnan(back.bri_m_s2) and back.flags == ()
    rec = _pass(flags=("poor_gps",))
    st.upsert_passes([rec])
    assert asdict(st.passes("s1")[0]) == asdict(rec)
    assert [f for f in asdict(rec)] == PASS_COLUMNS


def test_segments_and_aggregate_queries(backend):
    clock = iter([100.0, 200.0, 300.0, 400.0])
    st = backend(clock=lambda: next(clock))
    geom = {"type": "LineString", "coordinates": [[103.8, 1.3], [103.801, 1.3]]}
    st.upsert_segments([SegmentRecord("b", "Rd", "primary", "N", 100, 200, 100, geom), SegmentRecord("a", "Rd")])
    assert [s.segment_id for s in st.segments()] == ["a", "b"]
    assert st.segment("b").geometry == geom and st.segment("zz") is None
    st.upsert_aggregates([AggregateRecord("a", {"iri_m_per_km": 3.0, "measured": True}),
                          AggregateRecord("b", {"iri_m_per_km": 6.0, "measured": True}),
                          AggregateRecord("c", {"iri_m_per_km": 9.0, "measured": False})])  # t=100
    assert [a.segment_id for a in st.worst(2)] == ["b", "a"]
    assert [a.segment_id for a in st.worst(5, measured_only=False)] == ["c", "b", "a"]
    st.upsert_aggregates([AggregateRecord("a", {"iri_m_per_km": 3.0, "measured": True})])  # unchanged: no bump
    st.upsert_aggregates([AggregateRecord("b", {"iri_m_per_km": 6.5, "measured": True})])  # t=300 (the no-bump call read 200)
    assert [a.segment_id for a in st.changed_since(250.0)] == ["b"]
    assert {a.segment_id for a in st.changed_since(0)} == {"a", "b", "c"}
    assert st.aggregate("b").properties == {"iri_m_per_km": 6.5, "measured": True} and st.aggregate("zz") is None
    assert st.aggregate("b").updated_at == 300.0  # the clock is read once per call


def test_record_passes_recomputes_from_all_stored_passes(backend):
    st = backend()
    seen: list[tuple[str, int]] = []

    def summarize(sid, passes):
        seen.append((sid, len(passes)))
        return {"passes": len(passes), "iri_m_per_km": sum(p.iri_m_per_km for p in passes), "measured": True}

    st.upsert_passes([_pass(seg="s1", bus="old")])  # written by someone else before
    assert st.record_passes([_pass(seg="s1"), _pass(seg="s2")], summarize) == {"s1", "s2"}
    assert seen == [("s1", 2), ("s2", 1)]
    assert st.aggregate("s1").properties["passes"] == 2
    st.record_passes([_pass(seg="s1", iri=5.0)], summarize)  # a re-sent pass: same row, nothing counted twice
    assert st.aggregate("s1").properties == {"passes": 2, "iri_m_per_km": 8.0, "measured": True}
    assert st.record_passes([], summarize) == set()


def test_reopening_keeps_everything(backend):
    st = backend()
    st.upsert_passes([_pass()])
    st.close()
    again = backend()
    assert again.pass_count() == 1 and again.schema_version >= 1


# --- PostgreSQL only ---------------------------------------------------------------------------

def test_postgis_geometry_views_and_schema(pg_url, pg_cluster):
    with open_store(pg_url) as st:
        geom = {"type": "LineString", "coordinates": [[103.8, 1.3], [103.801, 1.3]]}
        st.upsert_segments([SegmentRecord("b", "Rd", "primary", "N", 0, 100, 100, geom)])
        st.upsert_aggregates([AggregateRecord("b", {"iri_m_per_km": 6.0, "iri_ci_low": 5.0, "iri_ci_high": 7.0, "measured": True,
                                                    "lta_class": "poor", "passes": 4, "buses": 2,
                                                    "last_seen": "2026-12-01T08:00:00Z"})])
    db = pg_url.rsplit("/", 1)[1]
    assert pg_cluster.psql(db, "SELECT ST_SRID(geom), GeometryType(geom), round(ST_Length(geom::geography)) FROM segments").strip() == "4326|LINESTRING|111"
    assert "segments_geom" in pg_cluster.psql(db, "SELECT indexname FROM pg_indexes WHERE indexdef LIKE '%gist%'")
    row = pg_cluster.psql(db, "SELECT segment_id, iri_m_per_km, lta_class, passes, last_seen, GeometryType(geom) FROM busride_segment_map")
    assert row.strip() == "b|6|poor|4|2026-12-01 08:00:00+00|LINESTRING"
    assert pg_cluster.psql(db, "SELECT rank, segment_id FROM busride_priorities").strip() == "1|b"
    assert pg_cluster.psql(db, "SELECT version FROM busride_schema ORDER BY version").split() == ["1", "2"]
    cols = pg_cluster.psql(db, "SELECT column_name FROM information_schema.columns WHERE table_name='passes'").split()
    assert sorted(cols) == sorted(PASS_COLUMNS)


def test_a_version_1_database_migrates_and_keeps_its_passes(pg_url, pg_cluster):
    """A store written before the estimator columns (schema 1): opening it adds them; its passes
    read NaN / '' there and keep everything else."""
    from busride.storage.segments.pgschema import MIGRATIONS
    db = pg_url.rsplit("/", 1)[1]
    for stmt in MIGRATIONS[0]:
        pg_cluster.psql(db, stmt)
    pg_cluster.psql(db, "CREATE TABLE busride_schema (version integer PRIMARY KEY, applied_at timestamptz NOT NULL DEFAULT now());"
                        "INSERT INTO busride_schema (version) VALUES (1);"
                        "INSERT INTO passes (bus_id, segment_id, t_enter_ns, t_exit_ns, bri_m_s2, iri_m_per_km, flags) "
                        "VALUES ('b1', 's1', 1000, 2000, 0.42, 3.0, '{}')")
    with open_store(pg_url) as st:
        (p,) = st.passes()
        assert (p.bri_m_s2, p.iri_m_per_km, p.estimator) == (0.42, 3.0, "")
        assert math.isnan(p.iri_ratio_m_per_km) and math.isnan(p.iri_reconstruction_sigma)
        st.upsert_passes([_pass()])
        assert {q.estimator for q in st.passes()} == {"", "reconstruction"}
    assert pg_cluster.psql(db, "SELECT max(version) FROM busride_schema").strip() == "2"


def test_password_in_url_is_refused(pg_url):
    with pytest.raises(UserError, match="PGPASSFILE"):
        open_store(pg_url.replace("busride@", "busride:secret@"))
    with pytest.raises(UserError, match="PGPASSFILE"):
        open_store(pg_url + "?password=secret")


def test_wrong_database_is_one_clear_error(pg_url):
    with pytest.raises(UserError, match="does not exist"):
        open_store(pg_url.rsplit("/", 1)[0] + "/no_such_db")


def test_a_path_still_means_sqlite(tmp_path):
    st = open_store(str(tmp_path / "x.sqlite"))
    assert isinstance(st, SegmentStore)
    st.close()
    with pytest.raises(UserError, match="no such segment store"):
        open_store(str(tmp_path / "missing.sqlite"), must_exist=True)


def test_least_privilege_roles_of_the_docs(pg_url, pg_cluster):
    """docs/deploy.md's roles: the owner migrates, a worker writes passes and aggregates, the map reads."""
    from pgcluster import PASSWORD

    db = pg_url.rsplit("/", 1)[1]
    open_store(pg_url).close()  # the owner creates the schema
    worker, reader = f"{db}_worker", f"{db}_map"
    pg_cluster.psql(db, f"CREATE ROLE {worker} LOGIN PASSWORD '{PASSWORD}'; CREATE ROLE {reader} LOGIN PASSWORD '{PASSWORD}';"
                        f"GRANT SELECT, INSERT, UPDATE ON segments, passes, aggregates TO {worker};"
                        f"GRANT SELECT ON busride_schema TO {worker};"
                        f"GRANT SELECT ON segments, passes, aggregates, busride_schema TO {reader};")
    with open(pg_cluster.passfile, "a") as f:
        f.write(f"127.0.0.1:{pg_cluster.port}:*:{worker}:{PASSWORD}\n127.0.0.1:{pg_cluster.port}:*:{reader}:{PASSWORD}\n")
    as_worker = pg_url.replace("busride@", f"{worker}@")
    as_reader = pg_url.replace("busride@", f"{reader}@")
    with open_store(as_worker) as st:
        st.upsert_segments([SegmentRecord("s1", "Rd")])
        st.upsert_segments([SegmentRecord("s1", "Rd2")])
        st.record_passes([_pass()], lambda sid, ps: {"passes": len(ps), "measured": False})
        st.record_passes([_pass(iri=4.0)], lambda sid, ps: {"passes": len(ps), "measured": True})
    with open_store(as_reader) as st:
        assert st.pass_count() == 1 and st.aggregate("s1").properties["passes"] == 1
        assert st.segment("s1").road_name == "Rd2"
        with pytest.raises(UserError, match="permission denied"):
            st.upsert_passes([_pass(bus="b9")])


def test_map_and_exports_commands_read_postgresql(pg_url, tmp_path, cli):
    geom = {"type": "LineString", "coordinates": [[103.8, 1.3], [103.801, 1.3]]}
    with open_store(pg_url) as st:
        st.upsert_segments([SegmentRecord("s1", "Rd", "primary", "N", 0, 100, 100, geom)])
        st.record_passes([_pass(), _pass(bus="b2"), _pass(bus="b3")],
                         lambda sid, ps: {"passes": len(ps), "measured": True, "iri_m_per_km": 3.0})
    r = cli("map", "--store", pg_url, "--out", str(tmp_path / "map"))
    assert r.returncode == 0, r.stderr
    import json

    fc = json.loads((tmp_path / "map" / "segments.geojson").read_text())
    assert [f["id"] for f in fc["features"]] == ["s1"] and fc["features"][0]["geometry"] == geom
    pr = cli("export", "priorities", "--store", pg_url, "--format", "csv")
    assert pr.returncode == 0 and "s1" in pr.stdout
    bad = cli("export", "passes", "--store", pg_url.rsplit("/", 1)[0] + "/nope")
    assert bad.returncode == 2 and "does not exist" in bad.stderr


def test_an_unreachable_server_is_one_error_after_the_connect_budget(pg_cluster):
    from busride.storage.segments.postgis import PostgisStore, Retry
    from tests.conftest import free_tcp_port

    with pytest.raises(UserError, match="database unavailable for 0.5 s"):
        PostgisStore(f"postgresql://busride@127.0.0.1:{free_tcp_port()}/x", retry=Retry(first_connect_s=0.5))


def test_per_bus_table_is_replaced_whole_and_round_trips(backend):
    from busride.storage.segments import BusRecord

    st = backend(clock=lambda: 1234.5)
    assert st.buses() == []
    rows = [BusRecord("b2", 1.08, 1.05, 1.11, 120, 40, True, 1_700_000_000_123_456_000, ("clipping", "gps_poor"), 0.97),
            BusRecord("b1", 0.95, float("nan"), float("nan"), 3, 0, False, None, (), float("nan"))]
    st.replace_buses(rows)
    got = st.buses()
    assert [b.bus_id for b in got] == ["b1", "b2"]       # by bus id
    b1, b2 = got
    assert (b2.gain, b2.gain_ci_low, b2.gain_ci_high, b2.passes, b2.shared_segments) == (1.08, 1.05, 1.11, 120, 40)
    assert b2.drift_alarm is True and b2.drift_at_ns == 1_700_000_000_123_456_000 and b2.health == ("clipping", "gps_poor")
    assert b2.gain_before == 0.97 and b2.updated_at == 1234.5
    assert b1.drift_alarm is False and b1.drift_at_ns is None and b1.health == ()
    assert math.isnan(b1.gain_ci_low) and math.isnan(b1.gain_before)
    st.replace_buses([BusRecord("b3", 1.0)])             # a recomputation replaces every row
    assert [b.bus_id for b in st.buses()] == ["b3"]
    st.close()
    assert [b.bus_id for b in backend().buses()] == ["b3"]   # persisted


def test_merge_bus_health_replaces_one_kind_of_flags_and_keeps_the_rest(backend):
    from busride.storage.segments import BusRecord

    st = backend(clock=lambda: 99.0)
    st.replace_buses([BusRecord("b1", 1.08, 1.05, 1.11, 120, 40, False, None, ("clipping", "gps_poor"), float("nan"))])
    st.merge_bus_health({"b1": ("mount_resonance",), "b2": ("rate_jitter",)}, kinds=("clipping", "mount_resonance", "rate_jitter"))
    b1, b2 = st.buses()
    assert b1.health == ("gps_poor", "mount_resonance")          # clipping cleared, gps_poor (another kind) kept
    assert (b1.gain, b1.passes, b1.shared_segments) == (1.08, 120, 40)   # the rest of the row untouched
    assert b2.bus_id == "b2" and b2.health == ("rate_jitter",) and b2.gain == 1.0 and b2.updated_at == 99.0
    st.merge_bus_health({"b2": ()}, kinds=("rate_jitter",))
    assert st.buses()[1].health == ()
    st.close()
    assert backend().buses()[0].health == ("gps_poor", "mount_resonance")   # persisted


def test_recompute_segments_from_all_stored_passes(backend):
    st = backend()
    st.upsert_passes([_pass(t=1_000_000_000, iri=2.0), _pass(t=2_000_000_000, iri=4.0), _pass(seg="s2", iri=9.0)])
    seen = {}

    def summarize(sid, passes):
        seen[sid] = [p.iri_m_per_km for p in passes]
        return {"n": len(passes), "iri_m_per_km": sum(seen[sid]) / max(len(passes), 1), "measured": True}

    assert st.recompute_segments(["s1", "s2", "s1", "nothing"], summarize) == 3
    assert seen == {"s1": [2.0, 4.0], "s2": [9.0], "nothing": []}
    assert st.aggregate("s1").properties == {"n": 2, "iri_m_per_km": 3.0, "measured": True}
    assert st.aggregate("nothing").properties["n"] == 0
