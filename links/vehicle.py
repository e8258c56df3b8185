"""The one vehicle interface every backend implements, its telemetry, and typed link errors.

``links`` knows nothing of maps, planners or the ground station: positions are local
east-north-up metres around an ``Origin`` (lat, lon, alt) that the caller gives. What only some
vehicles can do (a geofence, a stored mission, a simulator's knobs, mission-pad navigation) is
an optional member of ``Vehicle``, typed by ``links.capabilities``, None where it is missing.
"""

from __future__ import annotations

import abc
import asyncio
import enum
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass

from links.capabilities import Geofence, MissionPads, Missions, SimControls


class LinkError(Exception):
    """A vehicle link failed; says which vehicle and which command."""

    def __init__(self, vehicle: str, command: str, detail: str) -> None:
        self.vehicle = vehicle
        self.command = command
        self.detail = detail
        super().__init__(f"{vehicle}: {command}: {detail}")


class LinkTimeout(LinkError):
    """No answer (ack, reply or arrival) within the command's timeout."""


class CommandDenied(LinkError):
    """The vehicle refused a command; ``result`` is the MAV_RESULT (or the SDK's reply)."""

    def __init__(self, vehicle: str, command: str, detail: str, result: int | str) -> None:
        self.result = result
        super().__init__(vehicle, command, f"{detail} (result {result})")


class LinkLost(LinkError):
    """The link went silent (no heartbeat or state for the loss timeout)."""


class BadVehicleUrl(ValueError):
    """A vehicle URL that no backend takes."""


@dataclass(frozen=True, slots=True)
class Origin:
    """The local frame's origin: WGS84 latitude, longitude (degrees), altitude (m AMSL)."""

    lat: float
    lon: float
    alt: float = 0.0


@dataclass(frozen=True, slots=True)
class PadSpec:
    """A landing pad the simulators know: local position (roof height ``z``) and charge rate.

    ``charge_per_s`` None is the profile's rate; ``charger`` False lands but does not charge.
    """

    x: float
    y: float
    z: float
    radius_m: float = 2.0
    charge_per_s: float | None = None
    charger: bool = True
    name: str = ""


class LandedState(enum.StrEnum):
    """MAV_LANDED_STATE, by name."""

    UNDEFINED = "undefined"
    ON_GROUND = "on_ground"
    IN_AIR = "in_air"
    TAKEOFF = "takeoff"
    LANDING = "landing"


@dataclass(frozen=True, slots=True)
class StatusText:
    """A message the autopilot sent for its operator (MAVLink STATUSTEXT: "PreArm: ...")."""

    time_s: float  # vehicle clock when it came
    severity: int  # MAV_SEVERITY: 0 emergency .. 7 debug
    text: str


@dataclass(frozen=True, slots=True)
class Telemetry:
    """One snapshot of a vehicle's state, in the local frame and in WGS84."""

    time_s: float  # vehicle clock (simulated seconds for simulators)
    x: float
    y: float
    z: float  # metres up from the ground under the map (MAVLink: the vehicle's home, by default)
    lat: float
    lon: float
    alt: float  # metres AMSL
    heading_deg: float
    speed_mps: float
    soc: float
    voltage: float
    armed: bool
    mode: str
    landed: LandedState
    gps_ok: bool
    ekf_ok: bool
    heartbeat_age_s: float
    link_ok: bool = True
    # Vehicle seconds the vehicle has flown on since the state in this snapshot (its age on
    # the link times the vehicle's clock rate): 0 in process, > 0 over sockets.
    lag_s: float = 0.0


class Vehicle(abc.ABC):
    """A connection to one vehicle. Every command is a coroutine; errors are ``LinkError``s.

    The optional capabilities (docs/links.md) are None unless the backend sets them: ``fence``
    (an autopilot geofence), ``missions`` (a stored mission), ``sim`` (a simulator's run-time
    knobs and, in process, its clock) and ``mission_pads`` (navigation by mission pads).
    """

    url: str
    fence: Geofence | None = None
    missions: Missions | None = None
    sim: SimControls | None = None
    mission_pads: MissionPads | None = None

    @abc.abstractmethod
    async def connect(self, timeout_s: float = 10.0) -> None:
        """Open the link and wait until the vehicle is ready to arm (GPS, EKF, battery)."""

    @abc.abstractmethod
    async def close(self) -> None:
        """Close the link and stop background tasks."""

    @abc.abstractmethod
    async def arm(self) -> None:
        """Arm the motors."""

    @abc.abstractmethod
    async def disarm(self) -> None:
        """Disarm the motors (on the ground)."""

    @abc.abstractmethod
    async def takeoff(self, height_m: float) -> None:
        """Take off and climb ``height_m`` above where the vehicle stands; returns at height."""

    @abc.abstractmethod
    async def goto(
        self, x: float, y: float, z: float, *, speed_mps: float | None = None,
        tolerance_m: float = 1.0,
    ) -> None:
        """Fly straight to local (x, y, z); returns once within ``tolerance_m``."""

    @abc.abstractmethod
    async def land(self) -> None:
        """Land where the vehicle is; returns once landed (and disarmed where it auto-disarms)."""

    @abc.abstractmethod
    async def return_home(self) -> None:
        """Return to launch and land (RTL); returns once the command is accepted."""

    @abc.abstractmethod
    async def hold(self) -> None:
        """Stop and hover in place (LOITER / brake)."""

    @property
    @abc.abstractmethod
    def telemetry(self) -> Telemetry | None:
        """The latest telemetry snapshot, or None before the first one."""

    @property
    def can_charge(self) -> bool:
        """Whether landing on a pad recharges the battery (simulators: yes; SITL, Tello: no)."""
        return False

    def subscribe_status(self, callback: Callable[[StatusText], None]) -> None:
        """Call ``callback`` on the caller's event loop with every STATUSTEXT the vehicle
        sends from now on (backends without operator messages never call it)."""
        return

    async def set_battery(self, soc: float) -> bool:
        """Set the battery estimate (after a swap or an uncharged stop); False if unsupported."""
        return False

    async def stream(self, *, rate_hz: float = 10.0) -> AsyncIterator[Telemetry]:
        """Telemetry snapshots at up to ``rate_hz``, until the vehicle is closed."""
        period = 1.0 / rate_hz
        last: Telemetry | None = None
        while True:
            t = self.telemetry
            if t is not None and t is not last:
                last = t
                yield t
            await asyncio.sleep(period)
