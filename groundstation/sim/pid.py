"""The firmware's PID regulator and its second-order low-pass filter, as the stabilizer runs them.

Written from the structure of the Crazyflie firmware's ``utils/src/pid.c`` and ``filter.c``
(release 2026.08); no code copied. What matters for the closed-loop behaviour:

- the derivative acts on the *measurement*, not the error (no derivative kick on a setpoint
  step), optionally through a 2-pole Butterworth low-pass (``lpf2p``);
- the integral is clamped to ``i_limit`` (``0`` = unclamped; the firmware's default for PIDs
  that never set one is 5000, i.e. practically unclamped: wind-up is real);
- the feed-forward term multiplies the *desired* value;
- the sum is clamped to ``output_limit`` (``0`` = unclamped);
- ``reset`` zeroes error, integral and derivative and primes the previous measurement, but
  leaves the filter alone; ``reset_filter`` re-initialises the filter (zero state).

Plain floats throughout: this runs 6 times at 500 Hz and 6 times at 100 Hz per simulated drone.
"""

from __future__ import annotations

import math

DEFAULT_INTEGRATION_LIMIT = 5000.0  # DEFAULT_PID_INTEGRATION_LIMIT
DEFAULT_OUTPUT_LIMIT = 0.0  # DEFAULT_PID_OUTPUT_LIMIT: no limit


class Lpf2p:
    """Two-pole Butterworth low-pass, bilinear transform, direct form II (``lpf2p*``)."""

    __slots__ = ("a1", "a2", "b0", "b1", "b2", "d1", "d2")

    def __init__(self, sample_hz: float, cutoff_hz: float):
        self.b0 = self.b1 = self.b2 = self.a1 = self.a2 = 0.0
        self.d1 = self.d2 = 0.0
        self.set_cutoff(sample_hz, cutoff_hz)

    def set_cutoff(self, sample_hz: float, cutoff_hz: float) -> None:
        if cutoff_hz <= 0.0:  # the firmware leaves a filter with a bad cutoff untouched
            return
        ohm = math.tan(math.pi * cutoff_hz / sample_hz)
        k = 2.0 * math.cos(math.pi / 4.0) * ohm  # sqrt(2) * ohm
        c = 1.0 + k + ohm * ohm
        self.b0 = ohm * ohm / c
        self.b1 = 2.0 * self.b0
        self.b2 = self.b0
        self.a1 = 2.0 * (ohm * ohm - 1.0) / c
        self.a2 = (1.0 - k + ohm * ohm) / c
        self.d1 = self.d2 = 0.0

    def apply(self, sample: float) -> float:
        d0 = sample - self.d1 * self.a1 - self.d2 * self.a2
        if not math.isfinite(d0):  # a bad sample must not poison the filter state
            d0 = sample
        out = d0 * self.b0 + self.d1 * self.b1 + self.d2 * self.b2
        self.d2 = self.d1
        self.d1 = d0
        return out

    def reset(self, sample: float) -> float:
        """Prime the state so that a constant ``sample`` passes through unchanged."""
        value = sample / (self.b0 + self.b1 + self.b2)
        self.d1 = self.d2 = value
        return self.apply(sample)


class Pid:
    """One PID axis (``PidObject``); gains are plain attributes so parameters can write them."""

    __slots__ = (
        "cutoff_hz",
        "d_filter",
        "deriv",
        "desired",
        "dt",
        "error",
        "filter_enabled",
        "i_limit",
        "integ",
        "kd",
        "kff",
        "ki",
        "kp",
        "out_d",
        "out_ff",
        "out_i",
        "out_p",
        "output_limit",
        "prev_measured",
        "sample_hz",
    )

    def __init__(
        self,
        kp: float,
        ki: float,
        kd: float,
        kff: float,
        dt: float,
        *,
        sample_hz: float,
        cutoff_hz: float = 0.0,
        filter_enabled: bool = False,
        i_limit: float = DEFAULT_INTEGRATION_LIMIT,
        output_limit: float = DEFAULT_OUTPUT_LIMIT,
    ):
        self.kp, self.ki, self.kd, self.kff = kp, ki, kd, kff
        self.dt = dt
        self.i_limit = i_limit
        self.output_limit = output_limit
        self.desired = 0.0
        self.error = self.prev_measured = self.integ = self.deriv = 0.0
        self.out_p = self.out_i = self.out_d = self.out_ff = 0.0
        self.sample_hz = sample_hz
        self.cutoff_hz = cutoff_hz
        self.filter_enabled = filter_enabled
        self.d_filter: Lpf2p | None = None
        self.reset_filter()

    def update(self, measured: float, is_yaw_angle: bool = False) -> float:
        """One update against ``self.desired`` (set it first); returns the clamped output."""
        desired = self.desired
        error = desired - measured
        delta = self.prev_measured - measured
        if is_yaw_angle:
            if error > 180.0:
                error -= 360.0
            elif error < -180.0:
                error += 360.0
            if delta > 180.0:
                delta -= 360.0
            elif delta < -180.0:
                delta += 360.0
        self.error = error
        out_p = self.kp * error
        dt = self.dt
        deriv = delta / dt
        if self.d_filter is not None:
            deriv = self.d_filter.apply(deriv)
        if math.isnan(deriv):
            deriv = 0.0
        self.deriv = deriv
        out_d = self.kd * deriv
        integ = self.integ + error * dt
        lim = self.i_limit
        if lim != 0.0:
            if integ > lim:
                integ = lim
            elif integ < -lim:
                integ = -lim
        self.integ = integ
        out_i = self.ki * integ
        out_ff = self.kff * desired
        self.out_p, self.out_d, self.out_i, self.out_ff = out_p, out_d, out_i, out_ff
        out = out_p + out_d + out_i + out_ff
        lim = self.output_limit
        if lim != 0.0:
            if out > lim:
                out = lim
            elif out < -lim:
                out = -lim
        self.prev_measured = measured
        return out

    def reset(self, actual: float) -> None:
        """``pidReset``: forget the error history; the next derivative starts from ``actual``."""
        self.error = 0.0
        self.prev_measured = actual
        self.integ = 0.0
        self.deriv = 0.0

    def reset_filter(self) -> None:
        """``filterReset``: a fresh derivative filter (or none when disabled)."""
        if self.filter_enabled:
            if self.d_filter is None:
                self.d_filter = Lpf2p(self.sample_hz, self.cutoff_hz)
            else:
                self.d_filter.set_cutoff(self.sample_hz, self.cutoff_hz)
        else:
            self.d_filter = None
