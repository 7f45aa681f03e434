"""Lockstep times live on a 1 ns grid, so a producer's progress and a message's release compare exactly."""

from __future__ import annotations

import math

from quadscout.common.node import _Upstream, sim_time


def accumulated(steps: int, delay: float = 0.05) -> float:
    """Progress as it grows around a delayed cycle: each hop adds the delay to the last report."""
    t = 0.0
    for _ in range(steps):
        t += delay
    return t


def test_the_float_trap_the_grid_removes() -> None:
    p = math.nextafter(4.0, 0.0)  # a progress one ulp short of 4.0: the producer has not finished 4.0
    assert p + 0.05 == 4.0 + 0.05  # in plain floats it would release a message stamped 4.0
    assert sim_time(p) == 4.0  # on the grid it is 4.0; the producer itself works on the grid, so it is done
    assert sim_time(accumulated(80)) == 4.0 and accumulated(80) != 4.0


def test_release_and_limit_agree_on_the_grid() -> None:
    for k in range(1, 2000):
        stamp = k * 0.025  # sensor stamps as k * period: 0.07500000000000001 and the like
        producer = _Upstream("mapper", 0.05, sim_time(stamp))
        assert sim_time(stamp + 0.05) == producer.limit()  # released exactly when the producer is done with it
        before = _Upstream("mapper", 0.05, sim_time((k - 1) * 0.025))
        assert sim_time(stamp + 0.05) > before.limit()


def test_infinities_pass_through() -> None:
    assert sim_time(math.inf) == math.inf and sim_time(-math.inf) == -math.inf
