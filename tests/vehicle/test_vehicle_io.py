"""DirectVehicleIO: the in-process VCU used by simulation runs without CAN."""

from __future__ import annotations

from autonomy import topics
from autonomy.msgs import (
    ASState,
    ASStatus,
    ControlCommand,
    EBSState,
    Mission,
    SteeringAngle,
    VehicleInputs,
    WheelSpeeds,
)
from autonomy.topics import Bus
from autonomy.vehicle.io import ActuatorRequest, DirectVehicleIO, VehicleIO
from autonomy.vehicle.params import CanParams
from autonomy.vehicle.vcu_emulator import CanVehicleIO


def test_both_ios_satisfy_the_protocol():
    def takes(io: VehicleIO) -> None:
        assert callable(io.publish_vehicle) and callable(io.actuators) and callable(io.close)

    takes(DirectVehicleIO(Bus()))
    io = CanVehicleIO(CanParams(channel="io-protocol"))
    takes(io)
    io.close()


def test_publish_and_actuators_through_the_bus():
    bus = Bus()
    io = DirectVehicleIO(bus)
    inputs = VehicleInputs(1.0, True, True, False, False, True, True, Mission.SKIDPAD, True)
    io.publish_vehicle(1.0, inputs, WheelSpeeds(1.0, 10, 11, 12, 13), SteeringAngle(1.0, 0.05))
    assert bus.latest(topics.VEHICLE_INPUTS) is inputs
    assert bus.latest(topics.WHEELS).rpm_rr == 13 and bus.latest(topics.STEERING).steer_rad == 0.05
    assert io.actuators(1.0) is None
    bus.publish(topics.CMD_SAFE, ControlCommand(1.0, 0.1, 250.0, 0.0))
    bus.publish(topics.AS_STATUS, ASStatus(1.0, ASState.DRIVING, Mission.SKIDPAD, EBSState.ARMED))
    assert io.actuators(1.005) == ActuatorRequest(1.0, 0.1, 250.0, 0.0, False, ASState.DRIVING)
    bus.publish(topics.AS_STATUS, ASStatus(1.01, ASState.EMERGENCY, Mission.SKIDPAD, EBSState.TRIGGERED))
    req = io.actuators(1.01)
    assert req.ebs_trigger and req.torque_nm == 0.0 and req.brake == 1.0 and req.steer_rad == 0.1


def test_vcu_watchdog_on_a_silent_ai_and_reset_with_asms_off():
    bus = Bus()
    io = DirectVehicleIO(bus, CanParams(heartbeat_timeout_s=0.1))
    bus.publish(topics.CMD_SAFE, ControlCommand(2.0, 0.0, 300.0, 0.0))
    bus.publish(topics.AS_STATUS, ASStatus(2.0, ASState.DRIVING, Mission.SKIDPAD, EBSState.ARMED))
    assert not io.actuators(2.1).ebs_trigger
    req = io.actuators(2.1001)
    assert req.ebs_trigger and req.torque_nm == 0.0
    off = VehicleInputs(3.0, False, False, False, False, True, True, Mission.SKIDPAD, True)
    io.publish_vehicle(3.0, off, WheelSpeeds(3.0, 0, 0, 0, 0), SteeringAngle(3.0, 0.0))
    bus.publish(topics.CMD_SAFE, ControlCommand(3.0, 0.0, 0.0, 1.0))
    bus.publish(topics.AS_STATUS, ASStatus(3.0, ASState.OFF, Mission.SKIDPAD, EBSState.ARMED))
    assert not io.actuators(3.01).ebs_trigger
    # in AS Off a silent AI is no emergency
    assert not io.actuators(10.0).ebs_trigger
    io.close()
    io.publish_vehicle(11.0, off, WheelSpeeds(11.0, 0, 0, 0, 0), SteeringAngle(11.0, 0.0))
    assert bus.latest(topics.VEHICLE_INPUTS).stamp == 3.0


def test_direct_io_carries_the_axle_shares_and_drops_bad_ones():
    import math

    bus = Bus()
    io = DirectVehicleIO(bus)
    bus.publish(topics.AS_STATUS, ASStatus(1.0, ASState.DRIVING, Mission.TRACKDRIVE, EBSState.ARMED))
    bus.publish(topics.CMD_SAFE, ControlCommand(1.0, 0.0, 300.0, 0.0, 5.0, 0.72, 0.7))
    req = io.actuators(1.0)
    assert req is not None and req.rear_torque_share == 0.72 and req.brake_front_share == 0.7
    bus.publish(topics.CMD_SAFE, ControlCommand(1.0, 0.0, 300.0, 0.0, 5.0, math.nan, 4.0))
    req = io.actuators(1.0)
    assert req is not None and req.rear_torque_share is None and req.brake_front_share == 1.0
    # the watchdog fires: full brake at the car's own balance
    req = io.actuators(2.0)
    assert req is not None and req.ebs_trigger and req.brake_front_share is None and req.rear_torque_share is None


def test_can_emulator_applies_the_axle_shares_from_the_frames():
    import can as pycan

    from autonomy.vehicle.can import AdsDvCodec
    from autonomy.vehicle.params import VehicleParams

    p = CanParams(channel="io-axle-split")
    io = CanVehicleIO(p, vehicle=VehicleParams())
    ai = pycan.Bus(interface="virtual", channel=p.channel, receive_own_messages=False)
    codec = AdsDvCodec()
    try:
        ai.send(codec.encode("AI2VCU_Status", {"MISSION_STATUS": 2, "DIRECTION_REQUEST": 1, "HANDSHAKE": 1}))
        ai.send(codec.encode("AI2VCU_Brake", {}))
        ai.send(codec.encode("AI2VCU_Drive_F", {"FRONT_AXLE_TRQ_REQUEST": 40.0}))
        ai.send(codec.encode("AI2VCU_Drive_R", {"REAR_AXLE_TRQ_REQUEST": 160.0}))
        req = io.actuators(0.0)
        assert req is not None and abs(req.torque_nm - 700.0) < 1e-6 and abs(req.rear_torque_share - 0.8) < 1e-9
        ai.send(codec.encode("AI2VCU_Brake", {"HYD_PRESS_F_REQ_pct": 50.0, "HYD_PRESS_R_REQ_pct": 20.0}))
        req = io.actuators(0.01)
        # 0.5 * 0.65 front + 0.2 * 0.35 rear of the full force
        assert req.torque_nm == 0.0 and abs(req.brake - 0.395) < 1e-9
        assert abs(req.brake_front_share - 0.325 / 0.395) < 1e-9
    finally:
        ai.shutdown()
        io.close()
