"""Each backend reports the optional capabilities it really has (``Vehicle.fence``, ``missions``,
``sim``, ``mission_pads``; docs/links.md), each works through its member on the real backend,
and a vehicle without one is flown without it."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.cmd_fly import vehicle_options
from gcs.runner import MissionRunner, planning_profile
from gcs.simtime import run_virtual
from links import LandedState, Vehicle, VehicleOptions, open_vehicle
from links.capabilities import MissionItem
from links.mavsim import MavSim
from links.simclock import LoopClock
from links.tellosim import TelloEmulator
from planners.energy import PROFILES, DroneProfile, drain_rate
from planners.plan import Plan, Request
from planners.registry import default_planner, make_planner
from tests.helpers_flights import MARGIN

PROFILE = PROFILES["cbd-demo"]
SPEEDUP = 20.0  # the loopback MAVLink simulator's (its highest)


async def _until(what: str, done: Callable[[], bool], timeout_s: float = 10.0) -> None:
    """Wait, bounded by wall seconds, for a state another thread or task brings about."""
    deadline = time.monotonic() + timeout_s
    while not done():
        if time.monotonic() > deadline:
            pytest.fail(f"not {what} after {timeout_s} s")
        await asyncio.sleep(0.02)


@pytest.mark.parametrize("url", ["sim", "sim:resets", "sim:drains"])
def test_the_sim_backend_has_simulator_controls_and_no_other_capability(url: str) -> None:
    v = open_vehicle(url, VehicleOptions(profile=PROFILE, speedup=3.0))
    assert v.fence is None and v.missions is None and v.mission_pads is None
    assert v.sim is not None
    assert isinstance(v.sim.clock, LoopClock) and v.sim.clock.speedup == 3.0
    assert (v.sim.drain_factor, v.sim.payload_kg) == (1.0, 0.0)


def test_the_sim_controls_set_the_drain_the_vehicle_flies_with() -> None:
    """Through ``vehicle.sim`` a headwind and a parcel change the hover drain as the energy
    model says: drain_rate(payload) times the factor (on virtual time: exact vehicle seconds)."""

    async def hover_drain(factor: float, payload_kg: float) -> float:
        v = open_vehicle("sim", VehicleOptions(profile=PROFILE))
        assert v.sim is not None
        v.sim.drain_factor = factor
        v.sim.payload_kg = payload_kg
        await v.connect()
        try:
            await v.arm()
            await v.takeoff(10.0)
            a = v.telemetry
            await asyncio.sleep(20.0)
            b = v.telemetry
            assert a is not None and b is not None and b.time_s - a.time_s > 19.0
            return (a.soc - b.soc) / (b.time_s - a.time_s)
        finally:
            await v.close()

    calm = run_virtual(hover_drain(1.0, 0.0))
    windy = run_virtual(hover_drain(1.5, 5.0))
    assert calm == pytest.approx(drain_rate(PROFILE, 0.0), rel=1e-3)
    assert windy == pytest.approx(1.5 * drain_rate(PROFILE, 5.0), rel=1e-3)


@pytest.mark.slow
def test_a_mavlink_link_to_the_loopback_simulator_has_a_fence_missions_and_sim_controls() -> None:
    """The capabilities a ``MavlinkVehicle`` reports each reach our simulator: the mission and
    the fence go up and come back, the SIM_* knobs arrive as PARAM_SETs; it navigates by no
    mission pads, and the simulator's clock is its own."""
    sim = MavSim("udpin:127.0.0.1:0", profile=PROFILE, speedup=SPEEDUP, ready_after_s=1.0)
    square = [(30.0, -10.0), (50.0, -10.0), (50.0, 10.0), (30.0, 10.0)]

    async def go() -> None:
        v = open_vehicle(sim.url, VehicleOptions(profile=PROFILE))
        assert v.fence is not None and v.missions is not None and v.sim is not None
        assert v.mission_pads is None and v.sim.clock is None
        await v.connect(timeout_s=20.0)
        try:
            items = [MissionItem(mavlink.MAV_CMD_NAV_TAKEOFF, z=10.0),
                     MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, 40.0, 20.0, 10.0)]
            await v.missions.upload_mission(items)
            back = await v.missions.download_mission()
            assert [(m.command, round(m.x), round(m.y), round(m.z)) for m in back] == [
                (mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 10), (mavlink.MAV_CMD_NAV_WAYPOINT, 40, 20, 10)]
            await v.fence.upload_fence([square])
            assert sim.copter.in_fence(40.0, 0.0) and not sim.copter.in_fence(0.0, 0.0)
            got = await v.fence.download_fence()
            assert len(got) == 1 and all(
                math.dist(p, q) < 0.01 for p, q in zip(got[0], square, strict=True))
            v.sim.drain_factor = 1.7
            v.sim.payload_kg = 2.5
            await _until("SIM_* set on the simulator", lambda: (
                sim.params["SIM_DRAIN_FACTOR"] == pytest.approx(1.7)
                and sim.params["SIM_PAYLOAD_KG"] == pytest.approx(2.5)))
            assert (v.sim.drain_factor, v.sim.payload_kg) == (1.7, 2.5)
        finally:
            await v.close()

    with sim:
        asyncio.run(go())


@pytest.mark.xdist_group("tello")  # djitellopy binds UDP 8889/8890 process-wide
@pytest.mark.slow
def test_a_tello_link_navigates_by_mission_pads_and_has_no_fence_missions_or_sim() -> None:
    """The map's mission pads, given through ``vehicle.mission_pads``, place the Tello where
    the pad it stands on is (its start option says elsewhere)."""
    emu = TelloEmulator(host="127.0.0.240", pads=[(1, 200.0, 100.0, 30.0)], start_pad=1,
                        speedup=SPEEDUP)
    v = open_vehicle(emu.url, VehicleOptions(start=(0.0, 0.0, 0.0), speedup=SPEEDUP,
                                             profile=PROFILES["tello-edu"]))
    assert v.fence is None and v.missions is None and v.sim is None
    assert v.mission_pads is not None
    v.mission_pads.set_mission_pads({1: (2.0, 1.0, 0.3)})

    async def go() -> None:
        await v.connect(timeout_s=3.0)
        try:
            tel = v.telemetry
            assert tel is not None
            assert math.hypot(tel.x - 2.0, tel.y - 1.0) < 0.05 and tel.z == pytest.approx(0.3)
        finally:
            await v.close()

    with emu:
        asyncio.run(go())


def _one_leg(graph: Any, profile: DroneProfile) -> tuple[Request, Plan]:
    """A delivery of one roof-to-roof hop of 80-200 m that climbs or sinks little."""
    planner = make_planner(default_planner(), graph, planning_profile(profile, MARGIN))
    hops = sorted(
        (float(d["length"]), a, b) for a, b, d in graph.edges(data=True)
        if 80.0 <= float(d["length"]) <= 200.0
        and abs(float(graph.nodes[a]["z"]) - float(graph.nodes[b]["z"])) < 5.0)
    for _, a, b in hops:
        req = Request(a, b)
        plan = planner.plan(req)
        if isinstance(plan, Plan) and list(plan.path) == [a, b]:
            return req, plan
    pytest.fail("no one-hop delivery on the map")


@pytest.mark.parametrize("with_fence", [True, False], ids=["fence", "no-fence"])
@pytest.mark.slow
def test_a_vehicle_without_a_geofence_is_flown_without_one(
    sydney_net: tuple[Any, DroneProfile], with_fence: bool,
) -> None:
    """The runner uploads the map's ground-to-sky no-fly zones to a vehicle's ``fence`` when
    it has one; the same MAVLink vehicle with none (and no simulator controls) is flown the
    same delivery, and its simulator never gets a fence."""
    graph, profile = sydney_net
    req, plan = _one_leg(graph, profile)
    full = [z for z in graph.graph["no_fly"] if z.floor <= 0 and math.isinf(z.ceiling)]
    assert full, "the map has no-fly zones closed at every height"
    opts = vehicle_options(graph, profile, req.source, speedup=SPEEDUP)
    sim = MavSim("udpin:127.0.0.1:0", profile=profile, pads=opts.pads, origin=opts.origin,
                 start=opts.start, speedup=SPEEDUP, ready_after_s=1.0)

    async def go() -> Any:
        vehicle: Vehicle = open_vehicle(sim.url, opts)
        if not with_fence:
            vehicle.fence = vehicle.missions = vehicle.sim = None
        await vehicle.connect(timeout_s=20.0)
        try:
            runner = MissionRunner(vehicle, graph, profile, plan, req, planner=default_planner())
            res = await asyncio.wait_for(runner.run(), timeout=90)
            await _until("landed and disarmed", lambda: (
                (t := vehicle.telemetry) is not None and t.landed is LandedState.ON_GROUND
                and not t.armed))
            return res
        finally:
            await vehicle.close()

    with sim:
        res = asyncio.run(go())
        fence = list(sim.copter.fence)
    assert res.delivered, res.reason
    assert res.path == (req.source, req.destination) and res.node == req.destination
    if with_fence:
        assert len(fence) == sum(len(getattr(z.polygon, "geoms", [z.polygon])) for z in full)
    else:
        assert fence == []
