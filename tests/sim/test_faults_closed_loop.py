"""Every injected fault that endangers the run ends it in AS Emergency, quickly, with the car stopped.

Closed loop through the real runtime (``fsd sim --fault KIND@T``) on a real track; the fault hits at 10 s,
while the car drives the first corners of FSG 2021.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from autonomy.config import load_settings
from autonomy.msgs import Mission
from autonomy.sim.track import load_track
from autonomy.sim.world import FAULT_KINDS, FaultSpec
from autonomy.stack import SimOptions, run_sim

TRACK = Path(__file__).resolve().parents[3] / "shared" / "tracks" / "pacsim" / "FSG21.yaml"
AT_S = 10.0
# how fast each fault must end the drive [s]: timeouts are 100 ms (CAN heartbeat), the frozen-sensor check
# 100 ms, LiDAR cones 0.5 s; a stuck rack shows only once the controller asks for a turn (the next corner)
MAX_REACTION_S = {
    "res_estop": 0.01,
    "can_silence": 0.2,
    "lidar_dropout": 0.6,
    "imu_freeze": 0.2,
    "wheel_speed_freeze": 0.2,
    "steering_stuck": 3.0,
}


@pytest.mark.slow
@pytest.mark.parametrize("kind", [k for k in FAULT_KINDS if k != "camera_dropout"])
def test_fault_ends_in_emergency_and_the_car_stops(kind: str) -> None:
    track = load_track(TRACK)
    opts = SimOptions(faults=[FaultSpec(kind, AT_S)], time_limit_s=AT_S + 8.0)
    s = run_sim(load_settings(), track, Mission.AUTOCROSS, opts)
    (fault,) = s["faults"]
    assert fault["outcome"] == "emergency", s
    assert fault["reaction_ms"] <= MAX_REACTION_S[kind] * 1e3
    # from where the fault hit: the way driven until the reaction (the car may still accelerate, at most to the
    # speed cap) plus the EBS's reaction and its braking distance at >= 10 m/s^2, and 1 m of slack
    assert fault["stop_distance_m"] is not None
    v_cap = load_settings().planning.max_speed_mps
    assert 0.0 < fault["speed_mps"] <= v_cap + 0.5
    bound = v_cap * (fault["reaction_ms"] * 1e-3 + 0.2) + v_cap**2 / (2.0 * 10.0) + 1.0
    assert fault["stop_distance_m"] < bound
    assert s["status"] == "emergency" and s["as_transitions"][-1][1] == "emergency"
    assert s["cones_hit"] == 0 and s["off_course"] == 0


@pytest.mark.slow
def test_camera_dropout_with_ideal_perception_changes_nothing() -> None:
    """Ideal perception has no camera: the run goes on and finishes as without the fault."""
    track = load_track(TRACK)
    s = run_sim(
        load_settings(), track, Mission.AUTOCROSS, SimOptions(faults=[FaultSpec("camera_dropout", AT_S)])
    )
    assert s["status"] == "finished" and s["cones_hit"] == 0
    assert s["faults"][0]["outcome"] == "ignored"
