"""`quadscout experiment` on the local pool with real missions (sweeps/smoke.toml: two short map1 missions):
Ctrl-C and --resume, and a mission whose process is killed mid-run."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from quadscout import experiment
from quadscout.results import read_csv

from .sweep_helpers import SMOKE, SMOKE_RUNS, flight_of, load_json, mission_processes, reproducible

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.mark.timeout(900)
def test_resume_after_ctrl_c_flies_only_the_missing_missions(smoke_local) -> None:
    s = smoke_local
    first = s.first.stdout
    assert s.first.returncode == 130, first
    assert "interrupted with 1 of 2 missions done; 1 left" in first and "--resume" in first, first
    assert s.after_interrupt == [SMOKE_RUNS[0]], "the interrupted mission left a run folder"
    assert s.leftover == [], f"processes of the interrupted mission still alive: {s.leftover}"
    assert not list(s.work.glob("*/run")), "the interrupted mission's working folder was left behind"

    resumed = s.resumed.stdout + s.resumed.stderr
    assert s.resumed.returncode == 0, resumed
    assert "2 missions (1 from an earlier sweep, 1 to fly)" in resumed, resumed
    assert f"{SMOKE_RUNS[0]}: ended without success (from an earlier sweep)" in resumed
    assert resumed.count("ended without success") == 2
    # the first mission was not flown again: its folder is the first sweep's, byte for byte
    assert (s.out / "runs" / SMOKE_RUNS[0] / "mission.json").read_bytes() == s.seed0_record
    sessions = {load_json(s.out / "runs" / r / "mission.json")["session"] for r in SMOKE_RUNS}
    assert len(sessions) == 2
    rows = read_csv(s.out / "results.csv")
    assert [(r["seed"], r["status"], r["attempts"]) for r in rows] == [("0", "ended", "1"), ("1", "ended", "1")]
    assert all(float(r["d"]) > 1.0 for r in rows), "the missions did not fly"
    header = (s.out / "results.csv").read_text().splitlines()[:7]
    assert header[0].startswith("# sweep: sweeps/smoke.toml (sha256 ") and header[1].endswith("--resume")
    md = (s.out / "results.md").read_text()
    assert "| target | 2/2 |" in md and "missions | 2 of 2: 0 completed, 2 ended, 0 failed" in md


@pytest.mark.timeout(900)
def test_a_killed_mission_is_retried_and_one_that_keeps_dying_is_listed_as_failed(tmp_path: Path, smoke_local,
                                                                                   capsys) -> None:
    """Seed 0's first attempt is killed (SIGKILL) in flight: it flies again and completes, the same flight as
    the unkilled one. Every attempt of seed 1 is killed: with its one retry spent it is failed, with why."""
    out, work = tmp_path / "out", tmp_path / "work"
    killed: list[str] = []
    stop = threading.Event()

    def killer() -> None:
        seen = set()
        while not stop.is_set():
            for folder in work.glob("*"):
                pid_file = folder / "explore.pid"
                if folder in seen or not pid_file.exists():
                    continue
                seed0 = folder.name.startswith(SMOKE_RUNS[0])
                if seed0 and any(f.name.startswith(SMOKE_RUNS[0]) for f in seen):
                    continue  # seed 0's retry flies undisturbed
                log = folder / "run" / "stack.log"
                # seed 0: once it is exploring (mid-flight); seed 1: as soon as its stack is starting
                ready = "-> Exploring" in log.read_text(errors="replace") if seed0 and log.exists() else not seed0
                if ready:
                    os.kill(int(pid_file.read_text()), signal.SIGKILL)
                    killed.append(folder.name)
                    seen.add(folder)
            time.sleep(0.1)

    t = threading.Thread(target=killer, daemon=True)
    t.start()
    try:
        rc = experiment.main(["--sweep", str(SMOKE), "--out", str(out), "--jobs", "1", "--work-dir", str(work),
                              "--retries", "1"])
    finally:
        stop.set()
        t.join(5)
    printed = capsys.readouterr().out
    assert rc == 1, printed
    assert sum(k.startswith(SMOKE_RUNS[0]) for k in killed) == 1 and sum(
        k.startswith(SMOKE_RUNS[1]) for k in killed) == 2, killed
    rows = {r["seed"]: r for r in read_csv(out / "results.csv")}
    assert (rows["0"]["status"], rows["0"]["attempts"]) == ("ended", "2")
    assert (rows["1"]["status"], rows["1"]["attempts"]) == ("failed", "2")
    assert rows["1"]["reason"] == "explore was killed by SIGKILL"
    record = load_json(out / "runs" / SMOKE_RUNS[1] / "mission.json")
    assert [a["reason"] for a in record["attempts"]] == ["explore was killed by SIGKILL"] * 2
    md = (out / "results.md").read_text()
    assert f"- runs/{SMOKE_RUNS[1]}: failed after 2 attempts: explore was killed by SIGKILL" in md
    assert "| target | 1/2 |" in md  # the failed one is not in the statistics
    assert f"{SMOKE_RUNS[1]}: FAILED after 2 attempts: explore was killed by SIGKILL" in printed
    # the retried mission flew the same flight as the one nobody killed
    reproducible(out / "runs" / SMOKE_RUNS[0])
    reproducible(smoke_local.out / "runs" / SMOKE_RUNS[0])
    retried = load_json(out / "runs" / SMOKE_RUNS[0] / "report.json")
    reference = load_json(smoke_local.out / "runs" / SMOKE_RUNS[0] / "report.json")
    assert flight_of(retried) == flight_of(reference)
    assert mission_processes(str(work)) == [], "a killed mission left processes behind"
    assert json.loads((out / "runs" / SMOKE_RUNS[0] / "mission.json").read_text())["attempts"][0]["exit"] == -9
