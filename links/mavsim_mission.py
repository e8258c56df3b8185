"""The loopback simulator's mission protocol server (missions, fences, rally points) and its
AUTO mode, which flies the uploaded mission one item at a time (seq 0 is home, as on ArduPilot).

Item positions are in the frames SITL honours: MAV_FRAME_GLOBAL(_INT) AMSL,
MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT) above home (``Autopilot.to_local``).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.frames import FenceZone
from links.mavproto import FENCE, fence_items, fence_zones_from_items
from links.mavsim_link import Peer
from links.mavsim_types import SimHost
from links.vehicle import LandedState

Msg = Any  # a pymavlink MAVLink_message (untyped library)
UPLOAD_RETRY_S = 0.5  # wall seconds before a missing item is asked for again
UPLOAD_TRIES = 8
NAV_GOTO = (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TIME)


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
class _Upload:
    """A mission upload in progress."""

    peer: Any
    mission_type: int
    count: int
    items: list[WireItem] = field(default_factory=list)
    last: float = field(default_factory=time.monotonic)
    tries: int = 0


def _wire_item(m: Msg, mission_type: int) -> WireItem:
    as_int = m.get_type() == "MISSION_ITEM_INT"
    x, y = (m.x, m.y) if as_int else (round(m.x * 1e7), round(m.y * 1e7))
    return WireItem(m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2,
                    m.param3, m.param4, int(x), int(y), float(m.z), mission_type)


class MissionServer:
    """The mission, fence and rally lists, their transfer protocol and the AUTO executor."""

    def __init__(self, sim: SimHost) -> None:
        self.sim = sim
        self.lists: dict[int, list[WireItem]] = {0: [], 1: [], 2: []}
        self.seq = 0  # the AUTO mission's current item
        self._started: int | None = None  # the item whose target is set (None: not yet)
        self._complete = False  # "Mission complete" said for this run
        self._wait_until: float | None = None  # vehicle time a loiter ends
        self._upload: _Upload | None = None
        self._handlers = {
            "MISSION_COUNT": self._count,
            "MISSION_ITEM_INT": self._item,
            "MISSION_ITEM": self._item,
            "MISSION_REQUEST_LIST": self._request_list,
            "MISSION_REQUEST_INT": self._request,
            "MISSION_REQUEST": self._request,
            "MISSION_CLEAR_ALL": self._clear,
            "MISSION_SET_CURRENT": self._set_current,
            "MISSION_ACK": lambda peer, m, mt, src: None,
        }

    # --- the protocol -----------------------------------------------------------------------
    def handle(self, peer: Peer, m: Msg) -> None:
        """One mission-protocol message."""
        mt = int(getattr(m, "mission_type", 0))
        self._handlers[m.get_type()](peer, m, mt, (m.get_srcSystem(), m.get_srcComponent()))

    def _ack(self, peer: Peer, src: tuple[int, int], result: int, mt: int) -> None:
        self.sim.link.send(peer, peer.mav.mission_ack_encode(*src, result, mt))

    def _count(self, peer: Peer, m: Msg, mt: int, src: tuple[int, int]) -> None:
        if mt not in self.lists:
            self._ack(peer, src, mavlink.MAV_MISSION_UNSUPPORTED, mt)
            return
        if m.count == 0:
            self.lists[mt] = []
            self._ack(peer, src, self._apply(mt), mt)
            return
        self._upload = _Upload(peer.key, mt, int(m.count))
        self._request_next(self._upload)

    def _request_next(self, up: _Upload) -> None:
        peer = self.sim.link.peers.get(up.peer)
        if peer is not None:
            msg = peer.mav.mission_request_int_encode(0, 0, len(up.items), up.mission_type)
            self.sim.link.send(peer, msg)

    def _item(self, peer: Peer, m: Msg, mt: int, src: tuple[int, int]) -> None:
        if m.current == 2 and mt == 0:  # a GUIDED-mode "fly to here" (MAVProxy's guided)
            lat, lon = (m.x / 1e7, m.y / 1e7) if m.get_type() == "MISSION_ITEM_INT" else (m.x, m.y)
            x, y, z = self.sim.autopilot.to_local(lat, lon, m.z, m.frame)
            ok = self.sim.copter.goto(x, y, z) is None
            self._ack(peer, src, mavlink.MAV_MISSION_ACCEPTED if ok else mavlink.MAV_MISSION_ERROR,
                      mt)
            return
        up = self._upload
        if up is None or up.mission_type != mt or m.seq != len(up.items):
            return  # a duplicate or out-of-order item: the request will be repeated
        up.items.append(_wire_item(m, mt))
        up.last = time.monotonic()
        up.tries = 0
        if len(up.items) < up.count:
            self._request_next(up)
            return
        self._upload = None
        self.lists[mt] = up.items
        self._ack(peer, src, self._apply(mt), mt)

    def _request_list(self, peer: Peer, m: Msg, mt: int, src: tuple[int, int]) -> None:
        items = self.lists.get(mt, [])
        self.sim.link.send(peer, peer.mav.mission_count_encode(*src, len(items), mt))

    def _request(self, peer: Peer, m: Msg, mt: int, src: tuple[int, int]) -> None:
        items = self.lists.get(mt, [])
        if not 0 <= m.seq < len(items):
            self._ack(peer, src, mavlink.MAV_MISSION_INVALID_SEQUENCE, mt)
            return
        it = items[m.seq]
        as_int = m.get_type() == "MISSION_REQUEST_INT"
        encode = peer.mav.mission_item_int_encode if as_int else peer.mav.mission_item_encode
        x, y = (it.x, it.y) if as_int else (it.x / 1e7, it.y / 1e7)
        self.sim.link.send(peer, encode(
            *src, it.seq, it.frame, it.command, it.current, it.autocontinue,
            it.param1, it.param2, it.param3, it.param4, x, y, it.z, mt,
        ))

    def _clear(self, peer: Peer, m: Msg, mt: int, src: tuple[int, int]) -> None:
        kinds = list(self.lists) if mt == mavlink.MAV_MISSION_TYPE_ALL else [mt]
        for k in kinds:
            if k in self.lists:
                self.lists[k] = []
                self._apply(k)
        self._ack(peer, src, mavlink.MAV_MISSION_ACCEPTED, mt)

    def _set_current(self, peer: Peer, m: Msg, mt: int, src: tuple[int, int]) -> None:
        if 0 <= m.seq < len(self.lists[0]):
            self.seq = int(m.seq)
            self._restart()
            self.sim.link.send(peer, peer.mav.mission_current_encode(self.seq))

    def retry_upload(self) -> None:
        """Ask again for an item that has not come (called from the simulator's loop)."""
        up = self._upload
        if up is None or time.monotonic() - up.last <= UPLOAD_RETRY_S:
            return
        if up.tries >= UPLOAD_TRIES:
            self._upload = None
            self.sim.copter.say(mavlink.MAV_SEVERITY_WARNING, "Mission upload timed out")
            return
        up.tries += 1
        up.last = time.monotonic()
        self._request_next(up)

    def _apply(self, mission_type: int) -> int:
        """Take a newly uploaded list into use; the fence's zones into the copter."""
        if mission_type == FENCE:
            try:
                zones = fence_zones_from_items(self.lists[FENCE], self._item_xy)
            except ValueError:
                self.lists[FENCE] = []
                self.sim.copter.set_fence_zones([])
                return int(mavlink.MAV_MISSION_INVALID_PARAM1)
            self.sim.copter.set_fence_zones(zones)
        elif mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            self.seq = 0
            self._restart()
        return int(mavlink.MAV_MISSION_ACCEPTED)

    def _item_xy(self, it: WireItem) -> tuple[float, float]:
        x, y, _ = self.sim.frame.to_local(it.x / 1e7, it.y / 1e7, 0.0)
        return x, y

    def _item_local(self, it: WireItem) -> tuple[float, float, float]:
        return self.sim.autopilot.to_local(it.x / 1e7, it.y / 1e7, it.z, it.frame)

    def load_fence(self, zones: Sequence[FenceZone]) -> None:
        """A geofence as if a GCS had uploaded it: enforced, and downloadable."""
        items: list[WireItem] = []
        for seq, (cmd, p1, x, y, floor, ceiling) in enumerate(fence_items(zones)):
            lat, lon, _ = self.sim.frame.to_geodetic(x, y, 0.0)
            items.append(WireItem(
                seq, mavlink.MAV_FRAME_GLOBAL, cmd, 0, 1, p1, 0.0, floor, ceiling,
                round(lat * 1e7), round(lon * 1e7), 0.0, FENCE,
            ))
        self.lists[FENCE] = items
        self.sim.copter.set_fence_zones(zones)

    # --- AUTO -------------------------------------------------------------------------------
    def can_start(self) -> bool:
        """Whether AUTO may start (a mission beyond home), resetting to the first item."""
        if len(self.lists[0]) < 2:
            return False
        self.seq = max(self.seq, 1)
        self._restart()
        return True

    def _restart(self) -> None:
        self._started = None
        self._complete = False

    def step(self) -> None:
        """Fly the current item (the copter calls this every physics step in AUTO)."""
        c = self.sim.copter
        items = self.lists[0]
        self.seq = max(self.seq, 1)
        if self.seq >= len(items):
            if c.kin.airborne and not self._complete:
                self._complete = True
                c.kin.brake()
                c.say(mavlink.MAV_SEVERITY_INFO, "Mission complete")
            return
        it = items[self.seq]
        if self._started != self.seq:
            self._started = self.seq
            self._wait_until = None
            seq = self.seq
            self.sim.link.broadcast(lambda mav: mav.mission_current_encode(seq))
            if not self._begin(it):
                return
        self._progress(it)

    def _begin(self, it: WireItem) -> bool:
        """Start item ``it``; False when it is already done (a DO_ item) or hands over."""
        c = self.sim.copter
        s = c.state
        cmd = it.command
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            c.kin.set_target(s.x, s.y, max(c.home[2] + it.z, s.z + 1.0))
        elif cmd in NAV_GOTO:
            c.kin.set_target(*self._item_local(it))
        elif cmd == mavlink.MAV_CMD_NAV_LAND:
            if it.x or it.y:
                x, y, _ = self._item_local(it)
                c.kin.set_target(x, y, s.z)
            else:
                c.kin.start_landing()
        elif cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            c.set_mode("RTL")
            return False
        elif cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            c.set_speed(it.param2)
            self._reached()
            return False
        else:
            self._reached()  # unsupported items are skipped, as a DO_ item would be
            return False
        return True

    def _progress(self, it: WireItem) -> None:
        c = self.sim.copter
        s = c.state
        tgt = c.kin.target
        arrived = tgt is None or c.kin.distance_to(*tgt) < 1.0
        if it.command == mavlink.MAV_CMD_NAV_TAKEOFF and s.landed is LandedState.IN_AIR:
            self._reached()
        elif it.command in NAV_GOTO and arrived:
            if self._wait_until is None:
                self._wait_until = s.time_s + max(it.param1, 0.0)
            if s.time_s >= self._wait_until:
                self._reached()
        elif (it.command == mavlink.MAV_CMD_NAV_LAND and arrived
              and s.landed is not LandedState.LANDING):
            c.kin.start_landing()

    def _reached(self) -> None:
        seq = self.seq
        self.sim.link.broadcast(lambda mav: mav.mission_item_reached_encode(seq))
        self.seq += 1
