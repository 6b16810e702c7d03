"""Perception parameters (config/autonomy.yaml, section ``perception``).

Three stages, one section each: the LiDAR cone pipeline (:mod:`autonomy.perception.lidar`), the camera cone
detector (:mod:`autonomy.perception.camera`) and the LiDAR-camera fusion (:mod:`autonomy.perception.fusion`).
The sensors' own numbers (mounting poses, resolution, intrinsics) are not repeated here: they come from
``SensorsParams`` (config/sensors.yaml).
"""

from __future__ import annotations

from typing import Literal

from autonomy.config import Params, param


class LidarConeParams(Params):
    """LiDAR cones: region of interest, ground removal, clustering, cone validation, position covariance."""

    # region of interest in base_link (x forward, y left, z up from the ground)
    roi_x_min_m: float = param(0.5, -10.0, 10.0, "m", "nearest point kept, along x")
    roi_x_max_m: float = param(30.0, 1.0, 120.0, "m", "farthest point kept, along x", tunable=True)
    roi_y_abs_m: float = param(15.0, 0.5, 60.0, "m", "points kept within this lateral distance", tunable=True)
    roi_z_max_m: float = param(1.0, 0.2, 5.0, "m", "points higher than this above the ground plane z=0 dropped")
    roi_z_min_m: float = param(-1.0, -5.0, 0.0, "m", "points lower than this dropped (multipath, noise)")
    # ground removal
    ground_method: Literal["plane", "patchworkpp"] = "patchworkpp"
    plane_band_m: float = param(0.12, 0.01, 1.0, "m", "first plane fit: points within this of z=0")
    plane_iterations: int = param(3, 1, 10, "", "robust plane refits")
    plane_inlier_m: float = param(0.05, 0.005, 0.5, "m", "refit on points within this of the last plane")
    plane_subsample: int = param(4, 1, 64, "", "fit the plane to every n-th candidate point")
    plane_max_tilt_rad: float = param(0.15, 0.0, 0.6, "rad", "a steeper fitted plane is rejected (z=0 kept)")
    grid_cell_m: float = param(2.0, 0.25, 10.0, "m", "cell of the local ground height correction (0: off)")
    grid_min_points: int = param(8, 1, 1000, "", "ground points a cell needs for its own correction")
    min_height_m: float = param(0.035, 0.0, 0.3, "m", "points lower above the ground are ground")
    max_height_m: float = param(0.8, 0.2, 3.0, "m", "points higher above the ground are not cones")
    patchwork_th_dist_m: float = param(0.05, 0.005, 0.5, "m", "Patchwork++ plane distance threshold")
    patchwork_th_seeds_m: float = param(0.08, 0.005, 0.5, "m", "Patchwork++ seed threshold")
    patchwork_min_range_m: float = param(0.5, 0.0, 10.0, "m", "Patchwork++ minimum range")
    patchwork_decimation: int = param(4, 1, 16, "", "Patchwork++ segments every n-th point of the scan")
    # clustering
    cluster_radius_m: float = param(0.2, 0.02, 1.0, "m", "points closer than this (x-y) join one cluster")
    split_max_width_m: float = param(1.0, 0.1, 5.0, "m", "cone-high clusters up to this wide are split into cones")
    split_spacing_m: float = param(0.25, 0.05, 1.0, "m", "extent per cone of a cluster being split")
    # cone validation
    min_points: int = param(3, 1, 1000, "", "fewest points of a cone")
    min_cone_height_m: float = param(0.12, 0.0, 1.0, "m", "lowest cluster top above the ground")
    max_cone_height_m: float = param(0.62, 0.1, 2.0, "m", "highest cluster top above the ground")
    max_cone_width_m: float = param(0.42, 0.05, 2.0, "m", "widest cluster extent in x-y")
    min_expected_fraction: float = param(0.2, 0.0, 1.0, "", "fewer points than this times the expected: reject")
    max_expected_factor: float = param(3.0, 1.0, 100.0, "", "more points than this times the expected: reject")
    big_cone_height_m: float = param(0.42, 0.2, 1.0, "m", "a cluster this tall is a big (orange) cone")
    # covariance of each cone's position: range and bearing std
    range_std_m: float = param(0.03, 0.001, 1.0, "m", "range std of a cone's centre at 0 m")
    range_std_per_m: float = param(0.002, 0.0, 0.1, "", "range std growth per metre of range")
    bearing_std_rad: float = param(0.003, 0.0001, 0.2, "rad", "bearing std of a cone's centre")


class CameraDetectorParams(Params):
    """Camera cone detector (CenterNet-style CNN) inference."""

    weights: str = ""  # weights file; empty: the shipped autonomy/perception/weights/detector.pt
    input_width: int = param(480, 128, 1920, "px", "frames are resized to this width before the network")
    score_threshold: float = param(0.3, 0.01, 0.99, "", "boxes with a lower confidence are dropped", tunable=True)
    max_detections: int = param(100, 1, 1000, "", "most boxes per frame")
    threads: int = param(2, 1, 64, "", "torch intra-op threads")
    min_box_height_px: float = param(4.0, 0.0, 200.0, "px", "smaller boxes are dropped (full-resolution pixels)")


class FusionParams(Params):
    """Matching LiDAR cones to camera boxes; camera-only cones."""

    min_iou: float = param(0.15, 0.0, 1.0, "", "gate: a pair with lower IoU does not match ...")
    max_center_dist: float = param(0.6, 0.0, 5.0, "", "... unless the centre distance / box height is below this")
    max_dt_s: float = param(0.06, 0.0, 1.0, "s", "camera frame at most this far from the LiDAR stamp")
    camera_only: bool = True
    camera_only_min_score: float = param(0.5, 0.0, 1.0, "", "camera-only cones need this confidence")
    camera_only_max_range_m: float = param(25.0, 1.0, 100.0, "m", "camera-only cones nearer than this")
    camera_only_min_sep_m: float = param(1.0, 0.0, 10.0, "m", "camera-only cone this close to a LiDAR cone: drop")
    camera_range_std_frac: float = param(0.12, 0.01, 1.0, "", "camera range std per metre of range")
    camera_bearing_std_rad: float = param(0.01, 0.0001, 0.5, "rad", "camera bearing std")
    min_color_prob: float = param(0.5, 0.0, 1.0, "", "colour probability below this: UNKNOWN", tunable=True)


class PerceptionParams(Params):
    """The perception node: LiDAR cones, camera cones and their fusion at the LiDAR rate."""

    period_s: float = param(0.05, 0.005, 1.0, "s", "node period")
    lidar: LidarConeParams = LidarConeParams()
    camera: CameraDetectorParams = CameraDetectorParams()
    fusion: FusionParams = FusionParams()
    camera_enabled: bool = True
    sync_wait_s: float = param(0.03, 0.0, 0.5, "s", "wait this long for the camera frame of a LiDAR scan")
    warn_interval_s: float = param(5.0, 0.0, 600.0, "s", "least time between two warnings of one kind")
