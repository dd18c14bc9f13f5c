{
  "x-busride": "JSON is a subset of YAML: this file is valid for `docker compose` and parsed with json by tests/test_compose.py (no YAML dependency). Guide: docs/deploy.md.",
  "name": "busride",
  "services": {
    "router": {
      "image": "eclipse/zenoh:1.10.2",
      "init": true,
      "command": [
        "--config",
        "/etc/zenoh/zenohd.json5"
      ],
      "volumes": [
        "./deploy/zenohd.json5:/etc/zenoh/zenohd.json5:ro"
      ],
      "ports": [
        "7447:7447"
      ],
      "restart": "unless-stopped"
    },
    "worker-even": {
      "image": "busride:latest",
      "build": {
        "context": "."
      },
      "command": [
        "run",
        "--config",
        "/etc/busride/worker-even.toml"
      ],
      "volumes": [
        "./deploy:/etc/busride:ro",
        "worker-even-data:/data"
      ],
      "depends_on": [
        "router"
      ],
      "stop_signal": "SIGTERM",
      "stop_grace_period": "60s",
      "restart": "unless-stopped",
      "healthcheck": {
        "test": [
          "CMD",
          "busride",
          "-q",
          "status",
          "--connect",
          "tcp/router:7447",
          "--worker",
          "worker-even",
          "--timeout",
          "3"
        ],
        "interval": "30s",
        "timeout": "10s",
        "retries": 3,
        "start_period": "30s"
      }
    },
    "worker-odd": {
      "image": "busride:latest",
      "build": {
        "context": "."
      },
      "command": [
        "run",
        "--config",
        "/etc/busride/worker-odd.toml"
      ],
      "volumes": [
        "./deploy:/etc/busride:ro",
        "worker-odd-data:/data"
      ],
      "depends_on": [
        "router"
      ],
      "stop_signal": "SIGTERM",
      "stop_grace_period": "60s",
      "restart": "unless-stopped",
      "healthcheck": {
        "test": [
          "CMD",
          "busride",
          "-q",
          "status",
          "--connect",
          "tcp/router:7447",
          "--worker",
          "worker-odd",
          "--timeout",
          "3"
        ],
        "interval": "30s",
        "timeout": "10s",
        "retries": 3,
        "start_period": "30s"
      }
    },
    "aggregator": {
      "image": "busride:latest",
      "build": {
        "context": "."
      },
      "command": [
        "run",
        "--config",
        "/etc/busride/aggregator.toml"
      ],
      "volumes": [
        "./deploy:/etc/busride:ro",
        "store:/data/store",
        "map:/data/map"
      ],
      "depends_on": [
        "router"
      ],
      "stop_signal": "SIGTERM",
      "stop_grace_period": "60s",
      "restart": "unless-stopped",
      "healthcheck": {
        "test": [
          "CMD",
          "busride",
          "-q",
          "status",
          "--connect",
          "tcp/router:7447",
          "--worker",
          "aggregator",
          "--timeout",
          "3"
        ],
        "interval": "30s",
        "timeout": "10s",
        "retries": 3,
        "start_period": "30s"
      }
    },
    "fleet": {
      "image": "busride:latest",
      "build": {
        "context": "."
      },
      "command": [
        "fleet",
        "--connect",
        "tcp/router:7447",
        "--buses",
        "20",
        "--duration",
        "3600",
        "--time-scale",
        "1",
        "--seed",
        "1",
        "--network",
        "/etc/busride/network/serangoon_gardens_roads_overpass_2019-06-23.json",
        "--fleet",
        "sim",
        "--start",
        "now",
        "--spool",
        "/data/spool",
        "--truth",
        "/data/truth"
      ],
      "volumes": [
        "./deploy:/etc/busride:ro",
        "fleet-spool:/data/spool",
        "truth:/data/truth"
      ],
      "depends_on": [
        "router"
      ],
      "stop_signal": "SIGTERM",
      "stop_grace_period": "60s",
      "profiles": [
        "sim"
      ]
    },
    "priorities": {
      "image": "busride:latest",
      "build": {
        "context": "."
      },
      "command": [
        "export",
        "priorities",
        "--store",
        "/data/store/segments.sqlite",
        "--format",
        "csv",
        "--out",
        "/data/map/priorities.csv"
      ],
      "volumes": [
        "./deploy:/etc/busride:ro",
        "store:/data/store",
        "map:/data/map"
      ],
      "depends_on": [
        "router"
      ],
      "stop_signal": "SIGTERM",
      "stop_grace_period": "60s",
      "profiles": [
        "tools"
      ]
    }
  },
  "volumes": {
    "worker-even-data": {},
    "worker-odd-data": {},
    "store": {},
    "map": {},
    "fleet-spool": {},
    "truth": {}
  }
}
