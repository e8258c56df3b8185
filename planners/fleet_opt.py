"""The ``batch`` fleet strategy: assignment rounds solved as an integer program (docs/fleet.md).

Orders are taken in batches of ``BATCH`` by ready time. Each round looks at the earliest-ready
orders still open in the batch (at most ``WINDOW`` times the number of drones), prices each
order with the ``CHOICES`` drones that would deliver it first, by inserting the order at the
end of that drone's schedule against the current reservation book (its delivery time:
touchdown minus ready), and solves

    minimise   sum c[d, o] x[d, o] - M sum x[d, o]
    subject to sum_o x[d, o] <= 1  (each drone),  sum_d x[d, o] <= 1  (each order),  x binary

with cvxpy and HiGHS: as many orders as possible, then the least total delivery time. The
chosen pairs are inserted in ready order; an insertion that the ones before it made impossible
is priced again next round. An order that no drone can serve in a round is tried once more
after the batch (the others' moves may have freed its pads), and rejected if it still fails.
"""

from __future__ import annotations

import math

import numpy as np

from planners.fleet_legs import (
    DroneState,
    FleetNetwork,
    Insertion,
    commit,
    insertion,
    lower_bound,
)
from planners.fleet_model import Order, Rejection
from planners.fleet_strategy import best_insertion, evict, strategy
from planners.reservations import Book

BATCH = 50
CHOICES = 8  # drones priced per order: the ones that would deliver it first
WINDOW = 0.5  # a round looks at half as many orders as there are drones


def _assign(cost: np.ndarray) -> list[tuple[int, int]]:
    """The (drone, order) pairs of the round's integer program (finite costs only)."""
    import cvxpy as cp

    ok = np.isfinite(cost)
    pairs = [(int(d), int(o)) for d, o in zip(*np.nonzero(ok), strict=True)]
    if not pairs:
        return []
    c = np.array([cost[d, o] for d, o in pairs])
    big = float(c.max()) * len(pairs) + 1.0
    x = cp.Variable(len(pairs), boolean=True)
    cons = []
    for axis in (0, 1):
        groups: dict[int, list[int]] = {}
        for k, p in enumerate(pairs):
            groups.setdefault(p[axis], []).append(k)
        for ks in groups.values():
            if len(ks) > 1:
                cons.append(cp.sum(x[ks]) <= 1)
    prob = cp.Problem(cp.Minimize((c - big) @ x), cons)
    prob.solve(solver=cp.HIGHS)
    if x.value is None:
        msg = f"assignment program ended {prob.status}"
        raise RuntimeError(msg)
    return [pairs[k] for k in np.flatnonzero(x.value > 0.5)]


def _priced(net: FleetNetwork, book: Book, states: list[DroneState],
            order: Order) -> list[tuple[int, Insertion]]:
    """The ``CHOICES`` drones that would deliver ``order`` first, with their insertions
    (tried by lower bound; a drone whose bound is no earlier than the last of them is not)."""
    ranked = sorted(range(len(states)), key=lambda d: lower_bound(net, states[d], order))
    out: list[tuple[int, Insertion]] = []
    for d in ranked:
        if len(out) >= CHOICES and lower_bound(net, states[d], order) >= out[-1][1].touchdown_s:
            break
        got = insertion(net, book, states[d], order)
        if isinstance(got, Insertion):
            out.append((d, got))
            out.sort(key=lambda p: p[1].touchdown_s)
            del out[CHOICES:]
    return out


@strategy("batch", "assignment rounds over batches of orders, an integer program (cvxpy, HiGHS)")
def batch(net: FleetNetwork, book: Book, states: list[DroneState],
          orders: list[Order]) -> list[Rejection]:
    out: list[Rejection] = []
    width = max(1, math.ceil(WINDOW * len(states)))
    for start in range(0, len(orders), BATCH):
        open_ = list(orders[start:start + BATCH])
        later: list[Order] = []
        while open_:
            window = open_[:width]
            cost = np.full((len(states), len(window)), np.inf)
            found: dict[tuple[int, int], Insertion] = {}
            for o, order in enumerate(window):
                for d, ins in _priced(net, book, states, order):
                    cost[d, o] = ins.delivery_s
                    found[d, o] = ins
            stuck = [window[o] for o in range(len(window)) if not np.isfinite(cost[:, o]).any()]
            for order in stuck:
                open_.remove(order)
            chosen = sorted(_assign(cost), key=lambda p: (window[p[1]].ready_s, window[p[1]].line))
            priced = book.version
            for d, o in chosen:
                st, order = states[d], window[o]
                # The first pair goes in as priced; the book has changed for the others, so
                # they are priced again, and given to the best drone now if that drone is late.
                got: Insertion | tuple[DroneState, Insertion] | str = found[d, o]
                if book.version != priced:
                    again = insertion(net, book, st, order)
                    if isinstance(again, str) or again.touchdown_s > found[d, o].touchdown_s + 1.0:
                        got = best_insertion(net, book, states, order)
                        if (isinstance(again, Insertion) and not isinstance(got, str)
                                and again.touchdown_s <= got[1].touchdown_s):
                            got = again
                    else:
                        got = again
                if isinstance(got, Insertion):
                    commit(book, st, got)
                    open_.remove(order)
                elif not isinstance(got, str):
                    commit(book, *got)
                    open_.remove(order)
            # Orders that no drone could serve this round: once more now, then after the batch.
            for order in stuck:
                best = best_insertion(net, book, states, order)
                if isinstance(best, str) and evict(net, book, states, order):
                    best = best_insertion(net, book, states, order)
                if isinstance(best, str):
                    later.append(order)
                else:
                    commit(book, *best)
        for order in sorted(later, key=lambda o: (o.ready_s, o.line)):
            best = best_insertion(net, book, states, order)
            if isinstance(best, str) and evict(net, book, states, order):
                best = best_insertion(net, book, states, order)
            if isinstance(best, str):
                out.append(Rejection(order.id, best, order.line))
            else:
                commit(book, *best)
    return out
