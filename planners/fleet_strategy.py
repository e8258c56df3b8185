"""What every fleet strategy shares: the registry of strategies and the moves they are built
from, the best insertion of an order over the drones, the eviction of idle drones from an
order's pads, greedy insertion of a run of orders, and forks of the book and the drones to
try a plan on before keeping it.

``planners.fleet`` (greedy, seed) and ``planners.fleet_opt`` (batch)
both register here, so neither imports the other's strategies."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from planners.fleet_legs import (
    DroneState,
    FleetNetwork,
    Insertion,
    commit,
    insertion,
    lower_bound,
    move_away,
)
from planners.fleet_model import Order, Rejection
from planners.reservations import Book, Entry

Strategy = Callable[[FleetNetwork, Book, list[DroneState], list[Order]], list[Rejection]]


@dataclass(frozen=True, slots=True)
class StrategyInfo:
    name: str
    summary: str
    run: Strategy


_STRATEGIES: dict[str, StrategyInfo] = {}


def strategy(name: str, summary: str) -> Callable[[Strategy], Strategy]:
    """Decorator: register a fleet strategy under ``name``."""

    def deco(fn: Strategy) -> Strategy:
        _STRATEGIES[name] = StrategyInfo(name, summary, fn)
        return fn

    return deco


def registered() -> list[StrategyInfo]:
    """The strategies registered so far, in registration order."""
    return list(_STRATEGIES.values())


def evict(net: FleetNetwork, book: Book, states: list[DroneState], order: Order) -> bool:
    """Move the idle drones standing on ``order``'s source or destination off it, so that
    another may land there (a drone stays put after its last flight, holding its slot).
    True when one moved."""
    moved = False
    for st in states:
        if st.node in (order.source, order.destination):
            ins = move_away(net, book, st, {order.source, order.destination})
            if ins is not None:
                commit(book, st, ins)
                moved = True
    return moved


def best_insertion(net: FleetNetwork, book: Book, states: list[DroneState],
                   order: Order) -> tuple[DroneState, Insertion] | str:
    """The drone whose insertion of ``order`` touches down first, or the nearest drone's reason.

    Drones are tried by a lower bound of their touchdown; once the best found is no later than
    the next bound, the rest cannot win."""
    ranked = sorted(states, key=lambda s: (lower_bound(net, s, order), s.drone.id))
    best: tuple[DroneState, Insertion] | None = None
    why: list[str] = []
    for st in ranked:
        if best is not None and lower_bound(net, st, order) >= best[1].touchdown_s:
            break
        got = insertion(net, book, st, order)
        if isinstance(got, str):
            why.append(f"{st.drone.id}: {got}")
        elif best is None or got.touchdown_s < best[1].touchdown_s:
            best = (st, got)
    if best is None:
        return "no drone can serve it (" + "; ".join(why[:2]) + ")"
    return best


def greedy_insert(net: FleetNetwork, book: Book, states: list[DroneState],
                  orders: Sequence[Order]) -> list[Rejection]:
    """Each order in turn to the drone that delivers it first (idle drones on its pads moved
    off when none can); the orders no drone can serve, with their reasons."""
    out: list[Rejection] = []
    for order in orders:
        got = best_insertion(net, book, states, order)
        if isinstance(got, str) and evict(net, book, states, order):
            got = best_insertion(net, book, states, order)
        if isinstance(got, str):
            out.append(Rejection(order.id, got, order.line))
        else:
            commit(book, got[0], got[1])
    return out


def fork(book: Book, states: list[DroneState]) -> tuple[Book, list[DroneState]]:
    """Copies of ``book`` and ``states`` (each drone's open stay the copy's entry) to try a
    plan on; ``adopt`` keeps one."""
    copy, entries = book.fork()
    return copy, [dataclasses.replace(st, tail=entries[id(st.tail)],
                                      assignments=list(st.assignments)) for st in states]


def adopt(book: Book, states: list[DroneState], fbook: Book,
          fstates: list[DroneState]) -> None:
    """Make the fork ``fbook``/``fstates`` the plan: its entries and drones replace them."""
    book.adopt(fbook)
    for st, f in zip(states, fstates, strict=True):
        st.node, st.t, st.soc, st.tail = f.node, f.t, f.soc, f.tail
        st.assignments = f.assignments


def score(states: list[DroneState], orders: Sequence[Order]) -> tuple[int, float]:
    """How well ``orders`` were served, to compare two plans of them: the number delivered
    (more is better) and their total delivery time (less is better)."""
    ready = {o.id: o.ready_s for o in orders}
    n, total = 0, 0.0
    for st in states:
        for oid, legs in st.assignments:
            if oid in ready:
                n += 1
                total += legs[-1].touchdown_s - ready[oid]
    return n, total


__all__ = ["Entry", "StrategyInfo", "adopt", "best_insertion", "evict", "fork",
           "greedy_insert", "registered", "score", "strategy"]
