"""The Tello EDU backend (``tello:<ip>[:port]``): the ``Vehicle`` interface on djitellopy.

Navigation follows the seed paper. At connect the drone's map position is ``opts.start`` (the
source), or the known mission pad it sees; the test-bed frame is map metres times
``opts.tello_cm_per_m``. Each ``goto`` then flies, in the default ``"rotate"`` mode (the paper's),
a turn to face the next node (``cw``/``ccw`` 1..180) and a straight ``forward`` in steps of at most
500 cm; a climb happens before the straight and a descent after it, so the drone stays at or
above the line-of-sight segment. The ``"go"`` mode flies ``go x y z speed`` instead, relative to
the mission pad in view (``go x y z speed mN``) when there is one. Where a target lies over a
mission pad (``set_mission_pads``), the drone re-centres over it with ``go 0 0 z speed mN`` when
it arrives off-centre and always before it lands. The drone is assumed to face map north at
connect (``heading_deg`` says otherwise); its heading then follows the state stream's yaw.

Every argument is checked against the SDK 2.0 limits before it is sent: moves 20..500 cm, turns
1..360, ``go`` coordinates within +-500 and not all three within +-20, speed 10..100, plain ints;
a shorter move becomes ``d + 20`` then ``20`` back, a longer one several steps.

Replies. The Tello answers a move only when it ends, so each timeout grows with the move's length
and speed (divided by ``opts.speedup`` against a sped-up emulator). djitellopy's own
``send_control_command`` re-sends after a timeout, which can fly a move twice, and it takes the
first datagram queued as the answer, which can be a late reply to an earlier command. So this
backend sends with ``send_command_without_return`` and does its own sequencing on djitellopy's
per-drone response queue: it empties the queue before each command, rejects an ``ok`` that comes
implausibly soon for the move's length, and never re-sends a move whose reply did not come. After
such a timeout it waits until the state stream shows the drone still, takes a late reply if one
arrives, and otherwise asks the state (yaw, height, the mission pad in view) whether the move
ran: yes continues, no re-sends once, cannot tell raises ``LinkTimeout``. Replies ``error``,
``error Motor Stop``, ``error Not Joystick``, ``error Auto land`` and ``out of range`` raise
``CommandDenied`` with the reply as ``result``. When idle in the air it sends ``battery?`` every
5 s (scaled by speedup) so that the Tello does not land after 15 s without a command.

State. Position is dead-reckoned from the commands and corrected from the mission pad in view;
height comes from the state's ``h`` over the roof it took off from, heading from ``yaw``, the
battery from ``bat``. Replies and state come on two sockets read by two djitellopy threads, so
the backend trusts a state packet only from the second one after a reply (the first may have
left the drone just before the move ended).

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
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from links.kinematics import LocalFrame
from links.options import VehicleOptions
from links.vehicle import (
    BadVehicleUrl,
    CommandDenied,
    LandedState,
    LinkError,
    LinkTimeout,
    Telemetry,
    Vehicle,
)

DEFAULT_IP = "192.168.10.1"
TELLO_PORT = 8889
MAX_STEP_CM = 500
MIN_STEP_CM = 20
ASSUMED_YAW_DPS = 90.0  # for timeouts and plausibility
TAKEOFF_S = 8.0  # a real Tello needs about 5 s to lift off and stabilise
ERROR_REPLIES = ("error", "out of range", "unknown command")

State = dict[str, Any]


def _wrap180(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


def split_steps(total_cm: float, *, first: int = 1) -> list[int]:
    """Integer move lengths within the SDK's 20..500 cm that add up to ``round(total_cm)``.

    Under 20 cm it takes two moves, the first towards ``first`` (+1: up or forward, -1: back):
    ``[d + 20, -20]`` or ``[-20, d + 20]``, so a vertical nudge goes up before down and a
    horizontal one backs off along the flown segment before it overshoots. 0 cm: no move.
    """
    d = round(abs(total_cm))
    sign = 1 if total_cm >= 0 else -1
    if d == 0:
        return []
    if d < MIN_STEP_CM:
        pair = [sign * (d + MIN_STEP_CM), -sign * MIN_STEP_CM]
        return pair if (pair[0] > 0) == (first > 0) else pair[::-1]
    n = math.ceil(d / MAX_STEP_CM)
    base, extra = divmod(d, n)
    return [sign * (base + (1 if i < extra else 0)) for i in range(n)]


def split_go(vec: tuple[float, float, float]) -> list[tuple[int, int, int]]:
    """``go`` vectors within +-500 per axis, none with all three within +-20, summing to ``vec``."""
    v = tuple(round(c) for c in vec)
    if v == (0, 0, 0):
        return []
    n = max(1, math.ceil(max(abs(c) for c in v) / MAX_STEP_CM))
    steps: list[tuple[int, int, int]] = []
    done = [0, 0, 0]
    for i in range(1, n + 1):
        nxt = [round(c * i / n) for c in v]
        steps.append((nxt[0] - done[0], nxt[1] - done[1], nxt[2] - done[2]))
        done = nxt
    out: list[tuple[int, int, int]] = []
    for s in steps:
        if all(abs(c) <= MIN_STEP_CM for c in s):
            k = 0 if abs(s[0]) >= max(abs(s[1]), abs(s[2])) else (1 if abs(s[1]) >= abs(s[2])
                                                                  else 2)
            sign = 1 if s[k] >= 0 else -1
            bump = [0, 0, 0]
            bump[k] = sign * (MIN_STEP_CM + 5)
            out.append((s[0] + bump[0], s[1] + bump[1], s[2] + bump[2]))
            out.append((-bump[0], -bump[1], -bump[2]))
        else:
            out.append(s)
    return out


def check_sdk(cmd: str) -> None:
    """Raise ValueError when ``cmd`` breaks an SDK 2.0 argument limit (our own guard)."""
    words = cmd.split()
    name, args = words[0], words[1:]
    nums = [int(a) for a in args if not a.startswith("m")]
    ok = True
    if name in ("up", "down", "left", "right", "forward", "back"):
        ok = len(nums) == 1 and MIN_STEP_CM <= nums[0] <= MAX_STEP_CM
    elif name in ("cw", "ccw"):
        ok = len(nums) == 1 and 1 <= nums[0] <= 360
    elif name == "speed":
        ok = len(nums) == 1 and 10 <= nums[0] <= 100
    elif name == "go":
        x, y, z, speed = nums
        ok = (all(-MAX_STEP_CM <= c <= MAX_STEP_CM for c in (x, y, z)) and 10 <= speed <= 100
              and not all(-MIN_STEP_CM <= c <= MIN_STEP_CM for c in (x, y, z)))
    if not ok:
        msg = f"SDK limits broken by {cmd!r}"
        raise ValueError(msg)


@dataclass(frozen=True, slots=True)
class _Sent:
    """A command as sent, when, and what came back (None: nothing)."""

    cmd: str
    wall_s: float
    reply: str | None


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
        self.mode = opts.tello_mode
        self.scale = opts.tello_cm_per_m
        self.speedup = opts.speedup if opts.speedup > 0 else 1.0
        self.heading_deg0 = heading_deg
        self.reply_base_s = reply_base_s
        self.keepalive_s = keepalive_s
        self.recentre_cm = recentre_cm
        self.sent: list[_Sent] = []
        self.events: list[str] = []
        self._frame = LocalFrame(opts.origin)
        self._tello: Any = None
        self._lock = asyncio.Lock()
        self._tasks: list[asyncio.Task[None]] = []
        self._pads: dict[int, tuple[float, float, float]] = {}
        self._pos = list(opts.start)
        self._ground_z = opts.start[2]
        self._below = opts.start[2]  # the surface under the drone, from the ToF when flying
        self._z_ref = opts.start[2]
        self._heading = heading_deg % 360.0
        self._yaw0: int | None = None
        self._home: tuple[float, float, float] | None = None
        self._flying = False
        self._auto_landing = False  # the Tello is landing by itself (battery, idle)
        self._mode = "disconnected"
        self._in_flight = False
        self._epoch = 0  # hold/emergency bump it: a command of an older epoch is interrupted
        self._outstanding_until = 0.0
        self._last_cmd_t = 0.0
        self._last_reply_t = 0.0
        self._state: State = {}
        self._state_t = 0.0
        self._state_n = 0  # packets seen: the telemetry cache key
        self._fresh_n = 0  # ``_state_n`` when the last reply came
        self._t0 = time.monotonic()
        self._tel: Telemetry | None = None
        self._tel_key: tuple[int, float] | None = None
        self._leg: tuple[list[float], tuple[float, float, float], float, float] | None = None
        self._speed_set: int | None = None

    # ---------------------------------------------------------------------------- lifecycle

    async def connect(self, timeout_s: float = 10.0) -> None:
        """Enter SDK mode, wait for the state stream, switch mission pads on (``mon``)."""
        if self._tello is None:
            self._tello_cls.LOGGER.setLevel(logging.WARNING)
            try:
                tello = self._tello_cls(host=self.ip, retry_count=1)
            except OSError as exc:
                msg = (f"cannot bind djitellopy's UDP ports 8889/8890 ({exc.strerror}); "
                       "is another Tello client running?")
                raise LinkError(self.url, "connect", msg) from exc
            tello.address = (self.ip, self.port)  # public attribute: where commands go
            self._tello = tello
            self._tasks.append(asyncio.ensure_future(self._watch()))
        deadline = time.monotonic() + timeout_s
        reply = None
        while reply is None and time.monotonic() < deadline:
            reply = await self._exchange("command", min(1.0, deadline - time.monotonic()))
        if reply is None:
            raise LinkTimeout(self.url, "command", f"no reply in {timeout_s:.1f} s")
        self._check("command", reply)
        while not self._state and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        if not self._state:
            msg = f"no state packet on port 8890 in {timeout_s:.1f} s"
            raise LinkTimeout(self.url, "connect", msg)
        self._yaw0 = int(self._state.get("yaw", 0))
        for cmd in ("mon", "mdirection 0"):
            try:
                await self._setting(cmd)
            except CommandDenied as exc:
                self.events.append(f"mission pads unavailable: {exc}")
                break
        self._mode = "landed"
        await self._fresh_state()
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
        if self._tello is not None:
            self._tello.end()
            self._tello = None
        self._mode = "disconnected"

    def set_mission_pads(self, pads: dict[int, tuple[float, float, float]]) -> None:
        """The mission pads on the map: id -> local (x, y, z) metres of the pad's centre."""
        self._pads = {int(k): (float(v[0]), float(v[1]), float(v[2])) for k, v in pads.items()}
        if not self._flying and self._home is None:
            self._localise()

    # ------------------------------------------------------------------------------ commands

    async def arm(self) -> None:
        """Nothing to do: a Tello arms when it takes off."""

    async def disarm(self) -> None:
        """Nothing to do: a Tello disarms when it lands."""

    async def takeoff(self, height_m: float) -> None:
        """``takeoff``, then up or down to ``height_m`` above where it stood."""
        async with self._lock:
            if self._flying:
                raise CommandDenied(self.url, "takeoff", "already flying", "flying")
            if self._home is None:
                self._home = (self._pos[0], self._pos[1], self._pos[2])
            self._z_ref = self._ground_z
            self._mode = "takeoff"
            await self._control("takeoff", TAKEOFF_S, min_s=0.0,
                                expect=lambda b, a: self._took_off(a))
            self._flying = True
            self._mode = "flying"
            state = await self._fresh_state()
            h = float(state.get("h", 80))
            self._pos[2] = self._z_ref + h / self.scale
            await self._vertical(height_m * self.scale - h, tolerance_cm=5.0)

    async def goto(
        self, x: float, y: float, z: float, *, speed_mps: float | None = None,
        tolerance_m: float = 1.0,
    ) -> None:
        """Fly to local (x, y, z) m: turn-then-forward (``rotate``) or ``go``; see the module."""
        async with self._lock:
            if not self._flying:
                raise CommandDenied(self.url, "goto", "the Tello is not flying", "not flying")
            speed = self._speed_cm(speed_mps)
            tol_cm = max(tolerance_m * self.scale, 1.0)
            if self.mode == "go":
                await self._fly_go((x, y, z), speed, tol_cm)
            else:
                await self._fly_rotate((x, y, z), speed, tol_cm)
            pad = self._pad_at(x, y)
            if pad is not None:
                await self._recentre(pad, speed, always=False)

    async def land(self) -> None:
        """Re-centre over the mission pad in view (``go 0 0 z speed mN``), then ``land``."""
        async with self._lock:
            if not self._flying:
                return
            pad = self._pad_seen()
            if pad is not None:
                await self._recentre(pad, self._speed_cm(None), always=True)
            state = await self._fresh_state()
            tof = float(state.get("tof", 10))
            fix = self._pad_state(state)
            ground = self._pads[fix[0]][2] if fix else self._pos[2] - tof / self.scale
            self._mode = "landing"
            height_cm = max(tof, 20.0)
            await self._control("land", (1.5 * height_cm / 40.0 + 3.0),
                                expect=lambda b, a: not self._airborne(a))
            self._touched_down(ground)

    async def return_home(self) -> None:
        """Fly back over the source at the current height, then land there."""
        if self._home is None or not self._flying:
            raise CommandDenied(self.url, "return_home", "the Tello is not flying", "not flying")
        hx, hy, hz = self._home
        await self.goto(hx, hy, max(self._pos[2], hz + MIN_STEP_CM / self.scale),
                        tolerance_m=0.1)
        await self.land()

    async def hold(self) -> None:
        """``stop``: hover in place, interrupting a move in progress."""
        self._epoch += 1
        async with self._lock:
            reply = await self._exchange("stop", self.reply_base_s + 1.0, settle=False)
            self._outstanding_until = time.monotonic() + 0.3
            if reply is None:
                raise LinkTimeout(self.url, "stop", "no reply")
            self._check("stop", reply)

    async def emergency(self) -> None:
        """``emergency``: stop the motors at once (the drone falls)."""
        self._epoch += 1
        tello = self._require("emergency")
        tello.send_command_without_return("emergency")
        self.sent.append(_Sent("emergency", time.monotonic(), None))
        self._flying = False
        self._mode = "emergency"
        self._outstanding_until = time.monotonic() + 0.5
        await asyncio.sleep(0)

    # ----------------------------------------------------------------------------- telemetry

    @property
    def telemetry(self) -> Telemetry | None:
        """Telemetry from the latest state packet and the dead-reckoned position."""
        if not self._state:
            return None
        key = (self._state_n, round(time.monotonic(), 1))
        if self._tel is not None and self._tel_key == key:
            return self._tel
        s = self._state
        x, y, z = self._position_now()
        lat, lon, alt = self._frame.to_geodetic(x, y, z)
        v = math.sqrt(sum(float(s.get(k, 0)) ** 2 for k in ("vgx", "vgy", "vgz"))) * 10.0
        age = time.monotonic() - self._state_t
        self._tel = Telemetry(
            time_s=(time.monotonic() - self._t0) * self.speedup, x=x, y=y, z=z, lat=lat, lon=lon,
            alt=alt, heading_deg=self._heading_now(), speed_mps=v / self.scale,
            soc=float(s.get("bat", 0)) / 100.0, voltage=3.5 + 0.0075 * float(s.get("bat", 0)),
            armed=self._flying, mode=self._mode,
            landed=self._landed_state(s),
            gps_ok=True, ekf_ok=True, heartbeat_age_s=age,
            link_ok=age < self.opts.heartbeat_timeout_s,
        )
        self._tel_key = key
        return self._tel

    def _landed_state(self, s: State) -> LandedState:
        if self._flying:
            return LandedState.IN_AIR
        if self._auto_landing and self._airborne(s):
            return LandedState.LANDING
        return LandedState.ON_GROUND

    # ------------------------------------------------------------------------------ flying

    def _speed_cm(self, speed_mps: float | None) -> int:
        mps = speed_mps or (self.opts.profile.speed_mps if self.opts.profile else 1.0)
        return int(min(max(round(mps * self.scale), 10), 100))

    async def _fly_rotate(
        self, target: tuple[float, float, float], speed: int, tol_cm: float
    ) -> None:
        dx = (target[0] - self._pos[0]) * self.scale
        dy = (target[1] - self._pos[1]) * self.scale
        dz = (target[2] - self._pos[2]) * self.scale
        horiz = math.hypot(dx, dy)
        if dz > 0:
            await self._vertical(dz, tolerance_cm=min(tol_cm, 5.0))
        if horiz >= min(tol_cm, MIN_STEP_CM):
            await self._face(math.degrees(math.atan2(dx, dy)))
            await self._set_speed(speed)
            for step in split_steps(horiz, first=-1):
                word = "forward" if step > 0 else "back"
                await self._move(f"{word} {abs(step)}", abs(step), speed)
                self._advance(step, 0, 0)
        if dz < 0:
            await self._vertical(dz, tolerance_cm=min(tol_cm, 5.0))

    async def _fly_go(self, target: tuple[float, float, float], speed: int, tol_cm: float) -> None:
        pad = self._pad_seen()
        if pad is not None:
            px, py, pz = self._pads[pad]
            rel = tuple(round((t - p) * self.scale) for t, p in zip(target, (px, py, pz),
                                                                     strict=True))
            if (all(abs(c) <= MAX_STEP_CM for c in rel)
                    and not all(abs(c) <= MIN_STEP_CM for c in rel)):
                cmd = f"go {rel[0]} {rel[1]} {rel[2]} {speed} m{pad}"
                dist = math.dist(self._pos, target) * self.scale
                await self._move(cmd, dist, speed)
                self._pos = [px + rel[0] / self.scale, py + rel[1] / self.scale,
                             pz + rel[2] / self.scale]
                return
        dx = (target[0] - self._pos[0]) * self.scale
        dy = (target[1] - self._pos[1]) * self.scale
        dz = (target[2] - self._pos[2]) * self.scale
        if math.sqrt(dx * dx + dy * dy + dz * dz) < min(tol_cm, MIN_STEP_CM):
            return
        h = math.radians(self._heading)
        fwd = dx * math.sin(h) + dy * math.cos(h)
        left = -(dx * math.cos(h) - dy * math.sin(h))
        for sx, sy, sz in split_go((fwd, left, dz)):
            await self._move(f"go {sx} {sy} {sz} {speed}", math.sqrt(sx * sx + sy * sy + sz * sz),
                             speed)
            self._advance(sx, -sy, sz)

    async def _recentre(self, mid: int, speed: int, *, always: bool) -> None:
        """``go 0 0 z speed mN`` over pad ``mid`` when it is in view and the drone is off-centre."""
        state = await self._fresh_state()
        if int(state.get("mid", -1)) != mid:
            return
        off = math.hypot(float(state.get("x", 0)), float(state.get("y", 0)))
        height = round(float(state.get("z", 0)))
        if (not always and off <= self.recentre_cm) or height <= MIN_STEP_CM:
            return
        height = min(height, MAX_STEP_CM)
        await self._move(f"go 0 0 {height} {speed} m{mid}", max(off, 1.0), speed)
        px, py, pz = self._pads[mid]
        self._pos = [px, py, pz + height / self.scale]

    async def _vertical(self, dz_cm: float, *, tolerance_cm: float) -> None:
        if abs(dz_cm) < tolerance_cm:
            return
        for step in split_steps(dz_cm):
            word = "up" if step > 0 else "down"

            def expect(b: State, a: State, s: int = step) -> bool | None:
                return self._changed(b, a, "h", s, 10.0)

            await self._control(f"{word} {abs(step)}", self._move_time(abs(step), 50.0),
                                min_s=0.3 * abs(step) / 100.0, expect=expect)
            self._pos[2] += step / self.scale

    async def _face(self, bearing: float) -> None:
        delta = round(_wrap180(bearing - self._heading))
        if delta == 0:
            return
        word = "cw" if delta > 0 else "ccw"
        await self._control(
            f"{word} {abs(delta)}", self._move_time(abs(delta), ASSUMED_YAW_DPS / 3.0),
            min_s=0.3 * abs(delta) / 360.0,
            expect=lambda b, a: self._turned(b, a, delta),
        )
        self._heading = (self._heading + delta) % 360.0

    async def _set_speed(self, speed: int) -> None:
        if self._speed_set != speed:
            await self._setting(f"speed {speed}")
            self._speed_set = speed

    async def _move(self, cmd: str, dist_cm: float, speed: int) -> None:
        """A horizontal move: timeout by length and speed; checked on the pad in view if lost."""
        before = (self._pos[0], self._pos[1], self._pos[2])
        self._leg = (list(before), self._predict(cmd, before), time.monotonic(),
                     dist_cm / speed / self.speedup)
        try:
            await self._control(cmd, self._move_time(dist_cm, speed),
                                min_s=0.3 * dist_cm / speed,
                                expect=lambda b, a: self._moved(b, a, cmd, before))
        except LinkError:
            # cut short (hold, auto-land) or refused at once: where the elapsed time puts it
            self._pos = list(self._position_now())
            raise
        finally:
            self._leg = None

    def _predict(self, cmd: str, pos: tuple[float, float, float]) -> tuple[float, float, float]:
        """Where ``cmd`` takes the drone from ``pos`` (local metres)."""
        words = cmd.split()
        nums = [int(w) for w in words[1:] if not w.startswith("m")]
        if words[0] == "go" and words[-1].startswith("m"):
            px, py, pz = self._pads[int(words[-1][1:])]
            return (px + nums[0] / self.scale, py + nums[1] / self.scale,
                    pz + nums[2] / self.scale)
        h = math.radians(self._heading)
        if words[0] == "go":
            fwd, left, up = nums[:3]
        else:
            fwd, left, up = {"forward": (nums[0], 0, 0), "back": (-nums[0], 0, 0)}.get(
                words[0], (0, 0, 0))
        ex = fwd * math.sin(h) - left * math.cos(h)
        ey = fwd * math.cos(h) + left * math.sin(h)
        return (pos[0] + ex / self.scale, pos[1] + ey / self.scale, pos[2] + up / self.scale)

    def _advance(self, fwd: float, right: float, up: float) -> None:
        h = math.radians(self._heading)
        self._pos[0] += (fwd * math.sin(h) + right * math.cos(h)) / self.scale
        self._pos[1] += (fwd * math.cos(h) - right * math.sin(h)) / self.scale
        self._pos[2] += up / self.scale

    def _move_time(self, amount: float, rate: float) -> float:
        """Seconds (vehicle clock) a move of ``amount`` at ``rate`` may take, generously."""
        return 1.5 * amount / rate + 2.0

    # ------------------------------------------------------------------------ state checks

    def _pad_state(self, s: State) -> tuple[int, float, float, float] | None:
        mid = int(s.get("mid", -1))
        if mid not in self._pads:
            return None
        return mid, float(s.get("x", 0)), float(s.get("y", 0)), float(s.get("z", 0))

    def _moved(
        self, b: State, a: State, cmd: str, start: tuple[float, float, float]
    ) -> bool | None:
        """Did ``cmd`` run? Judged on the mission pad in view before and after; None: unknown."""
        after = self._pad_state(a)
        if after is None:
            return None
        mid, x, y, _ = after
        px, py, _ = self._pads[mid]
        here = (px + x / self.scale, py + y / self.scale)
        goal = self._predict(cmd, start)
        if math.dist(here, goal[:2]) * self.scale <= 25.0:
            return True
        if math.dist(here, start[:2]) * self.scale <= 5.0:
            return False
        return None

    @staticmethod
    def _changed(b: State, a: State, key: str, expected: float, tol: float) -> bool | None:
        if key not in a or key not in b:
            return None
        d = float(a[key]) - float(b[key])
        if abs(d - expected) <= tol:
            return True
        return False if abs(d) <= 2.0 else None

    @staticmethod
    def _turned(b: State, a: State, delta: float) -> bool | None:
        if "yaw" not in a or "yaw" not in b:
            return None
        d = _wrap180(float(a["yaw"]) - float(b["yaw"]))
        if abs(_wrap180(d - delta)) <= 5.0:
            return True
        return False if abs(d) <= 2.0 else None

    @staticmethod
    def _airborne(s: State) -> bool:
        return (int(s.get("h", 0)) > 0 or int(s.get("tof", 10)) > 10
                or int(s.get("vgz", 0)) != 0)

    def _took_off(self, s: State) -> bool | None:
        return self._airborne(s)  # still on the ground: ``takeoff`` never arrived, send again

    def _touched_down(self, ground: float) -> None:
        self._flying = False
        self._mode = "landed"
        self._ground_z = ground
        self._pos[2] = ground
        self._speed_set = None

    # ------------------------------------------------------------------------ the exchange

    def _require(self, cmd: str) -> Any:
        if self._tello is None:
            raise LinkError(self.url, cmd, "not connected")
        return self._tello

    def _responses(self) -> list[bytes]:
        tello = self._require("read")
        queue: list[bytes] = tello.get_own_udp_object()["responses"]
        return queue

    async def _settle(self) -> None:
        """Wait out a reply still owed to an interrupted or timed-out command; discard it."""
        queue = self._responses()
        while time.monotonic() < self._outstanding_until and not queue:
            await asyncio.sleep(0.01)
        if queue:
            stale = [r.decode("utf-8", "replace").strip() for r in queue]
            queue.clear()
            self.events.append(f"discarded late replies {stale}")
        self._outstanding_until = 0.0

    async def _exchange(
        self, cmd: str, timeout_s: float, *, min_s: float = 0.0, settle: bool = True,
    ) -> str | None:
        """Send ``cmd`` once and return its reply, or None after ``timeout_s`` wall seconds.

        ``min_s``: an ``ok`` sooner than this cannot be this move's; it is a stale reply.
        """
        tello = self._require(cmd)
        if settle:
            await self._settle()
        check_sdk(cmd)
        queue = self._responses()
        if queue:
            self.events.append(f"discarded stale replies before {cmd!r}")
            queue.clear()
        t0 = time.monotonic()
        epoch = self._epoch
        self._in_flight = True
        self._last_cmd_t = t0
        try:
            tello.send_command_without_return(cmd)
            while True:
                while queue:
                    text = queue.pop(0).decode("utf-8", "replace").strip()
                    if text == "ok" and time.monotonic() - t0 < min_s:
                        self.events.append(f"ignored an early 'ok' to {cmd!r} (stale)")
                        continue
                    if self._stale_kind(cmd, text):
                        self.events.append(f"ignored {text!r} to {cmd!r} (a stale reply)")
                        continue
                    self._last_reply_t = time.monotonic()
                    self.sent.append(_Sent(cmd, t0, text))
                    return text
                if time.monotonic() - t0 > timeout_s:
                    self.sent.append(_Sent(cmd, t0, None))
                    return None
                if self._epoch != epoch:
                    self._outstanding_until = t0 + timeout_s
                    self.sent.append(_Sent(cmd, t0, None))
                    raise LinkError(self.url, cmd, "interrupted")
                await asyncio.sleep(0.004)
        except asyncio.CancelledError:
            self._outstanding_until = t0 + timeout_s
            raise
        finally:
            self._in_flight = False
            self._fresh_n = self._state_n

    @staticmethod
    def _stale_kind(cmd: str, text: str) -> bool:
        """A reply of the wrong kind: ``ok`` to a read, a read's value to a control command."""
        low = text.lower()
        if cmd.endswith("?"):
            return low == "ok"
        return not (low == "ok" or low.startswith(ERROR_REPLIES))

    async def _setting(self, cmd: str, attempts: int = 3) -> None:
        """An idempotent command (``mon``, ``speed x``...): safe to re-send on timeout."""
        for _ in range(attempts):
            reply = await self._exchange(cmd, self.reply_base_s)
            if reply is not None:
                self._check(cmd, reply)
                return
        raise LinkTimeout(self.url, cmd, f"no reply after {attempts} tries")

    async def _control(
        self, cmd: str, vehicle_s: float, *, min_s: float = 0.0,
        expect: Callable[[State, State], bool | None] | None = None,
    ) -> None:
        """A non-idempotent command: sent once; a lost reply is resolved on the state stream."""
        timeout = vehicle_s / self.speedup + self.reply_base_s
        before = dict(self._state)
        reply = await self._exchange(cmd, timeout, min_s=min_s / self.speedup)
        if reply is None:
            reply = await self._after_timeout(cmd, timeout, before, expect)
        self._check(cmd, reply)

    async def _after_timeout(
        self, cmd: str, timeout: float, before: State,
        expect: Callable[[State, State], bool | None] | None,
    ) -> str:
        queue = self._responses()
        end = time.monotonic() + timeout  # at most one more timeout for the drone to come still
        still = 0
        while time.monotonic() < end and still < 3 and not queue:
            state = await self._next_state()
            moving = any(abs(int(state.get(k, 0))) > 0 for k in ("vgx", "vgy", "vgz"))
            still = 0 if moving else still + 1
        grace = time.monotonic() + self.reply_base_s / 2
        while not queue and time.monotonic() < grace:
            await asyncio.sleep(0.01)
        if queue:
            text = queue.pop(0).decode("utf-8", "replace").strip()
            self.events.append(f"late reply {text!r} to {cmd!r}")
            return text
        verdict = expect(before, await self._fresh_state()) if expect else None
        if verdict is True:
            self.events.append(f"reply to {cmd!r} lost; the state shows that it ran")
            return "ok"
        if verdict is False:
            self.events.append(f"{cmd!r} did not run (lost on the way); sent again")
            reply = await self._exchange(cmd, timeout)
            if reply is not None:
                return reply
        msg = (f"no reply in {timeout:.1f} s and the state cannot tell whether it ran; "
               "not re-sent (it could run twice)")
        raise LinkTimeout(self.url, cmd, msg)

    def _check(self, cmd: str, reply: str) -> None:
        """Raise ``CommandDenied`` for the SDK's error replies."""
        if reply.lower() == "ok":
            return
        low = reply.lower()
        if low.startswith("error auto land"):
            self._flying = False
            self._auto_landing = True
            self._mode = "auto-land"
            self.events.append("the Tello landed by itself (low battery)")
            raise CommandDenied(self.url, cmd, "the Tello landed by itself (low battery)", reply)
        if low.startswith("error motor stop"):
            self._flying = False
            self._mode = "landed"
            raise CommandDenied(self.url, cmd, "the motors are stopped", reply)
        if low.startswith("out of range"):
            raise CommandDenied(self.url, cmd, "argument out of the SDK's range", reply)
        raise CommandDenied(self.url, cmd, "the Tello refused", reply)

    # ----------------------------------------------------------------- background and state

    def _settled(self) -> bool:
        """Whether the latest state packet was surely sent after the last reply.

        State and replies come on two sockets read by two threads, so the first packet seen
        after a reply may have left the drone just before it; packets are 100 ms apart, so the
        second one cannot have.
        """
        return self._state_n >= self._fresh_n + 2

    async def _fresh_state(self, wait_s: float = 0.5) -> State:
        """A state packet sent after the last reply (or the latest one after ``wait_s``)."""
        end = time.monotonic() + wait_s
        while not self._settled() and time.monotonic() < end:
            await asyncio.sleep(0.005)
        return self._state

    async def _next_state(self, wait_s: float = 0.4) -> State:
        """The next state packet to arrive (or the latest one after ``wait_s``)."""
        seen = self._state_n
        end = time.monotonic() + wait_s
        while self._state_n <= seen and time.monotonic() < end:
            await asyncio.sleep(0.005)
        return self._state

    async def _watch(self) -> None:
        """Follow djitellopy's state slot: packet times, heading, pad fixes, self-landing."""
        last: State | None = None
        while True:
            tello = self._tello
            if tello is None:
                return
            with contextlib.suppress(KeyError):
                s = tello.get_current_state()
                if s and s is not last:
                    last = s
                    self._state = s
                    self._state_n += 1
                    self._state_t = time.monotonic()
                    self._on_state(s)
            await asyncio.sleep(0.01)

    def _on_state(self, s: State) -> None:
        """Fold one state packet into the estimate.

        Always: the surface below (height minus ToF) and a landing the Tello made by itself.
        Only when no command is out and the packet surely follows the last reply: the heading
        from yaw, the position from the mission pad in view, the height.
        """
        aloft = self._flying or self._auto_landing
        if aloft and float(s.get("tof", 0)) > 20:  # the ToF clamps near the ground
            self._below = self._z_ref + (float(s.get("h", 0)) - float(s.get("tof", 0))) / self.scale
        fix = self._pad_state(s)
        if aloft and not self._in_flight and not self._airborne(s):
            if self._flying:
                self.events.append("the Tello landed by itself")
            self._touched_down(self._below if fix is None else self._pads[fix[0]][2])
            self._auto_landing = False
            self._mode = "auto-land"
            return
        if self._in_flight or self._lock.locked() or not self._settled():
            return
        if self._yaw0 is not None and "yaw" in s:
            self._heading = (self.heading_deg0 + float(s["yaw"]) - self._yaw0) % 360.0
        if fix is not None:
            mid, x, y, _ = fix
            px, py, pz = self._pads[mid]
            self._pos[0], self._pos[1] = px + x / self.scale, py + y / self.scale
            if not self._flying:
                self._ground_z = pz
                self._pos[2] = pz
        if aloft:
            self._pos[2] = self._z_ref + float(s.get("h", 0)) / self.scale

    async def _keepalive(self) -> None:
        """``battery?`` every ``keepalive_s`` (vehicle clock) when flying and idle."""
        period = self.keepalive_s / self.speedup
        while True:
            await asyncio.sleep(min(period / 4, 0.5))
            idle = time.monotonic() - self._last_cmd_t
            if self._flying and idle >= period and not self._lock.locked():
                async with self._lock:
                    with contextlib.suppress(LinkError):
                        await self._exchange("battery?", self.reply_base_s)

    # ---------------------------------------------------------------------------- helpers

    def _pad_at(self, x: float, y: float) -> int | None:
        """The mission pad under local (x, y), within 30 test-bed cm."""
        for mid, (px, py, _) in self._pads.items():
            if math.hypot(x - px, y - py) * self.scale <= 30.0:
                return mid
        return None

    def _pad_seen(self) -> int | None:
        fix = self._pad_state(self._state)
        return fix[0] if fix else None

    def _localise(self) -> None:
        """On the ground before the first flight: stand where the mission pad in view says."""
        fix = self._pad_state(self._state)
        if fix is None or self._flying:
            return
        mid, x, y, _ = fix
        px, py, pz = self._pads[mid]
        self._pos = [px + x / self.scale, py + y / self.scale, pz]
        self._ground_z = self._z_ref = pz

    def _position_now(self) -> tuple[float, float, float]:
        leg = self._leg
        if leg is None or leg[3] <= 0:
            return (self._pos[0], self._pos[1], self._pos[2])
        start, end, t0, dur = leg
        f = min(max((time.monotonic() - t0) / dur, 0.0), 1.0)
        return (start[0] + (end[0] - start[0]) * f, start[1] + (end[1] - start[1]) * f,
                start[2] + (end[2] - start[2]) * f)

    def _heading_now(self) -> float:
        return self._heading
