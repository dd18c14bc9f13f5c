"""The `busride run` TOML loader: a full config lands where it should; every mistake is one clear
line naming the file, the section and the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from busride.app.config import RunConfig, load_config
from busride.core.errors import UserError

ROOT = Path(__file__).resolve().parents[2]

MINIMAL = '''
[zenoh]
connect = ["tcp/127.0.0.1:7447"]
[pipeline]
network = "city.net"
'''


def _write(tmp_path: Path, text: str, name: str = "busride.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _error(tmp_path: Path, text: str) -> str:
    p = _write(tmp_path, text)
    with pytest.raises(UserError) as ei:
        load_config(p)
    msg = str(ei.value)
    assert "\n" not in msg, f"not one line: {msg!r}"
    assert str(p) in msg, f"the file is not named: {msg!r}"
    return msg


def test_full_config_values_and_relative_paths(tmp_path):
    p = _write(tmp_path, '''
worker = "w7"
[zenoh]
mode = "peer"
connect = ["tcp/127.0.0.1:7447"]
listen = ["tcp/127.0.0.1:7448"]
[fleet]
name = "sg"
shard = ["busride/v1/sg/$*0/**", "busride/v1/sg/$*5/**"]
[ingest]
archive_dir = "arch"
state_dir = "/abs/state"
rotate_s = 600
rotate_mb = 64.5
flush_s = 0.25
max_past_s = 1e9
[pipeline]
network = "net/city.net"
store = "seg.sqlite"
calibration = ["cal/a.json", "cal/b.json"]
default_bus_type = "single-decker"
publish_passes = true
[aggregator]
enabled = true
min_passes = 5
[map]
out_dir = "map"
every_s = 0
[status]
every_s = 5
serve_queryable = false
''')
    cfg = load_config(p)
    assert isinstance(cfg, RunConfig)
    assert cfg.worker == "w7" and cfg.zenoh.mode == "peer" and cfg.zenoh.listen == ["tcp/127.0.0.1:7448"]
    assert cfg.fleet.shard == ["busride/v1/sg/$*0/**", "busride/v1/sg/$*5/**"]
    assert cfg.ingest.rotate_s == 600.0 and isinstance(cfg.ingest.rotate_s, float)  # TOML int accepted for a float
    assert cfg.ingest.rotate_mb == 64.5 and cfg.ingest.max_past_s == 1e9
    assert cfg.pipeline.calibration == ["cal/a.json", "cal/b.json"] and cfg.pipeline.publish_passes is True
    assert cfg.aggregator.min_passes == 5 and cfg.map.every_s == 0.0 and cfg.status.serve_queryable is False
    # relative paths resolve against the config file's folder, absolute ones stay
    assert cfg.path(cfg.ingest.archive_dir) == tmp_path / "arch"
    assert cfg.path(cfg.pipeline.network) == tmp_path / "net" / "city.net"
    assert cfg.path(cfg.ingest.state_dir) == Path("/abs/state")
    # defaults where nothing was said
    assert cfg.ingest.enabled is True and cfg.ingest.gap_timeout_s == 60.0 and cfg.pipeline.replay_on_start is True


def test_minimal_config_gets_documented_defaults(tmp_path):
    cfg = load_config(_write(tmp_path, MINIMAL))
    assert cfg.worker == "worker-1" and cfg.fleet.name == "sim" and cfg.fleet.shard == []
    assert cfg.zenoh.mode == "client" and not cfg.aggregator.enabled and cfg.map.every_s == 60.0
    assert cfg.pipeline.estimator == "reconstruction" and cfg.pipeline.sensor_noise_m_s2 == 0.02   # docs/estimators.md
    ratio = load_config(_write(tmp_path, MINIMAL + 'estimator = "ratio"\nsensor_noise_m_s2 = 0.05\n'))
    assert (ratio.pipeline.estimator, ratio.pipeline.sensor_noise_m_s2) == ("ratio", 0.05)
    assert (cfg.pipeline.seat_ahead_m, cfg.pipeline.wheelbase_m) == (0.0, 0.0)   # the seat over the rear axle
    seat = load_config(_write(tmp_path, MINIMAL + 'seat_ahead_m = 1.0\nwheelbase_m = 5.9\n'))
    assert (seat.pipeline.seat_ahead_m, seat.pipeline.wheelbase_m) == (1.0, 5.9)


@pytest.mark.parametrize("text, needles", [
    # unknown keys: top level, in a section, a section that does not exist
    ('wroker = "x"\n' + MINIMAL, ["unknown key 'wroker'", "known: worker"]),
    (MINIMAL + 'netwrok = "x"\n', ["[pipeline]", "unknown key 'netwrok'", "network"]),
    (MINIMAL + '[mapp]\nout_dir = "m"\n', ["unknown key 'mapp'"]),
    ('base_dir = "/"\n' + MINIMAL, ["unknown key 'base_dir'"]),
    # wrong types
    (MINIMAL + '[ingest]\nrotate_s = "1h"\n', ["[ingest]", "'rotate_s' must be float", "str '1h'"]),
    (MINIMAL + '[ingest]\nenabled = "yes"\n', ["'enabled' must be bool"]),
    (MINIMAL + '[aggregator]\nmin_passes = true\n', ["'min_passes' must be int", "bool True"]),
    (MINIMAL + '[aggregator]\nmin_passes = 2.5\n', ["'min_passes' must be int", "float 2.5"]),
    ('worker = 3\n' + MINIMAL, ["'worker' must be str", "int 3"]),
    (MINIMAL.replace('["tcp/127.0.0.1:7447"]', '"tcp/127.0.0.1:7447"'), ["[zenoh]", "'connect' must be list"]),
    (MINIMAL.replace('["tcp/127.0.0.1:7447"]', '[7447]'), ["[zenoh]", "'connect' must be a list of strings"]),
    ('zenoh = "tcp/127.0.0.1:7447"\n[pipeline]\nnetwork = "n"\n', ["[zenoh] must be a table"]),
    # missing network
    ('[zenoh]\nconnect = ["tcp/127.0.0.1:7447"]\n', ["[pipeline]", "'network'", "required"]),
    ('[zenoh]\nconnect = ["tcp/127.0.0.1:7447"]\n[ingest]\nenabled = false\n[pipeline]\nenabled = false\n[aggregator]\nenabled = true\n',
     ["[aggregator]", "'network'", "required"]),
    # nothing enabled / impossible combinations
    ('[zenoh]\nconnect = ["tcp/127.0.0.1:7447"]\n[ingest]\nenabled = false\n[pipeline]\nenabled = false\n', ["nothing to run"]),
    (MINIMAL + '[ingest]\nenabled = false\n', ["[pipeline] runs behind [ingest]"]),
    (MINIMAL + '[aggregator]\nenabled = true\n', ["publish_passes = true"]),
    # bad values
    (MINIMAL + '[zenoh]\n', ["not valid TOML"]),  # a table defined twice
    (MINIMAL.replace('[zenoh]', '[zenoh]\nmode = "router"'), ["[zenoh]", "mode must be 'client' or 'peer'", "'router'"]),
    (MINIMAL.replace('tcp/127.0.0.1:7447', '127.0.0.1:7447'), ["[zenoh]", "127.0.0.1:7447", "protocol/host:port"]),
    (MINIMAL.replace('connect = ["tcp/127.0.0.1:7447"]', 'connect = []'), ["[zenoh]", "'connect'", "'listen'"]),
    ('worker = "a/b"\n' + MINIMAL, ["worker", "a/b"]),
    (MINIMAL + '[fleet]\nname = "sg"\nshard = ["busride/v1/other/**"]\n', ["[fleet]", "shard[0]", "busride/v1/sg/"]),
    (MINIMAL + '[fleet]\nname = "sg"\nshard = ["busride/v1/sg/**/**"]\n', ["[fleet]", "shard[0]", "not a Zenoh key expression"]),
    (MINIMAL + '[ingest]\nflush_s = 0\n', ["[ingest]", "'flush_s' must be positive", "0.0"]),
    (MINIMAL + '[map]\nevery_s = -1\n', ["[map]", "'every_s' must be >= 0"]),
    (MINIMAL + '[aggregator]\nmin_passes = 0\n', ["'min_passes' must be at least 1"]),
    (MINIMAL + '[aggregator]\nfleet_survey = "nowhere.csv"\n', ["[aggregator]", "fleet_survey", "nowhere.csv: no such file"]),
    (MINIMAL + '[aggregator]\nfleet_survey_se = 1.5\n', ["[aggregator]", "'fleet_survey_se'", "1.5"]),
    (MINIMAL + 'estimator = "spectral"\n', ["[pipeline]", "estimator must be one of 'reconstruction', 'ratio'", "'spectral'"]),
    (MINIMAL + 'sensor_noise_m_s2 = -0.1\n', ["[pipeline]", "sensor_noise_m_s2", "-0.1"]),
    (MINIMAL + 'seat_ahead_m = 3.0\nwheelbase_m = 5.9\n', ["[pipeline]", "0.4 × wheelbase_m", "3.0"]),
    (MINIMAL + 'seat_ahead_m = 1.0\n', ["[pipeline]", "seat_ahead_m", "wheelbase_m"]),
])
def test_every_error_is_one_clear_line(tmp_path, text, needles):
    msg = _error(tmp_path, text)
    for n in needles:
        assert n in msg, f"{n!r} not in {msg!r}"


def test_bad_toml_says_where(tmp_path):
    msg = _error(tmp_path, '[zenoh]\nconnect = ["tcp/127.0.0.1:7447"\n[pipeline]\n')
    assert "not valid TOML" in msg and "line" in msg


def test_unreadable_and_missing_files(tmp_path):
    with pytest.raises(UserError, match=r"config file not found: .*nope\.toml"):
        load_config(tmp_path / "nope.toml")
    p = tmp_path / "bin.toml"
    p.write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(UserError) as ei:
        load_config(p)
    assert str(p) in str(ei.value) and "\n" not in str(ei.value)
    d = tmp_path / "adir.toml"
    d.mkdir()
    with pytest.raises(UserError) as ei:
        load_config(d)
    assert str(d) in str(ei.value)


def test_cli_prints_one_line_and_exits_2(tmp_path, cli):
    p = _write(tmp_path, MINIMAL + 'typo_key = 1\n')
    r = cli("run", "--config", str(p))
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("busride run: error:") and "typo_key" in lines[0], r.stderr
    # --check also loads the files the config names: a missing network file is one line too
    r = cli("run", "--config", str(_write(tmp_path, MINIMAL, "ok.toml")), "--check")
    assert r.returncode == 2 and "city.net: no such file" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_check_loads_network_and_calibration(tmp_path, cli):
    from busride.pipeline.science.calibration import PAPER_TABLE8

    PAPER_TABLE8.save(tmp_path / "cal.json")
    net = ROOT / "deploy" / "network" / "serangoon_gardens_roads_overpass_2019-06-23.json"
    p = _write(tmp_path, MINIMAL.replace("city.net", str(net)) + 'calibration = ["cal.json"]\n')
    r = cli("run", "--config", str(p), "--check")
    assert r.returncode == 0, r.stderr
    (tmp_path / "bad.json").write_text("{}")
    p = _write(tmp_path, MINIMAL.replace("city.net", str(net)) + 'calibration = ["bad.json"]\n', "bad.toml")
    r = cli("run", "--config", str(p), "--check")
    assert r.returncode == 2 and "not a calibration table" in r.stderr, r.stderr


def test_shipped_examples_parse():
    files = sorted((ROOT / "deploy").glob("*.toml"))
    assert len(files) >= 4
    for f in files:
        load_config(f)


def test_ingest_roster_and_message_limit(tmp_path):
    cfg = load_config(_write(tmp_path, MINIMAL + '[ingest]\nroster = "roster.toml"\nmax_message_bytes = 65536\n'))
    assert cfg.path(cfg.ingest.roster) == tmp_path / "roster.toml" and cfg.ingest.max_message_bytes == 65536
    assert load_config(_write(tmp_path, MINIMAL)).ingest.roster == ""
    assert "max_message_bytes" in _error(tmp_path, MINIMAL + "[ingest]\nmax_message_bytes = 10\n")
    (tmp_path / "roster.toml").write_text('fleet = "sim"\nbuses = ["b1", "b2"]\n')
    from busride.ingest.roster import roster_buses

    assert roster_buses(cfg.path(cfg.ingest.roster), cfg.fleet.name, "[ingest] roster") == {"b1", "b2"}
    with pytest.raises(UserError, match=r"\[ingest\] roster .*fleet 'sim'.*fleet 'sg'"):
        roster_buses(cfg.path(cfg.ingest.roster), "sg", "[ingest] roster")


PG = "postgresql://busride@db:5432/busride"


def test_postgresql_store_is_written_directly_no_pass_batch_hop(tmp_path):
    cfg = load_config(_write(tmp_path, MINIMAL.replace('network = "city.net"', f'network = "city.net"\nstore = "{PG}"')))
    assert cfg.store_spec(cfg.pipeline.store) == PG  # a URL is not a path relative to the config
    assert "publish_passes is for an SQLite store" in _error(tmp_path, MINIMAL + f'store = "{PG}"\npublish_passes = true\n')
    agg = f'[ingest]\nenabled = false\n[pipeline]\nenabled = false\n[aggregator]\nenabled = true\nnetwork = "n.net"\nstore = "{PG}"\n'
    assert "not needed with a PostgreSQL store" in _error(tmp_path, agg)


def test_store_override_and_password_refused(tmp_path):
    p = _write(tmp_path, MINIMAL)
    assert load_config(p, store=PG).pipeline.store == PG
    msg = _error(tmp_path, MINIMAL + 'store = "postgresql://busride:s3cret@db/busride"\n')
    assert "[pipeline] store" in msg and "PGPASSFILE" in msg and "s3cret" not in msg


def test_map_only_process_reads_a_postgresql_store(tmp_path):
    base = '[ingest]\nenabled = false\n[pipeline]\nenabled = false\n[map]\n'
    cfg = load_config(_write(tmp_path, base + f'store = "{PG}"\n'))
    assert cfg.map.store == PG
    assert "map-only process reading a PostgreSQL store" in _error(tmp_path, base + 'store = "data/segments.sqlite"\n')
    assert "nothing to run" in _error(tmp_path, base)
