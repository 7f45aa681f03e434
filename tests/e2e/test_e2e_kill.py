"""Issue 18's must-shows end to end: any one service SIGKILLed mid-mission, the supervisor restarts it, and the
mission still completes (>= 95 % coverage, 0 collisions, landed at home); a SIGKILL of explore still leaves a
report; clients without the right credential cannot command the vehicle; a zlib bomb is counted, not inflated.

Each run is a whole `quadscout explore` on map1 (target, start 0, seed 0), ~2-4 min of wall time here. The
default suite runs one kill (flight, with the hostile client and the zlib bomb in the same run), the operator's
landing and the SIGKILL of explore (both short); `python -m pytest -m kill` runs the kill of every service.
docs/benchmarks.md has the table.
"""

from __future__ import annotations

import subprocess
import time
import zlib

import msgpack
import numpy as np
import pytest
import zenoh

from quadscout.common import access
from quadscout.common import messages as M
from quadscout.common.bus import zenoh_config
from quadscout.common.config import ZenohParams

from ..conftest import REPO, quadscout_cmd
from .faults import SERVICES, FaultRun, rss_mb

pytestmark = [pytest.mark.integration, pytest.mark.slow]

KILL_AT = 50.0  # s of sim time (the issue's), mid-exploration on map1


def _client(run: FaultRun, role: str | None) -> zenoh.Session:
    cred = str(access.find_credential(run.endpoint, role)) if role else ""
    return zenoh.open(zenoh_config(ZenohParams(connect=[run.endpoint]), mode="client", credential=cred))


def hostile(run: FaultRun) -> None:
    """cmd/arm false and mission/command land (seq 10^9) from a client with no credential (refused at the door)
    and from the reader and navigation credentials (denied by the router: not their keys)."""
    arm, enc_arm = M.encode(M.ArmCommand(M.Header(run.stamp, 1, "world"), False))
    land, enc_land = M.encode(M.MissionCommand(M.Header(run.stamp, 1, "world"), "land", 10**9))
    try:
        _client(run, None)
        run.errors.append("an unauthenticated client was admitted")
    except zenoh.ZError:
        run.events.append(f"t={run.stamp:.2f}: unauthenticated client refused")
    for role in (access.READER, "navigation"):
        s = _client(run, role)
        for _ in range(5):
            s.put("quadscout/uav1/cmd/arm", arm, encoding=zenoh.Encoding(enc_arm))
            s.put("quadscout/uav1/mission/command", land, encoding=zenoh.Encoding(enc_land))
        time.sleep(0.3)
        s.close()
        run.events.append(f"t={run.stamp:.2f}: {role}: 5 x cmd/arm false and land seq 1e9 sent")


def bomb_payload() -> bytes:
    """A map/grid message whose zlib data inflates to 1 GiB (in ~1 MB), declaring a 400 x 400 grid."""
    c = zlib.compressobj(9)
    zero = bytes(2**20)
    data = b"".join(c.compress(zero) for _ in range(1024)) + c.flush()
    wire = M.to_dict(M.OccupancyGrid(M.Header(0.0, 1, "world"), 0.05, 0.0, 0.0, np.zeros((2, 2), np.int8)))
    wire["data"] = {"dtype": "|i1", "shape": [400, 400], "data": data, "zlib": True}
    return msgpack.packb(wire, use_bin_type=True)


def bombs(payload: bytes):
    """Three zlib bombs on map/grid, with the mapper's own credential (a mapper gone wrong: the only client
    allowed to publish the key); RSS of every service before and after."""
    def action(run: FaultRun) -> None:
        pids = run.living_pids()  # the restarted flight's pid, not the killed one's
        run.rss_before = {s: rss_mb(p) for s, p in pids.items()}
        s = _client(run, "mapper")
        for _ in range(3):
            # BLOCK: a put's default (DROP) lost one of the three on a loaded machine, and the count came out 2
            s.put("quadscout/uav1/map/grid", payload, encoding=zenoh.Encoding(M.OccupancyGrid.ENCODING),
                  congestion_control=zenoh.CongestionControl.BLOCK)
        time.sleep(3.0)
        run.rss_after = {s: rss_mb(p) for s, p in pids.items()}
        s.close()
        run.events.append(f"t={run.stamp:.2f}: 3 zlib bombs of {len(payload)} bytes (1 GiB inflated) on map/grid")
    return action


def decode_errors(run: FaultRun, service: str) -> int:
    hb = run.heartbeats.get(service)
    return int(hb.decode_errors.get("quadscout/uav1/map/grid", 0)) if hb else 0


@pytest.mark.timeout(2400)
def test_a_killed_flight_resumes_and_hostile_clients_and_bombs_change_nothing(tmp_path) -> None:
    run = FaultRun(tmp_path)
    # the bombs after the kill: sending 3 MB through the router blocks this harness for seconds of sim time
    # (the stack flies on meanwhile), which would make the kill late
    run.at(30.0, "hostile clients", hostile).kill("flight", KILL_AT).at(KILL_AT + 5.0, "zlib bombs",
                                                                       bombs(bomb_payload()))
    run.at(KILL_AT + 30.0, "bomb counts", lambda r: r.events.append(
        f"decode errors on map/grid: navigation {decode_errors(r, 'navigation')}, metrics {decode_errors(r, 'metrics')}"))
    run.run()
    print(run.summary(), run.events)
    run.assert_completed()
    kill = next(e for e in run.events if "SIGKILL flight" in e)
    assert abs(float(kill.split(":")[0][2:]) - KILL_AT) < 1.0, run.explain()  # at the sim time it was meant for
    flight = run.log("flight")
    assert "resumed after a restart" in flight and "-> Landed" in flight, run.explain()
    assert "GroundAtRest" not in flight.split("resumed after a restart", 1)[1].split("\n", 1)[0], run.explain()
    assert "unauthenticated client refused" in " ".join(run.events), run.explain()
    grown = {s: run.rss_after[s] - run.rss_before[s] for s in run.rss_before if s in run.rss_after}
    # every service measured, none grown by 50 MB (NaN, a service gone meanwhile, fails too)
    assert len(grown) == len(SERVICES) and all(g < 50.0 for g in grown.values()), \
        f"RSS growth (MB) after the bombs: {grown}\n{run.explain()}"
    counted = [e for e in run.events if e.startswith("decode errors")]
    assert counted and "navigation 3" in counted[0] and "metrics 3" in counted[0], run.explain()


@pytest.mark.timeout(1200)
def test_the_operator_credential_can_land_the_vehicle(tmp_path) -> None:
    """The other side of the hostile test: the one credential allowed beside the mission does have effect."""
    def operator_lands(run: FaultRun) -> None:
        seq = run.latest["flight/status"].mission_seq + 1  # the next command number: neither old nor far ahead
        out = subprocess.run(quadscout_cmd("pub", "mission/command", f'{{"command": "land", "seq": {seq}}}',
                                           "--connect", run.endpoint), cwd=REPO, capture_output=True, text=True,
                             timeout=60)
        run.events.append(f"t={run.stamp:.2f}: quadscout pub land seq {seq}: rc {out.returncode} "
                          f"{out.stdout.strip()} {out.stderr.strip()[-300:]}")

    run = FaultRun(tmp_path, sets=("mission.time_limit=60",)).at(15.0, "operator lands", operator_lands)
    run.run()
    print(run.summary())
    r = run.report
    assert r is not None and r["landed"] and r["mission_phase"] == "Landed", run.explain()
    assert "unexpectedly" in (r["end_reason"] or ""), run.explain()  # not the mission's own landing
    assert not r["mission_success"] and run.rc == 1, run.explain()
    assert "-> Landed" in run.log("flight") and "mission command land" in run.log("flight"), run.explain()


@pytest.mark.timeout(1200)
def test_a_sigkill_of_explore_still_leaves_a_report_marked_incomplete(tmp_path) -> None:
    def kill_explore(run: FaultRun) -> None:
        run.proc.send_signal(9)
        run.events.append(f"t={run.stamp:.2f}: SIGKILL explore (pid {run.proc.pid})")

    run = FaultRun(tmp_path).at(25.0, "kill explore", kill_explore)
    run.run()
    r = run.report
    assert r is not None, run.explain()
    assert r["run"]["written_on"] == "partial" and r["run"]["complete"] is False, run.explain()
    assert r["coverage"]["final"] > 0.0 and r["run"]["last_truth_stamp"] >= 10.0, run.explain()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and _orphans(run):
        time.sleep(0.2)
    assert not _orphans(run), _orphans(run)


def _orphans(run: FaultRun) -> list[str]:
    out = subprocess.run(["ps", "-ewwo", "pid,args"], capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if "quadscout.services." in line and run.endpoint in line]


@pytest.mark.kill
@pytest.mark.timeout(2400)
@pytest.mark.parametrize("service", SERVICES)
def test_any_one_service_killed_mid_mission_completes_it(tmp_path, service) -> None:
    run = FaultRun(tmp_path).kill(service, KILL_AT).run()
    print(f"{service}: {run.summary()} {run.events}")
    run.assert_completed()
    assert f"{service} restarted" in (run.out / "stack.log").read_text(), run.explain()
