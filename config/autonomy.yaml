# Parameters of the autonomy stages; ranges and units live beside each stage (autonomy/<stage>/params.py).
# The estimation section takes its defaults from autonomy/estimation/params.py.
perception:
  period_s: 0.05
  lidar: {roi_x_min_m: 0.5, roi_x_max_m: 30.0, roi_y_abs_m: 15.0, roi_z_max_m: 1.0, roi_z_min_m: -1.0, ground_method: patchworkpp,
    plane_band_m: 0.12, plane_iterations: 3, plane_inlier_m: 0.05, plane_subsample: 4, plane_max_tilt_rad: 0.15,
    grid_cell_m: 2.0, grid_min_points: 8, min_height_m: 0.035, max_height_m: 0.8, patchwork_th_dist_m: 0.05, patchwork_th_seeds_m: 0.08,
    patchwork_min_range_m: 0.5, patchwork_decimation: 4, cluster_radius_m: 0.2, split_max_width_m: 1.0, split_spacing_m: 0.25, min_points: 3,
    min_cone_height_m: 0.12, max_cone_height_m: 0.62, max_cone_width_m: 0.42, min_expected_fraction: 0.2, max_expected_factor: 3.0,
    big_cone_height_m: 0.42, range_std_m: 0.03, range_std_per_m: 0.002, bearing_std_rad: 0.003}
  camera: {weights: '', input_width: 480, score_threshold: 0.3, max_detections: 100, threads: 2, min_box_height_px: 4.0}
  fusion: {min_iou: 0.15, max_center_dist: 0.6, max_dt_s: 0.06, camera_only: true, camera_only_min_score: 0.5, camera_only_max_range_m: 25.0,
    camera_only_min_sep_m: 1.0, camera_range_std_frac: 0.12, camera_bearing_std_rad: 0.01, min_color_prob: 0.5}
  camera_enabled: true
  sync_wait_s: 0.03
  warn_interval_s: 5.0
planning:
  max_speed_mps: 20.0
  lateral_accel_mps2: 11.5
  decel_mps2: 12.0
  rate_hz: 10.0
  horizon_m: 40.0
  crop_radius_m: 35.0
  min_path_m: 4.0
  min_clear_path_m: 10.0
  max_curvature_1pm: 0.4
  pose_max_age_s: 0.2
  map_max_age_s: 2.0
  centerline: {min_width_m: 2.0, max_width_m: 7.5, max_step_m: 7.0, max_turn_rad: 0.9, turn_weight_m: 4.0, first_point_max_m: 9.0,
    start_behind_m: 2.5}
  boundaries: {track_width_m: 3.5, min_width_m: 2.2, max_width_m: 6.5, max_gap_m: 6.5, min_gap_m: 0.8, sector_rad: 1.05,
    turn_weight: 2.0, width_weight: 1.0, color_weight: 1.5, max_virtual: 3, min_real_fraction: 0.5, first_cone_max_m: 8.0}
  raceline: {ds_m: 1.0, margin_m: 0.5, iterations: 12, max_step_m: 0.8, grip_scale: 0.85}
  speed: {accel_mps2: 8.0, ds_m: 0.5, exit_hold_m: 3.0, grip_scale: 0.9, steer_rate_share: 0.5}
  memory: {assoc_radius_m: 1.0, max_cones: 2000, min_hits: 2, recent_s: 0.25, recent_min_hits: 3}
control:
  rate_hz: 50.0
  pure_pursuit: {lookahead_min_m: 2.5, lookahead_gain_s: 0.35, lookahead_max_m: 4.5, curve_offset_m: 0.25, lookahead_floor_m: 2.5}
  speed_pid: {kp: 400.0, ki: 80.0, kd: 0.0, integral_limit_nm: 300.0, hold_brake: 0.3, traction_share: 0.9}
  mpc: {horizon: 20, dt_s: 0.05, q_lateral: 10.0, q_heading: 30.0, q_steer: 1.0, r_steer_rate: 0.5, terminal_weight: 5.0,
    min_speed_mps: 2.0, tyre_stiffness: origin}
  path_max_age_s: 0.5
  pose_max_age_s: 0.1
  stale_brake: 0.6
  speed_preview_s: 0.3
  raceline_speed_preview_s: 0.15
  raceline_lateral_preview_s: 0.1
safety:
  period_s: 0.01
  standstill_mps: 0.1
  standstill_wheel_rpm: 5.0
  ready_to_go_s: 5.0
  drive_hold_s: 3.0
  steer_in_emergency: true
  assi_flash_hz: 3.0
  buzzer_hz: 2.0
  buzzer_s: 9.0
  watchdog: {pose_s: 0.1, path_s: 0.5, cones_s: 0.5, cmd_s: 0.1, vehicle_inputs_s: 0.1, max_reaction_s: 0.05}
  ebs_check: {tank_min_bar: 6.0, tank_nominal_bar: 8.0, buildup_min_bar: 4.0, buildup_timeout_s: 0.5, release_max_bar: 1.0,
    release_timeout_s: 0.5, hydraulic_tau_s: 0.03}
