"""The MAVLink client's mission and geofence transfer (the mission protocol, with retries).

Mission items go in MAV_FRAME_GLOBAL_RELATIVE_ALT_INT (metres above the vehicle's home), item 0
is home in AMSL, as ArduPilot expects. Fence items carry no altitude (ArduPilot's fence is 2D);
an altitude band travels in the reserved param3/param4, metres above home, which the loopback
simulator enforces and ArduPilot ignores.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.capabilities import MissionItem
from links.frames import FenceZone
from links.mavlink_commands import RETRIES
from links.mavlink_link import MavTransport
from links.mavproto import FENCE, MISSION, Msg, fence_items, fence_zones_from_items
from links.vehicle import CommandDenied, LinkError, LinkTimeout

RELATIVE_FRAMES = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


class MissionTransfer:
    """Upload and download missions and fences; positions in the map's local frame. A
    ``MavlinkVehicle``'s ``missions`` and ``fence`` capabilities (``links.capabilities``).

    ``to_global(x, y, z)`` gives (lat, lon, metres above home); ``to_local(lat, lon, rel)`` the
    inverse; ``home_amsl()`` the home item's position (lat, lon, alt AMSL).
    """

    def __init__(
        self, tx: MavTransport, target: Callable[[], tuple[int, int]],
        check: Callable[[str], None],
        to_global: Callable[[float, float, float], tuple[float, float, float]],
        to_local: Callable[[float, float, float], tuple[float, float, float]],
        home_amsl: Callable[[], tuple[float, float, float]],
    ) -> None:
        self.tx = tx
        self.target = target
        self.check = check
        self.to_global = to_global
        self.to_local = to_local
        self.home_amsl = home_amsl

    def _item(
        self, seq: int, frame: int, command: int, lat: float, lon: float, alt: float,
        params: Sequence[float], mission_type: int,
    ) -> Msg:
        sysid, comp = self.target()
        return self.tx.mav.mission_item_int_encode(
            sysid, comp, seq, frame, command, 0, 1, *params,
            round(lat * 1e7), round(lon * 1e7), alt, mission_type,
        )

    async def _upload(self, msgs: list[Msg], mission_type: int, label: str) -> None:
        self.check(label)
        sysid, comp = self.target()

        def for_us(m: Msg) -> bool:
            return (
                m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
                and getattr(m, "mission_type", 0) == mission_type
            )

        def count() -> None:
            self.tx.send(self.tx.mav.mission_count_encode(sysid, comp, len(msgs), mission_type))

        fut = self.tx.expect(for_us)
        count()
        tries = 0
        while True:
            m = await self.tx.wait(fut, 1.5)
            if m is None:
                tries += 1
                if tries > RETRIES:
                    raise LinkTimeout(self.tx.url, label, "vehicle stopped asking for items")
                self.check(label)
                fut = self.tx.expect(for_us)
                count()
                continue
            if m.get_type() == "MISSION_ACK":
                if m.type != mavlink.MAV_MISSION_ACCEPTED:
                    rname = mavlink.enums["MAV_MISSION_RESULT"][m.type].name
                    raise CommandDenied(self.tx.url, label, f"refused: {rname}", int(m.type))
                return
            fut = self.tx.expect(for_us)
            if 0 <= m.seq < len(msgs):
                self.tx.send(msgs[m.seq])

    async def _download(self, mission_type: int, label: str) -> list[Msg]:
        self.check(label)
        sysid, comp = self.target()
        count_msg: Msg | None = None
        for _ in range(RETRIES + 1):
            fut = self.tx.expect(
                lambda m: (
                    m.get_type() == "MISSION_COUNT"
                    and getattr(m, "mission_type", 0) == mission_type
                )
            )
            self.tx.send(self.tx.mav.mission_request_list_encode(sysid, comp, mission_type))
            count_msg = await self.tx.wait(fut, 1.5)
            if count_msg is not None:
                break
        if count_msg is None:
            raise LinkTimeout(self.tx.url, label, "no MISSION_COUNT")
        items: list[Msg] = []
        for seq in range(count_msg.count):
            got: Msg | None = None
            for _ in range(RETRIES + 1):
                fut = self.tx.expect(_item_matcher(seq, mission_type))
                self.tx.send(self.tx.mav.mission_request_int_encode(
                    sysid, comp, seq, mission_type))
                got = await self.tx.wait(fut, 1.5)
                if got is not None:
                    break
            if got is None:
                raise LinkTimeout(self.tx.url, label, f"no item {seq}")
            items.append(got)
        self.tx.send(self.tx.mav.mission_ack_encode(
            sysid, comp, mavlink.MAV_MISSION_ACCEPTED, mission_type))
        return items

    async def upload_mission(self, items: Sequence[MissionItem]) -> None:
        """Upload a mission: item 0 is home (AMSL), the rest above home."""
        hlat, hlon, halt = self.home_amsl()
        msgs = [self._item(0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT,
                           hlat, hlon, halt, (0, 0, 0, 0), MISSION)]
        for i, it in enumerate(items, start=1):
            lat, lon, rel = self.to_global(it.x, it.y, it.z)
            msgs.append(self._item(
                i, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, it.command, lat, lon, rel,
                (it.param1, it.param2, it.param3, it.param4), MISSION,
            ))
        await self._upload(msgs, MISSION, "upload_mission")

    async def download_mission(self) -> list[MissionItem]:
        """The vehicle's mission without the home item, in the local frame."""
        out: list[MissionItem] = []
        for m in (await self._download(MISSION, "download_mission"))[1:]:
            x, y, z = self.item_local(m)
            out.append(MissionItem(m.command, x, y, z, m.param1, m.param2, m.param3, m.param4))
        return out

    def item_local(self, m: Msg) -> tuple[float, float, float]:
        """A mission item's local position, whatever its frame (relative or AMSL)."""
        lat, lon, alt = m.x / 1e7, m.y / 1e7, float(m.z)
        if m.frame not in RELATIVE_FRAMES:
            alt -= self.home_amsl()[2]
        return self.to_local(lat, lon, alt)

    async def upload_fence(
        self, polygons_local: Sequence[Sequence[tuple[float, float]]], *,
        bands: Sequence[tuple[float, float]] | None = None, zones: Sequence[FenceZone] = (),
    ) -> None:
        """Upload no-fly polygons as FENCE_POLYGON_VERTEX_EXCLUSION items, then ``zones``
        (inclusion polygons, circles). ``bands[i]`` = (floor, ceiling) metres closes polygon i
        only in that band; ArduPilot's fence is 2D and ignores bands (leave banded zones out
        for it, or they close the sky above them)."""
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
        # bands travel above home; local z is above the ground (they differ when the user gave
        # the ground, or home moved)
        shift = self.to_global(0.0, 0.0, 0.0)[2]
        if shift:
            all_zones = [dataclasses.replace(z, floor=z.floor + shift, ceiling=z.ceiling + shift)
                         for z in all_zones]
        msgs = []
        for seq, (cmd, p1, x, y, p3, p4) in enumerate(fence_items(all_zones)):
            lat, lon, _ = self.to_global(x, y, 0.0)
            msgs.append(self._item(seq, mavlink.MAV_FRAME_GLOBAL, cmd, lat, lon, 0.0,
                                   (p1, 0, p3, p4), FENCE))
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
            zones = fence_zones_from_items(
                items, lambda m: self.to_local(m.x / 1e7, m.y / 1e7, 0.0)[:2]
            )
        except ValueError as exc:
            raise LinkError(self.tx.url, "download_fence", str(exc)) from exc
        shift = self.to_global(0.0, 0.0, 0.0)[2]
        if not shift:
            return zones
        return [dataclasses.replace(z, floor=z.floor - shift, ceiling=z.ceiling - shift)
                for z in zones]


def _item_matcher(seq: int, mission_type: int) -> Callable[[Msg], bool]:
    def match(m: Msg) -> bool:
        return bool(
            m.get_type() == "MISSION_ITEM_INT"
            and m.seq == seq
            and getattr(m, "mission_type", 0) == mission_type
        )

    return match
