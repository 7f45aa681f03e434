import math

from quadscout.services.flight.params import PIDGains
from quadscout.services.flight.pid import PID


def test_pid_terms_eq_3_51():
    pid = PID(PIDGains(kp=2.0, ki=0.5, kd=0.1, integral_limit=10.0, output_limit=100.0))
    assert pid.update(1.0, 0.1) == 2.0 * 1.0 + 0.5 * 0.1 + 0.0  # no derivative kick on the first step
    out = pid.update(1.5, 0.1)
    assert math.isclose(out, 2.0 * 1.5 + 0.5 * (0.1 + 0.15) + 0.1 * (0.5 / 0.1))


def test_output_limit():
    pid = PID(PIDGains(kp=10.0, ki=0.0, kd=0.0, output_limit=0.7))
    assert pid.update(5.0, 0.1) == 0.7
    assert pid.update(-5.0, 0.1) == -0.7
    assert pid.saturated


def test_integral_clamped():
    pid = PID(PIDGains(kp=0.0, ki=1.0, kd=0.0, integral_limit=0.3, output_limit=10.0))
    for _ in range(100):
        out = pid.update(1.0, 0.1)
    assert math.isclose(out, 0.3)
    assert math.isclose(pid.integral, 0.3)


def test_no_windup_while_saturated_and_fast_recovery():
    g = PIDGains(kp=1.0, ki=1.0, kd=0.0, integral_limit=100.0, output_limit=1.0)
    pid = PID(g)
    for _ in range(200):  # long saturation: error 5, output pinned at 1
        pid.update(5.0, 0.1)
    assert pid.integral < 1.0  # conditional integration kept it small
    # When the error changes sign the output follows immediately (a wound-up integral would hold it at +1).
    assert pid.update(-0.5, 0.1) < 0.0


def test_reset_and_nonfinite():
    pid = PID(PIDGains(kp=1.0, ki=1.0, kd=1.0, integral_limit=5.0, output_limit=5.0))
    pid.update(1.0, 0.1)
    pid.reset()
    assert pid.integral == 0.0
    assert pid.update(float("nan"), 0.1) == 0.0
