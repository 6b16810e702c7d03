"""The ADS-DV DBC, the codec's validation, and the pure frame mappings."""

from __future__ import annotations

import math

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autonomy.msgs import ASState, ASStatus, ControlCommand, EBSState, Mission, MissionStatus, VehicleState
from autonomy.vehicle.can import (
    DEFAULT_DBC,
    AdsDvCodec,
    AiRequestView,
    Frame,
    FrameCounters,
    VcuView,
    ai2vcu_values,
    logger_values,
    mission_status_code,
    motor_speed_limit_rpm,
)
from autonomy.vehicle.params import VehicleParams

VP = VehicleParams()


def status(state: ASState, mission: Mission | None = Mission.TRACKDRIVE, ebs=EBSState.ARMED) -> ASStatus:
    return ASStatus(0.0, state, mission, ebs)


def test_dbc_has_the_adsdv_message_set():
    db = cantools.database.load_file(str(DEFAULT_DBC))
    ids = {m.name: m.frame_id for m in db.messages}
    assert ids == {
        "NMT": 0x000,
        "RES_EMCY": 0x081,
        "RES_TPDO": 0x181,
        "RES_Bootup": 0x701,
        "VCU_STATUS": 0x120,
        "VCU2LOG_Dynamics1": 0x500,
        "AI2LOG_Dynamics2": 0x501,
        "VCU2LOG_Status": 0x502,
        "AI2VCU_Status": 0x510,
        "AI2VCU_Drive_F": 0x511,
        "AI2VCU_Drive_R": 0x512,
        "AI2VCU_Steer": 0x513,
        "AI2VCU_Brake": 0x514,
        "VCU2AI_Status": 0x520,
        "VCU2AI_Drive_F": 0x521,
        "VCU2AI_Drive_R": 0x522,
        "VCU2AI_Steer": 0x523,
        "VCU2AI_Brake": 0x524,
        "VCU2AI_Speeds": 0x525,
        "VCU2AI_Wheel_counts": 0x526,
    }
    steer = db.get_message_by_name("AI2VCU_Steer").get_signal_by_name("STEER_REQUEST")
    assert (steer.start, steer.length, steer.is_signed, steer.scale, steer.minimum, steer.maximum) == (
        0,
        16,
        True,
        0.1,
        -21,
        21,
    )
    trq = db.get_message_by_name("AI2VCU_Drive_F").get_signal_by_name("FRONT_AXLE_TRQ_REQUEST")
    assert (trq.scale, trq.minimum, trq.maximum) == (0.1, 0, 195)
    st_ = db.get_message_by_name("VCU2LOG_Status").get_signal_by_name("Cones_count_all")
    assert (st_.start, st_.length) == (23, 17)
    assert db.get_message_by_name("AI2VCU_Status").cycle_time == 10
    assert db.get_message_by_name("RES_TPDO").cycle_time == 30


def test_encoding_bytes_follow_the_adsdv_layout():
    c = AdsDvCodec()
    assert c.encode("AI2VCU_Steer", {"STEER_REQUEST": -12.3}).data == bytes.fromhex("85ff")  # -123 int16 LE
    drive = c.encode("AI2VCU_Drive_F", {"FRONT_AXLE_TRQ_REQUEST": 100.5, "FRONT_MOTOR_SPEED_MAX": 4000})
    assert drive.data == bytes.fromhex("ed03a00f") and drive.arbitration_id == 0x511
    stat = c.encode(
        "AI2VCU_Status",
        {
            "HANDSHAKE": 1,
            "MISSION_STATUS": 2,
            "DIRECTION_REQUEST": 1,
            "LAP_COUNTER": 3,
            "CONES_COUNT_ALL": 300,
        },
    )
    assert stat.data == bytes.fromhex("016003002c010000")
    pdo = c.encode("RES_TPDO", {"ESTOP_STATUS": 1, "K2_SWITCH_GO_STATUS": 1, "RADIO_STRENGTH": 87})
    assert pdo.data[0] == 0b11 and pdo.data[6] == 87 and len(pdo.data) == 8
    assert c.encode("AI2VCU_Brake", {"HYD_PRESS_F_REQ_pct": 37.5}).data == bytes([75, 0])


def test_res_frames_move_with_the_node_id():
    c = AdsDvCodec(res_node_id=5)
    assert (
        c.frame_id("RES_TPDO") == 0x185
        and c.frame_id("RES_Bootup") == 0x705
        and c.frame_id("RES_EMCY") == 0x085
    )
    assert c.frame_id("NMT") == 0x000
    msg = can.Message(arbitration_id=0x185, data=bytes([2, 0, 0, 0, 0, 0, 50, 0]), is_extended_id=False)
    f = c.decode(msg)
    assert f == Frame(
        "RES_TPDO",
        {"ESTOP_STATUS": 0.0, "K2_SWITCH_GO_STATUS": 1.0, "K3_SWITCH_STATUS": 0.0, "RADIO_STRENGTH": 50.0},
    )
    assert c.decode(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False)) is None
    with pytest.raises(ValueError):
        AdsDvCodec(res_node_id=0)


def test_encode_clamps_to_the_dbc_range_and_counts():
    c = AdsDvCodec()
    f = c.decode(c.encode("AI2VCU_Drive_F", {"FRONT_AXLE_TRQ_REQUEST": 300.0, "FRONT_MOTOR_SPEED_MAX": -5}))
    assert f is not None and f.values == {"FRONT_AXLE_TRQ_REQUEST": 195.0, "FRONT_MOTOR_SPEED_MAX": 0.0}
    assert c.counters.clamped == 2
    with pytest.raises(ValueError):
        c.encode("AI2VCU_Steer", {"STEER_REQUEST": math.nan})


def frame(i: int, data: bytes, **kw) -> can.Message:
    return can.Message(arbitration_id=i, data=data, is_extended_id=kw.pop("ext", False), **kw)


def test_decode_drops_bad_frames_by_kind():
    c = AdsDvCodec()
    assert c.decode(frame(0x511, bytes(3))) is None  # short
    assert c.decode(frame(0x511, bytes(8))) is None  # long
    assert c.decode(frame(0x7FF, bytes(8))) is None  # unknown id
    assert c.decode(frame(0x511, bytes(4), ext=True)) is None  # extended
    assert c.decode(frame(0x511, bytes(4), is_remote_frame=True)) is None
    assert c.decode(frame(0x511, bytes([0xD0, 0x07, 0, 0]))) is None  # 200.0 Nm > 195
    assert c.decode(frame(0x513, (220).to_bytes(2, "little", signed=True))) is None  # 22.0 deg > 21
    assert c.decode(frame(0x524, bytes([0, 0, 0, 0, 0x00]))) is None  # STATUS_EBS 0 outside 1..3
    assert c.decode(frame(0x525, (1251).to_bytes(2, "little") + bytes(6))) is None  # wheel rpm > 1250
    cnt = c.counters
    assert (cnt.malformed, cnt.unknown, cnt.out_of_range, cnt.rx) == (3, 2, 4, 0)
    ok = c.decode(frame(0x511, bytes([0x9E, 0x07, 0, 0])))  # 195.0 Nm, the limit itself
    assert ok is not None and ok.values["FRONT_AXLE_TRQ_REQUEST"] == pytest.approx(195.0)
    assert c.decode(frame(0x511, bytes(4)), accept={"AI2VCU_Steer"}) is None and c.counters.ignored == 1


def test_ai2vcu_values_torque_split_brake_rule_and_limits():
    cmd = ControlCommand(0.0, math.radians(30.0), 1365.0, 0.0, 10.0)
    v = ai2vcu_values(cmd, status(ASState.DRIVING), None, handshake=True, vehicle=VP, speed_mps=9.0)
    assert v["AI2VCU_Drive_F"]["FRONT_AXLE_TRQ_REQUEST"] == pytest.approx(195.0)  # 1365 / 2 / 3.5
    assert v["AI2VCU_Drive_R"]["REAR_AXLE_TRQ_REQUEST"] == pytest.approx(195.0)
    rpm = VP.max_speed_mps / VP.tyre.radius_m * 60 / (2 * math.pi) * 3.5
    assert v["AI2VCU_Drive_F"]["FRONT_MOTOR_SPEED_MAX"] == pytest.approx(rpm) == pytest.approx(3971.0, abs=1)
    assert motor_speed_limit_rpm(VP.model_copy(update={"max_speed_mps": 40.0})) == 4000.0
    assert v["AI2VCU_Steer"]["STEER_REQUEST"] == 21.0
    s = v["AI2VCU_Status"]
    assert (s["HANDSHAKE"], s["ESTOP_REQUEST"], s["MISSION_STATUS"], s["DIRECTION_REQUEST"]) == (1, 0, 2, 1)
    assert (s["VEH_SPEED_ACTUAL"], s["VEH_SPEED_DEMAND"]) == (32.0, 36.0)
    # any brake request forces zero torque; the pressure goes in 0.5 % steps
    braking = ai2vcu_values(
        ControlCommand(0.0, 0.0, 500.0, 0.123), status(ASState.DRIVING), None, handshake=False, vehicle=VP
    )
    assert braking["AI2VCU_Drive_F"]["FRONT_AXLE_TRQ_REQUEST"] == 0.0
    assert braking["AI2VCU_Brake"] == {"HYD_PRESS_F_REQ_pct": 12.5, "HYD_PRESS_R_REQ_pct": 12.5}
    # outside AS Driving: no torque whatever the command says, neutral direction
    ready = ai2vcu_values(
        ControlCommand(0.0, 0.0, 500.0, 0.0), status(ASState.READY), None, handshake=False, vehicle=VP
    )
    assert (
        ready["AI2VCU_Drive_R"]["REAR_AXLE_TRQ_REQUEST"] == 0.0
        and ready["AI2VCU_Status"]["DIRECTION_REQUEST"] == 0
    )
    em = ai2vcu_values(
        ControlCommand(0.0, 0.0, 0.0, 1.0),
        status(ASState.EMERGENCY, ebs=EBSState.TRIGGERED),
        None,
        handshake=False,
        vehicle=VP,
    )
    assert em["AI2VCU_Status"]["ESTOP_REQUEST"] == 1.0


def test_mission_status_codes():
    assert mission_status_code(None, None) == 0
    assert mission_status_code(status(ASState.OFF, None), None) == 0
    assert mission_status_code(status(ASState.READY), None) == 1
    assert mission_status_code(status(ASState.DRIVING), MissionStatus(0.0, Mission.TRACKDRIVE, laps=3)) == 2
    assert (
        mission_status_code(status(ASState.DRIVING), MissionStatus(0.0, Mission.TRACKDRIVE, finished=True))
        == 3
    )
    assert mission_status_code(status(ASState.FINISHED), None) == 3
    assert mission_status_code(status(ASState.OFF, Mission.MANUAL), None) == 0


def test_logger_values_scaling():
    c = AdsDvCodec()
    odom = VehicleState(0.0, 0.0, 0.0, 0.0, vx=10.0, yaw_rate=0.5, ax=-3.0)
    cmd = ControlCommand(0.0, math.radians(-10.0), 682.5, 0.0, 12.0)
    v = logger_values(
        cmd,
        status(ASState.DRIVING),
        MissionStatus(0.0, Mission.TRACKDRIVE, laps=17),
        vehicle=VP,
        odom=odom,
        steer_actual_rad=math.radians(-9.5),
        cones_actual=12,
        cones_all=100000,
    )
    dyn1 = c.decode(c.encode("VCU2LOG_Dynamics1", v["VCU2LOG_Dynamics1"])).values
    assert (dyn1["Speed_actual"], dyn1["Speed_target"], dyn1["Steer_actual"], dyn1["Steer_target"]) == (
        36,
        43,
        -9.5,
        -10,
    )
    assert dyn1["Drive_trq_target_pct"] == 50
    dyn2 = c.decode(c.encode("AI2LOG_Dynamics2", v["AI2LOG_Dynamics2"])).values
    assert dyn2["Accel_longitudinal_mps2"] == -3.0 and dyn2["Accel_lateral_mps2"] == 5.0
    assert dyn2["Yaw_rate_degps"] == pytest.approx(math.degrees(0.5), abs=1 / 128)
    stat = c.decode(c.encode("VCU2LOG_Status", v["VCU2LOG_Status"])).values
    assert (stat["State_ASSI"], stat["State_EBS"], stat["AMI_STATE"], stat["Lap_counter"]) == (3, 2, 4, 1)
    assert (stat["Cones_count_actual"], stat["Cones_count_all"]) == (12, 100000)


def test_vcu_view_to_vehicle_inputs():
    c = AdsDvCodec()
    view = VcuView()
    view.apply(
        1.0,
        c.decode(
            c.encode(
                "VCU2AI_Status",
                {
                    "HANDSHAKE": 1,
                    "AS_SWITCH_STATUS": 1,
                    "TS_SWITCH_STATUS": 1,
                    "GO_SIGNAL": 0,
                    "AMI_STATE": 4,
                    "AS_STATE": 2,
                },
            )
        ),
    )
    inputs = view.vehicle_inputs(1.0, res_estop=False, res_go=True)
    # no VCU2AI_Brake yet: the EBS is not known to be armed, the brakes not known to be engaged
    assert (inputs.asms_on, inputs.ts_active, inputs.go, inputs.mission) == (
        True,
        True,
        True,
        Mission.TRACKDRIVE,
    )
    assert (inputs.ebs_armed, inputs.brakes_engaged, inputs.sdc_closed) == (False, False, True)
    view.apply(
        1.0, c.decode(c.encode("VCU2AI_Brake", {"STATUS_EBS": 2, "STATUS_BRK": 2, "HYD_PRESS_F_pct": 40}))
    )
    inputs = view.vehicle_inputs(1.0, res_estop=True, res_go=False)
    assert (inputs.ebs_armed, inputs.brakes_engaged, inputs.res_estop, inputs.go) == (True, True, True, False)
    assert view.handshake and view.as_state is ASState.READY and view.brake_pct() == 40.0
    view.apply(1.1, c.decode(c.encode("VCU2AI_Status", {"AMI_STATE": 7, "SHUTDOWN_CAUSE": 1})))
    inputs = view.vehicle_inputs(1.1, res_estop=False, res_go=False)
    assert inputs.mission is None and not inputs.sdc_closed


def test_ai_request_view_applies_the_vcu_rules():
    c = AdsDvCodec()
    ai = AiRequestView()
    assert ai.brake_fraction() == 1.0 and ai.torque_nm(3.5) == 0.0
    for name, vals in ai2vcu_values(
        ControlCommand(0.0, 0.1, 700.0, 0.0), status(ASState.DRIVING), None, handshake=True, vehicle=VP
    ).items():
        ai.apply(2.0, c.decode(c.encode(name, vals)))
    assert ai.torque_nm(3.5) == pytest.approx(700.0, abs=0.35) and ai.brake_fraction() == 0.0
    assert ai.steer_rad() == pytest.approx(0.1, abs=math.radians(0.05))
    assert ai.timeouts(2.05, 0.1) == dict.fromkeys(
        ("AI2VCU_Status", "AI2VCU_Drive_F", "AI2VCU_Drive_R", "AI2VCU_Steer", "AI2VCU_Brake"), False
    )
    assert all(ai.timeouts(2.2, 0.1).values())
    ai.apply(2.01, c.decode(c.encode("AI2VCU_Status", {"MISSION_STATUS": 1, "DIRECTION_REQUEST": 1})))
    assert ai.torque_nm(3.5) == 0.0  # mission not running: no torque


# ------------------------------------------------------------------------------------------------ fuzzing
CODEC = AdsDvCodec()
KNOWN_IDS = sorted(CODEC.frame_id(m.name) for m in CODEC.db.messages)


@settings(max_examples=400, deadline=None)
@given(
    st.one_of(st.sampled_from(KNOWN_IDS), st.integers(0, 0x7FF)),
    st.binary(min_size=0, max_size=8),
    st.booleans(),
)
def test_random_frames_decode_within_range_or_are_counted(arb_id, data, ext):
    c = CODEC
    c.counters = FrameCounters()
    msg = can.Message(arbitration_id=arb_id, data=data, is_extended_id=ext)
    f = c.decode(msg)
    cnt = c.counters
    assert cnt.rx + cnt.rejected == 1
    if f is None:
        return
    m = c.message(f.name)
    assert not ext and len(data) == m.length and c.frame_id(f.name) == arb_id
    for sig in m.signals:
        assert sig.minimum - 1e-9 <= f.values[sig.name] <= sig.maximum + 1e-9
    assert f.values == pytest.approx(m.decode(data, decode_choices=False))


OUT_OF_RANGE = [
    ("AI2VCU_Drive_F", "FRONT_AXLE_TRQ_REQUEST", st.integers(1951, 65535)),
    ("AI2VCU_Drive_R", "REAR_AXLE_TRQ_REQUEST", st.integers(1951, 65535)),
    ("AI2VCU_Drive_F", "FRONT_MOTOR_SPEED_MAX", st.integers(4001, 65535)),
    ("AI2VCU_Steer", "STEER_REQUEST", st.one_of(st.integers(211, 32767), st.integers(-32768, -211))),
    ("AI2VCU_Brake", "HYD_PRESS_F_REQ_pct", st.integers(201, 255)),
    ("AI2VCU_Status", "DIRECTION_REQUEST", st.just(3)),
]


@st.composite
def bad_ai_frames(draw):
    kind = draw(st.sampled_from(["length", "unknown", "range"]))
    if kind == "unknown":
        ids = set(KNOWN_IDS)
        arb = draw(st.integers(0x001, 0x7FF).filter(lambda i: i not in ids))
        return can.Message(arbitration_id=arb, data=draw(st.binary(max_size=8)), is_extended_id=False)
    if kind == "length":
        name = draw(
            st.sampled_from(
                ["AI2VCU_Status", "AI2VCU_Drive_F", "AI2VCU_Drive_R", "AI2VCU_Steer", "AI2VCU_Brake"]
            )
        )
        m = CODEC.message(name)
        n = draw(st.integers(0, 8).filter(lambda k: k != m.length))
        return can.Message(
            arbitration_id=m.frame_id, data=draw(st.binary(min_size=n, max_size=n)), is_extended_id=False
        )
    name, sig, raw = draw(st.sampled_from(OUT_OF_RANGE))
    m = CODEC.message(name)
    values = {s.name: 0 for s in m.signals}
    values[sig] = draw(raw)
    data = m.encode(values, scaling=False, strict=False)
    return can.Message(arbitration_id=m.frame_id, data=data, is_extended_id=False)


@settings(max_examples=100, deadline=None)
@given(st.lists(bad_ai_frames(), min_size=1, max_size=12))
def test_bad_frames_never_change_the_request(frames):
    c = CODEC
    c.counters = FrameCounters()
    ai = AiRequestView()
    for name, vals in ai2vcu_values(
        ControlCommand(0.0, 0.0, 0.0, 1.0), status(ASState.READY), None, handshake=True, vehicle=VP
    ).items():
        ai.apply(0.0, c.decode(c.encode(name, vals)))
    before = (ai.torque_nm(3.5), ai.brake_fraction(), ai.steer_rad(), dict(ai.status))
    for msg in frames:
        f = c.decode(msg)
        assert f is None
        ai.apply(0.1, f) if f is not None else None
    assert (ai.torque_nm(3.5), ai.brake_fraction(), ai.steer_rad(), dict(ai.status)) == before
    assert c.counters.rejected == len(frames)


# ------------------------------------------------------------------------------------------ axle split
def _driving() -> ASStatus:
    return ASStatus(0.0, ASState.DRIVING, Mission.TRACKDRIVE, EBSState.ARMED)


def test_frames_carry_distinct_front_and_rear_torque_requests() -> None:
    cmd = ControlCommand(0.0, 0.0, 800.0, 0.0, 10.0, rear_torque_share=0.7)
    v = ai2vcu_values(cmd, _driving(), None, handshake=True, vehicle=VP)
    f = v["AI2VCU_Drive_F"]["FRONT_AXLE_TRQ_REQUEST"]
    r = v["AI2VCU_Drive_R"]["REAR_AXLE_TRQ_REQUEST"]
    assert (f + r) * VP.gear_ratio == pytest.approx(800.0)
    assert r / (f + r) == pytest.approx(0.7)
    # the rear motor's cap (195 N m): the excess goes to the front, the total is kept
    big = ai2vcu_values(ControlCommand(0.0, 0.0, 1200.0, 0.0, 10.0, rear_torque_share=0.9), _driving(), None,
                        handshake=True, vehicle=VP)
    assert big["AI2VCU_Drive_R"]["REAR_AXLE_TRQ_REQUEST"] == pytest.approx(195.0)
    assert big["AI2VCU_Drive_F"]["FRONT_AXLE_TRQ_REQUEST"] == pytest.approx(1200.0 / VP.gear_ratio - 195.0)
    # no share: the car's fixed split
    d = ai2vcu_values(ControlCommand(0.0, 0.0, 800.0, 0.0, 10.0), _driving(), None, handshake=True, vehicle=VP)
    assert d["AI2VCU_Drive_R"]["REAR_AXLE_TRQ_REQUEST"] == pytest.approx(800.0 * VP.rear_drive_fraction / 3.5)


def test_frames_carry_distinct_front_and_rear_pressures_and_round_trip() -> None:
    codec = AdsDvCodec()
    cmd = ControlCommand(0.0, 0.0, 0.0, 0.4, 5.0, brake_front_share=0.8)
    v = ai2vcu_values(cmd, _driving(), None, handshake=True, vehicle=VP)
    pf, pr = v["AI2VCU_Brake"]["HYD_PRESS_F_REQ_pct"], v["AI2VCU_Brake"]["HYD_PRESS_R_REQ_pct"]
    bal = VP.brake_front_fraction
    assert pf == pytest.approx(100.0 * 0.4 * 0.8 / bal, abs=0.25)
    assert pr == pytest.approx(100.0 * 0.4 * 0.2 / (1.0 - bal), abs=0.25)
    # the VCU side reads back the total and the share from the two pressures (through real frames)
    view = AiRequestView()
    frame = codec.decode(codec.encode("AI2VCU_Brake", v["AI2VCU_Brake"]))
    assert frame is not None
    view.apply(0.0, frame)
    brake, front = view.brake_request(bal)
    assert brake == pytest.approx(0.4, abs=0.005) and front == pytest.approx(0.8, abs=0.01)
    # equal pressures without a share, as before
    eq = ai2vcu_values(ControlCommand(0.0, 0.0, 0.0, 0.4, 5.0), _driving(), None, handshake=True, vehicle=VP)
    assert eq["AI2VCU_Brake"]["HYD_PRESS_F_REQ_pct"] == eq["AI2VCU_Brake"]["HYD_PRESS_R_REQ_pct"] == 40.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_shares_fall_back_to_the_fixed_split(bad: float) -> None:
    ref = ai2vcu_values(ControlCommand(0.0, 0.0, 600.0, 0.0, 5.0), _driving(), None, handshake=True, vehicle=VP)
    got = ai2vcu_values(ControlCommand(0.0, 0.0, 600.0, 0.0, 5.0, bad, bad), _driving(), None, handshake=True,
                        vehicle=VP)
    assert got == ref
    brk = ai2vcu_values(ControlCommand(0.0, 0.0, 0.0, 0.3, 5.0, bad, bad), _driving(), None, handshake=True,
                        vehicle=VP)
    assert brk["AI2VCU_Brake"]["HYD_PRESS_F_REQ_pct"] == brk["AI2VCU_Brake"]["HYD_PRESS_R_REQ_pct"] == 30.0


def test_out_of_range_shares_are_clamped_and_never_add_force() -> None:
    v = ai2vcu_values(ControlCommand(0.0, 0.0, 600.0, 0.0, 5.0, rear_torque_share=3.0), _driving(), None,
                      handshake=True, vehicle=VP)
    f, r = v["AI2VCU_Drive_F"]["FRONT_AXLE_TRQ_REQUEST"], v["AI2VCU_Drive_R"]["REAR_AXLE_TRQ_REQUEST"]
    assert f == 0.0 and (f + r) * VP.gear_ratio == pytest.approx(600.0)
    b = ai2vcu_values(ControlCommand(0.0, 0.0, 0.0, 0.2, 5.0, brake_front_share=-1.0), _driving(), None,
                      handshake=True, vehicle=VP)
    # all on the rear axle: 0.2 of the car's full force needs 0.2 / 0.35 of the rear pressure, none in front
    assert b["AI2VCU_Brake"]["HYD_PRESS_F_REQ_pct"] == 0.0
    assert b["AI2VCU_Brake"]["HYD_PRESS_R_REQ_pct"] == pytest.approx(100.0 * 0.2 / 0.35, abs=0.25)
