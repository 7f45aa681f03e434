"""Issue 23 end to end: real processes through `quadscout explore` (every service its own process, lockstep).

- The drop test (default suite): the sim's rotors fail at 1 m (SimParams.motor_failure_at). The floor impact is
  a collision, the mission fails, and explore says so (exit code 1).
- The height matrix (`-m matrix`): every world in maps/, every start, the target and the wall follower (and the
  furniture worlds also at 1.2 m, where every desk is under the flight path): the altitude within RMSE 0.05 m
  and max 0.15 m of the truth, no floor impact above the safe landing speed, and every landing within 0.05 m
  of the floor when the motors are cut.
"""

from __future__ import annotations

import pytest

from quadscout.common.world import MAPS_DIR, load_world

from .e2e_run import explore

WALL_TIMEOUT = 3000.0  # s per matrix run


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_drop_from_one_metre_is_a_collision_and_a_failed_mission(tmp_path):
    run = explore(tmp_path, map_name="map1", algorithm="target", timeout=600.0,
                  sets=("sim.motor_failure_at=6.0", "vehicle.operating_altitude=1.0"))
    rep = run.report
    assert rep is not None, run.explain()
    impacts = [c for c in rep["collisions"]["events"] if c.get("floor_impact")]
    assert len(impacts) == 1 and impacts[0]["speed"] > 3.0, run.explain()
    assert rep["collisions"]["count"] >= 1
    assert rep["mission_success"] is False and any("floor impact" in f for f in rep["failures"]), rep["failures"]
    assert "on the ground unexpectedly" in (rep["end_reason"] or ""), rep["end_reason"]
    assert rep["landing"]["at_rest"] is True
    assert run.rc == 1 and "mission failed" in run.stdout and "floor impact" in run.stdout, run.stdout[-2000:]


FURNISHED = ("classroom", "canteen")


def _cases():
    out = []
    for path in sorted(MAPS_DIR.glob("*.toml")):
        world = load_world(path)
        for start in range(len(world.starts)):
            for algorithm in ("target", "wall"):
                out.append(pytest.param(world.name, algorithm, start, 0.6,
                                        id=f"{world.name}-{algorithm}-s{start}"))
                if world.name in FURNISHED:
                    out.append(pytest.param(world.name, algorithm, start, 1.2,
                                            id=f"{world.name}-{algorithm}-s{start}-1.2m"))
    return out


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.matrix
@pytest.mark.timeout(WALL_TIMEOUT + 200)
@pytest.mark.parametrize(("map_name", "algorithm", "start", "altitude"), _cases())
def test_e2e_height(tmp_path, map_name, algorithm, start, altitude):
    run = explore(tmp_path, map_name=map_name, algorithm=algorithm, start=start, timeout=WALL_TIMEOUT,
                  sets=(f"vehicle.operating_altitude={altitude}",))
    rep = run.report
    assert rep is not None, run.explain()
    est = rep["localisation"]["estimator"]
    land = rep["landing"]
    print(f"HEIGHT {map_name} {algorithm} s{start} {altitude} m: altitude RMSE {est['altitude_rmse_m']:.4f} max "
          f"{est['altitude_max_m']:.4f} m; floor impacts {rep['collisions']['floor_impacts']}; cut height "
          f"{land['cut_height_max_m']}; touchdown {land['touchdown_speed_max']}; {run.summary()}")
    assert est["altitude_rmse_m"] <= 0.05 and est["altitude_max_m"] <= 0.15, est
    assert rep["collisions"]["floor_impacts"] == 0, rep["collisions"]
    assert land["motor_cuts"] and land["cut_height_max_m"] <= 0.05, land
    assert rep["landed"], run.explain()
