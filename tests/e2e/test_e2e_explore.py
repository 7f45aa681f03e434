"""Issue 6's must-shows, end to end: real processes through `quadscout explore` (supervisor, every service
its own process, lockstep, rtf max), measured by the metrics service against ground truth.

- target explores every map from every start pose to >= 95 % of the reachable free space, without a
  collision, and lands (mission success);
- wall completes map1 and map2; opening completes map1 and ends cleanly (landed, a reason) on map2.

Each run takes several minutes of wall time (the stack runs at ~0.3-1x real time on 2 cores): all slow.
"""

from __future__ import annotations

import pytest

from .e2e_run import explore

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.matrix]

STARTS = {"map1": 3, "map1_obstacles": 3, "map2": 2, "map2_obstacles": 2}
WALL_TIMEOUT = 3000.0  # s per run


def explore_without_collision(tmp_path, **run_args):
    """`quadscout explore` with run_args (map_name, algorithm, start, timeout): the run, once it has left a
    report and flown without a collision."""
    run = explore(tmp_path, **run_args)
    assert run.report is not None, run.explain()
    print(run.summary())
    assert run.collisions == 0, run.explain()
    return run


def _target_cases():
    return [pytest.param(m, s, id=f"{m}-s{s}") for m, n in STARTS.items() for s in range(n)]


@pytest.mark.timeout(WALL_TIMEOUT + 200)
@pytest.mark.parametrize(("map_name", "start"), _target_cases())
def test_e2e_target_explores(tmp_path, map_name, start):
    run = explore_without_collision(tmp_path, map_name=map_name, algorithm="target", start=start, timeout=WALL_TIMEOUT)
    assert run.coverage >= 0.95, run.explain()
    assert run.report["landed"] and run.report["mission_phase"] == "Landed", run.explain()
    assert run.report["mission_success"], run.explain()


@pytest.mark.timeout(WALL_TIMEOUT + 200)
@pytest.mark.parametrize("map_name", ["map1", "map2"])
def test_e2e_wall_completes(tmp_path, map_name):
    run = explore_without_collision(tmp_path, map_name=map_name, algorithm="wall", timeout=WALL_TIMEOUT)
    assert "lap complete" in (run.report["end_reason"] or ""), run.explain()
    assert run.report["landed"] and run.report["mission_success"], run.explain()


@pytest.mark.timeout(WALL_TIMEOUT + 200)
def test_e2e_opening_completes_map1(tmp_path):
    run = explore_without_collision(tmp_path, map_name="map1", algorithm="opening", timeout=WALL_TIMEOUT)
    assert run.report["landed"] and run.report["mission_success"], run.explain()


@pytest.mark.timeout(WALL_TIMEOUT + 200)
def test_e2e_opening_ends_cleanly_on_map2(tmp_path):
    run = explore_without_collision(tmp_path, map_name="map2", algorithm="opening", timeout=WALL_TIMEOUT)
    assert run.report["landed"] and run.report["mission_phase"] == "Landed", run.explain()
    assert run.report["end_reason"], run.explain()  # it ended for a stated reason (done, stuck, time limit)
