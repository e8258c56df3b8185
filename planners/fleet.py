"""Fleet planning (docs/fleet.md): orders to drones, legs per drone, pads shared by reservation.

``plan_fleet(graph, drones, orders, strategy=..., planner=...)`` runs a registered strategy
and returns a ``FleetPlan``. Every strategy inserts orders one at a time at the end of a
drone's schedule (``planners.fleet_legs.insertion``) against one reservation book, so no
strategy can double-book a pad; an order that no drone can serve because idle drones stand on
its pads has them moved off (``evict``) and is tried again. They differ in which drone gets
which order:

- ``greedy``: each order by ready time to the drone that touches down at its destination first;
- ``batch``: orders in batches; each round assigns at most one order per drone by an integer
  program (cvxpy, HiGHS) that minimises the round's total delivery time, then inserts them;
- ``seed``: the seed's rule; each order to the drone free first, planned as if it flew alone,
  and flown later while a pad it needs is taken (it waits its turn).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import networkx as nx

from planners.fleet_legs import (
    DroneState,
    FleetNetwork,
    Insertion,
    commit,
    insertion,
    move_away,
)
from planners.fleet_model import (
    Assignment,
    Drone,
    FleetError,
    FleetPlan,
    Order,
    Rejection,
    Reservation,
)
from planners.fleet_strategy import (
    StrategyInfo,
    best_insertion,
    evict,
    greedy_insert,
    registered,
    strategy,
)
from planners.reservations import FOREVER, Book


def strategies() -> list[StrategyInfo]:
    """Every registered strategy (``batch`` registers on first use)."""
    import planners.fleet_opt  # noqa: F401  (registers "batch")

    return registered()


DEFAULT_STRATEGY = "greedy"


def plan_fleet(
    graph: nx.Graph, drones: Sequence[Drone], orders: Sequence[Order], *,
    strategy: str = DEFAULT_STRATEGY, planner: str = "mixed",
    rejected: Sequence[Rejection] = (), order_lines: int | None = None,
) -> FleetPlan:
    """Plan ``orders`` for ``drones`` on ``graph`` with ``strategy`` and back-end ``planner``.

    ``rejected`` are the lines already rejected by the reader; ``order_lines`` counts every
    order line (default: the orders plus those rejections).
    """
    known = {s.name: s for s in strategies()}
    if strategy not in known:
        msg = f"unknown fleet strategy {strategy!r}; available: {', '.join(known)}"
        raise FleetError(msg)
    t0 = time.perf_counter()
    net = FleetNetwork(graph, planner)
    slots = {p: pad.slots for p, pad in net.pads.items()}
    busy = {p: tuple(pad.busy) for p, pad in net.pads.items() if pad.busy}
    book = Book(slots=slots, busy=busy)
    states = _start(net, book, drones)
    out = known[strategy].run(net, book, states, sorted(orders, key=lambda o: (o.ready_s, o.line)))
    ms = (time.perf_counter() - t0) * 1e3
    count = order_lines if order_lines is not None else len(orders) + len(rejected)
    return _result(strategy, book, states, [*rejected, *out], count, ms, orders)


def _start(net: FleetNetwork, book: Book, drones: Sequence[Drone]) -> list[DroneState]:
    """Every drone standing on its start; one whose pad turns busy later moves off it first."""
    states = []
    for d in drones:
        if not book.fits(d.start, d.ready_s, d.ready_s):
            msg = f"drone {d.id!r}: start pad {d.start!r} is full or busy at {d.ready_s:g} s"
            raise FleetError(msg)
        tail = book.add(d.start, d.id, d.ready_s, FOREVER)
        states.append(DroneState(drone=d, node=d.start, t=d.ready_s, soc=d.soc, tail=tail))
    for st in states:
        if not book.free_from(st.node, st.t, st.drone.id):
            book.cut(st.tail, st.t)  # it may not stay: priced as if gone, then moved
            move = move_away(net, book, st, set())
            if move is None or not book.fits(st.node, st.t, move.lift_off, st.drone.id):
                msg = (f"drone {st.drone.id!r}: start pad {st.node!r} is busy later and the "
                       "drone cannot move off it in time")
                raise FleetError(msg)
            book.cut(st.tail, FOREVER)
            commit(book, st, move)
    return states


def _result(name: str, book: Book, states: list[DroneState], rejected: list[Rejection],
            count: int, ms: float, orders: Sequence[Order]) -> FleetPlan:
    ready = {o.id: o.ready_s for o in orders}
    rows: list[tuple[float, str, Assignment]] = []
    delivery: dict[str, float] = {}
    makespan = 0.0
    for st in states:
        for oid, legs in st.assignments:
            rows.append((legs[0].depart_s, st.drone.id, Assignment(oid, st.drone.id, legs)))
            makespan = max(makespan, legs[-1].touchdown_s)
            if oid is not None:
                delivery[oid] = legs[-1].touchdown_s - ready[oid]
    rows.sort(key=lambda r: (r[0], r[1]))
    res = [Reservation(e.pad, e.drone, e.t0, max(e.t0, makespan) if e.t1 >= FOREVER else e.t1)
           for e in book.entries()]
    res.sort(key=lambda r: (r.pad, r.t0, r.drone))
    order_pos = {o.id: o.line for o in orders}
    rejected.sort(key=lambda r: (r.line if r.line is not None else order_pos.get(r.order or "", 0)))
    return FleetPlan(strategy=name, assignments=tuple(r[2] for r in rows),
                     rejected=tuple(rejected), reservations=tuple(res), orders=count,
                     delivery_s=delivery, makespan_s=makespan, plan_ms=ms)


@strategy("greedy", "each order by ready time to the drone that delivers it first")
def greedy(net: FleetNetwork, book: Book, states: list[DroneState],
           orders: list[Order]) -> list[Rejection]:
    return greedy_insert(net, book, states, orders)


@strategy("seed", "the seed's rule: the drone free first plans alone, and waits its turn at pads")
def seed(net: FleetNetwork, book: Book, states: list[DroneState],
         orders: list[Order]) -> list[Rejection]:
    out: list[Rejection] = []
    for order in orders:
        why = _seed_one(net, book, states, order)
        if why is not None and evict(net, book, states, order):
            why = _seed_one(net, book, states, order)
        if why is not None:
            out.append(Rejection(order.id, f"no drone can serve it ({why})", order.line))
    return out


def _seed_one(net: FleetNetwork, book: Book, states: list[DroneState],
              order: Order) -> str | None:
    """Give ``order`` to the first drone free that can serve it (None), else the reasons of
    the first two drones."""
    why: list[str] = []
    for st in sorted(states, key=lambda s: (s.t, s.drone.id)):
        got = insertion(net, book, st, order, seed=True)
        if isinstance(got, Insertion):
            commit(book, st, got)
            return None
        why.append(f"{st.drone.id}: {got}")
    return "; ".join(why[:2])


@dataclass(frozen=True, slots=True)
class Summary:
    """A fleet plan's figures for ``skyway fleet compare`` and the benchmark.

    ``pad_utilisation``: landed drone-seconds over slot-seconds until the makespan, on the pads
    that the plan lands on at all (a drone standing between orders counts: it holds a slot).
    """

    strategy: str
    orders: int
    delivered: int
    mean_delivery_s: float | None
    p95_delivery_s: float | None
    makespan_s: float
    pad_utilisation: float
    plan_ms: float
    ms_per_order: float

    def to_json(self) -> dict[str, object]:
        return {k: getattr(self, k) for k in self.__slots__}


def summarise(fp: FleetPlan, slots: dict[str, int]) -> Summary:
    """The figures of ``fp``; ``slots`` per pad (default 1)."""
    vals = sorted(fp.delivery_s.values())
    p95 = None
    if vals:
        k = max(0, math.ceil(0.95 * len(vals)) - 1)
        p95 = vals[k]
    used = {r.pad for r in fp.reservations}
    landed = sum(max(0.0, r.t1 - r.t0) for r in fp.reservations)
    span = fp.makespan_s * sum(slots.get(p, 1) for p in used)
    return Summary(strategy=fp.strategy, orders=fp.orders, delivered=fp.delivered,
                   mean_delivery_s=fp.mean_delivery_s, p95_delivery_s=p95,
                   makespan_s=fp.makespan_s, pad_utilisation=landed / span if span > 0 else 0.0,
                   plan_ms=fp.plan_ms, ms_per_order=fp.plan_ms / max(fp.orders, 1))


__all__ = ["DEFAULT_STRATEGY", "StrategyInfo", "Summary", "best_insertion", "plan_fleet",
           "strategies", "strategy", "summarise"]
