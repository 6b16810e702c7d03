"""Control benchmarks: MPC and pure-pursuit step times, lane-change tracking, closed-loop laps vs. the QSS limit.

Run: ``python3 bench/bench_control.py [--tracks DIR]``. Target: a control step <= 1 ms with the MPC.

* step time: one ``ControlNode`` step (pose prediction, path lookup, steering, speed PID) on a 40 m path, and
  the MPC's QP alone, wall-clock and process CPU time;
* lane change (3.5 m over 25 m) at 8 and 14 m/s with a dynamic bicycle (magic-formula tyres): peak and final
  lateral error, peak steering rate;
* braking in a turn near the grip limit on the simulator's dynamics (13 m/s into a 15 m circle, then a
  7 m/s target): worst side slip, rear slip angle and distance off the circle of the control node's follower
  (per-axle friction circles, front slip window) against pure pursuit with a speed PID blind to the cornering
  force (the former controller);
* closed loop on FSG21 (kinematic car, ideal cone sensor, planning + control nodes): trackdrive lap times
  beside the QSS limit lap time.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import time
from pathlib import Path
from typing import Literal

import numpy as np

from autonomy import msgs, topics
from autonomy.clock import SimClock
from autonomy.control.mpc import LateralMpc, horizon_reference, wrap
from autonomy.control.node import ControlNode
from autonomy.control.params import ControlParams, MpcParams
from autonomy.control.pure_pursuit import closest_point, pure_pursuit
from autonomy.msgs import ASState, EBSState, Mission
from autonomy.planning import qss_lap_time
from autonomy.planning.geometry import discrete_curvature
from autonomy.planning.node import PlanningNode
from autonomy.planning.params import MissionParams, PlanningParams
from autonomy.runtime import Node, Runtime
from autonomy.vehicle.params import VehicleParams

VP = VehicleParams()
G = 9.81
DEFAULT_TRACKS = Path(__file__).resolve().parents[2] / "shared" / "tracks"


def stats(ms: list[float]) -> str:
    a = np.asarray(ms)
    return f"median {np.median(a):6.3f} ms  p90 {np.percentile(a, 90):6.3f} ms  max {a.max():6.3f} ms"


def node_step_times(
    controller: Literal["pure_pursuit", "mpc"], n: int = 500
) -> tuple[list[float], list[float]]:
    """Wall and CPU time of ControlNode.step in AS Driving on a curved 40 m path."""
    rt = Runtime(SimClock())
    node = ControlNode(ControlParams(), MissionParams(controller=controller), VP)
    rt.add(node)
    phi = np.linspace(0.0, 40.0 / 20.0, 81)
    xy = np.column_stack([20 * np.sin(phi), 20 - 20 * np.cos(phi)])
    wall, cpu = [], []
    for k in range(n):
        t = 0.02 * k
        if k % 5 == 0:
            rt.bus.publish(topics.PATH, msgs.Path(t, xy, np.full(81, 0.05), np.full(81, 10.0)))
        rt.bus.publish(topics.POSE, msgs.VehicleState(t, 0.0, 0.3 * math.sin(k / 20), 0.05, 9.0, 0.1, 0.4))
        rt.bus.publish(topics.AS_STATUS, msgs.ASStatus(t, ASState.DRIVING, None, EBSState.ARMED))
        t0, c0 = time.perf_counter(), time.process_time()
        node.step(t)
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    return wall[20:], cpu[20:]


def tyre(alpha: float, fz: float) -> float:
    t = VP.tyre
    b = t.B * alpha
    return t.mu * fz * math.sin(t.C * math.atan(b - t.E * (b - math.atan(b))))


def lane_change(controller: str, v: float) -> tuple[float, float, float, list[float]]:
    """Dynamic bicycle through a 3.5 m lane change: (peak error, final error, peak steer rate, solve ms)."""
    x = np.arange(-10.0, 140.0, 0.5)
    u = np.clip((x - 30.0) / 25.0, 0.0, 1.0)
    path = np.column_stack([x, 3.5 * (0.5 - 0.5 * np.cos(np.pi * u))])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    kappa = discrete_curvature(path)
    speed = np.full(len(path), v)
    mp = MpcParams()
    mpc = LateralMpc(mp, VP)
    cp_ = ControlParams()
    st = [0.0, 0.0, 0.0, 0.0, 0.0]  # x, y, yaw, vy, r
    steer = cmd = 0.0
    dt, sub = 0.02, 5
    errs, cmds, solve = [], [], []
    m, iz, lf, lr = VP.mass_kg, VP.yaw_inertia_kgm2, VP.lf_m, VP.lr_m
    fzf = m * G * VP.front_mass_fraction
    for _ in range(int(110.0 / v / dt)):
        px, py, yaw, vy, r = st
        cp = closest_point(path, s, px, py)
        t0 = time.perf_counter()
        if controller == "mpc":
            vh, kh = horizon_reference(s, kappa, speed, cp.s, v, mp.horizon, mp.dt_s)
            cmd = mpc.solve(cp.lateral, wrap(yaw - cp.heading), vy, r, cmd, vh, kh, dt).steer_rad
        else:
            target = pure_pursuit(path, px, py, yaw, v, cp_.pure_pursuit, VP, s, cp).steer_rad
            cmd = cmd + max(-VP.max_steer_rate_radps * dt, min(VP.max_steer_rate_radps * dt, target - cmd))
        solve.append((time.perf_counter() - t0) * 1e3)
        cmds.append(cmd)
        for _k in range(sub):
            h = dt / sub
            steer += max(-VP.max_steer_rate_radps * h, min(VP.max_steer_rate_radps * h, cmd - steer))
            af = steer - math.atan2(vy + lf * r, v)
            ar = -math.atan2(vy - lr * r, v)
            fyf, fyr = tyre(af, fzf), tyre(ar, m * G - fzf)
            c, sn = math.cos(yaw), math.sin(yaw)
            px, py = px + (v * c - vy * sn) * h, py + (v * sn + vy * c) * h
            yaw += r * h
            vy += ((fyf * math.cos(steer) + fyr) / m - v * r) * h
            r += (lf * fyf * math.cos(steer) - lr * fyr) / iz * h
        st = [px, py, yaw, vy, r]
        errs.append(abs(cp.lateral))
    rate = float(np.max(np.abs(np.diff(cmds)))) / dt
    return max(errs), float(np.max(errs[-20:])), rate, solve


class KinematicCar(Node):
    """Kinematic bicycle with the steering-rate limit, point-mass longitudinal model, ideal cone sensor."""

    name = "car"
    order = 10
    period_s = 0.01

    def __init__(self, track) -> None:
        super().__init__()
        self.track = track
        self.x, self.y = track.start_xy
        self.yaw = track.start_yaw
        self.v = self.steer = 0.0
        self.next_cones = 0.0
        self.crossings: list[float] = []
        hx, hy = math.cos(self.yaw), math.sin(self.yaw)
        self.line = (self.x + 6.0 * hx, self.y + 6.0 * hy, hx, hy)
        self._prev = -6.0

    def step(self, now: float) -> None:
        dt = self.period_s
        cmd = self.bus.latest(topics.CMD)
        if cmd is not None:
            rate = VP.max_steer_rate_radps * dt
            self.steer += max(-rate, min(rate, cmd.steer_rad - self.steer))
            f = min(cmd.torque_nm / VP.tyre.radius_m, VP.power_limit_w / max(self.v, 0.5))
            f -= (cmd.brake * VP.max_brake_force_n if self.v > 0 else 0.0) + VP.drag_n(self.v)
            self.v = max(0.0, self.v + f / VP.mass_kg * dt)
        beta = math.atan(VP.lr_m / VP.wheelbase_m * math.tan(self.steer))
        self.x += self.v * math.cos(self.yaw + beta) * dt
        self.y += self.v * math.sin(self.yaw + beta) * dt
        self.yaw += self.v / VP.lr_m * math.sin(beta) * dt
        lx, ly, hx, hy = self.line
        along = (self.x - lx) * hx + (self.y - ly) * hy
        if self._prev < 0.0 <= along and abs(-(self.x - lx) * hy + (self.y - ly) * hx) < 6.0:
            self.crossings.append(now)
        self._prev = along
        r = self.v * math.cos(beta) * math.tan(self.steer) / VP.wheelbase_m
        self.bus.publish(
            topics.POSE,
            msgs.VehicleState(
                now, self.x, self.y, self.yaw, self.v * math.cos(beta), self.v * math.sin(beta), r
            ),
        )
        if now >= self.next_cones:
            self.next_cones = now + 0.1
            rel = self.track.cones_xy - [self.x, self.y]
            c, s = math.cos(self.yaw), math.sin(self.yaw)
            bx, by = rel[:, 0] * c + rel[:, 1] * s, -rel[:, 0] * s + rel[:, 1] * c
            m = (np.hypot(bx, by) < 20.0) & (np.abs(np.arctan2(by, bx)) < math.radians(60))
            k = int(m.sum())
            self.bus.publish(
                topics.CONES,
                msgs.ConeDetections(
                    now,
                    np.column_stack([bx[m], by[m]]).astype(np.float32),
                    self.track.colors[m],
                    np.ones(k, np.float32),
                    np.zeros((k, 2, 2), np.float32),
                ),
            )
        state = ASState.DRIVING if now >= 1.0 else ASState.READY
        self.bus.publish(topics.AS_STATUS, msgs.ASStatus(now, state, None, EBSState.ARMED))


async def closed_loop(
    track, controller: Literal["pure_pursuit", "mpc"], laps: int
) -> tuple[list[float], dict, float, float]:
    rt = Runtime(SimClock())
    car = rt.add(KinematicCar(track))
    mp = MissionParams(controller=controller, laps=laps)
    rt.add(PlanningNode(PlanningParams(), Mission.TRACKDRIVE, VP, mp))
    rt.add(ControlNode(ControlParams(), mp, VP))
    await rt.start()
    w0 = time.perf_counter()

    def done() -> bool:
        st = rt.bus.latest(topics.MISSION_STATUS)
        return st is not None and st.finished

    t = rt.run_until(300.0, done)
    wall = time.perf_counter() - w0
    await rt.stop()
    lap_times = [float(x) for x in np.diff(car.crossings)]
    return lap_times, rt.latency_summary(), t, wall


def brake_in_turn(combined: bool) -> tuple[float, float, float]:
    """(max side slip [rad], max rear slip angle [rad], max distance off the circle [m]) of the manoeuvre."""
    from autonomy.control.node import PathFollower
    from autonomy.control.pid import SpeedPid
    from autonomy.sim.dynamics import VehicleSim

    radius, ds = 15.0, 0.5
    straight = np.column_stack([np.arange(-25.0, 0.0, ds), np.zeros(50)])
    phi = np.arange(0.0, 1.5 * math.pi, ds / radius)
    xy = np.vstack([straight, np.column_stack([radius * np.sin(phi), radius * (1.0 - np.cos(phi))])])
    kappa = np.concatenate([np.zeros(len(straight)), np.full(len(phi), 1.0 / radius)])
    speed = np.concatenate([np.full(len(straight), 13.0), np.where(phi < math.radians(25.0), 13.0, 7.0)])
    path = msgs.Path(0.0, xy, kappa, speed)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    params = ControlParams()
    follower = PathFollower(params, MissionParams(), VP)
    pid = SpeedPid(params.speed_pid, VP)
    car = VehicleSim(VP, -25.0, 0.0, 0.0)
    beta = rear = off = 0.0
    t, dt = 0.0, 0.02
    while t < 6.0:
        st = msgs.VehicleState(t, car.x, car.y, car.yaw, car.vx, car.vy, car.yaw_rate, car.ax, car.steer_rad)
        if combined:
            cmd = follower.command(path, st, t, dt)
            steer, torque, brake = cmd.steer_rad, cmd.torque_nm, cmd.brake
        else:
            pp = pure_pursuit(xy, st.x, st.y, st.yaw, st.vx, params.pure_pursuit, VP, s)
            v_ref = float(np.interp(pp.s_m + params.speed_preview_s * st.vx + 0.5, s, speed))
            lon = pid.update(v_ref, st.vx, 0.0, dt)
            steer, torque, brake = follower.rate_limited(pp.steer_rad, dt), lon.torque_nm, lon.brake
        for _ in range(4):
            car.step(dt / 4, steer, torque, brake, False)
        t += dt
        if car.vx > 3.0:
            beta = max(beta, abs(math.atan2(car.vy, car.vx)))
            rear = max(rear, abs(math.atan2(car.vy - VP.lr_m * car.yaw_rate, car.vx)))
        off = max(off, abs(math.hypot(car.x, car.y - radius) - radius) if car.x > 0.0 else abs(car.y))
    return beta, rear, off


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--tracks", default=str(DEFAULT_TRACKS))
    ap.add_argument("--laps", type=int, default=3)
    args = ap.parse_args()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# machine: {os.cpu_count()} cores, load average {load:.2f} (timings grow with other load)")
    print("# one ControlNode step (50 Hz) in AS Driving")
    for controller in ("pure_pursuit", "mpc"):
        wall, cpu = node_step_times(controller)
        print(f"control step {controller:12s} wall {stats(wall)} | cpu median {np.median(cpu):6.3f} ms")
    print("# lane change 3.5 m / 25 m, dynamic bicycle with magic-formula tyres")
    for controller in ("pure_pursuit", "mpc"):
        for v in (8.0, 14.0):
            peak, final, rate, solve = lane_change(controller, v)
            print(
                f"lane change {controller:12s} {v:4.1f} m/s  peak error {peak:5.3f} m  final {final:5.3f} m  "
                f"peak steer rate {rate:4.2f} rad/s (limit {VP.max_steer_rate_radps})  steering {stats(solve)}"
            )
    print(
        "# braking in a turn at 70 % of the grip: 13 m/s into a 15 m circle, target 7 m/s (tyre peak 0.2 rad)"
    )
    for name, combined in (("blind to cornering", False), ("friction circles", True)):
        beta, rear, off = brake_in_turn(combined)
        print(
            f"brake in turn {name:20s} max side slip {beta:5.3f} rad  max rear slip {rear:5.3f} rad  "
            f"max off the circle {off:5.2f} m"
        )
    from autonomy.sim.track import load_track

    track = load_track(Path(args.tracks) / "pacsim" / "FSG21.yaml")
    limit = qss_lap_time(track, VP)
    print(f"# closed loop, FSG21 trackdrive {args.laps} laps, kinematic car; QSS limit lap {limit:.2f} s")
    for ctrl in ("pure_pursuit", "mpc"):
        laps, latency, t_sim, wall_s = asyncio.run(closed_loop(track, ctrl, args.laps))
        lap_s = " ".join(f"{x:6.2f} s ({x / limit:4.2f}x)" for x in laps)
        print(
            f"trackdrive {ctrl:12s} laps {lap_s}   sim {t_sim:5.1f} s in {wall_s:5.1f} s wall "
            f"({t_sim / wall_s:4.1f}x real time)  planning {latency.get('planning')}  control {latency.get('control')}"
        )


if __name__ == "__main__":
    main()
