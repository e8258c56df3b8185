"""What the Tello tests share: an independent check of the SDK 2.0 command grammar."""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

MOVE = re.compile(r"^(up|down|left|right|forward|back) (\d+)$")
TURN = re.compile(r"^(cw|ccw) (\d+)$")
GO = re.compile(r"^go (-?\d+) (-?\d+) (-?\d+) (\d+)( m\d)?$")

# The emulator's idle auto-land limit for flights whose subject is not that auto-land. The
# emulator runs its drone fast (20x) but sends state at 10 Hz of wall time, so the link's waits
# for state (two packets before a landing) count twenty-fold in the drone's time: about 4 s of
# a real Tello's 15 s between two commands on an idle machine, and all of it when the machine
# stalls the test for half a second. 60 s is 3 s of wall time at 20x. The idle auto-land's
# own tests set the real 15 s.
IDLE_LAND_S = 60.0


def sdk_ok(cmd: str) -> bool:
    """An independent check of the SDK 2.0 argument limits (plain ints, ranges)."""
    if m := MOVE.match(cmd):
        return 20 <= int(m.group(2)) <= 500
    if m := TURN.match(cmd):
        return 1 <= int(m.group(2)) <= 360
    if m := GO.match(cmd):
        xyz = [int(m.group(i)) for i in (1, 2, 3)]
        return (all(-500 <= c <= 500 for c in xyz) and 10 <= int(m.group(4)) <= 100
                and not all(-20 <= c <= 20 for c in xyz))
    if cmd.startswith("speed "):
        return 10 <= int(cmd.split()[1]) <= 100
    return cmd in {"command", "takeoff", "land", "mon", "moff", "mdirection 0", "stop",
                   "emergency", "keepalive"}


def timeline(log: Sequence[Any], last: int = 14) -> str:
    """The emulator's last received datagrams (its own and wall clock, text, reply), one a
    line: what a failed assertion on its events should show."""
    rows = [f"{r.sim_s:8.2f} s  wall {r.wall_s:9.3f}  {r.text!r} -> {r.reply!r}"
            for r in log[-last:]]
    return "\n".join(rows)
