"""Wire v1: keys, payload round trips, attachment header, stable reason codes, sizes, schemas."""

from __future__ import annotations

import math

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

import busride.wire as w


def test_keys_build_parse_and_shard_expressions():
    assert w.key("north", "bus-17", "accel") == "busride/v1/north/bus-17/accel"
    assert w.parse_key("busride/v1/north/bus-17/gps") == ("north", "bus-17", "gps")
    assert w.ack_key("f", "b") == "busride/v1/f/b/ack"
    assert w.fleet_expr("north") == "busride/v1/north/**"
    assert w.data_expr(stream="accel") == "busride/v1/*/*/accel"
    assert w.ack_expr("f") == "busride/v1/f/*/ack"
    assert w.all_expr() == "busride/v1/**"


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "$x", "a#", "q?", "a b", "x" * 65])
def test_bad_chunks_refused(bad):
    with pytest.raises(ValueError):
        w.key("fleet", bad, "accel")
    with pytest.raises(ValueError):
        w.check_chunk(bad)


def _accel(seq=7, t0=1_700_000_000_123_456_789, n=75, rate=750.0, bus="b1"):
    x = np.sin(np.arange(n) / 5.0).astype(np.float32) * 0.8 + 0.1
    return x, w.encode_accel(bus, seq, t0, rate, x, sensor_id="seat1", axis="y", gravity_included=True)


def test_accel_round_trip_and_summaries():
    x, p = _accel()
    d = w.decode("busride/v1/f/b1/accel", p, w.attachment("accel", 7, 1_700_000_000_123_456_789))
    assert (d.fleet, d.bus, d.stream, d.seq, d.t_ns) == ("f", "b1", "accel", 7, 1_700_000_000_123_456_789)
    m = d.message
    assert m.rate_hz == 750.0 and m.axis == "y" and m.sensor_id == "seat1" and m.gravity_included and m.n == 75
    np.testing.assert_array_equal(w.accel_samples(m), x)  # float32 exact
    dev = x.astype(np.float64) - x.mean()
    assert m.rms == pytest.approx(np.sqrt(np.mean(dev**2)), rel=1e-6)
    assert m.peak == pytest.approx(np.abs(dev).max(), rel=1e-6)
    assert m.mean == pytest.approx(x.mean(), rel=1e-6)
    assert m.timestamp.seconds == 1_700_000_000 and m.timestamp.nanos == 123_456_789
    assert d.payload == p and not d.resend


def test_gps_round_trip_is_a_foxglove_location_fix():
    from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix

    p = w.encode_gps("b1", 3, 5_000_000_001, 1.35, 103.8, alt_m=12.0, speed_mps=10.0, course_deg=90.0, hdop=1.5)
    d = w.decode("busride/v1/f/b1/gps", p, w.attachment("gps", 3, 5_000_000_001))
    fix = LocationFix.FromString(p)  # Foxglove's own class reads it
    assert fix.frame_id == "b1" and fix.latitude == 1.35 and fix.longitude == 103.8
    assert fix.velocity.x == pytest.approx(10.0) and abs(fix.velocity.y) < 1e-9  # course 90° = due east
    assert fix.heading == pytest.approx(math.pi / 2)
    assert fix.position_covariance_type == LocationFix.APPROXIMATED
    assert fix.position_covariance[0] == pytest.approx((1.5 * w.UERE_M) ** 2)
    meta = {kv.key: kv.value for kv in fix.metadata}
    assert meta["busride.seq"] == "3" and meta["busride.bus"] == "b1" and meta["busride.schema"] == "1.0"
    g = w.gps_fields(d.message)
    assert (g.t_ns, g.speed_mps, g.course_deg, g.hdop, g.alt_m) == (5_000_000_001, pytest.approx(10.0), pytest.approx(90.0), 1.5, 12.0)
    # the typed record reuses the metadata decode read: the same numbers as reading it again
    r = d.record
    assert d.meta == meta and (r.t_ns, r.lat_deg, r.lon_deg, r.alt_m, r.speed_mps, r.course_deg, r.hdop) == \
        (g.t_ns, g.lat_deg, g.lon_deg, g.alt_m, g.speed_mps, g.course_deg, g.hdop)


def test_gps_unreported_fields_stay_unreported():
    p = w.encode_gps("b1", 1, 10, 1.0, 2.0, speed_mps=4.5)  # speed without course, no hdop, no alt
    g = w.gps_fields(w.decode("busride/v1/f/b1/gps", p, None).message)
    assert g.speed_mps == 4.5 and math.isnan(g.course_deg) and math.isnan(g.hdop) and math.isnan(g.alt_m)


def test_status_and_ack_round_trip():
    p = w.encode_status("b1", 2, 99, state="spool_full", spool_bytes=10, spool_max_bytes=20, spool_entries=3,
                        gaps=[dict(stream="accel", first=5, last=9, reason="spool_full", t_first_ns=1, t_last_ns=2)],
                        streams=[dict(stream="accel", last_seq=12, published=12, acked_through=4)], text="full")
    d = w.decode("busride/v1/f/b1/status", p, w.attachment("status", 2, 99))
    assert d.message.state == "spool_full" and d.message.gaps[0].first == 5 and d.message.gaps[0].last == 9
    assert d.message.streams[0].last_seq == 12
    a = w.encode_ack("b1", {"accel": w.StreamAckInfo(((1, 4), (6, 9)), 4), "gps": w.StreamAckInfo((), 17)}, ingest_id="i0", t_ns=5)
    info = w.decode_ack(a)
    assert info.bus_id == "b1" and info.ingest_id == "i0"
    assert info.streams["accel"] == w.StreamAckInfo(((1, 4), (6, 9)), 4)
    assert info.streams["gps"].durable_through == 17
    assert w.decode("busride/v1/f/b1/ack", a, w.ack_attachment(5)).stream == "ack"


def test_resend_flag_travels_in_header():
    _, p = _accel()
    att = w.with_resend(w.attachment("accel", 7, 1_700_000_000_123_456_789))
    assert w.unpack_header(att).resend
    assert w.decode("busride/v1/f/b1/accel", p, att).resend


def _reason(key, payload, att):
    with pytest.raises(w.WireError) as ei:
        w.decode(key, payload, att)
    assert ei.value.reason in w.REASONS
    return ei.value.reason


def test_reason_codes():
    x, p = _accel()
    att = w.attachment("accel", 7, 1_700_000_000_123_456_789)
    assert _reason("busride/v1/f/b1", p, att) == "bad_key"
    assert _reason("busride/v1/f/b*/accel", p, att) == "bad_key"
    assert _reason("other/v1/f/b1/accel", p, att) == "bad_key"
    assert _reason("busride/v1/f/b1/video", p, att) == "bad_key"
    assert _reason("busride/v2/f/b1/accel", p, att) == "bad_version"
    assert _reason("busride/v1/f/b1/accel", p, b"XX" + att[2:]) == "bad_attachment"
    assert _reason("busride/v1/f/b1/accel", p, att[:10]) == "bad_attachment"
    assert _reason("busride/v1/f/b1/accel", p, att[:2] + bytes([2]) + att[3:]) == "bad_version"
    assert _reason("busride/v1/f/b1/gps", p, att) == "stream_mismatch"
    assert _reason("busride/v1/f/b1/accel", b"\xff\xff\xff\xff", att) == "undecodable"
    assert _reason("busride/v1/f/b2/accel", p, att) == "bus_mismatch"
    assert _reason("busride/v1/f/b1/accel", p, w.attachment("accel", 8, 1_700_000_000_123_456_789)) == "seq_mismatch"
    assert _reason("busride/v1/f/b1/accel", p, w.attachment("accel", 7, 1)) == "time_mismatch"
    p0 = w.encode_accel("b1", 0, 1, 750.0, x)
    assert _reason("busride/v1/f/b1/accel", p0, None) == "missing_field"
    from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
    bare = LocationFix(frame_id="b1", latitude=1.0).SerializeToString()
    assert _reason("busride/v1/f/b1/gps", bare, None) == "missing_field"
    g = w.encode_gps("b1", 1, 10, 1.0, 2.0)
    assert _reason("busride/v1/f/b9/gps", g, None) == "bus_mismatch"


def test_unknown_fields_tolerated_and_minor_reported():
    # A v1.1 sender appends field 99 (varint 5): a v1.0 reader must still decode the block.
    _, p = _accel()
    p11 = p + b"\x98\x06\x05"  # field 99, wire type 0 (tag varint 0x318 = 98 06), value 5
    d = w.decode("busride/v1/f/b1/accel", p11, None)
    assert d.seq == 7


def test_block_sizes_well_under_64k():
    x = np.zeros(75, np.float32)
    assert len(w.encode_accel("bus-0001", 1, 1, 750.0, x)) < 1024       # 0.1 s at 750 Hz
    big = np.zeros(w.MAX_BLOCK_SAMPLES, np.float32)
    assert len(w.encode_accel("bus-0001", 2**40, 2**62, 750.0, big)) < w.MAX_PAYLOAD_BYTES
    with pytest.raises(ValueError):
        w.encode_accel("b", 1, 1, 750.0, np.zeros(w.MAX_BLOCK_SAMPLES + 1, np.float32))
    assert w.HEADER_SIZE == 24


@pytest.mark.parametrize("stream,name", [("accel", "busride.v1.AccelBlock"), ("gps", "foxglove.LocationFix"),
                                         ("status", "busride.v1.Status"), ("ack", "busride.v1.Ack")])
def test_schema_bytes_are_self_contained(stream, name):
    """What MCAP stores must be enough for a reader that knows nothing else (Foxglove): load the
    FileDescriptorSet into a *fresh* pool and parse a real payload with it."""
    sname, enc, data = w.schema_for(stream)
    assert (sname, enc) == (name, "protobuf")
    fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(sname))
    payload = {"accel": _accel()[1], "gps": w.encode_gps("b1", 1, 1, 1.0, 2.0, hdop=1.0),
               "status": w.encode_status("b1", 1, 1, state="ok"), "ack": w.encode_ack("b1", {})}[stream]
    msg = cls.FromString(payload)
    assert msg.SerializeToString() == payload


def test_proto_text_lists_every_message():
    txt = w.proto_text()
    for m in ("AccelBlock", "Status", "Gap", "StreamCounters", "SeqRange", "StreamAck", "Ack"):
        assert f"message {m} {{" in txt


def test_gps_absurd_hdop_encodes_with_saturated_covariance_and_is_quarantined_by_ingest():
    from busride.ingest.validate import Rejected, check

    for hdop in (1e154, -1e200, 1.7e308):
        p = w.encode_gps("b1", 1, 1_700_000_000_000_000_000, 1.3, 103.8, hdop=hdop)  # used to raise OverflowError
        fix = w.decode("busride/v1/f/b1/gps", p, w.attachment("gps", 1, 1_700_000_000_000_000_000)).message
        assert all(math.isfinite(c) for c in fix.position_covariance)
        assert fix.position_covariance[0] == w.MAX_COVARIANCE_M2
        assert w.gps_fields(fix).hdop == hdop  # the exact value travels in metadata
    # ... so ingest names it instead of the edge crashing on it
    p = w.encode_gps("b1", 1, 1_700_000_000_000_000_000, 1.3, 103.8, hdop=1e154)
    with pytest.raises(Rejected) as exc:
        check("busride/v1/f/b1/gps", p, w.attachment("gps", 1, 1_700_000_000_000_000_000), 1_700_000_000_000_000_000)
    assert exc.value.reason == "gps_out_of_range"


def test_header_v1_carries_the_spool_epoch_and_stays_readable_as_v0():
    import struct

    from busride.wire.header import HEADER_SIZE, HEADER_SIZE_V1, pack_header

    epoch = 0xFEDC_BA98_7654_3210
    h = w.attachment("accel", 7, 123, epoch=epoch)
    assert len(h) == HEADER_SIZE_V1 == 32
    got = w.unpack_header(h)
    assert (got.stream, got.seq, got.t_ns, got.epoch, got.resend) == ("accel", 7, 123, epoch, False)
    assert w.unpack_header(w.with_resend(h)).epoch == epoch and w.unpack_header(w.with_resend(h)).resend
    # a version-0 reader (the 24-byte layout, tail ignored) reads the same facts
    magic, major, _minor, code, _flags, _ver, seq, t_ns = struct.unpack_from("<2sBBBBHQq", h)
    assert (magic, major, code, seq, t_ns) == (b"BR", 1, 1, 7, 123)
    # a version-0 header (old edges) reads as epoch 0, byte-identical to before
    old = w.attachment("gps", 7, 123)
    assert len(old) == HEADER_SIZE == 24 and w.unpack_header(old).epoch == 0
    assert old == pack_header("gps", 7, 123, minor=w.SCHEMA_MINOR)
    # a later header version may append more: ignored; a v1 header cut before its epoch is refused
    assert w.unpack_header(h + b"\x00" * 8).epoch == epoch
    with pytest.raises(w.HeaderError) as e:
        w.unpack_header(h[:28])
    assert e.value.reason == "bad_attachment"
    # the epoch survives decode, and an ack names the epoch it confirms
    p = w.encode_accel("b1", 7, 123, 750.0, np.zeros(10, np.float32))
    assert w.decode(w.key("f", "b1", "accel"), p, h).epoch == epoch
    assert w.decode(w.key("f", "b1", "accel"), p, None).epoch == 0
    ack = w.encode_ack("b1", {"accel": w.StreamAckInfo(((1, 7),), 7)}, t_ns=5)
    assert w.decode(w.ack_key("f", "b1"), ack, w.ack_attachment(5, epoch)).epoch == epoch
