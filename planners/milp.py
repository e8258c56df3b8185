"""The ``milp`` back-end: the whole problem on a small network as one MILP (cvxpy + HiGHS).

A second reference that checks ``exact``. Between two landings nothing happens but flight, whose
time and SoC grow with length, so the drone flies the shortest path there (passing over other
rooftops, revisiting them if that is shorter). The MILP therefore runs over the *legs*: directed
arcs u -> v of the network's shortest-path closure (both directions of every pair, none into the
source or out of the destination, none longer than the battery allows). For a request it has:

- ``x[a]`` binary: leg a is flown. Flow conservation (one unit from source to destination, at
  most one entry per node) picks the sequence of landings; every node entered other than the
  destination is a stop (costing ``stop_s`` and ``stop_soc``). Subtours are impossible because
  time propagates strictly forwards along flown legs (two-sided big-M equalities on time and SoC).
- ``a[v]``/``b[v]``: the CC and CV amounts charged at v (only at a charger), ``w[v]`` the wait.
- The CC-CV curve with an integer segment choice ``m[v]``: with m = 1 ("CC first") the CC amount is
  free and the CV amount is at least ``soc_depart - cv_knee``, which forces the arrival SoC to the
  knee or below and costs exactly T(depart) - T(arrive); with m = 0 everything charged is billed
  at the CV rate, exact when the drone lands above the knee. The minimum over m is T exactly.
- Busy windows as disjunctions: per (node, window) a binary picks "lift off before t0" or
  "touch down after t1" (big-M, both relaxed when the node is not a stop). Touching is allowed.
- SoC within [reserve, 1] everywhere, the destination reached when the last hop ends; the
  objective is the arrival time.

HiGHS solves it with a relative MIP gap of 1e-10; the chosen legs are expanded to the full node
path and the stops, lift-off SoCs and waits are recomputed exactly with ``planners.energy``
(``planners.timeline.timeline``). The stated bound: at most ``visits`` (default 1) landings per
rooftop, each a copy of the node in the MILP. Graphs with more than ``MAX_NODES`` nodes or
``MAX_EDGES`` edges are refused with a reason by ``MilpPlanner``; the registered ``milp``
back-end then plans on the request's corridor instead (planners.milp_corridor).
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass, field

import networkx as nx
import numpy as np

from planners.energy import (
    DroneProfile,
    charge_time,
    flight_soc,
    flight_time,
    time_from_empty,
)
from planners.milp_rows import (
    Rows,
    add,
    leg_rows,
    polish,
    quiet_highs_banner,
    window_rows,
)
from planners.plan import Plan, PlanResult, Request
from planners.registry import Planner, make_planner, register
from planners.timeline import Schedule, overlaps, path_data, request_problem, stay, timed, timeline

MAX_NODES = 30
MAX_EDGES = 120
def too_large(graph: nx.Graph) -> str | None:
    """Why ``graph`` is too large for milp, or None when it is small enough."""
    n, m = graph.number_of_nodes(), graph.number_of_edges()
    if n > MAX_NODES:
        return f"graph too large for milp ({n} nodes > {MAX_NODES})"
    if m > MAX_EDGES:
        return f"graph too large for milp ({m} edges > {MAX_EDGES})"
    return None


@dataclass
class MilpPlanner:
    """Exact MILP over the whole (small) network; see the module docstring."""

    graph: nx.Graph
    profile: DroneProfile
    name: str = "milp"
    visits: int = 1  # landings allowed per rooftop (the source: one more)
    time_limit_s: float = 60.0
    incumbent: bool = True  # bound the horizon by a ``mixed`` plan's arrival
    _mixed: Planner | None = field(default=None, init=False, repr=False)

    @property
    def refusal(self) -> str | None:
        """The reason this planner refuses its graph, if it does (``compare`` reads this)."""
        return too_large(self.graph)

    def plan(self, request: Request) -> PlanResult:
        """The optimal plan for ``request``, or ``Infeasible`` with a reason."""
        return timed(self.name, request, self._solve)

    def _solve(self, request: Request) -> Plan | str:
        """The bounded model first when ``mixed`` gives an incumbent, else the unbounded one."""
        result: Plan | str | None = None
        if self.incumbent and too_large(self.graph) is None:
            # A feasible plan from ``mixed`` bounds the horizon, which tightens every big-M;
            # should the bounded model fail, the unbounded one decides.
            if self._mixed is None:
                self._mixed = make_planner("mixed", self.graph, self.profile)
            guess = self._mixed.plan(request)
            if isinstance(guess, Plan):
                span = guess.arrive_s - request.depart_s
                result = self._plan(request, horizon_s=span * (1.0 + 1e-6) + 1e-3)
                if not isinstance(result, Plan):
                    result = None
        if result is None:
            result = self._plan(request)
        return result

    def _plan(self, request: Request, horizon_s: float | None = None) -> Plan | str:
        G, prof = self.graph, self.profile
        refused = too_large(G)
        if refused:
            return refused
        import cvxpy as cp
        bad = request_problem(G, prof, request)
        if bad is not None:
            return bad
        src, dst = request.source, request.destination
        if src == dst:
            return stay(self.name, request)
        if not nx.has_path(G, src, dst):
            return f"no path from {src!r} to {dst!r} in the network (no-fly zones or obstacles)"

        # MILP nodes: every rooftop once (the source there only lifts off, with the request's
        # SoC), then ``visits - 1`` more copies of every rooftop but the destination and one
        # more of the source, so the drone may land up to ``visits`` times on any rooftop.
        base = list(G.nodes)
        nodes = list(base)
        for _ in range(self.visits - 1):
            nodes += [v for v in base if v != dst]
        nodes.append(src)
        n = len(nodes)
        s_i, d_i = base.index(src), base.index(dst)
        copies: dict[str, list[int]] = {}
        for i, v in enumerate(nodes):
            if i != s_i and i != d_i:
                copies.setdefault(v, []).append(i)
        res, sc, stop_s = prof.reserve, prof.stop_soc, prof.stop_s
        pads = [G.nodes[v]["pad"] for v in nodes]
        rates = [prof.charge_per_s if p.charge_per_s is None else p.charge_per_s for p in pads]
        charger = np.array([1.0 if p.charger else 0.0 for p in pads])
        routes: dict[str, dict[str, list[str]]] = {}
        lengths: dict[str, dict[str, float]] = {}
        for u, (du, pu) in nx.all_pairs_dijkstra(G, weight="length"):
            lengths[u] = du
            routes[u] = pu
        arcs: list[tuple[int, int, float, float]] = []  # (u, v, seconds, soc) per leg
        for i, u in enumerate(nodes):
            for j, v in enumerate(nodes):
                if u == v or v not in lengths[u] or j == s_i or i == d_i:
                    continue
                length = float(lengths[u][v])
                e = flight_soc(prof, length, request.payload_kg)
                cap = (request.soc if i == s_i else 1.0) - res - (0.0 if j == d_i else sc)
                if e > cap + 1e-12:
                    continue
                arcs.append((i, j, max(flight_time(prof, length), 1e-9), e))
        if not arcs:
            return (f"every route from {src!r} to {dst!r} needs a segment longer than a full "
                    f"battery allows with {request.payload_kg:g} kg payload")
        na = len(arcs)
        af = np.array([a[2] for a in arcs])

        # Horizon (s after departure) that bounds every time in an optimal plan.
        t_full = max(time_from_empty(prof, 1.0, r) for r in rates)
        last_busy = max((t1 for p in pads for _, t1 in p.busy), default=0.0)
        horizon = (max(0.0, last_busy - request.depart_s) + n * float(af.max())
                   + n * (stop_s + t_full) + 1.0)
        if horizon_s is not None:  # an incumbent's arrival bounds every time on the path
            horizon = min(horizon, horizon_s)

        # Variables: binaries B = [x (legs) | mode (CC-first) | side (per window)] and
        # continuous C = [s | t | a | b | w] per node (s, t: SoC and time when the hop in ends;
        # a, b: CC and CV amounts; w: wait), all as sparse rows so cvxpy compiles it fast.
        wins = [(i, t0 - request.depart_s, t1 - request.depart_s)
                for i, p in enumerate(pads) for t0, t1 in p.busy
                if i not in (s_i, d_i) and t1 > request.depart_s
                and t0 - request.depart_s < horizon]
        nw = len(wins)
        X, MODE, SIDE = 0, na, na + n
        S, T, A, BB, W = 0, n, 2 * n, 3 * n, 4 * n
        rows = Rows()
        into: list[list[int]] = [[] for _ in range(n)]
        outof: list[list[int]] = [[] for _ in range(n)]
        for k, (u, v, _, _) in enumerate(arcs):
            into[v].append(k)
            outof[u].append(k)
        inv_a = [1.0 / r for r in rates]
        inv_b = [x / prof.cv_slow for x in inv_a]

        def z(v: int, c: float = 1.0) -> dict[tuple[str, int], float]:
            """c x (landed at v): v entered and not the source or destination."""
            if v in (s_i, d_i):
                return {}
            return {("B", X + k): c for k in into[v]}

        def q(v: int) -> dict[tuple[str, int], float]:
            """Lift-off SoC at v."""
            return add({("C", S + v): 1.0, ("C", A + v): 1.0, ("C", BB + v): 1.0}, z(v, -sc))

        def tau(v: int) -> dict[tuple[str, int], float]:
            """Lift-off time at v."""
            return add({("C", T + v): 1.0, ("C", W + v): 1.0, ("C", A + v): inv_a[v],
                        ("C", BB + v): inv_b[v]}, z(v, stop_s))

        for v in range(n):
            flow = {("B", X + k): 1.0 for k in outof[v]}
            flow = add(flow, {("B", X + k): -1.0 for k in into[v]})
            rows.eq(flow, 1.0 if v == s_i else -1.0 if v == d_i else 0.0)
            rows.le({("B", X + k): 1.0 for k in into[v]}, 1.0)
            rows.le(add({("C", A + v): 1.0}, z(v, -charger[v])), 0.0)
            rows.le(add({("C", BB + v): 1.0}, z(v, -charger[v])), 0.0)
            rows.le(add({("C", W + v): 1.0}, z(v, -horizon)), 0.0)
            rows.le({("C", A + v): 1.0, ("B", MODE + v): -1.0}, 0.0)
            # CC first: CV amount >= q - knee unless in all-CV mode (b cancels out of q - b).
            rows.le(add(q(v), {("C", BB + v): -1.0, ("B", MODE + v): 1.0}), 1.0 + prof.cv_knee)
            rows.le(add({("C", S + v): -1.0}, z(v, sc)), -res)
            rows.le(q(v), 1.0)
            rows.le({("C", S + v): 1.0}, 1.0)
            rows.le({("C", T + v): -1.0}, 0.0)
            rows.le(tau(v), horizon)
        for c in copies.values():  # copies used in order (no symmetric branching)
            for k in range(len(c) - 1):
                rows.le(add({("B", X + j): 1.0 for j in into[c[k + 1]]},
                            {("B", X + j): -1.0 for j in into[c[k]]}), 0.0)
        rows.eq({("C", S + s_i): 1.0}, request.soc)
        rows.eq({("C", T + s_i): 1.0}, 0.0)
        leg_rows(rows, arcs, soc_col=S, time_col=T, arc_col=X, lift_soc=q, lift_time=tau,
                 reserve=res, horizon=horizon)
        window_rows(rows, wins, time_col=T, side_col=SIDE, lift_time=tau, landed=z,
                    horizon=horizon, stop_s=stop_s)
        nb, nc = na + n + nw, 5 * n
        eq_m, le_m = rows.matrices(nb, nc, eq=True), rows.matrices(nb, nc, eq=False)
        xb = cp.Variable(nb, boolean=True)
        xc = cp.Variable(nc)
        problem = cp.Problem(cp.Minimize(xc[T + d_i]), [
            xc[A:] >= 0.0,
            eq_m[0] @ xb + eq_m[1] @ xc == eq_m[2],
            le_m[0] @ xb + le_m[1] @ xc <= le_m[2],
        ])
        status = ""
        quiet_highs_banner()
        for tol in (1e-8, None):  # tight first; HiGHS's defaults if it rejects its own answer
            opts = {} if tol is None else {"primal_feasibility_tolerance": tol,
                                           "mip_feasibility_tolerance": tol}
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # "may be inaccurate": polished below
                    problem.solve(solver=cp.HIGHS, mip_rel_gap=1e-10, mip_abs_gap=1e-9,
                                  time_limit=self.time_limit_s, **opts)
                status = str(problem.status)
                break
            except cp.error.SolverError as exc:
                status = f"failed ({exc})"
        if status in ("infeasible", "infeasible_inaccurate"):
            return (f"no feasible plan from {src!r} to {dst!r}: battery, chargers and busy pads "
                    "leave no schedule")
        if status not in ("optimal", "optimal_inaccurate") or xb.value is None:
            return f"milp solver ended with status {status!r}"
        # Polish: fix the binaries (path, CC-CV segments, window sides) and re-solve the LP
        # for the continuous part, free of big-M slack from near-integral binaries.
        bv, cv = polish(np.asarray(xb.value), np.asarray(xc.value), T + d_i, A, eq_m, le_m)
        xv = bv[X:X + na]
        zv = np.array([sum(xv[k] for k in into[v]) if v not in (s_i, d_i) else 0.0
                       for v in range(n)])
        arr = cv[S:S + n] - sc * zv
        qv = arr + cv[A:A + n] + cv[BB:BB + n]
        # Time on the pad as the MILP has it; billing more at the CV rate than the curve needs
        # is equivalent to waiting, so the wait is that time less the exact charging time.
        on_pad = (cv[W:W + n] + np.array(inv_a) * cv[A:A + n] + np.array(inv_b) * cv[BB:BB + n])
        exact_ch = np.array([charge_time(prof, float(arr[v]), float(qv[v]), pads[v].charge_per_s)
                             for v in range(n)])
        return self._extract(request, nodes, routes, arcs, xv, qv, on_pad - exact_ch)

    def _extract(
        self,
        request: Request,
        nodes: list[str],
        routes: dict[str, dict[str, list[str]]],
        arcs: list[tuple[int, int, float, float]],
        xv: np.ndarray,
        qv: np.ndarray,
        wv: np.ndarray,
    ) -> Plan | str:
        """Follow the flown legs, expand them to the node path and recompute the plan exactly."""
        nxt = {u: v for (u, v, _, _), val in zip(arcs, xv, strict=True) if val > 0.5}
        cur = nodes.index(request.source)
        seq = [cur]
        while nodes[cur] != request.destination:
            if cur not in nxt or len(seq) > len(nodes):
                return "milp returned a broken path"
            cur = nxt[cur]
            seq.append(cur)
        path = [request.source]
        stops: list[int] = []
        for u, v in itertools.pairwise(seq):
            path.extend(routes[nodes[u]][nodes[v]][1:])
            stops.append(len(path) - 1)
        stops.pop()  # the destination is not a stop
        sched = Schedule(stops=tuple(stops),
                         soc_depart=tuple(min(float(qv[i]), 1.0) for i in seq[1:-1]),
                         waits=tuple(max(float(wv[i]), 0.0) for i in seq[1:-1]))
        data = path_data(self.graph, self.profile, path, request.payload_kg)
        plan = timeline(self.graph, self.profile, request, data, sched, planner=self.name,
                        check_busy=False)
        if not isinstance(plan, Plan):
            return f"milp solution failed the exact recompute: {plan}"
        for st in plan.stops:
            win = overlaps(st.arrive_s, st.depart_s, self.graph.nodes[st.node]["pad"].busy)
            if win is not None:
                return f"milp solution lands on busy pad {st.node!r} (window {win})"
        if request.deadline_s is not None and plan.arrive_s > request.deadline_s + 1e-9:
            return (f"deadline {request.deadline_s:g} s unreachable: best arrival "
                    f"{plan.arrive_s:.1f} s")
        return plan


@register("milp", f"one MILP (cvxpy + HiGHS): the whole network up to {MAX_NODES} nodes, "
                  "else the request's corridor (candidate paths and nearby chargers)")
def make_milp(graph: nx.Graph, profile: DroneProfile) -> Planner:
    """Factory: the small whole-network ``milp`` where the graph allows, else the corridor one
    (planners.milp_corridor)."""
    if too_large(graph) is None:
        return MilpPlanner(graph, profile)
    from planners.milp_corridor import CorridorMilpPlanner

    return CorridorMilpPlanner(graph, profile)
