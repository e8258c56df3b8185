"""Building blocks shared by the two MILP back-ends (planners.milp on a small network,
planners.milp_corridor on a request's corridor): sparse linear rows over the binary and
continuous vectors, the slack kept from busy-window edges, and the muted first HiGHS object."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import scipy.sparse as sp

# Slack (s) kept from busy-window edges, so HiGHS's 1e-7 feasibility tolerance cannot land a
# recomputed plan a hair inside a window.
T_MARGIN = 1e-5


_banner_done = False


def quiet_highs_banner() -> None:
    """Create the process's first HiGHS object with stdout muted: HiGHS prints its banner on
    file descriptor 1 when the first one is made, which would corrupt ``--json`` output."""
    global _banner_done
    if _banner_done:
        return
    import highspy

    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    _banner_done = True


Row = dict[tuple[str, int], float]


def add(a: Row, b: Row) -> Row:
    """Sum of two sparse rows."""
    out = dict(a)
    for key, val in b.items():
        out[key] = out.get(key, 0.0) + val
    return out


def scale(a: Row, c: float) -> Row:
    """``a`` times ``c``."""
    return {key: c * val for key, val in a.items()}


class Rows:
    """Linear rows over the binary ("B") and continuous ("C") vectors, as sparse matrices."""

    def __init__(self) -> None:
        self._rows: dict[bool, list[tuple[Row, float]]] = {True: [], False: []}

    def eq(self, row: Row, rhs: float) -> None:
        self._rows[True].append((row, rhs))

    def le(self, row: Row, rhs: float) -> None:
        self._rows[False].append((row, rhs))

    def matrices(self, nb: int, nc: int, *, eq: bool) -> tuple[sp.csr_matrix, sp.csr_matrix,
                                                               np.ndarray]:
        """(binary part, continuous part, right-hand side) of the eq or le rows."""
        trip: dict[str, tuple[list[int], list[int], list[float]]] = {
            "B": ([], [], []), "C": ([], [], [])}
        rhs = []
        for r, (row, b) in enumerate(self._rows[eq]):
            rhs.append(b)
            for (kind, col), val in row.items():
                if val != 0.0:
                    ri, ci, vi = trip[kind]
                    ri.append(r)
                    ci.append(col)
                    vi.append(val)
        m = len(rhs)
        mb = sp.csr_matrix((trip["B"][2], (trip["B"][0], trip["B"][1])), shape=(m, nb))
        mc = sp.csr_matrix((trip["C"][2], (trip["C"][0], trip["C"][1])), shape=(m, nc))
        return mb, mc, np.array(rhs)


Term = Callable[[int], Row]


def leg_rows(
    rows: Rows, arcs: Sequence[tuple[int, int, float, float]], *, soc_col: int, time_col: int,
    arc_col: int, lift_soc: Term, lift_time: Term, reserve: float, horizon: float,
    down_slack: float = 0.0,
) -> None:
    """On a flown arc (u, v, flight s, SoC e), binary ``arc_col + k`` set: the touchdown SoC at
    v is u's lift-off SoC less e and its time u's lift-off time plus the flight (big-M rows;
    SoC lies in [reserve, 1], so the SoC's M are tight; ``down_slack`` widens the lower one)."""
    for k, (u, v, f, e) in enumerate(arcs):
        sv, qu = {("C", soc_col + v): 1.0}, lift_soc(u)
        m_up, m_dn = 1.0 - reserve + e, max(1.0 - reserve - e, 0.0) + down_slack
        rows.le(add(add(sv, scale(qu, -1.0)), {("B", arc_col + k): m_up}), m_up - e)
        rows.le(add(add(scale(sv, -1.0), qu), {("B", arc_col + k): m_dn}), m_dn + e)
        m_t = horizon + f
        tv, tu = {("C", time_col + v): 1.0}, lift_time(u)
        rows.le(add(add(scale(tv, -1.0), tu), {("B", arc_col + k): m_t}), m_t - f)
        rows.le(add(add(tv, scale(tu, -1.0)), {("B", arc_col + k): m_t}), m_t + f)


def window_rows(
    rows: Rows, wins: Sequence[tuple[int, float, float]], *, time_col: int, side_col: int,
    lift_time: Term, landed: Callable[[int, float], Row], horizon: float, stop_s: float,
) -> None:
    """A stop at v (``landed(v, c)``: c x landed there) lies outside busy window [w0, w1] of
    v: binary ``side_col + k`` set, it lifts off by w0; clear, it touches down after w1."""
    for k, (v, w0, w1) in enumerate(wins):
        m_w = 2.0 * horizon + abs(w0) + abs(w1)
        side = {("B", side_col + k): m_w}  # side 1: lift off before w0
        rows.le(add(add(lift_time(v), side), landed(v, m_w)), w0 - T_MARGIN + 2.0 * m_w)
        touch = add({("C", time_col + v): -1.0}, landed(v, -stop_s))
        rows.le(add(add(touch, scale(side, -1.0)), landed(v, m_w)), -(w1 + T_MARGIN) + m_w)


def polish(
    binaries: np.ndarray, continuous: np.ndarray, objective: int, first_free: int,
    eq_m: tuple[Any, Any, np.ndarray], le_m: tuple[Any, Any, np.ndarray],
) -> tuple[np.ndarray, np.ndarray]:
    """The MILP's answer with its binaries rounded and fixed (path, CC-CV segments, window
    sides) and the continuous part re-solved as an LP, free of the big-M slack that
    near-integral binaries leave; the MILP's own continuous values where the LP fails.
    ``eq_m`` and ``le_m`` are (binary block, continuous block, right-hand side)."""
    import warnings

    import cvxpy as cp

    bv = np.round(binaries)
    cv = continuous
    yc = cp.Variable(len(continuous))
    lp = cp.Problem(cp.Minimize(yc[objective]), [
        yc[first_free:] >= 0.0, eq_m[1] @ yc == eq_m[2] - eq_m[0] @ bv,
        le_m[1] @ yc <= le_m[2] - le_m[0] @ bv,
    ])
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            lp.solve(solver=cp.HIGHS, primal_feasibility_tolerance=1e-9)
        if lp.status == "optimal" and yc.value is not None:
            cv = np.asarray(yc.value)
    except cp.error.SolverError:
        pass
    return bv, cv
