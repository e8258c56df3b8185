"""Decisions about a connected vehicle that ``skyway fly`` and the ground station share.

The roof policy comes from what the vehicle reports, not only from a flag: a vehicle standing on
the ground at its home (z about 0 above home) while the source roof stands higher is in a world
without buildings (ArduPilot SITL), so stops hover at roof height (``roof_landing="hover"``); a
vehicle standing on the source roof (our simulators, a real drone on a real roof) lands. Such a
vehicle first climbs from the ground to the source roof's fly height, which the energy model
(a drone that starts on its roof) does not price: ``ground_start_request`` plans with what the
climb leaves.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from links.vehicle import LandedState, Telemetry

if TYPE_CHECKING:
    from planners.energy import DroneProfile
    from planners.plan import Request

GROUND_TOLERANCE_M = 1.0  # |z| within this of the ground counts as standing on it
AT_SOURCE_M = 15.0  # a vehicle farther than this from the source roof cannot start there


@dataclass(frozen=True, slots=True)
class RoofChoice:
    """The roof policy to fly with, and why (``reason`` None: the default, nothing to say)."""

    policy: str  # "land" or "hover"
    reason: str | None = None


def choose_roof_landing(
    requested: str | None, tel: Telemetry | None, source_z: float,
) -> RoofChoice:
    """``requested`` when given; else "hover" for a vehicle on the ground below the source
    roof (SITL), else "land"."""
    if requested is not None:
        return RoofChoice(requested)
    if tel is None:
        return RoofChoice("land")
    standing = not tel.armed or tel.landed == LandedState.ON_GROUND
    below = abs(tel.z) <= GROUND_TOLERANCE_M and source_z > GROUND_TOLERANCE_M + tel.z
    if standing and below:
        return RoofChoice("hover", (
            f"the vehicle stands on the ground ({tel.z:.1f} m above its home) below the source "
            f"roof ({source_z:.1f} m): it climbs to roof height and hovers at each stop "
            "(--roof-landing land lands on the ground below instead)"))
    return RoofChoice("land")


def source_offset(tel: Telemetry | None, source_xy: tuple[float, float]) -> float:
    """Horizontal metres between the vehicle and the source roof (0 without telemetry)."""
    if tel is None:
        return 0.0
    return float(((tel.x - source_xy[0]) ** 2 + (tel.y - source_xy[1]) ** 2) ** 0.5)


# ArduCopter climbs in GUIDED take-off at WPNAV_SPEED_UP (2.5 m/s by default), plus a
# few seconds of spool-up, acceleration and slowing at the top (3.5 s: bench/sitl.py).
CLIMB_MPS = 2.5
CLIMB_EXTRA_S = 3.5


def climb_soc(profile: DroneProfile, height_m: float, payload_kg: float = 0.0) -> float:
    """SoC a climb of ``height_m`` from the ground costs (at the flight drain)."""
    from planners.energy import drain_rate

    return (max(height_m, 0.0) / CLIMB_MPS + CLIMB_EXTRA_S) * drain_rate(profile, payload_kg)


def ground_start_request(
    request: Request, profile: DroneProfile, source_z: float, clearance_m: float,
) -> Request:
    """``request`` for a vehicle that first climbs from the ground to the source roof's
    fly height: the plan starts on the roof with what the climb leaves of ``request.soc``."""
    import dataclasses

    spent = climb_soc(profile, source_z + clearance_m, request.payload_kg)
    return dataclasses.replace(request, soc=max(request.soc - spent, 0.0))
