"""The loopback simulator's telemetry: one encoder per MAVLink message, in a table, and the
stream rates a ground station asks for.

As on ArduCopter SITL, nothing but the heartbeat is sent until a ground station asks
(SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM, REQUEST_MESSAGE); an encoder returns None for a
message that does not exist yet (HOME_POSITION before home is set, LOCAL_POSITION_NED before the
position estimate). Rates count vehicle seconds, as on SITL (``MavSim(wall_rates=True)``: wall).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.kinematics import battery_voltage
from links.mavproto import LANDED, MODE_NUMBERS
from links.mavsim_autopilot import Boot
from links.mavsim_types import SimHost
from links.vehicle import LandedState

Msg = Any  # a pymavlink MAVLink_message (untyped library)
Encoder = Callable[[SimHost, mavlink.MAVLink], Msg | None]
LANDED_TO_MAV: dict[LandedState, int] = {v: k for k, v in LANDED.items()}

# The rates a stream gets when a GCS asks for "the default" (interval 0), Hz.
DEFAULT_RATES_HZ: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 4.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 4.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 4.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 2.0,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.2,
    mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 0.2,
    mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 2.0,
}
# What streams before anyone asks: the heartbeat only.
BOOT_RATES_HZ: dict[int, float] = {mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0}

# REQUEST_DATA_STREAM groups (ArduPilot's assignment of messages to streams).
DATA_STREAMS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (
        mavlink.MAVLINK_MSG_ID_SYS_STATUS,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
        mavlink.MAVLINK_MSG_ID_MISSION_CURRENT,
    ),
    mavlink.MAV_DATA_STREAM_POSITION: (
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    ),
    mavlink.MAV_DATA_STREAM_EXTRA1: (mavlink.MAVLINK_MSG_ID_ATTITUDE,),
    mavlink.MAV_DATA_STREAM_EXTRA2: (mavlink.MAVLINK_MSG_ID_VFR_HUD,),
    mavlink.MAV_DATA_STREAM_EXTRA3: (
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
    ),
}

SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
)
PRESENT = SENSORS | mavlink.MAV_SYS_STATUS_PREARM_CHECK
NOT_READY = mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_AHRS  # until the origin
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)


def _boot_ms(sim: SimHost) -> int:
    return int(sim.copter.state.time_s * 1000) & 0xFFFFFFFF


def _current_a(sim: SimHost) -> float:
    return 0.0 if not sim.copter.kin.airborne else 20.0 * sim.copter.kin.drain_factor


def heartbeat(sim: SimHost, mav: mavlink.MAVLink) -> Msg:
    """HEARTBEAT: mode, armed flag, and BOOT / STANDBY / ACTIVE / CRITICAL."""
    c = sim.copter
    s = c.state
    base = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED)
    if s.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    status = mavlink.MAV_STATE_ACTIVE if s.armed else mavlink.MAV_STATE_STANDBY
    if sim.autopilot.booting:
        status = mavlink.MAV_STATE_BOOT
    if sim.autopilot.gcs_failsafe or c._battery_fs:
        status = mavlink.MAV_STATE_CRITICAL
    return mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                base, MODE_NUMBERS.get(s.mode, 0), status)


def sys_status(sim: SimHost, mav: mavlink.MAVLink) -> Msg:
    """SYS_STATUS: GPS and AHRS health from the EKF origin on, the pre-arm bit as SITL sets it."""
    ap = sim.autopilot
    s = sim.copter.state
    health = SENSORS if ap.stage >= Boot.ORIGIN else SENSORS & ~NOT_READY
    if ap.prearm_ok():
        health |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
    volt = battery_voltage(s.soc)
    return mav.sys_status_encode(PRESENT, PRESENT, health, 200, int(volt * 1000),
                                 int(_current_a(sim) * 100), round(s.soc * 100), 0, 0, 0, 0, 0, 0)


def battery_status(sim: SimHost, mav: mavlink.MAVLink) -> Msg:
    """BATTERY_STATUS: four cells, current while flying, consumed mAh."""
    s = sim.copter.state
    cell = int(battery_voltage(s.soc) / 4 * 1000)
    return mav.battery_status_encode(
        0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767,
        [cell] * 4 + [65535] * 6, int(_current_a(sim) * 100),
        int((1 - s.soc) * sim.params["BATT_CAPACITY"]), -1, round(s.soc * 100), 0,
        mavlink.MAV_BATTERY_CHARGE_STATE_OK, [0, 0, 0, 0], 0, 0,
    )


def global_position_int(sim: SimHost, mav: mavlink.MAVLink) -> Msg:
    """GLOBAL_POSITION_INT: alt AMSL, relative_alt above home. As on SITL: all zeros until the
    GPS has a fix, relative_alt 0 until home is set."""
    s = sim.copter.state
    ap = sim.autopilot
    if ap.stage < Boot.GPS:
        return mav.global_position_int_encode(_boot_ms(sim), 0, 0, 0, 0, 0, 0, 0, 0)
    lat, lon, alt = sim.frame.to_geodetic(s.x, s.y, s.z)
    rel = s.z - sim.copter.home[2] if ap.home_set else 0.0
    return mav.global_position_int_encode(
        _boot_ms(sim), int(lat * 1e7), int(lon * 1e7), int(alt * 1000), int(rel * 1000),
        int(s.vy * 100), int(s.vx * 100), int(-s.vz * 100), int(s.heading_deg * 100) % 36000,
    )


def local_position_ned(sim: SimHost, mav: mavlink.MAVLink) -> Msg | None:
    """LOCAL_POSITION_NED from the EKF origin; none before the position estimate."""
    if not sim.autopilot.position_ok:
        return None
    s = sim.copter.state
    n, e, d = sim.autopilot.local_ned(s.x, s.y, s.z)
    return mav.local_position_ned_encode(_boot_ms(sim), n, e, d, s.vy, s.vx, -s.vz)


def attitude(sim: SimHost, mav: mavlink.MAVLink) -> Msg:
    """ATTITUDE: level, facing the way it flies."""
    yaw = math.radians(sim.copter.state.heading_deg)
    return mav.attitude_encode(_boot_ms(sim), 0.0, 0.0,
                               yaw if yaw <= math.pi else yaw - 2 * math.pi, 0.0, 0.0, 0.0)


def vfr_hud(sim: SimHost, mav: mavlink.MAVLink) -> Msg:
    """VFR_HUD: speeds, heading, throttle, altitude AMSL."""
    s = sim.copter.state
    alt = sim.frame.origin.alt + s.z
    thr = 50 if sim.copter.kin.airborne else 0
    return mav.vfr_hud_encode(s.speed_mps, s.speed_mps, int(s.heading_deg), thr, alt, s.vz)


def extended_sys_state(sim: SimHost, mav: mavlink.MAVLink) -> Msg:
    """EXTENDED_SYS_STATE: the landed state."""
    landed = LANDED_TO_MAV[sim.copter.state.landed]
    return mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)


def gps_raw_int(sim: SimHost, mav: mavlink.MAVLink) -> Msg:
    """GPS_RAW_INT: SITL's simulated u-blox reports an RTK fix with 10 satellites once found."""
    s = sim.copter.state
    found = sim.autopilot.stage >= Boot.GPS
    lat, lon, alt = sim.frame.to_geodetic(s.x, s.y, s.z) if found else (0.0, 0.0, 0.0)
    fix = mavlink.GPS_FIX_TYPE_RTK_FIXED if found else mavlink.GPS_FIX_TYPE_NO_GPS
    return mav.gps_raw_int_encode(
        int(s.time_s * 1e6), fix, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), 80, 120,
        int(s.speed_mps * 100), int(s.heading_deg * 100) % 36000, 10 if found else 0,
    )


def mission_current(sim: SimHost, mav: mavlink.MAVLink) -> Msg:
    """MISSION_CURRENT: the AUTO mission's current item."""
    return mav.mission_current_encode(sim.mission.seq)


def home_position(sim: SimHost, mav: mavlink.MAVLink) -> Msg | None:
    """HOME_POSITION (AMSL, and NED from the EKF origin); none before home is set."""
    ap = sim.autopilot
    if not ap.home_set:
        return None
    hx, hy, hz = sim.copter.home
    hlat, hlon, halt = sim.frame.to_geodetic(hx, hy, hz)
    n, e, d = ap.local_ned(hx, hy, hz)
    return mav.home_position_encode(int(hlat * 1e7), int(hlon * 1e7), int(halt * 1000), n, e, d,
                                    [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                    int(sim.copter.state.time_s * 1e6))


def gps_global_origin(sim: SimHost, mav: mavlink.MAVLink) -> Msg | None:
    """GPS_GLOBAL_ORIGIN: the EKF origin; none before the EKF has one."""
    origin = sim.autopilot.ekf_origin
    if origin is None:
        return None
    olat, olon, oalt = sim.frame.to_geodetic(*origin)
    return mav.gps_global_origin_encode(int(olat * 1e7), int(olon * 1e7), int(oalt * 1000),
                                        int(sim.copter.state.time_s * 1e6))


def ekf_status_report(sim: SimHost, mav: mavlink.MAVLink) -> Msg:
    """EKF_STATUS_REPORT: the flags as SITL's evolve through the boot."""
    flags = sim.autopilot.ekf_flags()
    var = 0.05 if flags else 1.0
    return mav.ekf_status_report_encode(flags, var, var, var, var, 0.0, 0.0)


def autopilot_version(sim: SimHost, mav: mavlink.MAVLink) -> Msg:
    """AUTOPILOT_VERSION: the capabilities a GCS checks."""
    return mav.autopilot_version_encode(
        CAPABILITIES, (4 << 24) | (5 << 16) | (7 << 8) | 255, 0, 0, 0, [0] * 8, [0] * 8,
        [0] * 8, 0, 0, 0x5359, [0] * 18,
    )


ENCODERS: dict[int, Encoder] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: attitude,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: mission_current,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: gps_global_origin,
    mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT: ekf_status_report,
    mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version,
}


def encode(sim: SimHost, mav: mavlink.MAVLink, mid: int) -> Msg | None:
    """Message ``mid`` now, or None when it does not exist yet; KeyError for an unknown id."""
    return ENCODERS[mid](sim, mav)
