"""The ``mixed`` back-end: A* candidate paths, then a cvxpy/OSQP LP for charge levels and waits.

How it plans a request (design.md section 3 semantics):

1. **Candidate paths.** ``networkx.astar_path`` over edge length (flight time at constant
   speed), with the straight-line distance as heuristic, on the network seen through a weight
   function that hides every edge the drone cannot fly on one battery with this payload (edges
   leaving the source are judged on the request's SoC; when no edge is that long, the plain
   ``length`` attribute is the weight, which is much faster; the penalised re-runs take every
   node's network distance to the destination, one scipy Dijkstra, as a consistent heuristic,
   so they expand a few nodes beyond the path). The fastest path comes first;
   ``candidates - 1`` alternatives come lazily from re-running A* with the edges already used
   penalised (``penalty``), never ``shortest_simple_paths``; none are tried once the best plan
   needs no stop (the fastest flight cannot be beaten) or when an alternative's flight alone is
   later than the best plan.
2. **Stops (binary part, decided in the candidate stage).** On each candidate path a small DP
   picks where to land: it assumes the "just enough" policy (charge at each stop exactly what
   the next leg needs), which is optimal for one charging rate without busy windows, and keeps
   Pareto labels (time, SoC on arrival) per position. The positions are the path's chargers and,
   per hop, the ``detours`` chargers next to both ends with the shortest detour ("ladder" DP,
   ``detour_path``): the best split of a long trip often lands just off the A* path. The
   detours the best stop set uses are spliced into the path (``reroute=True`` also tries the
   path re-flown as A* shortest paths between the stops it picks).
   **Relocation.** When the best plan is not provably within ``good_enough`` of a lower bound
   (shortest flight, fewest possible stops, all charging at the fastest CC rate), up to
   ``relocate`` passes of coordinate descent move each stop to the best charger between its
   neighbouring stops: ``scipy.sparse.csgraph.dijkstra`` from both neighbours gives every
   rooftop's route distance, and the "just enough" cost of landing there is evaluated for all
   rooftops at once (busy pads too, first; their windows are then checked on the new path). A
   plan with several stops also tries dropping each stop in turn and relocating the rest. Only
   then are alternative candidate paths tried.
3. **Levels and times (continuous part, the LP).** For the chosen stops a cvxpy LP picks the CC
   and CV charge amounts at each stop (two variables per stop, CC first, so the convex curve is
   modelled exactly; a stop whose arrival SoC lies above the knee is put in "all CV" mode), the
   waits and hence every touchdown and lift-off time, minimising the arrival time. It is built
   once per bucket of stop counts (1, 2, 4, 8, ...) with ``cp.Parameter``s (leg SoC costs, stop
   costs, charge rates, charger and wait masks, time bounds; unused slots are zero-cost dummies)
   and re-solved warm with OSQP (an LP is a QP with P = 0; ``polish=True``). The cache is
   keyed by the number of stops (the path nodes the LP can act on), not of path nodes, since
   the stop set is fixed before the LP.
4. **Busy windows (candidate stage).** Each stop's landed interval is checked against its pad's
   windows. A conflict branches on the side of the window (lift off before it: a bound on the
   departure; touch down after it: a bound on the arrival, met by waiting at an earlier stop),
   which the LP then honours exactly; failing that, the stop is banned from the DP or a waiting
   stop is added at the node before it. At most ``max_lp`` LP solves per request.
5. **Snap and recompute.** The LP's levels are snapped (clamped to what each next leg needs) and
   the whole timeline is recomputed with ``planners.energy``; a result that breaks any rule is
   dropped. The best recomputed plan over the candidates wins. As a restriction of the full
   problem, ``mixed`` is never better than ``exact``.

When no stop has a busy conflict and every charging stop charges at the same rate, the DP's
levels are already optimal for its stop set, so the LP is skipped (``lp_always=True`` runs it
anyway); the LP also always runs when rates differ.
"""

from __future__ import annotations

import bisect
import itertools
import math
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import networkx as nx
import numpy as np

from planners.energy import DroneProfile, flight_soc, flight_time, time_from_empty
from planners.plan import Plan, PlanResult, Request, Stop
from planners.registry import register
from planners.timeline import assemble, landing, request_problem, stay, timed

# Slack added to SoC targets so that rounding never lands a hair under the reserve.
_SOC_EPS = 1e-12
# Time slack (s) kept from busy-window edges in the LP, which is solved to ~1e-6 relative.
_T_MARGIN = 1e-6
# Stop-count buckets the LP is compiled for; above the last, it is compiled for the exact count.
_BUCKETS = (1, 2, 4, 8, 16, 32, 64)
_BIG = 1e3  # "no bound" for scaled times and masks in the LP


@dataclass(frozen=True, slots=True)
class PathData:
    """A path's hops as arrays: prefix flight time and SoC at each path node."""

    nodes: tuple[str, ...]
    hop_s: tuple[float, ...]
    hop_soc: tuple[float, ...]
    cum_s: tuple[float, ...]
    cum_soc: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class Schedule:
    """What a plan decides on a path: stop indices, lift-off SoC and wait at each stop."""

    stops: tuple[int, ...]
    soc_depart: tuple[float, ...]
    waits: tuple[float, ...]


def path_data(
    graph: nx.Graph, profile: DroneProfile, nodes: Sequence[str], payload: float
) -> PathData:
    """Per-hop flight time and SoC along ``nodes`` (each hop must be an edge of ``graph``)."""
    hop_s: list[float] = []
    hop_soc: list[float] = []
    for u, v in itertools.pairwise(nodes):
        length = float(graph.edges[u, v]["length"])
        hop_s.append(flight_time(profile, length))
        hop_soc.append(flight_soc(profile, length, payload))
    cum_s = [0.0]
    cum_soc = [0.0]
    for s, e in zip(hop_s, hop_soc, strict=True):
        cum_s.append(cum_s[-1] + s)
        cum_soc.append(cum_soc[-1] + e)
    return PathData(tuple(nodes), tuple(hop_s), tuple(hop_soc), tuple(cum_s), tuple(cum_soc))


def overlaps(
    arrive_s: float, depart_s: float, busy: Sequence[tuple[float, float]]
) -> tuple[float, float] | None:
    """The first busy window the landed interval [arrive_s, depart_s] meets (touching is fine)."""
    for t0, t1 in busy:
        if arrive_s < t1 and depart_s > t0:
            return (t0, t1)
    return None


def timeline(
    graph: nx.Graph,
    profile: DroneProfile,
    request: Request,
    data: PathData,
    schedule: Schedule,
    *,
    planner: str,
    check_busy: bool = True,
) -> Plan | str:
    """The exact plan for ``schedule`` on a path, recomputed with ``planners.energy``.

    Lift-off SoCs are snapped up to what the next leg needs (and to [arrival, 1]); returns the
    reason as a string when the schedule breaks a rule (SoC, charger, busy window).
    """
    reserve = profile.reserve
    stop_at = {k: i for i, k in enumerate(schedule.stops)}
    marks = [*schedule.stops, len(data.nodes) - 1]
    t = request.depart_s
    s = request.soc
    stops: list[Stop] = []
    for k in range(1, len(data.nodes)):
        t += data.hop_s[k - 1]
        s -= data.hop_soc[k - 1]
        if k not in stop_at:
            continue
        i = stop_at[k]
        node = data.nodes[k]
        pad = graph.nodes[node]["pad"]
        arrive = t + profile.stop_s
        soc_arr = s - profile.stop_soc
        if soc_arr < reserve - 1e-9:
            return f"SoC {soc_arr:.4f} below reserve on landing at {node!r}"
        soc_arr = max(soc_arr, reserve)
        nxt = marks[i + 1]
        need = data.cum_soc[nxt] - data.cum_soc[k] + reserve + _SOC_EPS
        if nxt != len(data.nodes) - 1:
            need += profile.stop_soc
        target = max(schedule.soc_depart[i], need, soc_arr)
        if target > 1.0:
            if need > 1.0 + 1e-9:
                return f"leg after {node!r} needs SoC {need:.4f} > 1"
            target = 1.0
        if target > soc_arr and not pad.charger:
            if need <= soc_arr:
                target = soc_arr
            else:
                return f"no charger at {node!r}"
        if target - soc_arr <= 1e-12:
            target = soc_arr
        wait = schedule.waits[i] if schedule.waits[i] > 1e-9 else 0.0
        stop = landing(profile, node, arrive_s=arrive, soc_arrive=soc_arr, soc_depart=target,
                       charge_per_s=pad.charge_per_s, wait_s=wait)
        if check_busy and overlaps(arrive, stop.depart_s, pad.busy) is not None:
            return f"pad {node!r} busy while landed [{arrive:.3f}, {stop.depart_s:.3f}]"
        stops.append(stop)
        t = stop.depart_s
        s = target
    if s < reserve - 1e-9:
        return f"SoC {s:.4f} below reserve at the destination"
    return assemble(planner, request, data.nodes, stops, arrive_s=t, flight_s=data.cum_s[-1],
                    soc_arrive=s)


def choose_stops(
    graph: nx.Graph,
    profile: DroneProfile,
    data: PathData,
    soc0: float,
    *,
    banned: frozenset[int] = frozenset(),
) -> tuple[tuple[int, ...], tuple[float, ...]] | None:
    """The DP over path nodes: stops and lift-off SoCs under the "just enough" policy.

    Labels per node are (overhead seconds, SoC on arrival, back pointer), kept Pareto-optimal.
    Returns None when no stop set makes every leg fit the battery.
    """
    n = len(data.nodes) - 1
    E = data.cum_soc
    res, sc, stop_s = profile.reserve, profile.stop_soc, profile.stop_s
    rates: list[float | None] = []
    allowed: list[bool] = []
    for k, node in enumerate(data.nodes):
        pad = graph.nodes[node]["pad"]
        allowed.append(0 < k < n and pad.charger and k not in banned)
        rates.append(pad.charge_per_s)
    # label: (cost, arr, node, parent label index, soc_depart at parent)
    labels: list[tuple[float, float, int, int, float]] = []
    per_node: dict[int, list[int]] = {}
    best_final: tuple[float, int, float] | None = None
    if soc0 - E[n] >= res - 1e-12:
        return (), ()
    for j in range(1, n):
        if soc0 - E[j] - sc < res - 1e-12:
            break
        if allowed[j]:
            labels.append((stop_s, soc0 - E[j] - sc, j, -1, soc0))
            per_node.setdefault(j, []).append(len(labels) - 1)
    for i in range(1, n):
        for li in per_node.get(i, []):
            cost, arr, _, _, _ = labels[li]
            for j in range(i + 1, n + 1):
                leg = E[j] - E[i]
                need = leg + res + (sc if j < n else 0.0)
                if need > 1.0 + 1e-12:
                    break
                dep = max(arr, need)
                ch = (time_from_empty(profile, dep, rates[i])
                      - time_from_empty(profile, arr, rates[i]))
                if j == n:
                    total = cost + ch
                    if best_final is None or total < best_final[0]:
                        best_final = (total, li, dep)
                    continue
                if not allowed[j]:
                    continue
                new = (cost + ch + stop_s, dep - leg - sc, j, li, dep)
                keep = per_node.setdefault(j, [])
                if any(labels[o][0] <= new[0] + 1e-12 and labels[o][1] >= new[1] - 1e-12
                       for o in keep):
                    continue
                keep[:] = [o for o in keep
                           if not (new[0] <= labels[o][0] and new[1] >= labels[o][1])]
                labels.append(new)
                keep.append(len(labels) - 1)
    if best_final is None:
        return None
    _, li, dep = best_final
    stops: list[int] = []
    deps: list[float] = []
    while li >= 0:
        at, parent = labels[li][2], labels[li][3]
        stops.append(at)
        deps.append(dep)
        dep = labels[li][4]
        li = parent
    return tuple(reversed(stops)), tuple(reversed(deps))


def detour_path(
    graph: nx.Graph,
    profile: DroneProfile,
    path: Sequence[str],
    soc0: float,
    payload: float,
    *,
    per_hop: int = 3,
    spans: int = 1,
    adj: dict[str, set[str]] | None = None,
) -> list[str]:
    """``path`` with the detours that give the stop DP better places to land.

    A fixed path offers few rooftops to stop at, and the best split of a long trip often lands a
    little off it. For every hop u -> v (and every ``spans``-hop stretch), the ``per_hop``
    chargers w next to both ends (common neighbours) with the shortest detour u -> w -> v are
    offered as side stops ("ladder" DP: the same "just enough"
    labels over main and side positions, flight time counted); the detours that the best stop
    set uses are spliced into the path.
    """
    G = graph
    n = len(path) - 1
    if n < 2:
        return list(path)
    per_m = flight_soc(profile, 1.0, payload)
    speed = profile.speed_mps
    res, sc, stop_s = profile.reserve, profile.stop_soc, profile.stop_s
    cum = [0.0]
    for u, v in itertools.pairwise(path):
        cum.append(cum[-1] + float(G.edges[u, v]["length"]))
    on_path = set(path)
    # position: (entry index, exit index, length in, length out, node)
    pos: list[tuple[int, int, float, float, str]] = []
    for i in range(1, n):
        if G.nodes[path[i]]["pad"].charger:
            pos.append((i, i, 0.0, 0.0, path[i]))
    for span in range(1, spans + 1):
        for i in range(n - span + 1):
            u, v = path[i], path[i + span]
            direct = cum[i + span] - cum[i]
            gu, gv = G[u], G[v]
            side = []
            common = (adj[u] & adj[v]) if adj is not None else (set(gu) & set(gv))
            for w in common:
                pad = G.nodes[w]["pad"]
                if w in on_path or not pad.charger or pad.busy:
                    continue  # side offers are free chargers only: busy ones need the LP
                lin, lout = float(gu[w]["length"]), float(gv[w]["length"])
                side.append((lin + lout - direct, lin, lout, w))
            # Spread the offers along the hop: the shortest detour in each of ``per_hop`` bins
            # of where w lies between u and v, so that stops can fall anywhere along it.
            bins: dict[int, tuple[float, float, float, str]] = {}
            for item in side:
                f = item[1] / (item[1] + item[2]) if item[1] + item[2] > 0 else 0.5
                key = min(int(f * per_hop), per_hop - 1)
                if key not in bins or item < bins[key]:
                    bins[key] = item
            for _, lin, lout, w in bins.values():
                pos.append((i, i + span, lin, lout, w))
    if not pos:
        return list(path)
    pos.sort(key=lambda p: (p[0], p[1]))
    entries = [p[0] for p in pos]
    max_len = (1.0 - res) / per_m if per_m > 0 else math.inf
    rate = [G.nodes[p[4]]["pad"].charge_per_s for p in pos]
    # label: (cost s, soc on arrival, position, parent label)
    labels: list[tuple[float, float, int, int]] = []
    at: list[list[int]] = [[] for _ in pos]
    best: tuple[float, int] | None = None

    def add(q: int, cost: float, arr: float, parent: int) -> None:
        keep = at[q]
        for o in keep:
            if labels[o][0] <= cost + 1e-12 and labels[o][1] >= arr - 1e-12:
                return
        keep[:] = [o for o in keep if not (cost <= labels[o][0] and arr >= labels[o][1])]
        labels.append((cost, arr, q, parent))
        keep.append(len(labels) - 1)

    direct_len = cum[n]
    if direct_len * per_m <= soc0 - res + 1e-12:
        return list(path)
    for q, (ent, _, lin, _, _) in enumerate(pos):
        leg = cum[ent] + lin
        if leg * per_m + sc > soc0 - res + 1e-12:
            if cum[ent] * per_m > soc0:
                break
            continue
        add(q, leg / speed + stop_s, soc0 - leg * per_m - sc, -1)
    for p, (_, ex, _, lout, _) in enumerate(pos):
        if not at[p]:
            continue
        start = bisect.bisect_left(entries, ex)
        targets: list[tuple[int, float, bool]] = []
        for q in range(start, len(pos)):
            ent, _, lin, _, _ = pos[q]
            if ent == ex and pos[q][1] == ent and pos[p][0] == ex:
                continue  # same main node
            leg = cum[ent] - cum[ex] + lout + lin
            if cum[ent] - cum[ex] > max_len:
                break
            targets.append((q, leg, False))
        final = cum[n] - cum[ex] + lout
        if final <= max_len:
            targets.append((-1, final, True))
        for li in list(at[p]):
            cost, arr, _, _ = labels[li]
            for q, leg, last in targets:
                need = leg * per_m + res + (0.0 if last else sc)
                if need > 1.0 + 1e-12:
                    continue
                dep = max(arr, need)
                ch = (time_from_empty(profile, dep, rate[p])
                      - time_from_empty(profile, arr, rate[p]))
                total = cost + ch + leg / speed
                if last:
                    if best is None or total < best[0]:
                        best = (total, li)
                else:
                    add(q, total + stop_s, dep - leg * per_m - sc, li)
    if best is None:
        return list(path)
    chosen: dict[int, tuple[str, int]] = {}
    li = best[1]
    while li >= 0:
        ent, ex, _, _, w = pos[labels[li][2]]
        if ex != ent:
            chosen[ent] = (w, ex)
        li = labels[li][3]
    out = [path[0]]
    i = 0
    while i < n:
        if i in chosen:
            w, ex = chosen[i]
            out.append(w)
            i = ex
        else:
            i += 1
        out.append(path[i])
    return out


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


_LP_CACHE: dict[int, _LP] = {}


def _lp_for(m: int) -> _LP:
    k = next((b for b in _BUCKETS if b >= m), m)
    if k not in _LP_CACHE:
        _LP_CACHE[k] = _build_lp(k)
    return _LP_CACHE[k]


def solve_levels(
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
    """Solve the LP for charge levels and waits at ``stops``; None when infeasible.

    ``lower``/``upper`` bound a stop's touchdown / lift-off time (absolute seconds), keyed by the
    stop's position in ``stops``; ``cv_mode[i]`` puts stop i in "all CV" mode.
    """
    import cvxpy as cp

    m = len(stops)
    lp = _lp_for(m)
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
            warnings.simplefilter("ignore")  # "may be inaccurate": we snap and recompute anyway
            lp.problem.solve(solver=cp.OSQP, warm_start=True, polish=True, eps_abs=1e-7,
                             eps_rel=1e-7, max_iter=20000)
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


def _repair_waits(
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


@dataclass
class MixedPlanner:
    """A* candidates + DP stops + warm-started OSQP LP for levels; see the module docstring."""

    graph: nx.Graph
    profile: DroneProfile
    candidates: int = 2
    good_enough: float = 1e-3  # stop trying candidates once provably this close to optimal
    penalty: float = 0.5
    lp_always: bool = False
    max_lp: int = 10
    detours: int = 3  # side stops offered per hop (0: stop on the A* path only)
    detour_spans: int = 1  # side stops also between path nodes this many hops apart
    reroute: bool = False  # also try shortest paths between the chosen stops
    relocate: int = 2  # passes moving stops to better rooftops (csgraph Dijkstra); 0: off
    name: str = "mixed"
    _pos: dict[str, tuple[float, float, float]] = field(init=False, repr=False)
    _max_edge: float = field(init=False, repr=False)
    _max_rate: float = field(init=False, repr=False)
    _csr_cache: Any = field(default=None, init=False, repr=False)
    _dst_cache: Any = field(default=None, init=False, repr=False)
    _adj: dict[str, set[str]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._pos = {n: (float(d["x"]), float(d["y"]), float(d["z"]))
                     for n, d in self.graph.nodes(data=True)}
        self._max_edge = max((float(d["length"]) for _, _, d in self.graph.edges(data=True)),
                             default=0.0)
        rates = [self.profile.charge_per_s if p.charge_per_s is None else p.charge_per_s
                 for p in (d["pad"] for _, d in self.graph.nodes(data=True)) if p.charger]
        self._max_rate = max(rates, default=self.profile.charge_per_s)
        self._adj = {u: set(nbrs) for u, nbrs in self.graph.adjacency()}

    # -- candidate paths ------------------------------------------------------------------
    def _paths(self, request: Request) -> Iterator[list[str]]:
        """Candidate paths, lazily: the fastest first, then A* with used edges penalised."""
        G, prof = self.graph, self.profile
        src, dst = request.source, request.destination
        per_m = flight_soc(prof, 1.0, request.payload_kg)  # SoC per metre
        full = 1.0 - prof.reserve
        first = request.soc - prof.reserve

        def limit(u: str, _v: str) -> float:
            # What any feasible route's segment can cost: a node flown over pays no landing,
            # so the stop's cost is the timing LP's to price, not this pruning bound's.
            return first if u == src else full

        used: dict[tuple[str, str], int] = {}

        def weight(u: str, v: str, d: dict[str, Any]) -> float | None:
            length: float = d["length"]
            if length * per_m > limit(u, v) + 1e-12:
                return None
            n = used.get((u, v))
            return length * (1.0 + self.penalty * n) if n else length

        px, py, pz = self._pos[dst]

        def line(u: str, _v: str) -> float:
            x, y, z = self._pos[u]
            return math.sqrt((x - px) ** 2 + (y - py) ** 2 + (z - pz) ** 2)

        def exact(u: str, _v: str) -> float:
            return to_dst[index[u]]

        index = self._csr()[2]
        to_dst: list[float] = []

        # When every edge fits the tightest battery limit, the plain "length" attribute is the
        # weight: networkx then skips a Python call per edge.
        plain = self._max_edge * per_m <= min(first, full) - prof.stop_soc
        seen: set[tuple[str, ...]] = set()
        for k in range(self.candidates):
            try:
                # The first A* uses the straight line (cheap, and enough for one search); the
                # penalised re-runs explore far more with it, so they get every node's network
                # distance to the destination (one scipy Dijkstra, shared with relocation): a
                # lower bound for the restricted and penalised weights (they only hide or
                # lengthen edges) and consistent, so A* stays optimal and expands much less.
                if k == 1:
                    to_dst = self._from_dst(dst)[0].tolist()
                path = nx.astar_path(G, src, dst, heuristic=line if k == 0 else exact,
                                     weight="length" if plain and k == 0 else weight)
            except nx.NetworkXNoPath:
                return
            key = tuple(path)
            if key not in seen:
                seen.add(key)
                yield path
            for u, v in itertools.pairwise(path):
                used[(u, v)] = used[(v, u)] = used.get((u, v), 0) + 1

    def _from_dst(self, dst: str) -> tuple[np.ndarray, np.ndarray]:
        """Network metres and Dijkstra predecessors from ``dst`` to every node, in :meth:`_csr`
        order (one scipy search, cached for the last destination: A* and relocation share it).
        """
        if self._dst_cache is None or self._dst_cache[0] != dst:
            from scipy.sparse.csgraph import dijkstra

            m, _, index, *_ = self._csr()
            dist, pred = dijkstra(m, directed=True, indices=index[dst], return_predecessors=True)
            self._dst_cache = (dst, dist, pred)
        return self._dst_cache[1], self._dst_cache[2]

    def _no_path(self, request: Request) -> str:
        src, dst = request.source, request.destination
        if not nx.has_path(self.graph, src, dst):
            return f"no path from {src!r} to {dst!r} in the network (no-fly zones or obstacles)"
        return (f"no route from {src!r} to {dst!r} whose every segment fits one battery with "
                f"{request.payload_kg:g} kg payload (mixed searches simple routes)")

    # -- one path ---------------------------------------------------------------------------
    def _on_path(self, request: Request, path: list[str], budget: list[int]) -> Plan | None:
        """The best plan on ``path`` with detours spliced in, and on its re-routed variant."""
        G, prof = self.graph, self.profile
        if self.detours:
            path = detour_path(G, prof, path, request.soc, request.payload_kg,
                               per_hop=self.detours, spans=self.detour_spans,
                               adj=self._adj)
        best = self._on_fixed_path(request, path, budget)
        if self.reroute:
            other = self._reroute(request, path)
            if other != path:
                plan = self._on_fixed_path(request, other, budget)
                if plan is not None and (best is None or plan.arrive_s < best.arrive_s):
                    best = plan
        return best

    def _on_fixed_path(self, request: Request, path: list[str], budget: list[int]) -> Plan | None:
        G, prof = self.graph, self.profile
        data = path_data(G, prof, path, request.payload_kg)
        best: Plan | None = None

        def consider(plan: Plan | str) -> None:
            nonlocal best
            if isinstance(plan, Plan) and (best is None or plan.arrive_s < best.arrive_s):
                best = plan

        # queue items: (priority, tie, stops, lower, upper)
        queue: list[tuple[float, int, tuple[int, ...], dict[int, float], dict[int, float]]] = []
        tie = 0
        tried: set[tuple[int, ...]] = set()

        def push_stops(banned: frozenset[int], extra: tuple[int, ...] = ()) -> None:
            nonlocal tie
            chosen = choose_stops(G, prof, data, request.soc, banned=banned)
            if chosen is None:
                return
            stops = tuple(sorted(set(chosen[0]) | set(extra)))
            if stops in tried:
                return
            tried.add(stops)
            deps = chosen[1]
            sched = Schedule(stops, tuple(deps[chosen[0].index(s)] if s in chosen[0] else 0.0
                                          for s in stops), (0.0,) * len(stops))
            plan = timeline(G, prof, request, data, sched, planner=self.name)
            rates = {G.nodes[path[s]]["pad"].charge_per_s for s in stops}
            if isinstance(plan, Plan) and not self.lp_always and len(rates) <= 1 and not extra:
                consider(plan)
                return
            consider(plan)
            tie += 1
            prio = plan.arrive_s if isinstance(plan, Plan) else math.inf
            queue.append((prio, tie, stops, {}, {}))

        push_stops(frozenset())
        banned: set[int] = set()
        while queue and budget[0] > 0:
            _, _, stops, lower, upper = queue.pop(0)
            budget[0] -= 1
            arr_modes = self._cv_modes(request, data, stops)
            sched = solve_levels(G, prof, request, data, stops, lower=lower, upper=upper,
                                 cv_mode=arr_modes)
            if sched is None:
                continue
            if lower:
                sched = _repair_waits(G, prof, request, data, sched, lower)
            plan = timeline(G, prof, request, data, sched, planner=self.name, check_busy=False)
            if not isinstance(plan, Plan):
                continue
            conflict = None
            for i, st in enumerate(plan.stops):
                win = overlaps(st.arrive_s, st.depart_s, G.nodes[st.node]["pad"].busy)
                if win is not None:
                    conflict = (i, win)
                    break
            if conflict is None:
                consider(plan)
                continue
            if best is not None and plan.arrive_s >= best.arrive_s:
                continue  # bounds only make it later
            i, (t0, t1) = conflict
            tie += 1
            queue.append((0.0, tie, stops, {**lower, i: max(lower.get(i, -math.inf), t1)}, upper))
            tie += 1
            queue.append((0.0, tie, stops, lower, {**upper, i: min(upper.get(i, math.inf), t0)}))
            idx = stops[i]
            if idx not in banned:
                banned.add(idx)
                push_stops(frozenset(banned))
                if idx - 1 > 0 and idx - 1 not in stops:
                    push_stops(frozenset(banned - {idx}), extra=(idx - 1,))
        return best

    def _csr(self) -> tuple[Any, list[str], dict[str, int], np.ndarray, np.ndarray, np.ndarray]:
        """The network as a CSR matrix of lengths (built on first use) and node arrays."""
        if self._csr_cache is None:
            from scipy.sparse import csr_matrix

            nodes = list(self.graph.nodes)
            index = {v: i for i, v in enumerate(nodes)}
            rows, cols, vals = [], [], []
            for u, v, d in self.graph.edges(data=True):
                i, j = index[u], index[v]
                rows += [i, j]
                cols += [j, i]
                vals += [float(d["length"]), float(d["length"])]
            m = csr_matrix((vals, (rows, cols)), shape=(len(nodes), len(nodes)))
            pads = [self.graph.nodes[v]["pad"] for v in nodes]
            charger = np.array([p.charger for p in pads])
            rate = np.array([self.profile.charge_per_s if p.charge_per_s is None
                             else p.charge_per_s for p in pads])
            busy = np.array([bool(p.busy) for p in pads])
            self._csr_cache = (m, nodes, index, charger, rate, busy)
        return self._csr_cache

    def _relocate(
        self, request: Request, plan: Plan, *, allow_busy: bool = False, drop: int | None = None
    ) -> list[str] | None:
        """Move each stop, in turn, to the best charger between its neighbouring anchors.

        One pass of coordinate descent with the "just enough" costs: for stop j between anchors
        p and q (the previous and next stop, or the ends), ``scipy.sparse.csgraph.dijkstra``
        from p and from q (bounded by a battery's range) gives every rooftop's route distance,
        and the cost of landing there instead (flight, landing, charging at p and there) is
        evaluated for all rooftops at once; the best replaces the stop. Returns the new path,
        or None when nothing moved or edges are too long to ignore. Busy pads are candidates
        only with ``allow_busy`` (the windows are then checked on the new path). ``drop`` removes
        that stop first, so that its neighbours can move to cover its legs with one stop less.
        """
        from scipy.sparse.csgraph import dijkstra

        prof = self.profile
        per_m = flight_soc(prof, 1.0, request.payload_kg)
        if not plan.stops or per_m <= 0 or (
                self._max_edge * per_m > min(request.soc, 1.0) - prof.reserve - prof.stop_soc):
            return None
        m, nodes, index, charger, rate, busy = self._csr()
        res, sc, speed = prof.reserve, prof.stop_soc, prof.speed_mps
        reach = (1.0 - res) / per_m
        knee, slow = prof.cv_knee, prof.cv_slow

        def t_empty(x: np.ndarray, r: np.ndarray) -> np.ndarray:
            x = np.clip(x, 0.0, 1.0)
            return np.where(x <= knee, x / r, knee / r + (x - knee) / (r * slow))

        stops = [index[s.node] for k, s in enumerate(plan.stops) if k != drop]
        anchors = [index[plan.source], *stops, index[plan.destination]]
        arr_p = request.soc  # SoC on arrival at anchor p (the source: its departure SoC)
        moved = drop is not None
        legs: dict[tuple[int, int], list[int]] = {}
        with np.errstate(invalid="ignore"):  # inf - inf off both disks: masked out
            for j in range(1, len(anchors) - 1):
                p, q = anchors[j - 1], anchors[j + 1]
                dp, pp = dijkstra(m, indices=p, limit=reach, return_predecessors=True)
                if q == index[plan.destination]:  # the search shared with A*
                    dq, pq = self._from_dst(plan.destination)
                    dq = np.where(dq <= reach, dq, np.inf)
                else:
                    dq, pq = dijkstra(m, indices=q, limit=reach, return_predecessors=True)
                ok = np.isfinite(dp) & np.isfinite(dq) & charger & (allow_busy | ~busy)
                ok[[p, q]] = False
                last = j + 1 == len(anchors) - 1
                e_in, e_out = dp * per_m, dq * per_m
                if j == 1:
                    dep_p = np.full(len(nodes), request.soc)
                    ch_p = np.zeros(len(nodes))
                else:
                    dep_p = np.maximum(arr_p, e_in + res + sc)
                    ch_p = t_empty(dep_p, np.full(len(nodes), rate[p])) - t_empty(
                        np.full(len(nodes), arr_p), np.full(len(nodes), rate[p]))
                arr_w = dep_p - e_in - sc
                need = e_out + res + (0.0 if last else sc)
                dep_w = np.maximum(arr_w, need)
                ok &= (arr_w >= res - 1e-12) & (dep_w <= 1.0) & (dep_p <= 1.0)
                if not ok.any():
                    return None
                cost = (dp + dq) / speed + ch_p + t_empty(dep_w, rate) - t_empty(arr_w, rate)
                cost = np.where(ok, cost, np.inf)
                w = anchors[j]
                best_w = int(np.argmin(cost))
                if ok[w] and cost[best_w] >= cost[w] - 1e-9:
                    best_w = w
                if best_w != w:
                    moved = True
                    anchors[j] = best_w
                legs[(p, best_w)] = _walk(pp, p, best_w)
                legs[(best_w, q)] = list(reversed(_walk(pq, q, best_w)))
                arr_p = float(arr_w[best_w])  # the next stop's p lands here with this SoC
        if not moved:
            return None
        out = [plan.source]
        for a, b in itertools.pairwise(anchors):
            leg = legs.get((a, b))
            if leg is None:
                dist, pred = dijkstra(m, indices=a, return_predecessors=True)
                if not np.isfinite(dist[b]):
                    return None
                leg = _walk(pred, a, b)
            out.extend(nodes[i] for i in leg[1:])
        return out

    def _reroute(self, request: Request, path: list[str]) -> list[str]:
        """Fly the shortest path between consecutive stops the DP picks on ``path``.

        Each leg then gets no longer (so every stop stays reachable) and the DP runs again on
        the result. Only when no edge is hidden for length (plain ``length`` weights).
        """
        G, prof = self.graph, self.profile
        per_m = flight_soc(prof, 1.0, request.payload_kg)
        if self._max_edge * per_m > min(request.soc, 1.0) - prof.reserve - prof.stop_soc:
            return path
        data = path_data(G, prof, path, request.payload_kg)
        chosen = choose_stops(G, prof, data, request.soc)
        if not chosen or not chosen[0]:
            return path
        pos = self._pos

        def h(u: str, t: str) -> float:
            return math.dist(pos[u], pos[t])

        anchors = [0, *chosen[0], len(path) - 1]
        out = [path[0]]
        for a, b in itertools.pairwise(anchors):
            if b == a + 1:
                out.append(path[b])
                continue
            out.extend(nx.astar_path(G, path[a], path[b], heuristic=h, weight="length")[1:])
        return out

    def _cv_modes(self, request: Request, data: PathData, stops: Sequence[int]) -> list[bool]:
        """All-CV mode for stops reached above the knee under the DP's "just enough" levels."""
        modes: list[bool] = []
        s = request.soc
        prev = 0
        marks = [*stops, len(data.nodes) - 1]
        for i, idx in enumerate(stops):
            s = s - (data.cum_soc[idx] - data.cum_soc[prev]) - self.profile.stop_soc
            modes.append(s > self.profile.cv_knee + 1e-9)
            need = data.cum_soc[marks[i + 1]] - data.cum_soc[idx] + self.profile.reserve
            s = max(s, need + (self.profile.stop_soc if i + 1 < len(stops) else 0.0))
            prev = idx
        return modes

    def _lower_bound(self, request: Request, shortest_m: float) -> float | None:
        """A lower bound on any plan's arrival, from the shortest path's length.

        Any plan flies at least ``shortest_m`` (energy E) and, with k stops, lands with the
        reserve after charging at least E + k stop_soc + reserve - soc0 in total at no more than
        the fastest pad's CC rate; each stop adds at most 1 - reserve - stop_soc, so k is at
        least ceil((E + reserve - soc0) / (1 - reserve - stop_soc)). Valid when no edge is
        hidden for being too long (the A* path is then the network's shortest).
        """
        prof = self.profile
        per_m = flight_soc(prof, 1.0, request.payload_kg)
        first = request.soc - prof.reserve
        if self._max_edge * per_m > min(first, 1.0 - prof.reserve) - prof.stop_soc:
            return None
        energy = shortest_m * per_m
        deficit = energy + prof.reserve - request.soc
        if deficit <= 0:
            return request.depart_s + shortest_m / prof.speed_mps
        per_stop = 1.0 - prof.reserve - prof.stop_soc
        k = math.ceil(deficit / per_stop - 1e-12)
        charge = (deficit + k * prof.stop_soc) / self._max_rate
        return request.depart_s + shortest_m / prof.speed_mps + k * prof.stop_s + charge

    # -- request ---------------------------------------------------------------------------
    def plan(self, request: Request) -> PlanResult:
        """The fastest plan this back-end finds for ``request``."""
        return timed(self.name, request, self._plan)

    def _plan(self, request: Request) -> Plan | str:
        G, prof = self.graph, self.profile
        bad = request_problem(G, prof, request)
        if bad is not None:
            return bad
        if request.source == request.destination:
            return stay(self.name, request)
        budget = [self.max_lp]
        best: Plan | None = None
        bound: float | None = None
        relocated = False
        any_path = False
        for path in self._paths(request):
            flight = sum(G.edges[u, v]["length"] for u, v in itertools.pairwise(path))
            if not any_path:
                bound = self._lower_bound(request, flight)
            any_path = True
            if best is not None and request.depart_s + flight / prof.speed_mps >= best.arrive_s:
                continue
            plan = self._on_path(request, path, budget)
            if plan is not None and (best is None or plan.arrive_s < best.arrive_s):
                best = plan
            if best is not None and not best.stops:
                break  # the fastest path flown without a stop cannot be beaten
            if best is not None and bound is not None and (
                    best.arrive_s - request.depart_s
                    <= (bound - request.depart_s) * (1.0 + self.good_enough)):
                break  # provably within ``good_enough`` of the optimum: stop looking
            if best is not None and self.relocate and not relocated:
                relocated = True
                for allow_busy in (True, False):  # busy pads may still fit between windows
                    for _ in range(self.relocate):
                        moved = self._relocate(request, best, allow_busy=allow_busy)
                        if moved is None:
                            break
                        plan = self._on_fixed_path(request, moved, budget)
                        if plan is None or plan.arrive_s >= best.arrive_s - 1e-9:
                            break
                        best = plan
                for drop in range(len(best.stops) if len(best.stops) >= 2 else 0):
                    moved = self._relocate(request, best, allow_busy=True, drop=drop)
                    if moved is not None:
                        plan = self._on_fixed_path(request, moved, budget)
                        if plan is not None and plan.arrive_s < best.arrive_s - 1e-9:
                            best = plan
                            break
                if bound is not None and (
                        best.arrive_s - request.depart_s
                        <= (bound - request.depart_s) * (1.0 + self.good_enough)):
                    break
        if not any_path:
            return self._no_path(request)
        if best is None:
            return (f"no charging schedule found from {request.source!r} to "
                    f"{request.destination!r}: pads on the candidate routes lack chargers or "
                    "are busy")
        if request.deadline_s is not None and best.arrive_s > request.deadline_s + 1e-9:
            return (f"deadline {request.deadline_s:g} s unreachable: best arrival found "
                    f"{best.arrive_s:.1f} s")
        return best


def _walk(pred: np.ndarray, start: int, end: int) -> list[int]:
    """The node indices from ``start`` to ``end`` along a Dijkstra predecessor array."""
    out = [end]
    while out[-1] != start:
        out.append(int(pred[out[-1]]))
    return out[::-1]


@register("mixed", "A* candidate paths, DP stops, cvxpy/OSQP LP for charge levels and waits")
def make_mixed(graph: nx.Graph, profile: DroneProfile) -> MixedPlanner:
    """Factory: a ``mixed`` planner for ``graph`` and ``profile``."""
    return MixedPlanner(graph, profile)


__all__ = ["MixedPlanner", "PathData", "Schedule", "choose_stops", "make_mixed", "overlaps",
           "path_data", "solve_levels", "timeline"]
