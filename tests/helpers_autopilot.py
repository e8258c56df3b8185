"""Scenarios run the same way on ArduCopter SITL and on our loopback simulator, through plain
pymavlink (not our client), so that their observations can be compared: the start-up sequence,
the frames of position targets, the auto-disarm. Times are vehicle seconds (``time_boot_ms``),
so that a scenario means the same at any speedup."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

Msg = Any
GUIDED = 4
STABILIZE = 0
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
POSITION_FLAGS = mavlink.EKF_POS_HORIZ_ABS | mavlink.EKF_POS_VERT_ABS
STREAMS = (
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, mavlink.MAVLINK_MSG_ID_HOME_POSITION,
    mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
)


@dataclass
class Autopilot:
    """A pymavlink connection to one autopilot, pumped by hand: the latest message of each
    type, every STATUSTEXT and COMMAND_ACK, GCS heartbeats sent every 0.2 s wall."""

    conn: Any
    last: dict[str, Msg] = field(default_factory=dict)
    first: dict[str, Msg] = field(default_factory=dict)
    texts: list[tuple[float, str]] = field(default_factory=list)  # (vehicle s, text)
    acks: list[tuple[int, int]] = field(default_factory=list)  # (command, result)
    boot_s: float = 0.0  # the latest vehicle time seen
    position_before_gps: bool = False  # a non-zero GLOBAL_POSITION_INT before "GPS 1: detected"
    heartbeats: bool = True
    _hb_sent: float = 0.0

    @classmethod
    def connect(cls, url: str, timeout_s: float = 30.0) -> Autopilot:
        """Open ``url`` (a pymavlink connection string) and wait for the first heartbeat."""
        conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        ap = cls(conn)
        ap.wait(lambda: "HEARTBEAT" in ap.last, timeout_s, "a heartbeat")
        return ap

    def close(self) -> None:
        """Close the connection."""
        self.conn.close()

    def pump(self, seconds: float = 0.05) -> None:
        """Read for ``seconds`` of wall time."""
        end = time.monotonic() + seconds
        while True:
            now = time.monotonic()
            if self.heartbeats and now - self._hb_sent > 0.2:
                self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                             0, 0, 0)
                self._hb_sent = now
            m = self.conn.recv_match(blocking=True, timeout=max(0.0, min(0.05, end - now)))
            if m is not None:
                self._note(m)
            if time.monotonic() >= end:
                return

    def _note(self, m: Msg) -> None:
        t = m.get_type()
        # BAD_DATA and UNKNOWN_<id> are bytes that did not parse, not messages (both have been
        # seen first on SITL's TCP stream)
        if t == "BAD_DATA" or t.startswith("UNKNOWN_") or (
                t == "HEARTBEAT" and m.get_srcSystem() != 1):
            return
        self.last[t] = m
        self.first.setdefault(t, m)
        if hasattr(m, "time_boot_ms"):
            self.boot_s = max(self.boot_s, m.time_boot_ms / 1000.0)
        if t == "GLOBAL_POSITION_INT" and (m.lat or m.lon or m.alt) and not any(
                "GPS 1: detected" in text for _, text in self.texts):
            self.position_before_gps = True
        if t == "STATUSTEXT":
            self.texts.append((self.boot_s, m.text))
        elif t == "COMMAND_ACK":
            self.acks.append((int(m.command), int(m.result)))

    def wait(self, pred: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Pump until ``pred()``; AssertionError naming ``what`` after ``timeout_s`` wall."""
        end = time.monotonic() + timeout_s
        while not pred():
            assert time.monotonic() < end, f"timed out waiting for {what}"
            self.pump(0.05)

    def command(self, cmd: int, *params: float, timeout_s: float = 5.0) -> int:
        """COMMAND_LONG; its ack's MAV_RESULT."""
        p = list(params) + [0.0] * (7 - len(params))
        n = len(self.acks)
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)
        self.wait(lambda: any(c == cmd for c, _ in self.acks[n:]), timeout_s, f"ack of {cmd}")
        return next(r for c, r in self.acks[n:] if c == cmd)

    def request_streams(self, hz: float = 4.0) -> None:
        """Once the heartbeat is past BOOT, ask for the scenario's messages at ``hz``."""
        self.wait(lambda: self.last["HEARTBEAT"].system_status != mavlink.MAV_STATE_BOOT, 20.0,
                  "heartbeat past BOOT")
        for mid in STREAMS:
            assert self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz) == 0

    def set_mode(self, number: int) -> None:
        """SET_MODE and wait for the heartbeat to show it."""
        self.conn.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)
        self.wait(lambda: self.last["HEARTBEAT"].custom_mode == number, 10.0, f"mode {number}")

    @property
    def ekf_flags(self) -> int:
        m = self.last.get("EKF_STATUS_REPORT")
        return int(m.flags) if m is not None else 0

    @property
    def position_ok(self) -> bool:
        f = self.ekf_flags
        return f & POSITION_FLAGS == POSITION_FLAGS and not f & mavlink.EKF_CONST_POS_MODE

    @property
    def armed(self) -> bool:
        return bool(self.last["HEARTBEAT"].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def where(self) -> tuple[float, float, float, float]:
        """(relative_alt, NED north, east, down) now."""
        g, ned = self.last["GLOBAL_POSITION_INT"], self.last["LOCAL_POSITION_NED"]
        return g.relative_alt / 1000.0, float(ned.x), float(ned.y), float(ned.z)


@dataclass
class BootRecord:
    """What a cold boot showed, in order."""

    telemetry_before_asking: list[str]
    milestones: list[str]  # first "prearm", "origin", "position", in the order they came
    ekf_flags: list[int]  # the distinct EKF_STATUS_REPORT flag values, in order
    early_arm: int  # MAV_RESULT of an arm in GUIDED right after the rates were set
    early_arm_texts: list[str]  # its "Arm: ..." STATUSTEXTs
    origin_arm: int  # and of one in GUIDED once the EKF origin is set (no position yet)
    origin_arm_texts: list[str]
    zero_position_first: bool  # the first GLOBAL_POSITION_INT was zeros (if asked early enough)
    position_before_gps: bool  # a non-zero one came before the GPS was detected
    origin_alt_m: float
    home_alt_m: float


def boot_sequence(ap: Autopilot, timeout_s: float = 60.0) -> BootRecord:
    """Listen without asking, ask for rates, try an early arm in GUIDED, go back to STABILIZE
    and record the order of the pre-arm bit, the EKF origin and the position estimate."""
    ap.pump(0.25)
    before = sorted(t for t in ap.last if t not in ("HEARTBEAT", "STATUSTEXT", "PARAM_VALUE",
                                                    "TIMESYNC", "COMMAND_ACK"))
    ap.request_streams()
    ap.set_mode(GUIDED)
    early, early_texts = _try_arm(ap)
    ap.wait(lambda: "GLOBAL_POSITION_INT" in ap.last, 5.0, "GLOBAL_POSITION_INT")
    first = ap.first["GLOBAL_POSITION_INT"]
    zero_first = not (first.lat or first.lon or first.alt)
    ap.wait(lambda: "GPS_GLOBAL_ORIGIN" in ap.last, timeout_s, "the EKF origin")
    assert not ap.position_ok, "position estimate already with the origin: boot too fast"
    at_origin, origin_texts = _try_arm(ap)
    ap.set_mode(STABILIZE)
    milestones: list[str] = ["origin"]
    flags: list[int] = []
    end = time.monotonic() + timeout_s
    while len(milestones) < 3:
        assert time.monotonic() < end, f"boot incomplete: {milestones}"
        ap.pump(0.05)
        if ap.ekf_flags not in flags and "EKF_STATUS_REPORT" in ap.last:
            flags.append(ap.ekf_flags)
        sys_status = ap.last.get("SYS_STATUS")
        seen = {
            "prearm": sys_status is not None and bool(sys_status.onboard_control_sensors_health
                                                      & PREARM),
            "origin": "GPS_GLOBAL_ORIGIN" in ap.last,
            "position": ap.position_ok,
        }
        for name, now in seen.items():
            if now and name not in milestones:
                milestones.append(name)
    ap.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    ap.wait(lambda: "HOME_POSITION" in ap.last, 5.0, "HOME_POSITION")
    return BootRecord(before, milestones, flags, early, early_texts, at_origin, origin_texts,
                      zero_first, ap.position_before_gps,
                      ap.last["GPS_GLOBAL_ORIGIN"].altitude / 1000.0,
                      ap.last["HOME_POSITION"].altitude / 1000.0)


def _try_arm(ap: Autopilot) -> tuple[int, list[str]]:
    n = len(ap.texts)
    result = ap.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    ap.pump(0.2)
    return result, [t for _, t in ap.texts[n:] if t.startswith("Arm: ")]


def wait_ready(ap: Autopilot, timeout_s: float = 60.0) -> None:
    """Rates, then the position estimate and home."""
    ap.request_streams()
    ap.wait(lambda: ap.position_ok and "HOME_POSITION" in ap.last
            and "LOCAL_POSITION_NED" in ap.last, timeout_s, "position estimate")


def arm(ap: Autopilot, timeout_s: float = 30.0) -> None:
    """Arm as a ground station does: once SYS_STATUS shows the pre-arm checks passing, and
    again each second while the autopilot refuses, up to ``timeout_s`` wall seconds. A loaded
    machine's SITL was seen to refuse with its position estimate and home already there;
    ArduPilot runs its checks again at the arm command."""
    def prearm_ok() -> bool:
        m = ap.last.get("SYS_STATUS")
        return m is not None and bool(m.onboard_control_sensors_health & PREARM)

    ap.wait(prearm_ok, timeout_s, "the pre-arm checks passing")
    end = time.monotonic() + timeout_s
    while True:
        n = len(ap.texts)
        result = ap.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if result == mavlink.MAV_RESULT_ACCEPTED:
            break
        ap.pump(1.0)
        said = [t for _, t in ap.texts[n:]]
        assert time.monotonic() < end, f"arming refused for {timeout_s:.0f} s: {result}, {said}"
    ap.wait(lambda: ap.armed, 5.0, "armed")


def auto_disarm(ap: Autopilot) -> tuple[float, list[str]]:
    """Arm in GUIDED and wait: vehicle seconds until the autopilot disarms itself, and the
    STATUSTEXTs meanwhile."""
    ap.set_mode(GUIDED)
    n = len(ap.texts)
    arm(ap)
    armed_at = ap.boot_s
    ap.wait(lambda: not ap.armed, 60.0, "the auto-disarm")
    return ap.boot_s - armed_at, [t for _, t in ap.texts[n:]]


def _settle(ap: Autopilot, send: Callable[[], None], done: Callable[[], bool], what: str) -> None:
    end = time.monotonic() + 60.0
    while not done():
        assert time.monotonic() < end, f"timed out flying {what}: at {ap.where()}"
        send()
        ap.pump(0.3)


def fly_frames(ap: Autopilot) -> dict[str, tuple[float, float, float, float]]:
    """Take off to 10 m above home, then fly position targets in three frames; where the
    vehicle settled after each, as (relative_alt, NED north, east, down)."""
    out: dict[str, tuple[float, float, float, float]] = {}
    ap.set_mode(GUIDED)
    arm(ap)
    assert ap.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0) == 0
    ap.wait(lambda: abs(ap.where()[0] - 10.0) < 0.3, 60.0, "take-off to 10 m")
    out["takeoff"] = ap.where()
    home = ap.last["HOME_POSITION"]
    lat = home.latitude + round(30.0 / 111_320.0 * 1e7)  # 30 m north of home
    mask = 0b110111111000  # position only

    def to(frame: int, alt: float) -> Callable[[], None]:
        return lambda: ap.conn.mav.set_position_target_global_int_send(
            0, 1, 1, frame, mask, lat, home.longitude, alt, 0, 0, 0, 0, 0, 0, 0, 0)

    _settle(ap, to(mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 15.0),
            lambda: abs(ap.where()[0] - 15.0) < 0.3 and abs(ap.where()[1] - 30.0) < 1.0,
            "RELATIVE_ALT 15 m")
    out["relative"] = ap.where()
    _settle(ap, to(mavlink.MAV_FRAME_GLOBAL_INT, home.altitude / 1000.0 + 20.0),
            lambda: abs(ap.where()[0] - 20.0) < 0.3, "GLOBAL_INT home + 20 m")
    out["amsl"] = ap.where()

    def local() -> None:
        ap.conn.mav.set_position_target_local_ned_send(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, 10.0, 0.0, -8.0, 0, 0, 0, 0, 0, 0, 0, 0)

    _settle(ap, local, lambda: math.dist(ap.where()[1:], (10.0, 0.0, -8.0)) < 1.0,
            "LOCAL_NED (10, 0, -8)")
    out["local_ned"] = ap.where()
    return out


@dataclass
class HomeRecord:
    """How home and the EKF origin are answered before and after they exist."""

    get_home_early: int  # MAV_RESULT of MAV_CMD_GET_HOME_POSITION before home is set
    request_home_early: int  # of MAV_CMD_REQUEST_MESSAGE(HOME_POSITION) then
    home_sent_early: bool  # whether a HOME_POSITION came with it
    announced: list[str]  # what came unasked once they were set (no streams requested)
    get_home_late: int


def home_requests(ap: Autopilot, timeout_s: float = 60.0) -> HomeRecord:
    """Ask for home before it exists, then wait, asking for no stream, for what comes."""
    ap.wait(lambda: ap.last["HEARTBEAT"].system_status != mavlink.MAV_STATE_BOOT, 20.0,
            "heartbeat past BOOT")
    early = ap.command(mavlink.MAV_CMD_GET_HOME_POSITION)
    request = ap.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    ap.pump(0.3)
    sent_early = "HOME_POSITION" in ap.last
    wanted = ("GPS_GLOBAL_ORIGIN", "HOME_POSITION")
    ap.wait(lambda: all(t in ap.last for t in wanted), timeout_s, "home and origin, unasked")
    late = ap.command(mavlink.MAV_CMD_GET_HOME_POSITION)
    return HomeRecord(early, request, sent_early, sorted(t for t in wanted if t in ap.last), late)
