"""Two ArduCopter SITL instances at once, each with its own MAV_SYSID: the client targets the
system that answers on its port, both take off and land together, and the ground station
connects both and switches between them."""

from __future__ import annotations

import asyncio
import math
import time
from typing import Any

import pytest

from links import LandedState, Origin, VehicleOptions, open_vehicle
from links.mavlink import MavlinkVehicle
from tests.sitl.conftest import CMAC, Sitl, SitlFactory

pytestmark = pytest.mark.xdist_group("sitl-two")
# a second copter 30 m east of the first
EAST = (CMAC[0], CMAC[1] + 30.0 / (111_320.0 * math.cos(math.radians(CMAC[0]))), CMAC[2])


@pytest.fixture(scope="module")
def pair(sitl_module_factory: SitlFactory) -> list[Sitl]:
    return [sitl_module_factory(home=CMAC, params={"MAV_SYSID": 2}),
            sitl_module_factory(home=EAST, params={"MAV_SYSID": 3})]


def test_two_sitl_vehicles_fly_at_once(pair: list[Sitl]) -> None:
    assert pair[0].port != pair[1].port
    opts = VehicleOptions(origin=Origin(CMAC[0], CMAC[1]))

    async def go() -> None:
        vs = [open_vehicle(f"mavlink:{s.url}", opts) for s in pair]
        try:
            await asyncio.gather(*(v.connect() for v in vs))
            assert all(isinstance(v, MavlinkVehicle) for v in vs)
            assert [v.view.target_system for v in vs if isinstance(v, MavlinkVehicle)] == [2, 3]
            t0, t1 = (v.telemetry for v in vs)
            assert t0 is not None and t1 is not None
            # one map frame for both: the second stands 30 m east of the first
            assert math.hypot(t0.x, t0.y) < 1.0 and t1.x == pytest.approx(30.0, abs=1.0)

            async def hop(v: object, height: float) -> float:
                assert isinstance(v, MavlinkVehicle)
                await v.arm()
                await v.takeoff(height)
                t = v.telemetry
                assert t is not None
                top = t.z
                await v.land()
                return top

            tops = await asyncio.gather(hop(vs[0], 5.0), hop(vs[1], 8.0))
            assert tops[0] == pytest.approx(5.0, abs=0.5) and tops[1] == pytest.approx(8.0, abs=0.5)
            for v in vs:
                t = v.telemetry
                assert t is not None and t.landed is LandedState.ON_GROUND and abs(t.z) < 0.5
        finally:
            await asyncio.gather(*(v.close() for v in vs))

    asyncio.run(go())


def test_ground_station_connects_both_and_switches(pair: list[Sitl]) -> None:
    from gcs.tui.app import GcsSetup, SkywayApp
    from gcs.tui.slots import LinkState
    from maps.network import build_network
    from maps.synth import synth_city
    from planners.energy import PROFILES

    profile = PROFILES["sitl-quad"]
    city = synth_city(12, seed=3, origin=(CMAC[1], CMAC[0]), n_no_fly=0)
    graph = build_network(city, width_m=profile.width_m, clearance_m=0.0,
                          max_range_m=city.max_range_m)
    urls = tuple(f"mavlink:{s.url}" for s in pair)

    async def run() -> None:
        app = SkywayApp(GcsSetup(city=city, graph=graph, profile=profile, vehicles=urls))
        async with app.run_test(size=(160, 48)) as pilot:
            end = time.monotonic() + 60
            while not (len(app.slots) == 2 and all(
                    s.state == LinkState.CONNECTED and s.telemetry is not None
                    for s in app.slots.values())):
                assert time.monotonic() < end, [(s.url, s.state) for s in app.slots.values()]
                await pilot.pause(0.1)
            slots: list[Any] = list(app.slots.values())
            assert {s.url for s in slots} == set(urls)
            xs = []
            for s in slots:
                app.select_vehicle(s.key)
                await pilot.pause(0.1)
                assert app.vehicle_slot is s
                xs.append(s.telemetry.x)
            # each slot shows its own copter: 30 m apart
            assert abs(xs[1] - xs[0]) == pytest.approx(30.0, abs=1.5)

    asyncio.run(run())
