"""Closed-loop `fsd sim` on the real tracks: the real runtime, the real topics, the judge's verdict."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from autonomy.cli import default_tracks_dir, main
from autonomy.config import load_settings
from autonomy.msgs import Mission
from autonomy.sim.track import load_track
from autonomy.stack import SimOptions, run_sim

TRACKS = default_tracks_dir()
CLOSED = sorted(
    str(p.relative_to(TRACKS))
    for p in TRACKS.rglob("*")
    if p.suffix in (".yaml", ".csv") and load_track(p).kind == "closed"
)
SUMMARY_KEYS = {
    "mission", "track", "completed", "status", "lap_times_s", "total_time_s", "cones_hit", "off_course",
    "penalty_s", "stopped_in_zone", "final_as_state", "sim_time_s", "wall_time_s", "latency_ms",
}


def test_there_are_closed_tracks_in_every_format():
    assert len(CLOSED) >= 12
    assert {Path(c).parts[0] for c in CLOSED} == {"pacsim", "eufs_sim", "track_database", "fssim"}


@pytest.mark.slow
@pytest.mark.parametrize("track", CLOSED)
def test_autocross_lap_with_ideal_perception(track):
    settings = load_settings()
    tr = load_track(TRACKS / track)
    s = run_sim(settings, tr, Mission.AUTOCROSS, SimOptions(seed=0, time_limit_s=150.0))
    assert SUMMARY_KEYS <= set(s)
    assert s["completed"], {k: v for k, v in s.items() if not k.startswith("_")}
    assert s["status"] == "finished" and s["final_as_state"] == "finished"
    assert len(s["lap_times_s"]) == 1 and s["lap_times_s"][0] > 0
    assert s["cones_hit"] == 0 and s["off_course"] == 0 and s["stopped_in_zone"] is True
    assert s["errors"] == []
    # estimation against ground truth: dead reckoning drifts over a lap; in one lap the map is still being
    # built and the SLAM frame drifts with it (up to ~0.4 m with the ideal sensor's misses and colour
    # errors, 0.21-0.27 m RMSE on the FSDS layouts) until the loop closes
    assert 0.0 < s["odom_drift_lap_m"] < 2.0
    assert s["pose_rmse_m"] < 0.4
    # the run went through the state machine: off -> ready -> driving -> finished
    assert [st for _, st in s["as_transitions"]] == ["off", "ready", "driving", "finished"]
    ready_t = s["as_transitions"][1][0]
    driving_t = s["as_transitions"][2][0]
    assert driving_t - ready_t >= 5.0


@pytest.mark.slow
def test_cli_writes_json_and_trace(tmp_path):
    out, trace = tmp_path / "s.json", tmp_path / "t.csv"
    rc = main(["sim", "--track", str(TRACKS / "eufs_sim/small_track_2.csv"), "--mission", "autocross",
               "--seed", "3", "--json", str(out), "--trace", str(trace)])
    assert rc == 0
    s = json.loads(out.read_text())
    assert SUMMARY_KEYS <= set(s) and s["completed"]
    with open(trace) as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t", "x", "y", "yaw", "v", "steer"]
    ts = [float(r[0]) for r in rows[1:]]
    assert abs((ts[-1] - ts[0]) / (len(ts) - 1) - 0.02) < 1e-3  # 50 Hz
    assert max(float(r[4]) for r in rows[1:]) > 3.0


def test_cli_refuses_malformed_track(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("tag,x,y,direction,x_variance,y_variance,xy_covariance\nblue,1.0,nan,0,0,0,0\n")
    proc = subprocess.run(
        [sys.executable, "-m", "autonomy.cli", "sim", "--track", str(bad), "--mission", "autocross"],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2
    assert "bad.csv" in proc.stderr and "line 2" in proc.stderr.replace(":2:", " line 2")
    assert proc.stdout == ""


def test_cli_refuses_bad_fault_spec():
    rc = main(["sim", "--track", str(TRACKS / "eufs_sim/small_track_2.csv"), "--mission", "autocross",
               "--fault", "warp_core@3"])
    assert rc == 2
