"""Safety layer parameters (config/autonomy.yaml, section ``safety``)."""

from __future__ import annotations

from autonomy.config import Params, param


class WatchdogParams(Params):
    """Age limits of the inputs that control needs; past its limit an input is a fault (EBS in AS Driving)."""

    pose_s: float = param(0.1, 0.01, 2.0, "s", "POSE (SLAM pose, 50 Hz)")
    path_s: float = param(0.5, 0.05, 5.0, "s", "PATH (planner, 10 Hz)")
    cones_s: float = param(0.5, 0.05, 5.0, "s", "CONES (perception, 10 Hz)")
    cmd_s: float = param(0.1, 0.01, 2.0, "s", "CMD (control, 50 Hz), watched in AS Driving only")
    vehicle_inputs_s: float = param(
        0.1, 0.01, 2.0, "s", "VEHICLE_INPUTS: the CAN heartbeat (set equal to can.heartbeat_timeout_s)"
    )
    max_reaction_s: float = param(0.05, 0.005, 0.2, "s", "required fault deadline to EBS request time")


class EbsCheckParams(Params):
    """The initial EBS check before AS Ready (T15.3.1), over simulated or measured pressures."""

    tank_min_bar: float = param(6.0, 1.0, 20.0, "bar", "minimum EBS accumulator pressure")
    tank_nominal_bar: float = param(
        8.0, 1.0, 20.0, "bar", "accumulator pressure of an armed EBS (simulation)"
    )
    buildup_min_bar: float = param(4.0, 0.5, 20.0, "bar", "caliper pressure the open-SDC test must reach")
    buildup_timeout_s: float = param(0.5, 0.05, 5.0, "s", "time allowed for the pressure build-up")
    release_max_bar: float = param(1.0, 0.0, 10.0, "bar", "caliper pressure under which the EBS released")
    release_timeout_s: float = param(0.5, 0.05, 5.0, "s", "time allowed for the release after closing")
    hydraulic_tau_s: float = param(0.03, 0.001, 1.0, "s", "simulated caliper pressure time constant")


class PlausibilityParams(Params):
    """Steering actuator plausibility (measured angle against a model of the healthy rack), frozen sensors."""

    enabled: bool = True
    frozen_s: float = param(0.1, 0.02, 2.0, "s", "identical IMU / wheel-speed samples this long: frozen")
    dead_time_s: float = param(0.03, 0.0, 0.5, "s", "command to rack dead time of the healthy actuator")
    rate_radps: float = param(1.5, 0.1, 10.0, "rad/s", "road-wheel angle rate of the healthy actuator")
    tolerance_rad: float = param(0.06, 0.005, 0.5, "rad", "allowed |measured - expected| angle")
    fault_s: float = param(0.3, 0.02, 5.0, "s", "how long the error must last to be a fault")


class SafetyParams(Params):
    period_s: float = param(0.01, 0.005, 0.01, "s", "safety node period (100 to 200 Hz)")
    standstill_mps: float = param(0.1, 0.0, 1.0, "m/s", "speed under which the car is at standstill")
    standstill_wheel_rpm: float = param(5.0, 0.0, 50.0, "rpm", "wheel speed under which a wheel stands")
    ready_to_go_s: float = param(5.0, 5.0, 60.0, "s", "minimum time in AS Ready before go is accepted")
    drive_hold_s: float = param(3.0, 0.0, 10.0, "s", "time in AS Driving before torque is passed")
    steer_in_emergency: bool = True
    assi_flash_hz: float = param(3.0, 2.0, 5.0, "Hz", "ASSI flashing frequency")
    buzzer_hz: float = param(2.0, 1.0, 5.0, "Hz", "emergency buzzer on/off frequency (50 % duty)")
    buzzer_s: float = param(9.0, 8.0, 10.0, "s", "emergency buzzer duration")
    watchdog: WatchdogParams = WatchdogParams()
    ebs_check: EbsCheckParams = EbsCheckParams()
    plausibility: PlausibilityParams = PlausibilityParams()
