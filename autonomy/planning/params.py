"""Planning parameters (config/autonomy.yaml, section ``planning``) and per-mission settings
(config/missions/*.yaml)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from autonomy.config import Params, param
from autonomy.msgs import Mission


class CenterlineParams(Params):
    """Colour-aware Delaunay centreline."""

    min_width_m: float = param(2.0, 0.5, 10.0, "m", "narrowest blue-yellow edge taken as a track crossing")
    max_width_m: float = param(7.5, 1.0, 20.0, "m", "widest blue-yellow edge taken as a track crossing")
    fan_max_width_m: float = param(
        9.5,
        1.0,
        25.0,
        "m",
        "widest one that shares a cone with a narrower crossing (the fan of a wide hairpin)",
    )
    max_step_m: float = param(7.0, 1.0, 20.0, "m", "longest step between two centre points of the walk")
    max_turn_rad: float = param(0.9, 0.1, 3.0, "rad", "largest heading change between two steps")
    max_tangent_turn_rad: float = param(
        1.4,
        0.1,
        3.0,
        "rad",
        "largest angle of a crossing's track direction to the walk (a hairpin's fan)",
    )
    turn_weight_m: float = param(4.0, 0.0, 50.0, "m/rad", "walk cost of a heading change, per radian")
    first_point_max_m: float = param(9.0, 1.0, 30.0, "m", "farthest first centre point from the car")
    start_behind_m: float = param(2.5, 0.0, 10.0, "m", "the walk starts this far behind the car")


class BoundaryParams(Params):
    """Colour-free boundary growth (sector search, cross-track pairing, virtual cones)."""

    track_width_m: float = param(3.5, 2.0, 8.0, "m", "typical track width, for virtual cones", tunable=True)
    min_width_m: float = param(2.2, 1.0, 8.0, "m", "narrowest accepted track width")
    max_width_m: float = param(6.5, 2.0, 15.0, "m", "widest accepted track width")
    max_gap_m: float = param(6.5, 1.0, 20.0, "m", "farthest next cone along a boundary")
    min_gap_m: float = param(0.8, 0.1, 5.0, "m", "nearest next cone along a boundary")
    sector_rad: float = param(1.05, 0.2, 2.0, "rad", "half opening of the search sector ahead")
    turn_weight: float = param(2.0, 0.0, 20.0, "", "cost of the sector angle, per rad^2 (cost unit: gap)")
    width_weight: float = param(1.0, 0.0, 20.0, "1/m", "cost of a width off the typical width")
    color_weight: float = param(1.5, 0.0, 20.0, "", "cost of a cone whose colour says the other side")
    max_virtual: int = param(3, 0, 20, "", "virtual cones in a row before a boundary ends")
    min_real_fraction: float = param(0.5, 0.0, 1.0, "", "share of real cones a valid boundary needs")
    first_cone_max_m: float = param(8.0, 1.0, 30.0, "m", "farthest first cone from the car")


class LocalLineParams(Params):
    """Curvature-limited local path: a centre path sharper than the car can steer is shifted inside the lane."""

    trigger_curvature_1pm: float = param(
        0.28, 0.05, 2.0, "1/m", "a centre path sharper than this is re-optimised inside the lane"
    )
    narrow_width_m: float = param(
        2.8, 0.0, 10.0, "m", "so is one where the lane is narrower (the line keeps to the middle of it)"
    )
    trigger_offset_m: float = param(
        0.3, 0.05, 5.0, "m", "so is the centre path when the previous path beside the car is this far off it"
    )
    max_curvature_1pm: float = param(
        0.2, 0.05, 2.0, "1/m", "the re-optimised path stays under this curvature where the lane allows"
    )
    max_centre_curvature_1pm: float = param(
        0.6,
        0.1,
        3.0,
        "1/m",
        "a lane whose centre is sharper than this (tighter than any hairpin) is not valid",
    )
    stitch_m: float = param(
        1.0, 0.0, 10.0, "m", "the new path keeps the previous one up to this far past the car"
    )
    stitch_tolerance_m: float = param(
        0.5, 0.05, 5.0, "m", "a car farther than this from the previous path starts the new one where it is"
    )
    clearance_m: float = param(
        1.0, 0.5, 3.0, "m", "distance kept to the boundary lines and cones (half the car width, cone, margin)"
    )
    outside_clearance_m: float = param(
        1.3, 0.5, 3.0, "m", "the same on the outside of a turn, where the car's front corner swings out"
    )
    ds_m: float = param(1.0, 0.3, 5.0, "m", "station spacing of the optimisation")
    iterations: int = param(8, 1, 50, "", "most Gauss-Newton steps")
    race_curvature_1pm: float = param(
        0.08, 0.0, 2.0, "1/m", "a mission that cuts its turns lowers the curvature beyond this where the lane has room"
    )
    race_clearance_m: float = param(
        1.3,
        0.5,
        3.0,
        "m",
        "distance every line of a mission that cuts its turns keeps to the boundary lines and cones (instead of "
        "clearance_m; not in a hairpin, see race_hairpin_curvature_1pm)",
    )
    race_outside_clearance_m: float = param(
        1.7, 0.5, 3.0, "m", "the same on the outside of a turn"
    )
    race_hairpin_curvature_1pm: float = param(
        0.45,
        0.0,
        3.0,
        "1/m",
        "where the lane's centre turns sharper than this (a hairpin, whose line needs all of the lane's room) a "
        "mission that cuts its turns keeps clearance_m and outside_clearance_m",
    )
    race_stitch_m: float = param(
        3.0,
        0.0,
        10.0,
        "m",
        "a mission that cuts its turns keeps the previous line up to this far past the car (stitch_m for the "
        "others): the cut moves as the lane ahead comes into view, and a line that changed under the car at once "
        "left it turning the old way",
    )


class RacelineParams(Params):
    """Minimum-curvature raceline (QP with OSQP)."""

    ds_m: float = param(1.0, 0.2, 5.0, "m", "station spacing of the optimisation")
    margin_m: float = param(0.5, 0.0, 2.0, "m", "clearance to the cones beyond half the car width")
    iterations: int = param(12, 1, 50, "", "most QP solves, each about the previous line")
    max_step_m: float = param(0.8, 0.1, 5.0, "m", "trust region: largest lateral shift per iteration")
    grip_scale: float = param(
        0.85, 0.3, 1.0, "", "share of the tyre grip the raceline speed uses", tunable=True
    )
    turn_share: float = param(
        0.85,
        0.3,
        1.0,
        "",
        "the raceline's curvature stays within this share of the car's tightest turn (full steering), where "
        "the track is wide enough: room for the steering to correct in hairpins",
    )
    join_s: float = param(
        1.5,
        0.0,
        10.0,
        "s",
        "the first raceline window starts at the car's pose and merges into the line over this time at the "
        "car's speed (at least 15 m): no steering step where the car meets the line",
    )
    learn_step: float = param(
        0.02,
        0.0,
        0.1,
        "",
        "lap by lap, each raceline station's grip share rises by this where the car kept to the line on the "
        "lap before (0: the whole race at grip_scale)",
        tunable=True,
    )
    learn_max: float = param(
        0.91, 0.3, 1.0, "", "the highest grip share the raceline learns (at least grip_scale)", tunable=True
    )
    learn_ok_m: float = param(
        0.2,
        0.0,
        2.0,
        "m",
        "a station whose car kept within this of the line may take more grip",
        tunable=True,
    )
    learn_bad_m: float = param(
        0.35,
        0.0,
        2.0,
        "m",
        "where the car left the line by more than this, the grip share of the stations before falls back by "
        "two steps (not below grip_scale)",
        tunable=True,
    )
    learn_clear_m: float = param(
        0.25,
        0.0,
        2.0,
        "m",
        "a station where the car's footprint came nearer a cone than this takes no more grip; nearer than half "
        "of it, it falls back as for learn_bad_m",
        tunable=True,
    )
    learn_ahead_m: float = param(
        15.0,
        0.0,
        60.0,
        "m",
        "a deviation counts against the grip of the stations up to this far before it (the speed of a "
        "corner's entry shows on its exit)",
    )


class SpeedParams(Params):
    """Speed profile limits of the planned paths (the QSS lap time uses the car's full grip instead)."""

    accel_mps2: float = param(8.0, 0.5, 20.0, "m/s^2", "longitudinal acceleration budget", tunable=True)
    ds_m: float = param(0.5, 0.1, 5.0, "m", "spacing of the published path points")
    exit_hold_m: float = param(
        3.0, 0.0, 20.0, "m", "a turn's curvature limits the speed this far past its end", tunable=True
    )
    grip_scale: float = param(
        0.9,
        0.3,
        1.0,
        "",
        "share of the tyres' friction the budgeted profiles' per-axle limits assume while braking or driving in"
        " a turn (keep it at or below control.speed_pid.traction_share, the speed controller's cap)",
    )
    downforce_share: float = param(
        0.0,
        0.0,
        1.0,
        "",
        "share of the downforce's extra grip the lateral budget grows by with speed: a_lat (1 + share F_down / m g)"
        " (0: a constant lateral_accel_mps2)",
        tunable=True,
    )
    steer_rate_share: float = param(
        0.5,
        0.0,
        1.0,
        "",
        "share of the steering rate a local path's curvature change may take at speed (0: no such limit)",
        tunable=True,
    )


class MemoryParams(Params):
    """Local cone memory used when no SLAM map arrives."""

    assoc_radius_m: float = param(1.0, 0.1, 5.0, "m", "a detection nearer than this updates a cone")
    max_cones: int = param(2000, 10, 100000, "", "memory size (oldest dropped first)")
    min_hits: int = param(2, 1, 20, "", "detections before a remembered cone is used")
    recent_s: float = param(
        0.25,
        0.0,
        5.0,
        "s",
        "remembered cones seen this recently that the unclosed SLAM map lacks extend the lane known ahead",
    )
    recent_min_hits: int = param(3, 1, 20, "", "sightings before such a cone counts")


class PlanningParams(Params):
    max_speed_mps: float = param(20.0, 0.5, 30.0, "m/s", "speed cap while the map is unknown", tunable=True)
    lateral_accel_mps2: float = param(11.5, 1.0, 20.0, "m/s^2", "lateral acceleration budget", tunable=True)
    decel_mps2: float = param(12.0, 1.0, 20.0, "m/s^2", "braking budget", tunable=True)
    rate_hz: float = param(10.0, 1.0, 50.0, "Hz")
    horizon_m: float = param(40.0, 5.0, 200.0, "m", "length of the planned path ahead of the car")
    crop_radius_m: float = param(35.0, 5.0, 200.0, "m", "cones farther than this from the car are ignored")
    min_path_m: float = param(4.0, 0.5, 50.0, "m", "a shorter path is not valid")
    min_clear_path_m: float = param(
        10.0, 1.0, 100.0, "m", "a lane with a cone inside it must be clear for this long to be valid"
    )
    max_curvature_1pm: float = param(0.4, 0.05, 2.0, "1/m", "a sharper path is not valid")
    pose_max_age_s: float = param(0.2, 0.01, 5.0, "s", "older pose: no new path")
    map_max_age_s: float = param(2.0, 0.1, 60.0, "s", "older map: use the local memory")
    centerline: CenterlineParams = CenterlineParams()
    boundaries: BoundaryParams = BoundaryParams()
    local_line: LocalLineParams = LocalLineParams()
    raceline: RacelineParams = RacelineParams()
    speed: SpeedParams = SpeedParams()
    memory: MemoryParams = MemoryParams()


# Rule values (FS Rules 2025 D4-D8, see shared/RULES.md) that a mission uses when its settings leave them unset.
_RULE_DEFAULTS: dict[Mission, dict[str, float | int | str]] = {
    Mission.ACCELERATION: {
        "laps": 0,
        "start_line_m": 0.3,
        "stop_after_finish_m": 60.0,
        "max_speed_mps": 30.0,
        "torque_split": "load",
    },
    Mission.SKIDPAD: {"laps": 4, "start_line_m": 15.0, "stop_after_finish_m": 12.0, "max_speed_mps": 12.0},
    # autocross: no speed rule; the map is never known, so planning.max_speed_mps caps it
    Mission.AUTOCROSS: {"laps": 1, "start_line_m": 6.0, "stop_after_finish_m": 12.0, "max_speed_mps": 30.0},
    # trackdrive: no speed rule either; the car's top speed on the known raceline
    Mission.TRACKDRIVE: {"laps": 10, "start_line_m": 6.0, "stop_after_finish_m": 12.0, "max_speed_mps": 30.0},
    Mission.EBS_TEST: {
        "laps": 0,
        "start_line_m": 0.0,
        "stop_after_finish_m": 10.0,
        "max_speed_mps": 13.0,
        "torque_split": "load",
    },
    Mission.INSPECTION: {"laps": 0, "start_line_m": 0.0, "stop_after_finish_m": 0.0, "max_speed_mps": 1.0},
    Mission.MANUAL: {"laps": 0, "start_line_m": 0.0, "stop_after_finish_m": 0.0, "max_speed_mps": 30.0},
}


class MissionParams(Params):
    """Settings of one mission. Fields left at None take the event's rule value (see :meth:`for_mission`)."""

    laps: int | None = param(None, 0, 100, "", "laps to drive (0: no laps; None: trackdrive 10, autocross 1)")
    max_speed_mps: float | None = param(None, 0.5, 30.0, "m/s", "speed cap of the mission", tunable=True)
    controller: Literal["pure_pursuit", "mpc", "mpc_raceline"] = Field(
        default="pure_pursuit",
        description=(
            "steering controller: pure pursuit, the LTV MPC on every path, or 'mpc_raceline': the MPC on the "
            "closed raceline and pure pursuit on the local paths of exploration and stopping (the MPC's linear "
            "model follows a smooth known line best; pure pursuit's steady-turn geometry copes better with a "
            "path replanned at 10 Hz through tight hairpins)"
        ),
    )
    cut_turns: bool = Field(
        default=False,
        description=(
            "the local path cuts its turns inside the lane (planning.local_line.race_*: lower curvature, wider "
            "clearances) instead of keeping to the lane's centre, where that is steerable; the speed of "
            "autocross, whose one lap is explored"
        ),
    )
    torque_split: Literal["fixed", "load"] | None = Field(
        default=None,
        description=(
            "axle split of drive torque and brake force: 'load' by the axles' estimated grip (both at the same "
            "utilisation, separate ADS-DV axle requests), 'fixed' the car's rear_drive_fraction and "
            "brake_front_fraction. None: the mission's default (load on the straight-line acceleration and "
            "EBS test, fixed where the car turns: see _RULE_DEFAULTS)"
        ),
    )
    time_limit_s: float = param(600.0, 1.0, 7200.0, "s", "the event's DNF limit")
    start_line_m: float | None = param(None, 0.0, 50.0, "m", "start line ahead of the staging position")
    stop_after_finish_m: float | None = param(None, 0.0, 100.0, "m", "stop point beyond the finish line")
    min_lap_m: float = param(40.0, 5.0, 2000.0, "m", "distance before the next finish line crossing counts")
    line_half_width_m: float = param(6.0, 1.0, 30.0, "m", "half length of the start/finish line")
    standstill_mps: float = param(0.1, 0.0, 1.0, "m/s", "speed under which the car stands still")
    raceline: bool = param(True, desc="trackdrive: switch to the raceline once the map is closed")
    acceleration_length_m: float = param(75.0, 10.0, 500.0, "m", "start to finish line (D5)")
    skidpad_center_radius_m: float = param(9.125, 3.0, 30.0, "m", "radius of the lane centre (D4)")
    skidpad_center_distance_m: float = param(18.25, 5.0, 60.0, "m", "distance of the two circle centres (D4)")
    skidpad_inner_radius_m: float = param(7.625, 2.0, 30.0, "m", "inner cone circle radius (D4)")
    skidpad_outer_radius_m: float = param(10.625, 3.0, 30.0, "m", "outer cone circle radius (D4)")
    skidpad_inner_clearance_m: float = param(
        0.15,
        0.0,
        3.0,
        "m",
        "skidpad line radius: inner cone ring + half the car width + cone base radius + this",
        tunable=True,
    )
    skidpad_grip_scale: float = param(
        0.82,
        0.3,
        0.95,
        "",
        "skidpad: share of the friction circle (with downforce) the speed uses (a known steady circle)",
        tunable=True,
    )
    ebs_target_speed_mps: float = param(12.5, 1.0, 30.0, "m/s", "EBS test speed (>= 11.1 m/s = 40 km/h)")
    ebs_accel_mps2: float = param(
        10.0, 0.5, 20.0, "m/s^2", "EBS test: acceleration budget to the test speed", tunable=True
    )
    ebs_run_m: float = param(80.0, 10.0, 500.0, "m", "EBS test: service brake stop here if no e-stop came")
    inspection_duration_s: float = param(26.0, 1.0, 60.0, "s", "inspection: sine and spin time")
    inspection_steer_amplitude_rad: float = param(0.3, 0.0, 1.0, "rad", "inspection steering sine amplitude")
    inspection_steer_freq_hz: float = param(0.4, 0.01, 5.0, "Hz", "inspection steering sine frequency")
    inspection_speed_mps: float = param(1.0, 0.0, 5.0, "m/s", "inspection wheel speed (jacked up)")

    def for_mission(self, mission: Mission) -> MissionParams:
        """A copy with every None field set to the rule value of ``mission``.

        Args:
            mission: the mission these settings belong to.

        Returns:
            A MissionParams whose ``laps``, ``max_speed_mps``, ``start_line_m`` and ``stop_after_finish_m``
            are numbers.
        """
        rules = _RULE_DEFAULTS[mission]
        updates = {k: v for k, v in rules.items() if getattr(self, k) is None}
        return self.model_copy(update=updates)
