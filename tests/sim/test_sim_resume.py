"""A restarted sim goes on from its last state (issue 18): export_state / restore_state and the on-disk
double-buffered snapshot."""

from __future__ import annotations

import numpy as np
import pytest

from quadscout.services.sim.simulation import STATE_SIZE, Simulation
from quadscout.services.sim.snapshot import SimSnapshot


def fly(sim: Simulation, cmd, until: float, period: float = 0.05) -> None:
    while sim.time < until - 1e-9:
        sim.set_command(*cmd)
        sim.step_until(min(sim.time + period, until))


def flown(world) -> Simulation:
    sim = Simulation(world, start_pose=(0.0, 0.0, 0.0))
    sim.arm(True)
    fly(sim, (0.0, 0.0, 0.5, 0.0), 1.5)
    fly(sim, (0.6, 0.2, 0.0, 0.3), 2.5)
    return sim


def test_a_restored_sim_flies_on_as_the_original_would(make_room) -> None:
    world = make_room()
    with flown(world) as a:
        state = a.export_state()
        t_kill = a.time
        fly(a, (0.4, -0.3, 0.1, -0.2), 4.0)
        end_a = a.truth()
        with Simulation(world, start_pose=(3.0, 3.0, 1.0)) as b:  # a new process: another start, disarmed
            b.restore_state(state)
            assert b.time == pytest.approx(t_kill) and b.armed
            assert b.motor_thrusts == pytest.approx(a.motor_thrusts, rel=0.5)  # rotors spinning, not from 0
            fly(b, (0.4, -0.3, 0.1, -0.2), 4.0)
            end_b = b.truth()
    assert end_b.stamp == end_a.stamp
    assert np.allclose(end_b.position, end_a.position, atol=1e-6), (end_b.position, end_a.position)
    assert np.allclose(end_b.velocity, end_a.velocity, atol=1e-6)


def test_the_command_in_force_and_the_failsafe_timer_come_back(make_room) -> None:
    with flown(make_room()) as a:
        a.set_command(0.5, 0.0, 0.0, 0.0)
        a.step_until(a.time + 0.2)
        s = a.export_state()
        with Simulation(make_room()) as b:
            b.restore_state(s)
            b.step_until(b.time + 0.2)  # still within cmd_timeout (0.45 s) of the last command
            assert not b.failsafe and b.truth().velocity[0] > 0.3
            b.step_until(b.time + 0.5)
            assert b.failsafe  # then it holds a hover, as the original would
            assert b.counters["failsafe_entries"] == a.counters["failsafe_entries"] + 1


def test_open_contacts_and_counters_survive(make_room) -> None:
    with Simulation(make_room()) as a:  # on the floor: the floor contact is open
        a.step_until(0.5)
        a.tracker._last_seen["wall 2"] = 0.4
        s = a.export_state()
        with Simulation(make_room()) as b:
            b.restore_state(s)
            assert b.tracker.active == ("floor", "wall 2")
            assert b.counters == a.counters


def test_a_bad_state_is_refused(make_room) -> None:
    with Simulation(make_room()) as sim:
        with pytest.raises(ValueError, match="sim state"):
            sim.restore_state(np.zeros(3))
        bad = sim.export_state()
        bad[2] = np.nan
        with pytest.raises(ValueError, match="finite"):
            sim.restore_state(bad)


def test_the_snapshot_keeps_the_newest_whole_state(tmp_path) -> None:
    path = tmp_path / "sim.state"
    snap = SimSnapshot(path, STATE_SIZE)
    assert snap.read() is None
    for k in range(1, 6):
        snap.write(np.full(STATE_SIZE, float(k)))
    assert snap.read()[0] == 5.0
    snap.close()
    again = SimSnapshot(path, STATE_SIZE)  # a new process reopens it
    assert again.read()[0] == 5.0
    # a copy cut short by a kill: its slot is marked torn, and the other (the previous state) is read
    k = (again._seq + 1) % 2
    again._m[2 + k] = -1.0
    again._slot(k)[:] = 99.0
    assert again.read()[0] == 5.0
    again.write(np.full(STATE_SIZE, 6.0))
    assert again.read()[0] == 6.0
    again.clear()
    assert again.read() is None
    again.close()
    assert (path.stat().st_mode & 0o777) == 0o600


def test_a_snapshot_of_another_layout_starts_empty(tmp_path) -> None:
    path = tmp_path / "sim.state"
    snap = SimSnapshot(path, 10)
    snap.write(np.ones(10))
    snap.close()
    other = SimSnapshot(path, STATE_SIZE)
    assert other.read() is None
    other.close()
    path.write_bytes(b"\x00garbage")
    assert SimSnapshot(path, STATE_SIZE).read() is None
