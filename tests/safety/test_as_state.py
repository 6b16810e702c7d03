"""AS state machine: every state x input combination against the rules, invariants over random sequences."""

from __future__ import annotations

import copy
import gc
import itertools
import logging

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autonomy.msgs import ASState, ControlCommand, Mission
from autonomy.safety.as_state import (
    ASInputs,
    ASStateMachine,
    assi_color,
    assi_lit,
    assi_pattern,
    buzzer_on,
    evaluate_state,
    gate_command,
)
from autonomy.safety.params import SafetyParams

M = Mission.TRACKDRIVE
P = SafetyParams()


@pytest.fixture(autouse=True)
def _quiet_logs():
    logger = logging.getLogger("autonomy.safety.as_state")
    old = logger.level
    logger.setLevel(logging.ERROR)
    yield
    logger.setLevel(old)


def ready_inputs(t: float, **kw) -> ASInputs:
    base = dict(
        t=t,
        mission=M,
        asms_on=True,
        ts_active=True,
        go=False,
        brakes_engaged=True,
        res_estop=False,
        sdc_closed=True,
        ebs_armed=True,
        checks_ok=True,
        mission_finished=False,
        standstill=True,
    )
    base.update(kw)
    return ASInputs(**base)


def machine_in(name: str) -> tuple[ASStateMachine, float]:
    """A machine driven into a start state, and the time of the next (tested) step."""
    m = ASStateMachine(P)
    if name == "off":
        m.step(ASInputs(t=0.0))
        return m, 1.0
    if name == "manual":
        m.step(ASInputs(t=0.0, mission=Mission.MANUAL, ts_active=True))
        return m, 1.0
    m.step(ready_inputs(0.0))
    if name == "ready_young":
        return m, 1.0
    if name == "ready_old":
        return m, 6.0
    m.step(ready_inputs(5.5, go=True))
    m.step(ready_inputs(5.6, go=False, standstill=False))
    if name == "driving":
        return m, 20.0
    if name.startswith("emergency"):
        m.step(ready_inputs(10.0, res_estop=True, standstill=False))
        m.step(ready_inputs(10.1, res_estop=False, standstill=False))
        return m, 12.0 if name == "emergency_young" else 20.0
    if name == "finished":
        m.step(ready_inputs(10.0, mission_finished=True, standstill=True))
        return m, 12.0
    raise ValueError(name)


START_STATES = {
    "off": ASState.OFF,
    "manual": ASState.MANUAL,
    "ready_young": ASState.READY,
    "ready_old": ASState.READY,
    "driving": ASState.DRIVING,
    "emergency_young": ASState.EMERGENCY,
    "emergency_old": ASState.EMERGENCY,
    "finished": ASState.FINISHED,
}


def test_setup_reaches_each_start_state():
    for name, state in START_STATES.items():
        m, _ = machine_in(name)
        assert m.state is state, name


def expected_next(start: str, inp: ASInputs) -> ASState:
    """The rules (T14.8, T14.9, T15), restated independently of the implementation."""
    autonomous = inp.mission in (M, Mission.AUTOCROSS)
    same = inp.mission == M
    asb = inp.checks_ok and inp.ebs_armed and inp.sdc_closed and not inp.res_estop
    off_or_manual = ASState.MANUAL if (inp.mission is Mission.MANUAL and not inp.asms_on) else ASState.OFF
    s = START_STATES[start]
    if s is ASState.EMERGENCY:
        released = not inp.asms_on and inp.standstill and start == "emergency_old"
        return off_or_manual if released else ASState.EMERGENCY
    if s is ASState.FINISHED:
        if not inp.asms_on and inp.standstill:
            return off_or_manual
        ok = inp.mission_finished and inp.standstill and not inp.res_estop
        return ASState.FINISHED if ok else ASState.EMERGENCY
    if s in (ASState.READY, ASState.DRIVING):
        if inp.res_estop or not inp.sdc_closed or inp.faults:
            return ASState.EMERGENCY
        if s is ASState.DRIVING:
            lost = not inp.asms_on or not inp.ts_active or not same or not inp.ebs_armed or not inp.checks_ok
            if lost:
                return ASState.EMERGENCY
            if inp.mission_finished and inp.standstill:
                return ASState.FINISHED
            return ASState.DRIVING
        if not (same and inp.asms_on and asb and inp.ts_active):
            return off_or_manual
        if inp.go and start == "ready_old" and not inp.go_blockers:
            return ASState.DRIVING
        return ASState.READY if inp.brakes_engaged else ASState.OFF
    if inp.mission is Mission.MANUAL and not inp.asms_on:
        return ASState.MANUAL
    if autonomous and inp.asms_on and asb and inp.ts_active and inp.brakes_engaged:
        return ASState.READY
    return ASState.OFF


BOOL_FIELDS = (
    "asms_on",
    "ts_active",
    "go",
    "brakes_engaged",
    "res_estop",
    "sdc_closed",
    "ebs_armed",
    "checks_ok",
    "mission_finished",
    "standstill",
)
MISSIONS = (None, M, Mission.AUTOCROSS, Mission.MANUAL)
FAULTS = ((), ("pose_stale",), "blocker")


@pytest.mark.parametrize("start", list(START_STATES))
def test_every_state_by_every_input_combination(start):
    base, t = machine_in(start)
    gc.disable()  # the loop makes many short-lived objects; full collections would dominate its time
    try:
        _combinations(start, base, t)
    finally:
        gc.enable()


def _combinations(start: str, base: ASStateMachine, t: float) -> None:
    n = 0
    for mission, fault, bits in itertools.product(
        MISSIONS, FAULTS, itertools.product((False, True), repeat=10)
    ):
        kw = dict(zip(BOOL_FIELDS, bits, strict=True))
        if fault == "blocker":
            inp = ASInputs(t=t, mission=mission, go_blockers=("path_stale",), **kw)
        else:
            inp = ASInputs(t=t, mission=mission, faults=fault, **kw)
        m = copy.copy(base)
        m.transitions, m.ignored_go = [], []
        dec = m.step(inp)
        want = expected_next(start, inp)
        assert dec.state is want, f"{start} + {inp} -> {dec.state}, rules say {want}"
        n += 1
    assert n == 4 * 3 * 1024


# A few rows written out, for the reader (start, changes from the nominal AS Ready inputs, expected).
TABLE = [
    ("off", {}, ASState.READY),
    ("off", {"brakes_engaged": False}, ASState.OFF),
    ("off", {"checks_ok": False}, ASState.OFF),
    ("off", {"res_estop": True}, ASState.OFF),
    ("off", {"mission": None}, ASState.OFF),
    ("off", {"mission": Mission.MANUAL, "asms_on": False}, ASState.MANUAL),
    ("ready_young", {"go": True}, ASState.READY),
    ("ready_old", {"go": True}, ASState.DRIVING),
    ("ready_old", {"go": True, "go_blockers": ("pose_stale",)}, ASState.READY),
    ("ready_old", {"res_estop": True}, ASState.EMERGENCY),
    ("ready_old", {"asms_on": False}, ASState.OFF),
    ("driving", {}, ASState.DRIVING),
    ("driving", {"standstill": False, "asms_on": False}, ASState.EMERGENCY),
    ("driving", {"faults": ("pose_stale",)}, ASState.EMERGENCY),
    ("driving", {"mission_finished": True, "standstill": False}, ASState.DRIVING),
    ("driving", {"mission_finished": True, "standstill": True}, ASState.FINISHED),
    ("emergency_young", {"asms_on": False, "standstill": True}, ASState.EMERGENCY),
    ("emergency_old", {"asms_on": False, "standstill": True}, ASState.OFF),
    ("emergency_old", {"mission_finished": True, "standstill": True}, ASState.EMERGENCY),
    ("finished", {"mission_finished": True}, ASState.FINISHED),
    ("finished", {"mission_finished": True, "res_estop": True}, ASState.EMERGENCY),
    ("finished", {"mission_finished": True, "asms_on": False}, ASState.OFF),
]


@pytest.mark.parametrize(("start", "changes", "want"), TABLE)
def test_table(start, changes, want):
    m, t = machine_in(start)
    dec = m.step(ready_inputs(t, **changes))
    assert dec.state is want


def test_go_before_five_seconds_is_ignored_and_logged():
    m = ASStateMachine(P)
    m.step(ready_inputs(0.0))
    dec = m.step(ready_inputs(4.99, go=True))
    assert dec.state is ASState.READY
    assert m.ignored_go and "4.99 s in AS Ready" in m.ignored_go[-1][1]
    # holding the button across the 5 s mark does not start the car: a new press is needed
    assert m.step(ready_inputs(5.2, go=True)).state is ASState.READY
    m.step(ready_inputs(5.3, go=False))
    dec = m.step(ready_inputs(5.4, go=True))
    assert dec.state is ASState.DRIVING
    assert dec.transition is not None and dec.transition.cause == "RES go after 5.40 s in AS Ready"


def test_transition_log_has_time_states_and_cause():
    m = ASStateMachine(P)
    m.step(ready_inputs(0.0))
    m.step(ready_inputs(5.5, go=True))
    m.step(ready_inputs(9.0, mission_finished=True))
    log = [(tr.t, tr.src, tr.dst) for tr in m.transitions]
    assert log == [
        (0.0, ASState.OFF, ASState.READY),
        (5.5, ASState.READY, ASState.DRIVING),
        (9.0, ASState.DRIVING, ASState.FINISHED),
    ]
    assert m.transitions[-1].cause == "mission finished at standstill"
    assert m.ebs_activated


def test_emergency_buzzer_and_assi():
    m, _ = machine_in("driving")
    dec = m.step(ready_inputs(30.0, res_estop=True, standstill=False))
    assert dec.state is ASState.EMERGENCY and dec.cause == "RES e-stop"
    assert dec.buzzer and dec.assi == "blue_flashing"
    # 2 Hz, 50 % duty: on for [0, 0.25) s of each 0.5 s period, for buzzer_s = 9 s
    assert buzzer_on(30.1, 30.0, P.buzzer_hz, P.buzzer_s)
    assert not buzzer_on(30.3, 30.0, P.buzzer_hz, P.buzzer_s)
    assert buzzer_on(38.6, 30.0, P.buzzer_hz, P.buzzer_s)
    assert not buzzer_on(39.1, 30.0, P.buzzer_hz, P.buzzer_s)
    on = sum(buzzer_on(30.0 + k * 0.001, 30.0, 2.0, 9.0) for k in range(9000))
    assert on == 4500
    assert not m.step(ready_inputs(39.5, standstill=True)).buzzer


def test_assi_patterns_and_flashing():
    assert [assi_pattern(s) for s in ASState] == [
        "off",
        "yellow",
        "yellow_flashing",
        "blue_flashing",
        "blue",
        "off",
    ]
    assert (
        assi_color("yellow_flashing") == "yellow"
        and assi_color("blue") == "blue"
        and assi_color("off") is None
    )
    hz = 3.0
    lit = [assi_lit("yellow_flashing", k / 3000.0, hz) for k in range(3000)]
    assert sum(lit) == 1500
    changes = sum(1 for a, b in itertools.pairwise(lit) if a != b)
    assert changes == 5  # 3 Hz over 1 s: on-off-on-off-on-off
    assert all(assi_lit("blue", k * 0.1, hz) for k in range(20))
    assert not any(assi_lit("off", k * 0.1, hz) for k in range(20))


def test_gate_command():
    cmd = ControlCommand(1.0, 0.2, 300.0, 0.0, 8.0)
    for state in ASState:
        out = gate_command(state, cmd, 2.0)
        if state is ASState.DRIVING:
            assert (out.steer_rad, out.torque_nm, out.brake) == (0.2, 300.0, 0.0)
        else:
            assert out.torque_nm == 0.0 and out.brake == 1.0
    assert gate_command(ASState.EMERGENCY, cmd, 2.0).steer_rad == 0.2
    assert (
        gate_command(ASState.EMERGENCY, cmd, 2.0, steer_in_emergency=False, last_steer_rad=0.1).steer_rad
        == 0.1
    )
    assert gate_command(ASState.READY, cmd, 2.0).steer_rad == 0.0
    held = gate_command(ASState.DRIVING, cmd, 2.0, hold=True)
    assert (held.torque_nm, held.brake, held.steer_rad) == (0.0, 1.0, 0.2)
    bad = ControlCommand(1.0, float("nan"), 300.0, 0.0)
    out = gate_command(ASState.DRIVING, bad, 2.0, last_steer_rad=0.05)
    assert (out.torque_nm, out.brake, out.steer_rad) == (0.0, 1.0, 0.05)
    clipped = gate_command(ASState.DRIVING, ControlCommand(1.0, 0.0, -5.0, 3.0), 2.0)
    assert clipped.torque_nm == 0.0 and clipped.brake == 1.0


def test_evaluate_state_is_the_flowchart():
    kw = dict(
        ebs_activated=False,
        finish_activation=False,
        mission_finished=False,
        standstill=True,
        res_estop=False,
        mission=M,
        asms_on=True,
        asb_ok=True,
        ts_active=True,
        r2d=False,
        brakes_engaged=True,
    )
    assert evaluate_state(**kw) is ASState.READY
    assert evaluate_state(**{**kw, "r2d": True}) is ASState.DRIVING
    assert evaluate_state(**{**kw, "brakes_engaged": False}) is ASState.OFF
    assert evaluate_state(**{**kw, "ebs_activated": True}) is ASState.EMERGENCY
    fin = {**kw, "ebs_activated": True, "finish_activation": True, "mission_finished": True}
    assert evaluate_state(**fin) is ASState.FINISHED
    assert evaluate_state(**{**fin, "standstill": False}) is ASState.EMERGENCY
    assert evaluate_state(**{**fin, "res_estop": True}) is ASState.EMERGENCY


# --------------------------------------------------------------------------- random sequences, invariants
def mostly(p_true: float):
    return st.integers(0, 99).map(lambda u: u < round(100 * p_true))


step_inputs = st.fixed_dictionaries(
    {
        "dt": st.sampled_from([0.01, 0.05, 0.3, 1.0, 2.5, 6.0]),
        "mission": st.sampled_from([M, M, M, M, M, M, None, Mission.AUTOCROSS, Mission.MANUAL]),
        "asms_on": mostly(0.9),
        "ts_active": mostly(0.95),
        "go": mostly(0.3),
        "brakes_engaged": mostly(0.9),
        "res_estop": mostly(0.04),
        "sdc_closed": mostly(0.97),
        "ebs_armed": mostly(0.97),
        "checks_ok": mostly(0.95),
        "mission_finished": mostly(0.1),
        "standstill": mostly(0.5),
        "faults": st.sampled_from([(), (), (), (), (), (), (), (), (), ("cones_stale",)]),
        "go_blockers": st.sampled_from([(), (), (), (), ("path_missing",)]),
        "torque": st.sampled_from([-50.0, 0.0, 120.0, 900.0]),
    }
)


@settings(max_examples=150, deadline=None)
@given(st.lists(step_inputs, min_size=1, max_size=60))
def test_invariants_over_random_sequences(seq):
    m = ASStateMachine(P)
    t = 0.0
    prev_state = m.state
    prev_go = False
    ready_since = None
    emergency_since = None
    for s in seq:
        t += s["dt"]
        kw = {k: v for k, v in s.items() if k not in ("dt", "torque")}
        inp = ASInputs(t=t, **kw)
        dec = m.step(inp)
        state = dec.state
        # never AS Driving without >= 5 s in AS Ready before a fresh go
        if state is ASState.DRIVING and prev_state is not ASState.DRIVING:
            assert prev_state is ASState.READY
            assert inp.go and not prev_go
            assert ready_since is not None and t - ready_since >= P.ready_to_go_s - 1e-9
            assert not inp.faults and not inp.go_blockers
        # no torque outside AS Driving
        out = gate_command(state, ControlCommand(t, 0.1, s["torque"], 0.0), t, hold=m.drive_hold_active(t))
        if state is not ASState.DRIVING:
            assert out.torque_nm == 0.0 and out.brake == 1.0
        assert out.torque_nm >= 0.0
        # AS Emergency is absorbing until ASMS off at standstill after the buzzer time
        if prev_state is ASState.EMERGENCY and state is not ASState.EMERGENCY:
            assert not inp.asms_on and inp.standstill
            assert emergency_since is not None and t - emergency_since >= P.buzzer_s - 1e-9
            assert state in (ASState.OFF, ASState.MANUAL)
        # AS Finished only at standstill with the mission finished
        if state is ASState.FINISHED:
            assert inp.standstill and inp.mission_finished
            assert prev_state in (ASState.DRIVING, ASState.FINISHED)
        # the log matches what happened
        if state is not prev_state:
            tr = m.transitions[-1]
            assert (tr.t, tr.src, tr.dst) == (t, prev_state, state) and tr.cause
        if state is ASState.READY and prev_state is not ASState.READY:
            ready_since = t
        if state is ASState.EMERGENCY and prev_state is not ASState.EMERGENCY:
            emergency_since = t
        prev_state, prev_go = state, inp.go


def test_gate_passes_valid_axle_shares_only_in_driving():
    cmd = ControlCommand(1.0, 0.0, 300.0, 0.0, 8.0, rear_torque_share=0.7, brake_front_share=0.6)
    out = gate_command(ASState.DRIVING, cmd, 2.0)
    assert (out.rear_torque_share, out.brake_front_share) == (0.7, 0.6)
    # a share that is no fraction is dropped: the car's own split, never more torque on one axle
    for bad in (float("nan"), -0.1, 1.5, float("inf")):
        out = gate_command(ASState.DRIVING, ControlCommand(1.0, 0.0, 300.0, 0.0, 8.0, bad, bad), 2.0)
        assert out.rear_torque_share is None and out.brake_front_share is None and out.torque_nm == 300.0
    # braking outside AS Driving is at the car's own balance
    for state in (ASState.EMERGENCY, ASState.READY, ASState.FINISHED):
        out = gate_command(state, cmd, 2.0)
        assert out.brake == 1.0 and out.rear_torque_share is None and out.brake_front_share is None
