"""Two ArduCopter SITL instances at once, each with its own MAV_SYSID: the client targets the
system that answers on its port, and both take off and land together."""

from __future__ import annotations

import asyncio
import math

import pytest

from links import LandedState, Origin, VehicleOptions, open_vehicle
from links.mavlink import MavlinkVehicle
from tests.sitl.conftest import CMAC, SitlFactory

pytestmark = pytest.mark.xdist_group("sitl-two")


def test_two_sitl_vehicles_fly_at_once(sitl_factory: SitlFactory) -> None:
    # a second copter 30 m east of the first
    east = (CMAC[0], CMAC[1] + 30.0 / (111_320.0 * math.cos(math.radians(CMAC[0]))), CMAC[2])
    sitls = [sitl_factory(home=CMAC, params={"MAV_SYSID": 2}),
             sitl_factory(home=east, params={"MAV_SYSID": 3})]
    assert sitls[0].port != sitls[1].port
    opts = VehicleOptions(origin=Origin(CMAC[0], CMAC[1]))

    async def go() -> None:
        vs = [open_vehicle(f"mavlink:{s.url}", opts) for s in sitls]
        try:
            await asyncio.gather(*(v.connect() for v in vs))
            assert all(isinstance(v, MavlinkVehicle) for v in vs)
            assert [v.target_system for v in vs if isinstance(v, MavlinkVehicle)] == [2, 3]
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
