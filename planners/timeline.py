"""Turning a back-end's decisions back into ``Stop`` and ``Plan`` objects (design.md section 3).

Every back-end ends the same way: for each landing it knows the touchdown (time, SoC), the SoC it
lifts off with and either the wait or the lift-off time; the charging in between comes from
planners.energy, the one energy model, and the plan's totals are the stops' sums. Then the
whole call is timed and stamped on the result. Keeping that here means ``exact``, ``mixed``,
``paper`` and ``milp`` report plans the same way (``planners.mixed.timeline``, the path walk
that ``milp`` shares, builds its stops and plan with ``landing`` and ``assemble``; ``paper``
assembles its own stops, whose charging a busy pad may cut short). The graph back-ends also
share their up-front request check, ``request_problem``.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Container, Sequence

from planners.energy import DroneProfile, charge_time
from planners.plan import Infeasible, Plan, PlanResult, Request, Stop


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


__all__ = ["assemble", "landing", "request_problem", "stay", "timed", "with_solve_ms"]
