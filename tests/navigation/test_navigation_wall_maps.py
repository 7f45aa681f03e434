"""The reactive baselines on the thesis's maps (maps/*.toml), closed loop in pure Python (ray-cast LIDAR from
the world file's solids at 1 m, FlightController, point-mass vehicle). Slow: ~20-60 s each."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_navigation_wall_world import fly_reactive, world_segments  # noqa: E402

from quadscout.services.navigation.opening import OpeningExplorer  # noqa: E402
from quadscout.services.navigation.wall import WallFollower  # noqa: E402

VEHICLE_RADIUS = 0.3


def fly_map(navigator, name: str, t_max: float):
    """Fly `navigator` on map `name` from its first start (LIDAR walls at 1 m): (final status, least
    clearance in m)."""
    segs, world = world_segments(name, 1.0)
    s = world.starts[0]
    _, st, min_clear = fly_reactive(navigator, segs, (s.x, s.y, s.yaw), t_max=t_max, dt=0.05, nav_every=1, noise=0.01)
    return st, min_clear


@pytest.mark.slow
@pytest.mark.parametrize("name", ["map1", "map2"])
def test_wall_completes_a_lap(name):
    st, min_clear = fly_map(WallFollower(), name, t_max=1600.0)
    assert st.done and not st.failed and "lap complete" in st.reason, st
    assert min_clear > VEHICLE_RADIUS + 0.1


@pytest.mark.slow
@pytest.mark.parametrize("name", ["map1", "map2"])
def test_opening_ends_cleanly(name):
    st, min_clear = fly_map(OpeningExplorer(), name, t_max=1000.0)
    assert st is not None and st.done and st.reason, st
    assert min_clear > VEHICLE_RADIUS + 0.1
