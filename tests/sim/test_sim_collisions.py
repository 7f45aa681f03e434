"""Collisions: one event per contact, named; the floor at rest is not reported, a touch-down or a drop is, with
its speed."""

from __future__ import annotations

import math

import pytest

from quadscout.services.sim.collisions import ContactTracker
from quadscout.services.sim.simulation import Simulation


def fly(sim: Simulation, cmd, duration: float, period: float = 0.05) -> None:
    t_end = sim.time + duration
    while sim.time < t_end - 1e-9:
        sim.set_command(*cmd)
        sim.step_until(min(sim.time + period, t_end))


def take_off(sim: Simulation) -> None:
    sim.arm(True)
    fly(sim, (0.0, 0.0, 0.5, 0.0), 2.0)
    fly(sim, (0.0, 0.0, 0.0, 0.0), 1.0)
    assert sim.pop_collisions() == []


def test_flying_into_a_wall_is_one_event(make_room):
    with Simulation(make_room()) as sim:  # wall 1 is the east wall, inner face at x = 4.9
        take_off(sim)
        fly(sim, (1.0, 0.0, 0.0, 0.0), 8.0)  # reaches it after ~4.6 m, then keeps pushing for ~3 s
        ev = sim.pop_collisions()
        assert len(ev) == 1, ev
        e = ev[0]
        assert e.what == "wall 1" and e.other == "wall 1"
        assert e.contact_point[0] == pytest.approx(4.9, abs=0.02)
        assert 4.5 < e.position[0] < 4.7
        assert 0.8 < e.speed < 1.2
        assert 5.0 < e.stamp < 11.0
        assert sim.counters["collisions"] == 1
        assert sim.pop_collisions() == []
        # back off, come again: a second contact is a second event
        fly(sim, (-1.0, 0.0, 0.0, 0.0), 2.0)
        fly(sim, (1.0, 0.0, 0.0, 0.0), 4.0)
        ev = sim.pop_collisions()
        assert [e.what for e in ev] == ["wall 1"]
        assert sim.counters["collisions"] == 2


def test_obstacles_are_named(box_room):
    with Simulation(box_room) as sim:
        take_off(sim)
        fly(sim, (1.0, 0.0, 0.0, 0.0), 4.0)  # box 0 at x = 2.5 (face at 2.2)
        assert [e.what for e in sim.pop_collisions()] == ["box 0"]
    with Simulation(box_room) as sim:
        take_off(sim)
        fly(sim, (0.0, 1.0, 0.0, 0.0), 4.0)  # cylinder 0 at y = 2.5, r = 0.3
        assert [e.what for e in sim.pop_collisions()] == ["cylinder 0"]


def test_resting_disarmed_on_the_floor_is_no_collision(make_room):
    with Simulation(make_room()) as sim:
        sim.step_until(10.0)
        assert sim.pop_collisions() == []
        assert sim.counters["collisions"] == 0
        sim.arm(True)  # armed on the floor, zero command: still no collision
        fly(sim, (0.0, 0.0, 0.0, 0.0), 3.0)
        assert sim.pop_collisions() == []


def test_a_landing_and_a_drop_are_floor_contacts_with_their_speeds(make_room):
    """Both are reported, once each, with the speed they met the floor at: the metrics service judges which is
    a touch-down and which an impact (its safe_landing_speed)."""
    with Simulation(make_room()) as sim:
        take_off(sim)
        fly(sim, (0.0, 0.0, -0.4, 0.0), 5.0)  # descend at 0.4 m/s to the floor, stay there
        assert sim.truth().position[2] < 0.12
        ev = sim.pop_collisions()
        assert [e.what for e in ev] == ["floor"] and 0.3 < ev[0].speed < 0.5
        fly(sim, (0.0, 0.0, 0.5, 0.0), 4.0)  # take off again, then cut the motors at ~2 m
        sim.arm(False)
        sim.step_until(sim.time + 2.0)
        ev = sim.pop_collisions()
        assert [e.what for e in ev] == ["floor"]
        assert ev[0].speed > 3.0


def test_a_motor_failure_drops_the_vehicle_and_arming_cannot_undo_it(make_room):
    """SimParams.motor_failure_at (fault injection): at 1 m the rotors fail; arming again changes nothing; the
    floor is met at nearly sqrt(2 g 0.9) = 4.2 m/s (less the drag)."""
    from quadscout.services.sim.params import SimParams

    with Simulation(make_room(), SimParams(motor_failure_at=5.0)) as sim:
        sim.arm(True)
        fly(sim, (0.0, 0.0, 0.5, 0.0), 1.8)
        fly(sim, (0.0, 0.0, 0.0, 0.0), 5.0 - sim.time)
        z = sim.truth().position[2]
        assert 0.8 < z < 1.3
        assert sim.pop_collisions() == []
        sim.step_until(5.01)
        assert not sim.armed and sim.counters["motor_failures"] == 1
        sim.arm(True)
        fly(sim, (0.0, 0.0, 0.5, 0.0), 2.0)
        assert not sim.armed and max(sim.motor_thrusts) == 0.0
        ev = sim.pop_collisions()
        assert [e.what for e in ev] == ["floor"]
        free_fall = math.sqrt(2 * 9.80665 * (z - 0.1))
        assert 0.85 * free_fall < ev[0].speed < free_fall  # the body's drag takes a little off


def test_tracker_debounces_chatter():
    tr = ContactTracker(separation_time=0.5, landing_speed=0.7)
    v = (1.0, 0.0, 0.0)
    p = (0.0, 0.0, 1.0)
    assert len(tr.update(0.0, {"wall 1": (1.0, 0.0, 1.0)}, p, v)) == 1
    # chattering contact: touching on and off for a while -> no new event
    for k in range(1, 40):
        touching = {"wall 1": (1.0, 0.0, 1.0)} if k % 3 else {}
        assert tr.update(0.01 * k, touching, p, v) == []
    # apart for longer than separation_time -> the contact ended; a new touch is a new event
    assert tr.update(0.5, {}, p, v) == []
    assert tr.update(1.0, {}, p, v) == []
    assert not tr.in_contact
    assert len(tr.update(1.1, {"wall 1": (1.0, 0.0, 1.0)}, p, v)) == 1
    # two solids at once: two events
    ev = tr.update(1.2, {"wall 1": (1.0, 0.0, 1.0), "box 0": (0.0, 1.0, 1.0)}, p, v)
    assert [e.what for e in ev] == ["box 0"]
    # the floor met slower than landing_speed is not reported (resting), faster it is
    assert tr.update(2.0, {"floor": (0.0, 0.0, 0.0)}, p, (0.0, 0.0, -0.3)) == []
    tr2 = ContactTracker(0.5, 0.7)
    assert [e.what for e in tr2.update(0.0, {"floor": (0.0, 0.0, 0.0)}, p, (0.0, 0.0, -2.0))] == ["floor"]


def test_fast_impact_is_seen(make_room):
    """At the speed limit (3 m/s) the contact query still runs in time: one event, on the right wall."""
    with Simulation(make_room(half=10.0)) as sim:
        take_off(sim)
        fly(sim, (0.0, 3.0, 0.0, 0.0), 8.0)  # north: wall 2, inner face at y = 9.9
        ev = sim.pop_collisions()
        assert [e.what for e in ev] == ["wall 2"], ev
        assert ev[0].speed > 2.5
        assert ev[0].contact_point[1] == pytest.approx(9.9, abs=0.03)
