"""The ``batch`` fleet strategy: assignment rounds solved as an integer program (docs/fleet.md).

Orders are taken in batches of ``BATCH`` by ready time. Each round looks at the earliest-ready
orders still open in the batch (at most ``WINDOW`` times the number of drones), prices each
order with the ``CHOICES`` drones that would deliver it first, by inserting the order at the
end of that drone's schedule against the current reservation book (its delivery time:
touchdown minus ready; drones ``SLACK_S`` later than the best, or after ``MAX_FAILS`` that
cannot serve it, are not priced; a price is a quick one, from the legs flown direct or with
one charging stop, without the back-end), and solves

    minimise   sum c[d, o] x[d, o] - M sum x[d, o]
    subject to sum_o x[d, o] <= 1  (each drone),  sum_d x[d, o] <= 1  (each order),  x binary

with cvxpy and HiGHS: as many orders as possible, then the least total delivery time. An
order that no drone can price so goes to the best drone by a full insertion (greedy's). The
chosen pairs are inserted in ready order; one priced on a book changed since is priced again
(and given to the best drone then if its price went up), and one that no drone can take then
is tried again after the batch. An order that no drone can serve in a round is tried once more
after the batch (the others' moves may have freed its pads), and rejected if it still fails.

Greedy's plan of the batch is the warm start: it is made on a fork of the book, and kept
instead of the rounds' when it delivers more of the batch, or as many in less total time.
Rounds of one order per drone can leave an order that greedy insertion serves (the drones
moved off its pads in another order; a drone the rounds gave a later order to first), so the
batch never delivers fewer of its orders than greedy would from the same start.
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
from planners.fleet_strategy import (
    adopt,
    best_insertion,
    evict,
    fork,
    greedy_insert,
    score,
    strategy,
)
from planners.reservations import Book

BATCH = 50
CHOICES = 4  # drones priced per order: the ones that would deliver it first
WINDOW = 0.5  # a round looks at half as many orders as there are drones
SLACK_S = 300.0  # a drone that cannot touch down within this of the best priced is not priced
MAX_FAILS = 3  # drones that cannot serve an order, tried after one that can, before giving up


def _assign(cost: np.ndarray) -> list[tuple[int, int]]:
    """The (drone, order) pairs of the round's integer program (finite costs only)."""
    import cvxpy as cp
    import scipy.sparse as sp

    d_idx, o_idx = np.nonzero(np.isfinite(cost))
    if not len(d_idx):
        return []
    c = cost[d_idx, o_idx]
    n = len(c)
    big = float(c.max()) * n + 1.0
    cols = np.arange(n)
    # One row per drone and one per order over the pairs: two sparse constraints, which cvxpy
    # compiles far faster than a constraint per drone and per order.
    per_drone = sp.csr_matrix((np.ones(n), (d_idx, cols)), shape=(cost.shape[0], n))
    per_order = sp.csr_matrix((np.ones(n), (o_idx, cols)), shape=(cost.shape[1], n))
    x = cp.Variable(n, boolean=True)
    prob = cp.Problem(cp.Minimize((c - big) @ x), [per_drone @ x <= 1, per_order @ x <= 1])
    prob.solve(solver=cp.HIGHS)
    if x.value is None:
        msg = f"assignment program ended {prob.status}"
        raise RuntimeError(msg)
    return [(int(d_idx[k]), int(o_idx[k])) for k in np.flatnonzero(x.value > 0.5)]


Memo = dict[tuple[int, str], tuple[tuple[str, float, int], Insertion | str, int]]


def _priced(net: FleetNetwork, book: Book, states: list[DroneState], order: Order,
            memo: Memo) -> list[tuple[int, Insertion, int]]:
    """The ``CHOICES`` drones that would deliver ``order`` first, with their insertions and
    the book version each was priced at (tried by lower bound; a drone whose bound is no
    earlier than the last of them is not). A drone whose schedule has not grown since it was
    last priced for ``order`` keeps that price (``memo``): the others' commits rarely change
    it, and a pair is priced again before it is committed on a changed book."""
    bounds = [lower_bound(net, st, order) for st in states]
    ranked = sorted(range(len(states)), key=lambda d: bounds[d])
    out: list[tuple[int, Insertion, int]] = []
    fails = 0
    for d in ranked:
        st = states[d]
        if len(out) >= CHOICES and bounds[d] >= out[-1][1].touchdown_s:
            break
        if out and (bounds[d] > out[0][1].touchdown_s + SLACK_S or fails >= MAX_FAILS):
            break  # the assignment would not pick it; greedy's warm start covers the rest
        sig = (st.node, st.t, len(st.assignments))
        seen = memo.get((d, order.id))
        if seen is not None and seen[0] == sig:
            got, version = seen[1], seen[2]
        else:
            got, version = insertion(net, book, st, order, backend=False), book.version
            memo[d, order.id] = (sig, got, version)
        if isinstance(got, Insertion):
            out.append((d, got, version))
            out.sort(key=lambda p: p[1].touchdown_s)
            del out[CHOICES:]
        elif out:
            fails += 1
    return out


@strategy("batch", "assignment rounds over batches of orders, an integer program (cvxpy, HiGHS)")
def batch(net: FleetNetwork, book: Book, states: list[DroneState],
          orders: list[Order]) -> list[Rejection]:
    out: list[Rejection] = []
    for start in range(0, len(orders), BATCH):
        part = orders[start:start + BATCH]
        gbook, gstates = fork(book, states)
        warm = greedy_insert(net, gbook, gstates, part)
        rejected = _rounds(net, book, states, part)
        (n_ip, t_ip), (n_g, t_g) = score(states, part), score(gstates, part)
        if n_g > n_ip or (n_g == n_ip and t_g < t_ip - 1e-6):
            adopt(book, states, gbook, gstates)
            rejected = warm
        out += rejected
    return out


def _rounds(net: FleetNetwork, book: Book, states: list[DroneState],
            part: list[Order]) -> list[Rejection]:
    """Assignment rounds over one batch (the module docstring); the orders rejected."""
    out: list[Rejection] = []
    width = max(1, math.ceil(WINDOW * len(states)))
    open_ = list(part)
    later: list[Order] = []
    memo: Memo = {}
    while open_:
        window = open_[:width]
        cost = np.full((len(states), len(window)), np.inf)
        found: dict[tuple[int, int], Insertion] = {}
        at: dict[tuple[int, int], int] = {}
        for o, order in enumerate(window):
            for d, ins, version in _priced(net, book, states, order, memo):
                cost[d, o] = ins.delivery_s
                found[d, o] = ins
                at[d, o] = version
        stuck = [window[o] for o in range(len(window)) if not np.isfinite(cost[:, o]).any()]
        for order in stuck:
            open_.remove(order)
        chosen = sorted(_assign(cost), key=lambda p: (window[p[1]].ready_s, window[p[1]].line))
        for d, o in chosen:
            st, order = states[d], window[o]
            # A pair priced on the book as it is goes in as priced; on a book changed since
            # (the pairs before it, a price kept from an earlier round) it is priced again,
            # and given to the best drone now if that drone is late.
            got: Insertion | tuple[DroneState, Insertion] | str = found[d, o]
            if book.version != at[d, o]:
                again = insertion(net, book, st, order)
                if isinstance(again, str) or again.touchdown_s > found[d, o].touchdown_s + 1.0:
                    got = best_insertion(net, book, states, order)
                    if (isinstance(again, Insertion) and not isinstance(got, str)
                            and again.touchdown_s <= got[1].touchdown_s):
                        got = again
                else:
                    got = again
            open_.remove(order)  # each round settles every chosen order: progress
            if isinstance(got, Insertion):
                commit(book, st, got)
            elif not isinstance(got, str):
                commit(book, *got)
            else:
                later.append(order)  # its quick price did not hold: after the batch
        # Orders that no drone could serve this round: once more now, then after the batch.
        for order in stuck:
            best = best_insertion(net, book, states, order)
            if isinstance(best, str) and evict(net, book, states, order):
                best = best_insertion(net, book, states, order)
            if isinstance(best, str):
                later.append(order)
            else:
                commit(book, *best)
    out += greedy_insert(net, book, states, sorted(later, key=lambda o: (o.ready_s, o.line)))
    return out
