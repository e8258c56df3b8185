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
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.events import Aborted, Delivered, Event, LegStarted, Replanned, StopReached
from gcs.fleet_live import Flown, LiveBook, schedules
from gcs.flightlog import FlightLog
from links.vehicle import Vehicle
from planners.fleet_legs import shifted
from planners.fleet_model import Drone, FleetPlan, Leg
from planners.plan import Request

LATE_TOL_S = 0.5  # a lift-off later than this against its booking moves the bookings
# A flown touchdown comes up to about a second before the plan's, and a lift-off from a
# charging stop a few seconds after it (the runner charges by the reported SoC): a drone
# checking its landings before it lifts off keeps this much clear before each.
GUARD_S = 5.0
SOC_TOL = 0.02  # a lift-off SoC this far below the plan's is charged up first, on a charger
MAX_CHARGE_WAIT_S = 1800.0


@dataclass(frozen=True, slots=True)
class LegFlown:
    """One leg as flown against its plan."""

    order: str | None
    source: str
    destination: str
    planned_depart_s: float
    depart_s: float
    planned_touchdown_s: float
    touchdown_s: float | None  # None: not reached
    outcome: str  # delivered (the leg's end reached), aborted, link-lost, not-flown
    reason: str
    replans: int
    waited_s: float  # how long it waited its turn before lifting off

    def to_json(self) -> dict[str, Any]:
        return {"order": self.order, "source": self.source, "destination": self.destination,
                "planned_depart_s": round(self.planned_depart_s, 3),
                "depart_s": round(self.depart_s, 3),
                "planned_touchdown_s": round(self.planned_touchdown_s, 3),
                "touchdown_s": None if self.touchdown_s is None else round(self.touchdown_s, 3),
                "outcome": self.outcome, "reason": self.reason, "replans": self.replans,
                "waited_s": round(self.waited_s, 3)}


@dataclass
class DroneRun:
    """One drone's run: its legs as flown and its flight log."""

    drone: str
    legs: list[LegFlown] = field(default_factory=list)
    log: Path | None = None

    @property
    def ok(self) -> bool:
        return all(g.outcome == "delivered" for g in self.legs)

    def to_json(self) -> dict[str, Any]:
        return {"drone": self.drone, "ok": self.ok, "flight_log": str(self.log or ""),
                "legs": [g.to_json() for g in self.legs]}


@dataclass
class FleetRun:
    """What a fleet run returns: per-drone runs, the flown landed intervals and the checks."""

    drones: list[DroneRun]
    flown: Flown
    conflicts: list[dict[str, Any]]
    assigned: list[str]  # orders the plan assigned
    delivered: list[str]  # of those, delivered as flown
    replanned: list[str]  # drones that replanned (waited their turn or replanned in flight)
    reservation_changes: int
    fleet_log: Path | None = None

    @property
    def touchdown_error_s(self) -> list[float]:
        """Flown minus planned touchdown of every leg flown to its end."""
        return [g.touchdown_s - g.planned_touchdown_s for d in self.drones for g in d.legs
                if g.touchdown_s is not None]

    @property
    def aborted(self) -> bool:
        return any(not d.ok for d in self.drones)

    def summary(self) -> dict[str, Any]:
        """The ``skyway fleet run --json`` object."""
        err = self.touchdown_error_s
        return {
            "orders_assigned": len(self.assigned), "delivered": len(self.delivered),
            "undelivered": sorted(set(self.assigned) - set(self.delivered)),
            "legs": sum(len(d.legs) for d in self.drones), "touchdowns": len(err),
            "touchdown_late_mean_s": round(sum(err) / len(err), 3) if err else 0.0,
            "touchdown_late_max_s": round(max(err), 3) if err else 0.0,
            "touchdown_early_max_s": round(-min(err), 3) if err else 0.0,
            "conflicts": len(self.conflicts), "conflict_list": self.conflicts[:20],
            "replanned": self.replanned, "reservation_changes": self.reservation_changes,
            "landed": [iv.to_json() for iv in self.flown.intervals],
            "drones": [d.to_json() for d in self.drones],
            "fleet_log": str(self.fleet_log or ""),
        }


@dataclass
class _Ctx:
    """What every drone's task shares."""

    graph: Any
    planner: str
    book: LiveBook
    flown: Flown
    now: Callable[[], float]
    log: Callable[[dict[str, Any]], None]
    runners: dict[str, Any] = field(default_factory=dict)  # drone -> runner in the air
    leg_of: dict[str, int] = field(default_factory=dict)
    replanned: set[str] = field(default_factory=set)
    changes: int = 0
    options: Any = None
    coordinate: bool = True
    time_scale: float = 1.0  # fleet seconds per loop second
    live: Any = None  # gcs.fleet_orders.LiveOrders: events out, orders in while flying

    def notify(self, others: list[str], why: str) -> None:
        """Tell the drones whose bookings clash now: one in the air gets the pad busy."""
        if not self.coordinate:
            return
        for did in others:
            self.replanned.add(did)
            self.log({"kind": "clash", "drone": did, "why": why, "t": round(self.now(), 3)})
            runner = self.runners.get(did)
            if runner is None:
                continue  # it checks its landings again before it lifts off
            k = self.leg_of[did]
            bk = self.book.drones[did]
            for e in [*bk.stops[k], bk.stays[k + 1]]:
                if not self.book.book.fits(e.pad, e.t0, e.t1, did):
                    windows = [w for w in self.book.book.full_windows(e.pad, did)
                               if w[1] > self.now()]
                    for w0, w1 in windows[:3]:
                        runner.mark_busy(e.pad, (max(w0, self.now()), min(w1, 1e7)))


async def fly_fleet(
    graph: Any, drones: list[Drone], fp: FleetPlan, vehicles: Mapping[str, Vehicle], *,
    planner: str = "mixed", hold: Mapping[str, float] | None = None,
    flights: Path | None = None, fleet_log: FlightLog | None = None,
    time_scale: float = 1.0, connect_timeout_s: float = 10.0, coordinate: bool = True,
    live: Any = None,
) -> FleetRun:
    """Fly ``fp`` with one vehicle per drone (connected here, closed at the end).

    ``hold``: drone id -> the fleet time before which that drone cannot lift off (it is
    late: a later ready than planned). ``flights``: where each drone's flight log goes
    (None: no logs). ``time_scale``: vehicle seconds per loop second (1 on a virtual loop).
    ``coordinate`` False: each drone flies its plan as given, whatever the others do (a
    baseline, to see the conflicts that moving the bookings avoids). ``live``: a
    ``gcs.fleet_orders.LiveOrders`` that sees every event and may give a drone more legs while
    the fleet flies (its drones then wait for more instead of ending; cancel the run to end).
    """
    from gcs.runner import RunnerOptions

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
    ctx = _Ctx(graph=graph, planner=planner, book=book, flown=Flown(), now=now, log=log,
               options=RunnerOptions(), coordinate=coordinate, time_scale=time_scale,
               live=live)
    log({"kind": "fleet_start", "strategy": fp.strategy, "drones": [d.id for d in drones]})
    for a in fp.assignments:
        log({"kind": "assignment", "order": a.order, "drone": a.drone,
             "legs": [{"source": g.source, "destination": g.destination,
                       "depart_s": g.depart_s, "touchdown_s": g.touchdown_s} for g in a.legs]})
    legs = schedules(fp)
    for d in drones:
        ctx.flown.land(d.id, d.start, d.ready_s)
        legs.setdefault(d.id, [])  # one list per drone: a live fleet appends to it
    if live is not None:
        live.attach(ctx, legs, drones, vehicles)
    hold = dict(hold or {})
    try:
        runs = await asyncio.gather(*(
            _fly_drone(ctx, d, legs[d.id], vehicles[d.id], hold.get(d.id), flights)
            for d in drones))
    finally:
        for v in vehicles.values():
            await v.close()
    ctx.flown.close()
    conflicts = ctx.flown.conflicts(slots)
    assigned = [a.order for a in fp.assignments if a.order is not None]
    delivered = [g.order for r in runs for g in r.legs
                 if g.order is not None and g.outcome == "delivered"
                 and _is_last_leg(legs[r.drone], g)]
    out = FleetRun(drones=list(runs), flown=ctx.flown, conflicts=conflicts, assigned=assigned,
                   delivered=delivered, replanned=sorted(ctx.replanned),
                   reservation_changes=ctx.changes,
                   fleet_log=fleet_log.path if fleet_log is not None else None)
    log({"kind": "summary", **{k: v for k, v in out.summary().items()
                               if k not in ("landed", "drones")}})
    return out


def _is_last_leg(legs: list[tuple[str | None, Leg]], g: LegFlown) -> bool:
    mine = [leg for oid, leg in legs if oid == g.order]
    return bool(mine) and mine[-1].destination == g.destination


def _landings(leg: Leg, stay_t1: float) -> list[tuple[str, float, float]]:
    """Where a leg lands: its stops, and its touchdown until ``stay_t1`` (its next lift-off).

    Each from ``GUARD_S`` before, and, after a charging stop, from as much earlier as that
    charging lasts: a drone that lifts off with more SoC than planned charges less on the
    way and lands early."""
    out = []
    early = GUARD_S
    for s in leg.plan.stops:
        out.append((s.node, s.arrive_s - early, s.depart_s))
        early += s.charge_s
    out.append((leg.destination, leg.touchdown_s - early, max(stay_t1, leg.touchdown_s)))
    return out


def _inbound(ctx: _Ctx, did: str, pad: str) -> float:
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


def _deficit_s(ctx: _Ctx, drone: Drone, leg: Leg, vehicle: Vehicle) -> float:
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


async def _charge_deficit(ctx: _Ctx, did: str, leg: Leg, vehicle: Vehicle) -> float:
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


async def _watch_lift_off(ctx: _Ctx, did: str, vehicle: Vehicle, k: int, node: str) -> None:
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


async def _sleep_until(ctx: _Ctx, t: float) -> None:
    while ctx.now() < t - 1e-9:
        await asyncio.sleep((t - ctx.now()) / ctx.time_scale)


async def _fly_drone(ctx: _Ctx, drone: Drone, legs: list[tuple[str | None, Leg]],
                     vehicle: Vehicle, hold: float | None, flights: Path | None) -> DroneRun:
    from gcs.flightlog import new_flight_id

    run = DroneRun(drone.id)
    did = drone.id
    log: FlightLog | None = None
    if flights is not None and legs:
        log = FlightLog(flights / f"{new_flight_id(did, legs[-1][1].destination)}.jsonl")
        run.log = log.path
        log.write({"kind": "fleet_drone", "drone": did, "vehicle": drone.vehicle,
                   "start": drone.start, "legs": len(legs)})
    try:
        if hold is not None and hold > drone.ready_s and legs:
            late = ctx.book.stays_until(did, 0, hold, f"held until {hold:.1f} s")
            ctx.notify(late, f"{did} is held on {drone.start} until {hold:.1f} s")
        k = 0
        while k < len(legs) or (ctx.live is not None and await ctx.live.more(did, k)):
            oid, leg = legs[k]
            res = await _fly_leg(ctx, drone, k, oid, leg, legs, vehicle, hold, log)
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
        if log is not None:
            log.write({"kind": "summary", "drone": did, "ok": run.ok,
                       "legs": [g.to_json() for g in run.legs]})
            log.close()
    return run


async def _fly_leg(ctx: _Ctx, drone: Drone, k: int, oid: str | None, leg: Leg,
                   legs: list[tuple[str | None, Leg]], vehicle: Vehicle, hold: float | None,
                   log: FlightLog | None) -> LegFlown:
    from gcs.cmd_fly import log_writer
    from gcs.runner import MissionError, MissionRunner

    did = drone.id
    planned = leg
    await _sleep_until(ctx, max(leg.depart_s, hold or 0.0))
    # Lift off late (held, or landed late): the leg is flown from now, and before lifting off
    # the drone waits its turn while a pad it would land on is taken by another's booking.
    waited = await _charge_deficit(ctx, did, leg, vehicle)
    stay_end = legs[k + 1][1].depart_s if k + 1 < len(legs) else 1e7
    for _ in range(20):
        delay = max(ctx.now() - leg.depart_s, 0.0)
        cand = shifted(leg, delay) if delay > LATE_TOL_S else leg
        turn = (ctx.book.next_free(did, _landings(cand, stay_end + max(delay, 0.0)))
                if ctx.coordinate else None)
        if turn is None or turn <= 1e-6:
            leg = cand
            break
        waited += turn
        ctx.replanned.add(did)
        ctx.log({"kind": "wait_turn", "drone": did, "leg": k, "wait_s": round(turn, 3),
                 "why": "a pad it would land on is taken then"})
        mine = ctx.book.stays_until(did, k, ctx.now() + turn, "waits its turn")
        ctx.notify(mine, f"{did} waits its turn on {leg.source}")
        await _sleep_until(ctx, ctx.now() + turn)
    t_off = ctx.now()
    if abs(t_off - leg.depart_s) > 1e-6:
        leg = shifted(planned, t_off - planned.depart_s)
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
              planner: str = "mixed", hold: Mapping[str, float] | None = None,
              flights: Path | None = None, fleet_log: FlightLog | None = None,
              headwind: Mapping[str, float] | None = None,
              coordinate: bool = True) -> FleetRun:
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
                     coordinate=coordinate)
    if sims:
        from gcs.simtime import run_virtual

        return run_virtual(coro, speedup)
    return asyncio.run(coro)
