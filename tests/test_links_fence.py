"""The simulators' geofence beyond 2D exclusion polygons: altitude bands (the no-fly zones'
``floor``/``ceiling`` of docs/maps.md), inclusion polygons and circles, FENCE_ENABLE, and their
trip over the MAVLink fence protocol between the backend and the loopback simulator."""

from __future__ import annotations

import asyncio
import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links import VehicleOptions, open_vehicle
from links.copter import Copter
from links.frames import FenceZone
from links.mavlink import MavlinkVehicle
from links.mavsim import MavSim
from planners.energy import PROFILES
from tests.helpers_net import free_port

PROFILE = PROFILES["flycart-30"]  # 29 min of flight: no battery failsafe in these tests
SQUARE = ((100.0, -50.0), (200.0, -50.0), (200.0, 50.0), (100.0, 50.0))


def airborne(height: float, **kw: object) -> Copter:
    c = Copter(PROFILE, **kw)  # type: ignore[arg-type]
    assert c.set_mode("GUIDED") is None and c.arm() is None and c.takeoff(height) is None
    c.advance(30.0)
    assert abs(c.state.z - height) < 0.3
    return c


def test_banded_zone_is_closed_only_between_floor_and_ceiling() -> None:
    c = airborne(50.0)
    c.set_fence([SQUARE], bands=[(20.0, 40.0)])
    assert c.goto(150.0, 0.0, 30.0) is not None  # in the band: refused
    assert c.goto(150.0, 0.0, 45.0) is None  # over the ceiling: allowed
    c.advance(40.0)
    assert math.dist((c.state.x, c.state.y, c.state.z), (150.0, 0.0, 45.0)) < 0.5
    assert c.mode == "GUIDED"
    # over the zone a target in its band is refused; leaving above the ceiling is free
    assert c.goto(150.0, 0.0, 30.0) is not None
    assert c.goto(250.0, 0.0, 45.0) is None
    c.advance(30.0)
    assert c.kin.distance_to(250.0, 0.0, 45.0) < 0.5
    # flying level through the band from outside brakes at the zone's side
    assert c.goto(300.0, 0.0, 30.0) is None
    c.advance(30.0)
    assert c.goto(0.0, 0.0, 30.0) is None
    c.advance(60.0)
    assert c.mode == "BRAKE" and c.state.speed_mps < 0.1
    assert 200.0 < c.state.x < 220.0 and abs(c.state.z - 30.0) < 0.5
    # and under the floor the way is open
    c.set_mode("GUIDED")
    assert c.goto(210.0, 0.0, 10.0) is None
    c.advance(20.0)
    assert c.goto(0.0, 0.0, 10.0) is None
    c.advance(60.0)
    assert c.mode == "GUIDED" and math.hypot(c.state.x, c.state.y) < 0.5


def test_inclusion_circle_and_polygon_keep_the_vehicle_inside_both() -> None:
    c = airborne(20.0)
    assert c.goto(0.0, 300.0, 20.0) is None  # on its way out when the fence goes up
    c.set_fence_zones([
        FenceZone(centre=(0.0, 0.0), radius_m=100.0, inclusion=True),
        FenceZone(((-50.0, -200.0), (50.0, -200.0), (50.0, 200.0), (-50.0, 200.0)),
                  inclusion=True, ceiling=60.0),
    ])
    assert c.goto(80.0, 0.0, 20.0) is not None  # in the circle, outside the polygon
    assert c.goto(0.0, 150.0, 20.0) is not None  # in the polygon, outside the circle
    assert c.goto(0.0, 0.0, 70.0) is not None  # above the polygon's ceiling
    c.advance(60.0)
    assert c.mode == "BRAKE" and c.state.speed_mps < 0.1
    assert 80.0 < c.state.y < 100.0  # braked inside the circle's edge
    c.set_mode("GUIDED")
    assert c.goto(0.0, -80.0, 20.0) is None  # inside both
    c.fence_enabled = False  # FENCE_ENABLE 0
    c.set_mode("GUIDED")
    assert c.goto(80.0, 0.0, 20.0) is None


def test_zone_validation_names_the_problem() -> None:
    with pytest.raises(ValueError, match="3 vertices"):
        FenceZone(((0.0, 0.0), (1.0, 1.0)))
    with pytest.raises(ValueError, match="radius"):
        FenceZone(centre=(0.0, 0.0), radius_m=0.0)
    with pytest.raises(ValueError, match="ceiling"):
        FenceZone(SQUARE, floor=30.0, ceiling=20.0)


@pytest.mark.slow
def test_bands_and_zones_round_trip_over_the_fence_protocol() -> None:
    port = free_port()
    circle = FenceZone(centre=(-80.0, 40.0), radius_m=25.0, floor=5.0, ceiling=30.0)
    keep_in = FenceZone(centre=(0.0, 0.0), radius_m=900.0, inclusion=True)

    async def go(sim: MavSim) -> None:
        v = open_vehicle(f"mavlink:udpin:127.0.0.1:{port}", VehicleOptions(profile=PROFILE))
        assert isinstance(v, MavlinkVehicle)
        await v.connect(timeout_s=10.0)
        try:
            await v.fence.upload_fence([SQUARE, SQUARE[::-1]],
                                       bands=[(20.0, 40.0), (0.0, math.inf)],
                                       zones=[circle, keep_in])
            got = await v.fence.download_fence_zones()
            assert [(z.centre is None, z.inclusion) for z in got] == [
                (True, False), (True, False), (False, False), (False, True)]
            assert (got[0].floor, got[0].ceiling) == (20.0, 40.0)
            assert (got[1].floor, got[1].ceiling) == (0.0, math.inf)
            assert (got[2].floor, got[2].ceiling, got[2].radius_m) == (5.0, 30.0, 25.0)
            assert got[2].centre is not None
            assert math.dist(got[2].centre, (-80.0, 40.0)) < 0.05
            for p, q in zip(SQUARE, got[0].ring, strict=True):
                assert math.dist(p, q) < 0.05
            # the 2D view keeps its old shape: exclusion polygons only
            assert [len(r) for r in await v.fence.download_fence()] == [4, 4]
            # what the simulator enforces is what was uploaded
            c = sim.copter
            assert c.in_fence(150.0, 0.0, 30.0) and not c.in_fence(-80.0, 40.0, 40.0)
            assert c.in_fence(-80.0, 40.0, 10.0) and c.in_fence(950.0, 0.0, 10.0)
            assert await v.set_param("FENCE_ENABLE", 0.0) == 0.0
            await asyncio.sleep(0.1)
            assert not c.in_fence(-80.0, 40.0, 10.0)
            await v.set_param("FENCE_ENABLE", 1.0)
            # a fence preloaded in the simulator (skyway sim mavlink --fence) downloads too
            sim.set_fence_zones([FenceZone(SQUARE, floor=10.0, ceiling=60.0)])
            back = await v.fence.download_fence_zones()
            assert len(back) == 1 and (back[0].floor, back[0].ceiling) == (10.0, 60.0)
            with pytest.raises(ValueError, match="bands"):
                await v.fence.upload_fence([SQUARE], bands=[])
        finally:
            await v.close()

    with MavSim(f"udpout:127.0.0.1:{port}", profile=PROFILE, speedup=20.0,
                ready_after_s=0.5) as sim:
        asyncio.run(go(sim))
    items = sim.missions[mavlink.MAV_MISSION_TYPE_FENCE]
    assert [it.command for it in items] == [mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION] * 4
