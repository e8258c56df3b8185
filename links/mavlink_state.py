"""The MAVLink client's view of its vehicle: a typed state that received messages update, what
readiness still waits for, and the ``Telemetry`` snapshot in the map's frame.

Frames (docs/links.md): a map's heights are metres above the ground under the map; the ground
is the vehicle's home altitude (HOME_POSITION, AMSL) unless the user gives one. The EKF origin
(GPS_GLOBAL_ORIGIN) is where the vehicle booted, never assumed to be the map's origin: the
client only needs to know that the vehicle has one. Telemetry ``z`` is GLOBAL_POSITION_INT's
AMSL altitude minus the ground, so that map heights compare with it.
"""

from __future__ import annotations

import collections
import math
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.frames import LocalFrame
from links.mavproto import COPTER_MODES, LANDED, Msg
from links.vehicle import LandedState, StatusText

# EKF_STATUS_REPORT flags that mean "a usable absolute position estimate" (ArduPilot refuses to
# arm in GUIDED with "Need Position Estimate" until it has them), and the one that spoils it.
EKF_POSITION_FLAGS = (
    mavlink.EKF_ATTITUDE | mavlink.EKF_VELOCITY_HORIZ | mavlink.EKF_POS_HORIZ_ABS
    | mavlink.EKF_POS_VERT_ABS
)
EKF_BAD_FLAGS = mavlink.EKF_CONST_POS_MODE
TEXTS_KEPT = 50


@dataclass(slots=True)
class MavState:
    """Everything the client knows of its vehicle; written by the reader thread only."""

    time_s: float = 0.0  # vehicle clock: GLOBAL_POSITION_INT time_boot_ms
    lat: float = 0.0
    lon: float = 0.0
    alt: float = 0.0  # AMSL
    rel_alt: float = 0.0  # above home
    heading: float = 0.0
    speed: float = 0.0
    soc: float = 0.0
    voltage: float = 0.0
    armed: bool = False
    mode: str = "UNKNOWN"
    landed: LandedState = LandedState.UNDEFINED
    position_seen: bool = False
    gps_health: bool = False  # SYS_STATUS health bit
    gps_fix: int = -1  # GPS_RAW_INT fix_type (-1: never seen)
    ahrs_health: bool = False
    ekf_flags: int | None = None  # EKF_STATUS_REPORT flags (None: never seen)
    home: tuple[float, float, float] | None = None  # lat, lon, alt AMSL
    ekf_origin: tuple[float, float, float] | None = None  # lat, lon, alt AMSL
    texts: collections.deque[StatusText] = field(
        default_factory=lambda: collections.deque(maxlen=TEXTS_KEPT)
    )
    last_text_at: float = 0.0  # monotonic seconds of the newest STATUSTEXT
    clock_ref: tuple[float, float] | None = None  # (vehicle s, monotonic s) of a first sample

    def clock_rate(self) -> float:
        """Vehicle seconds per wall second (a SITL or simulator speedup); 1 until measured."""
        if self.clock_ref is None:
            return 1.0
        t0, w0 = self.clock_ref
        wall = time.monotonic() - w0
        if wall < 1.0 or self.time_s <= t0:
            return 1.0
        return (self.time_s - t0) / wall

    @property
    def gps_ok(self) -> bool:
        """A healthy GPS with a 3D fix (the fix counts only once GPS_RAW_INT has said so)."""
        return self.gps_health and (self.gps_fix < 0 or self.gps_fix >= 3)

    @property
    def ekf_ok(self) -> bool:
        """A position estimate: EKF_STATUS_REPORT's flags when the vehicle sends them, else the
        SYS_STATUS AHRS bit."""
        if self.ekf_flags is None:
            return self.ahrs_health
        f = self.ekf_flags
        return (f & EKF_POSITION_FLAGS) == EKF_POSITION_FLAGS and not f & EKF_BAD_FLAGS

    def forget_readiness(self) -> None:
        """After a link loss the vehicle may come back rebooted: its health, home and EKF
        origin are unknown until it reports them again."""
        self.gps_health = self.ahrs_health = False
        self.gps_fix = -1
        self.ekf_flags = None
        self.home = self.ekf_origin = None

    def missing(self, *, ardupilot: bool) -> list[str]:
        """What readiness still waits for, in words (empty: ready to arm)."""
        out: list[str] = []
        if not self.position_seen:
            out.append("GLOBAL_POSITION_INT")
        if self.home is None:
            out.append("HOME_POSITION")
        if self.ekf_origin is None:
            out.append("GPS_GLOBAL_ORIGIN (an EKF origin)")
        if not self.gps_ok:
            out.append("a GPS 3D fix")
        if ardupilot and self.ekf_flags is None:
            out.append("EKF_STATUS_REPORT")
        elif not self.ekf_ok:
            flags = "" if self.ekf_flags is None else f" (EKF flags 0x{self.ekf_flags:x})"
            out.append(f"an EKF position estimate{flags}")
        return out

    def last_text(self, within_s: float) -> str | None:
        """The newest STATUSTEXT if it came within ``within_s`` wall seconds."""
        if self.texts and time.monotonic() - self.last_text_at < within_s:
            return self.texts[-1].text
        return None


def apply(st: MavState, m: Msg) -> str:
    """Update ``st`` from one message of our vehicle; returns its type."""
    t: str = m.get_type()
    if t == "HEARTBEAT":
        st.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        st.mode = COPTER_MODES.get(m.custom_mode, f"MODE{m.custom_mode}")
    elif t == "GLOBAL_POSITION_INT":
        st.time_s = m.time_boot_ms / 1000.0
        st.lat, st.lon, st.alt = m.lat / 1e7, m.lon / 1e7, m.alt / 1000.0
        st.rel_alt = m.relative_alt / 1000.0
        st.speed = math.hypot(m.vx, m.vy) / 100.0
        if m.hdg != 65535:
            st.heading = m.hdg / 100.0
        st.position_seen = True
        if st.clock_ref is None or st.time_s < st.clock_ref[0]:  # first, or a reboot
            st.clock_ref = (st.time_s, time.monotonic())
    elif t == "SYS_STATUS":
        if m.voltage_battery != 65535:
            st.voltage = m.voltage_battery / 1000.0
        if m.battery_remaining >= 0:
            st.soc = m.battery_remaining / 100.0
        ok = m.onboard_control_sensors_health
        st.gps_health = bool(ok & mavlink.MAV_SYS_STATUS_SENSOR_GPS)
        st.ahrs_health = bool(ok & mavlink.MAV_SYS_STATUS_AHRS)
    elif t == "BATTERY_STATUS":
        if m.battery_remaining >= 0:
            st.soc = m.battery_remaining / 100.0
    elif t == "GPS_RAW_INT":
        st.gps_fix = int(m.fix_type)
    elif t == "EKF_STATUS_REPORT":
        st.ekf_flags = int(m.flags)
    elif t == "EXTENDED_SYS_STATE":
        st.landed = LANDED.get(m.landed_state, LandedState.UNDEFINED)
    elif t == "HOME_POSITION":
        st.home = (m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0)
    elif t == "GPS_GLOBAL_ORIGIN":
        st.ekf_origin = (m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0)
    elif t == "STATUSTEXT":
        text = m.text.rstrip("\x00") if isinstance(m.text, str) else str(m.text)
        st.texts.append(StatusText(time_s=st.time_s, severity=int(m.severity), text=text))
        st.last_text_at = time.monotonic()
    return t


class GroundFrame:
    """The map's local frame (east-north-up metres, z above the ground) against the vehicle's
    global frame (lat, lon, metres above its current home; ArduPilot resets home at arming)."""

    def __init__(self, frame: LocalFrame, state: MavState, ground_amsl: float | None) -> None:
        self.frame = frame
        self.state = state
        self.ground_amsl = ground_amsl  # None: learned from the first HOME_POSITION

    def learn_ground(self) -> None:
        """Take the ground from home, once, unless the user gave it."""
        if self.ground_amsl is None and self.state.home is not None:
            self.ground_amsl = self.state.home[2]

    def home_amsl(self) -> tuple[float, float, float]:
        """Home (lat, lon, AMSL); before the vehicle says, the map's origin on the ground."""
        if self.state.home is not None:
            return self.state.home
        o = self.frame.origin
        return o.lat, o.lon, self.ground_amsl if self.ground_amsl is not None else 0.0

    def _offset(self) -> float:
        """Metres from the ground up to home (0 until both are known)."""
        home = self.state.home
        if self.ground_amsl is None or home is None:
            return 0.0
        return home[2] - self.ground_amsl

    def to_global(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """(lat, lon, metres above home) of local (x, y, z above the ground)."""
        lat, lon, _ = self.frame.to_geodetic(x, y, 0.0)
        return lat, lon, z - self._offset()

    def to_local(self, lat: float, lon: float, rel: float) -> tuple[float, float, float]:
        """Local (x, y, z above the ground) of (lat, lon, metres above home)."""
        x, y, _ = self.frame.to_local(lat, lon, 0.0)
        return x, y, rel + self._offset()

    def vehicle_local(self) -> tuple[float, float, float]:
        """Where the vehicle is, locally: z from its AMSL altitude once the ground is known."""
        st = self.state
        x, y, _ = self.frame.to_local(st.lat, st.lon, 0.0)
        z = st.rel_alt if self.ground_amsl is None else st.alt - self.ground_amsl
        return x, y, z
