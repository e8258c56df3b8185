"""A flying fleet's second thoughts before a lift-off (docs/fleet.md, "Flying a fleet").

A drone that has not lifted off yet and finds a pad of its next leg taken (another drone is
late, the bookings moved) does not only wait its turn: ``fresh_leg`` plans that leg again
from now against the live reservations (the single-delivery back-ends see every full pad as
busy, as in fleet planning), and the fleet flies whichever touches down first. When the drone
is late itself (held on its pad, or waiting), ``best_taker`` asks whether a drone standing
idle would now deliver its order earlier; the order is then given to it (the fleet log
records the reassignment). ``fresh_leg``, ``order_of``, ``idle_state`` and ``best_taker``
are pure functions of the network, the book and the drones' states; ``replan_before`` and
``give_away`` apply them to the run's shared state (``FleetCtx``), which ``gcs.fleet_run``
flies.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from gcs.fleet_live import Flown, LiveBook
from links.vehicle import Vehicle
from planners.fleet_legs import (
    DroneState,
    FleetNetwork,
    Insertion,
    best_leg,
    insertion,
    shifted,
)
from planners.fleet_model import Drone, Leg, Order
from planners.reservations import Book

# A flown touchdown comes up to about a second before the plan's, and a lift-off from a
# charging stop a few seconds after it (the runner charges by the reported SoC): a drone
# checking its landings before it lifts off keeps this much clear before each.
GUARD_S = 5.0
REPLAN_GAIN_S = 1.0  # a fresh leg is flown when it touches down this much earlier
REASSIGN_GAIN_S = 10.0  # an order changes drone when the other delivers it this much earlier


def fresh_leg(net: FleetNetwork, book: Book, drone: Drone, leg: Leg, *, now: float,
              soc: float) -> Leg | None:
    """``leg`` planned again from ``now`` on its source, with ``soc`` there now (charging on
    a charger while it stays), around the others' bookings in ``book``; None when no leg
    is found. The stay on the source may stretch while the pad is free for ``drone``."""
    did = drone.id
    got = best_leg(net, book, drone.profile, src=leg.source, t_land=now, soc_land=soc,
                   earliest=now, dst=leg.destination, payload=leg.payload_kg, deadline=None,
                   can_hold=lambda t: book.fits(leg.source, now, t, did), drone=did)
    return got if isinstance(got, Leg) else None


def order_of(oid: str, legs: Sequence[Leg], known: Mapping[str, Order]) -> Order:
    """The order that ``legs`` (its legs, the loaded one last) serve: as read, when
    ``known``; else as the legs tell it, ready no earlier than the planned lift-off with the
    parcel (which is never before the order's ready time) and with no deadline."""
    if oid in known:
        return known[oid]
    loaded = legs[-1]
    return Order(oid, loaded.source, loaded.destination, loaded.payload_kg, loaded.depart_s)


def idle_state(live: LiveBook, drone: Drone, *, now: float, soc: float) -> DroneState:
    """Where an idle drone stands, as ``planners.fleet_legs`` prices an insertion from: on
    the pad of its last stay since ``now`` (or its touchdown, if later), with ``soc``."""
    tail = live.drones[drone.id].stays[-1]
    return DroneState(drone=drone, node=tail.pad, t=max(now, tail.t0), soc=soc, tail=tail)


def best_taker(net: FleetNetwork, book: Book, idle: Sequence[DroneState], order: Order, *,
               beat: float) -> tuple[DroneState, Insertion] | None:
    """The idle drone that would touch down with ``order`` first, by its insertion against
    ``book``, when that is ``REASSIGN_GAIN_S`` before ``beat`` (the late drone's touchdown);
    else None."""
    best: tuple[DroneState, Insertion] | None = None
    for st in idle:
        got = insertion(net, book, st, order)
        if isinstance(got, Insertion) and (best is None
                                           or got.touchdown_s < best[1].touchdown_s):
            best = (st, got)
    if best is None or best[1].touchdown_s > beat - REASSIGN_GAIN_S:
        return None
    return best


# ----------------------------------------------------------------- the fleet run's decisions


@dataclass
class FleetCtx:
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
    # each drone's legs still to fly and flown, in order (grows when it is given an order)
    sched: dict[str, list[tuple[str | None, Leg]]] = field(default_factory=dict)
    plan_drones: dict[str, Drone] = field(default_factory=dict)  # with the planning reserve
    vehicles: Mapping[str, Vehicle] = field(default_factory=dict)
    orders: dict[str, Order] = field(default_factory=dict)
    held: dict[str, float] = field(default_factory=dict)  # drone -> no lift-off before
    stay_of: dict[str, int] = field(default_factory=dict)  # drone -> the stay it is on
    idle: set[str] = field(default_factory=set)  # standing with no leg left: may take one
    ended: set[str] = field(default_factory=set)
    wake: dict[str, asyncio.Event] = field(default_factory=dict)
    done: asyncio.Event = field(default_factory=asyncio.Event)  # every drone idle or ended
    given: dict[str, list[tuple[str | None, Leg, str]]] = field(default_factory=dict)
    reassigned: list[dict[str, Any]] = field(default_factory=list)
    live: Any = None  # gcs.fleet_orders.LiveOrders: events out, orders in while flying
    _net: FleetNetwork | None = None

    @property
    def net(self) -> FleetNetwork:
        """Shortest paths and back-end views for pricing a leg or an order in flight."""
        if self._net is None:
            self._net = FleetNetwork(self.graph, self.planner)
        return self._net

    def check_done(self) -> None:
        """Every drone idle or ended: the run is over (never with live orders coming in)."""
        if self.live is None and self.idle | self.ended >= set(self.sched):
            self.done.set()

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


def landings(leg: Leg, stay_t1: float) -> list[tuple[str, float, float]]:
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


def give_away(ctx: FleetCtx, did: str, k: int, ready: float) -> bool:
    """Drone ``did`` cannot lift off leg ``k`` before ``ready``: give its order to an idle
    drone that would now deliver it earlier (``gcs.fleet_dispatch.best_taker``). Only an
    order not picked up yet, whose legs (and moves) end the drone's schedule. True when
    given: ``did``'s legs from ``k`` on are gone, the other's are booked."""
    legs = ctx.sched[did]
    oid = legs[k][0]
    if (not ctx.coordinate or not ctx.idle or oid is None
            or (k > 0 and legs[k - 1][0] == oid)
            or any(o not in (oid, None) for o, _ in legs[k:])):
        return False
    mine = [leg for o, leg in legs[k:] if o == oid]
    order = order_of(oid, mine, ctx.orders)
    beat = mine[-1].touchdown_s + max(ready - legs[k][1].depart_s, 0.0)
    now = ctx.now()
    idle = []
    for c in sorted(ctx.idle):
        tel = ctx.vehicles[c].telemetry
        if tel is not None:
            idle.append(idle_state(ctx.book, ctx.plan_drones[c], now=now, soc=tel.soc))
    held = ctx.book.suspend(did, k)
    got = best_taker(ctx.net, ctx.book.book, idle, order, beat=beat) if idle else None
    if got is None:
        ctx.book.resume(held)
        return False
    st, ins = got
    to = st.drone.id
    new = [(oid, g) for g in ins.legs] + ([(None, ins.move)] if ins.move is not None else [])
    ctx.book.drop(held, f"{oid} given to {to}")
    clash = ctx.book.extend(to, [g for _, g in new], f"takes {oid} from {did}")
    ctx.given[did] = [(o, g, to) for o, g in legs[k:]]
    del legs[k:]
    ctx.sched[to].extend(new)
    ctx.idle.discard(to)
    ctx.wake[to].set()
    rec = {"order": oid, "from": did, "to": to, "t": round(now, 3),
           "touchdown_s": round(ins.touchdown_s, 3), "instead_of_s": round(beat, 3)}
    ctx.reassigned.append(rec)
    ctx.replanned.add(did)
    ctx.log({"kind": "reassigned", **rec,
             "why": f"{did} cannot lift off before {ready:.1f} s; {to} delivers "
                    f"{beat - ins.touchdown_s:.1f} s earlier"})
    ctx.notify(clash, f"{to} takes {oid}")
    return True


def replan_before(ctx: FleetCtx, drone: Drone, k: int, cand: Leg, turn: float,
                   stay_end: float, vehicle: Vehicle) -> Leg | None:
    """Leg ``k`` would wait ``turn`` s for a taken pad: plan it anew against the bookings
    as they are (``gcs.fleet_dispatch.fresh_leg``, waiting its turn too where it must), and
    return the new leg when it touches down ``REPLAN_GAIN_S`` earlier (booked, in the
    schedule); None to wait its turn. Either way the fleet log says what was weighed."""
    did = drone.id
    tel = vehicle.telemetry
    if tel is None:
        return None
    now = ctx.now()
    alt = fresh_leg(ctx.net, ctx.book.book, ctx.plan_drones[did], cand, now=now, soc=tel.soc)
    alt_turn = (ctx.book.next_free(did, landings(alt, max(stay_end, alt.touchdown_s)))
                if alt is not None else None)
    wait_td = cand.touchdown_s + turn
    rec: dict[str, Any] = {"kind": "replan_before_lift_off", "drone": did, "leg": k,
                           "wait_touchdown_s": round(wait_td, 3)}
    if alt is None or alt_turn is None:
        ctx.log({**rec, "chosen": "wait", "why": "no new leg fits the bookings"})
        return None
    if alt_turn > 1e-6:
        alt = shifted(alt, alt_turn)
    rec["new_touchdown_s"] = round(alt.touchdown_s, 3)
    rec["new_stops"] = [st.node for st in alt.plan.stops]
    if alt.touchdown_s > wait_td - REPLAN_GAIN_S:
        ctx.log({**rec, "chosen": "wait", "why": "the new leg lands no earlier"})
        return None
    ctx.log({**rec, "chosen": "new", "why": "the new leg lands earlier than waiting its turn"})
    ctx.replanned.add(did)
    legs = ctx.sched[did]
    legs[k] = (legs[k][0], alt)
    clash = ctx.book.replace_leg(did, k, alt, "planned anew before lift-off")
    ctx.notify(clash, f"{did} planned leg {k} anew")
    return alt
