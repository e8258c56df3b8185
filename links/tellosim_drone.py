"""The emulated Tello EDU itself: its state, its SDK 2.0 command handlers and its physics
(moves at the commanded speed, the battery drained with ``planners.energy``, landing by itself
at low battery or after ``idle_land_s`` idle in the air). ``links.tellosim`` puts it behind a
UDP socket; this module knows nothing of sockets and answers through the ``reply`` it is given.

Frames: the world is east-north-up centimetres. Mission pads are laid with their x axis to the
east and y to the north, so the pad-relative ``x, y, z`` of the state and of ``go ... mN`` are
world offsets from the pad (z the height above it). The body frame of moves and of plain ``go``
is x forward, y left, z up; ``yaw`` grows clockwise from the heading at power-on. The ground is
the floor (z = 0) except over a pad, whose top is the roof it sits on.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from planners.energy import PROFILES, DroneProfile, drain_rate

TAKEOFF_CM = 80.0  # a Tello hovers about 80 cm up after ``takeoff``
CLIMB_CMPS = 50.0  # take-off and landing vertical speed
YAW_DPS = 90.0  # rotation rate of cw/ccw
GROUND_TOF_CM = 10  # the ToF sensor's smallest reading (on the ground)
MOVES = {"up", "down", "left", "right", "forward", "back"}
CONTROL = MOVES | {"cw", "ccw", "go", "jump", "takeoff", "land"}
SETTINGS = {"command", "keepalive", "mon", "moff", "mdirection", "speed"}

# Documented SDK replies.
OK = "ok"
ERROR = "error"
MOTOR_STOP = "error Motor Stop"
NOT_JOYSTICK = "error Not Joystick"
AUTO_LAND = "error Auto land"
OUT_OF_RANGE = "out of range"
NO_MARKER = "error No valid marker"


@dataclass(frozen=True, slots=True)
class MissionPad:
    """A Tello EDU mission pad: id 1..8 and its centre, world centimetres (z: the roof top)."""

    mid: int
    x: float
    y: float
    z: float


@dataclass(slots=True)
class Received:
    """One datagram the emulator got, and what it answered (None: no reply sent)."""

    wall_s: float
    sim_s: float
    text: str
    reply: str | None = None
    executed: bool = False  # a control command that ran (moved the drone or changed a mode)
    in_range: bool = True  # False when its arguments broke the SDK's limits


@dataclass(slots=True)
class _Activity:
    """A timed manoeuvre: interpolates position and heading; replies when it ends."""

    kind: str
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    heading0: float
    heading1: float
    duration: float
    record: Received | None
    addr: tuple[str, int] | None
    elapsed: float = 0.0
    then_land: bool = False
    jump_to: str = ""  # jump: the second pad's token, re-centred over at the end
    jump_yaw: float = 0.0


def _wrap180(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0

def check_args(cmd: str, args: list[str], nums: list[int]) -> str | None:
    """The SDK 2.0 argument limits: ``out of range`` (or ``error``) when broken."""
    if cmd in MOVES:
        return None if len(nums) == 1 and 20 <= nums[0] <= 500 else OUT_OF_RANGE
    if cmd in ("cw", "ccw"):
        return None if len(nums) == 1 and 1 <= nums[0] <= 360 else OUT_OF_RANGE
    pads = [a for a in args if a.startswith("m")]
    if cmd == "go":
        if len(nums) != 4 or len(pads) > 1:
            return ERROR
    elif cmd == "jump":
        if len(nums) != 5 or len(pads) != 2:
            return ERROR
        if not 0 <= nums[4] <= 360:
            return OUT_OF_RANGE
    x, y, z, speed = nums[:4]
    if not all(-500 <= v <= 500 for v in (x, y, z)) or not 10 <= speed <= 100:
        return OUT_OF_RANGE
    if all(-20 <= v <= 20 for v in (x, y, z)):
        return OUT_OF_RANGE
    for p in pads:
        try:
            mid = int(p[1:])
        except ValueError:
            return ERROR
        if not (1 <= mid <= 8 or mid in (-1, -2)):
            return OUT_OF_RANGE
    return None


Addr = tuple[str, int]
Reply = Callable[[Received | None, Addr | None, str], None]  # answer a datagram (None: nobody)


class TelloDrone:
    """The emulated Tello EDU: state, SDK command handlers, physics; no socket.

    ``pads`` are ``(mission_pad id, x, y, z)`` in centimetres, each on a round roof of
    ``roof_radius_cm``; the drone stands on ``start_pad`` (or at ``start``) facing ``heading_deg``
    (compass, 0 = north). ``drift`` makes horizontal moves overshoot by that fraction, as a real
    Tello drifts. ``reply`` sends an answer to a command's sender (at once or when a move ends).
    """

    def __init__(
        self, reply: Reply, *, pads: Sequence[tuple[int, float, float, float] | MissionPad] = (),
        start_pad: int | None = None, start: tuple[float, float, float] | None = None,
        heading_deg: float = 0.0, profile: DroneProfile | str = "tello-edu", soc: float = 1.0,
        auto_land_soc: float = 0.08, idle_land_s: float = 15.0,
        detect_radius_cm: float = 60.0, detect_height_cm: float = 300.0,
        roof_radius_cm: float = 25.0, drift: float = 0.0, serial: str = "0TQZK5JED02VKA",
    ) -> None:
        self.reply = reply
        self.pads = tuple(p if isinstance(p, MissionPad) else MissionPad(int(p[0]), *map(
            float, p[1:])) for p in pads)
        for p in self.pads:
            if not 1 <= p.mid <= 8:
                msg = f"mission pad id {p.mid} is not in 1..8"
                raise ValueError(msg)
        self.profile = PROFILES[profile] if isinstance(profile, str) else profile
        self.auto_land_soc = auto_land_soc
        self.idle_land_s = idle_land_s
        self.detect_radius_cm = detect_radius_cm
        self.detect_height_cm = detect_height_cm
        self.roof_radius_cm = roof_radius_cm
        self.drift = drift
        self.serial = serial
        if start is None:
            pad = self._pad(start_pad) if start_pad is not None else None
            if start_pad is not None and pad is None:
                msg = f"start_pad {start_pad} is not one of the mission pads"
                raise ValueError(msg)
            start = (pad.x, pad.y, pad.z) if pad else (0.0, 0.0, 0.0)
        self.x, self.y, self.z = start
        self.z = max(self.z, self._ground(self.x, self.y))
        self.heading0 = heading_deg % 360.0
        self.heading = self.heading0
        self.soc = soc
        self.flying = False
        self.motor_s = 0.0
        self.takeoff_z = self.z
        self.sim_s = 0.0
        self.busy_s = 0.0  # simulated seconds spent in manoeuvres (take-off, moves, landing)
        self.speed = 100.0  # cm/s, set by ``speed x``
        self.sdk_mode = False
        self.pads_on = False
        self.mdirection = 0
        self.events: list[str] = []  # "auto-land (battery)", "auto-land (idle)", "emergency"
        self._activity: _Activity | None = None
        self._last_cmd_sim = 0.0
        self._vel = (0.0, 0.0, 0.0)

    # ------------------------------------------------------------------------------ queries

    @property
    def position(self) -> tuple[float, float, float]:
        """World position in centimetres."""
        return (self.x, self.y, self.z)


    def pad_in_view(self) -> MissionPad | None:
        """The mission pad the downward camera sees now, if detection is on."""
        if not self.pads_on or self.mdirection == 1:
            return None
        best: MissionPad | None = None
        best_d = math.inf
        for p in self.pads:
            d = math.hypot(self.x - p.x, self.y - p.y)
            if d <= self.detect_radius_cm and 0 <= self.z - p.z <= self.detect_height_cm \
                    and d < best_d:
                best, best_d = p, d
        return best

    def state_line(self) -> str:
        """The SDK 2.0 state datagram for the current state."""
        pad = self.pad_in_view()
        if pad is None:
            mid, px, py, pz = -1, -100, -100, -100
        else:
            mid = pad.mid
            px, py, pz = round(self.x - pad.x), round(self.y - pad.y), round(self.z - pad.z)
        ground = self._ground(self.x, self.y)
        tof = max(round(self.z - ground), GROUND_TOF_CM)
        vx, vy, vz = (round(v / 10.0) for v in self._vel)  # dm/s
        yaw = round(_wrap180(self.heading - self.heading0))
        h = round(self.z - self.takeoff_z) if self.flying else 0
        bat = max(0, min(100, round(self.soc * 100)))
        baro = 32.0 + self.z / 100.0
        agz = -1000.0 if self.flying else -1002.0
        return (
            f"mid:{mid};x:{px};y:{py};z:{pz};mpry:0,0,0;pitch:0;roll:0;yaw:{yaw};"
            f"vgx:{vx};vgy:{vy};vgz:{vz};templ:{60 + round(self.motor_s / 60)};"
            f"temph:{62 + round(self.motor_s / 60)};tof:{tof};h:{h};bat:{bat};baro:{baro:.2f};"
            f"time:{int(self.motor_s)};agx:0.00;agy:0.00;agz:{agz:.2f};\r\n"
        )


    # ----------------------------------------------------------------------------- commands

    def command(self, rec: Received, addr: Addr) -> None:
        """Act on one received command (already logged) and answer it through ``reply``."""
        text = rec.text
        words = text.split()
        if not words:
            return
        cmd = words[0]
        if not self.sdk_mode and cmd != "command":
            return  # a Tello outside SDK mode ignores the text protocol
        self._last_cmd_sim = self.sim_s  # any command, reads too, resets the 15 s idle timer
        if cmd == "emergency":
            self._emergency(rec, addr)
            return
        if cmd == "stop":
            self._halt()
            rec.executed = True
            self.reply(rec, addr, OK)
            return
        if cmd.endswith("?"):
            self.reply(rec, addr, self._read(cmd))
            return
        if cmd == "rc":
            return  # joystick input: no reply, not modelled
        if cmd not in CONTROL and cmd not in SETTINGS:
            self.reply(rec, addr, f"unknown command: {text}")
            return
        if self._activity is not None and cmd in CONTROL:
            self.reply(rec, addr, NOT_JOYSTICK)
            return
        reply = self._control(cmd, words[1:], rec, addr)
        if reply is not None:
            self.reply(rec, addr, reply)

    def _read(self, cmd: str) -> str:
        ground = self._ground(self.x, self.y)
        replies = {
            "battery?": str(max(0, min(100, round(self.soc * 100)))),
            "speed?": f"{self.speed:.1f}",
            "time?": f"{int(self.motor_s)}s",
            "height?": f"{round((self.z - self.takeoff_z) / 10) if self.flying else 0}dm",
            "tof?": f"{max(round(self.z - ground), GROUND_TOF_CM) * 10}mm",
            "temp?": f"{60 + round(self.motor_s / 60)}~{62 + round(self.motor_s / 60)}C",
            "attitude?": f"pitch:0;roll:0;yaw:{round(_wrap180(self.heading - self.heading0))};",
            "baro?": f"{32.0 + self.z / 100.0:.2f}",
            "sdk?": "20",
            "sn?": self.serial,
            "wifi?": "90",
            "acceleration?": "agx:0.00;agy:0.00;agz:-1000.00;",
        }
        return replies.get(cmd, f"unknown command: {cmd}")

    def _control(
        self, cmd: str, args: list[str], rec: Received, addr: tuple[str, int]
    ) -> str | None:
        """Run one control command; returns its immediate reply, or None when it replies later."""
        try:
            nums = [int(a) for a in args if not a.startswith("m")]
        except ValueError:
            rec.in_range = False  # the SDK takes plain ints only
            return ERROR
        if cmd == "command":
            self.sdk_mode = True
            return OK
        if cmd == "keepalive":
            return OK
        if cmd in ("mon", "moff"):
            self.pads_on = cmd == "mon"
            rec.executed = True
            return OK
        if cmd == "mdirection":
            if len(nums) != 1 or not 0 <= nums[0] <= 2:
                rec.in_range = False
                return OUT_OF_RANGE
            self.mdirection = nums[0]
            return OK
        if cmd == "speed":
            if len(nums) != 1 or not 10 <= nums[0] <= 100:
                rec.in_range = False
                return OUT_OF_RANGE
            self.speed = float(nums[0])
            return OK
        if cmd == "takeoff":
            if self.flying:
                return ERROR
            if self.soc < self.auto_land_soc + 0.02:
                return ERROR  # a Tello refuses to lift off on a nearly flat battery
            self.flying = True
            self.takeoff_z = self.z
            end = (self.x, self.y, self.z + TAKEOFF_CM)
            self._begin("takeoff", end, self.heading, TAKEOFF_CM / CLIMB_CMPS, rec, addr)
            return None
        if cmd == "land":
            if not self.flying:
                return MOTOR_STOP
            self._begin_landing(rec, addr)
            return None
        check = check_args(cmd, args, nums)
        if check is not None:
            rec.in_range = False
            return check
        if not self.flying:
            return MOTOR_STOP
        if cmd in MOVES:
            self._move(cmd, nums[0], rec, addr)
            return None
        if cmd in ("cw", "ccw"):
            delta = nums[0] if cmd == "cw" else -nums[0]
            self._begin("rotate", self.position, self.heading + delta, abs(delta) / YAW_DPS, rec,
                        addr)
            return None
        if cmd == "go":
            self._go(nums, args, rec, addr)
        else:
            self._jump(nums, args, rec, addr)
        return None

    def _move(self, cmd: str, dist: int, rec: Received, addr: tuple[str, int]) -> None:
        h = math.radians(self.heading)
        fx, fy = math.sin(h), math.cos(h)  # forward, world ENU
        rx, ry = math.cos(h), -math.sin(h)  # right
        dx, dy, dz = {
            "forward": (fx, fy, 0.0), "back": (-fx, -fy, 0.0), "right": (rx, ry, 0.0),
            "left": (-rx, -ry, 0.0), "up": (0.0, 0.0, 1.0), "down": (0.0, 0.0, -1.0),
        }[cmd]
        along = dist * (1.0 + self.drift) if dz == 0.0 else dist
        end = (self.x + dx * along, self.y + dy * along, self.z + dz * dist)
        if cmd == "down":  # it stops above the surface rather than push into it
            end = (end[0], end[1], max(end[2], self._ground(end[0], end[1]) + GROUND_TOF_CM))
        self._begin("move", end, self.heading, dist / self.speed, rec, addr)

    def _pad_ref(self, token: str) -> MissionPad | None:
        """The pad a ``mN`` token names, if it is in view (m-1 / m-2: whichever is in view)."""
        seen = self.pad_in_view()
        if seen is None:
            return None
        mid = int(token[1:])
        return seen if mid in (-1, -2) or mid == seen.mid else None

    def _go(self, nums: list[int], args: list[str], rec: Received, addr: tuple[str, int]) -> None:
        x, y, z, speed = nums
        pads = [a for a in args if a.startswith("m")]
        if pads:
            pad = self._pad_ref(pads[0])
            if pad is None:
                self.reply(rec, addr, NO_MARKER)
                return
            end = (pad.x + x, pad.y + y, pad.z + z)
        else:
            h = math.radians(self.heading)
            # body x forward, y left -> world ENU
            ex = x * math.sin(h) - y * math.cos(h)
            ey = x * math.cos(h) + y * math.sin(h)
            end = (self.x + ex, self.y + ey, self.z + z)
        end = (end[0], end[1], max(end[2], self._ground(end[0], end[1]) + GROUND_TOF_CM))
        dist = math.dist(self.position, end)
        self._begin("go", end, self.heading, dist / speed, rec, addr)

    def _jump(
        self, nums: list[int], args: list[str], rec: Received, addr: tuple[str, int]
    ) -> None:
        x, y, z, speed, yaw = nums
        m1, m2 = (a for a in args if a.startswith("m"))
        pad = self._pad_ref(m1)
        if pad is None:
            self.reply(rec, addr, NO_MARKER)
            return
        end = (pad.x + x, pad.y + y, pad.z + z)
        dist = math.dist(self.position, end)
        act = self._begin("jump", end, self.heading, dist / speed, rec, addr)
        act.jump_to, act.jump_yaw = m2, float(yaw)

    def _begin(
        self, kind: str, end: tuple[float, float, float], heading1: float, duration: float,
        rec: Received | None, addr: tuple[str, int] | None,
    ) -> _Activity:
        if rec is not None:
            rec.executed = True
        act = _Activity(kind, self.position, end, self.heading, heading1, max(duration, 1e-3),
                        rec, addr)
        self._activity = act
        return act

    def _begin_landing(self, rec: Received | None, addr: tuple[str, int] | None) -> None:
        ground = self._ground(self.x, self.y)
        end = (self.x, self.y, ground)
        act = self._begin("land", end, self.heading, (self.z - ground) / CLIMB_CMPS, rec, addr)
        act.then_land = True

    def _halt(self) -> None:
        """``stop``: hover where it is; an interrupted move never replies."""
        act = self._activity
        if act is not None and act.kind not in ("takeoff", "land"):
            self._activity = None
            self._vel = (0.0, 0.0, 0.0)

    def _emergency(self, rec: Received, addr: tuple[str, int]) -> None:
        rec.executed = True
        self._activity = None
        self._vel = (0.0, 0.0, 0.0)
        if self.flying:
            self.events.append("emergency")
        self.flying = False
        self.z = self._ground(self.x, self.y)
        self.reply(rec, addr, OK)

    def _auto_land(self, why: str) -> None:
        act = self._activity
        if act is not None and act.kind == "land":
            return
        self.events.append(f"auto-land ({why})")
        if act is not None:
            self.reply(act.record, act.addr, AUTO_LAND)
        self._begin_landing(None, None)

    # -------------------------------------------------------------------------------- physics

    def _pad(self, mid: int) -> MissionPad | None:
        return next((p for p in self.pads if p.mid == mid), None)

    def _ground(self, x: float, y: float) -> float:
        """The surface under (x, y): a pad's roof within ``roof_radius_cm``, else the floor."""
        under = [p.z for p in self.pads if math.hypot(x - p.x, y - p.y) <= self.roof_radius_cm]
        return max(under, default=0.0)

    def step(self, dt: float) -> None:
        """Advance the simulated clock by ``dt`` seconds."""
        if dt <= 0:
            return
        self.sim_s += dt
        if self.flying:
            self.motor_s += dt
            self.soc = max(self.soc - drain_rate(self.profile) * dt, 0.0)
            act = self._activity
            if self.soc < self.auto_land_soc and not (act is not None and act.kind == "land"):
                self._auto_land("battery")
            elif act is None and self.sim_s - self._last_cmd_sim > self.idle_land_s:
                self._auto_land("idle")
        act = self._activity
        if act is None:
            self._vel = (0.0, 0.0, 0.0)
            return
        self.busy_s += min(dt, act.duration - act.elapsed)
        act.elapsed = min(act.elapsed + dt, act.duration)
        f = act.elapsed / act.duration
        old = self.position
        self.x, self.y, self.z = (a + (b - a) * f for a, b in zip(act.start, act.end, strict=True))
        self.heading = (act.heading0 + (act.heading1 - act.heading0) * f) % 360.0
        vx, vy, vz = ((n - o) / dt for n, o in zip(self.position, old, strict=True))
        self._vel = (vx, vy, vz)
        if act.elapsed < act.duration:
            return
        self._activity = None
        self._last_cmd_sim = self.sim_s
        if self.flying and self.z < self._ground(self.x, self.y):
            self.events.append(f"collision at ({self.x:.0f}, {self.y:.0f}, {self.z:.0f})")
        if act.then_land:
            self.flying = False
        if act.jump_to:
            self._jump_recentre(act)
            return
        self.reply(act.record, act.addr, OK)

    def _jump_recentre(self, act: _Activity) -> None:
        """The second half of ``jump``: find the second pad, centre over it, turn to ``yaw``."""
        pad = self._pad_ref(act.jump_to)
        if pad is None:
            self.reply(act.record, act.addr, NO_MARKER)
            return
        height = self.z - pad.z
        delta = _wrap180(act.jump_yaw - self.heading)
        duration = math.hypot(pad.x - self.x, pad.y - self.y) / self.speed + abs(delta) / YAW_DPS
        self._activity = _Activity("go", self.position, (pad.x, pad.y, pad.z + height),
                                   self.heading, self.heading + delta, max(duration, 1e-3),
                                   act.record, act.addr)
