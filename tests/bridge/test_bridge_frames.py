"""Frame conversions ENU/FLU ↔ NED/FRD, checked against the rotation matrices, and the vehicle clock."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadscout.common.geometry import matrix_to_rpy, rpy_to_matrix, wrap_angle
from quadscout.services.bridge_mavlink import frames
from quadscout.services.bridge_mavlink.protocol import VELOCITY_YAW_RATE_MASK, VehicleClock


@pytest.mark.parametrize("rpy", [(0.0, 0.0, 0.0), (0.1, 0.2, 0.3), (-0.4, 0.3, 2.9), (0.2, -0.5, -1.7)])
def test_attitude_matches_the_change_of_basis(rpy):
    R_ned = rpy_to_matrix(*rpy)  # FRD body → NED (the same Z-Y-X convention)
    R_enu = frames.T_ENU_NED @ R_ned @ frames.F_FLU_FRD
    want = matrix_to_rpy(R_enu)
    got = frames.attitude_ned_to_enu(*rpy)
    assert np.allclose(wrap_angle(np.subtract(got, want)), 0.0, atol=1e-12)


def test_vectors():
    assert frames.ned_to_enu((1.0, 2.0, 3.0)).tolist() == [2.0, 1.0, -3.0]
    assert frames.frd_to_flu((1.0, 2.0, 3.0)).tolist() == [1.0, -2.0, -3.0]
    # a vehicle at rest, level: the accelerometer (FRD) reads −g on z; FLU reads +g
    assert frames.frd_to_flu((0.0, 0.0, -9.81))[2] == pytest.approx(9.81)
    # heading: north in NED (0) is +y in ENU (π/2); east (π/2) is +x (0)
    assert frames.yaw_enu_to_ned(math.pi / 2) == pytest.approx(0.0)
    assert frames.attitude_ned_to_enu(0, 0, math.pi / 2)[2] == pytest.approx(0.0)


def test_body_velocity_command():
    # forward 1, left 0.5, up 0.2, turning left (CCW) 0.3 → FRD: forward 1, right −0.5, down −0.2, CW −0.3
    assert frames.body_velocity_to_frd(1.0, 0.5, 0.2, 0.3) == (1.0, -0.5, -0.2, -0.3)
    # a world velocity rotated into the heading frame: flying north while facing north is "forward"
    fwd, left = frames.world_velocity_to_heading_frame(0.0, 1.0, math.pi / 2)
    assert (fwd, left) == pytest.approx((1.0, 0.0))


def test_local_to_world():
    lw = frames.LocalToWorld(x=10.0, y=-2.0, z=0.5, yaw=math.pi / 2)
    # 1 m north of the origin in NED = +y of its ENU axes, rotated 90° CCW into our world = −x
    assert lw.position((1.0, 0.0, -1.0)) == pytest.approx([9.0, -2.0, 1.5])
    assert lw.velocity((1.0, 0.0, 0.0)) == pytest.approx([-1.0, 0.0, 0.0])
    assert abs(wrap_angle(lw.heading(0.0) - math.pi)) < 1e-12  # facing north = facing our −x


def test_type_mask_uses_velocity_and_yaw_rate_only():
    used = [name for bit, name in enumerate(["x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az", "force",
                                             "yaw", "yaw_rate"]) if not VELOCITY_YAW_RATE_MASK & (1 << bit)]
    assert used == ["vx", "vy", "vz", "force", "yaw_rate"]  # force bit clear = accelerations (ignored) not forces


def test_vehicle_clock_rebases_and_survives_a_reboot():
    c = VehicleClock()
    assert c.now(0.0) is None
    assert c.stamp(1000.0, 0.0) == 0.0
    assert c.stamp(1002.5, 2.5) == pytest.approx(2.5)
    assert c.now(3.0) == pytest.approx(3.0)
    assert c.stamp(0.2, 3.0) == pytest.approx(2.5)  # rebooted: the count goes on from the last stamp
    assert c.reboots == 1
    assert c.stamp(1.2, 4.0) == pytest.approx(3.5)
