"""Vehicle links: one interface, with simulated, MAVLink and Tello backends."""

from links.open import open_vehicle
from links.options import VehicleOptions
from links.vehicle import (
    BadVehicleUrl,
    CommandDenied,
    LandedState,
    LinkError,
    LinkLost,
    LinkTimeout,
    Origin,
    PadSpec,
    Telemetry,
    Vehicle,
)

__all__ = [
    "BadVehicleUrl",
    "CommandDenied",
    "LandedState",
    "LinkError",
    "LinkLost",
    "LinkTimeout",
    "Origin",
    "PadSpec",
    "Telemetry",
    "Vehicle",
    "VehicleOptions",
    "open_vehicle",
]
