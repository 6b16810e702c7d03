"""State estimation and SLAM parameters (config/autonomy.yaml, section ``estimation``).

Sensor noise levels are not repeated here: the EKF reads them from ``SensorsParams`` (config/sensors.yaml), the
same numbers the simulator draws its noise from; the knobs below are the model errors and the decision rules.
"""

from __future__ import annotations

from autonomy.config import Params, param


class EkfParams(Params):
    """Odometry EKF: IMU-driven kinematic prediction, wheel / gyro / steering updates."""

    substep_s: float = param(0.005, 0.0005, 0.05, "s", "longest RK4 step of one prediction")
    cov_step_s: float = param(0.004, 0.0, 0.05, "s", "covariance propagated once this much time gathered")
    accel_process_std_mps2: float = param(0.25, 0.001, 20.0, "m/s^2", "IMU acceleration input error (white)")
    yaw_accel_process_std_radps2: float = param(1.0, 0.01, 100.0, "rad/s^2", "yaw-rate random walk")
    gyro_bias_walk_radps_rts: float = param(2e-5, 0.0, 0.1, "rad/s/sqrt(s)", "gyro bias random walk")
    accel_bias_walk_mps2_rts: float = param(5e-4, 0.0, 1.0, "m/s^2/sqrt(s)", "accel bias random walk")
    gyro_bias_init_std_radps: float = param(0.01, 1e-6, 1.0, "rad/s", "initial gyro bias uncertainty")
    accel_bias_init_std_mps2: float = param(0.1, 1e-6, 5.0, "m/s^2", "initial accel bias uncertainty")
    gyro_min_std_radps: float = param(0.002, 1e-5, 1.0, "rad/s", "floor on the gyro measurement noise")
    wheel_min_std_mps: float = param(0.02, 1e-4, 2.0, "m/s", "floor on a wheel speed's noise")
    wheel_slip_std_ratio: float = param(0.01, 0.0, 0.5, "", "slip common to all wheels, per m/s of speed")
    wheel_slip_per_accel: float = param(
        0.02, 0.0, 0.5, "1/(m/s^2)", "common slip std per m/s^2 about the tyre model's slip (inflated)"
    )
    wheel_axle_slip_std_ratio: float = param(0.005, 0.0, 0.5, "", "slip common to one axle, per m/s")
    wheel_axle_slip_per_accel: float = param(
        0.01, 0.0, 0.5, "1/(m/s^2)", "axle slip std per m/s^2 about the tyre model's slip (inflated)"
    )
    wheel_gate_slip_per_accel: float = param(
        0.005, 0.0, 0.5, "1/(m/s^2)", "physical slip std per m/s^2 about the tyre model's slip (gate)"
    )
    wheel_model_std_ratio: float = param(0.005, 0.0, 0.5, "", "one wheel's own model error, per m/s")
    standstill_speed_mps: float = param(0.05, 0.0, 1.0, "m/s", "every wheel slower: the car stands still")
    zupt_vel_std_mps: float = param(0.005, 1e-5, 1.0, "m/s", "velocity noise of the zero-velocity update")
    zupt_yaw_rate_std_radps: float = param(
        5e-4, 1e-6, 0.1, "rad/s", "yaw-rate noise of the zero-velocity update"
    )
    wheel_gate_prob: float = param(0.999, 0.9, 0.999999, "", "chi-square gate of one wheel speed")
    gyro_gate_prob: float = param(0.9999, 0.9, 0.999999, "", "chi-square gate of the gyro")
    steer_gate_prob: float = param(0.9999, 0.9, 0.999999, "", "chi-square gate of the steering update")
    steer_vy_std_mps: float = param(
        0.05, 1e-4, 2.0, "m/s", "noise floor of an axle's lateral-velocity constraint (single-track model)"
    )
    tyre_force_std_ratio: float = param(
        0.05, 0.0, 1.0, "", "relative error of an axle's lateral force from the IMU (friction, tyre model)"
    )
    steer_max_utilisation: float = param(
        0.95, 0.1, 0.999, "", "an axle using more of its lateral grip gives no steering constraint"
    )
    yaw_accel_smoothing_s: float = param(0.03, 0.0, 1.0, "s", "time constant of the yaw-accel estimate")
    max_vel_std_mps: float = param(2.0, 0.01, 50.0, "m/s", "divergence: velocity std above this")
    max_yaw_rate_std_radps: float = param(0.5, 0.001, 10.0, "rad/s", "divergence: yaw-rate std above")
    reject_timeout_s: float = param(1.0, 0.01, 10.0, "s", "divergence: every wheel rejected this long")
    stale_timeout_s: float = param(0.2, 0.01, 10.0, "s", "divergence: no IMU or wheel data this long")
    frozen_samples: int = param(20, 2, 10000, "", "identical consecutive samples that mean a frozen sensor")
    recover_hold_s: float = param(1.0, 0.0, 60.0, "s", "stay invalid this long after a reset")
    max_gap_s: float = param(0.5, 0.01, 10.0, "s", "longest prediction gap accepted in one step")


class SlamParams(Params):
    """GraphSLAM over cones (iSAM2), data association, loop closure, localisation and lap counting."""

    # keyframes and odometry factors
    keyframe_min_dist_m: float = param(1.0, 0.0, 20.0, "m", "travel between two keyframes")
    keyframe_min_yaw_rad: float = param(0.2, 0.0, 3.0, "rad", "or heading change between keyframes")
    stationary_dist_m: float = param(
        0.01, 0.0, 1.0, "m", "less travel since the keyframe: frame attaches to it"
    )
    stationary_yaw_rad: float = param(0.002, 0.0, 0.1, "rad", "and less turn")
    stationary_max_frames: int = param(
        20, 0, 1000, "", "stationary frames attached to one keyframe; later ones only vote colours"
    )
    odom_xy_std_min_m: float = param(0.002, 1e-4, 1.0, "m", "odometry factor translation noise floor")
    odom_long_std_per_m: float = param(0.003, 0.0, 1.0, "", "odometry longitudinal noise per m travelled")
    odom_lat_std_per_m: float = param(
        0.002, 0.0, 1.0, "", "odometry lateral (side-slip) noise per m travelled"
    )
    odom_lat_std_per_rad: float = param(0.1, 0.0, 5.0, "m/rad", "odometry lateral noise per rad turned")
    odom_yaw_std_min_rad: float = param(0.0002, 1e-5, 1.0, "rad", "odometry factor heading noise floor")
    odom_yaw_std_per_m: float = param(0.0001, 0.0, 1.0, "rad/m", "odometry heading noise per m")
    odom_yaw_std_per_rad: float = param(0.003, 0.0, 1.0, "", "odometry heading noise per rad turned")
    odom_long_std_per_mps: float = param(
        0.02, 0.0, 1.0, "s", "odometry longitudinal noise per m/s of speed change (wheel slip)"
    )
    prior_xy_std_m: float = param(0.001, 1e-5, 10.0, "m", "prior on the first pose (the staging pose)")
    prior_yaw_std_rad: float = param(2e-4, 1e-6, 3.0, "rad")
    # cone measurements
    min_range_std_m: float = param(0.03, 1e-3, 2.0, "m", "floor on a cone's range noise")
    min_bearing_std_rad: float = param(0.004, 1e-4, 0.5, "rad", "floor on a cone's bearing noise")
    max_range_m: float = param(22.0, 1.0, 100.0, "m", "detections farther away are ignored")
    min_range_m: float = param(0.5, 0.0, 10.0, "m", "detections nearer are ignored")
    huber_k: float = param(1.345, 0.1, 10.0, "", "Huber threshold on landmark factors [sigma]")
    max_detections: int = param(120, 1, 10000, "", "more cones in one frame: the frame is rejected")
    # data association
    gate_prob: float = param(0.999, 0.9, 0.999999, "", "individual compatibility (chi-square, 2 dof)")
    joint_prob: float = param(0.999, 0.9, 0.999999, "", "joint compatibility of one frame's pairings")
    new_landmark_prob: float = param(0.99999, 0.9, 0.9999999, "", "a new cone must be outside this gate")
    new_landmark_min_separation_m: float = param(
        1.0,
        0.3,
        5.0,
        "m",
        "or this far from the cones paired in the same frame and outside the gate of the others",
    )
    pose_std_xy_m: float = param(0.15, 0.001, 10.0, "m", "pose uncertainty assumed while mapping")
    pose_std_yaw_rad: float = param(0.02, 1e-4, 1.0, "rad", "pose heading uncertainty while mapping")
    loop_pose_std_xy_m: float = param(0.8, 0.01, 20.0, "m", "pose uncertainty near a loop closure")
    loop_pose_std_yaw_rad: float = param(0.04, 1e-4, 1.0, "rad", "heading uncertainty near a closure")
    # new landmarks
    confirm_hits: int = param(3, 1, 50, "", "sightings before a candidate becomes a landmark")
    confirm_ratio: float = param(0.6, 0.0, 1.0, "", "sightings per keyframe the candidate was in view")
    candidate_gate_m: float = param(0.4, 0.05, 5.0, "m", "largest distance of a sighting to a candidate")
    candidate_timeout_s: float = param(3.0, 0.1, 60.0, "s", "unconfirmed candidates unseen this long go")
    # loop closure and freezing
    loop_min_distance_m: float = param(60.0, 1.0, 10000.0, "m", "travel before a loop may close")
    loop_leave_radius_m: float = param(15.0, 1.0, 200.0, "m", "the car has left the start region")
    loop_radius_m: float = param(12.0, 1.0, 200.0, "m", "the car is back in the start region")
    early_distance_m: float = param(30.0, 1.0, 1000.0, "m", "landmarks mapped within this travel are early")
    loop_min_matches: int = param(4, 1, 100, "", "early landmarks re-observed that close the loop")
    post_closure_distance_m: float = param(20.0, 0.0, 1000.0, "m", "travel after closing before freezing")
    min_hit_ratio: float = param(0.3, 0.0, 1.0, "", "at freezing, landmarks seen less often than this go")
    merge_distance_m: float = param(0.2, 0.0, 2.0, "m", "landmarks nearer than this merge at freezing")
    max_keyframes: int = param(6000, 10, 1000000, "", "graph size that freezes the map without a loop")
    relinearize_threshold: float = param(0.05, 1e-5, 1.0, "", "iSAM2 relinearisation threshold")
    relinearize_skip: int = param(5, 1, 100, "", "iSAM2 relinearisation check every n updates")
    refresh_every: int = param(10, 1, 1000, "", "full map estimate read back every n keyframes")
    # localisation against a frozen or known map
    loc_min_matches: int = param(3, 1, 100, "", "matched cones needed for a localisation update")
    loc_max_correction_m: float = param(1.5, 0.01, 20.0, "m", "larger corrections are rejected")
    loc_xy_std_per_m: float = param(0.02, 0.0, 1.0, "", "localiser pose noise growth per m travelled")
    loc_yaw_std_per_m: float = param(0.002, 0.0, 1.0, "rad/m", "localiser heading noise growth per m")
    loc_min_xy_std_m: float = param(0.02, 1e-4, 5.0, "m", "floor on the localiser's position std")
    loc_min_yaw_std_rad: float = param(0.003, 1e-5, 1.0, "rad", "floor on the localiser's heading std")
    loc_lost_after: int = param(20, 1, 10000, "", "frames without an update that mean lost (widen gates)")
    # laps
    lap_gate_half_width_m: float = param(6.0, 0.5, 50.0, "m", "half width of the start gate")
    lap_min_distance_m: float = param(50.0, 1.0, 10000.0, "m", "travel between two lap counts")
    # robustness
    burst_factor: float = param(2.5, 1.0, 100.0, "", "cones per frame above this times the usual: a burst")
    burst_min_count: float = param(8.0, 1.0, 1000.0, "", "the usual count is taken as at least this")
    frozen_min_motion_m: float = param(0.3, 0.0, 10.0, "m", "identical frames while moving this far")


class EstimationParams(Params):
    """The estimation stage: EKF odometry, SLAM, and the node's timing."""

    ekf: EkfParams = EkfParams()
    slam: SlamParams = SlamParams()
    reorder_window_s: float = param(0.01, 0.0, 0.5, "s", "sensor messages wait this long to be sorted")
    max_future_s: float = param(0.1, 0.0, 10.0, "s", "messages stamped further ahead of now are rejected")
    history_s: float = param(2.0, 0.1, 30.0, "s", "odometry history kept to place cone detections")
    pose_rate_hz: float = param(50.0, 1.0, 200.0, "Hz", "POSE publish rate")
    map_rate_hz: float = param(10.0, 0.1, 50.0, "Hz", "MAP publish rate")
