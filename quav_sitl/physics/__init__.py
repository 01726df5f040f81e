"""The plant: rigid-body dynamics, actuation, disturbances, ground contact, sensors (see README.md).

Pure numerical core (`dynamics.step`, `sensors.SensorModel`) and thin stateful shells (`Plant`,
`BatchedPlant`). World ENU, body FLU; MAVLink frames only at the boundary (`quav_sitl.contracts.frames`).
"""

from quav_sitl.physics.batched import BatchedPlant
from quav_sitl.physics.dynamics import acceleration, step
from quav_sitl.physics.model import (
    Command,
    PlantModel,
    PlantState,
    RotorCommand,
    WrenchCommand,
    build_model,
    hover_speed,
    initial_state,
    rotor_command_for_wrench,
    rotor_command_from_controls,
    rotor_thrusts_for_wrench,
    steady_voltage,
)
from quav_sitl.physics.plant import Plant, Truth
from quav_sitl.physics.sensors import GpsSample, ImuSample, SensorModel

__all__ = [
    "BatchedPlant",
    "Command",
    "GpsSample",
    "ImuSample",
    "Plant",
    "PlantModel",
    "PlantState",
    "RotorCommand",
    "SensorModel",
    "Truth",
    "WrenchCommand",
    "acceleration",
    "build_model",
    "hover_speed",
    "initial_state",
    "rotor_command_for_wrench",
    "rotor_command_from_controls",
    "rotor_thrusts_for_wrench",
    "steady_voltage",
    "step",
]
