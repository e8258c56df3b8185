"""The loopback MAVLink vehicle simulator: an ArduCopter-like autopilot on 127.0.0.1.

A vehicle, not a mock: it flies ``links.kinematics.Copter`` (the same physics and energy model
as the ``sim`` backend) and speaks MAVLink 2 through pymavlink's ``MAVLink`` codec over its own
UDP or TCP sockets, for the subset of ArduCopter that a ground station uses: heartbeat and
telemetry streams, arming, modes, take-off, land, RTL, GUIDED position and velocity targets
(velocity lapses into a hold after GUID_TIMEOUT), the mission and fence protocols with AUTO
missions, parameters, message intervals and MAVLink 2 signing. The fence takes exclusion and
inclusion polygons and circles; a Skyway extension carries a no-fly zone's floor and ceiling
(design.md section 1) in the fence items' reserved param3/param4, which ArduPilot ignores.

Stream rates are wall-clock (what a GCS sees); the autopilot's clock (``time_boot_ms``, EKF
start-up, mission loiter times) runs ``speedup`` times faster.
"""

from __future__ import annotations

import math
import select
import socket
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.kinematics import (
    PHYSICS_DT,
    Copter,
    FenceZone,
    LocalFrame,
    SimClock,
    battery_voltage,
)
from links.mavproto import (
    COPTER_MODES,
    FENCE,
    LANDED,
    MODE_NUMBERS,
    READY_SENSORS,
    fence_items,
    fence_zones_from_items,
    parse_endpoint,
    reset_parser,
    signing_timestamp,
)
from links.vehicle import LandedState, Origin, PadSpec
from planners.energy import DEFAULT_PROFILE, PROFILES, DroneProfile

LANDED_TO_MAV: dict[LandedState, int] = {v: k for k, v in LANDED.items()}

# Default stream rates in Hz (wall clock), per message id.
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
}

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
NOT_READY = READY_SENSORS  # the health bits that clear until the EKF has settled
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
FORCE_ARM = 21196
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
FAILED = mavlink.MAV_RESULT_FAILED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED


@dataclass(frozen=True, slots=True)
class WireItem:
    """One mission-protocol item as MISSION_ITEM_INT carries it."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = 0


@dataclass
class _Peer:
    """A ground station we talk to: its address or socket and its own codec state."""

    key: Any
    mav: mavlink.MAVLink
    sock: socket.socket | None = None
    last_rx: float = field(default_factory=time.monotonic)


@dataclass
class _Upload:
    """A mission upload in progress."""

    peer: Any
    mission_type: int
    count: int
    items: list[WireItem] = field(default_factory=list)
    last: float = field(default_factory=time.monotonic)
    tries: int = 0


class MavSim:
    """A simulated ArduCopter behind a MAVLink 2 endpoint; ``start()`` runs it in a thread.

    ``listen`` is ``udpout:H:P`` (send to a GCS listening there), ``udpin:H:P`` (wait for a GCS
    to send first) or ``tcpin:H:P`` (a TCP server, port 0 picks a free one). ``origin`` is the
    geodetic point of the local frame's (0, 0, 0); ``start`` the launch point (home) in it.
    """

    def __init__(
        self,
        listen: str = "udpout:127.0.0.1:14550",
        *,
        profile: DroneProfile | None = None,
        pads: Sequence[PadSpec] = (),
        origin: Origin | None = None,
        start: tuple[float, float, float] = (0.0, 0.0, 0.0),
        soc: float = 1.0,
        speedup: float = 1.0,
        signing_key: bytes | None = None,
        ready_after_s: float = 3.0,
        gcs_timeout_s: float = 5.0,
        sysid: int = 1,
        compid: int = 1,
        legacy_streams: bool = False,
        silent_message_interval: bool = False,
    ) -> None:
        self.listen = listen
        self.legacy_streams = legacy_streams  # old firmware: no SET_MESSAGE_INTERVAL
        # a firmware that drops SET_MESSAGE_INTERVAL without any ack (the "ignored" case)
        self.silent_message_interval = silent_message_interval
        self.kind, self.host, self.port = parse_endpoint(listen)
        if self.kind == "tcp":
            msg = f"simulator endpoint {listen!r}: use tcpin:HOST:PORT to serve TCP"
            raise ValueError(msg)
        self.profile = profile or PROFILES[DEFAULT_PROFILE]
        self.origin = origin or Origin(-33.8688, 151.2093, 0.0)
        self.frame = LocalFrame(self.origin)
        self.copter = Copter(
            self.profile, pads=pads, start=start, soc=soc, ready_after_s=ready_after_s
        )
        self.copter.on_auto = self._auto_step
        self.clock = SimClock(speedup)
        self.speedup = speedup
        self.signing_key = signing_key
        self.gcs_timeout_s = gcs_timeout_s
        self.sysid = sysid
        self.compid = compid
        self.ekf_offset = (0.0, 0.0, 0.0)  # internal local position of the GCS-set EKF origin
        self.rates: dict[int, float] = dict(DEFAULT_RATES_HZ)
        self.missions: dict[int, list[WireItem]] = {0: [], 1: [], 2: []}
        self.mission_seq = 0
        self._auto_started = -1
        self._auto_wait_until = 0.0
        self.params: dict[str, float] = {
            "SYSID_THISMAV": float(sysid),
            "FS_GCS_ENABLE": 1.0,
            "FS_GCS_TIMEOUT": gcs_timeout_s,
            "RTL_ALT": self.copter.rtl_alt_m * 100.0,
            "WPNAV_SPEED": self.profile.speed_mps * 100.0,
            "FENCE_ENABLE": 1.0,
            "SIM_SPEEDUP": speedup,
            "SIM_DRAIN_FACTOR": 1.0,
            "SIM_PAYLOAD_KG": 0.0,
            "SIM_FS_SOC": self.copter.failsafe_soc,
            "SIM_PAD_CHARGE": 1.0,  # 0: the battery only drains on pads, as in ArduPilot SITL
            "SIM_BATT_RESET": 1.0,  # 0: MAV_CMD_BATTERY_RESET is unsupported (a real Tello's lot)
            "BATT_CAPACITY": 5000.0,
            "DISARM_DELAY": 10.0,
            "GUID_TIMEOUT": 3.0,  # wall s: a velocity target not renewed this long stops
        }
        self.stats = {"rx": 0, "bad": 0, "unsigned_rejected": 0, "tx": 0, "commands": 0}
        self._peers: dict[Any, _Peer] = {}
        self._upload: _Upload | None = None
        self._next_due: dict[int, float] = {}
        self._gcs_seen = 0.0
        self._gcs_failsafe = False
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._wall_start = 0.0
        self._sim_start = 0.0
        self.lock = threading.RLock()

    # --- lifecycle --------------------------------------------------------------------------
    @property
    def url(self) -> str:
        """The vehicle URL that reaches this simulator (after ``start()`` for port 0)."""
        if self.kind == "udpout":
            return f"mavlink:udpin:{self.host}:{self.port}"
        if self.kind == "udpin":
            return f"mavlink:udpout:{self.host}:{self.port}"
        return f"mavlink:tcp:{self.host}:{self.port}"

    @property
    def address(self) -> tuple[str, int]:
        """The simulator's own socket address (for udpout, an ephemeral port)."""
        if self._sock is None:
            msg = "simulator not started"
            raise RuntimeError(msg)
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def start(self) -> MavSim:
        """Open the endpoint and run the autopilot in a daemon thread."""
        if self._thread is not None:
            return self
        self._open()
        self._stop.clear()
        self.clock.rebase(self.copter.state.time_s)
        self._wall_start = time.monotonic()
        self._sim_start = self.copter.state.time_s
        self._thread = threading.Thread(target=self._loop, name="skyway-mavsim", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close the sockets (the vehicle's state is kept for a restart)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        for peer in self._peers.values():
            if peer.sock is not None:
                peer.sock.close()
        self._peers.clear()
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> MavSim:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def real_time_factor(self) -> float:
        """Simulated seconds per wall second since ``start()``."""
        wall = time.monotonic() - self._wall_start
        return (self.copter.state.time_s - self._sim_start) / wall if wall > 0 else 0.0

    def _open(self) -> None:
        if self.kind == "tcpin":
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((self.host, self.port))
            s.listen(4)
        else:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            if self.kind == "udpin":
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind((self.host, self.port))
            else:
                s.bind((self.host, 0))
                key = (self.host, self.port)
                self._peers[key] = _Peer(key, self._codec())
        s.setblocking(False)
        self.port = s.getsockname()[1] if self.kind != "udpout" else self.port
        self._sock = s

    def _codec(self) -> mavlink.MAVLink:
        mav = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
        mav.robust_parsing = True
        if self.signing_key is not None:
            mav.signing.secret_key = self.signing_key
            mav.signing.sign_outgoing = True
            mav.signing.link_id = 0
            mav.signing.timestamp = signing_timestamp()
            # ArduPilot lets RADIO_STATUS through unsigned; everything else must be signed.
            mav.signing.allow_unsigned_callback = _radio_status_only
        return mav

    # --- the loop ---------------------------------------------------------------------------
    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self._poll(0.002)
                with self.lock:
                    before = (self.copter.state.armed, self.copter.mode)
                    self._physics()
                    if (self.copter.state.armed, self.copter.mode) != before:
                        self._announce()  # a touchdown disarm, a failsafe, a fence brake
                    self._streams()
            except OSError:
                if self._stop.is_set():
                    break
                time.sleep(0.01)

    def _announce(self) -> None:
        """Send the heartbeat now, with a fresh position and landed state, so that a GCS sees
        a mode or arming change together with where it happened (not a 10 Hz period late)."""
        for mid in (
            mavlink.MAVLINK_MSG_ID_HEARTBEAT,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        ):
            self._next_due.pop(mid, None)

    def _physics(self) -> None:
        target = self.clock.now()
        c = self.copter
        lag = target - c.state.time_s
        if lag > 2.0 * self.speedup:  # more than 2 s of wall behind: let the clock slip
            lag = 2.0 * self.speedup
            self.clock.rebase(c.state.time_s + lag)
        for _ in range(int(lag / PHYSICS_DT)):
            c.step(PHYSICS_DT)
        k = c.kin
        k.drain_factor = self.params["SIM_DRAIN_FACTOR"]
        k.payload_kg = max(self.params["SIM_PAYLOAD_KG"], 0.0)
        k.pad_charging = self.params["SIM_PAD_CHARGE"] >= 1
        c.failsafe_soc = self.params["SIM_FS_SOC"]
        c.fence_enabled = self.params["FENCE_ENABLE"] >= 1
        now = time.monotonic()
        if (
            self._gcs_seen
            and self.params["FS_GCS_ENABLE"] >= 1
            and now - self._gcs_seen > self.params["FS_GCS_TIMEOUT"]
        ):
            if not self._gcs_failsafe:
                self._gcs_failsafe = True
                c.failsafe_gcs()
        else:
            self._gcs_failsafe = False
        if self._upload is not None and now - self._upload.last > 0.5:
            up = self._upload
            if up.tries >= 8:
                self._upload = None
                c.say(mavlink.MAV_SEVERITY_WARNING, "Mission upload timed out")
            else:
                up.tries += 1
                up.last = now
                self._request_item(up)

    def _poll(self, timeout: float) -> None:
        sock = self._sock
        if sock is None:
            return
        socks = [sock] + [p.sock for p in self._peers.values() if p.sock is not None]
        readable, _, _ = select.select(socks, [], [], timeout)
        for r in readable:
            if r is sock and self.kind == "tcpin":
                conn, addr = sock.accept()
                conn.setblocking(False)
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._peers[addr] = _Peer(addr, self._codec(), sock=conn)
            elif r is sock:
                for _ in range(64):
                    try:
                        data, addr = sock.recvfrom(65535)
                    except (BlockingIOError, ConnectionRefusedError):
                        break
                    peer = self._peers.get(addr)
                    if peer is None:
                        if self.kind == "udpout":
                            peer = self._peers[(self.host, self.port)]
                        else:
                            peer = self._peers[addr] = _Peer(addr, self._codec())
                    self._feed(peer, data)
            else:
                peer = next(p for p in self._peers.values() if p.sock is r)
                try:
                    data = r.recv(65536)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:
                    data = b""
                if not data:
                    r.close()
                    self._peers.pop(peer.key, None)
                    continue
                self._feed(peer, data)

    def _feed(self, peer: _Peer, data: bytes) -> None:
        peer.last_rx = time.monotonic()
        if peer.sock is None:  # a UDP datagram holds whole frames
            reset_parser(peer.mav)
        try:
            msgs = peer.mav.parse_buffer(data) or []
        except Exception:
            self.stats["bad"] += 1
            return
        with self.lock:
            for m in msgs:
                self._dispatch(peer, m)

    # --- sending ----------------------------------------------------------------------------
    def _send(self, peer: _Peer, msg: mavlink.MAVLink_message) -> None:
        buf = msg.pack(peer.mav)
        peer.mav.seq = (peer.mav.seq + 1) % 256
        try:
            if peer.sock is not None:
                peer.sock.sendall(buf)
            elif self._sock is not None:
                self._sock.sendto(buf, peer.key)
            self.stats["tx"] += 1
        except (BlockingIOError, ConnectionRefusedError):
            pass
        except OSError:
            if peer.sock is not None:
                peer.sock.close()
                self._peers.pop(peer.key, None)

    def _broadcast(self, make: Any) -> None:
        for peer in list(self._peers.values()):
            self._send(peer, make(peer.mav))

    def _streams(self) -> None:
        now = time.monotonic()
        for mid, hz in self.rates.items():
            if hz <= 0:
                continue
            due = self._next_due.get(mid, 0.0)
            if now >= due:
                self._next_due[mid] = max(due + 1.0 / hz, now) if due else now + 1.0 / hz
                self._broadcast(lambda mav, mid=mid: self._message(mav, mid))
        self._flush_texts()

    def _flush_texts(self) -> None:
        c = self.copter
        while c.texts:
            sev, text = c.texts.pop(0)
            self._broadcast(
                lambda mav, sev=sev, text=text: mav.statustext_encode(sev, text[:50].encode())
            )

    def _local_ned(self) -> tuple[float, float, float]:
        s = self.copter.state
        ox, oy, oz = self.ekf_offset
        return s.y - oy, s.x - ox, -(s.z - oz)

    def _message(self, mav: mavlink.MAVLink, mid: int) -> mavlink.MAVLink_message:
        c = self.copter
        s = c.state
        boot_ms = int(s.time_s * 1000) & 0xFFFFFFFF
        if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            base = (
                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
            )
            if s.armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            status = mavlink.MAV_STATE_ACTIVE if s.armed else mavlink.MAV_STATE_STANDBY
            if self._gcs_failsafe or c._battery_fs:
                status = mavlink.MAV_STATE_CRITICAL
            return mav.heartbeat_encode(
                mavlink.MAV_TYPE_QUADROTOR,
                mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                base,
                MODE_NUMBERS.get(s.mode, 0),
                status,
            )
        lat, lon, alt = self.frame.to_geodetic(s.x, s.y, s.z)
        volt = battery_voltage(s.soc)
        pct = round(s.soc * 100)
        current = 0.0 if not c.kin.airborne else 20.0 * c.kin.drain_factor
        if mid == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            health = SENSORS if c.ready else SENSORS & ~NOT_READY
            return mav.sys_status_encode(
                SENSORS,
                SENSORS,
                health,
                200,
                int(volt * 1000),
                int(current * 100),
                pct,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        if mid == mavlink.MAVLINK_MSG_ID_BATTERY_STATUS:
            cell = int(volt / 4 * 1000)
            cells = [cell] * 4 + [65535] * 6
            return mav.battery_status_encode(
                0,
                mavlink.MAV_BATTERY_FUNCTION_ALL,
                mavlink.MAV_BATTERY_TYPE_LIPO,
                32767,
                cells,
                int(current * 100),
                int((1 - s.soc) * self.params["BATT_CAPACITY"]),
                -1,
                pct,
                0,
                mavlink.MAV_BATTERY_CHARGE_STATE_OK,
                [0, 0, 0, 0],
                0,
                0,
            )
        hx, hy, hz = c.home
        if mid == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return mav.global_position_int_encode(
                boot_ms,
                int(lat * 1e7),
                int(lon * 1e7),
                int(alt * 1000),
                int((s.z - hz) * 1000),
                int(s.vy * 100),
                int(s.vx * 100),
                int(-s.vz * 100),
                int(s.heading_deg * 100) % 36000,
            )
        if mid == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            n, e, d = self._local_ned()
            return mav.local_position_ned_encode(boot_ms, n, e, d, s.vy, s.vx, -s.vz)
        if mid == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            yaw = math.radians(s.heading_deg)
            return mav.attitude_encode(
                boot_ms, 0.0, 0.0, yaw if yaw <= math.pi else yaw - 2 * math.pi, 0.0, 0.0, 0.0
            )
        if mid == mavlink.MAVLINK_MSG_ID_VFR_HUD:
            thr = 50 if c.kin.airborne else 0
            return mav.vfr_hud_encode(s.speed_mps, s.speed_mps, int(s.heading_deg), thr, alt, s.vz)
        if mid == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return mav.extended_sys_state_encode(
                mavlink.MAV_VTOL_STATE_UNDEFINED, LANDED_TO_MAV[s.landed]
            )
        if mid == mavlink.MAVLINK_MSG_ID_GPS_RAW_INT:
            fix = mavlink.GPS_FIX_TYPE_3D_FIX if c.ready else mavlink.GPS_FIX_TYPE_NO_FIX
            return mav.gps_raw_int_encode(
                int(s.time_s * 1e6),
                fix,
                int(lat * 1e7),
                int(lon * 1e7),
                int(alt * 1000),
                80,
                120,
                int(s.speed_mps * 100),
                int(s.heading_deg * 100) % 36000,
                12 if c.ready else 0,
            )
        if mid == mavlink.MAVLINK_MSG_ID_MISSION_CURRENT:
            return mav.mission_current_encode(self.mission_seq)
        if mid == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            hlat, hlon, halt = self.frame.to_geodetic(hx, hy, hz)
            ox, oy, oz = self.ekf_offset
            return mav.home_position_encode(
                int(hlat * 1e7),
                int(hlon * 1e7),
                int(halt * 1000),
                hy - oy,
                hx - ox,
                -(hz - oz),
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
                int(s.time_s * 1e6),
            )
        if mid == mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            olat, olon, oalt = self.frame.to_geodetic(*self.ekf_offset)
            return mav.gps_global_origin_encode(
                int(olat * 1e7), int(olon * 1e7), int(oalt * 1000), int(s.time_s * 1e6)
            )
        if mid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return mav.autopilot_version_encode(
                CAPABILITIES,
                (4 << 24) | (5 << 16) | (7 << 8) | 255,
                0,
                0,
                0,
                [0] * 8,
                [0] * 8,
                [0] * 8,
                0,
                0,
                0x5359,
                [0] * 18,
            )
        msg = f"message {mid} not streamed"
        raise KeyError(msg)

    # --- receiving --------------------------------------------------------------------------
    def _dispatch(self, peer: _Peer, m: mavlink.MAVLink_message) -> None:
        mtype = m.get_type()
        if mtype == "BAD_DATA":
            self.stats["bad"] += 1
            if "signature" in str(getattr(m, "reason", "")).lower():
                self.stats["unsigned_rejected"] += 1
            return
        self.stats["rx"] += 1
        target = getattr(m, "target_system", None)
        if target not in (None, 0, self.sysid):
            return
        if mtype == "HEARTBEAT":
            if m.type == mavlink.MAV_TYPE_GCS:
                self._gcs_seen = time.monotonic()
        elif mtype in ("COMMAND_LONG", "COMMAND_INT"):
            self.stats["commands"] += 1
            if self.silent_message_interval and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                return
            before = (self.copter.state.armed, self.copter.mode)
            result = self._command(peer, m)
            self._flush_texts()  # the reason first, as a GCS shows it with the ack
            if (self.copter.state.armed, self.copter.mode) != before:
                self._announce()
            self._send(
                peer,
                peer.mav.command_ack_encode(
                    m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()
                ),
            )
        elif mtype == "SET_MODE":
            self._set_mode_number(int(m.custom_mode))
            self._announce()
        elif mtype == "SET_POSITION_TARGET_LOCAL_NED":
            self._target_local(m)
        elif mtype == "SET_POSITION_TARGET_GLOBAL_INT":
            if m.type_mask & POSITION_IGNORE:
                self._velocity_target(m, body=False)
            else:
                x, y, z = self._global_to_local(
                    m.lat_int / 1e7, m.lon_int / 1e7, m.alt, m.coordinate_frame
                )
                self.copter.goto(x, y, z)
        elif mtype == "REQUEST_DATA_STREAM":
            ids = (
                [i for group in DATA_STREAMS.values() for i in group]
                if m.req_stream_id == mavlink.MAV_DATA_STREAM_ALL
                else list(DATA_STREAMS.get(m.req_stream_id, ()))
            )
            for i in ids:
                self.rates[i] = float(m.req_message_rate) if m.start_stop else 0.0
                self._next_due.pop(i, None)
        elif mtype == "SET_GPS_GLOBAL_ORIGIN":
            self.ekf_offset = self.frame.to_local(
                m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0
            )
            self._send(peer, self._message(peer.mav, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN))
        elif mtype in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            self._param(peer, m)
        elif mtype in (
            "MISSION_COUNT",
            "MISSION_ITEM_INT",
            "MISSION_ITEM",
            "MISSION_REQUEST_LIST",
            "MISSION_REQUEST_INT",
            "MISSION_REQUEST",
            "MISSION_CLEAR_ALL",
            "MISSION_SET_CURRENT",
            "MISSION_ACK",
        ):
            self._mission(peer, m)

    def _set_mode_number(self, number: int) -> int:
        name = COPTER_MODES.get(number)
        if name is None:
            self.copter.say(mavlink.MAV_SEVERITY_WARNING, f"Mode {number} not supported")
            return UNSUPPORTED
        if name == "AUTO":
            items = self.missions[0]
            if len(items) < 2:
                self.copter.say(
                    mavlink.MAV_SEVERITY_WARNING, "Mode change to AUTO failed: no mission"
                )
                return FAILED
            self.mission_seq = 1 if self.mission_seq < 1 else self.mission_seq
            self._auto_started = -1
        reason = self.copter.set_mode(name)
        if reason is not None:
            self.copter.say(mavlink.MAV_SEVERITY_WARNING, reason)
            return FAILED
        return ACCEPTED

    def _global_to_local(
        self, lat: float, lon: float, alt: float, frame: int
    ) -> tuple[float, float, float]:
        x, y, z_amsl = self.frame.to_local(lat, lon, alt)
        if frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
            return x, y, z_amsl
        return x, y, self.copter.home[2] + alt  # relative to home (terrain: the same here)

    def _velocity_target(self, m: Any, body: bool) -> None:
        """A velocity-only target (position bits ignored): NED (or body FRD) m/s."""
        if m.type_mask & VELOCITY_IGNORE == VELOCITY_IGNORE:
            return
        north, east, down = float(m.vx), float(m.vy), float(m.vz)
        if body:
            h = math.radians(self.copter.state.heading_deg)
            north, east = (north * math.cos(h) - east * math.sin(h),
                           north * math.sin(h) + east * math.cos(h))
        # GUID_TIMEOUT is wall seconds (a GCS streams velocity at a wall rate)
        lapse = max(self.params["GUID_TIMEOUT"], 0.1) * self.speedup
        self.copter.set_velocity(east, north, -down, for_s=lapse)

    def _target_local(self, m: Any) -> None:
        c = self.copter
        s = c.state
        if m.type_mask & POSITION_IGNORE:
            self._velocity_target(m, m.coordinate_frame in (
                mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED,
                mavlink.MAV_FRAME_BODY_FRD))
            return
        ox, oy, oz = self.ekf_offset
        if m.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED:
            c.goto(m.y + ox, m.x + oy, -m.z + oz)
        elif m.coordinate_frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED:
            c.goto(s.x + m.y, s.y + m.x, s.z - m.z)
        elif m.coordinate_frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED):
            h = math.radians(s.heading_deg)
            east = m.x * math.sin(h) + m.y * math.cos(h)
            north = m.x * math.cos(h) - m.y * math.sin(h)
            c.goto(s.x + east, s.y + north, s.z - m.z)

    def _command(self, peer: _Peer, m: Any) -> int:
        c = self.copter
        s = c.state
        cmd = int(m.command)
        p = (m.param1, m.param2, m.param3, m.param4)
        is_int = m.get_type() == "COMMAND_INT"
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] >= 0.5:
                reason = c.arm()
                if reason is not None:
                    c.say(mavlink.MAV_SEVERITY_CRITICAL, reason)
                    return TEMP_REJECTED if not c.ready else FAILED
                return ACCEPTED
            reason = c.disarm(force=int(p[1]) == FORCE_ARM)
            return ACCEPTED if reason is None else FAILED
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            alt = m.z if is_int else m.param7
            height = c.home[2] + float(alt) - s.z
            reason = c.takeoff(height) if height > 0 else "Takeoff: target below vehicle"
            if reason is not None:
                c.say(mavlink.MAV_SEVERITY_WARNING, reason)
                return FAILED
            return ACCEPTED
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            return self._set_mode_number(MODE_NUMBERS["LAND"])
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._set_mode_number(MODE_NUMBERS["RTL"])
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return UNSUPPORTED
            return self._set_mode_number(int(p[1]))
        if cmd == mavlink.MAV_CMD_MISSION_START:
            return self._set_mode_number(MODE_NUMBERS["AUTO"])
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL and self.legacy_streams:
            return UNSUPPORTED
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid, interval = int(p[0]), p[1]
            if mid not in DEFAULT_RATES_HZ and mid not in (
                mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
            ):
                return UNSUPPORTED
            if interval == 0:
                self.rates[mid] = DEFAULT_RATES_HZ.get(mid, 0.0)
            else:
                self.rates[mid] = 0.0 if interval < 0 else 1e6 / interval
            self._next_due.pop(mid, None)
            return ACCEPTED
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            try:
                self._send(peer, self._message(peer.mav, int(p[0])))
            except KeyError:
                return UNSUPPORTED
            return ACCEPTED
        if cmd in (mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,):
            self._send(peer, self._message(peer.mav, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
            return ACCEPTED
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            reason = c.set_speed(float(p[1]))
            return ACCEPTED if reason is None else DENIED
        if cmd == mavlink.MAV_CMD_DO_REPOSITION:
            if is_int:
                lat, lon, frame = m.x / 1e7, m.y / 1e7, m.frame
            else:
                lat, lon, frame = m.param5, m.param6, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
            alt = m.z if is_int else m.param7
            if s.mode != "GUIDED":
                if not int(p[1]) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
                    return DENIED
                if c.set_mode("GUIDED") is not None:
                    return FAILED
            x, y, z = self._global_to_local(lat, lon, alt, frame)
            reason = c.goto(x, y, z, speed_mps=p[0] if p[0] > 0 else None)
            if reason is not None:
                c.say(mavlink.MAV_SEVERITY_WARNING, reason)
                return DENIED
            return ACCEPTED
        if cmd == mavlink.MAV_CMD_DO_SET_HOME:
            if p[0] >= 0.5:
                c.home = (s.x, s.y, s.z)
            else:
                if is_int:
                    lat, lon, alt = m.x / 1e7, m.y / 1e7, m.z
                else:
                    lat, lon, alt = m.param5, m.param6, m.param7
                c.home = self.frame.to_local(lat, lon, alt)
            self._send(peer, self._message(peer.mav, mavlink.MAVLINK_MSG_ID_HOME_POSITION))
            return ACCEPTED
        if cmd == mavlink.MAV_CMD_BATTERY_RESET:
            if self.params["SIM_BATT_RESET"] < 1:
                return UNSUPPORTED
            pct = p[1]
            if not 0 <= pct <= 100:
                return DENIED
            c.set_battery(pct / 100.0)
            return ACCEPTED
        if cmd == mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            return UNSUPPORTED
        return UNSUPPORTED

    def _param(self, peer: _Peer, m: Any) -> None:
        names = sorted(self.params)
        mtype = m.get_type()

        def value(name: str) -> mavlink.MAVLink_message:
            return peer.mav.param_value_encode(
                name.encode(),
                float(self.params[name]),
                mavlink.MAV_PARAM_TYPE_REAL32,
                len(names),
                names.index(name),
            )

        if mtype == "PARAM_REQUEST_LIST":
            for name in names:
                self._send(peer, value(name))
            return
        pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode(errors="replace")
        pid = pid.rstrip("\x00")
        if mtype == "PARAM_REQUEST_READ":
            if m.param_index >= 0 and not pid and m.param_index < len(names):
                pid = names[m.param_index]
            if pid in self.params:
                self._send(peer, value(pid))
            return
        if pid in self.params and pid != "SIM_SPEEDUP" and math.isfinite(m.param_value):
            self.params[pid] = float(m.param_value)
            if pid == "RTL_ALT":
                self.copter.rtl_alt_m = m.param_value / 100.0
            if pid == "WPNAV_SPEED" and m.param_value > 0:
                self.copter.kin.cruise_mps = m.param_value / 100.0
        if pid in self.params:
            self._send(peer, value(pid))

    # --- mission protocol -------------------------------------------------------------------
    def _request_item(self, up: _Upload) -> None:
        peer = self._peers.get(up.peer)
        if peer is None:
            return
        self._send(peer, peer.mav.mission_request_int_encode(0, 0, len(up.items), up.mission_type))

    def _mission(self, peer: _Peer, m: Any) -> None:
        mtype = m.get_type()
        mt = int(getattr(m, "mission_type", 0))
        src = (m.get_srcSystem(), m.get_srcComponent())
        if mtype == "MISSION_COUNT":
            if mt not in self.missions:
                self._send(
                    peer, peer.mav.mission_ack_encode(*src, mavlink.MAV_MISSION_UNSUPPORTED, mt)
                )
                return
            if m.count == 0:
                self.missions[mt] = []
                self._apply(mt)
                self._send(
                    peer, peer.mav.mission_ack_encode(*src, mavlink.MAV_MISSION_ACCEPTED, mt)
                )
                return
            self._upload = _Upload(peer.key, mt, int(m.count))
            self._request_item(self._upload)
        elif mtype in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            if m.current == 2 and mt == 0:  # a GUIDED-mode "fly to here" (MAVProxy's guided)
                lat, lon = (m.x / 1e7, m.y / 1e7) if mtype == "MISSION_ITEM_INT" else (m.x, m.y)
                x, y, z = self._global_to_local(lat, lon, m.z, m.frame)
                reason = self.copter.goto(x, y, z)
                res = mavlink.MAV_MISSION_ACCEPTED if reason is None else mavlink.MAV_MISSION_ERROR
                self._send(peer, peer.mav.mission_ack_encode(*src, res, mt))
                return
            up = self._upload
            if up is None or up.mission_type != mt or m.seq != len(up.items):
                return  # a duplicate or out-of-order item: the request will be repeated
            xi, yi = (
                (m.x, m.y) if mtype == "MISSION_ITEM_INT" else (round(m.x * 1e7), round(m.y * 1e7))
            )
            up.items.append(
                WireItem(
                    m.seq,
                    m.frame,
                    m.command,
                    m.current,
                    m.autocontinue,
                    m.param1,
                    m.param2,
                    m.param3,
                    m.param4,
                    int(xi),
                    int(yi),
                    float(m.z),
                    mt,
                )
            )
            up.last = time.monotonic()
            up.tries = 0
            if len(up.items) < up.count:
                self._request_item(up)
                return
            self._upload = None
            self.missions[mt] = up.items
            result = self._apply(mt)
            self._send(peer, peer.mav.mission_ack_encode(*src, result, mt))
        elif mtype == "MISSION_REQUEST_LIST":
            items = self.missions.get(mt, [])
            self._send(peer, peer.mav.mission_count_encode(*src, len(items), mt))
        elif mtype in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            items = self.missions.get(mt, [])
            if not 0 <= m.seq < len(items):
                self._send(
                    peer,
                    peer.mav.mission_ack_encode(*src, mavlink.MAV_MISSION_INVALID_SEQUENCE, mt),
                )
                return
            it = items[m.seq]
            as_int = mtype == "MISSION_REQUEST_INT"
            encode = peer.mav.mission_item_int_encode if as_int else peer.mav.mission_item_encode
            x, y = (it.x, it.y) if as_int else (it.x / 1e7, it.y / 1e7)
            self._send(
                peer,
                encode(
                    *src, it.seq, it.frame, it.command, it.current, it.autocontinue,
                    it.param1, it.param2, it.param3, it.param4, x, y, it.z, mt,
                ),
            )
        elif mtype == "MISSION_CLEAR_ALL":
            if mt == mavlink.MAV_MISSION_TYPE_ALL:
                for k in self.missions:
                    self.missions[k] = []
                    self._apply(k)
            elif mt in self.missions:
                self.missions[mt] = []
                self._apply(mt)
            self._send(peer, peer.mav.mission_ack_encode(*src, mavlink.MAV_MISSION_ACCEPTED, mt))
        elif mtype == "MISSION_SET_CURRENT" and 0 <= m.seq < len(self.missions[0]):
            self.mission_seq = int(m.seq)
            self._auto_started = -1
            self._send(peer, peer.mav.mission_current_encode(self.mission_seq))

    def _apply(self, mission_type: int) -> int:
        """Take a newly uploaded list into use; the fence's zones into the copter."""
        if mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
            try:
                zones = fence_zones_from_items(self.missions[mission_type], self._item_xy)
            except ValueError:
                self.missions[mission_type] = []
                self.copter.set_fence_zones([])
                return mavlink.MAV_MISSION_INVALID_PARAM1
            self.copter.set_fence_zones(zones)
        elif mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            self.mission_seq = 0
            self._auto_started = -1
        return mavlink.MAV_MISSION_ACCEPTED

    def _auto_step(self) -> None:
        """Execute the AUTO mission, one item at a time (seq 0 is home, as on ArduPilot)."""
        c = self.copter
        s = c.state
        items = self.missions[0]
        if self.mission_seq < 1:
            self.mission_seq = 1
        if self.mission_seq >= len(items):
            if c.kin.airborne and self._auto_started != -2:
                self._auto_started = -2
                c.kin.brake()
                c.say(mavlink.MAV_SEVERITY_INFO, "Mission complete")
            return
        it = items[self.mission_seq]
        cmd = it.command
        if self._auto_started != self.mission_seq:
            self._auto_started = self.mission_seq
            self._auto_wait_until = -1.0
            self._broadcast(lambda mav: mav.mission_current_encode(self.mission_seq))
            if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
                tz = c.home[2] + it.z
                c.kin.set_target(s.x, s.y, max(tz, s.z + 1.0))
            elif cmd in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TIME):
                x, y, z = self._item_local(it)
                c.kin.set_target(x, y, z)
            elif cmd == mavlink.MAV_CMD_NAV_LAND:
                if it.x or it.y:
                    x, y, _ = self._item_local(it)
                    c.kin.set_target(x, y, s.z)
                else:
                    c.kin.start_landing()
            elif cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                c.set_mode("RTL")
                return
            elif cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
                c.set_speed(it.param2)
                self._reached()
                return
            else:
                self._reached()  # unsupported items are skipped, as a DO_ item would be
                return
        tgt = c.kin.target
        arrived = tgt is None or c.kin.distance_to(*tgt) < 1.0
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF and s.landed is LandedState.IN_AIR:
            self._reached()
        elif cmd in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TIME) and arrived:
            hold = it.param1
            if self._auto_wait_until < 0:
                self._auto_wait_until = s.time_s + max(hold, 0.0)
            if s.time_s >= self._auto_wait_until:
                self._reached()
        elif cmd == mavlink.MAV_CMD_NAV_LAND and arrived and s.landed is not LandedState.LANDING:
            c.kin.start_landing()

    def _item_xy(self, it: WireItem) -> tuple[float, float]:
        x, y, _ = self.frame.to_local(it.x / 1e7, it.y / 1e7, 0.0)
        return x, y

    def set_fence_zones(self, zones: Sequence[FenceZone]) -> None:
        """Load a geofence as if a GCS had uploaded it (``skyway sim mavlink --fence``): the
        copter enforces it and a GCS downloads it back over the fence protocol."""
        with self.lock:
            items: list[WireItem] = []
            for seq, (cmd, p1, x, y, floor, ceiling) in enumerate(fence_items(zones)):
                lat, lon, _ = self.frame.to_geodetic(x, y, 0.0)
                items.append(WireItem(
                    seq, mavlink.MAV_FRAME_GLOBAL, cmd, 0, 1, p1, 0.0, floor, ceiling,
                    round(lat * 1e7), round(lon * 1e7), self.origin.alt, FENCE,
                ))
            self.missions[FENCE] = items
            self.copter.set_fence_zones(zones)

    def _item_local(self, it: WireItem) -> tuple[float, float, float]:
        return self._global_to_local(it.x / 1e7, it.y / 1e7, it.z, it.frame)

    def _reached(self) -> None:
        seq = self.mission_seq
        self._broadcast(lambda mav: mav.mission_item_reached_encode(seq))
        self.mission_seq += 1

    # --- convenience for people -------------------------------------------------------------
    def run_forever(self) -> None:
        """Serve until KeyboardInterrupt (``skyway sim mavlink``)."""
        self.start()
        try:
            while self._thread is not None and self._thread.is_alive():
                time.sleep(0.2)
        finally:
            self.stop()


def _radio_status_only(mav: Any, msg_id: int) -> bool:
    return msg_id == mavlink.MAVLINK_MSG_ID_RADIO_STATUS


def iter_pads(pads: Sequence[PadSpec]) -> Iterator[str]:
    """One line per pad, for the CLI's banner."""
    for p in pads:
        yield f"{p.name or 'pad'} at ({p.x:.1f}, {p.y:.1f}, {p.z:.1f})"

