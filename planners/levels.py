"""The continuous part of ``mixed``: charge levels and waits for a fixed stop set, as an LP.

For the chosen stops a cvxpy LP picks the CC and CV charge amounts at each stop (two variables
per stop, CC first, so the convex curve is modelled exactly; a stop whose arrival SoC lies above
the knee is put in "all CV" mode), the waits and hence every touchdown and lift-off time,
minimising the arrival time. It is built once per bucket of stop counts (1, 2, 4, 8, ...) with
``cp.Parameter``s (leg SoC costs, stop costs, charge rates, charger and wait masks, time bounds;
unused slots are zero-cost dummies) and re-solved warm with OSQP (an LP is a QP with P = 0;
always polished). The compiled problems live in a ``LevelSolver`` that each planner owns.
"""

from __future__ import annotations

import functools
import math
import threading
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from importlib.metadata import version
from typing import Any

import networkx as nx
import numpy as np

from planners.energy import DroneProfile
from planners.plan import Plan, Request
from planners.timeline import PathData, Schedule, timeline

# Time slack (s) kept from busy-window edges in the LP, which is solved to ~1e-6 relative.
_T_MARGIN = 1e-6
# Stop-count buckets the LP is compiled for; above the last, it is compiled for the exact count.
_BUCKETS = (1, 2, 4, 8, 16, 32, 64)
_BIG = 1e3  # "no bound" for scaled times and masks in the LP


@functools.cache
def _polish_option() -> str:
    """OSQP's name for its polishing setting: ``polishing`` from OSQP 1.0 on, which warns
    (``DeprecationWarning``) when given the old ``polish``."""
    return "polish" if int(version("osqp").split(".")[0]) < 1 else "polishing"


@dataclass
class _LP:
    """One compiled LP for up to ``k`` stops (cvxpy, DPP, solved by OSQP)."""

    k: int
    problem: Any
    params: dict[str, Any]
    a: Any
    b: Any
    w: Any


def _build_lp(k: int) -> _LP:
    """Compile the levels-and-times LP for ``k`` stop slots (once per bucket)."""
    import cvxpy as cp

    a = cp.Variable(k, nonneg=True, name="cc")  # CC amount charged at each stop
    b = cp.Variable(k, nonneg=True, name="cv")  # CV amount (above the knee)
    w = cp.Variable(k, nonneg=True, name="wait")
    p = {
        "soc0": cp.Parameter(name="soc0"),
        "leg": cp.Parameter(k + 1, name="leg"),  # SoC of the leg ending at each slot, then last
        "sc": cp.Parameter(k, nonneg=True, name="stop_soc"),
        "ta": cp.Parameter(k, nonneg=True, name="cc_s_per_soc"),
        "tb": cp.Parameter(k, nonneg=True, name="cv_s_per_soc"),
        "amax": cp.Parameter(k, nonneg=True, name="cc_mask"),
        "bmax": cp.Parameter(k, nonneg=True, name="cv_mask"),
        "relax": cp.Parameter(k, nonneg=True, name="cv_mode_relax"),
        "wmax": cp.Parameter(k, nonneg=True, name="wait_mask"),
        "base": cp.Parameter(k, name="base_time"),
        "lb": cp.Parameter(k, name="arrive_lb"),
        "ub": cp.Parameter(k, name="depart_ub"),
        "reserve": cp.Parameter(name="reserve"),
        "knee": cp.Parameter(name="knee"),
    }
    strict = np.tril(np.ones((k, k)), -1)
    incl = np.tril(np.ones((k, k)))
    c = a + b
    arr = p["soc0"] - incl @ p["leg"][:k] - incl @ p["sc"] + strict @ c
    dep = arr + c
    ch = cp.multiply(p["ta"], a) + cp.multiply(p["tb"], b)
    arrive = p["base"] + strict @ (w + ch)
    depart = arrive + w + ch
    cons = [
        arr >= p["reserve"], dep <= 1.0, dep[k - 1] - p["leg"][k] >= p["reserve"],
        a <= p["amax"], b <= p["bmax"], b >= dep - p["knee"] - p["relax"], w <= p["wmax"],
        arrive >= p["lb"], depart <= p["ub"],
    ]
    problem = cp.Problem(cp.Minimize(cp.sum(ch) + cp.sum(w)), cons)
    return _LP(k=k, problem=problem, params=p, a=a, b=b, w=w)


class LevelSolver:
    """Compiled LPs, one per bucket of stop counts, safe to share between threads.

    A compiled cvxpy problem holds its parameter values and OSQP's warm start, so two solves on
    it at once would read each other's data. A lock serialises the solves of one solver
    (setting the parameters, solving, reading the variables), so planners in several threads
    may share one: ``SHARED`` is the process's, which every ``mixed`` planner uses unless given
    its own, so a problem is compiled (a few hundred ms) once per process, not once per planner.
    """

    def __init__(self) -> None:
        self._lps: dict[int, _LP] = {}
        self._lock = threading.Lock()

    def _lp_for(self, m: int) -> _LP:
        k = next((b for b in _BUCKETS if b >= m), m)
        if k not in self._lps:
            self._lps[k] = _build_lp(k)
        return self._lps[k]

    def solve(
        self,
        graph: nx.Graph,
        profile: DroneProfile,
        request: Request,
        data: PathData,
        stops: Sequence[int],
        *,
        lower: dict[int, float] | None = None,
        upper: dict[int, float] | None = None,
        cv_mode: Sequence[bool] | None = None,
    ) -> Schedule | None:
        """``solve_levels`` on this solver's compiled LPs, one solve at a time."""
        with self._lock:
            return solve_levels(graph, profile, request, data, stops, lp=self._lp_for(len(stops)),
                                lower=lower, upper=upper, cv_mode=cv_mode)


SHARED = LevelSolver()


def solve_levels(
    graph: nx.Graph,
    profile: DroneProfile,
    request: Request,
    data: PathData,
    stops: Sequence[int],
    *,
    lower: dict[int, float] | None = None,
    upper: dict[int, float] | None = None,
    lp: _LP,
    cv_mode: Sequence[bool] | None = None,
) -> Schedule | None:
    """Solve the LP ``lp`` for charge levels and waits at ``stops``; None when infeasible.

    ``lower``/``upper`` bound a stop's touchdown / lift-off time (absolute seconds), keyed by the
    stop's position in ``stops``; ``cv_mode[i]`` puts stop i in "all CV" mode. Not safe on one
    ``lp`` from several threads at once: ``LevelSolver.solve`` locks around it.
    """
    import cvxpy as cp

    m = len(stops)
    k = lp.k
    off = k - m  # dummies first: zero legs, no charge, no wait
    tscale = 1.0 / profile.charge_per_s
    leg = np.zeros(k + 1)
    sc = np.zeros(k)
    ta = np.zeros(k)
    tb = np.zeros(k)
    amax = np.zeros(k)
    bmax = np.zeros(k)
    relax = np.full(k, _BIG)
    wmax = np.zeros(k)
    base = np.zeros(k)
    lb = np.full(k, -_BIG)
    ub = np.full(k, _BIG)
    prev = 0
    for i, idx in enumerate(stops):
        slot = off + i
        pad = graph.nodes[data.nodes[idx]]["pad"]
        rate = profile.charge_per_s if pad.charge_per_s is None else pad.charge_per_s
        leg[slot] = data.cum_soc[idx] - data.cum_soc[prev]
        sc[slot] = profile.stop_soc
        ta[slot] = 1.0 / rate / tscale
        tb[slot] = 1.0 / (rate * profile.cv_slow) / tscale
        if pad.charger:
            amax[slot] = 0.0 if (cv_mode and cv_mode[i]) else 1.0
            bmax[slot] = 1.0
        relax[slot] = _BIG if (cv_mode and cv_mode[i]) else 0.0
        wmax[slot] = _BIG
        base[slot] = (data.cum_s[idx] + (i + 1) * profile.stop_s) / tscale
        if lower and i in lower:
            lb[slot] = (lower[i] - request.depart_s + _T_MARGIN) / tscale
        if upper and i in upper:
            ub[slot] = (upper[i] - request.depart_s - _T_MARGIN) / tscale
        prev = idx
    leg[k] = data.cum_soc[-1] - data.cum_soc[prev]
    values = {"soc0": request.soc, "leg": leg, "sc": sc, "ta": ta, "tb": tb, "amax": amax,
              "bmax": bmax, "relax": relax, "wmax": wmax, "base": base, "lb": lb, "ub": ub,
              "reserve": profile.reserve, "knee": profile.cv_knee}
    for name, value in values.items():
        lp.params[name].value = value
    try:
        with warnings.catch_warnings():
            # "may be inaccurate": the levels are snapped and the timeline recomputed anyway
            warnings.filterwarnings("ignore", "Solution may be inaccurate", UserWarning)
            lp.problem.solve(solver=cp.OSQP, warm_start=True, eps_abs=1e-7, eps_rel=1e-7,
                             max_iter=20000, **{_polish_option(): True})
    except cp.error.SolverError:
        return None
    if lp.problem.status not in ("optimal", "optimal_inaccurate") or lp.a.value is None:
        return None
    a = np.maximum(lp.a.value[off:], 0.0)
    b = np.maximum(lp.b.value[off:], 0.0)
    w = np.maximum(lp.w.value[off:], 0.0) * tscale
    socs: list[float] = []
    s = request.soc
    prev = 0
    for i, idx in enumerate(stops):
        s = s - (data.cum_soc[idx] - data.cum_soc[prev]) - profile.stop_soc
        s = s + float(a[i] + b[i])
        socs.append(min(s, 1.0))
        prev = idx
    return Schedule(stops=tuple(stops), soc_depart=tuple(socs), waits=tuple(float(x) for x in w))


def repair_waits(
    graph: nx.Graph,
    profile: DroneProfile,
    request: Request,
    data: PathData,
    schedule: Schedule,
    lower: dict[int, float],
) -> Schedule:
    """Top up waits so each lower-bounded touchdown is met exactly after snapping."""
    waits = list(schedule.waits)
    for _ in range(len(lower) + 1):
        plan = timeline(graph, profile, request, data, Schedule(schedule.stops, schedule.soc_depart,
                                                                tuple(waits)),
                        planner="mixed", check_busy=False)
        if not isinstance(plan, Plan):
            break
        changed = False
        for i, st in enumerate(plan.stops):
            short = lower.get(i, -math.inf) - st.arrive_s
            if short > 0 and i > 0:
                waits[i - 1] += short
                changed = True
                break
        if not changed:
            break
    return Schedule(schedule.stops, schedule.soc_depart, tuple(waits))



__all__ = ["SHARED", "LevelSolver", "repair_waits", "solve_levels"]
