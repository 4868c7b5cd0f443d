"""Identify a vehicle's steering actuator and speed loop from one recorded drive (pure).

- Steering: command front wheel angle -> measured angle, the first-order lag plus dead time
  of vmpc_ros.identification.actuator with the vehicle's rate limit (max_steer_rate) and angle
  limit (max_steer_angle); a drive that does not move the steering enough is refused
  (ExcitationError), and so is one the model does not fit (IdentificationError).
- Speed loop: command speed -> measured speed, the same model without a rate limit. For the
  simulator's proportional loop a = k (v_ref - v) (vmpc_ros/sim/actuators.py) the time
  constant is 1 / k. A drive whose speed command hardly moves, or whose speed no such model
  fits, leaves it unidentified (the reason is returned); the steering still is.
"""

from __future__ import annotations

from dataclasses import dataclass

from vmpc_ros.core.params import VehicleParams
from vmpc_ros.identification.actuator import (
    ExcitationLimits,
    FirstOrderFit,
    FitOptions,
    IdentificationError,
    fit_first_order,
)
from vmpc_ros.identification.recording import ActuatorRecording

STEER_LIMITS = ExcitationLimits(min_move=0.02, min_moves=4, min_samples=50)   # rad
SPEED_LIMITS = ExcitationLimits(min_move=0.1, min_moves=4, min_samples=50)    # m/s


@dataclass(frozen=True)
class DriveIdentification:
    steer: FirstOrderFit
    speed: FirstOrderFit | None
    speed_reason: str           # why the speed loop is not identified ("" when it is)


def identify_drive(recording: ActuatorRecording, vehicle: VehicleParams,
                   max_dead_time: float = 0.5, speed: bool = True) -> DriveIdentification:
    steer = fit_first_order(
        recording.steer_command, recording.steer_measured,
        FitOptions(rate_limit=vehicle.max_steer_rate, output_limit=vehicle.max_steer_angle,
                   max_dead_time=max_dead_time), STEER_LIMITS, "steering")
    if not speed:
        return DriveIdentification(steer, None, "not asked for")
    try:
        fit = fit_first_order(recording.speed_command, recording.speed_measured,
                              FitOptions(max_dead_time=max_dead_time), SPEED_LIMITS,
                              "speed loop")
    except IdentificationError as exc:
        return DriveIdentification(steer, None, str(exc))
    return DriveIdentification(steer, fit, "")
