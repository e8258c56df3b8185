"""Building blocks shared by the two MILP back-ends (planners.milp on a small network,
planners.milp_corridor on a request's corridor): sparse linear rows over the binary and
continuous vectors, the slack kept from busy-window edges, and the muted first HiGHS object."""

from __future__ import annotations

import os
import sys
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
