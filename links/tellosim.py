"""A loopback DJI Tello EDU: a UDP server speaking the Tello SDK 2.0 text protocol.

It answers ``command``, ``takeoff``, ``land``, ``emergency``, the six moves, ``cw``/``ccw``,
``go x y z speed [mN]``, ``jump``, ``mon``/``moff``, ``mdirection``, ``speed``, ``stop``,
``keepalive`` and the read commands, and it sends the 10 Hz state stream in the SDK 2.0 format
to the client's port 8890. Like a real Tello it replies to a move only when the move ends, at
the commanded speed (``speedup`` runs the clock faster), drains its battery with
``planners.energy`` (profile ``tello-edu`` by default), lands by itself at low battery (a pending
move then gets ``error Auto land``) and after ``idle_land_s`` (15 s) in the air without a command.

Where it lives, beside djitellopy on one machine. djitellopy (unpatched) binds its command socket
to ``0.0.0.0:8889`` and its state socket to ``0.0.0.0:8890``, both without ``SO_REUSEADDR``. On
Linux a specific-address bind (say ``127.0.0.2:8889``) and a wildcard bind on the same port
conflict whatever options the second socket sets (checked: EADDRINUSE in every order and with
``SO_REUSEADDR``/``SO_REUSEPORT`` on our side), so the emulator cannot share port 8889. It listens
instead on its own loopback address and command port, ``127.0.0.2:18889`` by default (all of
127/8 is loopback on Linux), replies from there, and sends state from there to the client's
8890. The vehicle URL says both: ``tello:127.0.0.2:18889``; ``links.tello.TelloVehicle`` then
sends to that port by setting the djitellopy instance's public ``address``. djitellopy files
replies and state by source IP, so each emulator in one process needs its own address; a network
namespace would also work but needs root, and this needs nothing.

The emulated drone itself (state, SDK command handlers, physics) is ``links.tellosim_drone``;
this module is its UDP side: the command socket, the 10 Hz state stream, injected faults.
"""

from __future__ import annotations

import contextlib
import select
import socket
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

from links.tellosim_drone import MissionPad, Received, TelloDrone
from planners.energy import DroneProfile

__all__ = [
    "DEFAULT_HOST", "DEFAULT_PORT", "MAX_SPEEDUP", "STATE_PORT", "MissionPad", "Received",
    "TelloEmulator",
]

DEFAULT_HOST = "127.0.0.2"
DEFAULT_PORT = 18889  # not 8889: djitellopy's wildcard bind owns that port (module docstring)
STATE_PORT = 8890
# The emulator runs its own clock over real UDP, which the runner's cannot share: above this
# speedup a test-bed delivery no longer reliably matches the same flight at 1x (stops, SoC
# within 0.01); the link then sees the drone's state more than a vehicle second late.
# Set from ``bench/fly.py --tello``, which measures it.
MAX_SPEEDUP = 30.0


@dataclass(slots=True)
class _Fault:
    kind: str  # "drop" | "delay" | "reply" | "ignore"
    match: str
    delay_s: float = 0.0
    text: str = ""


class TelloEmulator:
    """A Tello EDU on a loopback UDP address; ``start()`` serves it on a thread, ``close()`` stops.

    ``pads`` are ``(mission_pad id, x, y, z)`` in centimetres, each on a round roof of
    ``roof_radius_cm``; the drone stands on ``start_pad`` (or at ``start``) facing ``heading_deg``
    (compass, 0 = north). ``drift`` makes horizontal moves overshoot by that fraction, as a real
    Tello drifts, so that re-centring on the pads matters. Inspect ``log`` (every
    datagram), ``executed_moves()`` and ``position`` from tests; inject faults with
    ``drop_next_reply``, ``delay_next_reply``, ``reply_next`` and ``ignore_next``.
    """

    def __init__(
        self, *, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, state_port: int = STATE_PORT,
        pads: Sequence[tuple[int, float, float, float] | MissionPad] = (),
        start_pad: int | None = None, start: tuple[float, float, float] | None = None,
        heading_deg: float = 0.0, profile: DroneProfile | str = "tello-edu", soc: float = 1.0,
        speedup: float = 1.0, auto_land_soc: float = 0.08, idle_land_s: float = 15.0,
        detect_radius_cm: float = 60.0, detect_height_cm: float = 300.0,
        roof_radius_cm: float = 25.0, drift: float = 0.0, state_hz: float = 10.0,
        serial: str = "0TQZK5JED02VKA",
    ) -> None:
        self.host, self.port, self.state_port = host, port, state_port
        if speedup <= 0:
            msg = f"speedup must be > 0, got {speedup}"
            raise ValueError(msg)
        self.drone = TelloDrone(
            self._reply, pads=pads, start_pad=start_pad, start=start, heading_deg=heading_deg,
            profile=profile, soc=soc, auto_land_soc=auto_land_soc, idle_land_s=idle_land_s,
            detect_radius_cm=detect_radius_cm, detect_height_cm=detect_height_cm,
            roof_radius_cm=roof_radius_cm, drift=drift, serial=serial,
        )
        self.speedup = speedup
        self.state_period = 1.0 / state_hz
        self.log: list[Received] = []
        self._faults: list[_Fault] = []
        self._delayed: list[tuple[float, str, tuple[str, int]]] = []
        self._client: tuple[str, int] | None = None
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()

    # ------------------------------------------------------------------------------ lifecycle

    @property
    def url(self) -> str:
        """The vehicle URL that reaches this emulator."""
        return f"tello:{self.host}:{self.port}"

    def start(self) -> TelloEmulator:
        """Bind the command socket and serve on a daemon thread."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((self.host, self.port))
        except OSError as exc:
            sock.close()
            msg = f"Tello emulator: cannot bind {self.host}:{self.port} ({exc.strerror})"
            raise OSError(msg) from exc
        sock.setblocking(False)
        self._sock = sock
        self._thread = threading.Thread(target=self._serve, name="tello-emulator", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop serving and release the socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> TelloEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def serve_forever(self) -> None:
        """Block until ``close()`` is called from elsewhere (or KeyboardInterrupt)."""
        while not self._stop.wait(0.2):
            pass

    # --------------------------------------------------------------------------- fault hooks

    def drop_next_reply(self, match: str) -> None:
        """Execute the next command starting with ``match`` but never send its reply."""
        self._faults.append(_Fault("drop", match))

    def delay_next_reply(self, match: str, delay_s: float) -> None:
        """Send the next reply to a command starting with ``match`` ``delay_s`` wall s late."""
        self._faults.append(_Fault("delay", match, delay_s=delay_s))

    def reply_next(self, match: str, text: str) -> None:
        """Answer the next command starting with ``match`` with ``text``, not executing it."""
        self._faults.append(_Fault("reply", match, text=text))

    def ignore_next(self, match: str) -> None:
        """Lose the next command starting with ``match`` (as if the datagram never arrived)."""
        self._faults.append(_Fault("ignore", match))

    def set_battery(self, soc: float) -> None:
        """Set the battery now (thread-safe): a pack that sagged, or a fresh one on the ground."""
        with self._lock:
            self.drone.soc = min(max(soc, 0.0), 1.0)

    def _take_fault(self, text: str, kinds: tuple[str, ...]) -> _Fault | None:
        for f in self._faults:
            if f.kind in kinds and text.startswith(f.match):
                self._faults.remove(f)
                return f
        return None

    # ------------------------------------------------------------------------------ queries

    @property
    def flying(self) -> bool:
        """Whether the drone is in the air."""
        return self.drone.flying

    @property
    def events(self) -> list[str]:
        """What happened by itself: "auto-land (battery)", "auto-land (idle)", "emergency"..."""
        return self.drone.events

    @property
    def position(self) -> tuple[float, float, float]:
        """World position in centimetres."""
        return self.drone.position

    @property
    def x(self) -> float:
        """World east, centimetres."""
        return self.drone.x

    @property
    def y(self) -> float:
        """World north, centimetres."""
        return self.drone.y

    @property
    def z(self) -> float:
        """World up, centimetres."""
        return self.drone.z

    @property
    def soc(self) -> float:
        """The battery's state of charge, 0..1."""
        return self.drone.soc

    @property
    def sim_s(self) -> float:
        """The emulator's clock, simulated seconds since it started."""
        return self.drone.sim_s

    @property
    def busy_s(self) -> float:
        """Simulated seconds spent in manoeuvres (take-off, moves, landing)."""
        return self.drone.busy_s

    @property
    def auto_land_soc(self) -> float:
        """The state of charge at which it lands by itself."""
        return self.drone.auto_land_soc

    @property
    def serial(self) -> str:
        """The serial number ``sn?`` answers."""
        return self.drone.serial

    @property
    def pads(self) -> tuple[MissionPad, ...]:
        """The mission pads, world centimetres."""
        return self.drone.pads

    def pad_in_view(self) -> MissionPad | None:
        """The mission pad the downward camera sees now, if detection is on."""
        return self.drone.pad_in_view()

    def state_line(self) -> str:
        """The SDK 2.0 state datagram for the current state."""
        return self.drone.state_line()

    def executed_moves(self, prefix: str = "") -> list[str]:
        """The control commands that ran, in order (optionally those starting with ``prefix``)."""
        return [r.text for r in self.log if r.executed and r.text.startswith(prefix)]

    # ------------------------------------------------------------------------------- server

    def _serve(self) -> None:
        assert self._sock is not None
        sock = self._sock
        last = time.monotonic()
        next_state = last
        while not self._stop.is_set():
            select.select([sock], [], [], 0.004)
            now = time.monotonic()
            # Read what came by now whether or not the select saw it: a command that arrived
            # while this thread waited for the GIL reaches the drone before its clock moves on.
            with contextlib.suppress(BlockingIOError, ConnectionRefusedError):
                while True:
                    data, addr = sock.recvfrom(2048)
                    with self._lock:
                        self._handle(data, addr)
            with self._lock:
                self.drone.step((now - last) * self.speedup)
                last = now
                due = [d for d in self._delayed if d[0] <= now]
                for d in due:
                    self._delayed.remove(d)
                    self._sendto(d[1], d[2])
                if now >= next_state and self._client is not None:
                    self._sendto(self.state_line(), (self._client[0], self.state_port))
                    next_state = max(next_state + self.state_period, now - self.state_period)

    def _sendto(self, text: str, addr: tuple[str, int]) -> None:
        if self._sock is None:
            return
        with contextlib.suppress(OSError):
            self._sock.sendto(text.encode("ascii"), addr)

    def _reply(self, rec: Received | None, addr: tuple[str, int] | None, text: str) -> None:
        """Send ``text`` for ``rec``, applying any drop/delay fault armed for it."""
        if rec is None or addr is None:
            return
        fault = self._take_fault(rec.text, ("drop", "delay"))
        if fault is not None and fault.kind == "drop":
            return
        rec.reply = text
        if fault is not None:
            self._delayed.append((time.monotonic() + fault.delay_s, text, addr))
        else:
            self._sendto(text, addr)

    def _handle(self, data: bytes, addr: tuple[str, int]) -> None:
        text = data.decode("utf-8", "replace").strip()
        rec = Received(time.monotonic(), self.drone.sim_s, text)
        if self._take_fault(text, ("ignore",)) is not None:
            return
        self.log.append(rec)
        self._client = addr
        forced = self._take_fault(text, ("reply",))
        if forced is not None:
            self._reply(rec, addr, forced.text)
            return
        self.drone.command(rec, addr)
