"""The same seed flies the same way: two whole-stack runs (separate processes, lockstep, rtf max)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from ..conftest import REPO, endpoint_overrides, free_port

pytestmark = pytest.mark.integration


def explore(out, seed: int, *extra: str) -> tuple[int, np.ndarray, dict]:
    sets = [*endpoint_overrides(free_port()), "mission.time_limit=12", f'stack.vehicle="rep{seed}x{free_port()}"']
    cmd = [sys.executable, "-m", "quadscout.cli", "explore", "--map", "map1", "--seed", str(seed), "--out",
           str(out), "--quiet", "--timeout", "400", *extra]
    for s in sets:
        cmd += ["--set", s]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=500)
    traj = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1, ndmin=2)
    return proc.returncode, traj, json.loads((out / "report.json").read_text())


def test_same_seed_same_flight(tmp_path) -> None:
    code_a, a, rep_a = explore(tmp_path / "a", 3, "--record")
    code_b, b, rep_b = explore(tmp_path / "b", seed=3)
    assert rep_a["landed"] and rep_b["landed"], (rep_a["end_reason"], rep_b["end_reason"])
    assert len(a) > 100
    assert a.shape == b.shape and np.array_equal(a, b), "two runs with seed 3 flew differently"
    assert rep_a["d"] == rep_b["d"] and rep_a["t"] == rep_b["t"]
    assert rep_a["coverage"]["final"] == rep_b["coverage"]["final"]
    assert code_a == code_b
    # no node handled a message after passing its release (the runtime logs each such topic once)
    for run in ("a", "b"):
        for log in (tmp_path / run / "logs").glob("*.log"):
            assert "no longer reproducible" not in log.read_text(), log
    # --record wrote every message of the run into an MCAP file that mcap's own reader opens
    from mcap.reader import make_reader

    with open(tmp_path / "a" / "run.mcap", "rb") as fh:
        topics = {ch.topic for _, ch, _ in make_reader(fh).iter_messages()}
    assert any(t.endswith("/sensor/scan") for t in topics) and any(t.endswith("/mission/status") for t in topics)
