"""The loopback simulator's COMMAND_LONG / COMMAND_INT handlers, one function per MAV_CMD in
a table; each returns the MAV_RESULT for the COMMAND_ACK (its reason, if any, goes out first as
a STATUSTEXT, as ArduPilot sends it)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.mavproto import COPTER_MODES, MODE_NUMBERS
from links.mavsim_link import Peer
from links.mavsim_telemetry import DEFAULT_RATES_HZ, ENCODERS
from links.mavsim_types import SimHost

FORCE_ARM = 21196
ACCEPTED = int(mavlink.MAV_RESULT_ACCEPTED)
DENIED = int(mavlink.MAV_RESULT_DENIED)
FAILED = int(mavlink.MAV_RESULT_FAILED)
UNSUPPORTED = int(mavlink.MAV_RESULT_UNSUPPORTED)


@dataclass(frozen=True, slots=True)
class Command:
    """A COMMAND_LONG or COMMAND_INT, read the same way: params 1-4 and a position."""

    peer: Peer
    command: int
    p: tuple[float, float, float, float]
    lat: float  # degrees (COMMAND_INT: x / 1e7; COMMAND_LONG: param5)
    lon: float
    alt: float  # param7 / z
    frame: int  # COMMAND_LONG: MAV_FRAME_GLOBAL_RELATIVE_ALT (ArduPilot's assumption)


def read_command(peer: Peer, m: Any) -> Command:
    """The ``Command`` of a received COMMAND_LONG or COMMAND_INT."""
    p = (float(m.param1), float(m.param2), float(m.param3), float(m.param4))
    if m.get_type() == "COMMAND_INT":
        return Command(peer, int(m.command), p, m.x / 1e7, m.y / 1e7, float(m.z), int(m.frame))
    return Command(peer, int(m.command), p, float(m.param5), float(m.param6), float(m.param7),
                   int(mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT))


Handler = Callable[[SimHost, Command], int]


def set_mode_number(sim: SimHost, number: int) -> int:
    """Switch to ArduCopter mode ``number`` (SET_MODE, DO_SET_MODE, LAND, RTL, MISSION_START)."""
    c = sim.copter
    name = COPTER_MODES.get(number)
    if name is None:
        c.say(mavlink.MAV_SEVERITY_WARNING, f"Mode {number} not supported")
        return UNSUPPORTED
    if name == "AUTO" and not sim.mission.can_start():
        c.say(mavlink.MAV_SEVERITY_WARNING, "Mode change to AUTO failed: no mission")
        return FAILED
    reason = c.set_mode(name)
    if reason is not None:
        c.say(mavlink.MAV_SEVERITY_WARNING, reason)
        return FAILED
    return ACCEPTED


def _arm(sim: SimHost, cmd: Command) -> int:
    c = sim.copter
    if cmd.p[0] >= 0.5:
        refusal = sim.autopilot.arm()
        for text in refusal:
            c.say(mavlink.MAV_SEVERITY_CRITICAL, text)
        return FAILED if refusal else ACCEPTED
    return ACCEPTED if c.disarm(force=int(cmd.p[1]) == FORCE_ARM) is None else FAILED


def _takeoff(sim: SimHost, cmd: Command) -> int:
    c = sim.copter
    height = c.home[2] + cmd.alt - c.state.z  # param7: metres above home
    reason = c.takeoff(height) if height > 0 else "Takeoff: target below vehicle"
    if reason is not None:
        c.say(mavlink.MAV_SEVERITY_WARNING, reason)
        return FAILED
    return ACCEPTED


def _do_set_mode(sim: SimHost, cmd: Command) -> int:
    if not int(cmd.p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return UNSUPPORTED
    return set_mode_number(sim, int(cmd.p[1]))


def _message_interval(sim: SimHost, cmd: Command) -> int:
    if sim.legacy_streams:
        return UNSUPPORTED
    mid, interval = int(cmd.p[0]), cmd.p[1]
    if mid not in ENCODERS:
        return UNSUPPORTED
    if sim.autopilot.booting:
        return ACCEPTED  # SITL acknowledges requests before "ArduPilot Ready" and loses them
    if interval == 0:
        sim.rates[mid] = DEFAULT_RATES_HZ.get(mid, 0.0)
    else:
        sim.rates[mid] = 0.0 if interval < 0 else 1e6 / interval
    sim.streams_reset(mid)
    return ACCEPTED


def _request_message(sim: SimHost, cmd: Command) -> int:
    mid = int(cmd.p[0])
    if mid not in ENCODERS:
        return UNSUPPORTED
    sim.reply_after_ack(cmd.peer, mid)  # ArduPilot: ACCEPTED; the message only if it exists
    return ACCEPTED


def _capabilities(sim: SimHost, cmd: Command) -> int:
    sim.reply_after_ack(cmd.peer, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    return ACCEPTED


def _get_home(sim: SimHost, cmd: Command) -> int:
    if not sim.autopilot.home_set:
        return FAILED
    sim.reply_after_ack(cmd.peer, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    return ACCEPTED


def _change_speed(sim: SimHost, cmd: Command) -> int:
    return ACCEPTED if sim.copter.set_speed(cmd.p[1]) is None else DENIED


def _reposition(sim: SimHost, cmd: Command) -> int:
    c = sim.copter
    if c.state.mode != "GUIDED":
        if not int(cmd.p[1]) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
            return DENIED
        if c.set_mode("GUIDED") is not None:
            return FAILED
    x, y, z = sim.autopilot.to_local(cmd.lat, cmd.lon, cmd.alt, cmd.frame)
    reason = c.goto(x, y, z, speed_mps=cmd.p[0] if cmd.p[0] > 0 else None)
    if reason is not None:
        c.say(mavlink.MAV_SEVERITY_WARNING, reason)
        return DENIED
    return ACCEPTED


def _set_home(sim: SimHost, cmd: Command) -> int:
    ap = sim.autopilot
    s = sim.copter.state
    if cmd.p[0] >= 0.5:
        ap.set_home(s.x, s.y)
    else:
        x, y, _ = sim.frame.to_local(cmd.lat, cmd.lon, cmd.alt)
        ap.set_home(x, y)
    ap.home_locked = True
    sim.reply_after_ack(cmd.peer, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    return ACCEPTED


def _battery_reset(sim: SimHost, cmd: Command) -> int:
    if sim.params["SIM_BATT_RESET"] < 1:
        return UNSUPPORTED
    pct = cmd.p[1]
    if not 0 <= pct <= 100:
        return DENIED
    sim.copter.set_battery(pct / 100.0)
    return ACCEPTED


COMMANDS: dict[int, Handler] = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: _arm,
    mavlink.MAV_CMD_NAV_TAKEOFF: _takeoff,
    mavlink.MAV_CMD_NAV_LAND: lambda sim, _: set_mode_number(sim, MODE_NUMBERS["LAND"]),
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda sim, _: set_mode_number(sim, MODE_NUMBERS["RTL"]),
    mavlink.MAV_CMD_DO_SET_MODE: _do_set_mode,
    mavlink.MAV_CMD_MISSION_START: lambda sim, _: set_mode_number(sim, MODE_NUMBERS["AUTO"]),
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: _message_interval,
    mavlink.MAV_CMD_REQUEST_MESSAGE: _request_message,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _capabilities,
    mavlink.MAV_CMD_GET_HOME_POSITION: _get_home,
    mavlink.MAV_CMD_DO_CHANGE_SPEED: _change_speed,
    mavlink.MAV_CMD_DO_REPOSITION: _reposition,
    mavlink.MAV_CMD_DO_SET_HOME: _set_home,
    mavlink.MAV_CMD_BATTERY_RESET: _battery_reset,
}


def run_command(sim: SimHost, cmd: Command) -> int:
    """The MAV_RESULT of ``cmd`` (UNSUPPORTED for a command not in the table)."""
    handler = COMMANDS.get(cmd.command)
    return handler(sim, cmd) if handler is not None else UNSUPPORTED
