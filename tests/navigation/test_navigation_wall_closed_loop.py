"""Wall following in closed loop: hand-made LIDAR + FlightController + point mass, pure Python."""

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from test_navigation_wall_world import fly_reactive, polygon  # noqa: E402

from quadscout.services.navigation.wall import WallFollower  # noqa: E402

VEHICLE_RADIUS = 0.3


def test_lap_of_an_l_shaped_room():
    walls = polygon((0, 0), (12, 0), (12, 6), (6, 6), (6, 10), (0, 10))
    nav = WallFollower()
    traj, st, min_clear = fly_reactive(nav, walls, (3.0, 3.0, 0.0), t_max=300.0, noise=0.01)
    assert st.done and not st.failed and "lap complete" in st.reason
    assert min_clear > VEHICLE_RADIUS + 0.1  # never touched a wall
    # A lap at ~1 m from the walls of this room is about 44 − 8·1 = 36 m; the run stops within lap_radius.
    assert 28.0 < st.counts["travelled_m"] < 45.0
    # It went round: it visited all four outer sides' neighbourhoods.
    x, y = traj[:, 0], traj[:, 1]
    assert x.min() < 1.6 and x.max() > 10.4 and y.min() < 1.6 and y.max() > 8.4
    assert math.dist(traj[-1, :2], nav.lap_start) <= nav.p.lap_radius


def test_two_rooms_through_a_door():
    # Two rooms joined by a 2 m door: the left-hand rule goes through it and round the other room too.
    walls = polygon((0, 0), (16, 0), (16, 8), (0, 8)) + [((8, 0), (8, 3)), ((8, 5), (8, 8))]
    nav = WallFollower()
    traj, st, min_clear = fly_reactive(nav, walls, (3.0, 4.0, math.pi / 2), t_max=500.0)
    assert st.done and not st.failed, st
    assert min_clear > VEHICLE_RADIUS + 0.1
    assert (traj[:, 0] > 9.0).any() and (traj[:, 0] < 7.0).any()
    assert np.isfinite(traj).all()


def test_island_is_left_and_the_room_lapped():
    # It starts beside a box (the box on its left): a counter-clockwise lap round the box, then it turns
    # away, finds the outer wall and laps the room.
    walls = polygon((0, 0), (14, 0), (14, 10), (0, 10)) + polygon((5, 4), (7, 4), (7, 6), (5, 6))
    nav = WallFollower()
    traj, st, min_clear = fly_reactive(nav, walls, (8.0, 5.0, math.pi / 2), t_max=600.0)
    assert st.done and not st.failed and "lap complete" in st.reason, st
    assert st.counts["islands"] == 1
    assert min_clear > VEHICLE_RADIUS + 0.1
    x, y = traj[:, 0], traj[:, 1]
    assert x.min() < 1.6 and x.max() > 12.4 and y.min() < 1.6 and y.max() > 8.4
