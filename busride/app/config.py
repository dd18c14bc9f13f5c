"""The TOML configuration of `busride run` (production): one documented file, validated up front.

Every key has a default suited to one machine; an unknown key or a wrong type is a `UserError`
naming the key, so a typo never silently falls back to a default. Reference: docs/deploy.md.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from busride import wire
from busride.core.csvinput import DEFAULT_SURVEY_SE
from busride.core.errors import UserError
from busride.wire.keys import DEFAULT_FLEET
from busride.ingest.zconf import check_endpoint


@dataclass
class ZenohSection:
    mode: str = "client"                      # "client" (connect to routers) or "peer"
    connect: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    listen: list[str] = field(default_factory=list)
    config: str = ""                          # a Zenoh JSON5 config applied first (like --zenoh-config)
    certs: str = ""                           # mutual TLS: certs/ca.pem, certs/<identity>.pem, certs/<identity>-key.pem
    identity: str = ""                        # this process's certificate CN (default: the worker name)


@dataclass
class FleetSection:
    name: str = DEFAULT_FLEET                 # fleet key chunk: busride/v1/<name>/... (as the CLI's --fleet)
    # Key expressions this worker takes (e.g. ["busride/v1/sg/$*0/**", "busride/v1/sg/$*5/**"] for
    # buses whose id ends in 0 or 5); empty = the whole fleet.
    shard: list[str] = field(default_factory=list)


@dataclass
class IngestSection:
    enabled: bool = True
    archive_dir: str = "data/archive"
    state_dir: str = "data/state"
    rotate_s: float = 3600.0                  # start a new MCAP file after this many seconds
    rotate_mb: float = 256.0                  # ... or once it reaches this size
    flush_s: float = 0.5                      # durable flush + acks to the buses this often
    gap_timeout_s: float = 60.0               # a seq hole unfilled this long becomes a gap
    start_hold_s: float = 2.0                 # hold a never-seen stream this long to start at its lowest seq
    max_past_s: float = 30 * 86400.0          # reject bus event times older than this vs the ingest clock
    max_future_s: float = 300.0               # ... or further ahead than this
    roster: str = ""                          # ROSTER.toml: only its buses get stream state/acks/gaps (docs/ingest.md)
    max_message_bytes: int = 256 * 1024       # refuse larger payloads before decoding ('oversized')


@dataclass
class PipelineSection:
    enabled: bool = True
    network: str = ""                         # NET file from `busride network build`
    store: str = "data/segments.sqlite"
    calibration: list[str] = field(default_factory=list)   # CalibrationTable JSON files (per bus type)
    default_bus_type: str = "default"         # calibration table used for buses of unknown type
    publish_passes: bool = False              # scale-out: send passes to the aggregator over Zenoh
    replay_on_start: bool = True              # rebuild per-bus state from this worker's archive at start
    resend_s: float = 5.0                     # re-send pass batches the aggregator has not confirmed
    final_confirm_s: float = 15.0             # at shutdown, wait this long for the last confirmations
    estimator: str = "reconstruction"         # IRI per pass: "reconstruction" or "ratio" (docs/estimators.md)
    sensor_noise_m_s2: float = 0.02           # seat sensor's white-noise RMS (the reconstruction's band and σ)
    seat_ahead_m: float = 0.0                 # the sensor's distance ahead of the rear axle (0: over it)
    wheelbase_m: float = 0.0                  # the buses' wheelbase (needed when seat_ahead_m > 0)


@dataclass
class AggregatorSection:
    enabled: bool = False                     # subscribe to workers' passes and keep the one map
    store: str = "data/segments.sqlite"
    network: str = ""                         # NET file for the map's geometry (default: [pipeline] network)
    min_passes: int = 3                       # usable passes before a segment counts as measured
    workers: list[str] = field(default_factory=list)  # the only workers whose pass batches are stored (empty = any)
    # Serve the live map over HTTP (docs/map.md), e.g. "127.0.0.1:8080"; "" = off. Loopback only
    # unless http_allow_remote (read-only data, but the whole fleet's).
    http: str = ""
    http_allow_remote: bool = False
    # Fleet cross-calibration (per-bus gains, drift alarms, docs/calibration.md) every this many
    # seconds of wall clock; 0 = off (`busride calibrate fleet --store DB` on demand).
    fleet_gains_s: float = 600.0
    fleet_bootstrap: int = 200               # segment-bootstrap resamples of each bus's gain interval
    # A profiler survey (CSV segment_id,iri_m_per_km) that anchors each group of buses driving its
    # segments, instead of the group's median bus (docs/calibration.md); "" = none.
    fleet_survey: str = ""
    fleet_survey_se: float = DEFAULT_SURVEY_SE   # the survey's relative SE per segment


@dataclass
class MapSection:
    out_dir: str = "data/map"
    every_s: float = 60.0                     # regenerate GeoJSON/HTML this often (0 = only at exit)
    serve_queryable: bool = True              # answer busride/v1/map/** queries
    classes: str = "lta"                      # class scheme of the map and exports: "lta" (IRI) or "table9" (BRI)
    store: str = ""                           # a map-only process: the postgresql:// URL it reads (docs/deploy.md)


@dataclass
class StatusSection:
    every_s: float = 30.0                     # log counters this often
    serve_queryable: bool = True              # answer busride/v1/status/<worker>


@dataclass
class RunConfig:
    worker: str = "worker-1"
    zenoh: ZenohSection = field(default_factory=ZenohSection)
    fleet: FleetSection = field(default_factory=FleetSection)
    ingest: IngestSection = field(default_factory=IngestSection)
    pipeline: PipelineSection = field(default_factory=PipelineSection)
    aggregator: AggregatorSection = field(default_factory=AggregatorSection)
    map: MapSection = field(default_factory=MapSection)
    status: StatusSection = field(default_factory=StatusSection)
    base_dir: Path = Path(".")                # relative paths resolve against the config file's folder

    def path(self, value: str) -> Path:
        p = Path(value)
        return p if p.is_absolute() else (self.base_dir / p)

    def store_spec(self, value: str) -> str | Path:
        """A ``store`` setting: a postgresql:// URL as written, else a path (relative to the config)."""
        from busride.storage.segments import is_database_url

        return value if is_database_url(value) else self.path(value)


def _build(cls: type, data: dict[str, Any], where: str) -> Any:
    known = {f.name: f for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key not in known or key == "base_dir":
            raise UserError(f"{where}: unknown key '{key}' (known: {', '.join(k for k in known if k != 'base_dir')})")
        default = known[key].default_factory() if callable(known[key].default_factory) else known[key].default  # type: ignore[misc]
        if hasattr(default, "__dataclass_fields__"):
            if not isinstance(value, dict):
                raise UserError(f"{where}: [{key}] must be a table")
            kwargs[key] = _build(type(default), value, f"{where} [{key}]")
            continue
        expected = type(default)
        if expected is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, expected) or (expected is not bool and isinstance(value, bool)):
            raise UserError(f"{where}: '{key}' must be {expected.__name__}, got {type(value).__name__} {value!r}")
        if expected is list and not all(isinstance(v, str) for v in value):
            raise UserError(f"{where}: '{key}' must be a list of strings")
        kwargs[key] = value
    return cls(**kwargs)


def estimator_settings_problem(estimator: object, noise_m_s2: object, seat_ahead_m: object, wheelbase_m: object,
                               names: dict[str, str] | None = None) -> str | None:
    """What is wrong with a pipeline's estimator settings (None: nothing). One rule for `busride run`'s
    ``[pipeline]`` and `busride replay --pipeline`'s options; ``names`` maps the setting names of the
    message (``seat_ahead_m`` …) to the caller's spelling (``--seat-ahead-m`` …)."""
    from busride.pipeline.science.estimators import ESTIMATORS

    n = {"estimator": "estimator", "sensor_noise_m_s2": "sensor_noise_m_s2", "seat_ahead_m": "seat_ahead_m",
         "wheelbase_m": "wheelbase_m", **(names or {})}
    if estimator not in ESTIMATORS:
        return f"{n['estimator']} must be one of {', '.join(map(repr, ESTIMATORS))}, got {estimator!r}"
    sa, wb = seat_ahead_m, wheelbase_m
    if not (isinstance(sa, (int, float)) and isinstance(wb, (int, float)) and 0 <= wb < 30 and 0 <= sa <= 0.4 * wb
            and (sa == 0 or wb > 0)):
        return (f"{n['seat_ahead_m']} must be from 0 to 0.4 × {n['wheelbase_m']} (m; a seat nearer mid-wheelbase cannot "
                f"be inverted) and {n['wheelbase_m']} from 0 to 30 m, got {sa!r} and {wb!r}")
    if not (isinstance(noise_m_s2, (int, float)) and 0 <= noise_m_s2 < 10):
        return f"{n['sensor_noise_m_s2']} must be a number in m/s² from 0 to 10, got {noise_m_s2!r}"
    return None


def load_config(path: str | Path, store: str | None = None) -> RunConfig:
    """The config at ``path``; ``store`` (``busride run --store``) replaces both ``store`` settings."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"config file not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: not valid TOML: {str(exc).splitlines()[0]}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot read config ({getattr(exc, 'strerror', None) or exc})") from None
    cfg = _build(RunConfig, data, str(path))
    cfg.base_dir = path.resolve().parent
    if store:
        cfg.pipeline.store = cfg.aggregator.store = store
    _check_stores(cfg, path)
    if cfg.zenoh.mode not in ("client", "peer"):
        raise UserError(f"{path} [zenoh]: mode must be 'client' or 'peer', got {cfg.zenoh.mode!r}")
    problem = estimator_settings_problem(cfg.pipeline.estimator, cfg.pipeline.sensor_noise_m_s2, cfg.pipeline.seat_ahead_m,
                                         cfg.pipeline.wheelbase_m)
    if problem:
        raise UserError(f"{path} [pipeline]: {problem}")
    if not (cfg.ingest.enabled or cfg.pipeline.enabled or cfg.aggregator.enabled or cfg.map.store):
        raise UserError(f"{path}: nothing to run: enable at least one of [ingest], [pipeline], [aggregator], "
                        "or give [map] store")
    if cfg.pipeline.enabled and not cfg.ingest.enabled:
        raise UserError(f"{path}: [pipeline] runs behind [ingest] in the same process; enable [ingest]")
    if cfg.pipeline.enabled and not cfg.pipeline.network:
        raise UserError(f"{path} [pipeline]: 'network' (a NET file from `busride network build`) is required")
    if cfg.aggregator.enabled and not (cfg.aggregator.network or cfg.pipeline.network):
        raise UserError(f"{path} [aggregator]: 'network' (the NET file the workers use) is required for the map")
    if cfg.aggregator.enabled and cfg.pipeline.enabled and not cfg.pipeline.publish_passes and not _is_db(cfg.pipeline.store):
        raise UserError(f"{path}: with [aggregator] in the same process set [pipeline] publish_passes = true "
                        "(one writer per segment store: local passes go through the aggregator too)")
    try:
        wire.check_chunk(cfg.worker, "worker")
        wire.check_chunk(cfg.fleet.name, "[fleet] name")
        for w in cfg.aggregator.workers:
            wire.check_chunk(w, "[aggregator] workers entry")
    except ValueError as exc:
        raise UserError(f"{path}: {exc}") from None
    for section, keys in (("ingest", ("rotate_s", "rotate_mb", "flush_s", "gap_timeout_s", "max_past_s", "max_future_s")),
                          ("pipeline", ("resend_s",)), ("map", ()), ("status", ())):
        for k in keys:
            v = getattr(getattr(cfg, section), k)
            if not v > 0:
                raise UserError(f"{path} [{section}]: '{k}' must be positive, got {v}")
    if cfg.ingest.max_message_bytes < 1024:
        raise UserError(f"{path} [ingest]: 'max_message_bytes' must be at least 1024, got {cfg.ingest.max_message_bytes}")
    for section, k in (("map", "every_s"), ("status", "every_s"), ("pipeline", "final_confirm_s"), ("ingest", "start_hold_s")):
        v = getattr(getattr(cfg, section), k)
        if v < 0:
            raise UserError(f"{path} [{section}]: '{k}' must be >= 0, got {v}")
    if cfg.map.classes not in ("lta", "table9"):
        raise UserError(f"{path} [map]: 'classes' must be 'lta' or 'table9', got {cfg.map.classes!r}")
    if cfg.aggregator.http:
        from busride.app.mapserver import parse_bind
        if not cfg.aggregator.enabled and not cfg.map.store and (not cfg.pipeline.enabled or cfg.pipeline.publish_passes or not cfg.pipeline.store):
            raise UserError(f"{path} [aggregator]: 'http' serves the map's store, which this process does not keep "
                            "(enable [aggregator], or run the pipeline with its own store)")
        try:
            parse_bind(cfg.aggregator.http, cfg.aggregator.http_allow_remote)
        except UserError as exc:
            raise UserError(f"{path} [aggregator]: http {str(exc).split(': ', 1)[1]}") from None
    if not (cfg.aggregator.fleet_gains_s >= 0) or cfg.aggregator.fleet_bootstrap < 0:
        raise UserError(f"{path} [aggregator]: 'fleet_gains_s' and 'fleet_bootstrap' must be ≥ 0")
    if not (0 <= cfg.aggregator.fleet_survey_se < 1):
        raise UserError(f"{path} [aggregator]: 'fleet_survey_se' is a relative SE, 0 ≤ F < 1, got {cfg.aggregator.fleet_survey_se}")
    if cfg.aggregator.fleet_survey:
        from busride.core.csvinput import read_survey
        try:   # a bad survey stops the start, naming its file and line
            read_survey(str(cfg.path(cfg.aggregator.fleet_survey)))
        except UserError as exc:
            raise UserError(f"{path} [aggregator]: fleet_survey: {exc}") from None
    if cfg.aggregator.min_passes < 1:
        raise UserError(f"{path} [aggregator]: 'min_passes' must be at least 1, got {cfg.aggregator.min_passes}")
    for i, ke in enumerate(cfg.fleet.shard):
        if not ke.startswith(f"busride/v1/{cfg.fleet.name}/"):
            raise UserError(f"{path} [fleet]: shard[{i}] {ke!r} must start with busride/v1/{cfg.fleet.name}/ (the fleet's key space)")
        try:
            import zenoh
            zenoh.KeyExpr(ke)
        except Exception as exc:
            raise UserError(f"{path} [fleet]: shard[{i}] {ke!r} is not a Zenoh key expression ({str(exc).splitlines()[0]})") from None
    for i, ep in enumerate(cfg.zenoh.connect + cfg.zenoh.listen):
        try:
            check_endpoint(ep)
        except UserError as exc:
            raise UserError(f"{path} [zenoh]: {exc}") from None
    if not cfg.zenoh.connect and not cfg.zenoh.listen:
        raise UserError(f"{path} [zenoh]: give 'connect' (routers) or 'listen' endpoints")
    try:
        zenoh_security(cfg, check_files=False)  # the files are checked where they are used (run, run --check)
    except UserError as exc:
        raise UserError(f"{path} [zenoh]: {str(exc).replace('--zenoh-config', 'config').replace('--certs', 'certs').replace('--identity', 'identity')}") from None
    return cfg


def zenoh_security(cfg: RunConfig, check_files: bool = True):
    """[zenoh] config/certs/identity as the `ZenohSecurity` every session of this process uses
    (paths relative to the config file; the identity defaults to the worker name, which is also
    the name the router's roster gives this process)."""
    from busride.core.zenoh_config import security_from

    z = cfg.zenoh
    return security_from(str(cfg.path(z.config)) if z.config else None, str(cfg.path(z.certs)) if z.certs else None,
                         (z.identity or cfg.worker) if z.certs else None, check_files)
def _is_db(value: str) -> bool:
    from busride.storage.segments import is_database_url

    return is_database_url(value)


def _check_stores(cfg: RunConfig, path: Path) -> None:
    """PostgreSQL is the shared store: workers write it directly, so the pass-batch hop (publish_passes,
    [aggregator]) is for SQLite only; a password never sits in the config (docs/deploy.md)."""
    from busride.storage.segments import StoreError
    from busride.storage.segments.open import check_url

    if cfg.map.store and (cfg.pipeline.enabled or cfg.aggregator.enabled or not _is_db(cfg.map.store)):
        raise UserError(f"{path} [map]: 'store' is for a map-only process reading a PostgreSQL store (a postgresql:// "
                        "URL, with [pipeline] and [aggregator] disabled)")
    for section in ("pipeline", "aggregator", "map"):
        value = getattr(cfg, section).store
        if _is_db(value):
            try:
                check_url(value)
            except StoreError as exc:
                raise UserError(f"{path} [{section}] store: {exc}") from None
    if cfg.pipeline.enabled and cfg.pipeline.publish_passes and _is_db(cfg.pipeline.store):
        raise UserError(f"{path} [pipeline]: publish_passes is for an SQLite store; with a PostgreSQL store every worker "
                        "writes its passes straight into the database (remove publish_passes)")
    if cfg.aggregator.enabled and _is_db(cfg.aggregator.store):
        raise UserError(f"{path} [aggregator]: not needed with a PostgreSQL store (the workers write the database and "
                        "its aggregates directly); disable [aggregator]")
