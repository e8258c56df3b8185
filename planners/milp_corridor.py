"""The city-scale ``milp``: stops, charge levels and waits as ONE MILP on a request's corridor.

``mixed`` plans the request first (its plan is the incumbent), then planners.corridor builds the
corridor subgraph (the candidate paths, ``mixed``'s path and the chargers next to them). On the
corridor's directed arcs one mixed-integer program (cvxpy, solved by HiGHS) decides at once:

- ``x[a]`` binary: arc a is flown; flow conservation from source to destination, at most one
  entry per rooftop (a simple path). Subtours are impossible: time grows strictly along flown
  arcs (big-M equalities on time and SoC, both bounded by the incumbent's arrival).
- ``y[v]`` binary: the drone lands at v (only where it flies; never at the ends), paying
  ``stop_s`` and ``stop_soc``; a rooftop flown over keeps its SoC.
- ``a[v]``/``b[v]``: CC and CV amounts charged (only when landed on a charger), ``w[v]`` the
  wait, and the CC-CV segment binary ``m[v]`` exactly as in the small formulation (planners.milp).
- Busy windows as disjunctions: per (rooftop, window) a binary picks "lift off before t0" or
  "touch down after t1" (big-M, relaxed when the drone does not land there).

The objective is the arrival time. The binaries are then fixed and the LP re-solved (polish),
and the plan is recomputed exactly (planners.timeline). Since the incumbent's path lies in the
corridor and its stops, levels and waits are a feasible point of the MILP, the MILP optimum is
never later than ``mixed``'s plan; when HiGHS stops at its time limit without proof, the best
point it found is used.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import networkx as nx
import numpy as np

from planners.corridor import Corridor, corridor
from planners.energy import DroneProfile, charge_time, drain_rate, flight_soc, flight_time
from planners.exact_rules import trip_floor
from planners.milp_rows import (
    Row,
    Rows,
    add,
    leg_rows,
    polish,
    quiet_highs_banner,
    window_rows,
)
from planners.mixed import MixedPlanner
from planners.plan import Plan, PlanResult, Request
from planners.stops import detour_path
from planners.timeline import Schedule, overlaps, path_data, request_problem, stay, timed, timeline


@dataclass
class CorridorMilpPlanner:
    """One MILP per request on its corridor; see the module docstring."""

    graph: nx.Graph
    profile: DroneProfile
    name: str = "milp"
    candidates: int = 3  # mixed's candidate paths in the corridor
    side: int = 4  # charger neighbours added per path node
    max_nodes: int = 250
    # SoC and time as arc flows (a tighter relaxation, but slower to find points in the
    # budget) instead of big-M rows per arc
    flow: bool = False
    time_limit_s: float = 1.2  # wall budget per request (mixed, corridor, both HiGHS runs)
    _mixed: MixedPlanner = field(init=False, repr=False)
    last_corridor: Corridor | None = field(default=None, init=False, repr=False)
    last_incumbent: Plan | None = field(default=None, init=False, repr=False)
    last_status: str = field(default="", init=False, repr=False)  # how the last plan was made
    _proved: bool = field(default=False, init=False, repr=False)

    def __post_init__(self) -> None:
        self._mixed = MixedPlanner(self.graph, self.profile)

    @property
    def refusal(self) -> str | None:
        """Never refuses a network (``compare`` reads this)."""
        return None

    def plan(self, request: Request) -> PlanResult:
        """The corridor-optimal plan for ``request``, or ``Infeasible`` with a reason."""
        return timed(self.name, request, self._solve)

    def _solve(self, request: Request) -> Plan | str:
        G, prof = self.graph, self.profile
        self.last_corridor = self.last_incumbent = None
        self.last_status = "checks"
        self._proved = False
        bad = request_problem(G, prof, request)
        if bad is not None:
            return bad
        if request.source == request.destination:
            return stay(self.name, request)
        t_start = time.perf_counter()
        guess = self._mixed.plan(request)
        if not isinstance(guess, Plan):
            return guess.reason  # mixed falls back on exact: no plan exists at all
        self.last_incumbent = guess
        if not guess.stops:
            # The shortest feasible flight without a landing: nothing can arrive earlier.
            self.last_status = "no stop"
            return _renamed(guess, self.name)
        paths: list[list[str]] = [list(guess.path)]
        for k, p in enumerate(self._mixed._paths(request)):
            if k >= self.candidates:
                break
            paths.append(p)
            paths.append(detour_path(G, prof, p, request.soc, request.payload_kg))
        span = guess.arrive_s - request.depart_s
        cor = corridor(G, prof, request, paths, side=self.side, max_nodes=self.max_nodes,
                       max_flight_m=self._max_flight(request, guess.arrive_s))
        self.last_corridor = cor
        deadline = t_start + self.time_limit_s
        got = self._milp(request, cor, guess, horizon=span * (1.0 + 1e-6) + 1e-3,
                         deadline=deadline)
        if isinstance(got, Plan) and got.arrive_s <= guess.arrive_s + 1e-9:
            self.last_status = "milp, optimal" if self._proved else "milp, time limit"
            return got
        self.last_status = f"incumbent ({got if isinstance(got, str) else 'later'})"
        return _renamed(guess, self.name)  # numerical trouble: the incumbent stands

    def _max_flight(self, request: Request, arrive_s: float) -> float:
        """The longest flight (m) of a plan arriving by ``arrive_s``: ``trip_floor`` (flight,
        the landings and the charging that length needs at the fastest rate) grows with the
        length, so bisect for the length where it reaches ``arrive_s``."""
        drain = drain_rate(self.profile, request.payload_kg)
        rate = self._mixed.network.max_rate
        lo, hi = 0.0, (arrive_s - request.depart_s) * self.profile.speed_mps
        if trip_floor(self.profile, request, hi, drain, rate) <= arrive_s:
            return hi
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if trip_floor(self.profile, request, mid, drain, rate) <= arrive_s:
                lo = mid
            else:
                hi = mid
        return hi * (1.0 + 1e-9) + 1e-6

    def _milp(self, request: Request, cor: Corridor, guess: Plan, horizon: float,
              deadline: float) -> Plan | str:
        import cvxpy as cp

        G, prof = self.graph, self.profile
        nodes = list(cor.nodes)
        n = len(nodes)
        ix = {v: i for i, v in enumerate(nodes)}
        s_i, d_i = ix[request.source], ix[request.destination]
        res, sc, stop_s = prof.reserve, prof.stop_soc, prof.stop_s
        pads = [G.nodes[v]["pad"] for v in nodes]
        rates = [prof.charge_per_s if p.charge_per_s is None else p.charge_per_s for p in pads]
        charger = [1.0 if p.charger else 0.0 for p in pads]
        arcs = [(ix[u], ix[v], max(flight_time(prof, m), 1e-9),
                 flight_soc(prof, m, request.payload_kg)) for u, v, m in cor.arcs]
        na = len(arcs)
        into: list[list[int]] = [[] for _ in range(n)]
        outof: list[list[int]] = [[] for _ in range(n)]
        for k, (u, v, _, _) in enumerate(arcs):
            into[v].append(k)
            outof[u].append(k)
        wins = [(i, t0 - request.depart_s, t1 - request.depart_s)
                for i, p in enumerate(pads) for t0, t1 in p.busy
                if i not in (s_i, d_i) and t1 > request.depart_s
                and t0 - request.depart_s < horizon]
        nw = len(wins)
        # Binaries [x | y | m | side], continuous [s | t | a | b | w] per node.
        X, Y, MODE, SIDE = 0, na, na + n, na + 2 * n
        S, T, A, BB, W = 0, n, 2 * n, 3 * n, 4 * n
        SIG, TAU = 5 * n, 5 * n + na  # per arc (flow form): SoC and time at its lift-off
        inv_a = [1.0 / r for r in rates]
        inv_b = [x / prof.cv_slow for x in inv_a]
        rows = Rows()

        def y(v: int, c: float = 1.0) -> Row:
            return {} if v in (s_i, d_i) else {("B", Y + v): c}

        def q(v: int) -> Row:
            return add({("C", S + v): 1.0, ("C", A + v): 1.0, ("C", BB + v): 1.0}, y(v, -sc))

        def tau(v: int) -> Row:
            return add({("C", T + v): 1.0, ("C", W + v): 1.0, ("C", A + v): inv_a[v],
                        ("C", BB + v): inv_b[v]}, y(v, stop_s))

        for v in range(n):
            flow = add({("B", X + k): 1.0 for k in outof[v]},
                       {("B", X + k): -1.0 for k in into[v]})
            rows.eq(flow, 1.0 if v == s_i else -1.0 if v == d_i else 0.0)
            rows.le({("B", X + k): 1.0 for k in into[v]}, 1.0)
            if v in (s_i, d_i):
                for col in (A, BB, W):
                    rows.eq({("C", col + v): 1.0}, 0.0)
                rows.eq({("B", Y + v): 1.0}, 0.0)
            else:
                rows.le(add(y(v), {("B", X + k): -1.0 for k in into[v]}), 0.0)
                rows.le(add({("C", A + v): 1.0}, y(v, -charger[v])), 0.0)
                rows.le(add({("C", BB + v): 1.0}, y(v, -charger[v])), 0.0)
                rows.le(add({("C", W + v): 1.0}, y(v, -horizon)), 0.0)
            rows.le({("C", A + v): 1.0, ("B", MODE + v): -1.0}, 0.0)
            rows.le(add(q(v), {("C", BB + v): -1.0, ("B", MODE + v): 1.0}), 1.0 + prof.cv_knee)
            if self.flow and v != s_i:
                rows.le(add(add({("C", S + v): -1.0}, y(v, sc)),
                            {("B", X + k): res for k in into[v]}), 0.0)
            else:
                rows.le(add({("C", S + v): -1.0}, y(v, sc)), -res)
            rows.le(q(v), 1.0)
            rows.le({("C", S + v): 1.0}, 1.0)
            rows.le({("C", T + v): -1.0}, 0.0)
            rows.le(tau(v), horizon)
        rows.eq({("C", S + s_i): 1.0}, request.soc)
        rows.eq({("C", T + s_i): 1.0}, 0.0)
        if self.flow:
            # SoC and time carried on the arcs (zero on arcs not flown): a node's arrival is the
            # sum over its in-arcs, its lift-off the sum over its out-arcs; no big-M.
            for v in range(n):
                if v != s_i:
                    rows.eq(add({("C", S + v): 1.0},
                                {key: val for k in into[v] for key, val in (
                                    (("C", SIG + k), -1.0), (("B", X + k), arcs[k][3]))}), 0.0)
                    rows.eq(add({("C", T + v): 1.0},
                                {key: val for k in into[v] for key, val in (
                                    (("C", TAU + k), -1.0), (("B", X + k), -arcs[k][2]))}), 0.0)
                if v != d_i:
                    rows.eq(add(q(v), {("C", SIG + k): -1.0 for k in outof[v]}), 0.0)
                    rows.eq(add(tau(v), {("C", TAU + k): -1.0 for k in outof[v]}), 0.0)
            for k, (_, _, _, e) in enumerate(arcs):
                rows.le({("C", SIG + k): 1.0, ("B", X + k): -1.0}, 0.0)
                rows.le({("C", SIG + k): -1.0, ("B", X + k): e + res}, 0.0)
                rows.le({("C", TAU + k): 1.0, ("B", X + k): -horizon}, 0.0)
        leg_rows(rows, [] if self.flow else arcs, soc_col=S, time_col=T, arc_col=X,
                 lift_soc=q, lift_time=tau, reserve=res, horizon=horizon, down_slack=1.0)
        window_rows(rows, wins, time_col=T, side_col=SIDE, lift_time=tau, landed=y,
                    horizon=horizon, stop_s=stop_s)
        nb, nc = na + 2 * n + nw, 5 * n + (2 * na if self.flow else 0)
        eq_m, le_m = rows.matrices(nb, nc, eq=True), rows.matrices(nb, nc, eq=False)
        xb = cp.Variable(nb, boolean=True)
        xc = cp.Variable(nc)
        cons = [xc[A:] >= 0.0, eq_m[0] @ xb + eq_m[1] @ xc == eq_m[2],
                le_m[0] @ xb + le_m[1] @ xc <= le_m[2]]
        # Along a simple path times and SoC add up: the arrival time and the SoC balance as
        # sums over flown arcs and landings (no big-M), which gives the relaxation its bound.
        cost_b, cost_c = np.zeros(nb), np.zeros(nc)
        bal_b, bal_c = np.zeros(nb), np.zeros(nc)
        for k, (_, _, f, e) in enumerate(arcs):
            cost_b[X + k], bal_b[X + k] = f, -e
        for v in range(n):
            if v not in (s_i, d_i):
                cost_b[Y + v], bal_b[Y + v] = stop_s, -sc
            cost_c[W + v], cost_c[A + v], cost_c[BB + v] = 1.0, inv_a[v], inv_b[v]
            bal_c[A + v] = bal_c[BB + v] = 1.0
        bal_c[S + d_i] = -1.0
        cons.append(bal_b @ xb + bal_c @ xc == -request.soc)
        total = cost_b @ xb + cost_c @ xc
        cons.append(xc[T + d_i] == total)
        problem = cp.Problem(cp.Minimize(total), cons)
        quiet_highs_banner()
        # The incumbent as HiGHS's starting point: its binaries fixed, the rest from that LP.
        pos = {(arc[0], arc[1]): k for k, arc in enumerate(arcs)}
        fixed = np.zeros(nb)
        for a_u, a_v in zip(guess.path, guess.path[1:], strict=False):
            fixed[X + pos[(ix[a_u], ix[a_v])]] = 1.0
        for st in guess.stops:
            fixed[Y + ix[st.node]] = 1.0
        free = np.ones(nb)
        free[X:MODE] = 0.0
        opts = {"primal_feasibility_tolerance": 1e-8, "mip_feasibility_tolerance": 1e-8}
        start = cp.Problem(cp.Minimize(total), [
            *cons, cp.multiply(1.0 - free, xb) == (1.0 - free) * fixed])
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self._proved = _solve_started(start, problem, opts, deadline)
        except cp.error.SolverError as exc:
            return f"milp solver failed ({exc})"
        if xb.value is None:
            return f"milp solver ended with status {problem.status!r}"
        bv, cv = polish(np.asarray(xb.value), np.asarray(xc.value), T + d_i, A, eq_m, le_m)
        nxt = {arcs[k][0]: arcs[k][1] for k in range(na) if bv[X + k] > 0.5}
        seq = [s_i]
        while seq[-1] != d_i:
            if seq[-1] not in nxt or len(seq) > n:
                return "milp returned a broken path"
            seq.append(nxt[seq[-1]])
        path = [nodes[i] for i in seq]
        stops = [k for k, i in enumerate(seq) if 0 < k < len(seq) - 1 and bv[Y + i] > 0.5]
        socs, waits = [], []
        for k in stops:
            v = seq[k]
            arr = float(cv[S + v]) - sc
            dep = arr + float(cv[A + v] + cv[BB + v])
            on_pad = float(cv[W + v] + inv_a[v] * cv[A + v] + inv_b[v] * cv[BB + v])
            ch = charge_time(prof, arr, dep, pads[v].charge_per_s)
            socs.append(min(dep, 1.0))
            waits.append(max(on_pad - ch, 0.0))
        data = path_data(G, prof, path, request.payload_kg)
        plan = timeline(G, prof, request, data,
                        Schedule(tuple(stops), tuple(socs), tuple(waits)), planner=self.name,
                        check_busy=False)
        if not isinstance(plan, Plan):
            return f"milp solution failed the exact recompute: {plan}"
        for st in plan.stops:
            win = overlaps(st.arrive_s, st.depart_s, G.nodes[st.node]["pad"].busy)
            if win is not None:
                return f"milp solution lands on busy pad {st.node!r} (window {win})"
        return plan


def _solve_started(start: Any, problem: Any, opts: dict[str, float], deadline: float) -> bool:
    """Solve ``start`` (the incumbent's binaries fixed), then ``problem`` from its point.

    Both go through cvxpy's public data path (``get_problem_data``, the chain's
    ``solve_via_data``, ``unpack_results``); the start's solution reaches HiGHS's
    ``setSolution`` through the solver cache that ``warm_start`` reads. The two problems have
    the same variables in the same order, so their columns match. True when HiGHS proved the
    optimum (within its gap), False when it stopped at the time limit.
    """
    import cvxpy as cp
    import highspy

    cache: dict[str, Any] = {}
    data, chain, inv = start.get_problem_data(cp.HIGHS)
    def left() -> float:
        return max(deadline - time.perf_counter(), 0.05)

    raw = chain.solver.solve_via_data(data, False, False, {**opts, "time_limit": left()},
                                      solver_cache=cache)
    data, chain, inv = problem.get_problem_data(cp.HIGHS)
    if raw["model_status"] == "kOptimal":
        sol = highspy.HighsSolution()
        sol.col_value = list(raw["solution"].col_value)
        sol.value_valid = True
        cache = {chain.solver.name(): (None, None, {"model_status": "kOptimal",
                                                     "solution": sol})}
    raw = chain.solver.solve_via_data(
        data, True, False, {**opts, "time_limit": left(), "mip_rel_gap": 1e-9,
                            "mip_abs_gap": 1e-7}, solver_cache=cache)
    problem.unpack_results(raw, chain, inv)
    return bool(raw["model_status"] == "kOptimal")


def _renamed(plan: Plan, name: str) -> Plan:
    import dataclasses

    return dataclasses.replace(plan, planner=name)


__all__ = ["CorridorMilpPlanner"]
