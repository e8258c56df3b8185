"""The MAVLink backend: fly an ArduCopter (SITL, a real one, or ``skyway sim mavlink``).

A reader thread owns the socket (UDP in/out or TCP with reconnect), parses with pymavlink's
MAVLink 2 codec, keeps the telemetry snapshot, sends the GCS heartbeat at 1 Hz and writes the
optional tlog; coroutines send commands and await replies through futures the thread resolves,
so the event loop never blocks. Every COMMAND_LONG waits for its COMMAND_ACK, with retries.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
import socket
import struct
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.kinematics import FenceZone, LocalFrame
from links.mavproto import (
    COPTER_MODES,
    FENCE,
    LANDED,
    MISSION,
    MODE_NUMBERS,
    MissionItem,
    Msg,
    fence_items,
    fence_zones_from_items,
    parse_endpoint,
    reset_parser,
    signing_key_from,
    signing_timestamp,
)
from links.vehicle import (
    CommandDenied,
    LandedState,
    LinkError,
    LinkLost,
    LinkTimeout,
    Telemetry,
    Vehicle,
)

if TYPE_CHECKING:
    from links.options import VehicleOptions


# Messages we ask for and their rates (Hz).
WANTED_HZ: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 5.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 4.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 2.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
}
STREAM_FALLBACK = (
    (mavlink.MAV_DATA_STREAM_POSITION, 10),
    (mavlink.MAV_DATA_STREAM_EXTRA1, 10),
    (mavlink.MAV_DATA_STREAM_EXTRA2, 4),
    (mavlink.MAV_DATA_STREAM_EXTRA3, 4),
    (mavlink.MAV_DATA_STREAM_EXTENDED_STATUS, 2),
)
POS_ONLY = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
RESULT_NAMES = {v.name: k for k, v in mavlink.enums["MAV_RESULT"].items()}
ACK_TIMEOUT_S = 1.0
RETRIES = 3
MIN_WAIT_WALL_S = 2.5  # state confirmed by a 1 Hz heartbeat needs this long at least


@dataclass
class _Waiter:
    pred: Callable[[Msg], bool]
    fut: asyncio.Future[Msg]
    loop: asyncio.AbstractEventLoop


class _Link:
    """The socket side, run by the reader thread: UDP in/out, TCP client with reconnect."""

    def __init__(self, conn: str) -> None:
        self.kind, self.host, self.port = parse_endpoint(conn)
        self.sock: socket.socket | None = None
        self.listener: socket.socket | None = None
        self.peer: tuple[str, int] | None = None
        self.next_try = 0.0
        if self.kind in ("udpin", "udpout"):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            if self.kind == "udpin":
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind((self.host, self.port))
            else:
                self.peer = (self.host, self.port)
            s.setblocking(False)
            self.sock = s
        elif self.kind == "tcpin":
            ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            ls.bind((self.host, self.port))
            ls.listen(1)
            ls.setblocking(False)
            self.listener = ls

    @property
    def stream(self) -> bool:
        return self.kind in ("tcp", "tcpin")

    def ensure(self) -> bool:
        """Have a usable socket (connecting or accepting a TCP one); False when none yet."""
        if self.sock is not None:
            return True
        now = time.monotonic()
        if self.kind == "tcpin" and self.listener is not None:
            try:
                conn, _ = self.listener.accept()
            except (BlockingIOError, OSError):
                return False
            conn.setblocking(False)
            self.sock = conn
            return True
        if now < self.next_try:
            return False
        self.next_try = now + 0.25
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.settimeout(0.2)
        try:
            s.connect((self.host, self.port))
        except OSError:
            s.close()
            return False
        s.setblocking(False)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock = s
        return True

    def drop(self) -> None:
        """Forget a dead TCP socket; the next ``ensure`` reconnects."""
        if self.stream and self.sock is not None:
            self.sock.close()
            self.sock = None

    def recv(self) -> bytes:
        """Whatever arrived (b"" for nothing); drops a TCP socket that closed."""
        if self.sock is None:
            return b""
        try:
            if self.stream:
                data = self.sock.recv(65536)
                if not data:
                    self.drop()
                return data
            data, addr = self.sock.recvfrom(65535)
            if self.kind == "udpin":
                self.peer = addr
            return data
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            self.drop()
            return b""

    def send(self, buf: bytes) -> None:
        """Send, dropping the packet when there is no peer or socket yet."""
        if self.sock is None:
            return
        try:
            if self.stream:
                self.sock.sendall(buf)
            elif self.peer is not None:
                self.sock.sendto(buf, self.peer)
        except (BlockingIOError, ConnectionRefusedError):
            pass
        except OSError:
            self.drop()

    def fileno(self) -> socket.socket | None:
        return self.sock if self.sock is not None else self.listener

    def close(self) -> None:
        for s in (self.sock, self.listener):
            if s is not None:
                s.close()
        self.sock = self.listener = None


class MavlinkVehicle(Vehicle):
    """A vehicle over MAVLink 2 (pymavlink codec), ArduPilot-style GUIDED offboard control."""

    def __init__(self, conn_str: str, opts: VehicleOptions) -> None:
        self.url = f"mavlink:{conn_str}"
        self.conn_str = conn_str
        self.opts = opts
        parse_endpoint(conn_str)  # fail early, naming the URL
        self.frame = LocalFrame(opts.origin)
        self.mav = mavlink.MAVLink(
            None, srcSystem=255, srcComponent=mavlink.MAV_COMP_ID_MISSIONPLANNER
        )
        self.mav.robust_parsing = True
        if opts.signing_key is not None:
            try:
                key = signing_key_from(Path(opts.signing_key).read_bytes())
            except OSError as exc:
                raise LinkError(
                    self.url, "signing", f"cannot read key {opts.signing_key}: {exc}"
                ) from exc
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = signing_timestamp()
            require = opts.require_signing
            self.mav.signing.allow_unsigned_callback = lambda _m, _i: not require
        self.target_system = 0
        self.target_component = 0
        self.autopilot: int | None = None
        self.vehicle_type: int | None = None
        self.stats = {"rx": 0, "bad": 0, "tx": 0}
        self._link: _Link | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._waiters: list[_Waiter] = []
        self._last_hb = 0.0
        self._was_ok = False
        self._tlog: IO[bytes] | None = None
        self._state: dict[str, Any] = {
            "time_s": 0.0,
            "lat": opts.origin.lat,
            "lon": opts.origin.lon,
            "alt": opts.origin.alt,
            "rel_alt": 0.0,
            "heading": 0.0,
            "speed": 0.0,
            "soc": 0.0,
            "voltage": 0.0,
            "armed": False,
            "mode": "UNKNOWN",
            "landed": LandedState.UNDEFINED,
            "gps_ok": False,
            "ekf_ok": False,
            "home": None,
            "origin_ok": False,
        }
        self._snap: Telemetry | None = None
        self._sim_params: dict[str, float] = {}
        self._speed_mps: float | None = None

    # --- the reader thread ------------------------------------------------------------------
    def _start_thread(self) -> None:
        self._link = _Link(self.conn_str)
        if self.opts.tlog is not None:
            self._tlog = Path(self.opts.tlog).open("ab")  # noqa: SIM115 - closed in close()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"skyway-{self.url}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import select

        link = self._link
        assert link is not None
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 1.0
                self._send(
                    self.mav.heartbeat_encode(
                        mavlink.MAV_TYPE_GCS,
                        mavlink.MAV_AUTOPILOT_INVALID,
                        0,
                        0,
                        mavlink.MAV_STATE_ACTIVE,
                    )
                )
            ok = self.link_ok
            if self._was_ok and not ok:
                link.drop()  # TCP: reconnect; UDP: keep listening
                self._forget_readiness()
            self._was_ok = ok
            if not link.ensure():
                self._stop.wait(0.05)
                continue
            fd = link.fileno()
            if fd is None:
                self._stop.wait(0.05)
                continue
            try:
                readable, _, _ = select.select([fd], [], [], 0.05)
            except (OSError, ValueError):
                link.drop()
                continue
            if readable:
                self.feed(link.recv(), datagram=not link.stream)

    def _forget_readiness(self) -> None:
        """After a link loss the vehicle may come back rebooted: readiness and the EKF origin
        are unknown until its SYS_STATUS and GPS_GLOBAL_ORIGIN say so again."""
        st = self._state
        st["gps_ok"] = st["ekf_ok"] = st["origin_ok"] = False
        if self._snap is not None:
            self._snapshot()

    def feed(self, data: bytes, *, datagram: bool = False) -> int:
        """Parse received bytes and act on each message; returns how many parsed (public for
        the fuzz tests and the throughput benchmark). A UDP ``datagram`` holds whole frames,
        so a partial frame left by earlier garbage is dropped first."""
        if not data:
            return 0
        if datagram:
            reset_parser(self.mav)
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:
            self.stats["bad"] += 1
            return 0
        n = 0
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.stats["bad"] += 1
                continue
            n += 1
            self.stats["rx"] += 1
            if self._tlog is not None:
                self._write_tlog(m.get_msgbuf())
            try:
                self._handle(m)
            except (AttributeError, TypeError, ValueError, KeyError, OverflowError):
                self.stats["bad"] += 1
        return n

    def _write_tlog(self, buf: bytes | bytearray) -> None:
        if self._tlog is not None:
            self._tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + bytes(buf))

    def _send(self, msg: Msg) -> None:
        with self._lock:
            buf = msg.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
            self.stats["tx"] += 1
            if self._link is not None:
                self._link.send(buf)
            if self._tlog is not None:
                self._write_tlog(buf)

    def _handle(self, m: Msg) -> None:
        t = m.get_type()
        st = self._state
        src = m.get_srcSystem()
        if t == "HEARTBEAT":
            if m.type == mavlink.MAV_TYPE_GCS or m.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                return
            if self.target_system == 0:
                self.target_system, self.target_component = src, m.get_srcComponent()
            if src != self.target_system:
                return
            returning = not self.link_ok and self._last_hb > 0
            self._last_hb = time.monotonic()
            self.autopilot, self.vehicle_type = m.autopilot, m.type
            st["armed"] = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            st["mode"] = COPTER_MODES.get(m.custom_mode, f"MODE{m.custom_mode}")
            if returning:
                self._configure_nowait()
            self._snapshot()
        elif self.target_system and src != self.target_system:
            return
        elif t == "GLOBAL_POSITION_INT":
            st["time_s"] = m.time_boot_ms / 1000.0
            st["lat"], st["lon"], st["alt"] = m.lat / 1e7, m.lon / 1e7, m.alt / 1000.0
            st["rel_alt"] = m.relative_alt / 1000.0
            st["speed"] = math.hypot(m.vx, m.vy) / 100.0
            if m.hdg != 65535:
                st["heading"] = m.hdg / 100.0
            self._snapshot()
        elif t == "SYS_STATUS":
            if m.voltage_battery != 65535:
                st["voltage"] = m.voltage_battery / 1000.0
            if m.battery_remaining >= 0:
                st["soc"] = m.battery_remaining / 100.0
            ok = m.onboard_control_sensors_health
            st["gps_ok"] = bool(ok & mavlink.MAV_SYS_STATUS_SENSOR_GPS)
            st["ekf_ok"] = bool(ok & mavlink.MAV_SYS_STATUS_AHRS)
        elif t == "BATTERY_STATUS":
            if m.battery_remaining >= 0:
                st["soc"] = m.battery_remaining / 100.0
        elif t == "GPS_RAW_INT":
            st["gps_ok"] = st["gps_ok"] and m.fix_type >= 3
        elif t == "EXTENDED_SYS_STATE":
            st["landed"] = LANDED.get(m.landed_state, LandedState.UNDEFINED)
            self._snapshot()
        elif t == "HOME_POSITION":
            st["home"] = self.frame.to_local(
                m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0
            )
        elif t == "GPS_GLOBAL_ORIGIN":
            x, y, z = self.frame.to_local(m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0)
            st["origin_ok"] = math.hypot(x, y) < 0.5 and abs(z) < 0.5
        elif t == "STATUSTEXT":
            st["last_text"] = m.text
            st["last_text_at"] = time.monotonic()
        self._resolve(m)

    def _resolve(self, m: Msg) -> None:
        if not self._waiters:
            return
        with self._lock:
            hits = [w for w in self._waiters if _safe(w.pred, m)]
            for w in hits:
                self._waiters.remove(w)
        for w in hits:
            w.loop.call_soon_threadsafe(_set_result, w.fut, m)

    def _snapshot(self) -> None:
        st = self._state
        x, y, z = self.frame.to_local(st["lat"], st["lon"], st["alt"])
        self._snap = Telemetry(
            time_s=st["time_s"],
            x=x,
            y=y,
            z=z,
            lat=st["lat"],
            lon=st["lon"],
            alt=st["alt"],
            heading_deg=st["heading"],
            speed_mps=st["speed"],
            soc=st["soc"],
            voltage=st["voltage"],
            armed=st["armed"],
            mode=st["mode"],
            landed=st["landed"],
            gps_ok=st["gps_ok"],
            ekf_ok=st["ekf_ok"],
            heartbeat_age_s=0.0,
            link_ok=True,
        )

    # --- link health ------------------------------------------------------------------------
    @property
    def heartbeat_age_s(self) -> float:
        """Seconds since the vehicle's last heartbeat (inf before the first)."""
        return time.monotonic() - self._last_hb if self._last_hb else math.inf

    @property
    def link_ok(self) -> bool:
        """A heartbeat within ``opts.heartbeat_timeout_s``."""
        return self.heartbeat_age_s <= self.opts.heartbeat_timeout_s

    @property
    def telemetry(self) -> Telemetry | None:
        """The latest position snapshot with the link's health now."""
        snap = self._snap
        if snap is None:
            return None
        age = self.heartbeat_age_s
        if age <= self.opts.heartbeat_timeout_s:
            return dataclasses.replace(snap, heartbeat_age_s=age, link_ok=True)
        # silent vehicle: its readiness is unknown until it speaks again (it may have rebooted)
        return dataclasses.replace(
            snap, heartbeat_age_s=age, link_ok=False, gps_ok=False, ekf_ok=False
        )

    def _check_link(self, command: str) -> None:
        if self._thread is None:
            raise LinkError(self.url, command, "not connected")
        if not self.link_ok:
            raise LinkLost(self.url, command, f"no heartbeat for {self.heartbeat_age_s:.1f} s")

    # --- request/response -------------------------------------------------------------------
    def _expect(self, pred: Callable[[Msg], bool]) -> asyncio.Future[Msg]:
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[Msg] = loop.create_future()
        with self._lock:
            self._waiters.append(_Waiter(pred, fut, loop))
        return fut

    def _forget(self, fut: asyncio.Future[Msg]) -> None:
        with self._lock:
            self._waiters = [w for w in self._waiters if w.fut is not fut]

    async def _await(self, fut: asyncio.Future[Msg], timeout: float) -> Msg | None:
        try:
            return await asyncio.wait_for(fut, timeout)
        except TimeoutError:
            self._forget(fut)
            return None

    async def command(
        self,
        command: int,
        *params: float,
        name: str = "",
        retries: int = RETRIES,
        timeout_s: float = ACK_TIMEOUT_S,
        effect: Callable[[], bool] | None = None,
    ) -> int:
        """Send COMMAND_LONG and wait for its COMMAND_ACK; raise CommandDenied unless accepted.

        ``effect`` says whether the command has visibly taken effect (armed, in the mode,
        climbing). When an ack is lost the command may have run: a retry of a take-off would
        then be refused ("already flying"), so before each retry, and when a retry is refused,
        the effect seen in telemetry counts as the acceptance.
        """
        label = name or mavlink.enums["MAV_CMD"][command].name
        self._check_link(label)
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        for confirmation in range(retries + 1):
            if confirmation and effect is not None and effect():
                return int(mavlink.MAV_RESULT_ACCEPTED)  # the ack was lost, the command ran
            fut = self._expect(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command)
            self._send(
                self.mav.command_long_encode(
                    self.target_system, self.target_component, command, confirmation, *p
                )
            )
            ack = await self._await(fut, timeout_s)
            while ack is not None and ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                fut = self._expect(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command)
                ack = await self._await(fut, timeout_s * 5)
            if ack is None:
                if not self.link_ok:
                    raise LinkLost(self.url, label, "link lost waiting for COMMAND_ACK")
                continue
            if ack.result != mavlink.MAV_RESULT_ACCEPTED:
                if confirmation and effect is not None and effect():
                    return int(mavlink.MAV_RESULT_ACCEPTED)  # refused as done already
                rname = (
                    mavlink.enums["MAV_RESULT"][ack.result].name
                    if ack.result in mavlink.enums["MAV_RESULT"]
                    else str(ack.result)
                )
                sent = self._state.get("last_text_at", 0.0)
                fresh = time.monotonic() - sent < 0.5
                text = f"{rname}: {self._state['last_text']}" if fresh else rname
                raise CommandDenied(self.url, label, f"refused: {text}", int(ack.result))
            return int(ack.result)
        raise LinkTimeout(self.url, label, f"no COMMAND_ACK after {retries + 1} tries")

    async def _wait_until(
        self,
        command: str,
        done: Callable[[], bool],
        budget_s: float,
        *,
        abort_modes: frozenset[str] = frozenset(),
        wall_s: float | None = None,
    ) -> None:
        """Poll telemetry until ``done()``; budget in vehicle seconds (the simulator's clock)."""
        t0 = self._state["time_s"]
        w0 = time.monotonic()
        while not done():
            self._check_link(command)
            if self._state["mode"] in abort_modes:
                raise LinkError(
                    self.url, command, f"interrupted: mode changed to {self._state['mode']}"
                )
            elapsed = self._state["time_s"] - t0
            wall = time.monotonic() - w0
            # Vehicle seconds (a simulator runs fast), but never less than the heartbeat period.
            if (elapsed > budget_s and wall > MIN_WAIT_WALL_S) or (
                wall_s is not None and wall > wall_s
            ):
                raise LinkTimeout(self.url, command, f"not done after {budget_s:.0f} s")
            await asyncio.sleep(0.02)

    # --- Vehicle ----------------------------------------------------------------------------
    async def connect(self, timeout_s: float = 10.0) -> None:
        """Open the link, meet the autopilot, set rates, origin and home, wait until ready."""
        if self._thread is None:
            self._start_thread()
        deadline = time.monotonic() + timeout_s
        while self._last_hb == 0.0:
            if time.monotonic() > deadline:
                raise LinkTimeout(self.url, "connect", f"no heartbeat within {timeout_s:g} s")
            await asyncio.sleep(0.02)
        await self._set_rates()
        self._send_origin()
        with contextlib.suppress(CommandDenied, LinkTimeout):
            await self.command(mavlink.MAV_CMD_DO_SET_HOME, 1, name="set_home")
        await self.wait_ready(max(deadline - time.monotonic(), 0.0), command="connect")

    async def wait_ready(self, timeout_s: float = 10.0, *, command: str = "wait_ready") -> None:
        """Wait until the vehicle reports GPS and EKF healthy (after connect or a reconnect,
        when a rebooted autopilot refuses to arm until its EKF has settled)."""
        deadline = time.monotonic() + timeout_s
        while not (self._state["gps_ok"] and self._state["ekf_ok"] and self._snap is not None):
            if time.monotonic() > deadline:
                raise LinkTimeout(self.url, command, "vehicle not ready (GPS/EKF) in time")
            await asyncio.sleep(0.05)

    async def _set_rates(self) -> None:
        """SET_MESSAGE_INTERVAL for each message; REQUEST_DATA_STREAM if that is refused."""
        fallback = False
        for mid, hz in WANTED_HZ.items():
            try:
                await self.command(
                    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                    mid,
                    1e6 / hz,
                    name="set_message_interval",
                    retries=1,
                    timeout_s=0.5,
                )
            except CommandDenied:
                fallback = True  # this message refused; the others may still be accepted
            except LinkTimeout:
                fallback = True  # ignored outright: no point waiting out every message
                break
        if fallback:
            self._request_streams()

    def _request_streams(self) -> None:
        for stream, hz in STREAM_FALLBACK:
            self._send(
                self.mav.request_data_stream_encode(
                    self.target_system, self.target_component, stream, hz, 1
                )
            )

    def _send_origin(self) -> None:
        o = self.opts.origin
        self._send(
            self.mav.set_gps_global_origin_encode(
                self.target_system,
                int(o.lat * 1e7),
                int(o.lon * 1e7),
                int(o.alt * 1000),
                int(time.time() * 1e6),
            )
        )

    def _configure_nowait(self) -> None:
        """After the vehicle comes back: ask for streams and the origin again (no waiting)."""
        for mid, hz in WANTED_HZ.items():
            self._send(
                self.mav.command_long_encode(
                    self.target_system,
                    self.target_component,
                    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                    0,
                    mid,
                    1e6 / hz,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            )
        self._send_origin()

    async def close(self) -> None:
        """Stop the reader thread, close the socket and the tlog."""
        self._stop.set()
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join, 2.0)
            self._thread = None
        if self._link is not None:
            self._link.close()
            self._link = None
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None

    async def set_mode(self, mode: str) -> None:
        """Switch to an ArduCopter mode by name (DO_SET_MODE, acknowledged)."""
        if self._state["mode"] == mode:
            return
        await self.command(
            mavlink.MAV_CMD_DO_SET_MODE,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            MODE_NUMBERS[mode],
            name=f"set_mode {mode}",
            effect=lambda: self._state["mode"] == mode,
        )

    async def arm(self) -> None:
        """GUIDED, then arm (ArduPilot's pre-arm checks may refuse it)."""
        await self.set_mode("GUIDED")
        await self.command(
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, name="arm",
            effect=lambda: bool(self._state["armed"]),
        )
        await self._wait_until("arm", lambda: bool(self._state["armed"]), 30.0)

    async def disarm(self) -> None:
        """Disarm on the ground."""
        await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, name="disarm")

    async def takeoff(self, height_m: float) -> None:
        """NAV_TAKEOFF in GUIDED to ``height_m`` above where the vehicle stands."""
        await self.set_mode("GUIDED")
        t = self.telemetry
        z0 = t.z if t is not None else 0.0
        rel0 = self._state["rel_alt"]
        def climbing() -> bool:
            return self._state["armed"] and (
                self._state["landed"] in (LandedState.TAKEOFF, LandedState.IN_AIR)
                or self._state["rel_alt"] > rel0 + 0.5
            )

        await self.command(
            mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, rel0 + height_m, name="takeoff",
            effect=climbing,
        )
        target = z0 + height_m
        budget = 60.0 + 5.0 * height_m
        await self._wait_until(
            "takeoff",
            lambda: (t2 := self.telemetry) is not None and t2.z >= target - 0.3,
            budget,
            abort_modes=frozenset({"LAND", "RTL", "BRAKE"}),
        )

    async def set_speed(self, speed_mps: float) -> None:
        """MAV_CMD_DO_CHANGE_SPEED (ground speed)."""
        await self.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, speed_mps, -1, name="change_speed")
        self._speed_mps = speed_mps

    def _send_target(self, x: float, y: float, z: float) -> None:
        if self._state["origin_ok"]:
            self._send(
                self.mav.set_position_target_local_ned_encode(
                    int(self._state["time_s"] * 1000) & 0xFFFFFFFF,
                    self.target_system,
                    self.target_component,
                    mavlink.MAV_FRAME_LOCAL_NED,
                    POS_ONLY,
                    y,
                    x,
                    -z,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            )
        else:
            lat, lon, alt = self.frame.to_geodetic(x, y, z)
            self._send(
                self.mav.set_position_target_global_int_encode(
                    int(self._state["time_s"] * 1000) & 0xFFFFFFFF,
                    self.target_system,
                    self.target_component,
                    mavlink.MAV_FRAME_GLOBAL_INT,
                    POS_ONLY,
                    int(lat * 1e7),
                    int(lon * 1e7),
                    alt,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            )

    async def goto(
        self,
        x: float,
        y: float,
        z: float,
        *,
        speed_mps: float | None = None,
        tolerance_m: float = 1.0,
    ) -> None:
        """Fly to local ENU (x, y, z) with GUIDED position targets; returns within tolerance."""
        self._check_link("goto")
        await self.set_mode("GUIDED")
        if speed_mps is not None and speed_mps != self._speed_mps:
            await self.set_speed(speed_mps)
        t = self.telemetry
        dist = math.dist((t.x, t.y, t.z), (x, y, z)) if t is not None else 0.0
        speed = speed_mps or self._speed_mps or 2.0
        budget = 60.0 + 3.0 * dist / max(min(speed, 2.0), 0.5)
        self._send_target(x, y, z)
        last_sent = [time.monotonic()]

        def arrived() -> bool:
            if time.monotonic() - last_sent[0] > 1.0:
                last_sent[0] = time.monotonic()
                self._send_target(x, y, z)
            t2 = self.telemetry
            return t2 is not None and math.dist((t2.x, t2.y, t2.z), (x, y, z)) <= tolerance_m

        await self._wait_until(
            "goto", arrived, budget, abort_modes=frozenset({"LAND", "RTL", "BRAKE", "LOITER"})
        )

    async def land(self) -> None:
        """NAV_LAND here; returns on the ground (and disarmed, as ArduCopter auto-disarms)."""
        await self.command(
            mavlink.MAV_CMD_NAV_LAND, name="land", effect=lambda: self._state["mode"] == "LAND"
        )
        t = self.telemetry
        budget = 120.0 + 3.0 * (t.z if t is not None else 0.0)
        await self._wait_until(
            "land", lambda: self._state["landed"] is LandedState.ON_GROUND, budget
        )
        with contextlib.suppress(LinkTimeout):
            await self._wait_until("land", lambda: not self._state["armed"], 1e9, wall_s=3.0)
        self._snapshot()

    async def return_home(self) -> None:
        """RTL; returns once accepted."""
        await self.command(
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, name="return_home",
            effect=lambda: self._state["mode"] == "RTL",
        )

    async def hold(self) -> None:
        """LOITER: brake and hover in place."""
        await self.set_mode("LOITER")

    async def set_battery(self, soc: float) -> bool:
        """MAV_CMD_BATTERY_RESET to ``soc``; True when the vehicle accepted it."""
        try:
            await self.command(
                mavlink.MAV_CMD_BATTERY_RESET, 0xFF, round(soc * 100), name="battery_reset"
            )
        except CommandDenied:
            return False
        return True

    def _send_param_set(self, name: str, value: float) -> None:
        self._send(
            self.mav.param_set_encode(
                self.target_system,
                self.target_component,
                name.encode(),
                float(value),
                mavlink.MAV_PARAM_TYPE_REAL32,
            )
        )

    def _param_nowait(self, name: str, value: float) -> None:
        self._sim_params[name] = float(value)
        if self._thread is not None:
            self._send_param_set(name, value)

    @property
    def drain_factor(self) -> float:
        """The loopback simulator's SIM_DRAIN_FACTOR (headwind injection); setting it sends
        PARAM_SET without waiting (``set_param`` waits). A real autopilot ignores it."""
        return self._sim_params.get("SIM_DRAIN_FACTOR", 1.0)

    @drain_factor.setter
    def drain_factor(self, value: float) -> None:
        self._param_nowait("SIM_DRAIN_FACTOR", value)

    @property
    def payload_kg(self) -> float:
        """The loopback simulator's SIM_PAYLOAD_KG (drain grows with mass**1.5)."""
        return self._sim_params.get("SIM_PAYLOAD_KG", 0.0)

    @payload_kg.setter
    def payload_kg(self, value: float) -> None:
        self._param_nowait("SIM_PAYLOAD_KG", value)

    async def set_param(self, name: str, value: float, *, timeout_s: float = 1.0) -> float:
        """PARAM_SET, confirmed by the vehicle's PARAM_VALUE echo; returns the value it took.

        The simulator's ``SIM_DRAIN_FACTOR`` (headwind) and ``SIM_PAYLOAD_KG`` are set this way.
        """
        label = f"set_param {name}"
        self._check_link(label)
        for _ in range(RETRIES + 1):
            fut = self._expect(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name)
            self._send_param_set(name, value)
            echo = await self._await(fut, timeout_s)
            if echo is not None:
                if not math.isclose(echo.param_value, value, rel_tol=1e-6, abs_tol=1e-6):
                    raise CommandDenied(self.url, label, f"vehicle kept {echo.param_value}", -1)
                return float(echo.param_value)
        raise LinkTimeout(self.url, label, "no PARAM_VALUE echo")

    # --- mission and fence ------------------------------------------------------------------
    def _wire(
        self,
        seq: int,
        frame: int,
        command: int,
        x: float,
        y: float,
        z: float,
        params: Sequence[float],
        mission_type: int,
    ) -> Msg:
        lat, lon, alt = self.frame.to_geodetic(x, y, z)
        return self.mav.mission_item_int_encode(
            self.target_system,
            self.target_component,
            seq,
            frame,
            command,
            0,
            1,
            *params,
            round(lat * 1e7),
            round(lon * 1e7),
            alt,
            mission_type,
        )

    async def _upload(self, msgs: list[Msg], mission_type: int, label: str) -> None:
        self._check_link(label)

        def for_us(m: Msg) -> bool:
            return (
                m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
                and getattr(m, "mission_type", 0) == mission_type
            )

        fut = self._expect(for_us)
        self._send(
            self.mav.mission_count_encode(
                self.target_system, self.target_component, len(msgs), mission_type
            )
        )
        tries = 0
        while True:
            m = await self._await(fut, 1.5)
            if m is None:
                tries += 1
                if tries > RETRIES:
                    raise LinkTimeout(self.url, label, "vehicle stopped asking for items")
                self._check_link(label)
                fut = self._expect(for_us)
                self._send(
                    self.mav.mission_count_encode(
                        self.target_system, self.target_component, len(msgs), mission_type
                    )
                )
                continue
            if m.get_type() == "MISSION_ACK":
                if m.type != mavlink.MAV_MISSION_ACCEPTED:
                    rname = mavlink.enums["MAV_MISSION_RESULT"][m.type].name
                    raise CommandDenied(self.url, label, f"refused: {rname}", int(m.type))
                return
            fut = self._expect(for_us)
            if 0 <= m.seq < len(msgs):
                self._send(msgs[m.seq])

    async def _download(self, mission_type: int, label: str) -> list[Msg]:
        self._check_link(label)
        count_msg: Msg | None = None
        for _ in range(RETRIES + 1):
            fut = self._expect(
                lambda m: (
                    m.get_type() == "MISSION_COUNT"
                    and getattr(m, "mission_type", 0) == mission_type
                )
            )
            self._send(
                self.mav.mission_request_list_encode(
                    self.target_system, self.target_component, mission_type
                )
            )
            count_msg = await self._await(fut, 1.5)
            if count_msg is not None:
                break
        if count_msg is None:
            raise LinkTimeout(self.url, label, "no MISSION_COUNT")
        items: list[Msg] = []
        for seq in range(count_msg.count):
            got: Msg | None = None
            for _ in range(RETRIES + 1):
                fut = self._expect(_item_matcher(seq, mission_type))
                self._send(
                    self.mav.mission_request_int_encode(
                        self.target_system, self.target_component, seq, mission_type
                    )
                )
                got = await self._await(fut, 1.5)
                if got is not None:
                    break
            if got is None:
                raise LinkTimeout(self.url, label, f"no item {seq}")
            items.append(got)
        self._send(
            self.mav.mission_ack_encode(
                self.target_system,
                self.target_component,
                mavlink.MAV_MISSION_ACCEPTED,
                mission_type,
            )
        )
        return items

    async def upload_mission(self, items: Sequence[MissionItem]) -> None:
        """Upload a mission (seq 0 is home, as ArduPilot expects), with retries."""
        home = self._state["home"] or (0.0, 0.0, 0.0)
        msgs = [
            self._wire(
                0,
                mavlink.MAV_FRAME_GLOBAL,
                mavlink.MAV_CMD_NAV_WAYPOINT,
                home[0],
                home[1],
                home[2],
                (0, 0, 0, 0),
                MISSION,
            )
        ]
        for i, it in enumerate(items, start=1):
            msgs.append(
                self._wire(
                    i,
                    mavlink.MAV_FRAME_GLOBAL,
                    it.command,
                    it.x,
                    it.y,
                    it.z,
                    (it.param1, it.param2, it.param3, it.param4),
                    MISSION,
                )
            )
        await self._upload(msgs, MISSION, "upload_mission")

    async def download_mission(self) -> list[MissionItem]:
        """The vehicle's mission without the home item, in the local frame."""
        out: list[MissionItem] = []
        for m in (await self._download(MISSION, "download_mission"))[1:]:
            x, y, z = self._item_local(m)
            out.append(MissionItem(m.command, x, y, z, m.param1, m.param2, m.param3, m.param4))
        return out

    def _item_local(self, m: Msg) -> tuple[float, float, float]:
        x, y, z = self.frame.to_local(m.x / 1e7, m.y / 1e7, m.z)
        if m.frame in (
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        ):
            home = self._state["home"] or (0.0, 0.0, 0.0)
            z = home[2] + m.z
        return x, y, z

    async def upload_fence(
        self, polygons_local: Sequence[Sequence[tuple[float, float]]], *,
        bands: Sequence[tuple[float, float]] | None = None, zones: Sequence[FenceZone] = (),
    ) -> None:
        """Upload no-fly polygons as FENCE_POLYGON_VERTEX_EXCLUSION items, then ``zones``
        (inclusion polygons, circles). ``bands[i]`` = (floor, ceiling) metres (local z) closes
        polygon i only in that band; it travels in the items' reserved param3/param4, which the
        loopback simulator enforces and ArduPilot ignores (its fence is 2D: leave banded zones
        out for it, or they close the sky above them)."""
        if bands is not None and len(bands) != len(polygons_local):
            msg = f"{len(bands)} fence bands for {len(polygons_local)} polygons"
            raise ValueError(msg)
        all_zones: list[FenceZone] = []
        for i, ring in enumerate(polygons_local):
            pts = [(float(x), float(y)) for x, y in ring]
            if len(pts) > 1 and pts[0] == pts[-1]:
                pts = pts[:-1]
            floor, ceiling = bands[i] if bands is not None else (0.0, math.inf)
            all_zones.append(FenceZone(tuple(pts), floor=floor, ceiling=ceiling))
        all_zones.extend(zones)
        msgs = [
            self._wire(seq, mavlink.MAV_FRAME_GLOBAL, cmd, x, y, 0.0, (p1, 0, p3, p4), FENCE)
            for seq, (cmd, p1, x, y, p3, p4) in enumerate(fence_items(all_zones))
        ]
        await self._upload(msgs, FENCE, "upload_fence")

    async def download_fence(self) -> list[list[tuple[float, float]]]:
        """The vehicle's exclusion polygons, in the local frame."""
        return [
            list(z.ring)
            for z in await self.download_fence_zones()
            if z.centre is None and not z.inclusion
        ]

    async def download_fence_zones(self) -> list[FenceZone]:
        """Every zone of the vehicle's fence, with its altitude band, in the local frame."""
        items = await self._download(FENCE, "download_fence")
        try:
            return fence_zones_from_items(
                items, lambda m: self.frame.to_local(m.x / 1e7, m.y / 1e7, 0.0)[:2]
            )
        except ValueError as exc:
            raise LinkError(self.url, "download_fence", str(exc)) from exc


def _item_matcher(seq: int, mission_type: int) -> Callable[[Msg], bool]:
    def match(m: Msg) -> bool:
        return bool(
            m.get_type() == "MISSION_ITEM_INT"
            and m.seq == seq
            and getattr(m, "mission_type", 0) == mission_type
        )

    return match


def _safe(pred: Callable[[Msg], bool], m: Msg) -> bool:
    try:
        return bool(pred(m))
    except (AttributeError, TypeError, ValueError):
        return False


def _set_result(fut: asyncio.Future[Msg], m: Msg) -> None:
    if not fut.done():
        fut.set_result(m)


