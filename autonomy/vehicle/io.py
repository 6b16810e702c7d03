"""The simulator's side of the vehicle interface: what the VCU reports and what the AI asks of the actuators.

:class:`VehicleIO` is the protocol the simulated world talks to. Two implementations:

* :class:`DirectVehicleIO`: through the in-process bus (publishes VEHICLE_INPUTS, WHEELS, STEERING; reads
  CMD_SAFE and AS_STATUS), for runs without CAN;
* :class:`autonomy.vehicle.vcu_emulator.CanVehicleIO`: the VCU and RES on a CAN bus, speaking config/fsd.dbc
  to the AI's :class:`autonomy.vehicle.node.CanNode`.

Both also play the VCU's own watchdog: once the AI has sent a request, a silence of more than
``CanParams.heartbeat_timeout_s`` while the AS is ready or driving sets ``ebs_trigger``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Protocol

from autonomy import topics
from autonomy.msgs import ASState, SteeringAngle, VehicleInputs, WheelSpeeds
from autonomy.topics import Bus
from autonomy.vehicle.params import CanParams

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class ActuatorRequest:
    """What reaches the actuators.

    Attributes:
        stamp: when the AI sent the request [s] (the VCU's watchdog compares it with now).
        steer_rad: road-wheel angle request [rad], + left. torque_nm: total wheel torque, both axles [N m].
        brake: service brake request 0..1. ebs_trigger: fire the emergency brake (AI e-stop request, AS
        Emergency, or the VCU's watchdog). as_state: the AS state the AI reports (None before it does).
        rear_torque_share: share of the torque on the rear axle 0..1; brake_front_share: share of the brake
        force on the front axle 0..1; None (each): the car's own split (also whenever the EBS fires).
    """

    stamp: float
    steer_rad: float
    torque_nm: float
    brake: float
    ebs_trigger: bool
    as_state: ASState | None
    rear_torque_share: float | None = None
    brake_front_share: float | None = None


def _share(share: float | None) -> float | None:
    """An axle share clamped to 0..1; None (the car's own split) for None or a non-finite value."""
    if share is None or not isinstance(share, int | float) or not math.isfinite(share):
        return None
    return 0.0 if share < 0.0 else 1.0 if share > 1.0 else float(share)


class VehicleIO(Protocol):
    """The simulated car's VCU towards the AI."""

    def publish_vehicle(
        self, now: float, inputs: VehicleInputs, wheels: WheelSpeeds, steering: SteeringAngle
    ) -> None:
        """Report the switches, RES, wheel speeds and steering angle at ``now`` [s]."""
        ...

    def actuators(self, now: float) -> ActuatorRequest | None:
        """The latest actuator request at ``now`` [s] (None until the AI sent one)."""
        ...

    def close(self) -> None:
        """Release the I/O."""
        ...


class DirectVehicleIO:
    """VehicleIO over the in-process bus.

    Args:
        bus: the runtime's bus.
        params: the heartbeat timeout of the VCU's watchdog (default CanParams()).
    """

    def __init__(self, bus: Bus, params: CanParams | None = None) -> None:
        self.bus = bus
        self.params = params or CanParams()
        self._comms_lost = False
        self._closed = False
        self._steer_stamp = -math.inf
        self._inputs: VehicleInputs | None = None
        self._silent = False

    def silence(self, on: bool = True) -> None:
        """Stop (or resume) reporting the vehicle: what a dead CAN link looks like to the AI."""
        if on != self._silent:
            log.warning("vehicle I/O: %s", "silenced" if on else "reporting again")
        self._silent = on

    def publish_vehicle(
        self, now: float, inputs: VehicleInputs, wheels: WheelSpeeds, steering: SteeringAngle
    ) -> None:
        if self._closed or self._silent:
            return
        if inputs is not self._inputs:  # the VCU status comes every 10 ms, the wheel speeds faster
            self._inputs = inputs
            self.bus.publish(topics.VEHICLE_INPUTS, inputs)
        self.bus.publish(topics.WHEELS, wheels)
        if steering.stamp != self._steer_stamp:  # the steering sensor runs slower than the wheel speeds
            self._steer_stamp = steering.stamp
            self.bus.publish(topics.STEERING, steering)
        if not inputs.asms_on:
            self._comms_lost = False

    def actuators(self, now: float) -> ActuatorRequest | None:
        cmd = self.bus.latest(topics.CMD_SAFE)
        if cmd is None:
            return None
        st = self.bus.latest(topics.AS_STATUS)
        state = st.state if st is not None else None
        silent = now - cmd.stamp > self.params.heartbeat_timeout_s + 1e-9
        if silent and state in (ASState.READY, ASState.DRIVING) and not self._comms_lost:
            self._comms_lost = True
            log.warning("t=%.3f VCU watchdog: no AI request for %.3f s", now, now - cmd.stamp)
        emergency = state is ASState.EMERGENCY or self._comms_lost
        return ActuatorRequest(
            stamp=cmd.stamp,
            steer_rad=cmd.steer_rad,
            torque_nm=0.0 if emergency else cmd.torque_nm,
            brake=1.0 if emergency else cmd.brake,
            ebs_trigger=emergency,
            as_state=state,
            rear_torque_share=None if emergency else _share(cmd.rear_torque_share),
            brake_front_share=None if emergency else _share(cmd.brake_front_share),
        )

    def close(self) -> None:
        self._closed = True
