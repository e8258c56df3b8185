"""Open a vehicle from its URL: ``sim[:BATTERY]``, ``mavlink:<connection string>`` or
``tello:<ip>``.

``sim:resets`` and ``sim:drains`` are the in-process simulator with the battery of ArduPilot
SITL (it only drains, but its estimate can be reset) and of a real Tello (it only drains and
refuses resets); plain ``sim`` charges on charger pads."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from links.vehicle import BadVehicleUrl, Origin, PadSpec, Vehicle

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


def open_vehicle(url: str, options: VehicleOptions | None = None) -> Vehicle:
    """A not-yet-connected vehicle for ``url``; call ``await vehicle.connect()`` next."""
    opts = options or VehicleOptions()
    scheme, _, rest = url.partition(":")
    if scheme == "sim" and (not rest or rest in BATTERY_MODES):
        from dataclasses import replace

        from links.sim import SimVehicle

        return SimVehicle(replace(opts, battery=rest) if rest else opts)
    if scheme == "mavlink" and rest:
        from links.mavlink import MavlinkVehicle

        return MavlinkVehicle(rest, opts)
    if scheme == "tello":
        from links.tello import TelloVehicle

        return TelloVehicle(rest or "192.168.10.1", opts)
    msg = (
        f"vehicle URL {url!r} is not one of 'sim', 'sim:{'|'.join(BATTERY_MODES)}', "
        "'mavlink:<connection string>' or 'tello:<ip>'"
    )
    raise BadVehicleUrl(msg)
