"""What a backend may need besides its URL (``VehicleOptions``); below every backend, so that
the factory in ``links.open`` and the backends import it without a circle."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from links.vehicle import BadVehicleUrl, Origin, PadSpec

if TYPE_CHECKING:  # only the simulators use the energy model, and they import it themselves
    from planners.energy import DroneProfile


BATTERY_MODES = ("charges", "resets", "drains")


@dataclass(frozen=True, slots=True)
class VehicleOptions:
    """What a backend may need besides its URL; each backend uses the fields that apply."""

    origin: Origin = field(default_factory=lambda: Origin(-33.8688, 151.2093, 0.0))
    profile: DroneProfile | None = None  # simulators: kinematics and energy
    pads: tuple[PadSpec, ...] = ()  # simulators: where landing recharges
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)  # simulators: local start position
    soc: float = 1.0  # simulators: starting SoC
    speedup: float = 1.0  # simulators: faster than real time
    tlog: Path | None = None  # MAVLink: write a telemetry log of every message
    signing_key: Path | None = None  # MAVLink: sign with this key file
    require_signing: bool = False  # MAVLink: refuse unsigned traffic
    # MAVLink: the ground under the map, metres AMSL (None: the vehicle's home altitude)
    ground_amsl: float | None = None
    heartbeat_timeout_s: float = 3.0  # link loss after this long without a heartbeat
    tello_cm_per_m: float = 100.0  # Tello: map metres to test-bed centimetres
    tello_mode: str = "rotate"  # Tello: "rotate" (the paper's) or "go"
    # simulators: "charges" (a charger pad recharges), "resets" (the battery only drains but
    # accepts a reset of its estimate, as ArduPilot SITL) or "drains" (drains, refuses resets,
    # as a real Tello, whose battery needs a swap)
    battery: str = "charges"

    def __post_init__(self) -> None:
        if self.battery not in BATTERY_MODES:
            msg = (f"vehicle option 'battery' must be one of {', '.join(BATTERY_MODES)}, "
                   f"got {self.battery!r}")
            raise BadVehicleUrl(msg)
