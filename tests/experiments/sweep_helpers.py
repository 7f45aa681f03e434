"""Helpers of the sweep tests."""

from __future__ import annotations

import json
from pathlib import Path

from ..conftest import REPO

SMOKE = REPO / "sweeps" / "smoke.toml"
SMOKE_RUNS = ("map1-target-s0-seed0", "map1-target-s0-seed1")


def mission_processes(marker: str) -> list[int]:
    """pids of the live processes whose command line mentions `marker` (a mission's working folder)."""
    pids = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            cmd = (p / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (p / "stat").read_text().split(") ", 1)[1][0]
        except OSError:
            continue
        if marker in cmd and state != "Z":
            pids.append(int(p.name))
    return pids




def load_json(path: Path) -> dict:
    return json.loads(path.read_text())


# report.json keys that differ between two flights of the same mission: where and how fast it ran
VOLATILE = {("run",), ("params", "out_dir"), ("config", "metrics", "out_dir"), ("config", "zenoh", "connect"),
            ("config", "zenoh", "router_listen"), ("config", "stack", "vehicle"), ("config", "stack", "state_dir"),
            ("config", "zenoh", "credentials")}


def flight_of(report: dict) -> dict:
    """A report without what says where and how fast the mission ran: what the same seed must repeat."""
    def strip(node, path=()):
        if not isinstance(node, dict):
            return node
        return {k: strip(v, (*path, k)) for k, v in node.items() if (*path, k) not in VOLATILE}
    return strip(report)


def reproducible(folder: Path) -> None:
    """Fails, saying so, when the stack itself logged that it could not keep the run reproducible (a message
    handled after its node passed its release): then no comparison of two flights means anything."""
    log = (folder / "stack.log").read_text(errors="replace")
    bad = [ln for ln in log.splitlines() if "no longer reproducible" in ln]
    assert not bad, f"{folder.name}: the stack logged that this run is not reproducible: {bad[0]}"
