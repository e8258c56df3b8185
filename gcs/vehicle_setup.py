"""Decisions about a connected vehicle that ``skyway fly`` and the ground station share.

The roof policy comes from what the vehicle reports, not only from a flag: a vehicle standing on
the ground at its home (z about 0 above home) while the source roof stands higher is in a world
without buildings (ArduPilot SITL), so stops hover at roof height (``roof_landing="hover"``); a
vehicle standing on the source roof (our simulators, a real drone on a real roof) lands.
"""

from __future__ import annotations

from dataclasses import dataclass

from links.vehicle import LandedState, Telemetry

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
