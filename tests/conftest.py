"""Shared test helpers: free ports, a stack config on its own port, process clean-up."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def endpoint_overrides(port: int) -> list[str]:
    ep = f'["tcp/127.0.0.1:{port}"]'
    return [f"zenoh.router_listen={ep}", f"zenoh.connect={ep}"]


@pytest.fixture
def port() -> int:
    return free_port()


def quadscout_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "quadscout.cli", *args]


def run_quadscout(*args: str, timeout: float = 30.0) -> subprocess.CompletedProcess:
    return subprocess.run(quadscout_cmd(*args), cwd=REPO, capture_output=True, text=True, timeout=timeout)
