"""The autonomous system (AS) state machine of FS rules T14.8, pure.

The state is re-evaluated from the inputs every cycle with the flowchart of T14.8.3 (:func:`evaluate_state`):

1. EBS activated: mission finished and standstill (and the shutdown circuit not opened by the RES) -> AS
   Finished, otherwise -> AS Emergency.
2. Manual mission selected with the ASMS off -> Manual driving.
3. Mission selected, ASMS on, ASB/EBS checks passed and TS active: with R2D -> AS Driving; with the brakes
   engaged -> AS Ready; otherwise -> AS Off. Any of them missing -> AS Off.

Two memories sit beside the flowchart, as on a real car: the EBS activation latch and the R2D latch.

* The EBS is activated (:class:`ASStateMachine` ``ebs_activated``) in AS Ready or AS Driving by a RES e-stop,
  an opened shutdown circuit or a fault from the watchdogs; in AS Driving also by the ASMS switched off, the TS
  deactivated, the mission deselected or changed, the EBS reported unavailable or the EBS/ASB checks no longer
  passing, and by the mission layer
  reporting the mission finished at standstill (the AS then activates the EBS itself, which gives AS Finished).
  An activation for any other reason leads to AS Emergency, which is absorbing: the EBS is released only with
  the ASMS off at standstill and, in AS Emergency, not before the buzzer sounded its full time (T14.9).
* R2D is entered only by a rising edge of the RES "go" after at least ``ready_to_go_s`` (5 s) in AS Ready
  with no fault blocking it (T14.8.4); an earlier or blocked go is ignored and logged. R2D ends whenever the
  state is not AS Driving.

:func:`gate_command` is the actuation gate: the control command passes only in AS Driving (after
``drive_hold_s``), elsewhere torque is zero and the brake fully requested; steering may follow the command
during an emergency stop (T14.6.2). :func:`assi_pattern`, :func:`assi_lit` and :func:`buzzer_on` give the
ASSI and buzzer outputs of T14.9 as functions of the state and time.
"""

from __future__ import annotations

import logging
import math
from typing import NamedTuple

from autonomy.msgs import ASState, ControlCommand, Mission
from autonomy.safety.params import SafetyParams

log = logging.getLogger(__name__)

CAUSE_MISSION_FINISHED = "mission finished at standstill"
CAUSE_RES = "RES e-stop"

#: ASSI light pattern per AS state (T14.9).
ASSI_PATTERN: dict[ASState, str] = {
    ASState.OFF: "off",
    ASState.READY: "yellow",
    ASState.DRIVING: "yellow_flashing",
    ASState.EMERGENCY: "blue_flashing",
    ASState.FINISHED: "blue",
    ASState.MANUAL: "off",
}


class ASInputs(NamedTuple):
    """Everything the AS state depends on at time ``t`` [s].

    Attributes:
        mission: the selected mission (None: none selected).
        asms_on, ts_active, go, brakes_engaged, res_estop, sdc_closed, ebs_armed: the car's switches and
            signals (autonomy.msgs.VehicleInputs).
        checks_ok: the initial EBS check (autonomy.safety.ebs.EbsCheck) has passed.
        mission_finished: the mission layer reports the mission finished.
        standstill: the car is at standstill.
        faults: faults that demand an emergency stop in AS Ready and AS Driving.
        go_blockers: faults that only keep a go from being accepted (R2D).
    """

    t: float
    mission: Mission | None = None
    asms_on: bool = False
    ts_active: bool = False
    go: bool = False
    brakes_engaged: bool = False
    res_estop: bool = False
    sdc_closed: bool = True
    ebs_armed: bool = True
    checks_ok: bool = False
    mission_finished: bool = False
    standstill: bool = True
    faults: tuple[str, ...] = ()
    go_blockers: tuple[str, ...] = ()


class Transition(NamedTuple):
    """One state change: at ``t`` [s] from ``src`` to ``dst`` because of ``cause``."""

    t: float
    src: ASState
    dst: ASState
    cause: str


class ASDecision(NamedTuple):
    """The AS outputs of one cycle.

    Attributes:
        state: the AS state; ebs_activated / ebs_cause: the EBS latch and why it was activated.
        r2d: ready-to-drive latched; cause: cause of the latest transition.
        assi: ASSI pattern name (ASSI_PATTERN); assi_on: the ASSI is lit at ``t``.
        buzzer: the emergency buzzer period is running; buzzer_on: it sounds at ``t`` (50 % duty).
        transition: the transition made in this cycle, if any.
        since: time the current state was entered [s].
    """

    t: float
    state: ASState
    ebs_activated: bool
    ebs_cause: str
    r2d: bool
    cause: str
    assi: str
    assi_on: bool
    buzzer: bool
    buzzer_on: bool
    transition: Transition | None
    since: float


def mission_selected(mission: Mission | None) -> bool:
    """An autonomous mission is selected (not none, not manual driving)."""
    return mission is not None and mission is not Mission.MANUAL


def evaluate_state(
    *,
    ebs_activated: bool,
    finish_activation: bool,
    mission_finished: bool,
    standstill: bool,
    res_estop: bool,
    mission: Mission | None,
    asms_on: bool,
    asb_ok: bool,
    ts_active: bool,
    r2d: bool,
    brakes_engaged: bool,
) -> ASState:
    """The flowchart of T14.8.3 over the current inputs and latches.

    Args:
        ebs_activated: the EBS latch is set.
        finish_activation: the EBS was activated because the mission finished at standstill.
        mission_finished, standstill, res_estop: as in :class:`ASInputs`.
        mission: the selected mission, asms_on / ts_active / brakes_engaged: switches and signals.
        asb_ok: the ASB/EBS checks pass (initial check, EBS armed, shutdown circuit closed, no RES e-stop).
        r2d: the R2D latch.

    Returns:
        The AS state.
    """
    if ebs_activated:
        if finish_activation and mission_finished and standstill and not res_estop:
            return ASState.FINISHED
        return ASState.EMERGENCY
    if mission is Mission.MANUAL and not asms_on:
        return ASState.MANUAL
    if not (mission_selected(mission) and asms_on and asb_ok and ts_active):
        return ASState.OFF
    if r2d:
        return ASState.DRIVING
    if brakes_engaged:
        return ASState.READY
    return ASState.OFF


def assi_pattern(state: ASState) -> str:
    """ASSI pattern name of ``state``: "off", "yellow", "yellow_flashing", "blue_flashing" or "blue"."""
    return ASSI_PATTERN[state]


def assi_color(pattern: str) -> str | None:
    """Colour of an ASSI pattern ("yellow", "blue") or None when off."""
    if pattern == "off":
        return None
    return pattern.split("_", 1)[0]


def assi_lit(pattern: str, t: float, flash_hz: float, t0: float = 0.0) -> bool:
    """Whether the ASSI is lit at time ``t`` [s].

    Args:
        pattern: an ASSI pattern name; flashing patterns are lit for the first half of each period.
        t: time [s]; t0: start of the flashing [s] (lit from t0).
        flash_hz: flashing frequency [Hz] (2 to 5 Hz in T14.9).

    Returns:
        True when the light is on.
    """
    if pattern == "off":
        return False
    if not pattern.endswith("_flashing"):
        return True
    phase = ((t - t0) * flash_hz) % 1.0
    return phase < 0.5


def buzzer_active(t: float, since: float | None, duration_s: float) -> bool:
    """The buzzer period (``duration_s`` from entering AS Emergency at ``since``) is running at ``t``."""
    return since is not None and 0.0 <= t - since < duration_s


def buzzer_on(t: float, since: float | None, hz: float, duration_s: float) -> bool:
    """Whether the emergency buzzer sounds at ``t`` [s]: 50 % duty at ``hz`` for ``duration_s`` from ``since``.

    Args:
        t: time [s]. since: time AS Emergency was entered (None: not in AS Emergency).
        hz: on/off frequency [Hz] (1 to 5 Hz). duration_s: buzzer duration [s] (8 to 10 s).

    Returns:
        True while the buzzer sounds.
    """
    if not buzzer_active(t, since, duration_s):
        return False
    assert since is not None
    return ((t - since) * hz) % 1.0 < 0.5


class ASStateMachine:
    """The AS state machine with its EBS and R2D latches and the transition log.

    Args:
        params: safety parameters (ready-to-go time, buzzer, ASSI frequency).
        t0: start time [s]; the machine starts in AS Off.
    """

    def __init__(self, params: SafetyParams, t0: float = 0.0) -> None:
        self.params = params
        self._state = ASState.OFF
        self._since = float(t0)
        self._cause = "start"
        self._ebs = False
        self._ebs_cause = ""
        self.ebs_since: float | None = None
        self._finish_activation = False
        self._r2d = False
        self._prev_go = False
        self._mission: Mission | None = None
        self.ready_since: float | None = None
        self.driving_since: float | None = None
        self.emergency_since: float | None = None
        self.transitions: list[Transition] = []
        self.ignored_go: list[tuple[float, str]] = []

    # ------------------------------------------------------------------------------------- queries
    @property
    def state(self) -> ASState:
        return self._state

    @property
    def ebs_activated(self) -> bool:
        return self._ebs

    @property
    def ebs_cause(self) -> str:
        return self._ebs_cause

    @property
    def r2d(self) -> bool:
        return self._r2d

    def drive_hold_active(self, t: float) -> bool:
        """In AS Driving, still inside ``drive_hold_s`` after R2D (the car must not move yet)."""
        return (
            self._state is ASState.DRIVING
            and self.driving_since is not None
            and t - self.driving_since < self.params.drive_hold_s
        )

    # ---------------------------------------------------------------------------------------- step
    def step(self, inp: ASInputs) -> ASDecision:
        """Advance to ``inp.t`` and re-evaluate the state.

        Args:
            inp: the inputs at this cycle.

        Returns:
            The decision of this cycle (state, latches, ASSI and buzzer outputs, the transition if any).
        """
        t = float(inp.t)
        p = self.params
        prev = self._state
        go_edge = inp.go and not self._prev_go
        self._prev_go = inp.go
        if prev in (ASState.OFF, ASState.MANUAL):
            self._mission = inp.mission
        mission_ok = mission_selected(inp.mission) and inp.mission == self._mission
        release_cause = ""

        # 1. release the EBS (the manual deactivation, ASMS off at standstill)
        if self._ebs and not inp.asms_on and inp.standstill:
            emergency_done = prev is not ASState.EMERGENCY or (
                self.emergency_since is not None and t - self.emergency_since >= p.buzzer_s
            )
            if emergency_done:
                self._ebs = False
                self._finish_activation = False
                release_cause = "EBS released: ASMS off at standstill"
                log.info("t=%.3f EBS released (was: %s)", t, self._ebs_cause)
        # 2. activate the EBS
        if not self._ebs and not release_cause:
            trigger = self._trigger_cause(prev, inp, mission_ok)
            if trigger:
                self._ebs = True
                self._ebs_cause = trigger
                self.ebs_since = t
                self._finish_activation = trigger == CAUSE_MISSION_FINISHED
                log.warning("t=%.3f EBS activated in AS %s: %s", t, prev.value, trigger)
        # 3. R2D by the RES go
        go_cause = ""
        if self._ebs:
            self._r2d = False
        elif go_edge:
            go_cause = self._on_go(t, prev, inp)
        # 4. the flowchart
        asb_ok = inp.checks_ok and inp.ebs_armed and inp.sdc_closed and not inp.res_estop
        state = evaluate_state(
            ebs_activated=self._ebs,
            finish_activation=self._finish_activation,
            mission_finished=inp.mission_finished,
            standstill=inp.standstill,
            res_estop=inp.res_estop,
            mission=inp.mission if (mission_ok or not mission_selected(inp.mission)) else None,
            asms_on=inp.asms_on,
            asb_ok=asb_ok,
            ts_active=inp.ts_active,
            r2d=self._r2d,
            brakes_engaged=inp.brakes_engaged,
        )
        if state is ASState.EMERGENCY:
            self._finish_activation = False  # AS Emergency is absorbing: no way back to AS Finished
        if state is not ASState.DRIVING:
            self._r2d = False
        # 5. transition log
        transition = None
        if state is not prev:
            cause = self._transition_cause(prev, state, inp, asb_ok, go_cause, release_cause)
            transition = Transition(t, prev, state, cause)
            self.transitions.append(transition)
            log.info("t=%.3f AS %s -> %s (%s)", t, prev.value, state.value, cause)
            self._state = state
            self._since = t
            self._cause = cause
            if state is ASState.READY:
                self.ready_since = t
            if state is ASState.DRIVING:
                self.driving_since = t
            if state is ASState.EMERGENCY:
                self.emergency_since = t
            if state in (ASState.OFF, ASState.MANUAL):
                self._mission = inp.mission
        pattern = assi_pattern(state)
        since_em = self.emergency_since if state is ASState.EMERGENCY else None
        return ASDecision(
            t=t,
            state=state,
            ebs_activated=self._ebs,
            ebs_cause=self._ebs_cause if self._ebs else "",
            r2d=self._r2d,
            cause=self._cause,
            assi=pattern,
            assi_on=assi_lit(pattern, t, p.assi_flash_hz, self._since),
            buzzer=buzzer_active(t, since_em, p.buzzer_s),
            buzzer_on=buzzer_on(t, since_em, p.buzzer_hz, p.buzzer_s),
            transition=transition,
            since=self._since,
        )

    def _trigger_cause(self, prev: ASState, inp: ASInputs, mission_ok: bool) -> str:
        if prev not in (ASState.READY, ASState.DRIVING):
            return ""
        if inp.res_estop:
            return CAUSE_RES
        if not inp.sdc_closed:
            return "shutdown circuit opened"
        if inp.faults:
            return "fault: " + ", ".join(inp.faults)
        if prev is not ASState.DRIVING:
            return ""
        if not inp.asms_on:
            return "ASMS switched off while driving"
        if not inp.ts_active:
            return "TS deactivated while driving"
        if not mission_ok:
            return "mission deselected or changed while driving"
        if not inp.ebs_armed:
            return "EBS unavailable while driving"
        if not inp.checks_ok:
            return "EBS/ASB checks lost while driving"
        if inp.mission_finished and inp.standstill:
            return CAUSE_MISSION_FINISHED
        return ""

    def _on_go(self, t: float, prev: ASState, inp: ASInputs) -> str:
        p = self.params
        if prev is ASState.DRIVING:
            return ""
        if prev is not ASState.READY:
            reason = f"go ignored: AS {prev.value}, not ready"
        elif self.ready_since is None or t - self.ready_since + 1e-9 < p.ready_to_go_s:
            waited = 0.0 if self.ready_since is None else t - self.ready_since
            reason = f"go ignored: {waited:.2f} s in AS Ready (< {p.ready_to_go_s:.1f} s)"
        elif inp.go_blockers:
            reason = "go ignored: faults " + ", ".join(inp.go_blockers)
        else:
            self._r2d = True
            return f"RES go after {t - self.ready_since:.2f} s in AS Ready"
        self.ignored_go.append((t, reason))
        log.warning("t=%.3f %s", t, reason)
        return ""

    def _transition_cause(
        self, prev: ASState, state: ASState, inp: ASInputs, asb_ok: bool, go_cause: str, release_cause: str
    ) -> str:
        if state in (ASState.EMERGENCY, ASState.FINISHED):
            if prev is ASState.FINISHED and state is ASState.EMERGENCY:
                return CAUSE_RES if inp.res_estop else "left AS Finished conditions (moved or mission reset)"
            return self._ebs_cause
        if release_cause:
            return release_cause
        if state is ASState.DRIVING:
            return go_cause or "R2D"
        if state is ASState.READY:
            return "mission selected, ASMS on, checks passed, TS active, brakes engaged"
        if state is ASState.MANUAL:
            return "manual mission, ASMS off"
        missing = []
        if not mission_selected(inp.mission):
            missing.append("no mission")
        elif prev in (ASState.READY, ASState.DRIVING) and inp.mission != self._mission:
            missing.append("mission changed")
        if not inp.asms_on:
            missing.append("ASMS off")
        if not asb_ok:
            missing.append("EBS/ASB checks not passed")
        if not inp.ts_active:
            missing.append("TS off")
        if not inp.brakes_engaged:
            missing.append("brakes not engaged")
        return "; ".join(missing) or "conditions for AS Ready lost"


def _finite(x: float) -> bool:
    return isinstance(x, int | float) and math.isfinite(x)


def command_valid(cmd: ControlCommand | None) -> bool:
    """A command exists and its numbers are finite."""
    return cmd is not None and _finite(cmd.steer_rad) and _finite(cmd.torque_nm) and _finite(cmd.brake)


def _share(x: float | None) -> float | None:
    """An axle share that may pass the gate: a number in [0, 1], else None (the car's own split)."""
    return x if x is not None and math.isfinite(x) and 0.0 <= x <= 1.0 else None


def gate_command(
    state: ASState,
    cmd: ControlCommand | None,
    t: float,
    *,
    hold: bool = False,
    steer_in_emergency: bool = True,
    last_steer_rad: float = 0.0,
) -> ControlCommand:
    """The actuation gate: what may reach the actuators in ``state``.

    Args:
        state: the AS state.
        cmd: the latest fresh control command (None when stale or missing).
        t: stamp of the gated command [s].
        hold: AS Driving but still in the drive hold after R2D: steering passes, the brake holds the car.
        steer_in_emergency: in AS Emergency the steering follows ``cmd`` (T14.6.2), else it holds.
        last_steer_rad: steering to hold when the command cannot be used [rad].

    Returns:
        The command for the actuators: in AS Driving ``cmd`` with torque >= 0 and brake in [0, 1] (its axle
        shares pass when they are in [0, 1]); in every other state zero torque and full brake at the car's
        own brake balance (steering 0 outside AS Driving and AS Emergency).
    """
    valid = command_valid(cmd)
    if state is ASState.DRIVING and valid:
        assert cmd is not None
        if hold:
            return ControlCommand(t, cmd.steer_rad, 0.0, 1.0, 0.0)
        return ControlCommand(
            t,
            cmd.steer_rad,
            max(0.0, cmd.torque_nm),
            min(1.0, max(0.0, cmd.brake)),
            cmd.target_speed_mps,
            _share(cmd.rear_torque_share),
            _share(cmd.brake_front_share),
        )
    if state is ASState.DRIVING:
        return ControlCommand(t, last_steer_rad, 0.0, 1.0, 0.0)
    if state is ASState.EMERGENCY:
        steer = cmd.steer_rad if (steer_in_emergency and valid and cmd is not None) else last_steer_rad
        return ControlCommand(t, steer, 0.0, 1.0, 0.0)
    return ControlCommand(t, 0.0, 0.0, 1.0, 0.0)
