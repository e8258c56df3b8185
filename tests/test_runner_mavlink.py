"""The mission runner flying the loopback MAVLink simulator over real UDP sockets on 127.0.0.1.

The simulator (links.mavsim.MavSim) runs in its own thread behind a UDP endpoint; the runner
talks to it only through links.mavlink.MavlinkVehicle (pymavlink). The MAVLink backend reports
``can_charge`` False (ArduPilot SITL's battery only drains), so stops take the SITL path: wait
the planned charge time on the vehicle clock, then MAV_CMD_BATTERY_RESET to the planned SoC.
"""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from gcs.cmd_fly import log_writer, vehicle_options
from gcs.flightlog import FlightLog, read_log, summarize
from gcs.runner import (
    Charging,
    Delivered,
    LinkRestored,
    MissionRunner,
    Progress,
    Replanned,
    RunnerOptions,
    StopReached,
    planning_profile,
)
from links import LandedState, open_vehicle
from links.mavsim import MavSim
from planners.energy import DroneProfile
from planners.plan import Plan, Request
from planners.registry import default_planner, make_planner
from tests.helpers_flights import sydney_network, two_stop_request
from tests.helpers_net import free_port

pytestmark = pytest.mark.slow  # real sockets on the wall clock

# MAVLink telemetry is paced by the wall clock (as a GCS sees it) while the vehicle's clock
# runs SPEEDUP times faster, so each SoC sample is up to 1/rate * SPEEDUP simulated seconds
# old; 20x keeps that within ~2 s of flight (~0.02 SoC).
SPEEDUP = 20.0
MAV_SOC_TOL = 0.05


@pytest.fixture(scope="module")
def sydney() -> tuple[Any, DroneProfile]:
    graph, profile = sydney_network()
    return graph, profile


def _fly_mavlink(
    graph: Any, profile: DroneProfile, req: Request, plan: Plan, log: FlightLog, *,
    options: RunnerOptions | None = None, **params: float,
) -> tuple[Any, list[Any], Any, MavSim]:
    """Fly ``plan`` on a fresh simulator over UDP with the given simulator PARAMs; returns
    the result, the events, the last telemetry and the (stopped) simulator."""
    opts = vehicle_options(graph, profile, req.source, speedup=SPEEDUP, tlog=log.tlog_path)
    sim = MavSim("udpin:127.0.0.1:0", profile=profile, pads=opts.pads, origin=opts.origin,
                 start=opts.start, speedup=SPEEDUP, ready_after_s=1.0)
    sim.params.update(SIM_PAYLOAD_KG=req.payload_kg, **params)
    sim.start()
    try:
        async def go() -> Any:
            vehicle = open_vehicle(sim.url, opts)
            await vehicle.connect(timeout_s=20)
            try:
                assert not vehicle.can_charge  # ArduPilot-like: the battery only drains
                runner = MissionRunner(vehicle, graph, profile, plan, req,
                                       planner=default_planner(), options=options)
                events: list[Any] = []
                runner.subscribe(events.append)
                runner.subscribe(log_writer(log))
                res = await asyncio.wait_for(runner.run(), timeout=90)
                # The snapshot lags the vehicle by up to a stream period: let a landing it
                # reports settle (on the ground, disarmed), for a bounded time, before the
                # test reads it.
                for _ in range(100):
                    t = vehicle.telemetry
                    if t is not None and t.landed is LandedState.ON_GROUND and not t.armed:
                        break
                    await asyncio.sleep(0.1)
                return res, events, vehicle.telemetry
            finally:
                await vehicle.close()

        res, events, tel = asyncio.run(go())
        return res, events, tel, sim
    finally:
        sim.stop()
        log.close()


def test_two_stop_delivery_over_mavlink_udp(sydney: tuple[Any, DroneProfile],
                                            tmp_path: Path) -> None:
    graph, profile = sydney
    req, plan = two_stop_request(graph, profile)
    log = FlightLog(tmp_path / "m.jsonl")
    # a SITL-like battery: the pads do not charge, the runner must reset it
    res, events, tel, sim = _fly_mavlink(graph, profile, req, plan, log, SIM_PAD_CHARGE=0.0)
    assert res.delivered, res.reason
    assert res.replans == 0
    assert [s.node for s in res.stops] == [s.node for s in plan.stops]
    for flown, planned in zip(res.stops, plan.stops, strict=True):
        # Within MAV_SOC_TOL of the plan: BATTERY_STATUS reports whole percent, telemetry is
        # wall-clock paced (each sample up to ~2 s of flight old at 20x, ~0.02 SoC), and the
        # simulator's pad may already charge while the touchdown is confirmed.
        assert abs(flown.soc_arrive - planned.soc_arrive) <= MAV_SOC_TOL, (flown, planned)
        # BATTERY_RESET puts the estimate at the planned SoC before lift-off (the simulator's
        # pads do not charge here, as in SITL).
        assert abs(flown.soc_depart - planned.soc_depart) <= MAV_SOC_TOL, (flown, planned)
    simulated = [e for e in events if isinstance(e, Charging) and e.simulated]
    assert [e.node for e in simulated] == [s.node for s in plan.stops]
    assert res.min_soc >= profile.reserve
    a = graph.nodes[req.destination]
    assert math.hypot(tel.x - a["x"], tel.y - a["y"]) < 2.0
    assert tel.landed is LandedState.ON_GROUND
    for ev in events:
        if isinstance(ev, StopReached | Delivered):
            assert ev.offset_m < 2.0
    assert not any(isinstance(e, Replanned) for e in events)
    # The no-fly zones closed at every height went up as the vehicle's geofence.
    full = [z for z in graph.graph["no_fly"] if z.floor <= 0 and math.isinf(z.ceiling)]
    assert len(sim.copter.fence) == sum(len(getattr(z.polygon, "geoms", [z.polygon]))
                                        for z in full)
    # The JSON Lines log is complete and the tlog beside it holds the MAVLink traffic.
    summary = summarize(log.path)
    assert summary.outcome == "delivered"
    assert [s.node for s in summary.stops] == [s.node for s in plan.stops]
    assert [r["kind"] for r in read_log(log.path)][-1] == "delivered"
    tlog = mavutil.mavlink_connection(str(log.tlog_path))
    types = set()
    while (m := tlog.recv_match(blocking=False)) is not None:
        types.add(m.get_type())
    assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "COMMAND_ACK"} <= types


def test_a_vehicle_refusing_battery_reset_stays_landed_at_its_first_stop(
    sydney: tuple[Any, DroneProfile], tmp_path: Path,
) -> None:
    """SIM_PAD_CHARGE=0 and SIM_BATT_RESET=0: the pad does not charge and the autopilot answers
    MAV_CMD_BATTERY_RESET with UNSUPPORTED. The runner waits the planned charge time, reports
    the deviation, replans on the measured SoC without charging, and stays on the pad."""
    graph, profile = sydney
    req, plan = two_stop_request(graph, profile)
    first = plan.stops[0]
    log = FlightLog(tmp_path / "r.jsonl")
    res, _events, tel, _sim = _fly_mavlink(graph, profile, req, plan, log,
                                           SIM_PAD_CHARGE=0.0, SIM_BATT_RESET=0.0)
    assert not res.delivered and res.outcome == "aborted" and res.node == first.node
    assert "swap the battery" in res.reason, res.reason
    assert res.stops[0].depart_s - res.stops[0].arrive_s >= first.charge_s - 2.0
    assert res.min_soc >= profile.reserve
    a = graph.nodes[first.node]
    assert math.hypot(tel.x - a["x"], tel.y - a["y"]) < 2.0
    assert tel.landed is LandedState.ON_GROUND and not tel.armed
    records = read_log(log.path)
    reasons = [r["reason"] for r in records if r["kind"] == "deviation"]
    assert any("cannot charge or reset" in r for r in reasons), reasons
    assert records[-1]["kind"] == "aborted" and records[-1]["cause"] == "battery"
    # The autopilot really refused: the tlog holds its COMMAND_ACK for the reset.
    tlog = mavutil.mavlink_connection(str(log.tlog_path))
    acks = []
    while (m := tlog.recv_match(type="COMMAND_ACK", blocking=False)) is not None:
        if m.command == mavutil.mavlink.MAV_CMD_BATTERY_RESET:
            acks.append(m.result)
    assert acks and set(acks) == {mavutil.mavlink.MAV_RESULT_UNSUPPORTED}


def test_a_headwind_over_mavlink_replans_and_diverts_never_below_reserve(
    sydney: tuple[Any, DroneProfile], tmp_path: Path,
) -> None:
    """SIM_DRAIN_FACTOR=1.4 (a 40 % headwind the plan does not know): the runner sees the SoC
    fall behind the plan over BATTERY_STATUS, replans, diverts, and lands safely on a pad."""
    graph, profile = sydney
    req, plan = two_stop_request(graph, profile)
    log = FlightLog(tmp_path / "h.jsonl")
    res, events, tel, _sim = _fly_mavlink(graph, profile, req, plan, log,
                                          SIM_DRAIN_FACTOR=1.4, SIM_PAD_CHARGE=0.0)
    replans = [e for e in events if isinstance(e, Replanned)]
    assert replans, "a 40 % headwind must trigger a replan"
    assert any(e.divert for e in replans)
    assert res.min_soc >= profile.reserve
    assert tel.landed is LandedState.ON_GROUND
    end = req.destination if res.delivered else res.node
    assert end is not None
    a = graph.nodes[end]
    assert math.hypot(tel.x - a["x"], tel.y - a["y"]) < 2.0
    kinds = [r["kind"] for r in read_log(log.path)]
    assert "replanned" in kinds and kinds[-1] in ("delivered", "aborted")


def test_a_short_outage_is_ridden_out(sydney: tuple[Any, DroneProfile]) -> None:
    """The simulator goes silent for 3 s mid-leg and comes back: LinkLost, LinkRestored,
    the leg resumes and the parcel is delivered. 3 s: longer than the runner's ``link_loss_s``
    (2 s of heartbeat age) plus a heartbeat period, so the loss is always seen; far shorter
    than ``link_timeout_s``, so it is ridden out."""
    graph, profile = sydney
    src = min(graph.nodes, key=lambda n: graph.nodes[n]["y"])
    dst = max(graph[src], key=lambda n: graph[src][n]["length"])
    req = Request(src, dst)
    plan = make_planner(default_planner(), graph,
                        planning_profile(profile, RunnerOptions().reserve_margin)).plan(req)
    assert isinstance(plan, Plan) and plan.path == (src, dst)
    opts = vehicle_options(graph, profile, src, speedup=SPEEDUP)
    sim = MavSim(f"udpin:127.0.0.1:{free_port()}", profile=profile, pads=opts.pads,
                 origin=opts.origin, start=opts.start, speedup=SPEEDUP, ready_after_s=1.0)
    sim.start()
    outage: dict[str, float] = {}

    def cut() -> None:
        outage["t0"] = time.monotonic()
        sim.stop()
        time.sleep(3.0)
        sim.start()
        outage["t1"] = time.monotonic()

    async def go() -> Any:
        vehicle = open_vehicle(sim.url, opts)
        await vehicle.connect(timeout_s=20)
        loop = asyncio.get_running_loop()
        jobs: list[Any] = []
        try:
            runner = MissionRunner(vehicle, graph, profile, plan, req, planner=default_planner())
            events: list[Any] = []
            runner.subscribe(events.append)

            def hook(ev: Any) -> None:
                if (isinstance(ev, Progress) and not jobs
                        and ev.distance_left_m < 0.6 * graph[src][dst]["length"]):
                    jobs.append(loop.run_in_executor(None, cut))

            runner.subscribe(hook)
            res = await asyncio.wait_for(runner.run(), timeout=60)
            await asyncio.gather(*jobs)
            return res, events
        finally:
            await vehicle.close()

    try:
        res, events = asyncio.run(go())
    finally:
        sim.stop()
    kinds = [e.kind for e in events]
    assert "link_lost" in kinds and "link_restored" in kinds
    assert kinds.index("link_lost") < kinds.index("link_restored") < kinds.index("delivered")
    restored = next(e for e in events if isinstance(e, LinkRestored))
    assert 0.0 < restored.outage_s < outage["t1"] - outage["t0"] + 1.0
    assert res.delivered, res.reason


def test_hover_policy_over_mavlink_holds_each_stop_at_roof_height(
    sydney: tuple[Any, DroneProfile], tmp_path: Path,
) -> None:
    """SITL has no buildings: under ``roof_landing="hover"`` each stop is a descent to the
    roof's height above home, held within 2 m of the pad while the battery estimate follows
    the charging curve (BATTERY_RESET), and the vehicle lands after the delivery."""
    graph, profile = sydney
    req, plan = two_stop_request(graph, profile)
    log = FlightLog(tmp_path / "v.jsonl")
    opts = RunnerOptions(roof_landing="hover")
    res, events, tel, _sim = _fly_mavlink(graph, profile, req, plan, log, options=opts,
                                          SIM_PAD_CHARGE=0.0)
    assert res.delivered, res.reason
    assert [s.node for s in res.stops] == [s.node for s in plan.stops]
    held = [e for e in events if isinstance(e, StopReached)]
    assert [e.node for e in held] == [s.node for s in plan.stops]
    for ev in held:
        roof = graph.nodes[ev.node]["z"]
        assert ev.offset_m < 2.0
        assert -0.5 <= ev.z - roof <= opts.arrive_tolerance_m + 0.5, (ev.node, ev.z, roof)
    for flown, planned in zip(res.stops, plan.stops, strict=True):
        assert abs(flown.soc_depart - planned.soc_depart) <= MAV_SOC_TOL, (flown, planned)
    assert res.min_soc >= profile.reserve
    a = graph.nodes[req.destination]
    assert math.hypot(tel.x - a["x"], tel.y - a["y"]) < 2.0
    assert tel.landed is LandedState.ON_GROUND
