"""Same seed and config -> the same truth trajectory, bit for bit; another seed (with gusts) -> another."""

from __future__ import annotations

import numpy as np

from quadscout.services.sim.params import SimParams
from quadscout.services.sim.simulation import Simulation


def trajectory(world, seed: int, gust: float) -> np.ndarray:
    p = SimParams(gust_std=gust)
    with Simulation(world, p, seed=seed) as sim:
        sim.arm(True)
        rows = []
        script = [((0.0, 0.0, 0.6, 0.0), 2.0), ((1.0, 0.3, 0.0, 0.4), 3.0), ((-0.5, 0.0, -0.1, -0.3), 2.0)]
        for cmd, dur in script:
            t_end = sim.time + dur
            while sim.time < t_end - 1e-9:
                sim.set_command(*cmd)
                for _ in range(10):  # truth at 200 Hz, a command every 50 ms
                    sim.step_until(sim.time + sim.truth_period)
                    t = sim.truth()
                    rows.append((t.stamp, *t.position, *t.orientation, *t.velocity, *t.acceleration,
                                 *t.angular_rate))
        return np.array(rows)


def test_same_seed_same_trajectory(make_room):
    w = make_room()
    a = trajectory(w, seed=7, gust=0.3)
    b = trajectory(w, seed=7, gust=0.3)
    assert a.shape == b.shape and len(a) == 1400
    assert np.array_equal(a, b)


def test_other_seed_other_trajectory(make_room):
    w = make_room()
    a = trajectory(w, seed=7, gust=0.3)
    c = trajectory(w, seed=8, gust=0.3)
    assert not np.array_equal(a, c)
    # without gusts the seed plays no part
    assert np.array_equal(trajectory(w, 1, 0.0), trajectory(w, 2, 0.0))
