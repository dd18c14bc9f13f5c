"""Encoding and decoding busride v1 messages (payload protobuf + attachment header).

`decode` checks *structure* only — the key parses, the header and payload agree, the payload is the
right protobuf — and raises `WireError` with a stable ``reason`` code. Whether the *values* are
plausible (NaN samples, absurd rates, timestamps outside a window) is ingest's validation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Iterable, Mapping

import numpy as np
from google.protobuf.message import DecodeError

from busride.core.errors import BusrideError
from busride.wire import keys as _keys
from busride.wire.records import AccelChunk, GpsFix, Record
from busride.wire.header import HEADER_SIZE, Header, HeaderError, pack_header, unpack_header
from busride.wire.schema import SCHEMA_MINOR, Ack, AccelBlock, Gap, LocationFix, SeqRange, Status, StreamAck, StreamCounters

#: Stable reason codes of WireError (ingest counts and quarantines by these; never rename one).
REASONS = (
    "bad_key",          # key is not busride/v1/<fleet>/<bus>/<stream> or has bad chunks
    "bad_version",      # another wire major (key chunk, attachment or gps metadata)
    "bad_attachment",   # attachment missing bytes / wrong magic / unknown stream code
    "stream_mismatch",  # attachment's stream differs from the key's
    "undecodable",      # payload is not the stream's protobuf message
    "missing_field",    # a required field is absent (seq 0, no busride.seq on a fix, ...)
    "bus_mismatch",     # bus in the payload differs from the key's bus
    "seq_mismatch",     # seq in the attachment differs from the payload's
    "time_mismatch",    # t_ns in the attachment differs from the payload's
)

#: A Zenoh message larger than this is split by the transport (and may stall a slow link);
#: an accel block must stay well under it.
MAX_PAYLOAD_BYTES = 64 * 1024
#: Largest block `encode_accel` accepts: 60 KB of float32 leaves room for the other fields.
MAX_BLOCK_SAMPLES = 15_000
#: User equivalent range error (1 σ, metres, per horizontal axis) turning HDOP into a covariance:
#: σ_E = σ_N = HDOP × UERE_M, σ_U = 2 σ_E (vertical DOP is typically about twice the horizontal).
UERE_M = 3.0

#: Largest position variance written (m²): a finite double with room for the ×4 vertical term.
MAX_COVARIANCE_M2 = 1e300
_MAX_SIGMA_M = 1e150

META_SEQ, META_BUS, META_SCHEMA, META_HDOP, META_SPEED = "busride.seq", "busride.bus", "busride.schema", "busride.hdop", "busride.speed"


class WireError(BusrideError, ValueError):
    """A message that is not structurally busride v1. ``reason`` is one of `REASONS`."""

    def __init__(self, reason: str, detail: str) -> None:
        assert reason in REASONS, reason
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class Decoded:
    """One received message, checked for structure. ``payload`` is the raw bytes (archive them as is)."""

    fleet: str
    bus: str
    stream: str
    seq: int          # 0 for ack
    t_ns: int         # event time (bus clock) of the first sample; ack: ingest clock
    message: Any      # the protobuf message (AccelBlock, LocationFix, Status, Ack)
    payload: bytes
    minor: int = 0    # schema minor version the sender spoke
    resend: bool = False  # the edge re-sent this from its spool (header flag)
    epoch: int = 0    # the sender's spool epoch (header; 0: none given)
    meta: dict[str, str] | None = field(default=None, compare=False, repr=False)  # gps: the LocationFix's metadata, read once

    @property
    def key(self) -> str:
        return _keys.key(self.fleet, self.bus, self.stream)

    @cached_property
    def record(self) -> Record | None:
        """The message as a typed record (`AccelChunk` with the samples as one float32 numpy array,
        or `GpsFix`), carrying its ``seq``; None for status and ack. Built once and kept: ingest's
        validation and the pipeline read the same array. (A cached property works on this frozen
        dataclass: it stores into the instance ``__dict__``, not through ``__setattr__``.)"""
        return to_record(self)


def _b(x: Any) -> bytes:
    """bytes from bytes/bytearray/memoryview or a zenoh.ZBytes (duck-typed: wire imports no zenoh)."""
    if isinstance(x, bytes):
        return x
    if hasattr(x, "to_bytes"):
        return x.to_bytes()
    return bytes(x)


def _ts(msg_ts, t_ns: int) -> None:
    msg_ts.seconds, msg_ts.nanos = divmod(int(t_ns), 1_000_000_000)


def _ts_ns(msg_ts) -> int:
    return msg_ts.seconds * 1_000_000_000 + msg_ts.nanos


# ---------------------------------------------------------------------------------------- encode

def encode_accel(bus_id: str, seq: int, t0_ns: int, rate_hz: float, samples: np.ndarray, *, sensor_id: str = "seat0",
                 axis: str = "z", gravity_included: bool = False) -> bytes:
    """Payload of one acceleration block: ``samples`` (m/s², vertical) uniformly at ``rate_hz`` from ``t0_ns``."""
    x = np.ascontiguousarray(samples, dtype=np.float32).ravel()
    if x.size == 0 or x.size > MAX_BLOCK_SAMPLES:
        raise ValueError(f"an accel block needs 1..{MAX_BLOCK_SAMPLES} samples, got {x.size}")
    x64 = x.astype(np.float64)
    mean = float(x64.mean())
    dev = x64 - mean
    m = AccelBlock(schema_minor=SCHEMA_MINOR, bus_id=bus_id, sensor_id=sensor_id, seq=int(seq), t0_ns=int(t0_ns),
                   rate_hz=float(rate_hz), axis=axis, gravity_included=bool(gravity_included), n=int(x.size),
                   mean=mean, rms=float(np.sqrt(np.mean(dev * dev))), peak=float(np.max(np.abs(dev))))
    _ts(m.timestamp, t0_ns)
    m.samples.extend(x.tolist())
    return m.SerializeToString()


def encode_gps(bus_id: str, seq: int, t_ns: int, lat_deg: float, lon_deg: float, *, alt_m: float = math.nan,
               speed_mps: float = math.nan, course_deg: float = math.nan, hdop: float = math.nan) -> bytes:
    """A ``foxglove.LocationFix``: frame_id = bus, timestamp = bus clock, velocity ENU from speed + course,
    heading = course (rad, clockwise from north), covariance from HDOP (see `UERE_M`).

    NaN means 'not reported': altitude NaN is written as NaN; no course -> no velocity/heading (the
    speed then travels in metadata ``busride.speed``); no HDOP -> covariance type UNKNOWN.
    """
    m = LocationFix(frame_id=bus_id, latitude=float(lat_deg), longitude=float(lon_deg), altitude=float(alt_m))
    _ts(m.timestamp, t_ns)
    meta = [(META_SEQ, str(int(seq))), (META_BUS, bus_id), (META_SCHEMA, f"{_keys.VERSION_CHUNK[1:]}.{SCHEMA_MINOR}")]
    if math.isfinite(course_deg):
        m.heading = math.radians(course_deg % 360.0)
    if math.isfinite(speed_mps):
        if math.isfinite(course_deg):
            c = math.radians(course_deg)
            m.velocity.x, m.velocity.y, m.velocity.z = speed_mps * math.sin(c), speed_mps * math.cos(c), 0.0
        else:
            meta.append((META_SPEED, repr(float(speed_mps))))
    if math.isfinite(hdop):
        # A garbage receiver value (1e154) must still encode — ingest quarantines it by its exact
        # metadata value (gps_out_of_range) — so the covariance saturates at MAX_COVARIANCE_M2
        # instead of overflowing; hdop itself travels unchanged in metadata.
        sigma = abs(hdop) * UERE_M
        s2 = sigma * sigma if sigma < _MAX_SIGMA_M else MAX_COVARIANCE_M2
        m.position_covariance.extend([s2, 0.0, 0.0, 0.0, s2, 0.0, 0.0, 0.0, 4.0 * s2])
        m.position_covariance_type = LocationFix.APPROXIMATED
        meta.append((META_HDOP, repr(float(hdop))))
    for k, v in meta:
        m.metadata.add(key=k, value=v)
    return m.SerializeToString()


def encode_status(bus_id: str, seq: int, t_ns: int, *, state: str, spool_bytes: int = 0, spool_max_bytes: int = 0,
                  spool_entries: int = 0, gaps: Iterable[Mapping[str, Any]] = (), streams: Iterable[Mapping[str, Any]] = (),
                  text: str = "", edge_version: str = "") -> bytes:
    """A ``busride.v1.Status``. ``gaps``: dicts with Gap fields (stream, first, last, reason, t_first_ns, ...);
    ``streams``: dicts with StreamCounters fields."""
    m = Status(schema_minor=SCHEMA_MINOR, bus_id=bus_id, seq=int(seq), t_ns=int(t_ns), state=state,
               spool_bytes=int(spool_bytes), spool_max_bytes=int(spool_max_bytes), spool_entries=int(spool_entries),
               text=text, edge_version=edge_version)
    _ts(m.timestamp, t_ns)
    for g in gaps:
        m.gaps.append(Gap(**g))
    for s in streams:
        m.streams.append(StreamCounters(**s))
    return m.SerializeToString()


@dataclass(frozen=True)
class StreamAckInfo:
    """Confirmation for one stream: inclusive seq ranges now durable, and a watermark."""

    durable: tuple[tuple[int, int], ...] = ()
    durable_through: int = 0  # every seq <= this is durable (or a gap ingest has recorded)


@dataclass(frozen=True)
class AckInfo:
    bus_id: str
    streams: dict[str, StreamAckInfo] = field(default_factory=dict)
    ingest_id: str = ""
    t_ns: int = 0


def encode_ack(bus_id: str, streams: Mapping[str, StreamAckInfo], *, ingest_id: str = "", t_ns: int = 0) -> bytes:
    """A ``busride.v1.Ack`` (ingest -> edge on ``…/<bus>/ack``)."""
    m = Ack(schema_minor=SCHEMA_MINOR, bus_id=bus_id, ingest_id=ingest_id, t_ns=int(t_ns))
    _ts(m.timestamp, t_ns)
    for name, info in streams.items():
        sa = StreamAck(stream=name, durable_through=int(info.durable_through))
        for first, last in info.durable:
            if last < first:
                raise ValueError(f"ack range {first}..{last} of {name} is reversed")
            sa.durable.append(SeqRange(first=int(first), last=int(last)))
        m.streams.append(sa)
    return m.SerializeToString()


def ack_attachment(t_ns: int = 0, epoch: int = 0) -> bytes:
    """The header of an ack; ``epoch``: the spool epoch whose seqs it confirms (0: epoch-less streams)."""
    return pack_header("ack", 0, t_ns, minor=SCHEMA_MINOR, epoch=epoch)


def decode_ack(payload: bytes) -> AckInfo:
    """Parse an Ack payload; raises WireError('undecodable') on garbage."""
    m = _parse(Ack, _b(payload), "ack")
    streams = {sa.stream: StreamAckInfo(tuple((r.first, r.last) for r in sa.durable), sa.durable_through) for sa in m.streams}
    return AckInfo(bus_id=m.bus_id, streams=streams, ingest_id=m.ingest_id, t_ns=m.t_ns)


def attachment(stream: str, seq: int, t_ns: int, *, resend: bool = False, epoch: int = 0) -> bytes:
    """The header to attach to a put of ``stream`` (see `busride.wire.header`); ``epoch``: the spool's."""
    return pack_header(stream, seq, t_ns, resend=resend, minor=SCHEMA_MINOR, epoch=epoch)


# ---------------------------------------------------------------------------------------- decode

def _parse(cls, payload: bytes, stream: str):
    try:
        return cls.FromString(payload)
    except (DecodeError, RuntimeError, ValueError) as exc:  # upb raises DecodeError; be generous
        raise WireError("undecodable", f"{stream} payload ({len(payload)} bytes) is not {cls.DESCRIPTOR.full_name}: {exc}") from None


def _meta(fix) -> dict[str, str]:
    return {kv.key: kv.value for kv in fix.metadata}


def decode(key: str, payload: bytes, attachment: bytes | None, header: Header | None = None) -> Decoded:
    """Check and parse one received sample. ``attachment`` None is allowed (facts then come from the
    payload); when present it must agree with the key and the payload. ``header``: the attachment
    already unpacked by the caller (`unpack_header(attachment)`; ingest reads it first for the
    stream's identity), so it is not unpacked twice."""
    try:
        fleet, bus, stream = _keys.parse_key(str(key))
    except _keys.VersionError as exc:
        raise WireError("bad_version", str(exc)) from None
    except _keys.BadKey as exc:
        raise WireError("bad_key", str(exc)) from None
    payload = _b(payload)
    hdr: Header | None = None
    if attachment is not None and header is not None:
        hdr = header
        if hdr.stream != stream:
            raise WireError("stream_mismatch", f"{key}: attachment says stream {hdr.stream!r}")
    elif attachment is not None:
        try:
            hdr = unpack_header(_b(attachment))
        except HeaderError as exc:
            raise WireError(exc.reason, f"{key}: {exc}") from None
        if hdr.stream != stream:
            raise WireError("stream_mismatch", f"{key}: attachment says stream {hdr.stream!r}")

    minor = 0
    meta: dict[str, str] | None = None
    if stream == "accel":
        m = _parse(AccelBlock, payload, stream)
        msg_bus, seq, t_ns, minor = m.bus_id, m.seq, m.t0_ns, m.schema_minor
    elif stream == "gps":
        m = _parse(LocationFix, payload, stream)
        meta = _meta(m)
        schema = meta.get(META_SCHEMA)
        if schema is None or META_SEQ not in meta:
            raise WireError("missing_field", f"{key}: LocationFix lacks metadata {META_SCHEMA!r}/{META_SEQ!r}")
        major, _, mnr = schema.partition(".")
        if major != _keys.VERSION_CHUNK[1:]:
            raise WireError("bad_version", f"{key}: LocationFix says busride schema {schema!r}")
        try:
            seq, minor = int(meta[META_SEQ]), int(mnr or 0)
        except ValueError:
            raise WireError("undecodable", f"{key}: metadata {META_SEQ}={meta[META_SEQ]!r} / schema {schema!r} not integers") from None
        msg_bus = meta.get(META_BUS, m.frame_id)
        if m.frame_id != msg_bus:
            raise WireError("bus_mismatch", f"{key}: frame_id {m.frame_id!r} but {META_BUS} {msg_bus!r}")
        t_ns = _ts_ns(m.timestamp)
    elif stream == "status":
        m = _parse(Status, payload, stream)
        msg_bus, seq, t_ns, minor = m.bus_id, m.seq, m.t_ns, m.schema_minor
    else:  # ack
        m = _parse(Ack, payload, stream)
        msg_bus, seq, t_ns, minor = m.bus_id, 0, m.t_ns, m.schema_minor

    if msg_bus != bus:
        raise WireError("bus_mismatch", f"{key}: payload is of bus {msg_bus!r}")
    if stream != "ack" and seq == 0:
        raise WireError("missing_field", f"{key}: seq is 0 (sequence numbers start at 1)")
    if hdr is not None:
        if hdr.seq != seq:
            raise WireError("seq_mismatch", f"{key}: attachment seq {hdr.seq} but payload seq {seq}")
        if hdr.t_ns != t_ns:
            raise WireError("time_mismatch", f"{key}: attachment t_ns {hdr.t_ns} but payload {t_ns}")
    return Decoded(fleet, bus, stream, int(seq), int(t_ns), m, payload, int(minor), bool(hdr and hdr.resend),
                   hdr.epoch if hdr is not None else 0, meta)


@dataclass(frozen=True)
class GpsFields:
    """The plain numbers of a LocationFix as busride wrote them (NaN = not reported)."""

    t_ns: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    speed_mps: float
    course_deg: float
    hdop: float


def gps_fields(fix, meta: dict[str, str] | None = None) -> GpsFields:
    """Undo `encode_gps`: speed = |velocity| (or metadata), course from heading, HDOP from metadata
    (or from the covariance via `UERE_M` if another writer left metadata out). ``meta``: the fix's
    metadata as a dict, if the caller has read it already (`decode` has)."""
    if meta is None:
        meta = _meta(fix)
    speed = math.hypot(fix.velocity.x, fix.velocity.y) if fix.HasField("velocity") else float(meta.get(META_SPEED, "nan"))
    course = math.degrees(fix.heading) if fix.HasField("heading") else math.nan
    if META_HDOP in meta:
        hdop = float(meta[META_HDOP])
    elif len(fix.position_covariance) == 9 and fix.position_covariance_type != LocationFix.UNKNOWN:
        hdop = math.sqrt(fix.position_covariance[0]) / UERE_M
    else:
        hdop = math.nan
    return GpsFields(_ts_ns(fix.timestamp), fix.latitude, fix.longitude, fix.altitude, speed, course, hdop)


def to_record(d: Decoded) -> Record | None:
    """`Decoded` -> `AccelChunk` / `GpsFix` (None for status and ack); prefer the cached ``d.record``."""
    m = d.message
    if d.stream == "accel":
        return AccelChunk(d.bus, m.t0_ns, m.rate_hz, accel_samples(m), m.gravity_included, m.sensor_id, d.seq)
    if d.stream == "gps":
        g = gps_fields(m, d.meta)
        return GpsFix(d.bus, g.t_ns, g.lat_deg, g.lon_deg, g.alt_m, g.speed_mps, g.course_deg, g.hdop, d.seq)
    return None


def accel_samples(block) -> np.ndarray:
    """The samples of an AccelBlock as float32 numpy (one copy)."""
    return np.asarray(block.samples, dtype=np.float32)


__all__ = [
    "REASONS", "MAX_PAYLOAD_BYTES", "MAX_BLOCK_SAMPLES", "UERE_M", "WireError", "Decoded", "StreamAckInfo", "AckInfo",
    "GpsFields", "encode_accel", "encode_gps", "encode_status", "encode_ack", "decode_ack", "decode", "attachment",
    "ack_attachment", "gps_fields", "accel_samples", "to_record", "HEADER_SIZE",
]
