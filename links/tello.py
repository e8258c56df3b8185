"""The Tello EDU backend (``tello:<ip>[:port]``): the ``Vehicle`` interface on djitellopy.

Navigation follows the seed paper. At connect the drone's map position is ``opts.start`` (the
source), or the known mission pad it sees; the test-bed frame is map metres times
``opts.tello_cm_per_m``. Each ``goto`` then flies, in the default ``"rotate"`` mode (the paper's),
a turn to face the next node (``cw``/``ccw`` 1..180) and a straight ``forward`` in steps of at most
500 cm; a climb happens before the straight and a descent after it, so the drone stays at or
above the line-of-sight segment. The ``"go"`` mode flies ``go x y z speed`` instead, relative to
the mission pad in view (``go x y z speed mN``) when there is one. Where a target lies over a
mission pad (``mission_pads``, its one optional capability), the drone re-centres over it with
``go 0 0 z speed mN`` when it arrives off-centre and always before it lands. The drone is
assumed to face map north at connect (``heading_deg`` says otherwise); its heading then follows
the state stream's yaw.

Every argument is checked against the SDK 2.0 limits before it is sent: moves 20..500 cm, turns
1..360, ``go`` coordinates within +-500 and not all three within +-20, speed 10..100, plain ints;
a shorter move becomes ``d + 20`` then ``20`` back, a longer one several steps.

The jobs live in their own modules: the SDK grammar (``tello_sdk``: limits, splitting, replies,
reading the state), reply sequencing (``tello_link``: one exchange at a time over djitellopy's
response queue, a lost reply resolved on the state stream) and navigation (``tello_nav``: the
estimate, legs, mission pads, the map-to-test-bed scale). This module holds the flight phase
(one ``FlightPhase``) and the ``Vehicle`` interface. Replies ``error``, ``error Motor Stop``,
``error Not Joystick``, ``error Auto land`` and ``out of range`` raise ``CommandDenied`` with the
reply as ``result``. When idle in the air it sends ``battery?`` every 5 s (scaled by speedup) so
that the Tello does not land after 15 s without a command.

djitellopy (and the opencv/PyAV it pulls for video) is optional: ``pip install
'skyway-gcs[tello]'``; it is imported only when a ``TelloVehicle`` is made. What we configure on
it, all public: ``retry_count=1``, the instance's ``address`` (when the URL names a port), and
``Tello.LOGGER`` at WARNING (it logs every command at INFO). Its sockets are process-wide
(``0.0.0.0:8889`` for commands, ``:8890`` for state), so one process talks to one Tello per
address and two processes using djitellopy on one machine clash (the second cannot bind).
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib
import logging
import math
import time
from collections.abc import Mapping
from typing import Any

from links.frames import LocalFrame
from links.options import VehicleOptions
from links.tello_link import TelloLink
from links.tello_nav import TelloNav
from links.tello_sdk import (
    DEFAULT_IP,
    MIN_STEP_CM,
    TAKEOFF_S,
    TELLO_PORT,
    FlightPhase,
    State,
    airborne,
    check_sdk,
    split_go,
    split_steps,
)
from links.vehicle import (
    BadVehicleUrl,
    CommandDenied,
    LandedState,
    LinkError,
    LinkTimeout,
    Telemetry,
    Vehicle,
)

__all__ = ["FlightPhase", "TelloVehicle", "check_sdk", "split_go", "split_steps"]


def _import_tello(url: str) -> Any:
    try:
        module = importlib.import_module("djitellopy")
    except ImportError as exc:
        msg = "djitellopy is not installed; pip install 'skyway-gcs[tello]'"
        raise LinkError(url, "connect", msg) from exc
    return module.Tello


class TelloVehicle(Vehicle):
    """A DJI Tello EDU through djitellopy; ``host`` is ``ip`` or ``ip:port`` (an emulator)."""

    def __init__(
        self, host: str, opts: VehicleOptions, *, heading_deg: float = 0.0,
        reply_base_s: float = 1.0, keepalive_s: float = 5.0, recentre_cm: float = 10.0,
    ) -> None:
        ip, _, port = host.partition(":")
        self.ip = ip or DEFAULT_IP
        try:
            self.port = int(port) if port else TELLO_PORT
        except ValueError:
            msg = f"vehicle URL 'tello:{host}': port {port!r} is not a number"
            raise BadVehicleUrl(msg) from None
        self.url = f"tello:{host or DEFAULT_IP}"
        if opts.tello_mode not in ("rotate", "go"):
            msg = f"{self.url}: tello_mode {opts.tello_mode!r} is not 'rotate' or 'go'"
            raise BadVehicleUrl(msg)
        if not opts.tello_cm_per_m > 0:
            msg = f"tello_cm_per_m must be > 0, got {opts.tello_cm_per_m}"
            raise ValueError(msg)
        self._tello_cls = _import_tello(self.url)
        self.opts = opts
        self.mode = opts.tello_mode  # how legs are flown: "rotate" or "go"
        self.scale = opts.tello_cm_per_m
        self.speedup = opts.speedup if opts.speedup > 0 else 1.0
        self.heading_deg0 = heading_deg
        self.keepalive_s = keepalive_s
        self.link = TelloLink(self.url, speedup=self.speedup, reply_base_s=reply_base_s,
                              check=self._check, on_state=self._on_state)
        self.nav = TelloNav(self.link, opts.start, scale=self.scale, speedup=self.speedup,
                            heading_deg=heading_deg, recentre_cm=recentre_cm)
        self.sent = self.link.sent
        self.events = self.link.events
        self.phase = FlightPhase.LANDED
        self._connected = False  # the handshake is done and the link not closed
        self._frame = LocalFrame(opts.origin)
        self._lock = asyncio.Lock()
        self._tasks: list[asyncio.Task[None]] = []
        self._home: tuple[float, float, float] | None = None
        self._t0 = time.monotonic()
        self._tel: Telemetry | None = None
        self._tel_key: tuple[int, float] | None = None
        self.mission_pads: TelloVehicle = self  # its one optional capability

    @property
    def reply_base_s(self) -> float:
        """Wall seconds a reply may take beyond the move itself (the link's, settable)."""
        return self.link.reply_base_s

    @reply_base_s.setter
    def reply_base_s(self, value: float) -> None:
        self.link.reply_base_s = value

    @property
    def recentre_cm(self) -> float:
        """Off-centre by more than this over a pad on arrival: re-centre (navigation's)."""
        return self.nav.recentre_cm

    @recentre_cm.setter
    def recentre_cm(self, value: float) -> None:
        self.nav.recentre_cm = value

    # ---------------------------------------------------------------------------- lifecycle

    async def connect(self, timeout_s: float = 10.0) -> None:
        """Enter SDK mode, wait for the state stream, switch mission pads on (``mon``)."""
        link = self.link
        if link.tello is None:
            self._tello_cls.LOGGER.setLevel(logging.WARNING)
            try:
                tello = self._tello_cls(host=self.ip, retry_count=1)
            except OSError as exc:
                msg = (f"cannot bind djitellopy's UDP ports 8889/8890 ({exc.strerror}); "
                       "is another Tello client running?")
                raise LinkError(self.url, "connect", msg) from exc
            tello.address = (self.ip, self.port)  # public attribute: where commands go
            link.tello = tello
            self._tasks.append(asyncio.ensure_future(link.watch()))
        deadline = time.monotonic() + timeout_s
        reply = None
        while reply is None and time.monotonic() < deadline:
            reply = await link.exchange("command", min(1.0, deadline - time.monotonic()))
        if reply is None:
            raise LinkTimeout(self.url, "command", f"no reply in {timeout_s:.1f} s")
        self._check("command", reply)
        while not link.state and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        if not link.state:
            msg = f"no state packet on port 8890 in {timeout_s:.1f} s"
            raise LinkTimeout(self.url, "connect", msg)
        self.nav.yaw0 = int(link.state.get("yaw", 0))
        for cmd in ("mon", "mdirection 0"):
            try:
                await link.setting(cmd)
            except CommandDenied as exc:
                self.events.append(f"mission pads unavailable: {exc}")
                break
        if not self.phase.aloft:  # a second connect in the air keeps its phase
            self.phase = FlightPhase.LANDED
        self._connected = True
        await link.fresh_state()
        self._localise()
        if not any(t.get_name() == "tello-keepalive" for t in self._tasks):
            self._tasks.append(asyncio.ensure_future(self._keepalive()))
            self._tasks[-1].set_name("tello-keepalive")

    async def close(self) -> None:
        """Stop the background tasks and release djitellopy's per-drone slot."""
        loop = asyncio.get_running_loop()
        mine = [t for t in self._tasks if t.get_loop() is loop]  # others died with their loop
        for t in mine:
            t.cancel()
        await asyncio.gather(*mine, return_exceptions=True)
        self._tasks.clear()
        if self.link.tello is not None:
            self.link.tello.end()
            self.link.tello = None
        self._connected = False

    def set_mission_pads(self, pads: Mapping[int, tuple[float, float, float]]) -> None:
        """The mission pads on the map: id -> local (x, y, z) metres of the pad's centre."""
        self.nav.pads = {int(k): (float(v[0]), float(v[1]), float(v[2]))
                         for k, v in pads.items()}
        if self._home is None:
            self._localise()

    # ------------------------------------------------------------------------------ commands

    async def arm(self) -> None:
        """Nothing to do: a Tello arms when it takes off."""

    async def disarm(self) -> None:
        """Nothing to do: a Tello disarms when it lands."""

    async def takeoff(self, height_m: float) -> None:
        """``takeoff``, then up or down to ``height_m`` above where it stood."""
        nav = self.nav
        async with self._lock:
            if self.phase.flying:
                raise CommandDenied(self.url, "takeoff", "already flying", "flying")
            if self._home is None:
                self._home = (nav.pos[0], nav.pos[1], nav.pos[2])
            nav.z_ref = nav.ground_z
            self.phase = FlightPhase.TAKEOFF
            # still on the ground: ``takeoff`` never arrived, send again
            await self.link.control("takeoff", TAKEOFF_S, min_s=0.0,
                                    expect=lambda b, a: airborne(a))
            self.phase = FlightPhase.FLYING
            state = await self.link.fresh_state()
            h = float(state.get("h", 80))
            nav.pos[2] = nav.z_ref + h / self.scale
            await nav.vertical(height_m * self.scale - h, tolerance_cm=5.0)

    async def goto(
        self, x: float, y: float, z: float, *, speed_mps: float | None = None,
        tolerance_m: float = 1.0,
    ) -> None:
        """Fly to local (x, y, z) m: turn-then-forward (``rotate``) or ``go``; see the module."""
        async with self._lock:
            if not self.phase.flying:
                raise CommandDenied(self.url, "goto", "the Tello is not flying", "not flying")
            speed = self._speed_cm(speed_mps)
            tol_cm = max(tolerance_m * self.scale, 1.0)
            if self.mode == "go":
                await self.nav.fly_go((x, y, z), speed, tol_cm)
            else:
                await self.nav.fly_rotate((x, y, z), speed, tol_cm)
            pad = self.nav.pad_at(x, y)
            if pad is not None:
                await self.nav.recentre(pad, speed, always=False)

    async def land(self) -> None:
        """Re-centre over the mission pad in view (``go 0 0 z speed mN``), then ``land``."""
        nav = self.nav
        async with self._lock:
            if not self.phase.flying:
                return
            pad = nav.pad_seen()
            if pad is not None:
                await nav.recentre(pad, self._speed_cm(None), always=True)
            state = await self.link.fresh_state()
            tof = float(state.get("tof", 10))
            fix = nav.fix(state)
            ground = nav.pads[fix[0]][2] if fix else nav.pos[2] - tof / self.scale
            self.phase = FlightPhase.LANDING
            height_cm = max(tof, 20.0)
            try:
                await self.link.control("land", (1.5 * height_cm / 40.0 + 3.0),
                                        expect=lambda b, a: not airborne(a))
            except CommandDenied:
                # Refused because it is down already (its own auto-land, or an earlier land
                # whose reply came late): what was asked is done.
                if airborne(await self.link.fresh_state()):
                    raise
                self.link.events.append("land refused on the ground: it has landed")
            self._touched_down(ground)

    async def return_home(self) -> None:
        """Fly back over the source at the current height, then land there."""
        if self._home is None or not self.phase.flying:
            raise CommandDenied(self.url, "return_home", "the Tello is not flying", "not flying")
        hx, hy, hz = self._home
        await self.goto(hx, hy, max(self.nav.pos[2], hz + MIN_STEP_CM / self.scale),
                        tolerance_m=0.1)
        await self.land()

    async def hold(self) -> None:
        """``stop``: hover in place, interrupting a move in progress."""
        self.link.epoch += 1
        async with self._lock:
            reply = await self.link.exchange("stop", self.reply_base_s + 1.0, settle=False)
            self.link.outstanding_until = time.monotonic() + 0.3
            if reply is None:
                raise LinkTimeout(self.url, "stop", "no reply")
            self._check("stop", reply)

    async def emergency(self) -> None:
        """``emergency``: stop the motors at once (the drone falls)."""
        self.link.send_blind("emergency", outstanding_s=0.5)
        self.phase = FlightPhase.EMERGENCY
        await asyncio.sleep(0)

    # ----------------------------------------------------------------------------- telemetry

    @property
    def telemetry(self) -> Telemetry | None:
        """Telemetry from the latest state packet and the dead-reckoned position."""
        link = self.link
        if not link.state:
            return None
        key = (link.state_n, round(time.monotonic(), 1))
        if self._tel is not None and self._tel_key == key:
            return self._tel
        s = link.state
        x, y, z = self.nav.position_now()
        lat, lon, alt = self._frame.to_geodetic(x, y, z)
        v = math.sqrt(sum(float(s.get(k, 0)) ** 2 for k in ("vgx", "vgy", "vgz"))) * 10.0
        age = time.monotonic() - link.state_t
        self._tel = Telemetry(
            time_s=(time.monotonic() - self._t0) * self.speedup, x=x, y=y, z=z, lat=lat, lon=lon,
            alt=alt, heading_deg=self.nav.heading, speed_mps=v / self.scale,
            soc=float(s.get("bat", 0)) / 100.0, voltage=3.5 + 0.0075 * float(s.get("bat", 0)),
            armed=self.phase.flying, mode=self.phase.mode if self._connected else "disconnected",
            landed=self._landed_state(s),
            gps_ok=True, ekf_ok=True, heartbeat_age_s=age,
            link_ok=age < self.opts.heartbeat_timeout_s, lag_s=age * self.speedup,
        )
        self._tel_key = key
        return self._tel

    def _landed_state(self, s: State) -> LandedState:
        if self.phase.flying:
            return LandedState.IN_AIR
        if self.phase is FlightPhase.AUTO_LANDING and airborne(s):
            return LandedState.LANDING
        return LandedState.ON_GROUND

    # ------------------------------------------------------------------------ flight phase

    def _speed_cm(self, speed_mps: float | None) -> int:
        mps = speed_mps or (self.opts.profile.speed_mps if self.opts.profile else 1.0)
        return int(min(max(round(mps * self.scale), 10), 100))

    def _localise(self) -> None:
        """On the ground before the first flight: stand where the mission pad in view says."""
        if not self.phase.flying:
            self.nav.localise()

    def _touched_down(self, ground: float) -> None:
        self.phase = FlightPhase.LANDED
        self.nav.touched_down(ground)

    def _check(self, cmd: str, reply: str) -> None:
        """Raise ``CommandDenied`` for the SDK's error replies."""
        if reply.lower() == "ok":
            return
        low = reply.lower()
        if low.startswith("error auto land"):
            self.phase = FlightPhase.AUTO_LANDING
            self.events.append("the Tello landed by itself (low battery)")
            raise CommandDenied(self.url, cmd, "the Tello landed by itself (low battery)", reply)
        if low.startswith("error motor stop"):
            self.phase = FlightPhase.LANDED
            raise CommandDenied(self.url, cmd, "the motors are stopped", reply)
        if low.startswith("out of range"):
            raise CommandDenied(self.url, cmd, "argument out of the SDK's range", reply)
        raise CommandDenied(self.url, cmd, "the Tello refused", reply)

    def _on_state(self, s: State) -> None:
        """Fold one state packet into the estimate.

        Always: the surface below (height minus ToF) and a landing the Tello made by itself.
        Only when no command is out and the packet surely follows the last reply: the heading
        from yaw, the position from the mission pad in view, the height.
        """
        phase, nav, link = self.phase, self.nav, self.link
        if phase.aloft:
            nav.track_below(s)
        if phase.aloft and not link.in_flight and not airborne(s):
            if phase.flying:
                self.events.append("the Tello landed by itself")
            fix = nav.fix(s)
            self._touched_down(nav.below if fix is None else nav.pads[fix[0]][2])
            self.phase = FlightPhase.AUTO_LANDED
            return
        if link.in_flight or self._lock.locked() or not link.settled():
            return
        nav.follow(s, on_ground=not phase.flying, aloft=phase.aloft)

    async def _keepalive(self) -> None:
        """``battery?`` every ``keepalive_s`` (vehicle clock) when flying and idle."""
        period = self.keepalive_s / self.speedup
        while True:
            await asyncio.sleep(min(period / 4, 0.5))
            idle = time.monotonic() - self.link.last_cmd_t
            if self.phase.flying and idle >= period and not self._lock.locked():
                async with self._lock:
                    with contextlib.suppress(LinkError):
                        await self.link.exchange("battery?", self.reply_base_s)
