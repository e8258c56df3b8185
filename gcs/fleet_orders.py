"""Orders given to a fleet while it flies, and what it does, per drone and per order.

``LiveOrders`` rides along ``gcs.fleet_run.fly_fleet`` (its ``live`` argument), on the fleet's
event loop: it sees every runner event and every leg flown, keeps the state of every order
(assigned, to the pickup, loaded, delivered, rejected, failed) and a short event list per
drone, and takes new orders (``add``). A new order is planned in by the greedy strategy's
insertion (``planners.fleet_strategy.best_insertion``) against the *live* reservation book, so
it sees the bookings as they have moved while flying: each drone is taken at the end of its
schedule (a drone standing idle from now, with the SoC it has), the order goes to the one
that touches down at its destination first, and its legs are appended to that drone's
schedule and booked (``gcs.fleet_live.LiveBook.extend``). When no drone can serve it because
idle drones stand on its pads, those move off to a free charger first, as when planning.
Every method runs on the fleet's loop; another thread hands work in with
``loop.call_soon_threadsafe``.
"""

from __future__ import annotations

import asyncio
import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from gcs.events import (
    Aborted,
    Delivered,
    Deviation,
    Event,
    LegStarted,
    Replanned,
    StopReached,
)
from planners.fleet_legs import DroneState, FleetNetwork, Insertion, move_away
from planners.fleet_model import Drone, FleetPlan, Leg, Order
from planners.fleet_strategy import best_insertion


@dataclass
class OrderState:
    """One order as the fleet serves it."""

    order: Order
    drone: str = ""
    state: str = "assigned"  # assigned, to pickup, loaded, delivered, rejected, failed
    reason: str = ""
    touchdown_s: float | None = None  # flown touchdown at the destination
    typed: bool = False  # given while the fleet flies


@dataclass(frozen=True, slots=True)
class Line:
    """One line of a drone's (or the fleet's) events, at fleet time ``t``."""

    t: float
    text: str
    level: str = "info"  # info, good, warn, error


class LiveOrders:
    """Orders in, events out, for a flying fleet (see the module docstring)."""

    def __init__(self, graph: Any, planning: Sequence[Drone], fp: FleetPlan,
                 orders: Sequence[Order], planner: str) -> None:
        self.graph = graph
        self.planner = planner
        self.planning = {d.id: d for d in planning}  # profiles with the runner's margin
        self.orders: dict[str, OrderState] = {}
        by_id = {o.id: o for o in orders}
        for a in fp.assignments:
            if a.order is not None and a.order in by_id:
                self.orders[a.order] = OrderState(by_id[a.order], drone=a.drone)
        for r in fp.rejected:
            if r.order is not None and r.order in by_id:
                self.orders[r.order] = OrderState(by_id[r.order], state="rejected",
                                                  reason=r.reason)
        self.ctx: Any = None  # gcs.fleet_run._Ctx, once flying
        self.legs: dict[str, list[tuple[str | None, Leg]]] = {}
        self.drones: dict[str, Drone] = {}
        self.vehicles: Mapping[str, Any] = {}
        self.done: dict[str, int] = {}  # legs flown per drone
        self.ended: set[str] = set()  # drones whose flying ended (a leg not delivered)
        self.events: dict[str, list[Line]] = {}  # per drone, in order
        self.fleet_lines: list[Line] = []  # assignments and rejections of new orders
        self._wake: dict[str, asyncio.Event] = {}
        self._net: FleetNetwork | None = None
        self._pending: list[Order] = []  # given before the fleet began flying

    # -- the fleet run's hooks ----------------------------------------------------------------
    def attach(self, ctx: Any, legs: dict[str, list[tuple[str | None, Leg]]],
               drones: Sequence[Drone], vehicles: Mapping[str, Any]) -> None:
        """Called by ``fly_fleet`` once its book and schedules are made."""
        self.ctx, self.legs, self.vehicles = ctx, legs, vehicles
        self.drones = {d.id: d for d in drones}
        for d in drones:
            self.done[d.id] = 0
            self.events[d.id] = []
            self._wake[d.id] = ctx.wake[d.id]  # the run's: an idle drone wakes to new legs
            n = len(legs.get(d.id, ()))
            self._say(d.id, f"at {d.start}, {n} leg(s) planned")
        pending, self._pending = self._pending, []
        for o in pending:
            self.add(o)

    def leg_done(self, did: str, res: Any) -> None:
        """Leg ``res`` (a ``gcs.fleet_run.LegFlown``) of ``did`` ended."""
        self.done[did] += 1
        o = self.orders.get(res.order) if res.order is not None else None
        if res.outcome != "delivered":
            self.ended.add(did)
            self._say(did, f"{res.outcome}: {res.reason}", "error")
            for oid, _leg in self.legs[did][self.done[did] - 1:]:
                st = self.orders.get(oid) if oid is not None else None
                if st is not None and st.state != "delivered":
                    st.state, st.reason = "failed", res.reason or res.outcome
            return
        if o is not None and res.destination == o.order.destination:
            o.state, o.touchdown_s = "delivered", res.touchdown_s
            self._say(did, f"delivered {o.order.id} at {res.destination}", "good")

    def event(self, did: str, ev: Event) -> None:
        """A runner event of drone ``did``: its order's state and its event list."""
        k = self.ctx.leg_of.get(did)
        oid, leg = self.legs[did][k] if k is not None else (None, None)
        match ev:
            case LegStarted() if ev.leg == 0 and leg is not None:
                what = f"order {oid}" if oid else "a move"
                self._say(did, f"lifts off {ev.frm} for {leg.destination} ({what}), "
                               f"SoC {ev.soc:.0%}")
                o = self.orders.get(oid) if oid is not None else None
                if o is not None and o.state in ("assigned", "to pickup", "loaded"):
                    o.state = "loaded" if leg.source == o.order.source else "to pickup"
            case StopReached() if leg is None or ev.node != leg.destination:
                self._say(did, f"stop {ev.node}: SoC {ev.soc:.0%} (planned "
                               f"{ev.planned_soc:.0%})")
            case Delivered():
                self._say(did, f"touched down at {ev.node}, SoC {ev.soc:.0%}")
            case Deviation():
                self._say(did, f"deviation at {ev.node}: {ev.reason}", "warn")
            case Replanned():
                self._say(did, f"replanned at {ev.at}: {ev.why}", "warn")
            case Aborted():
                self._say(did, f"aborted ({ev.cause}): {ev.reason}", "error")
            case _:
                pass

    # -- new orders -----------------------------------------------------------------------
    @property
    def net(self) -> FleetNetwork:
        if self._net is None:
            self._net = FleetNetwork(self.graph, self.planner)
        return self._net

    def add(self, order: Order) -> str | None:
        """Plan ``order`` in now: None when a drone got it, else why not (it is rejected)."""
        if self.ctx is None:
            self._pending.append(order)
            return None
        now = self.ctx.now()
        if order.id in self.orders:
            used = f"order id {order.id!r} is already used"
            self._fleet(f"order {order.id}: rejected: {used}", "error")
            return used
        order = dataclasses.replace(order, ready_s=max(order.ready_s, now))
        st = self.orders[order.id] = OrderState(order, typed=True)
        why: str | None
        if order.deadline_s is not None and order.deadline_s < order.ready_s:
            why = f"deadline {order.deadline_s:g} s is before now ({now:.1f} s)"
        else:
            why = self._insert(order, now)
        if why is not None:
            st.state, st.reason = "rejected", why
            self._fleet(f"order {order.id} {order.source} → {order.destination}: "
                        f"rejected: {why}", "error")
            return why
        return None

    def _insert(self, order: Order, now: float) -> str | None:
        book = self.ctx.book.book
        got = best_insertion(self.net, book, self._states(now), order)
        if isinstance(got, str):
            moved = False
            for s in self._states(now):
                if self._idle(s.drone.id) and s.node in (order.source, order.destination):
                    ins = move_away(self.net, book, s, {order.source, order.destination})
                    if ins is not None:
                        self._append(s.drone.id, ins, f"moves off {s.node} for {order.id}")
                        moved = True
            if moved:
                got = best_insertion(self.net, book, self._states(now), order)
        if isinstance(got, str):
            return got
        state, ins = got
        did = state.drone.id
        self.orders[order.id].drone = did
        self._append(did, ins, f"assigned {order.id}")
        self._fleet(f"order {order.id} {order.source} → {order.destination}: to {did}, "
                    f"touchdown {ins.touchdown_s:.1f} s", "good")
        return None

    def _idle(self, did: str) -> bool:
        return did not in self.ended and self.done[did] >= len(self.legs[did])

    def _states(self, now: float) -> list[DroneState]:
        """Each drone still flying as the planner sees it: at the end of its schedule (a drone
        standing idle: from now, with the SoC its vehicle reports)."""
        out = []
        for did, drone in self.planning.items():
            if did in self.ended or did not in self.ctx.book.drones:
                continue
            tail = self.ctx.book.drones[did].stays[-1]
            mine = self.legs[did]
            soc = mine[-1][1].soc_landed if mine else self.drones[did].soc
            if self._idle(did):
                tel = getattr(self.vehicles.get(did), "telemetry", None)
                soc = tel.soc if tel is not None else soc
            out.append(DroneState(drone=drone, node=tail.pad, t=max(tail.t0, now), soc=soc,
                                  tail=tail))
        return out

    def _append(self, did: str, ins: Insertion, why: str) -> None:
        new: list[tuple[str | None, Leg]] = [
            (None if ins.order is None else ins.order.id, g) for g in ins.legs]
        if ins.move is not None:
            new.append((None, ins.move))
        clash = self.ctx.book.extend(did, [g for _o, g in new], why)
        self.legs[did].extend(new)
        self._say(did, f"{why}: {len(new)} leg(s), lift-off {new[0][1].depart_s:.1f} s")
        self.ctx.notify(clash, f"{did} took more legs")
        self._wake[did].set()

    # -- lines ----------------------------------------------------------------------------
    def _say(self, did: str, text: str, level: str = "info") -> None:
        t = self.ctx.now() if self.ctx is not None else 0.0
        self.events[did].append(Line(t, text, level))

    def _fleet(self, text: str, level: str = "info") -> None:
        self.fleet_lines.append(Line(self.ctx.now(), text, level))
