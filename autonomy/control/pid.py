"""Speed controller: PID on the speed error with feed-forward, and anti-windup.

The feed-forward force is what the target motion needs: drag, rolling resistance and ``m a_ref``. The PID acts
on the speed error in torque units. A positive total becomes a drive torque at the wheels (limited by the motor
torque, the power and the tyres' traction), a negative one a brake request as a fraction of the full hydraulic
brake force (limited to what the tyres hold; the ADS-DV never takes torque and brake together). The integrator stops while the output saturates in the
direction the error pushes (conditional integration) and is bounded by ``integral_limit_nm``.

With ``split="load"`` the controller also distributes the force between the axles (the ADS-DV's separate
front / rear torque requests and hydraulic pressures): by the axles' grip at the estimated loads
(:func:`~autonomy.control.grip.axle_split`), so both reach the same utilisation, and the caps are the whole
car's friction instead of the fixed split's weaker axle. Of the loads now (pitch-lagged) and the loads the force
will set, the split takes the one that asks less of the rear axle (stability while the load moves).
"""

from __future__ import annotations

from dataclasses import dataclass

from autonomy.control.grip import Split, axle_force_limits, axle_split
from autonomy.control.params import SpeedPidParams
from autonomy.vehicle.params import VehicleParams

G = 9.81


@dataclass(frozen=True, slots=True)
class LongitudinalCommand:
    """Drive torque at the wheels [N m] (>= 0) and brake fraction (0..1); never both.

    ``rear_torque_share`` (driving) and ``brake_front_share`` (braking): the axle split, None for the car's
    fixed one (``split="fixed"``, or no force).
    """

    torque_nm: float
    brake: float
    rear_torque_share: float | None = None
    brake_front_share: float | None = None


class SpeedPid:
    """Speed PID with feed-forward for one car.

    Args:
        params: gains and limits; vehicle: the car.
        split: ``"load"`` (the axle split by grip, see the module docstring) or ``"fixed"`` (the car's own).
    """

    def __init__(self, params: SpeedPidParams, vehicle: VehicleParams, split: Split = "load") -> None:
        if split not in ("fixed", "load"):
            raise ValueError(f"split must be 'fixed' or 'load', got {split!r}")
        self.params = params
        self.vehicle = vehicle
        self.split: Split = split
        self.integral = 0.0  # [N m]
        self._prev_error: float | None = None

    def reset(self) -> None:
        """Forget the integrator and the derivative memory (e.g. when the AS leaves AS Driving)."""
        self.integral = 0.0
        self._prev_error = None

    def feed_forward_n(self, v_mps: float, a_ref_mps2: float) -> float:
        """Force the target motion needs at the wheels [N]: drag, rolling resistance and ``m a_ref``."""
        vp = self.vehicle
        v = max(v_mps, 0.0)
        down = vp.downforce_n(v)
        rolling = vp.rolling_resistance * (vp.mass_kg * G + down) if v > 0.05 else 0.0
        return vp.drag_n(v) + rolling + vp.mass_kg * a_ref_mps2

    def update(
        self,
        v_ref_mps: float,
        v_mps: float,
        a_ref_mps2: float,
        dt_s: float,
        ay_mps2: float = 0.0,
        ax_load_mps2: float = 0.0,
        ay_now_mps2: float | None = None,
        split_applied: bool = True,
    ) -> LongitudinalCommand:
        """One control step.

        Args:
            v_ref_mps: target speed; v_mps: measured speed [m/s].
            a_ref_mps2: target acceleration (the speed profile's slope) [m/s^2].
            dt_s: time since the last step [s].
            ay_mps2: lateral acceleration the tyres carry now [m/s^2]: it takes its share of each axle's
                friction circle from the drive and brake force.
            ax_load_mps2: the longitudinal acceleration that sets the axle loads now [m/s^2] (pitch-lagged;
                the load split only).
            ay_now_mps2: the lateral acceleration the tyres carry now, for the load split (None: ``ay_mps2``).
            split_applied: the actuators apply the requested split (False: the caps are the fixed split's
                until they do, though the shares are still requested).

        Returns:
            The torque / brake request.
        """
        p, vp = self.params, self.vehicle
        r = vp.tyre.radius_m
        if v_ref_mps <= 0.05 and v_mps < 0.3:
            # stopped and meant to stay stopped: hold the brake
            self.reset()
            return LongitudinalCommand(0.0, p.hold_brake)
        err = v_ref_mps - v_mps
        d_err = 0.0 if self._prev_error is None or dt_s <= 0 else (err - self._prev_error) / dt_s
        self._prev_error = err
        ff = self.feed_forward_n(v_mps, a_ref_mps2) * r
        cap_split: Split = self.split if split_applied else "fixed"
        drive_n, brake_n = axle_force_limits(vp, max(v_mps, 0.0), ay_mps2, p.traction_share, cap_split)
        t_max = min(vp.max_drive_torque_nm, vp.power_limit_w * r / max(v_mps, 0.5), drive_n * r)
        t_min = -min(vp.max_brake_force_n, brake_n) * r
        unclipped = ff + p.kp * err + p.ki * self.integral + p.kd * d_err
        # conditional integration: not while saturated in the direction the error pushes
        saturated_hi = unclipped >= t_max and err > 0
        saturated_lo = unclipped <= t_min and err < 0
        if dt_s > 0 and not (saturated_hi or saturated_lo) and p.ki > 0:
            self.integral += err * dt_s
            lim = p.integral_limit_nm / p.ki
            self.integral = max(-lim, min(lim, self.integral))
        total = ff + p.kp * err + p.ki * self.integral + p.kd * d_err
        total = max(t_min, min(t_max, total))
        load = self.split == "load"
        ay_split = ay_mps2 if ay_now_mps2 is None else ay_now_mps2
        force = total / r
        if total >= 0.0:
            rear = self._split(v_mps, ax_load_mps2, ay_split, force) if load and total > 0.0 else None
            return LongitudinalCommand(total, 0.0, rear_torque_share=rear)
        brake = -force / vp.max_brake_force_n
        front = self._split(v_mps, ax_load_mps2, ay_split, force) if load else None
        return LongitudinalCommand(0.0, max(0.0, min(1.0, brake)), brake_front_share=front)

    def _split(self, v_mps: float, ax_load_mps2: float, ay_mps2: float, force_n: float) -> float:
        """The axle share for ``force_n`` (rear share driving, front share braking): the split by grip at the
        loads now and at the loads the force itself will set (``m a = F``), whichever asks less of the rear
        axle. Between driving and braking the loads lag behind the force: braking on the rear-heavy loads of
        the acceleration before (or driving on the front-heavy loads of the braking) would overload the rear
        as the load moves forward, and a rear at its limit spins the car; the front-biased choice understeers
        at worst."""
        vp = self.vehicle
        now = axle_split(vp, v_mps, ax_load_mps2, ay_mps2, force_n)
        ahead = axle_split(vp, v_mps, force_n / vp.mass_kg, ay_mps2, force_n)
        return min(now, ahead) if force_n >= 0.0 else max(now, ahead)
