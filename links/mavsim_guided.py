"""GUIDED-mode targets for the loopback simulator: SET_POSITION_TARGET_LOCAL_NED (relative to
the EKF origin, as on ArduPilot) and SET_POSITION_TARGET_GLOBAL_INT (in the frame it names),
position or velocity."""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.mavsim_types import SimHost

POSITION_IGNORE = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
VELOCITY_IGNORE = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)
BODY_FRAMES = frozenset({
    mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED, mavlink.MAV_FRAME_BODY_FRD,
})


def velocity_target(sim: SimHost, m: Any, *, body: bool) -> None:
    """A velocity-only target (position bits ignored): NED (or body FRD) m/s."""
    if m.type_mask & VELOCITY_IGNORE == VELOCITY_IGNORE:
        return
    north, east, down = float(m.vx), float(m.vy), float(m.vz)
    if body:
        h = math.radians(sim.copter.state.heading_deg)
        north, east = (north * math.cos(h) - east * math.sin(h),
                       north * math.sin(h) + east * math.cos(h))
    # GUID_TIMEOUT is wall seconds here (a GCS streams velocity at a wall rate)
    lapse = max(sim.params["GUID_TIMEOUT"], 0.1) * sim.speedup
    sim.copter.set_velocity(east, north, -down, for_s=lapse)


def target_local(sim: SimHost, m: Any) -> None:
    """SET_POSITION_TARGET_LOCAL_NED: LOCAL_NED from the EKF origin, offsets, body frames."""
    c = sim.copter
    s = c.state
    if m.type_mask & POSITION_IGNORE:
        velocity_target(sim, m, body=m.coordinate_frame in BODY_FRAMES)
        return
    if m.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED:
        c.goto(*sim.autopilot.from_ned(m.x, m.y, m.z))
    elif m.coordinate_frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED:
        c.goto(s.x + m.y, s.y + m.x, s.z - m.z)
    elif m.coordinate_frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED):
        h = math.radians(s.heading_deg)
        east = m.x * math.sin(h) + m.y * math.cos(h)
        north = m.x * math.cos(h) - m.y * math.sin(h)
        c.goto(s.x + east, s.y + north, s.z - m.z)


def target_global(sim: SimHost, m: Any) -> None:
    """SET_POSITION_TARGET_GLOBAL_INT in GLOBAL_INT (AMSL), RELATIVE_ALT_INT (above home) or
    TERRAIN_ALT_INT (as SITL without terrain data: over 0 m AMSL)."""
    if m.type_mask & POSITION_IGNORE:
        velocity_target(sim, m, body=False)
        return
    x, y, z = sim.autopilot.to_local(m.lat_int / 1e7, m.lon_int / 1e7, m.alt, m.coordinate_frame)
    sim.copter.goto(x, y, z)
