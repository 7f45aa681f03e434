"""PID loop of eqs. 3.51-3.53 with anti-windup and output limits.

    u = Kp e + Ki ∫e dt + Kd de/dt                                     (3.51-3.53)

Anti-windup, two measures:
  * the integral term Ki ∫e is clamped to ±integral_limit;
  * conditional integration: while the output is saturated, the integral is not grown in the direction
    that drives the output further into saturation.
The derivative is of the error; the first update after a reset has no derivative (no kick).
"""

from __future__ import annotations

import math

from quadscout.services.flight.params import PIDGains


def _clamp(v: float, limit: float) -> float:
    return max(-limit, min(limit, v))


class PID:
    """One PID loop. `update(error, dt)` returns the clamped output."""

    def __init__(self, gains: PIDGains) -> None:
        self.gains = gains
        self.integral = 0.0  # ∫e dt (error units · s)
        self._prev_error: float | None = None
        self.saturated = False
        self.last_output = 0.0

    def reset(self) -> None:
        self.integral = 0.0
        self._prev_error = None
        self.saturated = False
        self.last_output = 0.0

    def update(self, error: float, dt: float) -> float:
        """Output for `error` after `dt` seconds (dt <= 0: no integration, no derivative)."""
        g = self.gains
        if not math.isfinite(error):
            return 0.0
        derivative = 0.0
        if dt > 0.0 and self._prev_error is not None:
            derivative = (error - self._prev_error) / dt
        self._prev_error = error
        p_term = g.kp * error
        d_term = g.kd * derivative
        i_term = g.ki * self.integral
        if dt > 0.0 and g.ki > 0.0:
            trial = self.integral + error * dt
            trial_i = _clamp(g.ki * trial, g.integral_limit)
            unsat = p_term + trial_i + d_term
            # Conditional integration: do not integrate further into saturation.
            if abs(unsat) <= g.output_limit or (unsat > 0) != (error > 0):
                self.integral = trial_i / g.ki
                i_term = trial_i
        out = p_term + i_term + d_term
        self.saturated = abs(out) > g.output_limit
        self.last_output = _clamp(out, g.output_limit)
        return self.last_output
