"""The control node: path and pose in, actuator requests (CMD) out, every ``1 / control.rate_hz``.

* AS Driving: steering from pure pursuit or the MPC (``MissionParams.controller``), speed from the PID with
  the speed profile's target and slope as feed-forward; with the mission's ``torque_split == "load"`` (the
  default of acceleration and the EBS test) the command carries the axle split of the torque and the brake
  force (by the axles' grip at the loads estimated from the measured acceleration, pitch-lagged like the
  car's load transfer). The drive and brake caps are the load split's (the whole car's friction) only once
  the gated command (CMD_SAFE) is seen to carry the shares to the actuators; until then the fixed split's, so
  a gate that drops them never overloads an axle. The pose is moved forward to ``now`` with its own
  velocities; the speed comes from the fresher of POSE and ODOM.
* a stale or invalid path or pose in AS Driving: no torque, brake ``stale_brake``; the steering follows the
  last path when the pose is fresh, else holds.
* outside AS Driving: zero torque, full brake, steering 0 (AS Emergency: the steering may follow the path).
* an ``inspection`` path: the steering sweeps a sine, the wheels turn at the path's speed.

The steering command is rate limited to the car's steering rate in every mode.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from autonomy import msgs, topics
from autonomy.control.grip import front_slip_window, max_front_slip
from autonomy.control.mpc import LateralMpc, horizon_reference, wrap
from autonomy.control.params import ControlParams
from autonomy.control.pid import SpeedPid
from autonomy.control.pure_pursuit import closest_point, pure_pursuit
from autonomy.msgs import ASState
from autonomy.planning.params import MissionParams
from autonomy.runtime import Node
from autonomy.vehicle.params import VehicleParams

_UNDERSTEER_MIN_GRIP_SHARE = 0.4  # the understeer lift needs this share of the grip in lateral acceleration
# the lift holds the target at no less than this: a car at the lock at standstill (staged off its path) creeps
# back onto it instead of waiting there for ever
_UNDERSTEER_CREEP_MPS = 1.0


class PathFollower:
    """Steering and speed along one path: the pure part of the control node.

    Args:
        params: control settings; mission: the mission's settings (controller choice, inspection sine);
        vehicle: the car.
    """

    def __init__(self, params: ControlParams, mission: MissionParams, vehicle: VehicleParams) -> None:
        self.params = params
        self.mission = mission
        self.vehicle = vehicle
        self.pid = SpeedPid(params.speed_pid, vehicle, mission.torque_split or "fixed")
        self.ax_load_mps2 = 0.0  # [m/s^2] measured acceleration through the car's pitch lag (axle loads)
        self._shares: tuple[float | None, float | None] = (None, None)
        self.split_applied = False  # the gated command carries the axle shares (set by the node)
        self.mpc = LateralMpc(params.mpc, vehicle) if mission.controller in ("mpc", "mpc_raceline") else None
        self.mpc_raceline_only = mission.controller == "mpc_raceline"
        self.steer_rad = 0.0
        self._path_id: int | None = None
        self._s: np.ndarray = np.zeros(0)
        self._last_index: int | None = None
        self.mpc_failures = 0
        self.understeer_lifts = 0  # cycles the speed target was held for understeer (see understeer_lift_m)

    def _arc(self, path: msgs.Path) -> np.ndarray:
        if self._path_id != id(path):
            xy = path.xy
            self._s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
            self._path_id = id(path)
            self._last_index = None
        return self._s

    def _window(self, s: np.ndarray) -> tuple[int, int] | None:
        """Segments to search for the car: around the last closest point on the same path (50 Hz steps move
        the car well under a metre), or all on a new path."""
        if self._last_index is None:
            return None
        return self._last_index - 4, self._last_index + 12

    def _lateral_demand(
        self, path: msgs.Path, s: np.ndarray, speed: np.ndarray, s_car: float, v: float, yaw_rate: float
    ) -> float:
        """Lateral acceleration the tyres must keep for [m/s^2]: the present one, or the path's just ahead
        (``lateral_preview_s``) at its planned speed if more, so that driving and braking leave the steering
        its share of the grip when the car turns in."""
        ay = abs(v * yaw_rate)
        kappa = path.curvature
        if len(kappa) != len(s) or len(s) < 2:
            return ay
        i0 = max(int(np.searchsorted(s, s_car)) - 1, 0)
        p = self.params
        preview = p.raceline_lateral_preview_s if path.kind == "raceline" else p.lateral_preview_s
        i1 = max(int(np.searchsorted(s, s_car + v * preview)) + 1, i0 + 1)
        return max(ay, float(np.max(speed[i0:i1] ** 2 * np.abs(kappa[i0:i1]))))

    def rate_limited(self, steer: float, dt: float) -> float:
        """``steer`` moved towards from the last command by at most the steering rate, clipped to the limit."""
        vp = self.vehicle
        step = vp.max_steer_rate_radps * max(dt, 0.0)
        s = max(self.steer_rad - step, min(self.steer_rad + step, steer))
        self.steer_rad = max(-vp.max_steer_rad, min(vp.max_steer_rad, s))
        return self.steer_rad

    def steer_only(self, path: msgs.Path, state: msgs.VehicleState, dt: float) -> float:
        """Pure pursuit steering along ``path`` (no speed control), rate limited."""
        if len(path.xy) < 2:
            return self.rate_limited(self.steer_rad, dt)
        s = self._arc(path)
        pp = pure_pursuit(
            path.xy, state.x, state.y, state.yaw, state.vx, self.params.pure_pursuit, self.vehicle, s
        )
        return self.rate_limited(pp.steer_rad, dt)

    def command(
        self, path: msgs.Path, state: msgs.VehicleState, now: float, dt: float
    ) -> msgs.ControlCommand:
        """Track ``path`` from ``state`` (map frame, already at ``now``).

        Args:
            path: a valid path with at least two points and a speed profile.
            state: the car's state; now: time [s]; dt: time since the last command [s].

        Returns:
            The actuator request.
        """
        vp, p = self.vehicle, self.params
        v = max(state.vx, 0.0)
        if path.kind == "inspection":
            m = self.mission
            target = float(path.speed[0]) if len(path.speed) else 0.0
            sweep = m.inspection_steer_amplitude_rad * math.sin(
                2.0 * math.pi * m.inspection_steer_freq_hz * now
            )
            lon = self.pid.update(target, v, 0.0, dt)
            steer_i = self.rate_limited(sweep if target > 0.0 else 0.0, dt)
            return msgs.ControlCommand(
                now, steer_i, lon.torque_nm, lon.brake, target, lon.rear_torque_share, lon.brake_front_share
            )
        xy = path.xy
        s = self._arc(path)
        speed = path.speed if len(path.speed) == len(xy) else np.zeros(len(xy))
        cp = closest_point(xy, s, state.x, state.y, self._window(s))
        self._last_index = cp.index
        preview = p.raceline_speed_preview_s if path.kind == "raceline" else p.speed_preview_s
        s_look = cp.s + preview * v + 0.5
        v_ref = float(np.interp(s_look, s, speed))
        ds = 1.0
        dv = float(np.interp(s_look + ds, s, speed)) - float(np.interp(max(s_look - ds, 0.0), s, speed))
        a_ref = 0.0 if s_look >= s[-1] else v_ref * dv / (2.0 * ds)
        steer: float | None = None
        if self.mpc is not None and (path.kind == "raceline" or not self.mpc_raceline_only):
            mp = p.mpc
            kappa = path.curvature if len(path.curvature) == len(xy) else np.zeros(len(xy))
            vh, kh = horizon_reference(s, kappa, speed, cp.s, max(v, 0.5), mp.horizon, mp.dt_s)
            res = self.mpc.solve(
                cp.lateral, wrap(state.yaw - cp.heading), state.vy, state.yaw_rate, self.steer_rad, vh, kh, dt
            )
            if res.ok:
                steer = res.steer_rad
            else:
                self.mpc_failures += 1
        if steer is None:
            kappa_pp = path.curvature if len(path.curvature) == len(xy) else None
            pp = pure_pursuit(xy, state.x, state.y, state.yaw, v, p.pure_pursuit, vp, s, cp, kappa_pp)
            steer = pp.steer_rad
        rear_slip = -math.atan2(state.vy - vp.lr_m * state.yaw_rate, max(v, 1.0))
        slip_max = max_front_slip(
            vp, v, state.ax, p.front_max_utilisation, rear_slip, (0.8, 0.95), *self._shares
        )
        lo, hi = front_slip_window(vp, v, state.vy, state.yaw_rate, slip_max)
        at_lock = abs(steer) >= vp.max_steer_rad - 1e-3
        clipped = steer - hi if steer > hi else (lo - steer if steer < lo else 0.0)
        steer = max(lo, min(hi, steer))
        if (
            path.kind != "raceline"
            and abs(cp.lateral) > p.understeer_lift_m
            and v_ref > v
            and (
                at_lock
                or (clipped > 0.02 and abs(v * state.yaw_rate) > _UNDERSTEER_MIN_GRIP_SHARE * vp.tyre.mu * 9.81)
            )
        ):
            # understeer: the car corners hard and is off the path with the steering it needs past the front
            # tyres' window (more speed needs more lateral force and takes load off the front axle), or past
            # the steering lock (the car cannot turn tighter, more speed only widens its circle)
            v_ref, a_ref = min(v_ref, max(v, _UNDERSTEER_CREEP_MPS)), 0.0
            self.understeer_lifts += 1
        ax_load = self._load_transfer(state.ax, dt)
        lon = self.pid.update(
            v_ref,
            v,
            a_ref,
            dt,
            self._lateral_demand(path, s, speed, cp.s, v, state.yaw_rate),
            ax_load,
            abs(v * state.yaw_rate),
            self.split_applied,
        )
        self._shares = (lon.rear_torque_share, lon.brake_front_share)
        return msgs.ControlCommand(
            now,
            self.rate_limited(steer, dt),
            lon.torque_nm,
            lon.brake,
            v_ref,
            lon.rear_torque_share,
            lon.brake_front_share,
        )

    def _load_transfer(self, ax_mps2: float, dt: float) -> float:
        """The measured acceleration moved through the car's pitch lag: what sets the axle loads now."""
        if not math.isfinite(ax_mps2):
            return self.ax_load_mps2
        tau = self.vehicle.load_transfer_time_constant_s
        a = 1.0 - math.exp(-max(dt, 0.0) / tau) if tau > 0.0 else 1.0
        self.ax_load_mps2 += a * (ax_mps2 - self.ax_load_mps2)
        return self.ax_load_mps2


def predict(state: msgs.VehicleState, now: float) -> msgs.VehicleState:
    """``state`` moved forward to ``now`` with its velocities (constant turn), at most 0.2 s."""
    dt = max(0.0, min(0.2, now - state.stamp))
    if dt == 0.0:
        return state
    yaw = state.yaw + state.yaw_rate * dt
    ym = state.yaw + 0.5 * state.yaw_rate * dt
    c, s = math.cos(ym), math.sin(ym)
    return dataclasses.replace(
        state,
        stamp=now,
        x=state.x + (state.vx * c - state.vy * s) * dt,
        y=state.y + (state.vx * s + state.vy * c) * dt,
        yaw=yaw,
    )


class ControlNode(Node):
    """Path tracking at ``control.rate_hz``."""

    name = "control"
    order = 45
    critical = True
    shutdown_stage = 0

    def __init__(self, params: ControlParams, mission_params: MissionParams, vehicle: VehicleParams) -> None:
        """Args:
        params: control settings (``settings.control``).
        mission_params: the mission's settings (``settings.mission(mission)``): ``controller`` picks pure
            pursuit or the MPC.
        vehicle: the car.
        """
        super().__init__()
        self.params = params
        self.vehicle = vehicle
        self.period_s = 1.0 / params.rate_hz
        self.follower = PathFollower(params, mission_params, vehicle)
        self._last_t: float | None = None
        self.last_cmd: msgs.ControlCommand | None = None

    @classmethod
    def from_settings(cls, settings: Any, mission: msgs.Mission) -> ControlNode:
        """A node configured from the settings tree for ``mission``."""
        return cls(settings.control, settings.mission(mission).for_mission(mission), settings.vehicle)

    def _state(self, now: float) -> msgs.VehicleState | None:
        bus, p = self.bus, self.params
        pose = bus.fresh(topics.POSE, now, p.pose_max_age_s)
        if pose is None or not pose.valid:
            return None
        if not all(map(math.isfinite, (pose.x, pose.y, pose.yaw, pose.vx, pose.vy, pose.yaw_rate))):
            return None
        odom = bus.fresh(topics.ODOM, now, p.pose_max_age_s)
        if odom is not None and odom.valid and odom.stamp > pose.stamp and math.isfinite(odom.vx):
            pose = msgs.VehicleState(
                pose.stamp,
                pose.x,
                pose.y,
                pose.yaw,
                odom.vx,
                odom.vy,
                odom.yaw_rate,
                odom.ax,
                pose.steer_rad,
                True,
                pose.frame,
            )
        return predict(pose, now)

    def step(self, now: float) -> None:
        bus, p = self.bus, self.params
        dt = self.period_s if self._last_t is None else max(0.0, now - self._last_t)
        self._last_t = now
        f = self.follower
        if not f.split_applied:
            safe = bus.latest(topics.CMD_SAFE)
            f.split_applied = safe is not None and (
                safe.rear_torque_share is not None or safe.brake_front_share is not None
            )
        status = bus.latest(topics.AS_STATUS)
        as_state = status.state if status is not None else None
        path = bus.fresh(topics.PATH, now, p.path_max_age_s)
        usable = path is not None and path.valid and len(path.xy) >= 2 and np.isfinite(path.xy).all()
        state = self._state(now)
        if as_state is not ASState.DRIVING:
            f.pid.reset()
            if as_state is ASState.EMERGENCY and usable and state is not None:
                assert path is not None
                steer = f.steer_only(path, state, dt)
            else:
                steer = f.rate_limited(0.0, dt)
            cmd = msgs.ControlCommand(now, steer, 0.0, 1.0, 0.0)
        elif state is None or not usable:
            f.pid.reset()
            if state is not None and path is not None and len(path.xy) >= 2 and np.isfinite(path.xy).all():
                steer = f.steer_only(path, state, dt)
            else:
                steer = f.rate_limited(f.steer_rad, dt)
            cmd = msgs.ControlCommand(now, steer, 0.0, p.stale_brake, 0.0)
        else:
            assert path is not None
            cmd = f.command(path, state, now, dt)
        self.last_cmd = cmd
        bus.publish(topics.CMD, cmd)
