"""An independent plan checker, written from docs/energy.md and docs/plans.md alone.

It shares no code with the search back-ends: it reads the profile's fields and recomputes the
energy model itself (flight time L / speed; SoC used time x drain_per_s x ((mass + payload) /
mass) ** 1.5; charging time T(b) - T(a) on the piecewise-linear CC-CV curve, with a pad's own
``charge_per_s`` replacing the profile's), then replays the plan hop by hop.

Readings of the model made explicit here:

- Tolerance: two numbers agree when they differ by at most 1e-6 x max(1, |a|, |b|) (relative for
  large values, absolute near zero); a bound (SoC >= reserve, SoC <= 1, deadline) may be missed
  by that much. Plans carry floats that went through solvers, and 1e-6 is far below any
  physically meaningful second or SoC fraction.
- Busy windows are open intervals: a landed interval [arrive_s, depart_s] conflicts with a
  window (t0, t1) when arrive_s < t1 and depart_s > t0 (beyond the tolerance), so touching a
  window's endpoint is allowed. A window with t1 <= t0 is empty.
- Stops are matched to ``path`` in order, each at a later position than the previous one, never
  the first position (the source: no charging there) nor the last (the destination: no stop
  cost); the SoC checks run at every hop's end, at each touchdown (after ``stop_soc``), and at
  each lift-off (after charging).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

from planners.energy import DroneProfile
from planners.plan import Plan, Request

TOL = 1e-6


@dataclass(frozen=True, slots=True)
class Violation:
    """One broken rule: ``kind`` is the rule's short name, ``what`` names node and field."""

    kind: str
    what: str

    def __str__(self) -> str:
        return f"{self.kind}: {self.what}"


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= TOL * max(1.0, abs(a), abs(b))


def _below(a: float, bound: float) -> bool:
    """True when ``a`` is below ``bound`` beyond the tolerance."""
    return a < bound - TOL * max(1.0, abs(bound))


def _t_empty(profile: DroneProfile, rate: float, soc: float) -> float:
    """Seconds from empty to ``soc``: slope 1/rate to the knee, 1/(rate x cv_slow) above."""
    knee = profile.cv_knee
    if soc <= knee:
        return soc / rate
    return knee / rate + (soc - knee) / (rate * profile.cv_slow)


def _pad(graph: Any, node: str) -> tuple[bool, float | None, list[tuple[float, float]]]:
    """(charger, own charge_per_s, busy windows) of a node's pad; a missing pad is a charger."""
    pad = graph.nodes[node].get("pad")
    if pad is None or pad is True:
        return True, None, []
    if pad is False:
        return False, None, []
    busy = [(float(a), float(b)) for a, b in getattr(pad, "busy", ())]
    return bool(pad.charger), pad.charge_per_s, busy


def verify(plan: Plan, graph: Any, profile: DroneProfile, request: Request) -> list[Violation]:
    """Every way ``plan`` breaks the model for ``request`` on ``graph``; [] when none."""
    out: list[Violation] = []

    def bad(kind: str, what: str) -> None:
        out.append(Violation(kind, what))

    path = list(plan.path)
    if plan.source != request.source or plan.destination != request.destination:
        bad("endpoints", f"plan is {plan.source!r} -> {plan.destination!r}, request is "
                         f"{request.source!r} -> {request.destination!r}")
    if not path:
        bad("endpoints", "path is empty")
        return out
    if path[0] != request.source:
        bad("endpoints", f"path starts at {path[0]!r}, not the source {request.source!r}")
    if path[-1] != request.destination:
        bad("endpoints", f"path ends at {path[-1]!r}, not the destination {request.destination!r}")
    if not _close(plan.depart_s, request.depart_s):
        bad("times", f"depart_s {plan.depart_s} is not the request's {request.depart_s}")
    unknown = [n for n in path if n not in graph]
    if unknown:
        bad("edge", f"path node {unknown[0]!r} is not in the network")
        return out
    for a, b in itertools.pairwise(path):
        if a == b or not graph.has_edge(a, b):
            bad("edge", f"hop {a!r}-{b!r} is not an edge of the network")
    if any(v.kind == "edge" for v in out):
        return out

    # Match stops to path positions, in order.
    at: dict[int, int] = {}  # path position -> stop index
    pos = 0
    for k, stop in enumerate(plan.stops):
        nxt = next((i for i in range(pos + 1, len(path) - 1) if path[i] == stop.node), None)
        if nxt is None:
            bad("stops", f"stop {k} at {stop.node!r} is not an intermediate path node after the "
                         f"previous stop")
            return out
        at[nxt] = k
        pos = nxt

    speed, mass = profile.speed_mps, profile.mass_kg
    drain = profile.drain_per_s * ((mass + request.payload_kg) / mass) ** 1.5
    t, soc = request.depart_s, request.soc
    flight = waits = charges = 0.0
    if _below(soc, profile.reserve) or soc > 1.0 + TOL:
        bad("soc", f"departure soc {soc} at {path[0]!r} is outside [reserve, 1]")
    for i in range(1, len(path)):
        a, b = path[i - 1], path[i]
        hop_s = float(graph.edges[a, b]["length"]) / speed
        flight += hop_s
        t += hop_s
        soc -= hop_s * drain
        if _below(soc, profile.reserve):
            bad("soc", f"soc {soc:.6f} below reserve {profile.reserve} after hop {a!r}-{b!r}")
        if i not in at:
            continue
        k = at[i]
        stop = plan.stops[k]
        where = f"stop {k} at {b!r}"
        t += profile.stop_s
        soc -= profile.stop_soc
        if not _close(stop.arrive_s, t):
            bad("times", f"{where}: arrive_s {stop.arrive_s} but the hops give {t}")
        if not _close(stop.soc_arrive, soc):
            bad("soc", f"{where}: soc_arrive {stop.soc_arrive} but the hops give {soc}")
        if _below(soc, profile.reserve):
            bad("soc", f"{where}: soc {soc:.6f} at touchdown is below reserve {profile.reserve}")
        if _below(stop.wait_s, 0.0) or _below(stop.charge_s, 0.0):
            bad("times", f"{where}: negative wait_s or charge_s")
        if not _close(stop.depart_s, stop.arrive_s + stop.wait_s + stop.charge_s):
            bad("times", f"{where}: depart_s {stop.depart_s} is not arrive_s + wait_s + charge_s")
        if stop.soc_depart > 1.0 + TOL:
            bad("soc", f"{where}: soc_depart {stop.soc_depart} above 1")
        if _below(stop.soc_depart, stop.soc_arrive):
            bad("soc", f"{where}: soc_depart {stop.soc_depart} below soc_arrive")
        charger, own_rate, busy = _pad(graph, b)
        gained = stop.soc_depart - stop.soc_arrive
        if not charger and (gained > TOL or stop.charge_s > TOL):
            bad("charger", f"{where}: charges but its pad has no charger")
        rate = profile.charge_per_s if own_rate is None else float(own_rate)
        lo, hi = stop.soc_arrive, min(max(stop.soc_depart, stop.soc_arrive), 1.0)
        expect = _t_empty(profile, rate, hi) - _t_empty(profile, rate, max(min(lo, 1.0), 0.0))
        if charger and not _close(stop.charge_s, expect):
            bad("charge", f"{where}: charge_s {stop.charge_s} but the curve gives {expect} for "
                          f"{lo:.6f} -> {hi:.6f}")
        for w0, w1 in busy:
            if w1 <= w0:
                continue
            margin = TOL * max(1.0, abs(w0), abs(w1))
            if stop.arrive_s < w1 - margin and stop.depart_s > w0 + margin:
                bad("busy", f"{where}: landed [{stop.arrive_s}, {stop.depart_s}] meets busy "
                            f"window [{w0}, {w1}]")
        waits += stop.wait_s
        charges += stop.charge_s
        t = stop.arrive_s + stop.wait_s + stop.charge_s
        soc = stop.soc_depart

    if not _close(plan.arrive_s, t):
        bad("times", f"arrive_s {plan.arrive_s} but the timeline gives {t}")
    if not _close(plan.flight_s, flight):
        bad("times", f"flight_s {plan.flight_s} but the hops total {flight}")
    if not _close(plan.charge_s, charges):
        bad("times", f"charge_s {plan.charge_s} but the stops total {charges}")
    if not _close(plan.wait_s, waits):
        bad("times", f"wait_s {plan.wait_s} but the stops total {waits}")
    total = plan.depart_s + plan.flight_s + len(plan.stops) * profile.stop_s + plan.wait_s
    if not _close(plan.arrive_s, total + plan.charge_s):
        bad("times", f"arrive_s {plan.arrive_s} is not depart_s + flight_s + stops x stop_s + "
                     f"wait_s + charge_s = {total + plan.charge_s}")
    if plan.soc_arrive is not None and not _close(plan.soc_arrive, soc):
        bad("soc", f"soc_arrive {plan.soc_arrive} but the timeline gives {soc}")
    if request.deadline_s is not None and plan.arrive_s > request.deadline_s + TOL * max(
        1.0, abs(request.deadline_s)
    ):
        bad("deadline", f"arrive_s {plan.arrive_s} is after deadline_s {request.deadline_s}")
    if not math.isfinite(plan.arrive_s):
        bad("times", "arrive_s is not finite")
    return out
