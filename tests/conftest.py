"""Shared test fixtures. Tests never read the workspace's shared data folder: fixtures live in tests/fixtures/."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = Path(__file__).resolve().parent / "fixtures"


@pytest.fixture
def fixtures() -> Path:
    return FIXTURES


def free_tcp_port() -> int:
    """A loopback TCP port nobody listens on now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def tcp_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_tcp_port()}"


def run_cli(*args: str, check: bool = False, timeout: float = 300, input: str | None = None, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run ``busride ARGS`` as a real process (the way a user does)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run([sys.executable, "-m", "busride", *args], capture_output=True, text=True, timeout=timeout, input=input, env=env, cwd=cwd)
    if check and proc.returncode != 0:
        raise AssertionError(f"busride {' '.join(args)} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


@pytest.fixture
def cli():
    return run_cli
