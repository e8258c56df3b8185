"""The Tello SDK 2.0 grammar, as the Tello backend speaks it: the argument limits, splitting a
move into legal steps, the kinds of reply, reading the state packet, and where a command takes
the drone, and the flight phases the backend tracks. Pure functions, constants and one enum:
no socket, no clock."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Any

DEFAULT_IP = "192.168.10.1"
TELLO_PORT = 8889
MAX_STEP_CM = 500
MIN_STEP_CM = 20
ASSUMED_YAW_DPS = 90.0  # for timeouts and plausibility
TAKEOFF_S = 8.0  # a real Tello needs about 5 s to lift off and stabilise
ERROR_REPLIES = ("error", "out of range", "unknown command")

State = dict[str, Any]
Pads = dict[int, tuple[float, float, float]]  # mission pad id -> local (x, y, z) m of its centre
Point = tuple[float, float, float]


class FlightPhase(Enum):
    """Where the Tello is in its flight, kept in one place (``mode`` is what telemetry says
    while connected). Closing the link does not end a flight: the phase outlives it."""

    LANDED = "landed"
    TAKEOFF = "takeoff"
    FLYING = "flying"
    LANDING = "landing"
    AUTO_LANDING = "auto-landing"  # landing by itself (battery, idle), not yet down
    AUTO_LANDED = "auto-landed"  # down after landing by itself
    EMERGENCY = "emergency"

    @property
    def mode(self) -> str:
        """The telemetry mode: both self-landing phases read ``auto-land``."""
        if self in (FlightPhase.AUTO_LANDING, FlightPhase.AUTO_LANDED):
            return "auto-land"
        return self.value

    @property
    def flying(self) -> bool:
        """In the air under our commands: moves are allowed, telemetry says armed."""
        return self in (FlightPhase.FLYING, FlightPhase.LANDING)

    @property
    def aloft(self) -> bool:
        """In the air at all (also while landing by itself): the state stream tracks height."""
        return self.flying or self is FlightPhase.AUTO_LANDING


def wrap180(deg: float) -> float:
    """``deg`` in [-180, 180)."""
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
class Sent:
    """A command as sent, when, and what came back (None: nothing)."""

    cmd: str
    wall_s: float
    reply: str | None


def stale_kind(cmd: str, text: str) -> bool:
    """A reply of the wrong kind: ``ok`` to a read, a read's value to a control command."""
    low = text.lower()
    if cmd.endswith("?"):
        return low == "ok"
    return not (low == "ok" or low.startswith(ERROR_REPLIES))


def move_time(amount: float, rate: float) -> float:
    """Seconds (vehicle clock) a move of ``amount`` at ``rate`` may take, generously."""
    return 1.5 * amount / rate + 2.0


# ---------------------------------------------------------------------- reading the state

def airborne(s: State) -> bool:
    """Whether a state packet shows the drone off the ground."""
    return (int(s.get("h", 0)) > 0 or int(s.get("tof", 10)) > 10
            or int(s.get("vgz", 0)) != 0)


def pad_fix(s: State, pads: Pads) -> tuple[int, float, float, float] | None:
    """The known mission pad in view and the drone's (x, y, z) cm over it, or None."""
    mid = int(s.get("mid", -1))
    if mid not in pads:
        return None
    return mid, float(s.get("x", 0)), float(s.get("y", 0)), float(s.get("z", 0))


def changed(b: State, a: State, key: str, expected: float, tol: float) -> bool | None:
    """Did ``key`` change by ``expected`` between packets ``b`` and ``a``? None: cannot tell."""
    if key not in a or key not in b:
        return None
    d = float(a[key]) - float(b[key])
    if abs(d - expected) <= tol:
        return True
    return False if abs(d) <= 2.0 else None


def turned(b: State, a: State, delta: float) -> bool | None:
    """Did the yaw turn by ``delta`` degrees between ``b`` and ``a``? None: cannot tell."""
    if "yaw" not in a or "yaw" not in b:
        return None
    d = wrap180(float(a["yaw"]) - float(b["yaw"]))
    if abs(wrap180(d - delta)) <= 5.0:
        return True
    return False if abs(d) <= 2.0 else None


# ------------------------------------------------------------ where a command takes the drone

def predict(cmd: str, pos: Point, heading_deg: float, pads: Pads, scale: float) -> Point:
    """Where ``cmd`` takes the drone from ``pos`` (local metres), facing ``heading_deg``,
    with ``scale`` test-bed cm per map metre."""
    words = cmd.split()
    nums = [int(w) for w in words[1:] if not w.startswith("m")]
    if words[0] == "go" and words[-1].startswith("m"):
        px, py, pz = pads[int(words[-1][1:])]
        return (px + nums[0] / scale, py + nums[1] / scale, pz + nums[2] / scale)
    h = math.radians(heading_deg)
    if words[0] == "go":
        fwd, left, up = nums[:3]
    else:
        fwd, left, up = {"forward": (nums[0], 0, 0), "back": (-nums[0], 0, 0)}.get(
            words[0], (0, 0, 0))
    ex = fwd * math.sin(h) - left * math.cos(h)
    ey = fwd * math.cos(h) + left * math.sin(h)
    return (pos[0] + ex / scale, pos[1] + ey / scale, pos[2] + up / scale)
