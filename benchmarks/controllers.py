"""Cost of the controllers' steps: `python benchmarks/controllers.py [--n N]`.

Prints a table (median and p95 over 5 repeats of N calls, µs per call) for FlightController (pose + scan +
velocity + step, 1081 beams), FlightController with a 3-waypoint goal, WallFollower.step, OpeningExplorer's
first step (with an opening selection), detect_openings, the stopping-distance limit, and Mission.step.
Scans are ray-cast from a two-room world (14 × 8 m, a door, 6 walls).
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

from quadscout.common import protocol as fi
from quadscout.common.protocol import Goal, MissionOrder, VelocityRequest
from quadscout.services.flight.controller import FlightController
from quadscout.services.flight.safety import limit_velocity
from quadscout.services.mission.mission import Mission
from quadscout.services.navigation.opening import OpeningExplorer, detect_openings
from quadscout.services.navigation.params import OpeningParams, WallParams
from quadscout.services.navigation.wall import WallFollower

# the reactive-navigation tests' hand-made LIDAR (1081 beams, 270°)
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "navigation"))
from test_navigation_wall_world import ANGLES, scan_of  # noqa: E402

WALLS = np.array(
    [[0, 0, 14, 0], [14, 0, 14, 8], [14, 8, 0, 8], [0, 8, 0, 0], [7, 0, 7, 3], [7, 4.5, 7, 8]], dtype=float
)




def timeit(f, n):
    reps = []
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(n):
            f()
        reps.append((time.perf_counter() - t) / n * 1e6)
    return float(np.median(reps)), float(np.percentile(reps, 95))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=2000)
    n = ap.parse_args().n
    pose = (3.0, 3.0, 0.2)
    scan = scan_of(WALLS, pose)
    clock = [0.0]

    def navigating() -> FlightController:
        """A FlightController told to take off, then to navigate."""
        c = FlightController()
        c.on_mission_command(MissionOrder("takeoff", 1))
        c.on_mission_command(MissionOrder("navigate", 2))
        return c

    def sense(c: FlightController) -> float:
        """The clock 20 ms on; c given the pose (static) and the scan at that time. Returns the time (s)."""
        clock[0] += 0.02
        t = clock[0]
        c.on_pose(t, 3.0, 3.0, 0.5, 0.2)
        c.on_scan(scan, ANGLES, stamp=t)
        return t

    fc = navigating()

    def flight_velocity():
        t = sense(fc)
        fc.on_velocity(VelocityRequest(0.5, 0.0, yaw_rate=0.1), t)
        fc.step(t)

    fc2 = navigating()

    def flight_goal():
        t = sense(fc2)
        if fc2.state == fi.HOVERING:
            fc2.on_goal(Goal(((5.0, 3.0), (5.0, 6.0), (2.0, 6.0)), goal_id=int(t * 50)))
        fc2.step(t)
        assert fc2.armed

    wf = WallFollower(WallParams(stuck_window=1e5, time_limit=1e7))  # never ends during the benchmark

    def wall():
        clock[0] += 0.02
        wf.step(clock[0], (3.0 + 0.01 * (clock[0] % 10), 3.0, 0.2), scan, ANGLES)

    op = OpeningParams()
    m = Mission()
    fstat = fc.step(clock[0] + 0.02)[2]
    rows = [
        ("FlightController: pose + scan + velocity + step", timeit(flight_velocity, n)),
        ("FlightController: goal, correcting heading (static pose)", timeit(flight_goal, n)),
        ("WallFollower.step", timeit(wall, n)),
        (
            "OpeningExplorer first step (opening selection)",
            timeit(lambda: OpeningExplorer(op).step(0.0, pose, scan, ANGLES), n),
        ),
        ("detect_openings", timeit(lambda: detect_openings(scan, ANGLES, pose, op), n)),
        (
            "limit_velocity (stopping distance)",
            timeit(lambda: limit_velocity(0.8, 0.2, scan, ANGLES, 1.5, 0.25, 0.3, 0.2), n),
        ),
        ("Mission.step", timeit(lambda: m.step(fstat.stamp, {"done": False}, fstat), n)),
    ]
    print(f"machine: {platform.machine()}, Python {platform.python_version()}, numpy {np.__version__}, n={n}")
    print(f"| {'operation':<55} | median µs | p95 µs |")
    print(f"|{'-' * 57}|-----------|--------|")
    for name, (med, p95) in rows:
        print(f"| {name:<55} | {med:9.1f} | {p95:6.1f} |")


if __name__ == "__main__":
    main()
