"""The loopback MAVLink vehicle simulator: an ArduCopter-like autopilot on 127.0.0.1.

A vehicle, not a mock: it flies ``links.copter.Copter`` (the same physics and energy model
as the ``sim`` backend) and speaks MAVLink 2 through pymavlink's codec over its own UDP or TCP
sockets, for the subset of ArduCopter that a ground station uses, made to behave as ArduCopter
SITL does (``links.mavsim_autopilot``): home at 584 m AMSL unless told otherwise, an EKF origin
where it boots, a start-up sequence, no telemetry until asked, auto-disarm, the GCS failsafe.

The jobs live in their own modules: the transport (``mavsim_link``), the autopilot's behaviour
(``mavsim_autopilot``), telemetry encoders (``mavsim_telemetry``), commands
(``mavsim_commands``), GUIDED targets (``mavsim_guided``) and the mission and fence protocol with
AUTO (``mavsim_mission``). A Skyway extension carries a no-fly zone's floor and ceiling
(``docs/links.md``) in the fence items' reserved param3/param4, which ArduPilot ignores.

The autopilot's clock (``time_boot_ms``, the boot, DISARM_DELAY, FS_GCS_TIMEOUT, loiter times
and, as on SITL, the stream rates) runs ``speedup`` times faster than the wall clock.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.frames import FenceZone, LocalFrame
from links.kinematics import PHYSICS_DT
from links.mavsim_autopilot import SITL_HOME, Autopilot, SimCopter
from links.mavsim_commands import read_command, run_command, set_mode_number
from links.mavsim_guided import target_global, target_local
from links.mavsim_link import Peer, Transport
from links.mavsim_mission import MissionServer, WireItem
from links.mavsim_telemetry import BOOT_RATES_HZ, DATA_STREAMS, DEFAULT_RATES_HZ, encode
from links.simclock import SimClock
from links.vehicle import Origin, PadSpec
from planners.energy import DEFAULT_PROFILE, PROFILES, DroneProfile

__all__ = [
    "DEFAULT_RATES_HZ", "MAX_SPEEDUP", "MavSim", "SpeedupTooHigh", "WireItem", "check_speedup",
    "iter_pads",
]

Msg = Any  # a pymavlink MAVLink_message (untyped library)
# The highest speedup at which a delivery through the simulator still matches the same
# delivery at a low speedup (same stops, SoC within 0.01); measured by bench/mavsim_speed.py.
MAX_SPEEDUP = 20.0
BATTERY_KINDS = ("charges", "resets", "drains")
# Where the local frame is without ``origin`` (the clients' default map origin, Sydney); the
# ground there is at SITL's home altitude unless ``home_amsl`` says otherwise.
DEFAULT_ORIGIN = Origin(-33.8688, 151.2093, SITL_HOME.alt)
MISSION_MESSAGES = (
    "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
    "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT",
    "MISSION_ACK",
)


class SpeedupTooHigh(ValueError):
    """A speedup above ``MAX_SPEEDUP``: the link could not keep up with the vehicle."""


def check_speedup(speedup: float) -> None:
    """Refuse a speedup the simulator cannot honour (ValueError naming the limit)."""
    if not speedup > 0:
        msg = f"speedup {speedup:g}: must be > 0"
        raise ValueError(msg)
    if speedup > MAX_SPEEDUP:
        msg = (f"speedup {speedup:g} is above the MAVLink simulator's limit of {MAX_SPEEDUP:g}x "
               "(beyond it a delivery no longer flies as it does in real time)")
        raise SpeedupTooHigh(msg)


class MavSim:
    """A simulated ArduCopter behind a MAVLink 2 endpoint; ``start()`` runs it in a thread.

    ``listen`` is ``udpout:H:P`` (send to a GCS listening there), ``udpin:H:P`` (wait for a
    GCS to send first) or ``tcpin:H:P`` (a TCP server, port 0 picks a free one).
    ``origin`` gives the latitude and longitude of the local frame's (0, 0) (its altitude is
    not used); the ground (local z 0) is ``home_amsl`` metres AMSL (SITL's 584 by default).
    ``start`` is where it boots: its EKF origin, and home on the ground under it.
    ``ready_after_s`` is the boot, vehicle seconds until the position estimate (0: at once).
    ``battery``: "resets" (drains, BATTERY_RESET accepted, as SITL), "charges" (charger pads
    recharge) or "drains" (BATTERY_RESET refused).
    """

    def __init__(
        self,
        listen: str = "udpout:127.0.0.1:14550",
        *,
        profile: DroneProfile | None = None,
        pads: Sequence[PadSpec] = (),
        origin: Origin | None = None,
        home_amsl: float | None = None,
        start: tuple[float, float, float] = (0.0, 0.0, 0.0),
        soc: float = 1.0,
        speedup: float = 1.0,
        signing_key: bytes | None = None,
        ready_after_s: float = 3.0,
        gcs_failsafe: int = 0,
        gcs_timeout_s: float = 5.0,
        battery: str = "resets",
        sysid: int = 1,
        compid: int = 1,
        legacy_streams: bool = False,
        silent_message_interval: bool = False,
        wall_rates: bool = False,
    ) -> None:
        check_speedup(speedup)
        if battery not in BATTERY_KINDS:
            msg = f"battery {battery!r}: expected one of {', '.join(BATTERY_KINDS)}"
            raise ValueError(msg)
        self.link = Transport(listen, sysid=sysid, compid=compid, signing_key=signing_key)
        self.listen = listen
        self.legacy_streams = legacy_streams  # old firmware: no SET_MESSAGE_INTERVAL
        self.wall_rates = wall_rates  # stream rates in wall Hz instead of SITL's vehicle Hz
        # a firmware that drops SET_MESSAGE_INTERVAL without any ack (the "ignored" case)
        self.silent_message_interval = silent_message_interval
        self.profile = profile or PROFILES[DEFAULT_PROFILE]
        where = origin or DEFAULT_ORIGIN
        self.origin = Origin(where.lat, where.lon, SITL_HOME.alt if home_amsl is None
                             else home_amsl)
        self.frame = LocalFrame(self.origin)
        self.copter = SimCopter(self.profile, pads=pads, start=start, soc=soc)
        self.copter.on_auto = self._auto_step
        self.clock = SimClock(speedup)
        self.speedup = speedup
        self.sysid = sysid
        self.params: dict[str, float] = {
            "SYSID_THISMAV": float(sysid),
            "MAV_SYSID": float(sysid),
            "FS_GCS_ENABLE": float(gcs_failsafe),
            "FS_GCS_TIMEOUT": gcs_timeout_s,
            "RTL_ALT": self.copter.rtl_alt_m * 100.0,
            "WPNAV_SPEED": self.profile.speed_mps * 100.0,
            "FENCE_ENABLE": 1.0,
            "SIM_SPEEDUP": speedup,
            "SIM_DRAIN_FACTOR": 1.0,
            "SIM_PAYLOAD_KG": 0.0,
            "SIM_FS_SOC": self.copter.failsafe_soc,
            "SIM_PAD_CHARGE": 1.0 if battery == "charges" else 0.0,  # 0: only drains, as SITL
            "SIM_BATT_RESET": 0.0 if battery == "drains" else 1.0,  # 0: BATTERY_RESET refused
            "BATT_CAPACITY": 3300.0,
            "DISARM_DELAY": 10.0,  # vehicle s armed on the ground before the auto-disarm
            "GUID_TIMEOUT": 3.0,  # wall s: a velocity target not renewed this long stops
        }
        self.autopilot = Autopilot(self.copter, self.frame, self.params, boot_s=ready_after_s)
        self.mission = MissionServer(self)
        self.rates: dict[int, float] = dict(BOOT_RATES_HZ)
        self._next_due: dict[int, float] = {}
        self._replies: list[tuple[Peer, int]] = []
        self._powered = False  # the boot has begun (tcpin: once a client has connected)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._wall_start = 0.0
        self._sim_start = 0.0
        self.lock = threading.RLock()
        self._handlers: dict[str, Callable[[Peer, Msg], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._on_command,
            "COMMAND_INT": self._on_command,
            "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": lambda peer, m: target_local(self, m),
            "SET_POSITION_TARGET_GLOBAL_INT": lambda peer, m: target_global(self, m),
            "REQUEST_DATA_STREAM": self._on_data_stream,
            "SET_GPS_GLOBAL_ORIGIN": self._on_set_origin,
            "PARAM_REQUEST_LIST": self._on_param,
            "PARAM_REQUEST_READ": self._on_param,
            "PARAM_SET": self._on_param,
            **dict.fromkeys(MISSION_MESSAGES, self.mission.handle),
        }

    # --- what tests and people look at ------------------------------------------------------
    @property
    def url(self) -> str:
        """The vehicle URL that reaches this simulator (after ``start()`` for port 0)."""
        return self.link.url

    @property
    def address(self) -> tuple[str, int]:
        """The simulator's own socket address (for udpout, an ephemeral port)."""
        return self.link.address

    @property
    def port(self) -> int:
        """The port in the vehicle URL."""
        return self.link.port

    @property
    def stats(self) -> dict[str, int]:
        """Messages received, bad frames, unsigned frames rejected, sent, commands."""
        return self.link.stats

    @property
    def missions(self) -> dict[int, list[WireItem]]:
        """The uploaded mission (0), fence (1) and rally (2) items."""
        return self.mission.lists

    @property
    def mission_seq(self) -> int:
        """The AUTO mission's current item."""
        return self.mission.seq

    def real_time_factor(self) -> float:
        """Simulated seconds per wall second since ``start()``."""
        wall = time.monotonic() - self._wall_start
        return (self.copter.state.time_s - self._sim_start) / wall if wall > 0 else 0.0

    def set_fence_zones(self, zones: Sequence[FenceZone]) -> None:
        """Load a geofence as if a GCS had uploaded it (``skyway sim mavlink --fence``): the
        copter enforces it and a GCS downloads it back over the fence protocol."""
        with self.lock:
            self.mission.load_fence(zones)

    # --- lifecycle --------------------------------------------------------------------------
    def start(self) -> MavSim:
        """Open the endpoint and run the autopilot in a daemon thread."""
        if self._thread is not None:
            return self
        self.link.open()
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
        self.link.close()

    def __enter__(self) -> MavSim:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def run_forever(self) -> None:
        """Serve until KeyboardInterrupt (``skyway sim mavlink``)."""
        self.start()
        try:
            while self._thread is not None and self._thread.is_alive():
                time.sleep(0.2)
        finally:
            self.stop()

    # --- the loop ---------------------------------------------------------------------------
    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                received = self.link.poll(0.002)
                with self.lock:
                    for peer, m in received:
                        self._dispatch(peer, m)
                    before = self._status()
                    self._physics()
                    if self._status() != before:
                        self._announce()  # a touchdown disarm, a failsafe, a brake, booted
                    self._streams()
            except OSError:
                if self._stop.is_set():
                    break
                time.sleep(0.01)

    def _status(self) -> tuple[bool, str, bool, bool]:
        """What the heartbeat shows: armed, mode, booting, failsafe."""
        ap = self.autopilot
        return self.copter.state.armed, self.copter.mode, ap.booting, ap.gcs_failsafe

    def _physics(self) -> None:
        c = self.copter
        if not self._powered:  # SITL boots when its first TCP client connects
            self.clock.rebase(c.state.time_s)
            if self.link.kind == "tcpin" and not self.link.peers:
                return
            self._powered = True
        target = self.clock.now()
        lag = target - c.state.time_s
        if lag > 2.0 * self.speedup:  # more than 2 s of wall behind: let the clock slip
            lag = 2.0 * self.speedup
            self.clock.rebase(c.state.time_s + lag)
        k = c.kin
        k.drain_factor = self.params["SIM_DRAIN_FACTOR"]
        k.payload_kg = max(self.params["SIM_PAYLOAD_KG"], 0.0)
        k.pad_charging = self.params["SIM_PAD_CHARGE"] >= 1
        c.failsafe_soc = self.params["SIM_FS_SOC"]
        c.fence_enabled = self.params["FENCE_ENABLE"] >= 1
        for _ in range(int(lag / PHYSICS_DT)):
            c.step(PHYSICS_DT)
            self.autopilot.supervise()
        self.mission.retry_upload()

    def _auto_step(self) -> None:
        self.mission.step()

    def _announce(self) -> None:
        """Send the heartbeat now, with a fresh position and landed state, so that a GCS sees
        a mode or arming change together with where it happened (not a period late)."""
        for mid in (
            mavlink.MAVLINK_MSG_ID_HEARTBEAT,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        ):
            self._next_due.pop(mid, None)

    def streams_reset(self, mid: int) -> None:
        """Send ``mid`` at its new rate from now on."""
        self._next_due.pop(mid, None)

    def _streams(self) -> None:
        """Send what is due; rates count vehicle seconds as on SITL (``wall_rates``: wall)."""
        self._flush_texts()  # what just happened first, then the state it led to
        now = time.monotonic() if self.wall_rates else self.copter.state.time_s
        for mid, hz in self.rates.items():
            if hz <= 0:
                continue
            due = self._next_due.get(mid)
            if due is None or now >= due:
                self._next_due[mid] = now + 1.0 / hz if due is None else max(due + 1.0 / hz, now)
                self._broadcast_message(mid)
        self._flush_texts()

    def _broadcast_message(self, mid: int) -> None:
        self.link.broadcast(lambda mav: encode(self, mav, mid))

    def _flush_texts(self) -> None:
        ap = self.autopilot
        while ap.to_announce:
            self._broadcast_message(ap.to_announce.pop(0))
        c = self.copter
        while c.texts:
            sev, text = c.texts.pop(0)
            self._broadcast_text(sev, text)

    def _broadcast_text(self, severity: int, text: str) -> None:
        self.link.broadcast(lambda mav: mav.statustext_encode(severity, text[:50].encode()))

    def reply_after_ack(self, peer: Peer, mid: int) -> None:
        """Send message ``mid`` to ``peer`` after the COMMAND_ACK now being made (if it exists
        then: REQUEST_MESSAGE for a HOME_POSITION not yet set sends nothing, as on SITL)."""
        self._replies.append((peer, mid))

    # --- receiving --------------------------------------------------------------------------
    def _dispatch(self, peer: Peer, m: Msg) -> None:
        target = getattr(m, "target_system", None)
        if target not in (None, 0, self.sysid):
            return
        handler = self._handlers.get(m.get_type())
        if handler is not None:
            handler(peer, m)

    def _on_heartbeat(self, peer: Peer, m: Msg) -> None:
        if m.type == mavlink.MAV_TYPE_GCS:
            self.autopilot.gcs_heartbeat()

    def _on_command(self, peer: Peer, m: Msg) -> None:
        self.stats["commands"] += 1
        if self.silent_message_interval and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return
        before = (self.copter.state.armed, self.copter.mode)
        result = run_command(self, read_command(peer, m))
        self._flush_texts()  # the reason first, as a GCS shows it with the ack
        if (self.copter.state.armed, self.copter.mode) != before:
            self._announce()
        self.link.send(peer, peer.mav.command_ack_encode(
            m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))
        replies, self._replies = self._replies, []
        for to, mid in replies:
            msg = encode(self, to.mav, mid)
            if msg is not None:
                self.link.send(to, msg)

    def _on_set_mode(self, peer: Peer, m: Msg) -> None:
        set_mode_number(self, int(m.custom_mode))
        self._announce()

    def _on_data_stream(self, peer: Peer, m: Msg) -> None:
        if self.autopilot.booting:
            return  # lost, as SITL loses requests before "ArduPilot Ready"
        ids = (
            [i for group in DATA_STREAMS.values() for i in group]
            if m.req_stream_id == mavlink.MAV_DATA_STREAM_ALL
            else list(DATA_STREAMS.get(m.req_stream_id, ()))
        )
        for i in ids:
            self.rates[i] = float(m.req_message_rate) if m.start_stop else 0.0
            self._next_due.pop(i, None)

    def _on_set_origin(self, peer: Peer, m: Msg) -> None:
        # SITL sets its EKF origin from GPS and then ignores this, without a reply
        x, y, z = self.frame.to_local(m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0)
        self.autopilot.set_origin(x, y, z)  # announced to every GCS when taken

    def _on_param(self, peer: Peer, m: Msg) -> None:
        names = sorted(self.params)
        mtype = m.get_type()

        def value(name: str) -> Msg:
            return peer.mav.param_value_encode(
                name.encode(), float(self.params[name]), mavlink.MAV_PARAM_TYPE_REAL32,
                len(names), names.index(name),
            )

        if mtype == "PARAM_REQUEST_LIST":
            for name in names:
                self.link.send(peer, value(name))
            return
        pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode(errors="replace")
        pid = pid.rstrip("\x00")
        if mtype == "PARAM_REQUEST_READ":
            if m.param_index >= 0 and not pid and m.param_index < len(names):
                pid = names[m.param_index]
            if pid in self.params:
                self.link.send(peer, value(pid))
            return
        if pid in self.params and pid != "SIM_SPEEDUP" and math.isfinite(m.param_value):
            self._set_param(pid, float(m.param_value))
        if pid in self.params:
            self.link.send(peer, value(pid))

    def _set_param(self, name: str, value: float) -> None:
        self.params[name] = value
        if name == "RTL_ALT":
            self.copter.rtl_alt_m = value / 100.0
        if name == "WPNAV_SPEED" and value > 0:
            self.copter.kin.cruise_mps = value / 100.0


def iter_pads(pads: Sequence[PadSpec]) -> Iterator[str]:
    """One line per pad, for the CLI's banner."""
    for p in pads:
        yield f"{p.name or 'pad'} at ({p.x:.1f}, {p.y:.1f}, {p.z:.1f})"

