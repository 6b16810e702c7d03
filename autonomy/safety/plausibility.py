"""Plausibility of the actuators and sensors: faults no timeout catches.

* :class:`SteeringMonitor`: does the steering actuator follow what the AI commands? A steering rack that jams, a motor controller that lost power or a broken linkage all show up the same way:
the measured road-wheel angle stops following the command. :class:`SteeringMonitor` runs a model of the
healthy actuator (the command reaches the rack after the dead time, then the angle moves at most at the
rack's rate) and compares the measured angle with it. An error beyond the tolerance that lasts
``fault_s`` is a fault; the safety node then demands the EBS in AS Driving. The tolerance covers the
sensor noise and bias and the model's simplification; the persistence keeps single samples from tripping it.
* :class:`FrozenSignal`: a sensor that keeps sending, on time, the very same values (a frozen driver or a
  stuck ADC). Real inertial and wheel-speed readings carry noise, so bit-identical consecutive samples
  over ``frozen_s`` are a fault. Readings that are legitimately constant (wheel speeds of 0 at rest) are
  exempt.
"""

from __future__ import annotations

import math
from collections import deque

from autonomy.safety.params import PlausibilityParams


class FrozenSignal:
    """Consecutive identical samples of one sensor.

    Args:
        frozen_s: how long the values must stay identical to be a fault [s].
    """

    def __init__(self, frozen_s: float) -> None:
        self.frozen_s = frozen_s
        self._values: tuple[float, ...] | None = None
        self._stamp: float | None = None
        self._since: float | None = None

    def update(self, stamp: float, values: tuple[float, ...], exempt: bool = False) -> bool:
        """Feed a sample (call once per new message).

        Args:
            stamp: the sample's time [s].
            values: its readings.
            exempt: the values may legitimately stay constant now (e.g. wheels at rest): no verdict.

        Returns:
            True while the sensor is frozen.
        """
        if stamp == self._stamp:
            return self.frozen
        self._stamp = stamp
        if exempt or values != self._values:
            self._values = values
            self._since = None if exempt else stamp
            return False
        if self._since is None:
            self._since = stamp
        return self.frozen

    @property
    def frozen(self) -> bool:
        return (
            self._since is not None and self._stamp is not None and self._stamp - self._since >= self.frozen_s
        )


class SteeringMonitor:
    """Expected-vs-measured steering angle check.

    Args:
        params: actuator model (dead time, rate) and fault thresholds.
    """

    def __init__(self, params: PlausibilityParams) -> None:
        self.p = params
        self._cmds: deque[tuple[float, float]] = deque()
        self._target: float | None = None
        self._expected: float | None = None
        self._t: float | None = None
        self._bad_since: float | None = None
        self.error_rad = 0.0

    def reset(self, measured_rad: float | None = None) -> None:
        """Forget the history; the model restarts at ``measured_rad`` (or at the next measurement)."""
        self._cmds.clear()
        self._target = None
        self._expected = measured_rad
        self._t = None
        self._bad_since = None
        self.error_rad = 0.0

    def command(self, stamp: float, steer_rad: float) -> None:
        """A steering request sent to the actuator at ``stamp`` [s]."""
        if math.isfinite(steer_rad) and math.isfinite(stamp):
            if self._cmds and stamp < self._cmds[-1][0]:
                return
            self._cmds.append((stamp, steer_rad))

    def step(self, now: float, measured_rad: float | None) -> bool:
        """Advance the model to ``now`` and compare with the measured angle.

        Args:
            now: time [s].
            measured_rad: latest measured road-wheel angle [rad] (None: no fresh measurement, no verdict).

        Returns:
            True while the actuator is faulty (error beyond the tolerance for at least ``fault_s``).
        """
        p = self.p
        if measured_rad is None or not math.isfinite(measured_rad):
            return self._bad_since is not None and now - self._bad_since >= p.fault_s
        if self._expected is None:
            self._expected = measured_rad
        q = self._cmds
        while q and q[0][0] + p.dead_time_s <= now + 1e-9:
            self._target = q.popleft()[1]
        if self._t is not None and self._target is not None:
            dmax = p.rate_radps * max(0.0, now - self._t)
            d = self._target - self._expected
            self._expected += -dmax if d < -dmax else dmax if d > dmax else d
        self._t = now
        self.error_rad = abs(measured_rad - self._expected)
        if self.error_rad <= p.tolerance_rad:
            self._bad_since = None
            return False
        if self._bad_since is None:
            self._bad_since = now
        return now - self._bad_since >= p.fault_s
