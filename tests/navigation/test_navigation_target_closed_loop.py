"""Closed loop of the planner alone: a perfect 2D range sensor reveals a hand-made floor plan around the pose,
the navigator chooses goals, the vehicle is moved along the waypoints (checked against the walls), until done.

This tests the planner, not the flight: no dynamics, no noise. Pass: done is reported, >= 95 % of the free
space reachable from the start has been seen, the vehicle never came closer than 0.25 m to a wall.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage

from quadscout.common.grids import GridSpec
from quadscout.services.navigation import make_navigator
from quadscout.services.navigation.params import FrontierParams, TargetParams, TourParams
from quadscout.services.navigation.target import Decision

RES = 0.05


def floor_plan(kind: str) -> tuple[GridSpec, np.ndarray, tuple[float, float]]:
    """(spec, walls bool (h, w), start xy). Walls 0.1 m thick; doors 2 m wide."""
    if kind == "rooms":
        W, H = 24.0, 14.0
    else:
        W, H = 30.0, 16.0
    spec = GridSpec(-1.0, -1.0, RES, int((W + 2) / RES), int((H + 2) / RES))
    walls = np.zeros(spec.shape, dtype=bool)

    def box(x0, y0, x1, y1):
        ix0, iy0 = spec.world_to_cell(x0, y0)
        ix1, iy1 = spec.world_to_cell(x1, y1)
        walls[int(iy0) : int(iy1) + 1, int(ix0) : int(ix1) + 1] = True

    def hwall(y, x0, x1, doors=()):
        box(x0, y - 0.05, x1, y + 0.05)
        for dx0, dx1 in doors:
            ix0, _ = spec.world_to_cell(dx0, 0)
            ix1, _ = spec.world_to_cell(dx1, 0)
            _, iy0 = spec.world_to_cell(0, y - 0.1)
            _, iy1 = spec.world_to_cell(0, y + 0.1)
            walls[int(iy0) : int(iy1) + 1, int(ix0) : int(ix1)] = False

    def vwall(x, y0, y1, doors=()):
        box(x - 0.05, y0, x + 0.05, y1)
        for dy0, dy1 in doors:
            _, iy0 = spec.world_to_cell(0, dy0)
            _, iy1 = spec.world_to_cell(0, dy1)
            ix0, _ = spec.world_to_cell(x - 0.1, 0)
            ix1, _ = spec.world_to_cell(x + 0.1, 0)
            walls[int(iy0) : int(iy1), int(ix0) : int(ix1) + 1] = False

    hwall(0.0, 0.0, W)
    hwall(H, 0.0, W)
    vwall(0.0, 0.0, H)
    vwall(W, 0.0, H)
    if kind == "rooms":
        # a corridor along y = 6..8 with rooms above and below, one dead-end room, a pillar
        hwall(6.0, 0.0, W, doors=[(2.0, 4.5), (13.0, 15.5)])
        hwall(8.0, 0.0, W, doors=[(5.0, 7.5), (18.0, 20.5)])
        vwall(8.0, 0.0, 6.0)
        vwall(16.0, 8.0, H)
        box(19.0, 2.0, 20.0, 3.0)  # pillar
        start = (1.5, 7.0)
    else:
        # a map2-like plan: offices off a long corridor, obstacles in the hall
        hwall(5.0, 0.0, W, doors=[(2.0, 4.5), (10.0, 12.5), (20.0, 22.5)])
        hwall(8.0, 0.0, W, doors=[(6.0, 8.5), (16.0, 18.5), (26.0, 28.5)])
        for x in (7.5, 15.0, 22.5):
            vwall(x, 0.0, 5.0)
        for x in (10.0, 20.0):
            vwall(x, 8.0, H)
        box(4.0, 11.0, 5.0, 12.0)
        box(24.0, 12.0, 25.5, 12.8)
        start = (28.0, 6.5)
    return spec, walls, start


class PerfectSensor:
    """Reveals the floor plan within `max_range` of the pose, 0.5 degree rays, into an int8 occupancy grid."""

    def __init__(self, spec: GridSpec, walls: np.ndarray, max_range: float = 8.0) -> None:
        self.spec, self.walls, self.max_range = spec, walls, max_range
        self.occ = np.full(spec.shape, -1, dtype=np.int8)
        self.angles = np.linspace(-math.pi, math.pi, 720, endpoint=False)
        self.t = np.arange(0.0, max_range, RES / 2)

    def sense(self, x: float, y: float) -> None:
        xs = x + np.cos(self.angles)[:, None] * self.t[None, :]
        ys = y + np.sin(self.angles)[:, None] * self.t[None, :]
        ix, iy = self.spec.world_to_cell(xs, ys)
        inside = self.spec.contains(ix, iy)
        ix, iy = np.clip(ix, 0, self.spec.width - 1), np.clip(iy, 0, self.spec.height - 1)
        hit = self.walls[iy, ix] | ~inside
        first = np.where(hit.any(axis=1), hit.argmax(axis=1), hit.shape[1])
        before = np.arange(self.t.size)[None, :] < first[:, None]
        free = self.occ[iy[before], ix[before]]
        self.occ[iy[before], ix[before]] = np.where(free == 100, 100, 0)
        rows = np.nonzero(first < hit.shape[1])[0]
        hx, hy = ix[rows, first[rows]], iy[rows, first[rows]]
        ok = self.walls[hy, hx]
        self.occ[hy[ok], hx[ok]] = 100


def reachable_free(spec: GridSpec, walls: np.ndarray, start: tuple[float, float]) -> np.ndarray:
    labels, _ = ndimage.label(~walls)
    ix, iy = spec.world_to_cell(*start)
    return labels == labels[int(iy), int(ix)]


def run(kind: str, algorithm: str, params, start=None, max_goals: int = 200) -> dict:
    spec, walls, default_start = floor_plan(kind)
    start = default_start if start is None else start
    wall_dist = ndimage.distance_transform_edt(~walls) * RES
    sensor = PerfectSensor(spec, walls)
    nav = make_navigator(algorithm, params)
    x, y = start
    sensor.sense(x, y)
    stamp = 0.0
    min_clear = math.inf
    travelled = 0.0
    decision = nav.update(spec, sensor.occ, (x, y, 0.0), None, stamp)
    waypoints, goal_id = [], None
    for _ in range(20000):
        if decision.action == "goal":
            waypoints = list(decision.goal.waypoints)
            goal_id = decision.goal.id
            decision = Decision("continue", None, decision.status)  # consumed
        if decision.action == "done":
            break
        assert nav.status().goals <= max_goals, "too many goals"
        if not waypoints:  # hovering: a new map (unchanged) every 0.5 s
            stamp += 0.5
            decision = nav.update(spec, sensor.occ, (x, y, 0.0), None, stamp)
        else:
            # fly 0.25 m towards the next waypoint, sense every step, a new map every 1 m
            wx, wy = waypoints[0]
            d = math.hypot(wx - x, wy - y)
            step = min(0.25, d)
            if d > 1e-9:
                x, y = x + (wx - x) * step / d, y + (wy - y) * step / d
            travelled += step
            stamp += step / 1.0  # 1 m/s
            ix, iy = spec.world_to_cell(x, y)
            min_clear = min(min_clear, float(wall_dist[int(iy), int(ix)]))
            sensor.sense(x, y)
            if math.hypot(wx - x, wy - y) < 1e-6:
                waypoints.pop(0)
            if not waypoints:
                decision = nav.update(spec, sensor.occ, (x, y, 0.0), "DestinationReached", stamp, goal_id)
            elif travelled % 1.0 < 0.25:
                decision = nav.update(spec, sensor.occ, (x, y, 0.0), None, stamp)
        if decision.action == "goal":
            waypoints = list(decision.goal.waypoints)
            goal_id = decision.goal.id
            decision = Decision("continue", None, decision.status)  # consumed
    reach = reachable_free(spec, walls, start)
    seen = (sensor.occ >= 0) & reach
    return {
        "coverage": seen.sum() / reach.sum(),
        "done": decision.action == "done",
        "min_clearance": min_clear,
        "travelled": travelled,
        "status": nav.status(),
    }


ALGORITHMS = [("target", TargetParams()), ("frontier", FrontierParams()), ("tour", TourParams())]
OTHER_STARTS = [
    ("rooms", (12.0, 3.0)),
    ("rooms", (22.5, 1.0)),
    ("offices", (2.0, 2.0)),
    ("offices", (15.0, 14.0)),
]


def check(r: dict) -> None:
    assert r["done"], r
    assert r["coverage"] >= 0.95, r
    assert r["min_clearance"] >= 0.3, r  # never closer than 0.3 m to a wall


@pytest.mark.timeout(120)
@pytest.mark.parametrize("kind", ["rooms", "offices"])
@pytest.mark.parametrize("algorithm,params", ALGORITHMS)
def test_closed_loop_explores_and_finishes(kind, algorithm, params):
    check(run(kind, algorithm, params))


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("kind,start", OTHER_STARTS)
@pytest.mark.parametrize("algorithm,params", ALGORITHMS)
def test_closed_loop_from_other_starts(kind, start, algorithm, params):
    check(run(kind, algorithm, params, start))


def test_enclosed_start_is_done_at_once():
    # a room without a door: what is reachable is seen from the start, nothing to visit
    r = run("offices", "target", TargetParams(), start=(25.0, 3.0))
    assert r["done"] and r["coverage"] == 1.0 and r["travelled"] == 0.0
