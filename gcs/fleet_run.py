"""Fly a fleet plan: every drone's legs at once, one ``MissionRunner`` per leg (docs/fleet.md).

``fly_fleet`` runs one task per drone on the running event loop. A drone stands on its pad
until its next leg's ``depart_s`` (loading, unloading, charging), then flies that leg with a
``MissionRunner``. In-process ``sim`` vehicles run on ``gcs.simtime.VirtualTimeLoop``
(``run_fleet``): the loop's clock is every vehicle's clock, so a fleet run is the same
sequence of steps at any speed, and ``--speedup max`` plays it as fast as the CPU goes.

Fleet time is seconds after the plan's epoch: the loop's clock since the fleet began (times
the vehicles' speedup on an ordinary loop). Each leg's plan is shifted to lift off when the
drone really lifts off, so that its runner's mission time is fleet time too.

As flown, the reservations follow the drones (``gcs.fleet_live.LiveBook``): a drone that is
held (``hold``: it is ready later than planned) or lifts off late moves its bookings, and a
touchdown later than booked moves that stay. Before every lift-off a drone checks its leg's
landings against the others' bookings; when a pad it would land on is taken then, it
replans by waiting its turn on the pad it stands on (its bookings move in turn). A drone in
the air whose stop or destination turns taken is told by ``MissionRunner.mark_busy``. The
landed intervals as flown (``gcs.fleet_live.Flown``) are checked against the pads' slots.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from gcs.events import Aborted, BusyPad, Delivered, Event, LegStarted, Replanned, StopReached
from gcs.fleet_dispatch import GUARD_S, FleetCtx, give_away, landings, replan_before
from gcs.fleet_live import Flown, LiveBook, schedules
from gcs.fleet_results import DroneRun, FleetRun, LegFlown
from gcs.flightlog import FlightLog
from links.vehicle import Vehicle
from planners.fleet_legs import shifted
from planners.fleet_model import Drone, FleetPlan, Leg, Order
from planners.plan import Request

__all__ = ["DroneRun", "FleetRun", "LegFlown", "fly_fleet", "in_process", "open_vehicles",
           "planning_drones", "run_fleet"]

Hold = float | tuple[float, float]  # held until t; or (known at, held until)

LATE_TOL_S = 0.5  # a lift-off later than this against its booking moves the bookings
SOC_TOL = 0.02  # a lift-off SoC this far below the plan's is charged up first, on a charger
MAX_CHARGE_WAIT_S = 1800.0


async def fly_fleet(
    graph: Any, drones: list[Drone], fp: FleetPlan, vehicles: Mapping[str, Vehicle], *,
    planner: str = "mixed", hold: Mapping[str, Hold] | None = None,
    flights: Path | None = None, fleet_log: FlightLog | None = None,
    time_scale: float = 1.0, connect_timeout_s: float = 10.0, coordinate: bool = True,
    orders: Sequence[Order] = (), live: Any = None,
) -> FleetRun:
    """Fly ``fp`` with one vehicle per drone (connected here, closed at the end).

    ``hold``: drone id -> the fleet time before which that drone cannot lift off (it is
    late: a later ready than planned), known from the start; or (known at, held until):
    it turns late at that fleet time (a fault found on the pad, say), when the others may
    already be in the air. ``orders``: the orders as read (their ready times and deadlines
    price a reassignment; without them, the plan's legs tell them). ``flights``: where each
    drone's flight log goes
    (None: no logs). ``time_scale``: vehicle seconds per loop second (1 on a virtual loop).
    ``coordinate`` False: each drone flies its plan as given, whatever the others do (a
    baseline, to see the conflicts that moving the bookings avoids). ``live``: a
    ``gcs.fleet_orders.LiveOrders`` that sees every event and may give a drone more legs while
    the fleet flies (its drones then stand idle for more instead of ending; cancel the run to
    end it).
    """
    from gcs.runner import runner_options

    loop = asyncio.get_running_loop()
    for v in vehicles.values():
        await v.connect(timeout_s=connect_timeout_s)
    t0 = loop.time()

    def now() -> float:
        return (loop.time() - t0) * time_scale

    def log(rec: dict[str, Any]) -> None:
        ctx.changes += rec.get("kind") == "reservation"
        if fleet_log is not None:
            fleet_log.write({"t": round(now(), 3), **rec})

    slots = {str(v): d["pad"].slots for v, d in graph.nodes(data=True) if d.get("pad")}
    busy = {str(v): tuple(d["pad"].busy) for v, d in graph.nodes(data=True)
            if d.get("pad") and d["pad"].busy}
    starts = {d.id: (d.start, d.ready_s) for d in drones}
    book = LiveBook(fp, slots, busy, starts, log=lambda r: log(r))
    legs = schedules(fp)
    ctx = FleetCtx(graph=graph, planner=planner, book=book, flown=Flown(), now=now, log=log,
               options=runner_options(graph), coordinate=coordinate, time_scale=time_scale,
               sched={d.id: list(legs.get(d.id, [])) for d in drones},
               plan_drones={d.id: d for d in planning_drones(drones)}, vehicles=vehicles,
               orders={o.id: o for o in orders}, wake={d.id: asyncio.Event() for d in drones},
               live=live)
    log({"kind": "fleet_start", "strategy": fp.strategy, "drones": [d.id for d in drones]})
    for a in fp.assignments:
        log({"kind": "assignment", "order": a.order, "drone": a.drone,
             "legs": [{"source": g.source, "destination": g.destination,
                       "depart_s": g.depart_s, "touchdown_s": g.touchdown_s} for g in a.legs]})
    for d in drones:
        ctx.flown.land(d.id, d.start, d.ready_s)
    if live is not None:
        live.attach(ctx, ctx.sched, drones, vehicles)
    hold = dict(hold or {})
    late = [asyncio.ensure_future(_late_at(ctx, did, *h)) for did, h in hold.items()
            if isinstance(h, tuple)]
    try:
        runs = await asyncio.gather(*(
            _fly_drone(ctx, d, vehicles[d.id], _at_start(hold.get(d.id)), flights)
            for d in drones))
    finally:
        for task in late:
            task.cancel()
        for v in vehicles.values():
            await v.close()
    ctx.flown.close()
    conflicts = ctx.flown.conflicts(slots)
    assigned = [a.order for a in fp.assignments if a.order is not None]
    delivered = [g.order for r in runs for g in r.legs
                 if g.order is not None and g.outcome == "delivered"
                 and _is_last_leg(ctx.sched[r.drone], g)]
    out = FleetRun(drones=list(runs), flown=ctx.flown, conflicts=conflicts, assigned=assigned,
                   delivered=delivered, replanned=sorted(ctx.replanned),
                   reservation_changes=ctx.changes,
                   fleet_log=fleet_log.path if fleet_log is not None else None,
                   reassigned=ctx.reassigned)
    log({"kind": "summary", **{k: v for k, v in out.summary().items()
                               if k not in ("landed", "drones")}})
    return out


def _is_last_leg(legs: list[tuple[str | None, Leg]], g: LegFlown) -> bool:
    mine = [leg for oid, leg in legs if oid == g.order]
    return bool(mine) and mine[-1].destination == g.destination


def _inbound(ctx: FleetCtx, did: str, pad: str) -> float:
    """The latest time ``did`` may stay on ``pad`` for a want of its own (charging): until
    ``GUARD_S`` before a drone in the air is booked to land there (it cannot wait its turn)."""
    t = ctx.now()
    book = ctx.book.book
    cap = book.slots.get(pad, 1)
    times = []
    for e in book.on(pad):
        if e.drone == did or e.drone not in ctx.runners or e.t0 < t:
            continue
        # would it find the pad full with this drone still on it?
        there = sum(1 for o in book.on(pad) if o.drone not in (did, e.drone)
                    and o.t0 <= e.t0 < max(o.t1, o.t0 + 1e-3))
        if there + 1 >= cap:
            times.append(e.t0 - GUARD_S)
    return max(min(times), t) if times else math.inf


def _deficit_s(ctx: FleetCtx, drone: Drone, leg: Leg, vehicle: Vehicle) -> float:
    """Seconds of charging on ``leg``'s source until the vehicle has the SoC ``leg`` was
    planned to lift off with (0: it has it, or the pad does not charge)."""
    from planners.energy import charge_time

    tel = vehicle.telemetry
    pad = ctx.graph.nodes[leg.source].get("pad")
    if (tel is None or tel.soc >= leg.soc - SOC_TOL or pad is None or not pad.charger
            or not vehicle.can_charge):
        return 0.0
    rate = pad.charge_per_s or drone.profile.charge_per_s
    return charge_time(drone.profile, tel.soc, leg.soc, rate)


async def _charge_deficit(ctx: FleetCtx, did: str, leg: Leg, vehicle: Vehicle) -> float:
    """On a charger, wait until the vehicle has the SoC the leg was planned to lift off with
    (the legs before cost a little more than planned: lift-off, landing, turns); the seconds
    waited. Elsewhere the leg is flown with what there is, and the runner replans if needed."""
    tel = vehicle.telemetry
    pad = ctx.graph.nodes[leg.source].get("pad")
    if tel is None or tel.soc >= leg.soc - SOC_TOL or pad is None or not pad.charger:
        return 0.0
    if not vehicle.can_charge:
        return 0.0
    t0 = ctx.now()
    until = min(t0 + MAX_CHARGE_WAIT_S, _inbound(ctx, did, leg.source))
    while ctx.now() < until:
        tel = vehicle.telemetry
        if tel is None or tel.soc >= leg.soc - SOC_TOL / 4:
            break
        await asyncio.sleep(1.0 / ctx.time_scale)
    waited = ctx.now() - t0
    ctx.log({"kind": "charge_deficit", "drone": did, "at": leg.source,
             "wait_s": round(waited, 3), "soc": round(tel.soc if tel else math.nan, 4),
             "planned_soc": round(leg.soc, 4)})
    return waited


async def _watch_lift_off(ctx: FleetCtx, did: str, vehicle: Vehicle, k: int, node: str) -> None:
    """Record the moment a drone landed at a stop leaves the ground (the runner reports the
    next leg only once the climb is done); a landing off the plan is booked until then."""
    from links.vehicle import LandedState

    while True:
        await asyncio.sleep(0.1 / ctx.time_scale)
        tel = vehicle.telemetry
        if tel is not None and tel.landed != LandedState.ON_GROUND:
            ctx.flown.lift(did, ctx.now())
            ctx.book.lifted(did, k, node, ctx.now())
            return


async def _sleep_until(ctx: FleetCtx, t: float) -> None:
    while ctx.now() < t - 1e-9:
        await asyncio.sleep((t - ctx.now()) / ctx.time_scale)


def _at_start(h: Hold | None) -> float | None:
    """A hold known from the start (a number), else None."""
    return h if isinstance(h, (int, float)) else None


async def _late_at(ctx: FleetCtx, did: str, known: float, until: float) -> None:
    """At fleet time ``known``, drone ``did`` turns out late: no lift-off before ``until``.
    The stay it is on (or lands on next, in the air) stretches to then."""
    await _sleep_until(ctx, known)
    ctx.held[did] = max(ctx.held.get(did, 0.0), until)
    k = ctx.leg_of[did] + 1 if did in ctx.runners else ctx.stay_of.get(did, 0)
    ctx.log({"kind": "late", "drone": did, "until_s": round(until, 3)})
    if k < len(ctx.book.drones[did].stays):
        late = ctx.book.stays_until(did, k, until, f"held until {until:.1f} s")
        ctx.notify(late, f"{did} is held until {until:.1f} s")


async def _wait_for_work(ctx: FleetCtx, did: str, k: int) -> bool:
    """Stand idle (another drone may give this one its order) until given a leg (True) or
    until every drone is idle or ended (False)."""
    ctx.idle.add(did)
    ctx.check_done()
    while not ctx.done.is_set() and len(ctx.sched[did]) <= k:
        ev = ctx.wake[did]
        ev.clear()
        waits = [asyncio.ensure_future(ev.wait()), asyncio.ensure_future(ctx.done.wait())]
        _, pending = await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
        for w in pending:
            w.cancel()
    ctx.idle.discard(did)
    return len(ctx.sched[did]) > k


async def _fly_drone(ctx: FleetCtx, drone: Drone, vehicle: Vehicle, hold: float | None,
                     flights: Path | None) -> DroneRun:
    from gcs.flightlog import new_flight_id

    run = DroneRun(drone.id)
    did = drone.id
    legs = ctx.sched[did]
    log: FlightLog | None = None
    try:
        if hold is not None and hold > drone.ready_s:
            ctx.held[did] = hold
            if legs:
                late = ctx.book.stays_until(did, 0, hold, f"held until {hold:.1f} s")
                ctx.notify(late, f"{did} is held on {drone.start} until {hold:.1f} s")
        k = 0
        while True:
            if k >= len(legs):
                if not await _wait_for_work(ctx, did, k):
                    break
                continue
            oid, leg = legs[k]
            if flights is not None and log is None:
                log = FlightLog(flights / f"{new_flight_id(did, legs[-1][1].destination)}.jsonl")
                run.log = log.path
                log.write({"kind": "fleet_drone", "drone": did, "vehicle": drone.vehicle,
                           "start": drone.start, "legs": len(legs)})
            res = await _fly_leg(ctx, drone, k, oid, leg, legs, vehicle, log)
            if res is None:  # its order went to another drone: the legs are gone from ``legs``
                for oid2, leg2, to in ctx.given.pop(did, []):
                    run.legs.append(LegFlown(oid2, leg2.source, leg2.destination,
                                             leg2.depart_s, math.nan, leg2.touchdown_s, None,
                                             "reassigned", f"given to {to}", 0, 0.0))
                continue
            run.legs.append(res)
            k += 1
            if ctx.live is not None:
                ctx.live.leg_done(did, res)
            if res.outcome != "delivered":
                for oid2, leg2 in legs[k:]:
                    run.legs.append(LegFlown(oid2, leg2.source, leg2.destination,
                                             leg2.depart_s, math.nan, leg2.touchdown_s, None,
                                             "not-flown", "an earlier leg ended", 0, 0.0))
                break
    finally:
        ctx.ended.add(did)
        ctx.idle.discard(did)
        ctx.check_done()
        if log is not None:
            log.write({"kind": "summary", "drone": did, "ok": run.ok,
                       "legs": [g.to_json() for g in run.legs]})
            log.close()
    return run


async def _fly_leg(ctx: FleetCtx, drone: Drone, k: int, oid: str | None, leg: Leg,
                   legs: list[tuple[str | None, Leg]], vehicle: Vehicle,
                   log: FlightLog | None) -> LegFlown | None:
    """Fly leg ``k`` of ``drone``: None when its order was given to another drone first."""
    from gcs.cmd_fly import log_writer
    from gcs.runner import MissionError, MissionRunner

    did = drone.id
    planned = base = leg
    ctx.stay_of[did] = k
    await _sleep_until(ctx, leg.depart_s)
    if ctx.now() < ctx.held.get(did, 0.0) - 1e-9:
        # Held (late): an idle drone may deliver the order sooner; else wait to be ready.
        if give_away(ctx, did, k, ctx.held[did]):
            return None
        while ctx.now() < ctx.held.get(did, 0.0) - 1e-9:
            await _sleep_until(ctx, ctx.held[did])
    # Lift off late (held, or landed late): the leg is flown from now, and before lifting off
    # the drone checks its landings against the others' bookings: when a pad it would land
    # on is taken then, it plans the leg anew, gives its order away, or waits its turn.
    waited = await _charge_deficit(ctx, did, leg, vehicle)
    for _ in range(20):
        stay_end = legs[k + 1][1].depart_s if k + 1 < len(legs) else 1e7
        delay = max(ctx.now() - base.depart_s, 0.0)
        cand = shifted(base, delay) if delay > LATE_TOL_S else base
        turn = (ctx.book.next_free(did, landings(cand, stay_end + max(delay, 0.0)))
                if ctx.coordinate else None)
        if turn is None or turn <= 1e-6:
            leg = cand
            break
        alt = replan_before(ctx, drone, k, cand, turn, stay_end + max(delay, 0.0), vehicle)
        if alt is not None:
            base = alt
            t_w = ctx.now()
            await _sleep_until(ctx, alt.depart_s)
            waited += ctx.now() - t_w + await _charge_deficit(ctx, did, alt, vehicle)
            continue
        if give_away(ctx, did, k, ctx.now() + turn):
            return None
        waited += turn
        ctx.replanned.add(did)
        ctx.log({"kind": "wait_turn", "drone": did, "leg": k, "wait_s": round(turn, 3),
                 "why": "a pad it would land on is taken then"})
        mine = ctx.book.stays_until(did, k, ctx.now() + turn, "waits its turn")
        ctx.notify(mine, f"{did} waits its turn on {leg.source}")
        await _sleep_until(ctx, ctx.now() + turn)
    t_off = ctx.now()
    if abs(t_off - leg.depart_s) > 1e-6:
        leg = shifted(base, t_off - base.depart_s)
    others = ctx.book.lift_off(did, k, t_off, leg, f"lifts off leg {k} at {t_off:.1f} s")
    ctx.notify(others, f"{did} moved its bookings")
    if vehicle.sim is not None:
        vehicle.sim.payload_kg = leg.payload_kg
    request = Request(source=leg.source, destination=leg.destination, payload_kg=leg.payload_kg,
                      soc=leg.soc, depart_s=leg.depart_s)
    runner = MissionRunner(vehicle, ctx.graph, drone.profile, leg.plan, request,
                           planner=ctx.planner, options=ctx.options)
    touchdown: list[float] = []
    watch: list[asyncio.Future[None]] = []

    def on_event(ev: Event) -> None:
        t = ctx.now()
        if isinstance(ev, LegStarted):
            ctx.flown.lift(did, t)
        elif isinstance(ev, StopReached):
            ctx.flown.land(did, ev.node, t)
            if ev.node != leg.destination:
                ctx.notify(ctx.book.stop_reached(did, k, ev.node, t),
                           f"{did} touched down on stop {ev.node} at {t:.1f} s")
            watch.append(asyncio.ensure_future(_watch_lift_off(ctx, did, vehicle, k, ev.node)))
        elif isinstance(ev, Delivered):
            ctx.flown.land(did, ev.node, t)
            touchdown.append(t)
            late = ctx.book.touched_down(did, k, t)
            ctx.notify(late, f"{did} touched down on {ev.node} at {t:.1f} s")
        elif isinstance(ev, Aborted) and ev.node is not None:
            ctx.flown.land(did, ev.node, t)
        elif isinstance(ev, BusyPad):
            ctx.log({"kind": "busy_pad", "drone": did, "leg": k, "node": ev.node,
                     "action": ev.action, "until_s": round(ev.until_s, 3), "to": ev.to,
                     "soc": round(ev.soc, 4), "soc_after": round(ev.soc_after, 4),
                     "why": ev.reason})
            if ev.action == "hold":
                ctx.notify(ctx.book.holds(did, k, ev.node, ev.until_s,
                                          f"holds over {ev.node} until {ev.until_s:.1f} s"),
                           f"{did} holds over {ev.node}")
        elif isinstance(ev, Replanned):
            ctx.replanned.add(did)
            stops = [(s["node"], float(s["arrive_s"]), float(s["depart_s"]))
                     for s in ev.plan.get("stops", ())]
            td = float(ev.plan["arrive_s"]) + drone.profile.stop_s
            clash = ctx.book.replanned(did, k, stops, td, ev.why)
            ctx.notify(clash, f"{did} replanned: {ev.why}")

    runner.subscribe(on_event)
    if ctx.live is not None:
        runner.subscribe(lambda ev: ctx.live.event(did, ev))
    if log is not None:
        log.write({"kind": "start", "drone": did, "order": oid, "leg": k,
                   "source": leg.source, "destination": leg.destination,
                   "vehicle": drone.vehicle, "drone_profile": drone.profile.name,
                   "planner": leg.plan.planner, "plan": leg.to_json()})
        runner.subscribe(log_writer(log))
    ctx.runners[did] = runner
    ctx.leg_of[did] = k
    ctx.flown.lift(did, t_off)  # off the pad from the take-off command on
    try:
        res = await runner.run()
    except MissionError as exc:
        ctx.book.ended(did, k, leg.source, t_off, str(exc))
        return LegFlown(oid, leg.source, leg.destination, planned.depart_s, t_off,
                        planned.touchdown_s, None, "aborted", str(exc), 0, waited)
    finally:
        ctx.runners.pop(did, None)
        for w in watch:
            w.cancel()
    if not res.delivered:
        ctx.book.ended(did, k, res.node, ctx.now(), res.reason)
    elif k + 1 < len(legs):
        # Landed with less SoC than the next leg needs: say at once how long it will stay.
        nxt = legs[k + 1][1]
        ready = max(nxt.depart_s, min(ctx.now() + _deficit_s(ctx, drone, nxt, vehicle),
                                      _inbound(ctx, did, nxt.source)))
        if ready > nxt.depart_s + LATE_TOL_S:
            late = ctx.book.stays_until(did, k + 1, ready, f"charges until {ready:.1f} s "
                                        "for its next leg")
            ctx.notify(late, f"{did} stays on {nxt.source} until {ready:.1f} s")
    return LegFlown(oid, leg.source, leg.destination, planned.depart_s, t_off,
                    planned.touchdown_s, touchdown[0] if touchdown else None,
                    res.outcome, res.reason, res.replans, waited)


def planning_drones(drones: list[Drone], margin: float | None = None) -> list[Drone]:
    """``drones`` with the reserve the runner keeps in flight (``RunnerOptions.reserve_margin``
    over the profile's reserve, ``gcs.decide.planning_profile``): what a fleet plan that is
    to be flown is planned with. A plan to the bare reserve lands with nothing for what the
    energy model leaves out (lift-off, landing, turns), and its runner would divert to charge.
    """
    import dataclasses

    from gcs.decide import planning_profile
    from gcs.runner import RunnerOptions

    m = RunnerOptions().reserve_margin if margin is None else margin
    return [dataclasses.replace(d, profile=planning_profile(d.profile, m)) for d in drones]


def in_process(url: str) -> bool:
    """``sim`` (and ``sim:resets``, ``sim:drains``): the in-process vehicle, on virtual time."""
    return url == "sim" or url.startswith("sim:")


def open_vehicles(graph: Any, drones: list[Drone], *, speedup: float = 1.0,
                  tlogs: Path | None = None) -> dict[str, Vehicle]:
    """One not-yet-connected vehicle per drone, standing on its start with its SoC.

    An all-``sim`` fleet runs at the loop's rate (a virtual loop is vehicle time); in a mixed
    fleet every vehicle runs at ``speedup`` times real time (the simulators over sockets must
    have been started at ``speedup``)."""
    from gcs.cmd_fly import vehicle_options
    from links import open_vehicle

    out: dict[str, Vehicle] = {}
    virtual = all(in_process(d.vehicle) for d in drones)  # the loop's time is vehicle time
    for d in drones:
        sim = in_process(d.vehicle) and virtual
        tlog = (tlogs / f"{d.id}.tlog" if tlogs is not None and d.vehicle.startswith("mavlink:")
                else None)
        opts = vehicle_options(graph, d.profile, d.start, soc=d.soc,
                               speedup=1.0 if sim else speedup, tlog=tlog)
        v = out[d.id] = open_vehicle(d.vehicle, opts)
        if v.mission_pads is not None:  # Tello EDU: re-centre by the map's mission pads
            v.mission_pads.set_mission_pads({
                int(a["mission_pad"]): (float(a["x"]), float(a["y"]), float(a["z"]))
                for _, a in graph.nodes(data=True) if a.get("mission_pad")})
    return out


def run_fleet(graph: Any, drones: list[Drone], fp: FleetPlan, *, speedup: float | None,
              planner: str = "mixed", hold: Mapping[str, Hold] | None = None,
              flights: Path | None = None, fleet_log: FlightLog | None = None,
              headwind: Mapping[str, float] | None = None,
              coordinate: bool = True, orders: Sequence[Order] = ()) -> FleetRun:
    """Fly ``fp``: all-``sim`` fleets on a virtual-time loop at ``speedup`` (None: max),
    others on an ordinary loop at ``speedup`` times real time (a number then).

    ``headwind``: drone id -> drain factor of its ``sim`` vehicle (1: as planned)."""
    sims = all(in_process(d.vehicle) for d in drones)
    if not sims and speedup is None:
        msg = "--speedup max needs every drone on the in-process vehicle (sim)"
        raise ValueError(msg)
    vehicles = open_vehicles(graph, drones, speedup=speedup or 1.0)
    for did, factor in (headwind or {}).items():
        v = vehicles.get(did)
        if v is not None and v.sim is not None:
            v.sim.drain_factor = factor
    coro = fly_fleet(graph, drones, fp, vehicles, planner=planner, hold=hold, flights=flights,
                     fleet_log=fleet_log, time_scale=1.0 if sims else (speedup or 1.0),
                     coordinate=coordinate, orders=orders)
    if sims:
        from gcs.simtime import run_virtual

        return run_virtual(coro, speedup)
    return asyncio.run(coro)
