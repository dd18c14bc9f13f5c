"""The TOML configuration of `busride run` (production): one documented file, validated up front.

Every key has a default suited to one machine; an unknown key or a wrong type is a `UserError`
naming the key, so a typo never silently falls back to a default. Reference: docs/deploy.md.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from busride.errors import UserError


@dataclass
class ZenohSection:
    mode: str = "client"                      # "client" (connect to routers) or "peer"
    connect: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    listen: list[str] = field(default_factory=list)


@dataclass
class FleetSection:
    name: str = "demo"                        # fleet key chunk: busride/v1/<name>/...
    # Key expressions this worker takes (e.g. ["busride/v1/sg/$*0/**", "busride/v1/sg/$*5/**"] for
    # buses whose id ends in 0 or 5); empty = the whole fleet.
    shard: list[str] = field(default_factory=list)


@dataclass
class IngestSection:
    enabled: bool = True
    archive_dir: str = "data/archive"
    state_dir: str = "data/state"
    rotate_s: float = 3600.0
    rotate_mb: float = 256.0
    max_clock_skew_s: float = 86400.0         # accept bus timestamps within ± this of the ingest clock


@dataclass
class PipelineSection:
    enabled: bool = True
    network: str = ""                         # NET file from `busride network build`
    store: str = "data/segments.sqlite"
    calibration: list[str] = field(default_factory=list)   # CalibrationTable JSON files (per bus type)
    default_bus_type: str = "bus"
    publish_passes: bool = False              # scale-out: send passes to the aggregator over Zenoh


@dataclass
class AggregatorSection:
    enabled: bool = False                     # subscribe to workers' passes and keep the one map
    store: str = "data/segments.sqlite"


@dataclass
class MapSection:
    out_dir: str = "data/map"
    every_s: float = 60.0                     # regenerate GeoJSON/HTML this often (0 = only at exit)
    serve_queryable: bool = True              # answer busride/v1/map/** queries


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


def load_config(path: str | Path) -> RunConfig:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"config file not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: not valid TOML: {exc}") from None
    cfg = _build(RunConfig, data, str(path))
    cfg.base_dir = path.resolve().parent
    if cfg.zenoh.mode not in ("client", "peer"):
        raise UserError(f"{path} [zenoh]: mode must be 'client' or 'peer', got {cfg.zenoh.mode!r}")
    if not (cfg.ingest.enabled or cfg.pipeline.enabled or cfg.aggregator.enabled):
        raise UserError(f"{path}: nothing to run: enable at least one of [ingest], [pipeline], [aggregator]")
    if cfg.pipeline.enabled and not cfg.ingest.enabled:
        raise UserError(f"{path}: [pipeline] runs behind [ingest] in the same process; enable [ingest]")
    if cfg.pipeline.enabled and not cfg.pipeline.network:
        raise UserError(f"{path} [pipeline]: 'network' (a NET file from `busride network build`) is required")
    return cfg
