"""Flight: hover, velocity steps and their tilt, yaw rate, heading-frame command, true acceleration."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
import pytest

from quadscout.common.geometry import GRAVITY, quat_to_rpy
from quadscout.services.sim.params import SimParams
from quadscout.services.sim.simulation import Simulation
from quadscout.services.sim.vehicle import HECTOR

CMD_PERIOD = 0.05  # s, how often the tests send cmd/vel (20 Hz, well inside the 0.5 s failsafe)


def fly(sim: Simulation, cmd, duration: float, record=None) -> None:
    """Send `cmd` every CMD_PERIOD for `duration` s of sim time; append truth() to `record` each period."""
    t_end = sim.time + duration
    while sim.time < t_end - 1e-9:
        assert sim.set_command(*cmd)
        sim.step_until(min(sim.time + CMD_PERIOD, t_end))
        if record is not None:
            record.append(sim.truth())


def take_off(sim: Simulation, climb_s: float = 2.0) -> None:
    sim.arm(True)
    fly(sim, (0.0, 0.0, 0.5, 0.0), climb_s)
    fly(sim, (0.0, 0.0, 0.0, 0.0), 2.0)  # settle


def test_disarmed_rests_on_floor(make_room):
    with Simulation(make_room()) as sim:
        sim.step_until(2.0)
        tr = sim.truth()
        assert not tr.armed
        assert abs(tr.position[2] - HECTOR.collision_half_extents[2]) < 0.01
        assert np.linalg.norm(tr.velocity) < 1e-3
        assert np.linalg.norm(tr.acceleration) < 0.05
        assert sim.motor_thrusts == (0.0, 0.0, 0.0, 0.0)


def test_hover_holds_altitude(make_room):
    with Simulation(make_room()) as sim:
        take_off(sim)
        z0 = sim.truth().position[2]
        assert 0.6 < z0 < 1.3, z0
        rec = []
        fly(sim, (0.0, 0.0, 0.0, 0.0), 10.0, rec)
        z = np.array([t.position[2] for t in rec])
        xy = np.array([t.position[:2] for t in rec])
        assert np.max(np.abs(z - z0)) < 0.05, (z.min(), z.max(), z0)
        assert np.max(np.linalg.norm(xy - xy[0], axis=1)) < 0.05
        # hovering: rotors carry the weight, true acceleration ~ 0
        assert abs(sum(sim.motor_thrusts) - HECTOR.mass * GRAVITY) < 0.2
        assert np.linalg.norm(rec[-1].acceleration) < 0.05


def test_vx_step_tilts_nose_down_to_drag_angle(make_room):
    """+vx in FLU pitches the nose down (pitch > 0 with R = Rz Ry Rx); at 1 m/s the steady tilt balances drag:
    tan(pitch) = C_wx v² / (m g)."""
    with Simulation(make_room(half=20.0), start_pose=(-15.0, 0.0, 0.0)) as sim:
        take_off(sim)
        rec = []
        fly(sim, (1.0, 0.0, 0.0, 0.0), 10.0, rec)
        pitch = np.array([quat_to_rpy(t.orientation)[1] for t in rec])
        roll = np.array([quat_to_rpy(t.orientation)[0] for t in rec])
        vx = np.array([t.velocity[0] for t in rec])
        steady = slice(-20, None)  # the last second
        expected = math.atan(HECTOR.drag_force[0] * 1.0**2 / (HECTOR.mass * GRAVITY))
        assert np.all(np.abs(vx[steady] - 1.0) < 0.03), vx[steady]
        assert abs(np.mean(pitch[steady]) - expected) < 0.15 * expected, (np.mean(pitch[steady]), expected)
        # accelerating needs much more tilt than cruising, and the tilt limit holds
        assert pitch.max() > 5 * expected
        assert pitch.max() <= SimParams().gains.tilt_max + 0.02
        assert np.max(np.abs(roll)) < 0.01
        assert np.all(np.abs([t.velocity[1] for t in rec[steady]]) < 0.02)


def test_vy_step_rolls_right_side_up(make_room):
    """+vy (left) tilts the body z axis to +y: roll < 0."""
    with Simulation(make_room(half=20.0), start_pose=(0.0, -15.0, 0.0)) as sim:
        take_off(sim)
        rec = []
        fly(sim, (0.0, 1.0, 0.0, 0.0), 1.0, rec)
        roll = np.array([quat_to_rpy(t.orientation)[0] for t in rec])
        assert roll.min() < -0.05
        fly(sim, (0.0, 1.0, 0.0, 0.0), 8.0, rec)
        assert abs(rec[-1].velocity[1] - 1.0) < 0.03


def test_command_is_in_heading_frame(make_room):
    """Facing +y (yaw 90 deg), vx = 1 flies north."""
    with Simulation(make_room(half=20.0), start_pose=(0.0, -15.0, math.pi / 2)) as sim:
        take_off(sim)
        fly(sim, (1.0, 0.0, 0.0, 0.0), 8.0)
        v = sim.truth().velocity
        assert abs(v[1] - 1.0) < 0.03 and abs(v[0]) < 0.03, v


def test_world_frame_command(make_room):
    """frame="world": vx, vy are ENU whatever the heading, also while turning."""
    with Simulation(make_room(half=20.0), start_pose=(0.0, -15.0, 2.0)) as sim:
        take_off(sim)
        t_end = sim.time + 8.0
        while sim.time < t_end:
            assert sim.set_command(0.0, 1.0, 0.0, 0.3, frame="world")
            sim.step_until(sim.time + 0.05)
        v = sim.truth().velocity
        assert abs(v[1] - 1.0) < 0.05 and abs(v[0]) < 0.05, v
        assert sim.set_command(0.0, 0.0, 0.0, 0.0, frame="map") is False


def test_yaw_rate_turns(make_room):
    with Simulation(make_room()) as sim:
        take_off(sim)
        yaw0 = quat_to_rpy(sim.truth().orientation)[2]
        z0 = sim.truth().position[2]
        rec = []
        fly(sim, (0.0, 0.0, 0.0, 0.5), 4.0, rec)
        rates = np.array([t.angular_rate[2] for t in rec[-20:]])
        assert np.all(np.abs(rates - 0.5) < 0.02), rates
        turned = math.remainder(quat_to_rpy(rec[-1].orientation)[2] - yaw0, 2 * math.pi)
        assert 1.7 < turned < 2.05, turned  # 0.5 rad/s for 4 s = 2 rad, less the spin-up
        assert abs(rec[-1].position[2] - z0) < 0.05
        # the other way
        fly(sim, (0.0, 0.0, 0.0, -0.5), 3.0, rec)
        assert abs(rec[-1].angular_rate[2] + 0.5) < 0.02


def test_truth_acceleration_is_true_linear_acceleration(make_room):
    """Falling after a disarm in flight: a_z = -g + C_wz v² / m (gravity and eq. 3.33's drag only)."""
    with Simulation(make_room()) as sim:
        take_off(sim, climb_s=4.0)
        assert sim.truth().position[2] > 1.5
        sim.arm(False)
        sim.step_until(sim.time + 0.3)  # the rotors spin down (30 ms lag)
        tr0 = sim.truth()
        sim.step_until(sim.time + 0.1)
        tr1 = sim.truth()
        assert tr1.position[2] > 0.3
        vz = tr1.velocity[2]
        expected = -GRAVITY + HECTOR.drag_force[2] * vz * vz / HECTOR.mass
        assert vz < -2.0
        assert abs(tr1.acceleration[2] - expected) < 0.02, (tr1.acceleration, expected)
        assert abs(tr1.acceleration[0]) < 0.01 and abs(tr1.acceleration[1]) < 0.01
        mean_acc = (tr1.velocity[2] - tr0.velocity[2]) / 0.1
        assert -GRAVITY < mean_acc < -GRAVITY + 1.5


def test_truth_rate_and_stamps(make_room):
    p = SimParams()
    with Simulation(make_room(), p) as sim:
        stamps = []
        for k in range(1, 201):
            sim.step_until(k * sim.truth_period)
            stamps.append(sim.truth().stamp)
        assert sim.steps == 200 * int(p.physics_hz / p.truth_hz)
        np.testing.assert_allclose(np.diff(stamps), 1.0 / p.truth_hz, atol=1e-12)
        assert p.truth_hz >= 100.0 and p.physics_hz >= 240.0


@pytest.mark.parametrize("index,expected", [(0, (0.0, 0.0, 0.0)), (1, (-2.0, 1.0, math.pi / 2))])
def test_start_pose_from_world(make_room, index, expected):
    with Simulation(make_room(), SimParams(), start=index) as sim:
        tr = sim.truth()
        assert tr.position[:2] == pytest.approx(expected[:2], abs=1e-3)
        assert quat_to_rpy(tr.orientation)[2] == pytest.approx(expected[2], abs=1e-3)


def test_start_pose_from_config(make_room):
    with Simulation(make_room(), SimParams(start_pose=(1.0, -2.0, -0.5)), start=1) as sim:
        tr = sim.truth()
        assert tr.position[:2] == pytest.approx((1.0, -2.0), abs=1e-3)
        assert quat_to_rpy(tr.orientation)[2] == pytest.approx(-0.5, abs=1e-3)


def test_bad_start_index_is_named(make_room):
    with pytest.raises(ValueError, match="start"):
        Simulation(make_room(), SimParams(), start=5)


def test_two_simulations_are_independent(make_room):
    """Each Simulation has its own DIRECT client: flying one does not move the other."""
    other = pb.connect(pb.DIRECT)  # a client that is not ours, taken first (it gets the lowest id)
    try:
        with Simulation(make_room()) as a, Simulation(make_room()) as b:
            assert len({other, a._cid, b._cid}) == 3
            a.arm(True)
            fly(a, (0.0, 0.0, 0.5, 0.0), 1.0)
            b.step_until(1.0)
            assert a.truth().position[2] > 0.4
            assert b.truth().position[2] < 0.11
            b.arm(True)
            fly(b, (0.0, 0.0, 0.8, 0.0), 1.0)
            assert b.truth().position[2] > 0.6
            assert pb.getNumBodies(physicsClientId=other) == 0
    finally:
        pb.disconnect(physicsClientId=other)


def test_idle_on_the_floor_is_parked_and_exact(make_room):
    """Disarmed at rest the sim stops stepping pybullet (parked): the truth is frozen, time goes on, and
    arming takes off as from a fresh start."""
    with Simulation(make_room()) as idle, Simulation(make_room()) as fresh:
        idle.step_until(1.0)
        t1 = idle.truth()
        idle.step_until(30.0)
        t2 = idle.truth()
        assert t2.stamp == pytest.approx(30.0)
        assert t2.position == t1.position and t2.orientation == t1.orientation
        assert t2.acceleration == (0.0, 0.0, 0.0)
        fresh.step_until(1.0)
        for sim in (idle, fresh):
            sim.arm(True)
            fly(sim, (0.0, 0.0, 0.5, 0.0), 2.0)
        a, b = idle.truth(), fresh.truth()
        assert a.position == pytest.approx(b.position, abs=1e-6)
        assert a.position[2] > 0.8


def test_commands_on_the_ground_do_not_wind_up(make_room):
    """Armed on the floor with a small vx and a yaw rate the vehicle cannot follow (friction): after take-off
    it flies level, not kicked by integrators wound up on the ground."""
    with Simulation(make_room()) as sim:
        sim.arm(True)
        fly(sim, (0.2, 0.0, -0.2, 0.3), 5.0)
        rec = []
        fly(sim, (0.0, 0.0, 0.5, 0.0), 2.0, rec)
        tilt = max(max(abs(quat_to_rpy(t.orientation)[0]), abs(quat_to_rpy(t.orientation)[1])) for t in rec)
        assert tilt < 0.05
        assert max(abs(t.angular_rate[2]) for t in rec) < 0.1
        assert sim.pop_collisions() == []
