"""The thesis's four worlds load into the simulator; every start pose is a clean take-off spot."""

from __future__ import annotations

import math

import pytest

from quadscout.common.world import load_world
from quadscout.services.sim.params import SimParams
from quadscout.services.sim.simulation import Simulation

MAPS = ("map1", "map1_obstacles", "map2", "map2_obstacles")


@pytest.mark.parametrize("name", MAPS)
def test_every_start_takes_off_without_collision(name):
    world = load_world(name)
    assert len(world.starts) >= 2
    for i in range(len(world.starts)):
        with Simulation(world, SimParams(), start=i) as sim:
            assert len(sim._solid_names) == len(world.walls) + len(world.boxes) + len(world.cylinders)
            sim.step_until(1.0)
            sim.arm(True)
            while sim.time < 4.0:
                sim.set_command(0.0, 0.0, 0.4, 0.0)
                sim.step_until(sim.time + 0.05)
            tr = sim.truth()
            assert 0.9 < tr.position[2] < 1.4
            assert tr.position[:2] == pytest.approx((world.starts[i].x, world.starts[i].y), abs=0.02)
            assert sim.pop_collisions() == []


def test_wall_names_match_the_world_file():
    """Fly from map1's first start towards +y (its yaw) until it hits something; the event names a wall
    whose box really is where the contact is."""
    world = load_world("map1")
    with Simulation(world, SimParams(), start=0) as sim:
        sim.arm(True)
        while sim.time < 2.0:
            sim.set_command(0.0, 0.0, 0.5, 0.0)
            sim.step_until(sim.time + 0.05)
        while sim.time < 40.0 and not sim.counters["collisions"]:
            sim.set_command(1.0, 0.0, 0.0, 0.0)
            sim.step_until(sim.time + 0.05)
        ev = sim.pop_collisions()
        assert len(ev) == 1
        kind, idx = ev[0].what.split()
        assert kind in ("wall", "box", "cylinder")
        if kind == "wall":
            b = world.walls[int(idx)].as_box()
            c = ev[0].contact_point
            # the contact point lies on that wall's box (within a few mm)
            cs, sn = math.cos(b.yaw), math.sin(b.yaw)
            dx, dy = c[0] - b.x, c[1] - b.y
            assert abs(cs * dx + sn * dy) <= 0.5 * b.size_x + 0.01
            assert abs(-sn * dx + cs * dy) <= 0.5 * b.size_y + 0.01
