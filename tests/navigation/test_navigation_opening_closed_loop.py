"""Opening detection in closed loop: hand-made LIDAR + FlightController + point mass, pure Python."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_navigation_wall_world import fly_reactive, polygon  # noqa: E402

from quadscout.services.navigation.opening import OpeningExplorer  # noqa: E402
from quadscout.services.navigation.params import OpeningParams  # noqa: E402

VEHICLE_RADIUS = 0.3
TWO_ROOMS = (
    polygon((0, 0), (14, 0), (14, 8), (0, 8))
    + [((7, 0), (7, 3)), ((7, 4.5), (7, 8))]  # a 1.5 m door
    + polygon((3, 5), (4, 5), (4, 6), (3, 6))  # a box obstacle
)


@pytest.mark.parametrize("start", [(2.0, 2.0, 0.0), (11.0, 6.0, 3.0)])
def test_explores_both_rooms_and_ends_cleanly(start):
    nav = OpeningExplorer(OpeningParams(time_limit=300.0))
    traj, st, min_clear = fly_reactive(nav, TWO_ROOMS, start, t_max=320.0, noise=0.01)
    assert st.done and st.reason  # ended, with a reason
    assert min_clear > VEHICLE_RADIUS + 0.05  # never touched a wall or the box
    assert (traj[:, 0] > 8.0).mean() > 0.1 and (traj[:, 0] < 6.0).mean() > 0.1  # both rooms


def test_a_maze_it_cannot_solve_ends_by_a_reason_not_a_crash():
    # A long zig-zag corridor: the scan-only method wanders; it must end (any reason) without contact.
    walls = polygon((0, 0), (20, 0), (20, 12), (0, 12))
    walls += [((4, 0), (4, 9)), ((8, 3), (8, 12)), ((12, 0), (12, 9)), ((16, 3), (16, 12))]
    nav = OpeningExplorer(OpeningParams(time_limit=120.0, stuck_window=15.0))
    traj, st, min_clear = fly_reactive(nav, walls, (2.0, 5.0, 1.57), t_max=140.0)
    assert st.counts["targets"] >= 1
    assert st is not None and st.done and st.reason
    assert min_clear > VEHICLE_RADIUS + 0.05
