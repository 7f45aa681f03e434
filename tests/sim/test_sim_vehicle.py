"""The vehicle model and parameters: mixer, rotor wrench, drag, constants, validation."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from quadscout.common.geometry import GRAVITY, rpy_to_matrix
from quadscout.services.sim.controller import CascadedController
from quadscout.services.sim.params import ControllerGains, SimParams
from quadscout.services.sim.vehicle import HECTOR, drag_body, mix, motor_lag_gain, rotor_wrench

V = HECTOR
FMAX, L, KM = V.motor_thrust_max, V.arm_length, V.yaw_moment_ratio


def test_constants_are_the_thesis_values():
    assert V.mass == 1.477
    assert V.inertia == (0.01152, 0.01152, 0.0218)
    assert V.drag_force == (0.12, 0.12, 0.1)
    assert V.drag_moment == (0.0742, 0.0742, 0.0506)
    assert (V.thrust_min, V.thrust_max) == (0.0, 30.0)
    assert V.thrust_max > 2.0 * V.mass * GRAVITY  # enough margin to climb and tilt


@pytest.mark.parametrize(
    "t,tx,ty,tz", [(14.5, 0.0, 0.0, 0.0), (14.5, 0.2, -0.3, 0.05), (10.0, -0.1, 0.1, -0.08)]
)
def test_mix_inverts_the_rotor_wrench(t, tx, ty, tz):
    f = mix(t, tx, ty, tz, FMAX, L, KM)
    assert all(0.0 <= fi <= FMAX for fi in f)
    np.testing.assert_allclose(rotor_wrench(*f, L, KM), (t, tx, ty, tz), atol=1e-12)


def test_mix_gives_up_yaw_first_when_saturated():
    t, tx, tz = 26.0, 0.3, 1.0  # near full thrust, with roll, and far more yaw than fits
    f = mix(t, tx, 0.0, tz, FMAX, L, KM)
    T, rx, ry, rz = rotor_wrench(*f, L, KM)
    assert (T, rx) == pytest.approx((t, tx))
    assert 0.0 < rz < 0.1 * tz
    assert all(0.0 <= fi <= FMAX for fi in f)


def test_rotor_torque_signs():
    # front motor harder -> nose up (negative pitch torque), left harder -> positive roll torque
    assert rotor_wrench(2.0, 1.0, 1.0, 1.0, L, KM)[2] < 0
    assert rotor_wrench(1.0, 2.0, 1.0, 1.0, L, KM)[1] > 0
    assert rotor_wrench(2.0, 1.0, 2.0, 1.0, L, KM)[3] > 0


def test_drag_opposes_motion_quadratically():
    f1 = drag_body(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, *V.drag_force, *V.drag_moment)
    f2 = drag_body(2.0, 0.0, 0.0, 0.0, 0.0, 0.0, *V.drag_force, *V.drag_moment)
    assert f1[0] == pytest.approx(-0.12) and f2[0] == pytest.approx(-0.48)
    m = drag_body(0.0, 0.0, 0.0, 0.0, 0.0, -2.0, *V.drag_force, *V.drag_moment)
    assert m[5] == pytest.approx(0.0506 * 4.0)
    for vals in itertools.product((-1.5, 0.7), repeat=3):
        d = drag_body(*vals, *vals, *V.drag_force, *V.drag_moment)
        assert all(d[i] * vals[i % 3] < 0 for i in range(6))


def test_motor_lag_gain_is_the_exact_first_order_step():
    k = motor_lag_gain(V, 0.0025)
    f = 0.0
    for _ in range(round(V.motor_time_constant / 0.0025)):
        f += k * (1.0 - f)
    assert f == pytest.approx(1.0 - math.exp(-1.0), abs=0.01)


def test_controller_tilts_towards_the_commanded_velocity():
    c = CascadedController(V, ControllerGains())
    R = rpy_to_matrix(0.0, 0.0, 0.0)
    zero = (0.0, 0.0, 0.0)
    t, *_ = c.update(0.0025, (1.0, 0.0, 0.0, 0.0), R, zero, zero, zero)
    roll_d, pitch_d = c.attitude_setpoint
    assert pitch_d > 0.0 and abs(roll_d) < 1e-12
    c.reset()
    c.update(0.0025, (0.0, 1.0, 0.0, 0.0), R, zero, zero, zero)
    assert c.attitude_setpoint[0] < 0.0
    c.reset()
    # large error: the tilt limit binds; facing +y the forward command pitches too (heading frame)
    R90 = rpy_to_matrix(0.0, 0.0, math.pi / 2)
    c.update(0.0025, (3.0, 0.0, 0.0, 0.0), R90, zero, zero, zero)
    roll_d, pitch_d = c.attitude_setpoint
    assert pitch_d == pytest.approx(ControllerGains().tilt_max, abs=1e-9) and abs(roll_d) < 1e-9
    # level hover: thrust = weight
    c.reset()
    t, tx, ty, tz = c.update(0.0025, (0.0, 0.0, 0.0, 0.0), R, zero, zero, zero)
    assert t == pytest.approx(V.mass * GRAVITY) and (tx, ty, tz) == (0.0, 0.0, 0.0)


def test_params_validate():
    SimParams().validate()
    with pytest.raises(ValueError, match="truth_hz"):
        SimParams(physics_hz=400.0, truth_hz=300.0).validate()
    p = SimParams()
    assert p.physics_hz >= 240 and p.truth_hz >= 100 and p.cmd_timeout == 0.5


def test_params_load_from_a_stack_config():
    from quadscout.common.config import ConfigError, load_config

    over = ["sim.gains.tilt_max=0.3", "sim.start_pose=[1.0, 2.0, 0.5]"]
    cfg = load_config(None, over, check_services=False)
    p = cfg.service("sim")
    assert isinstance(p, SimParams) and p.gains.tilt_max == 0.3 and tuple(p.start_pose) == (1.0, 2.0, 0.5)
    with pytest.raises(ConfigError, match="physics_hz"):
        load_config(None, ["sim.physics_hz=100"], check_services=False).service("sim")
