"""Smoke end to end: the whole default stack (every service its own process, lockstep, rtf max) takes off,
looks around, flies at least one navigation goal, hits the mission's time limit, flies home and lands."""

from __future__ import annotations

import pytest

from .e2e_run import explore

# ~100 s of wall time (stack start-up ~35 s, then ~35 s of sim time at 0.3-1.5x real time): slow, but it is the
# one end-to-end check of the whole chain short enough for every run of the suite.
pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.mark.timeout(420)
def test_e2e_smoke_takeoff_goal_time_limit_land(tmp_path):
    run = explore(tmp_path, map_name="map1", algorithm="target", sets=("mission.time_limit=20",),
                  timeout=300)
    assert run.report is not None, run.explain()
    print(run.summary())
    r = run.report
    assert r["mission_phase"] == "Landed", run.explain()
    assert r["landed"], run.explain()
    assert "time limit" in (r["end_reason"] or ""), run.explain()
    assert not r["mission_success"], "a mission cut by its time limit is not a success"
    assert run.collisions == 0, run.explain()
    flight = run.log("flight")
    assert "-> FlyingToDestination" in flight, run.explain()  # a navigation goal was flown
    assert "-> Landed" in flight, run.explain()
    assert run.coverage > 0.05, run.explain()  # the look-around and one goal map part of the building
    assert run.rc == 1  # explore: exit 0 only for a completed mission
