"""Turning a back-end's decisions back into ``Stop`` and ``Plan`` objects (docs/plans.md).

Every back-end ends the same way: for each landing it knows the touchdown (time, SoC), the SoC it
lifts off with and either the wait or the lift-off time; the charging in between comes from
planners.energy, the one energy model, and the plan's totals are the stops' sums. Then the
whole call is timed and stamped on the result. Keeping that here means ``exact``, ``mixed``,
``paper`` and ``milp`` report plans the same way (``timeline``, the path walk that ``mixed`` and
``milp`` share, builds its stops and plan with ``landing`` and ``assemble``; ``paper``
assembles its own stops, whose charging a busy pad may cut short). The graph back-ends also
share their up-front request check, ``request_problem``, and the path arrays (``PathData``:
prefix flight time and SoC per path node) that the stop DP, the LP and ``timeline`` read.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from collections.abc import Callable, Container, Sequence
from dataclasses import dataclass

import networkx as nx

from planners.energy import DroneProfile, charge_time, flight_soc, flight_time
from planners.plan import Infeasible, Plan, PlanResult, Request, Stop

# Slack added to SoC targets so that rounding never lands a hair under the reserve.
_SOC_EPS = 1e-12


def request_problem(nodes: Container[str], profile: DroneProfile, request: Request) -> str | None:
    """Why ``request`` cannot be planned on a network of ``nodes`` at all, or None.

    An end that is not a node (named with its field), then a departure SoC below the reserve.
    The graph back-ends (``mixed``, ``milp``) check this before any search.
    """
    for key, node in (("source", request.source), ("destination", request.destination)):
        if node not in nodes:
            return f"unknown node {node!r} ({key})"
    if request.soc < profile.reserve:
        return f"departure SoC {request.soc:g} is below the reserve {profile.reserve:g}"
    return None


def landing(
    profile: DroneProfile, node: str, *, arrive_s: float, soc_arrive: float, soc_depart: float,
    charge_per_s: float | None, wait_s: float | None = None, depart_s: float | None = None,
) -> Stop:
    """The stop at ``node``: charging from ``soc_arrive`` to ``soc_depart`` on that pad's curve.

    Give exactly one of ``wait_s`` (lift-off = touchdown + wait + charging) or ``depart_s``
    (the wait is what the landed interval leaves after charging, never negative). A lift-off SoC
    below the touchdown SoC means no charging: the stop lifts off with what it landed with.
    """
    if (wait_s is None) == (depart_s is None):
        msg = f"landing at {node!r}: give exactly one of wait_s and depart_s"
        raise ValueError(msg)
    charge = charge_time(profile, soc_arrive, soc_depart, charge_per_s)
    if depart_s is None:
        assert wait_s is not None  # for mypy: checked above
        depart_s = arrive_s + wait_s + charge
    else:
        wait_s = max(depart_s - arrive_s - charge, 0.0)
    return Stop(node=node, arrive_s=arrive_s, soc_arrive=soc_arrive, wait_s=wait_s,
                charge_s=charge, depart_s=depart_s, soc_depart=max(soc_depart, soc_arrive))


def assemble(
    planner: str, request: Request, path: Sequence[str], stops: Sequence[Stop], *,
    arrive_s: float, flight_s: float, soc_arrive: float,
) -> Plan:
    """The plan flying ``path`` with ``stops``; its charge and wait totals are the stops' sums
    (in stop order, from 0.0: a plan without stops reports 0.0 s, a float like every time)."""
    return Plan(planner=planner, source=request.source, destination=request.destination,
                depart_s=request.depart_s, arrive_s=arrive_s, flight_s=flight_s,
                charge_s=sum((s.charge_s for s in stops), 0.0),
                wait_s=sum((s.wait_s for s in stops), 0.0),
                path=tuple(path), stops=tuple(stops), soc_arrive=soc_arrive)


def stay(planner: str, request: Request) -> Plan:
    """The plan of a request whose source is its destination: no flight, arrival at departure."""
    return assemble(planner, request, (request.source,), (), arrive_s=request.depart_s,
                    flight_s=0.0, soc_arrive=request.soc)


def with_solve_ms(plan: Plan, ms: float) -> Plan:
    """``plan`` with its solve time set (back-ends time the whole call, then stamp it)."""
    return dataclasses.replace(plan, solve_ms=ms)


def timed(
    planner: str, request: Request, solve: Callable[[Request], Plan | Infeasible | str]
) -> PlanResult:
    """``solve(request)`` with its wall time stamped on the result.

    A plan keeps its fields; anything else becomes an ``Infeasible`` of ``planner`` naming the
    request's ends, its reason the string ``solve`` returned or the ``Infeasible``'s own.
    """
    t0 = time.perf_counter()
    out = solve(request)
    ms = (time.perf_counter() - t0) * 1e3
    if isinstance(out, Plan):
        return with_solve_ms(out, ms)
    reason = out if isinstance(out, str) else out.reason
    return Infeasible(planner=planner, reason=reason, source=request.source,
                      destination=request.destination, solve_ms=ms)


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



__all__ = ["PathData", "Schedule", "assemble", "landing", "overlaps", "path_data",
           "request_problem", "stay", "timed", "timeline", "with_solve_ms"]
