"""The mission runner on the in-process ``sim`` vehicle, over the bundled Sydney map.

Every flight is a real simulated flight (links.sim.SimVehicle stepping the shared kinematics and
the planners' energy model) on the virtual-time loop (gcs.simtime): the loop's clock is vehicle
time, shared by the vehicle and the runner, so each flight is deterministic and as fast as the
CPU goes; plans come from the registered planners.
"""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from gcs.cmd_fly import log_writer, vehicle_options
from gcs.flightlog import FlightLog, read_log, summarize
from gcs.runner import (
    Aborted,
    Charging,
    Delivered,
    Deviation,
    Event,
    LegStarted,
    MissionError,
    MissionResult,
    MissionRunner,
    Progress,
    Replanned,
    RunnerOptions,
    StopReached,
    planning_profile,
)
from gcs.simtime import run_virtual
from links import LandedState, open_vehicle
from planners.energy import DroneProfile, flight_soc, load_profile
from planners.plan import Plan, Request
from planners.registry import default_planner, make_planner
from tests.helpers_flights import two_stop_request

MARGIN = RunnerOptions().reserve_margin
SOC_TOL = 0.03  # flown against planned SoC at every stop and at delivery
TIME_TOL_S = 5.0  # flown against planned time at every stop
FLIGHT_BOUND_S = 7200.0  # vehicle seconds: no test flight is near this long


@pytest.fixture
def sydney(sydney_net: tuple[Any, DroneProfile]) -> tuple[Any, DroneProfile]:
    return sydney_net


async def fly(
    graph: Any, profile: DroneProfile, req: Request, plan: Plan, *, log: FlightLog | None = None,
    drain_factor: float = 1.0, hook: Callable[[MissionRunner, Event], None] | None = None,
    options: RunnerOptions | None = None, battery: str = "charges",
) -> tuple[MissionResult, list[Event], Any]:
    """Fly ``plan`` on a fresh sim vehicle; run it under ``run_virtual``."""
    opts = vehicle_options(graph, profile, req.source)
    vehicle = open_vehicle(f"sim:{battery}", opts)
    await vehicle.connect()
    vehicle.payload_kg = req.payload_kg  # type: ignore[attr-defined]
    vehicle.drain_factor = drain_factor  # type: ignore[attr-defined]
    runner = MissionRunner(vehicle, graph, profile, plan, req, planner=default_planner(),
                           options=options)
    events: list[Event] = []
    runner.subscribe(events.append)
    if log is not None:
        runner.subscribe(log_writer(log))
    if hook is not None:
        runner.subscribe(lambda ev: hook(runner, ev))
    try:
        result = await asyncio.wait_for(runner.run(), timeout=FLIGHT_BOUND_S)
        return result, events, vehicle.telemetry
    finally:
        await vehicle.close()


def near(graph: Any, node: str, tel: Any) -> float:
    a = graph.nodes[node]
    return math.hypot(tel.x - a["x"], tel.y - a["y"])


def test_two_stop_delivery_flies_as_planned(sydney: tuple[Any, DroneProfile],
                                            tmp_path: Path) -> None:
    graph, profile = sydney
    req, plan = two_stop_request(graph, profile)
    log = FlightLog(tmp_path / "f.jsonl")
    log.write({"kind": "start", "source": req.source, "destination": req.destination,
               "vehicle": "sim", "plan": plan.to_json()})
    res, events, tel = run_virtual(fly(graph, profile, req, plan, log=log))
    log.close()
    assert res.delivered and res.outcome == "delivered", res.reason
    assert res.replans == 0
    assert [s.node for s in res.stops] == [s.node for s in plan.stops]
    # Plan and flight agree: the stop's stop_s / stop_soc are what one landing and take-off
    # cost on the simulator, and nodes flown past are passed at speed (no brake, no re-accel).
    for flown, planned in zip(res.stops, plan.stops, strict=True):
        assert abs(flown.soc_arrive - planned.soc_arrive) <= SOC_TOL, (flown, planned)
        assert abs(flown.soc_depart - planned.soc_depart) <= SOC_TOL, (flown, planned)
        assert abs(flown.arrive_s - planned.arrive_s) <= TIME_TOL_S, (flown, planned)
        assert abs(flown.depart_s - planned.depart_s) <= TIME_TOL_S, (flown, planned)
    assert res.min_soc >= profile.reserve
    assert res.path == plan.path
    assert near(graph, req.destination, tel) < 2.0 and tel.landed is LandedState.ON_GROUND
    for ev in events:
        if isinstance(ev, StopReached):
            assert ev.offset_m < 2.0
    delivered = [e for e in events if isinstance(e, Delivered)]
    assert len(delivered) == 1
    # The model ends at the last hop; the flight also lifts off the last stop (paid there in
    # SoC before charging, so after it on the vehicle) and lands at the destination: one stop's
    # worth of time and SoC later and lower, which the runner's reserve margin covers.
    late = delivered[0].t - plan.arrive_s
    assert 0.0 < late <= profile.stop_s + TIME_TOL_S, late
    planned_final = plan.stops[-1].soc_depart - flight_soc(
        profile, sum(graph[a][b]["length"] for a, b in itertools.pairwise(
            plan.path[plan.path.index(plan.stops[-1].node):])), req.payload_kg)
    assert abs(delivered[0].soc - (planned_final - profile.stop_soc)) <= SOC_TOL
    assert delivered[0].soc >= profile.reserve
    legs = [e for e in events if isinstance(e, LegStarted)]
    assert [(e.frm, e.to) for e in legs] == list(zip(plan.path, plan.path[1:], strict=False))
    progress = [e for e in events if isinstance(e, Progress)]
    assert progress and all(e.eta_s >= e.t for e in progress)
    # The log is complete: every non-progress event is in it, and it summarises the flight.
    kinds = [r["kind"] for r in read_log(log.path)]
    expected = [e.kind for e in events if e.kind not in ("progress", "charging")]
    assert [k for k in kinds if k not in ("start", "progress", "charging")] == expected
    summary = summarize(log.path)
    assert summary.outcome == "delivered"
    assert [s.node for s in summary.stops] == [s.node for s in plan.stops]
    assert summary.planned_s == pytest.approx(plan.arrive_s - plan.depart_s)
    assert summary.flown_s == pytest.approx(delivered[0].t, abs=0.01)


def test_headwind_replans_and_diverts_never_below_reserve(
    sydney: tuple[Any, DroneProfile],
) -> None:
    graph, profile = sydney
    req, plan = two_stop_request(graph, profile)
    res, events, tel = run_virtual(fly(graph, profile, req, plan, drain_factor=1.4))
    replans = [e for e in events if isinstance(e, Replanned)]
    assert replans, "a 40 % headwind must trigger a replan"
    assert any(e.divert for e in replans)
    assert res.min_soc >= profile.reserve
    assert tel.landed is LandedState.ON_GROUND
    if res.delivered:
        assert near(graph, req.destination, tel) < 2.0
    else:  # it landed safely on a rooftop pad
        assert res.node is not None and near(graph, res.node, tel) < 2.0


def test_a_pad_turning_busy_mid_flight_causes_a_replan(sydney: tuple[Any, DroneProfile]) -> None:
    graph, profile = sydney
    req, plan = two_stop_request(graph, profile)
    first = plan.stops[0].node
    marked: list[bool] = []

    def hook(runner: MissionRunner, ev: Event) -> None:
        if isinstance(ev, LegStarted) and not marked:
            marked.append(True)
            runner.mark_busy(first, (0.0, 1e6))

    res, events, _ = run_virtual(fly(graph, profile, req, plan, hook=hook))
    replans = [e for e in events if isinstance(e, Replanned)]
    assert replans and "busy" in replans[0].why
    assert all(s["node"] != first for s in replans[0].plan["stops"])
    assert res.delivered, res.reason
    assert first not in [s.node for s in res.stops]
    assert res.min_soc >= profile.reserve
    assert not graph.nodes[first]["pad"].busy  # the caller's network is left alone


def test_abort_lands_on_the_nearest_rooftop_of_the_leg(sydney: tuple[Any, DroneProfile]) -> None:
    graph, profile = sydney
    req, plan = two_stop_request(graph, profile)

    def hook(runner: MissionRunner, ev: Event) -> None:
        if isinstance(ev, Progress) and ev.distance_left_m < 0.4 * graph[ev.frm][ev.to]["length"]:
            runner.abort()

    res, events, tel = run_virtual(fly(graph, profile, req, plan, hook=hook))
    assert not res.delivered and res.outcome == "aborted"
    ab = [e for e in events if isinstance(e, Aborted)]
    assert len(ab) == 1 and ab[0].cause == "user"
    leg = next(e for e in reversed(events) if isinstance(e, LegStarted))
    assert res.node == leg.to  # past the middle of the leg, the far end is nearer
    assert near(graph, leg.to, tel) < 2.0 and tel.landed is LandedState.ON_GROUND
    assert res.min_soc >= profile.reserve


def test_a_plan_that_fails_verification_never_takes_off(sydney: tuple[Any, DroneProfile]) -> None:
    graph, profile = sydney
    req, _ = two_stop_request(graph, profile)
    far = next(n for n in graph.nodes if n != req.source and not graph.has_edge(req.source, n))
    bad = Plan(planner="x", source=req.source, destination=far, depart_s=0.0, arrive_s=1.0,
               flight_s=1.0, charge_s=0.0, wait_s=0.0, path=(req.source, far))

    async def go() -> Any:
        vehicle = open_vehicle("sim", vehicle_options(graph, profile, req.source))
        await vehicle.connect()
        try:
            runner = MissionRunner(vehicle, graph, profile, bad,
                                   Request(req.source, far), planner=default_planner())
            with pytest.raises(MissionError, match="verification"):
                await runner.run()
            return vehicle.telemetry
        finally:
            await vehicle.close()

    tel = run_virtual(go())
    assert not tel.armed and tel.landed is LandedState.ON_GROUND


def test_hover_policy_holds_at_roof_height_and_lands_after_delivery(
    sydney: tuple[Any, DroneProfile],
) -> None:
    """``roof_landing="hover"`` (for SITL, which has no buildings): each stop is a descent to
    the roof height, held within the arrival tolerance; after delivery the vehicle lands."""
    graph, profile = sydney
    req, plan = two_stop_request(graph, profile)
    opts = RunnerOptions(roof_landing="hover")
    res, events, tel = run_virtual(fly(graph, profile, req, plan, options=opts))
    assert res.delivered, res.reason
    assert [s.node for s in res.stops] == [s.node for s in plan.stops]
    held = [e for e in events if isinstance(e, StopReached | Delivered)]
    assert [e.node for e in held] == [*(s.node for s in plan.stops), req.destination]
    for ev in held:
        assert ev.offset_m < 2.0
    for ev in (e for e in held if isinstance(e, StopReached)):
        roof = graph.nodes[ev.node]["z"]
        # At roof height (within the arrival tolerance), not at the 2 m fly clearance.
        assert -0.1 <= ev.z - roof <= opts.arrive_tolerance_m + 0.1, (ev.node, ev.z, roof)
    assert res.min_soc >= profile.reserve
    assert tel.landed is LandedState.ON_GROUND and not tel.armed
    assert near(graph, req.destination, tel) < 2.0
    assert tel.z == pytest.approx(graph.nodes[req.destination]["z"], abs=0.1)


def test_sitl_like_battery_waits_the_planned_charge_and_is_reset(
    sydney: tuple[Any, DroneProfile],
) -> None:
    """A battery that only drains (ArduPilot SITL): each stop waits the planned charge time on
    the vehicle clock, then the estimate is reset to the planned SoC; the plan is flown."""
    graph, profile = sydney
    req, plan = two_stop_request(graph, profile)
    res, events, tel = run_virtual(fly(graph, profile, req, plan, battery="resets"))
    assert res.delivered, res.reason
    assert res.replans == 0
    assert [s.node for s in res.stops] == [s.node for s in plan.stops]
    waits = [e for e in events if isinstance(e, Charging)]
    assert waits and all(e.simulated for e in waits)
    for flown, planned in zip(res.stops, plan.stops, strict=True):
        # no charging happened: the pad held the vehicle for the planned time, not to a SoC
        assert flown.depart_s - flown.arrive_s >= planned.charge_s - 1.0, (flown, planned)
        assert abs(flown.soc_depart - planned.soc_depart) <= 0.02, (flown, planned)
    assert not [e for e in events if isinstance(e, Deviation)]
    assert res.min_soc >= profile.reserve
    assert near(graph, req.destination, tel) < 2.0 and tel.landed is LandedState.ON_GROUND


def test_a_vehicle_that_cannot_charge_or_reset_stays_on_the_first_pad(
    sydney: tuple[Any, DroneProfile],
) -> None:
    """A battery that only drains and refuses resets (a real Tello): the first stop waits the
    planned charge time, reports the deviation, replans on the measured SoC without pad
    charging and, finding no way on, stays landed there with a reason a person can act on."""
    graph, profile = sydney
    req, plan = two_stop_request(graph, profile)
    first = plan.stops[0]
    res, events, tel = run_virtual(fly(graph, profile, req, plan, battery="drains"))
    assert not res.delivered and res.outcome == "aborted"
    assert res.node == first.node
    assert f"landed at {first.node}" in res.reason and "swap the battery" in res.reason
    assert f"--from {first.node} --to {req.destination}" in res.reason
    dev = [e for e in events if isinstance(e, Deviation)]
    assert any("cannot charge or reset" in e.reason for e in dev), dev
    assert any(e.reason.startswith("replan failed") for e in dev), dev
    # it waited the planned charge time before it gave up on the charge
    assert len(res.stops) == 1 and res.stops[0].node == first.node
    assert res.stops[0].depart_s - res.stops[0].arrive_s >= first.charge_s - 1.0
    assert res.stops[0].soc_depart == pytest.approx(res.stops[0].soc_arrive, abs=0.01)
    assert res.path == plan.path[:plan.path.index(first.node) + 1]
    assert tel.landed is LandedState.ON_GROUND and not tel.armed
    assert near(graph, first.node, tel) < 2.0
    assert res.min_soc >= profile.reserve
    aborted = [e for e in events if isinstance(e, Aborted)]
    assert len(aborted) == 1 and aborted[0].cause == "battery"


def test_without_charging_the_planners_only_plan_what_the_battery_reaches(
    sydney: tuple[Any, DroneProfile],
) -> None:
    """``maps.without_chargers``: the same request is infeasible, or flown without a charge."""
    from maps import without_chargers
    from planners.registry import backends

    graph, profile = sydney
    req, plan = two_stop_request(graph, profile)
    bare = without_chargers(graph)
    assert bare.graph["charging"] is False and graph.graph.get("charging", True)
    assert all(graph.nodes[st.node]["pad"].charger for st in plan.stops)  # original untouched
    assert not any(d["pad"].charger for _, d in bare.nodes(data=True))
    assert bare.number_of_edges() == graph.number_of_edges()
    prof = planning_profile(profile, MARGIN)
    names = [b.name for b in backends() if b.name != "milp"]  # milp: small graphs only
    assert {"exact", "mixed", "paper"} <= set(names)
    for name in names:
        out = make_planner(name, bare, prof).plan(req)
        assert not isinstance(out, Plan), (name, out)
    short = dataclasses.replace(req, destination=plan.stops[0].node)
    for name in names:
        out = make_planner(name, bare, prof).plan(short)
        assert isinstance(out, Plan) and out.charge_s == 0.0, (name, out)
        assert all(st.soc_depart <= st.soc_arrive + 1e-9 for st in out.stops)


def test_after_a_replan_in_the_air_the_new_plan_starts_over_the_node(
    sydney: tuple[Any, DroneProfile],
) -> None:
    """A node flown past is handed over early, on the line to the old next hop. When the runner
    replans there in the air, the new first hop starts from the node's fly point, not from the
    hand-over point (from which its line may cut the node's roof)."""
    graph, profile = sydney
    req, plan = two_stop_request(graph, profile)
    passed = plan.path[1]
    assert passed not in {s.node for s in plan.stops}  # flown past, not landed on
    seen: list[tuple[str, str, float]] = []

    def hook(runner: MissionRunner, ev: Event) -> None:
        if isinstance(ev, LegStarted) and not seen:
            runner.mark_busy(plan.stops[0].node, (0.0, 1e6))  # the plan must change
        if isinstance(ev, Replanned | LegStarted | StopReached):
            tel = runner.vehicle.telemetry
            assert tel is not None
            node = ev.frm if isinstance(ev, LegStarted) else (
                ev.at if isinstance(ev, Replanned) else ev.node)
            a = graph.nodes[node]
            off = math.dist((tel.x, tel.y, tel.z), (a["x"], a["y"], a["z"] + 2.0))
            seen.append((ev.kind, node, off))
            if isinstance(ev, LegStarted) and node == passed:
                runner.abort()  # seen what matters: land at the nearest rooftop

    # A replan's solve (a fixed gcs.simtime.THREAD_COST_S of vehicle time) is far inside the
    # hover allowance, so the runner replans in the air instead of landing for it
    res, _events, _tel = run_virtual(fly(graph, profile, req, plan, hook=hook))
    kinds = [(k, n) for k, n, _ in seen]
    assert ("replanned", passed) in kinds and ("stop_reached", passed) not in kinds, seen
    leg = next(off for k, n, off in seen if k == "leg_started" and n == passed)
    assert leg <= RunnerOptions().arrive_tolerance_m + 0.5, seen
    assert res.outcome == "aborted" and res.min_soc >= profile.reserve


def test_a_stop_that_turns_busy_on_the_way_in_is_not_landed_on(
    sydney: tuple[Any, DroneProfile],
) -> None:
    """The pad of the next stop turns busy while the vehicle flies to it: the runner replans
    over it, in the air; with too little charge for a plan from the air (a stop is reached
    near the planning reserve) it diverts to the best free pad in reach, lands and charges
    there, plans on and delivers. It never lands on the busy pad."""
    graph, profile = sydney
    req, plan = two_stop_request(graph, profile)
    first = plan.stops[0].node
    marked: list[float] = []

    def hook(runner: MissionRunner, ev: Event) -> None:
        if isinstance(ev, LegStarted) and ev.to == first and not marked:
            marked.append(runner.now())
            runner.mark_busy(first, (runner.now(), runner.now() + 3600.0))

    res, events, _ = run_virtual(fly(graph, profile, req, plan, hook=hook))
    assert marked
    landed = [e.node for e in events if isinstance(e, StopReached)]
    assert first not in landed, landed
    replans = [e for e in events if isinstance(e, Replanned)]
    assert replans and all(e.t > marked[0] for e in replans)
    tried = [e for e in events if isinstance(e, Deviation) and e.node == first]
    assert tried, "the runner must try to plan on over the busy pad"
    diverts = [e for e in tried if "is busy" in e.reason and "diverting" in e.reason]
    if diverts:  # no plan from the air: it landed next door, on a free pad joined to it
        alt = diverts[0].reason.split("diverting to ")[1].split()[0]
        assert graph.has_edge(first, alt) and landed[0] == alt
    assert res.delivered, res.reason
    assert first not in [s.node for s in res.stops]
    assert res.min_soc >= profile.reserve


def test_a_touchdown_on_the_way_replans_without_that_segment() -> None:
    """The straight line of a steep descent meets the roof it leaves (the vehicle touches
    down on it): the runner sees the touchdown at once, plans on from that pad without the
    segment, and delivers another way, instead of waiting on a move that cannot end."""
    from tests.helpers_graphs import network

    profile = load_profile("cbd-demo")
    # A -> B drops 90 m over 10 m: from 2 m over A's roof the line is inside it within 0.3 m;
    # A -> D -> B is the way round (a gentler descent, then a climb)
    g = network({"A": (0, 0, 100), "B": (10, 0, 10), "D": (60, 120, 5)},
                [("A", "B"), ("A", "D"), ("D", "B")])
    req = Request("A", "B")
    plan = make_planner(default_planner(), g, planning_profile(profile, MARGIN)).plan(req)
    assert isinstance(plan, Plan) and plan.path == ("A", "B")
    res, events, tel = run_virtual(fly(g, profile, req, plan))
    down = [e for e in events if isinstance(e, Deviation) and "touched down on A" in e.reason]
    assert len(down) == 1, [getattr(e, "reason", e.kind) for e in events]
    assert res.delivered, res.reason
    assert res.path == ("A", "D", "B") and res.replans == 1
    assert res.flown_s < 120.0  # no long wait on the stuck move (the sim gives up after 300 s)
    assert near(g, "B", tel) < 2.0 and res.min_soc >= profile.reserve
