"""The pit wall's REST API and WebSocket through real clients against uvicorn on a free port.

One server (simulation on eufs_sim/small_track_2, real time, no viser, no MQTT) runs for the module in a
thread; httpx talks HTTP to it, the websockets client reads ``/ws``. The running stack is read back through
the session object the server owns (the same process).
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import uvicorn
import yaml
from websockets.sync.client import connect

from autonomy import runtime
from autonomy.cli import default_tracks_dir
from autonomy.config import load_settings
from autonomy.control.params import PurePursuitParams
from autonomy.msgs import Mission
from autonomy.planning.params import PlanningParams
from autonomy.sim.track import load_track
from backend.app import create_app
from backend.auth import Token
from backend.session import TICKER_GUARD_S, Session, SessionOptions, held_models

TOKEN = "test-token-123"
TRACK = "eufs_sim/small_track_2.csv"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServerThread:
    """uvicorn serving ``app`` on 127.0.0.1:``port`` in a background thread (its own event loop)."""

    def __init__(self, app: Any, port: int) -> None:
        self.port = port
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def start(self, timeout_s: float = 90.0) -> None:
        self.thread.start()
        t_end = time.monotonic() + timeout_s
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > t_end:
                raise RuntimeError("the pit wall server did not start")
            time.sleep(0.05)

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(30.0)


def make_session(tmp: Path, **options: Any) -> tuple[Any, Session]:
    settings = load_settings().updated(
        {"telemetry.enabled": False, "record.enabled": False}, only_tunable=False
    )
    opts = SessionOptions(overlay_path=tmp / "overlay.yaml", **options)
    session = Session(settings, opts)
    app = create_app(settings, session, token=Token(TOKEN, "config"))
    return app, session


def wait_for(pred: Callable[[], bool], timeout_s: float, what: str) -> None:
    t_end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > t_end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[httpx.Client, Session, ServerThread]]:
    tmp = tmp_path_factory.mktemp("pitwall")
    app, session = make_session(tmp, track=TRACK)
    srv = ServerThread(app, free_port())
    srv.start()
    with httpx.Client(base_url=f"http://127.0.0.1:{srv.port}", timeout=30.0) as client:
        wait_for(
            lambda: client.get("/api/health").json()["status"] in ("ok", "degraded"), 30, "a running stack"
        )
        yield client, session, srv
    srv.stop()


def as_state(client: httpx.Client) -> str:
    return client.get("/api/as").json()["state"]


def staged(client: httpx.Client) -> None:
    """Back to the staged car (AS Off) on the module's track and mission."""
    if as_state(client) != "off" or client.get("/api/tracks").json()["selected"] != TRACK:
        assert client.post("/api/sim/reset", headers=AUTH).status_code == 200
        if client.get("/api/tracks").json()["selected"] != TRACK:
            r = client.post("/api/tracks/select", headers=AUTH, json={"track": TRACK, "mission": "autocross"})
            assert r.status_code == 200, r.text
    wait_for(lambda: as_state(client) == "off", 10, "AS Off")


# ------------------------------------------------------------------------------------------------ reads
def test_info_docs_and_openapi(served):
    client, _, _ = served
    info = client.get("/api/info")
    assert info.status_code == 200
    body = info.json()
    assert body["mode"] == "sim" and body["viser_port"] is None
    assert body["ws_rate_hz"] == 20.0 and body["token_source"] == "config"
    assert client.get("/docs").status_code == 200
    paths = client.get("/openapi.json").json()["paths"]
    for p in (
        "/api/missions",
        "/api/missions/select",
        "/api/as",
        "/api/sim/go",
        "/api/sim/stop",
        "/api/sim/reset",
        "/api/vehicle",
        "/api/laps",
        "/api/tracks",
        "/api/tracks/select",
        "/api/params",
        "/api/params/save",
        "/api/health",
    ):
        assert p in paths, p
    assert set(paths["/api/params"]) == {"get", "patch"}
    page = client.get("/")
    assert page.status_code == 200 and "FSD" in page.text and "app.js" in page.text
    assert client.get("/app.js").status_code == 200 and client.get("/style.css").status_code == 200


def test_missions_list(served):
    client, _, _ = served
    staged(client)
    r = client.get("/api/missions")
    assert r.status_code == 200
    body = r.json()
    assert body["selected"] == "autocross"
    by_name = {m["name"]: m for m in body["missions"]}
    assert set(by_name) == {m.value for m in Mission}
    assert by_name["autocross"]["laps"] == 1 and by_name["trackdrive"]["laps"] == 10
    assert by_name["autocross"]["fits_track"] and by_name["trackdrive"]["fits_track"]
    assert (
        not by_name["acceleration"]["fits_track"] and by_name["acceleration"]["track_kind"] == "acceleration"
    )
    assert not by_name["skidpad"]["fits_track"] and by_name["inspection"]["track_kind"] is None


def test_as_vehicle_laps_staged(served):
    client, _, _ = served
    staged(client)
    st = client.get("/api/as").json()
    assert st["state"] == "off" and st["assi"] == "off" and st["asms_on"] is False
    assert st["mission"] == "autocross" and st["ebs"] in ("armed", "unavailable")
    track = load_track(default_tracks_dir() / TRACK)
    wait_for(lambda: client.get("/api/vehicle").json()["pose"] is not None, 10, "a pose")
    v = client.get("/api/vehicle").json()
    # staged at the track's start pose, standing still, brakes on
    assert v["true_pose"]["x_m"] == pytest.approx(track.start_xy[0], abs=0.05)
    assert v["true_pose"]["y_m"] == pytest.approx(track.start_xy[1], abs=0.05)
    assert v["pose"]["x_m"] == pytest.approx(track.start_xy[0], abs=0.3)
    assert v["pose"]["y_m"] == pytest.approx(track.start_xy[1], abs=0.3)
    assert abs(v["speed_mps"]) < 0.1 and v["torque_nm"] == 0.0 and v["brake"] == 1.0
    laps = client.get("/api/laps").json()
    assert laps == {
        "source": "judge",
        "laps": 0,
        "laps_target": 1,
        "lap_times_s": [],
        "best_lap_s": None,
        "last_lap_s": None,
        "cones_hit": 0,
        "off_course": 0,
        "penalty_s": 0.0,
        "status": "running",
        "dnf_reason": "",
        "timed_lap_s": None,
        "total_time_s": 0.0,
    }


def test_tracks_list(served):
    client, _, _ = served
    body = client.get("/api/tracks").json()
    files = sorted(p for p in default_tracks_dir().rglob("*") if p.suffix in (".yaml", ".csv"))
    assert len(body["tracks"]) + len(body["errors"]) == len(files)
    by_name = {t["name"]: t for t in body["tracks"]}
    assert body["selected"] == TRACK
    assert by_name[TRACK]["kind"] == "closed" and by_name[TRACK]["format"] == "eufs"
    assert by_name["fssim/skidpad.yaml"]["kind"] == "skidpad"
    assert by_name["track_database/acceleration_cones.csv"]["kind"] == "acceleration"
    track = load_track(default_tracks_dir() / TRACK)
    assert by_name[TRACK]["cones"] == len(track.cones_xy)
    assert by_name[TRACK]["lap_length_m"] == pytest.approx(track.lap_length_m, abs=0.01)


def test_params_tree_and_health(served):
    client, _, _ = served
    body = client.get("/api/params").json()
    by_path = {p["path"]: p for p in body["params"]}
    p = by_path["planning.max_speed_mps"]
    assert (
        p["min"] == 0.5 and p["max"] == 30.0 and p["unit"] == "m/s" and p["tunable"] and p["type"] == "float"
    )
    assert by_path["planning.rate_hz"]["tunable"] is False
    tunable = client.get("/api/params", params={"tunable": True}).json()["params"]
    assert tunable and all(q["tunable"] for q in tunable)
    assert {q["path"] for q in tunable} == {k for k, q in by_path.items() if q["tunable"]}
    h = client.get("/api/health").json()
    assert h["status"] in ("ok", "degraded") and h["runtime"] == "running" and h["mode"] == "sim"
    nodes = {n["name"]: n for n in h["nodes"]}
    for name in ("sim", "estimation", "planning", "control", "safety"):
        assert name in nodes and nodes[name]["running"], name
    wait_for(
        lambda: all(n["steps"] > 0 for n in client.get("/api/health").json()["nodes"] if n["period_s"] > 0),
        10,
        "every node stepping",
    )
    assert nodes["sim"]["period_s"] == 0.005 and nodes["safety"]["period_s"] == 0.01


# --------------------------------------------------------------------------------------- access: 401
CHANGING = [
    ("post", "/api/missions/select", {"mission": "trackdrive"}),
    ("post", "/api/tracks/select", {"track": "fssim/thin.yaml"}),
    ("post", "/api/sim/go", None),
    ("post", "/api/sim/stop", None),
    ("post", "/api/sim/reset", None),
    ("patch", "/api/params", {"changes": {"planning.max_speed_mps": 9.0}}),
    ("post", "/api/params/save", None),
]


@pytest.mark.parametrize(
    "headers",
    [{}, {"Authorization": "Bearer wrong"}, {"Authorization": TOKEN}],
    ids=["missing", "wrong", "no-scheme"],
)
def test_changes_need_the_token(served, headers):
    client, session, _ = served
    staged(client)
    assert session.world is not None
    before = (
        session.mission,
        session.track_label,
        session.version,
        session.run,
        session.overlay_path.exists(),
        len(session.world.faults),
    )
    for method, path, body in CHANGING:
        r = client.request(method.upper(), path, headers=headers, json=body)
        assert r.status_code == 401, (path, r.text)
        assert r.headers["www-authenticate"] == "Bearer"
    # an invalid body without the token is a 401 too: the token is checked first
    r = client.patch("/api/params", headers=headers, json={"changes": {"planning.max_speed_mps": 1e6}})
    assert r.status_code == 401
    after = (
        session.mission,
        session.track_label,
        session.version,
        session.run,
        session.overlay_path.exists(),
        len(session.world.faults),
    )
    assert after == before  # no rebuild, no edit, no file, no e-stop pressed
    assert as_state(client) == "off"


# ----------------------------------------------------------------------------------------- params
def _field_errors(r: httpx.Response) -> dict[str, str]:
    assert r.status_code == 422, r.text
    return {str(e["loc"][-1]): e["msg"] for e in r.json()["detail"]}


def test_patch_params_invalid_is_422_naming_the_field(served):
    client, session, _ = served
    version = session.version
    err = _field_errors(
        client.patch("/api/params", headers=AUTH, json={"changes": {"planning.max_speed_mps": 100}})
    )
    assert set(err) == {"planning.max_speed_mps"} and "30" in err["planning.max_speed_mps"]
    err = _field_errors(
        client.patch(
            "/api/params",
            headers=AUTH,
            json={"changes": {"planning.no_such": 1, "control.speed_pid.kp": 10.0}},
        )
    )
    assert set(err) == {"planning.no_such"} and "no such setting" in err["planning.no_such"]
    err = _field_errors(client.patch("/api/params", headers=AUTH, json={"changes": {"planning.rate_hz": 20}}))
    assert "not a live-tunable" in err["planning.rate_hz"]
    err = _field_errors(
        client.patch("/api/params", headers=AUTH, json={"changes": {"control.speed_pid.kp": "fast"}})
    )
    assert "control.speed_pid.kp" in err
    err = _field_errors(
        client.patch("/api/params", headers=AUTH, json={"changes": {"planning.decel_mps2": True}})
    )
    assert "boolean" in err["planning.decel_mps2"]
    err = _field_errors(client.patch("/api/params", headers=AUTH, json={"changes": {}}))
    assert "changes" in err
    err = _field_errors(
        client.patch("/api/params", headers=AUTH, json={"change": {"planning.decel_mps2": 5}})
    )
    assert set(err) >= {"changes"}
    assert session.version == version  # nothing applied
    assert session.settings.planning.max_speed_mps == load_settings().planning.max_speed_mps


def test_patch_params_takes_effect_in_the_running_stack(served):
    client, session, _ = served
    v0 = session.version
    r = client.patch(
        "/api/params",
        headers=AUTH,
        json={"changes": {"planning.max_speed_mps": 6.5, "control.pure_pursuit.lookahead_min_m": 3.25}},
    )
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["version"] == v0 + 1
    assert body["applied"] == {"planning.max_speed_mps": 6.5, "control.pure_pursuit.lookahead_min_m": 3.25}
    assert "planning" in body["nodes"] and "control" in body["nodes"]
    by_path = {p["path"]: p["value"] for p in client.get("/api/params").json()["params"]}
    assert by_path["planning.max_speed_mps"] == 6.5
    assert by_path["control.pure_pursuit.lookahead_min_m"] == 3.25
    # read back from the running nodes: every planning / pure pursuit settings object they hold is the new one
    rt = session.rt
    assert rt is not None
    held = held_models(rt.node("planning"), PlanningParams)
    assert held and all(p.max_speed_mps == 6.5 for p in held)
    held_pp = held_models(rt.node("control"), PurePursuitParams)
    assert held_pp and all(p.lookahead_min_m == 3.25 for p in held_pp)
    assert client.get("/api/health").json()["settings_version"] == v0 + 1


def test_params_save_writes_the_overlay(served):
    client, session, _ = served
    r = client.patch("/api/params", headers=AUTH, json={"changes": {"planning.decel_mps2": 5.5}})
    assert r.status_code == 200
    r = client.post("/api/params/save", headers=AUTH)
    assert r.status_code == 200, r.text
    body = r.json()
    assert Path(body["path"]) == session.overlay_path
    assert body["saved"]["planning.decel_mps2"] == 5.5
    data = yaml.safe_load(session.overlay_path.read_text())
    assert data["planning"]["decel_mps2"] == 5.5
    reloaded = load_settings(overlay=session.overlay_path)
    assert reloaded.planning.decel_mps2 == 5.5
    assert reloaded.planning.rate_hz == load_settings().planning.rate_hz


# --------------------------------------------------------------------------------- missions and tracks
def test_select_mission_and_track_in_as_off(served):
    client, session, _ = served
    staged(client)
    r = client.post("/api/missions/select", headers=AUTH, json={"mission": "trackdrive"})
    assert r.status_code == 200, r.text
    assert r.json()["selected"] == "trackdrive"
    assert (
        session.world is not None and session.world.mission is Mission.TRACKDRIVE and session.world.laps == 10
    )
    assert client.get("/api/laps").json()["laps_target"] == 10
    r = client.post("/api/missions/select", headers=AUTH, json={"mission": "acceleration"})
    assert r.status_code == 409 and "acceleration" in r.json()["detail"]
    assert session.mission is Mission.TRACKDRIVE
    r = client.post("/api/tracks/select", headers=AUTH, json={"track": "fssim/acceleration.yaml"})
    assert r.status_code == 200, r.text
    assert r.json()["selected"] == "fssim/acceleration.yaml"
    assert client.get("/api/missions").json()["selected"] == "acceleration"  # the kind's own mission
    r = client.post(
        "/api/tracks/select", headers=AUTH, json={"track": "fssim/skidpad.yaml", "mission": "autocross"}
    )
    assert r.status_code == 409
    assert client.get("/api/tracks").json()["selected"] == "fssim/acceleration.yaml"
    for bad in ("fssim/nope.yaml", "../../../etc/passwd", "SOURCES.md", "/etc/hostname"):
        r = client.post("/api/tracks/select", headers=AUTH, json={"track": bad})
        assert r.status_code == 404, bad
    r = client.post("/api/tracks/select", headers=AUTH, json={"track": TRACK, "mission": "autocross"})
    assert r.status_code == 200
    assert session.mission is Mission.AUTOCROSS and session.track_label == TRACK


def test_invalid_bodies_are_422_naming_the_field(served):
    client, _, _ = served
    r = client.post("/api/missions/select", headers=AUTH, json={"mission": "rally"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "mission"]
    r = client.post("/api/missions/select", headers=AUTH, json={})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "mission"]
    r = client.post("/api/tracks/select", headers=AUTH, json={"track": ""})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "track"]
    r = client.post("/api/tracks/select", headers=AUTH, json={"track": TRACK, "extra": 1})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "extra"]


@pytest.mark.slow
def test_go_stop_reset_and_select_refused_unless_as_off(served):
    client, session, _ = served
    staged(client)
    r = client.post("/api/sim/go", headers=AUTH)
    assert r.status_code == 202, r.text
    assert r.json()["action"] == "go"
    wait_for(lambda: as_state(client) == "ready", 20, "AS Ready")
    st = client.get("/api/as").json()
    assert st["asms_on"] is True and st["assi"] == "yellow" and st["go_pending"] is True
    r = client.post("/api/missions/select", headers=AUTH, json={"mission": "trackdrive"})
    assert r.status_code == 409 and "AS Off" in r.json()["detail"]
    r = client.post("/api/tracks/select", headers=AUTH, json={"track": "fssim/thin.yaml"})
    assert r.status_code == 409
    assert session.mission is Mission.AUTOCROSS and session.track_label == TRACK
    r = client.post("/api/sim/stop", headers=AUTH)
    assert r.status_code == 202
    wait_for(lambda: as_state(client) == "emergency", 10, "AS Emergency")
    st = client.get("/api/as").json()
    assert st["ebs"] == "triggered" and st["assi"] == "blue_flashing" and st["go_pending"] is False
    assert any(t["state"] == "emergency" for t in st["transitions"])
    assert client.post("/api/sim/go", headers=AUTH).status_code == 409
    assert (
        client.post("/api/missions/select", headers=AUTH, json={"mission": "trackdrive"}).status_code == 409
    )
    r = client.post("/api/sim/reset", headers=AUTH)
    assert r.status_code == 200 and r.json()["state"] == "off"
    wait_for(lambda: as_state(client) == "off", 10, "AS Off")
    assert client.get("/api/as").json()["asms_on"] is False
    assert client.post("/api/missions/select", headers=AUTH, json={"mission": "autocross"}).status_code == 200


# ---------------------------------------------------------------------------------------- websocket
def test_websocket_delivers_at_least_20_messages_per_second(served):
    client, _, srv = served
    staged(client)
    with connect(f"ws://127.0.0.1:{srv.port}/ws", open_timeout=10) as ws:
        first = json.loads(ws.recv(timeout=10))
        assert first["type"] == "track"
        assert first["name"] == TRACK and first["kind"] == "closed"
        track = load_track(default_tracks_dir() / TRACK)
        assert len(first["cones"]["xy"]) == len(track.cones_xy)
        frames: list[tuple[float, dict[str, Any]]] = []
        t_end = time.monotonic() + 2.5
        while time.monotonic() < t_end:
            msg = json.loads(ws.recv(timeout=5))
            if msg["type"] == "telemetry":
                frames.append((time.monotonic(), msg))
    assert len(frames) >= 2.5 * 20 * 0.95
    server_rate = (len(frames) - 1) / (frames[-1][1]["wall"] - frames[0][1]["wall"])
    client_rate = (len(frames) - 1) / (frames[-1][0] - frames[0][0])
    assert server_rate >= 19.5 and client_rate >= 19.0, (server_rate, client_rate)
    seqs = [m["seq"] for _, m in frames]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    last = frames[-1][1]
    assert last["mission"] == "autocross" and last["track"] == TRACK and last["mode"] == "sim"
    assert last["as"]["state"] == "off" and last["asms_on"] is False
    assert last["true_pose"]["x"] == pytest.approx(track.start_xy[0], abs=0.05)
    for key in (
        "t",
        "pose",
        "speed_mps",
        "steer_rad",
        "torque_nm",
        "brake",
        "lap",
        "lap_times_s",
        "cones_hit",
        "path",
    ):
        assert key in last
    if last["path"] is not None:
        assert 2 <= len(last["path"]["xy"]) <= 61
        assert np.isfinite(np.array(last["path"]["xy"])).all()


def test_telemetry_ticks_on_the_runtime_grid_off_the_control_instants(served):
    client, session, srv = served
    staged(client)
    rt = session.rt
    assert rt is not None
    broadcaster = srv.server.config.app.state.broadcaster
    with connect(f"ws://127.0.0.1:{srv.port}/ws", open_timeout=10) as ws:
        stamps: list[float] = []
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            msg = json.loads(ws.recv(timeout=5))
            if msg["type"] == "telemetry":
                stamps.append(msg["t"])
        phase = broadcaster.ticker_phase_s
    assert phase is not None and session.rt is rt
    # the control loop and the safety gate have phase 0 and the frame instants to themselves
    frame = rt.wall_frame_s()
    assert frame == pytest.approx(min(rt.node("control").period_s, rt.node("safety").period_s))
    assert rt.phases["control"] == 0.0 and rt.phases["safety"] == 0.0
    assert all(rt.phases[n] >= runtime.WALL_GUARD_S - 1e-12 for n in ("sim", "estimation", "planning"))
    # the telemetry ticks just after a frame instant, in a frame that neither frame 0 nor the planner uses
    guard = runtime.WALL_GUARD_S + TICKER_GUARD_S
    j = round((phase - guard) / frame)
    assert phase == pytest.approx(j * frame + guard)
    period_frames = round(broadcaster.period_s / frame)
    planner_frame = round((rt.phases["planning"] - runtime.WALL_GUARD_S) / frame)
    assert j % period_frames not in (0, planner_frame % period_frames)
    # one frame per tick: never two for the same instant
    assert len(stamps) >= 20 and np.diff(stamps).min() > 0.5 * broadcaster.period_s
