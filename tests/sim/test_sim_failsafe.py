"""Failsafe: commands stop -> hover in place; NaN/inf rejected; over-limit clamped; all counted."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb

from quadscout.common.geometry import rpy_to_quat
from quadscout.services.sim.params import SimParams
from quadscout.services.sim.simulation import Simulation


def fly(sim: Simulation, cmd, duration: float, period: float = 0.05) -> None:
    t_end = sim.time + duration
    while sim.time < t_end - 1e-9:
        sim.set_command(*cmd)
        sim.step_until(min(sim.time + period, t_end))


def airborne(world) -> Simulation:
    sim = Simulation(world, start_pose=(-15.0, 0.0, 0.0))
    sim.arm(True)
    fly(sim, (0.0, 0.0, 0.5, 0.0), 2.0)
    fly(sim, (0.0, 0.0, 0.0, 0.0), 1.0)
    return sim


def test_commands_stop_then_it_hovers(make_room):
    with airborne(make_room(half=20.0)) as sim:
        fly(sim, (1.0, 0.0, 0.3, 0.0), 5.0)
        assert not sim.failsafe
        t_last = sim.time  # the last command was sent at t_last - 0.05
        z_last = sim.truth().position[2]
        sim.step_until(t_last + 0.4)  # within the timeout, the command still holds
        assert not sim.failsafe
        assert sim.truth().velocity[0] > 0.95
        sim.step_until(t_last + 0.5)
        assert sim.failsafe
        assert sim.counters["failsafe_entries"] == 1
        sim.step_until(t_last + 5.0)
        tr = sim.truth()
        assert np.linalg.norm(tr.velocity) < 0.05, tr.velocity
        # it stopped close to where the commands ended (braking from 1 m/s) and did not sink or climb away
        x_hold = tr.position[0]
        z_hold = tr.position[2]
        assert abs(z_hold - z_last) < 0.3
        sim.step_until(sim.time + 3.0)
        tr2 = sim.truth()
        assert abs(tr2.position[0] - x_hold) < 0.05 and abs(tr2.position[2] - z_hold) < 0.05
        assert tr2.armed
        # a new command leaves the failsafe
        assert sim.set_command(0.0, 0.0, 0.0, 0.0)
        assert not sim.failsafe


def test_nan_and_inf_commands_are_rejected(make_room):
    with airborne(make_room(half=20.0)) as sim:
        fly(sim, (0.5, 0.0, 0.0, 0.0), 4.0)
        before = sim.counters["cmd_accepted"]
        assert sim.set_command(math.nan, 0.0, 0.0, 0.0) is False
        assert sim.set_command(0.0, 0.0, math.inf, 0.0) is False
        assert sim.set_command(0.0, 0.0, 0.0, -math.inf) is False
        assert sim.set_command("fast", 0.0, 0.0, 0.0) is False
        assert sim.counters["cmd_rejected"] == 4
        assert sim.counters["cmd_accepted"] == before
        # the previous command stays in force, the vehicle stays sane
        sim.step_until(sim.time + 0.3)
        tr = sim.truth()
        assert all(math.isfinite(v) for v in tr.position + tr.velocity + tr.orientation)
        assert abs(tr.velocity[0] - 0.5) < 0.05
        # rejected commands do not feed the failsafe timer: NaNs alone -> failsafe
        t0 = sim.time
        while sim.time < t0 + 1.0:
            sim.set_command(math.nan, math.nan, math.nan, math.nan)
            sim.step_until(sim.time + 0.05)
        assert sim.failsafe


def test_over_limit_command_is_clamped(make_room):
    p = SimParams()
    with airborne(make_room(half=40.0)) as sim:
        sim.step_until(sim.time)
        fly(sim, (30.0, 40.0, 9.0, 9.0), 0.05)
        assert sim.counters["cmd_clamped"] == 1
        fly(sim, (3.0 * p.max_vxy, 0.0, 0.0, 0.0), 8.0)
        assert sim.counters["cmd_clamped"] > 100
        v = sim.truth().velocity
        assert abs(math.hypot(v[0], v[1]) - p.max_vxy) < 0.1, v


def test_disarmed_ignores_commands(make_room):
    with Simulation(make_room()) as sim:
        fly(sim, (1.0, 0.0, 1.0, 0.0), 2.0)
        tr = sim.truth()
        assert tr.position[2] < 0.11 and abs(tr.position[0]) < 0.01
        assert sim.counters["cmd_accepted"] == 40


def test_a_flipped_vehicle_is_disarmed(make_room):
    """Crash detection: armed but upside down (tilt > crash_tilt) for crash_time -> motors cut, counted."""
    p = SimParams()
    with Simulation(make_room(), p) as sim:
        sim.step_until(0.5)
        pb.resetBasePositionAndOrientation(sim._body, (0.0, 0.0, 0.1), tuple(rpy_to_quat(math.pi, 0.0, 0.0)),
                                           physicsClientId=sim._cid)
        sim._parked = False  # moved by hand: let the physics see it
        sim.arm(True)
        sim.step_until(sim.time + p.crash_time - 0.05)
        assert sim.armed
        sim.step_until(sim.time + 0.1)
        assert not sim.armed
        assert sim.counters["crash_disarms"] == 1 and sim.counters["disarms"] == 1
        # an upright vehicle arms again and flies
        with Simulation(make_room(), p) as ok:
            ok.arm(True)
            fly(ok, (0.0, 0.0, 0.5, 0.0), 2.0)
            fly(ok, (2.5, 0.0, 0.0, 0.0), 1.0)  # hard acceleration: tilt at the limit, no crash
            assert ok.armed and ok.counters["crash_disarms"] == 0
