"""Control parameters (config/autonomy.yaml, section ``control``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from autonomy.config import Params, param


class PurePursuitParams(Params):
    lookahead_min_m: float = param(2.5, 0.5, 20.0, "m", tunable=True)
    lookahead_gain_s: float = param(0.35, 0.0, 3.0, "s", "look-ahead = min + gain * speed", tunable=True)
    lookahead_max_m: float = param(
        4.5, 1.0, 50.0, "m", "longest look-ahead (more cuts corners)", tunable=True
    )
    curve_offset_m: float = param(
        0.25,
        0.02,
        2.0,
        "m",
        "tight turns: the look-ahead shrinks to sqrt(2 offset / curvature), the chord's offset from the arc",
        tunable=True,
    )
    lookahead_floor_m: float = param(
        2.5, 0.3, 10.0, "m", "shortest look-ahead in tight turns (may be below lookahead_min_m)", tunable=True
    )


class SpeedPidParams(Params):
    kp: float = param(400.0, 0.0, 10000.0, "N m/(m/s)", tunable=True)
    ki: float = param(80.0, 0.0, 10000.0, "N m/m", tunable=True)
    kd: float = param(0.0, 0.0, 1000.0, "N m/(m/s^2)", tunable=True)
    integral_limit_nm: float = param(300.0, 0.0, 5000.0, "N m")
    hold_brake: float = param(0.3, 0.0, 1.0, "", "brake held at standstill when the target speed is zero")
    traction_share: float = param(
        0.9, 0.3, 1.5, "", "drive / brake force cap as a share of the tyres' friction (with downforce)"
    )


class MpcParams(Params):
    """Linear time-varying MPC on the dynamic bicycle model (lateral; speed stays with the PID)."""

    horizon: int = param(20, 5, 100, "", "prediction steps")
    dt_s: float = param(0.05, 0.01, 0.2, "s", "prediction step")
    q_lateral: float = param(10.0, 0.0, 1e4, "1/m^2", "weight of the lateral error", tunable=True)
    q_heading: float = param(30.0, 0.0, 1e4, "1/rad^2", "weight of the heading error", tunable=True)
    q_steer: float = param(1.0, 0.0, 1e4, "1/rad^2", "weight of the steering off its steady-state value")
    r_steer_rate: float = param(0.5, 1e-4, 1e4, "s^2/rad^2", "weight of the steering rate", tunable=True)
    terminal_weight: float = param(5.0, 1.0, 100.0, "", "factor on the last step's errors")
    min_speed_mps: float = param(2.0, 0.5, 10.0, "m/s", "the model's speed floor (the dynamics are 1/v)")
    rear_max_utilisation: float = param(
        0.95,
        0.3,
        2.0,
        "",
        "stability envelope: the predicted rear slip keeps the model's rear force within this share of what "
        "the axle can carry (soft: a slack costed by envelope_weight)",
        tunable=True,
    )
    envelope_weight: float = param(100.0, 0.0, 1e6, "s/m", "weight of the envelope's slack (a linear penalty)")
    tyre_stiffness: Literal["origin", "operating"] = Field(
        default="origin",
        description=(
            "the model's cornering stiffness: 'origin' the magic formula's at zero slip, 'operating' each "
            "step's secant stiffness where it corners, brakes or drives, with the states of steady cornering "
            "as references (holds the line near the grip limit; in simulation it let the car slide in 2 of 65 "
            "trackdrive runs: see autonomy/control/mpc.py)"
        ),
    )


class ControlParams(Params):
    rate_hz: float = param(50.0, 10.0, 200.0, "Hz")
    pure_pursuit: PurePursuitParams = PurePursuitParams()
    speed_pid: SpeedPidParams = SpeedPidParams()
    mpc: MpcParams = MpcParams()
    path_max_age_s: float = param(0.5, 0.05, 5.0, "s", "older path: brake")
    pose_max_age_s: float = param(0.1, 0.01, 2.0, "s", "older pose (and odometry): brake")
    stale_brake: float = param(0.6, 0.0, 1.0, "", "brake request when the path or pose is stale or invalid")
    speed_preview_s: float = param(
        0.3,
        0.0,
        2.0,
        "s",
        "the target speed is read this far ahead of the car on the local paths (0.15 s: autocross 3 % faster "
        "with ideal perception, but with full perception the path tightens late in chicanes and the car "
        "brushes cones)",
        tunable=True,
    )
    raceline_speed_preview_s: float = param(
        0.15,
        0.0,
        2.0,
        "s",
        "the same on the closed raceline (its profile keeps each axle in its friction circle, as the PID's caps "
        "do): about the actuators' and the pitch's lags",
        tunable=True,
    )
    lateral_preview_s: float = param(
        0.4,
        0.0,
        2.0,
        "s",
        "drive and brake leave the tyres the path's lateral force this far ahead",
        tunable=True,
    )
    raceline_lateral_preview_s: float = param(
        0.1,
        0.0,
        2.0,
        "s",
        "the same on the closed raceline: its speed profile already brakes within each axle's friction "
        "circle, and a longer preview takes brake force the profile counts on (the car runs into turns fast)",
        tunable=True,
    )
    understeer_lift_m: float = param(
        0.2,
        0.0,
        5.0,
        "m",
        "on a local path, a car this far off it while the front tyres limit its steering gets no more speed "
        "(the steering it needs is past the grip window: accelerating only takes front load away)",
        tunable=True,
    )
    front_max_utilisation: float = param(
        0.92,
        0.5,
        0.99,
        "",
        "steering keeps the front slip angle where the tyres give at most this share of their lateral grip",
        tunable=True,
    )
