"""What every fleet strategy shares: the registry of strategies and the two moves they are
built from, the best insertion of an order over the drones and the eviction of idle drones
from an order's pads. ``planners.fleet`` (greedy, seed) and ``planners.fleet_opt`` (batch)
both register here, so neither imports the other's strategies."""

from __future__ import annotations

from collections.abc import Callable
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
from planners.reservations import Book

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
