"""The MAVLink backend over a lossy radio: a UDP relay on 127.0.0.1 between the backend and the
loopback simulator drops chosen frames, once each. Lost commands are retried, a lost
COMMAND_ACK does not make the backend run a command twice (or fail on the refused repeat), and
the mission protocol recovers from a lost item and a lost final ack."""

from __future__ import annotations

import asyncio
import contextlib
import math
import select
import socket
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links import LandedState, VehicleOptions, open_vehicle
from links.mavlink import MavlinkVehicle, MissionItem
from links.mavsim import MavSim
from planners.energy import PROFILES
from tests.helpers_net import free_port

pytestmark = pytest.mark.slow  # real sockets on the wall clock

PROFILE = PROFILES["flycart-30"]
UP, DOWN = "gcs->vehicle", "vehicle->gcs"


@dataclass
class Relay:
    """Forwards datagrams between a simulator (``udpout`` to our port) and a backend
    (``udpin`` on ``gcs_port``), dropping the first frame each armed rule matches."""

    gcs_port: int
    sock: socket.socket = field(init=False)
    rules: list[tuple[str, Callable[[Any], bool]]] = field(default_factory=list)
    dropped: list[tuple[str, str]] = field(default_factory=list)
    seen: list[tuple[str, Any]] = field(default_factory=list)
    _vehicle: tuple[str, int] | None = None
    _stop: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self._codecs = {d: mavlink.MAVLink(None) for d in (UP, DOWN)}
        for c in self._codecs.values():
            c.robust_parsing = True
        self._thread = threading.Thread(target=self._run, daemon=True)

    @property
    def port(self) -> int:
        return int(self.sock.getsockname()[1])

    def drop_once(self, direction: str, pred: Callable[[Any], bool]) -> None:
        self.rules.append((direction, pred))

    def _run(self) -> None:
        while not self._stop.is_set():
            if not select.select([self.sock], [], [], 0.05)[0]:
                continue
            try:
                data, addr = self.sock.recvfrom(65535)
            except OSError:
                continue
            direction = UP if addr[1] == self.gcs_port else DOWN
            if direction == DOWN:
                self._vehicle = addr
            msgs = self._codecs[direction].parse_buffer(data) or []
            drop = False
            for m in msgs:
                self.seen.append((direction, m))
                for rule in list(self.rules):
                    if rule[0] == direction and rule[1](m):
                        self.rules.remove(rule)
                        self.dropped.append((direction, m.get_type()))
                        drop = True
            if drop:
                continue
            to = ("127.0.0.1", self.gcs_port) if direction == DOWN else self._vehicle
            if to is not None:
                with contextlib.suppress(OSError):
                    self.sock.sendto(data, to)

    def sent(self, direction: str, mtype: str, **fields: float) -> list[Any]:
        return [m for d, m in list(self.seen) if d == direction and m.get_type() == mtype
                and all(getattr(m, k) == v for k, v in fields.items())]


@pytest.fixture
def radio() -> Iterator[tuple[MavSim, Relay, MavlinkVehicle]]:
    gcs_port = free_port()
    relay = Relay(gcs_port)
    relay._thread.start()
    sim = MavSim(f"udpout:127.0.0.1:{relay.port}", profile=PROFILE, speedup=20.0,
                 ready_after_s=0.5)
    # No auto-disarm (ArduPilot's DISARM_DELAY 0): at 20x its 10 s on the ground are half a
    # wall second, less than a loaded machine may take between the arm and the take-off, and
    # these tests are about lost messages, not about it (test_mavsim covers auto-disarm).
    sim.params["DISARM_DELAY"] = 0.0
    v = open_vehicle(f"mavlink:udpin:127.0.0.1:{gcs_port}", VehicleOptions(profile=PROFILE))
    assert isinstance(v, MavlinkVehicle)
    with sim:
        try:
            yield sim, relay, v
        finally:
            relay._stop.set()
            relay._thread.join(timeout=2)
            relay.sock.close()


def is_cmd(cmd: int) -> Callable[[Any], bool]:
    return lambda m: m.get_type() == "COMMAND_LONG" and m.command == cmd


def is_ack(cmd: int) -> Callable[[Any], bool]:
    return lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd


def test_lost_command_is_retried_and_lost_ack_not_run_twice(
    radio: tuple[MavSim, Relay, MavlinkVehicle],
) -> None:
    sim, relay, v = radio
    arm, takeoff = mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_NAV_TAKEOFF

    async def go() -> None:
        await v.connect(timeout_s=10.0)
        try:
            relay.drop_once(UP, is_cmd(arm))  # the command itself is lost
            await v.arm()
            assert sim.copter.state.armed
            tries = relay.sent(UP, "COMMAND_LONG", command=arm)
            assert [m.confirmation for m in tries] == [0, 1]
            relay.drop_once(DOWN, is_ack(takeoff))  # the command ran, its ack is lost
            await v.takeoff(12.0)
            t = v.telemetry
            assert t is not None and abs(t.z - 12.0) < 0.5
            # not sent again: a repeat would have been refused ("already flying")
            assert len(relay.sent(UP, "COMMAND_LONG", command=takeoff)) == 1
            assert sim.stats["commands"] >= 2
            relay.drop_once(DOWN, is_ack(mavlink.MAV_CMD_DO_SET_MODE))
            await v.set_mode("LOITER")
            assert sim.copter.mode == "LOITER"
            assert relay.dropped == [(UP, "COMMAND_LONG"), (DOWN, "COMMAND_ACK"),
                                     (DOWN, "COMMAND_ACK")]
        finally:
            await v.close()

    asyncio.run(go())


def test_mission_upload_survives_a_lost_item_and_a_lost_ack(
    radio: tuple[MavSim, Relay, MavlinkVehicle],
) -> None:
    sim, relay, v = radio
    items = [
        MissionItem(mavlink.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 20.0),
        MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, 40.0, 10.0, 20.0),
        MissionItem(mavlink.MAV_CMD_NAV_LAND, 40.0, 10.0, 0.0),
    ]

    async def go() -> None:
        await v.connect(timeout_s=10.0)
        try:
            relay.drop_once(UP, lambda m: m.get_type() == "MISSION_ITEM_INT" and m.seq == 2)
            relay.drop_once(DOWN, lambda m: m.get_type() == "MISSION_ACK")
            await v.missions.upload_mission(items)
            assert [d for d, _ in relay.dropped] == [UP, DOWN]
            assert [it.command for it in sim.missions[0][1:]] == [i.command for i in items]
            back = await v.missions.download_mission()
            for a, b in zip(items, back, strict=True):
                assert a.command == b.command
                assert math.dist((a.x, a.y, a.z), (b.x, b.y, b.z)) < 0.05
            await v.arm()
            await v.set_mode("AUTO")
            end = asyncio.get_running_loop().time() + 20.0
            while not (sim.mission_seq >= 3 and sim.copter.state.landed is LandedState.ON_GROUND):
                assert asyncio.get_running_loop().time() < end, "mission not flown"
                await asyncio.sleep(0.02)
            s = sim.copter.state
            assert math.hypot(s.x - 40.0, s.y - 10.0) < 1.0
        finally:
            await v.close()

    asyncio.run(go())
