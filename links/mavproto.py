"""The MAVLink vocabulary that the client (``links.mavlink``) and the loopback simulator
(``links.mavsim``) share: ArduCopter's modes, landed states, the fence encoding, connection
strings and signing (mission items are ``links.capabilities.MissionItem``). Neither backend
imports the other."""

from __future__ import annotations

import contextlib
import hashlib
import math
import time
from collections.abc import Iterator, Sequence
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.frames import FenceZone
from links.vehicle import BadVehicleUrl, LandedState

Msg = Any  # a pymavlink MAVLink_message (untyped library)

COPTER_MODES: dict[int, str] = {
    0: "STABILIZE",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    9: "LAND",
    16: "POSHOLD",
    17: "BRAKE",
}
MODE_NUMBERS = {v: k for k, v in COPTER_MODES.items()}
LANDED: dict[int, LandedState] = {
    mavlink.MAV_LANDED_STATE_UNDEFINED: LandedState.UNDEFINED,
    mavlink.MAV_LANDED_STATE_ON_GROUND: LandedState.ON_GROUND,
    mavlink.MAV_LANDED_STATE_IN_AIR: LandedState.IN_AIR,
    mavlink.MAV_LANDED_STATE_TAKEOFF: LandedState.TAKEOFF,
    mavlink.MAV_LANDED_STATE_LANDING: LandedState.LANDING,
}
READY_SENSORS = mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_AHRS
MISSION = mavlink.MAV_MISSION_TYPE_MISSION
FENCE = mavlink.MAV_MISSION_TYPE_FENCE


def signing_key_from(text_or_bytes: str | bytes) -> bytes:
    """A 32-byte signing key: 32 raw bytes or 64 hex digits as they are, else SHA-256 of a
    passphrase (as MAVProxy's ``signing setup`` makes it)."""
    raw = text_or_bytes.encode() if isinstance(text_or_bytes, str) else text_or_bytes
    if len(raw) == 32:
        return raw
    stripped = raw.strip()
    if len(stripped) == 64:
        with contextlib.suppress(ValueError):
            return bytes.fromhex(stripped.decode("ascii"))
    return hashlib.sha256(stripped).digest()


def reset_parser(mav: Any) -> None:
    """Drop a pymavlink parser's partial frame (its robust mode skips a whole bad frame's
    claimed length, which after garbage can swallow the good frames of the next datagram)."""
    if mav.buf_len() > 0:
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2


def signing_timestamp() -> int:
    """MAVLink 2 signing timestamp: 10 microsecond units since 2015-01-01."""
    return int((time.time() - 1420070400) * 100000)


def parse_endpoint(conn: str) -> tuple[str, str, int]:
    """``udpin:H:P`` / ``udpout:H:P`` / ``udp:H:P`` / ``tcpin:H:P`` / ``tcp:H:P`` -> parts."""
    kind, _, rest = conn.partition(":")
    host, _, port = rest.rpartition(":")
    if kind not in {"udpin", "udpout", "udp", "tcpin", "tcp"} or not host or not port.isdigit():
        msg = (
            f"MAVLink connection string {conn!r} is not udpin:HOST:PORT, udpout:HOST:PORT, "
            "tcp:HOST:PORT or tcpin:HOST:PORT"
        )
        raise BadVehicleUrl(msg)
    return ("udpin" if kind == "udp" else kind), host, int(port)


POLY_CMDS = {
    mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: False,
    mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: True,
}
CIRCLE_CMDS = {
    mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: False,
    mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: True,
}


def band_params(zone: FenceZone) -> tuple[float, float]:
    """A zone's altitude band as the fence items' param3, param4 (a Skyway extension: the
    MAVLink spec reserves them and ArduPilot ignores them). 0, 0 is every height."""
    floor = zone.floor if math.isfinite(zone.floor) else 0.0
    return floor, zone.ceiling if math.isfinite(zone.ceiling) else 0.0


def fence_items(zones: Sequence[FenceZone]) -> Iterator[tuple[int, float, float, float, float,
                                                             float]]:
    """Fence protocol items (command, param1, x, y, param3, param4) for ``zones``."""
    for z in zones:
        floor, ceiling = band_params(z)
        if z.centre is not None:
            cmd = (mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION if z.inclusion
                   else mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION)
            yield cmd, z.radius_m, z.centre[0], z.centre[1], floor, ceiling
            continue
        cmd = (mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION if z.inclusion
               else mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
        for x, y in z.ring:
            yield cmd, float(len(z.ring)), x, y, floor, ceiling


def fence_zones_from_items(items: Sequence[Any], xy: Any) -> list[FenceZone]:
    """The zones that fence items (MISSION_ITEM_INT-like: command, param1..4) describe;
    ``xy(item)`` gives an item's local position. Raises ValueError for a broken group."""
    zones: list[FenceZone] = []
    i = 0
    while i < len(items):
        it = items[i]
        floor = float(it.param3)
        ceiling = float(it.param4) if it.param4 > it.param3 else math.inf
        if it.command in POLY_CMDS:
            n = int(it.param1)
            group = items[i : i + n]
            if n < 3 or len(group) < n or any(g.command != it.command for g in group):
                msg = f"fence item {i}: a polygon of {n} vertices is incomplete"
                raise ValueError(msg)
            ring = tuple(xy(g) for g in group)
            zones.append(FenceZone(ring, floor=floor, ceiling=ceiling,
                                   inclusion=POLY_CMDS[it.command]))
            i += n
        elif it.command in CIRCLE_CMDS:
            zones.append(FenceZone(centre=xy(it), radius_m=float(it.param1), floor=floor,
                                   ceiling=ceiling, inclusion=CIRCLE_CMDS[it.command]))
            i += 1
        else:
            i += 1  # a return point or an unknown item: not a zone
    return zones
