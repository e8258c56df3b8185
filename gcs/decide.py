"""The mission runner's decisions, as pure functions of the network, the plan and a measurement.

What the runner plans with (``planning_profile``, ``replan_profile``), where it flies
(``fly_target``, ``pass_tolerance``), what the plan predicts along the path (``timeline``),
whether a pad or a stop ahead conflicts (``busy_at``, ``conflicts``), whether to turn back on a
leg (``turn_back``), whether the reserve holds at the next landing (``reserve_ahead``), where
to land instead (``free_pad_near``, ``abort_landing``) and what to do over a pad that is busy
on arrival (``busy_pad_choice``: hold over it, divert, or land). No vehicle, no clock, no
event loop: tests call them directly. ``RunnerOptions`` holds the policies they read.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from maps.model import Pad
from planners.energy import DroneProfile, drain_rate, flight_soc, flight_time
from planners.plan import Plan, Request


@dataclass(frozen=True, slots=True)
class RunnerOptions:
    """Mission policies; see gcs/runner.py's module docstring."""

    clearance_m: float = 2.0
    roof_landing: str = "land"  # "land" or "hover"
    arrive_tolerance_m: float = 1.0  # at stops and the destination
    # Over a node flown past, start the next hop this close (None: ``pass_lead_s`` of cruise,
    # bounded by the geometry; see ``pass_tolerance``).
    pass_tolerance_m: float | None = None
    pass_lead_s: float = 1.5
    soc_margin: float = 0.1
    reserve_margin: float = 0.1  # replans keep SoC >= reserve + this (see planning_profile)
    link_timeout_s: float = 10.0  # loop seconds (wall; vehicle time on a virtual loop) to wait
    # for a lost link
    link_loss_s: float = 2.0  # heartbeat age (1 Hz heartbeats: two missed) taken as a lost link
    tick_s: float = 0.05  # vehicle seconds between progress checks (RunnerBase._pause)
    charge_report_s: float = 1.0  # mission seconds between Charging events while charging
    charge_tolerance: float = 0.002
    late_tolerance_s: float = 5.0
    replan_hover_s: float = 10.0  # vehicle seconds to hover for a replan before landing
    replan_hover_soc: float = 0.03  # SoC a replan may hover away (planned for) before landing
    max_hold_s: float = 600.0  # the longest hover over a busy pad before diverting instead
    verify: bool = True

    def __post_init__(self) -> None:
        if self.roof_landing not in ("land", "hover"):
            msg = f"roof_landing must be 'land' or 'hover', got {self.roof_landing!r}"
            raise ValueError(msg)
        if self.clearance_m < 0:
            msg = f"clearance_m must be >= 0, got {self.clearance_m}"
            raise ValueError(msg)


def runner_options(graph: Any, *, clearance_m: float | None = None, **kw: Any) -> RunnerOptions:
    """``RunnerOptions`` with the map's flight defaults (its ``fly_clearance_m`` and
    ``arrive_tolerance_m``, graph attributes: docs/maps.md), the user's ``clearance_m`` before
    the map's; ``kw`` are the other options."""
    base = RunnerOptions()
    attrs = graph.graph
    clearance = attrs.get("fly_clearance_m", base.clearance_m) if clearance_m is None \
        else clearance_m
    tolerance = attrs.get("arrive_tolerance_m", base.arrive_tolerance_m)
    return RunnerOptions(clearance_m=float(clearance), arrive_tolerance_m=float(tolerance), **kw)


# ------------------------------------------------------------------------------ what to plan with


def planning_profile(profile: DroneProfile, margin: float, *,
                     payload_kg: float = 0.0) -> DroneProfile:
    """``profile`` with the reserve raised by ``margin``: what the runner plans with.

    The energy model prices a hop at L / speed and a stop's landing and take-off at the fixed
    ``stop_soc``; a vehicle also spends seconds it does not price (the source take-off, the
    destination landing, accelerating and braking, turns). Seconds cost SoC at the drain rate,
    which grows with the parcel, so the margin scales with the payload's drain: ``margin``
    itself without a parcel, 1.5 times it with 20 kg on cbd-demo (gcs/runner.py's docstring).
    """
    if margin <= 0:
        return profile
    scale = drain_rate(profile, payload_kg) / drain_rate(profile, 0.0)
    return dataclasses.replace(profile, reserve=min(profile.reserve + margin * scale, 0.95))


def measured_drain_factor(measured: float, planned: float) -> float:
    """Measured over planned flight drain so far (>= 1): the replanner's headwind model."""
    if planned <= 1e-6:
        return 1.0
    return max(1.0, measured / planned)


def replan_profile(profile: DroneProfile, margin: float, payload_kg: float,
                   factor: float) -> DroneProfile:
    """What a replan plans with: ``planning_profile``, and under a measured drain ``factor``
    beyond 2 % every SoC cost scaled by it (hops, each stop's landing and take-off, and the
    unpriced destination landing that the reserve margin covers), with 5 % to spare."""
    if factor <= 1.02:
        return planning_profile(profile, margin, payload_kg=payload_kg)
    k = factor * 1.05
    base = planning_profile(profile, margin * k, payload_kg=payload_kg)
    return dataclasses.replace(base, drain_per_s=base.drain_per_s * k,
                               stop_soc=base.stop_soc * k)


# ----------------------------------------------------------------------------- where it flies


def fly_target(graph: Any, node: str, clearance_m: float) -> tuple[float, float, float]:
    """Where the vehicle flies to over ``node``: its roof point lifted by the clearance."""
    a = graph.nodes[node]
    return float(a["x"]), float(a["y"]), float(a["z"]) + clearance_m


def hop_length(graph: Any, a: str, b: str) -> float:
    """The edge's length; straight 3D metres for a hop that is no edge (verify rejects it)."""
    if graph.has_edge(a, b):
        return float(graph[a][b]["length"])
    pa, pb = graph.nodes[a], graph.nodes[b]
    return math.dist((pa["x"], pa["y"], pa["z"]), (pb["x"], pb["y"], pb["z"]))


def pass_tolerance(graph: Any, options: RunnerOptions, speed_mps: float,
                   a: str, b: str, c: str) -> float:
    """How close to ``b``'s target the hop ``a -> b`` hands over to ``b -> c`` (metres).

    Waiting for arrival at every node flown past makes the vehicle brake to a stop and
    accelerate again there: a few seconds of drain per node that the energy model (L /
    speed per hop) does not price. Handing over ``pass_lead_s`` of cruise early (about
    the braking distance of a bounded-acceleration copter) lets it blend through at speed.
    The shortcut from the hand-over point towards ``c`` flies inside the triangle a-b-c,
    so it is bounded: by half of either hop (never skip one), and where a hop climbs into
    ``b`` or descends out of it, by the distance at which the shortcut would sink half the
    fly clearance below the flight line over ``b``'s roof.
    """
    if options.pass_tolerance_m is not None:
        return options.pass_tolerance_m
    pa, pb, pc = (graph.nodes[n] for n in (a, b, c))
    ab = math.hypot(pb["x"] - pa["x"], pb["y"] - pa["y"])
    bc = math.hypot(pc["x"] - pb["x"], pc["y"] - pb["y"])
    tol = min(options.pass_lead_s * speed_mps, 0.5 * ab, 0.5 * bc)
    sink = 0.5 * options.clearance_m  # the most the shortcut may sink over b's roof
    climb_in = float(pb["z"]) - float(pa["z"])  # rising into b: the shortcut starts low
    drop_out = float(pb["z"]) - float(pc["z"])  # falling out of b: the shortcut dives
    if climb_in > 0:
        tol = min(tol, sink * ab / climb_in)
    if drop_out > 0:
        tol = min(tol, sink * bc / drop_out)
    return max(tol, options.arrive_tolerance_m)


# ------------------------------------------------------------------------- what the plan predicts


@dataclass(slots=True)
class Timeline:
    """The plan's predicted time and SoC at each path index."""

    arrive_t: list[float]
    arrive_soc: list[float]  # after the hop in, before any stop cost
    depart_t: list[float]
    depart_soc: list[float]
    stop_at: dict[int, int]  # path index -> stop index

    def next_stop_index(self, idx: int, stops: int) -> int:
        """The index (in the plan's stops) of the first stop after path index ``idx``."""
        later = [k for i, k in self.stop_at.items() if i > idx]
        return min(later) if later else stops


def timeline(graph: Any, plan: Plan, req: Request, profile: DroneProfile) -> Timeline:
    """What ``plan`` predicts at each node of its path, priced by ``profile``."""
    n = len(plan.path)
    stop_at: dict[int, int] = {}
    k = 0
    for i, node in enumerate(plan.path[1:-1], start=1):
        if k < len(plan.stops) and plan.stops[k].node == node:
            stop_at[i] = k
            k += 1
    arrive_t = [plan.depart_s] * n
    arrive_soc = [req.soc] * n
    depart_t = [plan.depart_s] * n
    depart_soc = [req.soc] * n
    for i in range(1, n):
        length = hop_length(graph, plan.path[i - 1], plan.path[i])
        arrive_t[i] = depart_t[i - 1] + flight_time(profile, length)
        arrive_soc[i] = depart_soc[i - 1] - flight_soc(profile, length, req.payload_kg)
        depart_t[i], depart_soc[i] = arrive_t[i], arrive_soc[i]
        if i in stop_at:
            st = plan.stops[stop_at[i]]
            depart_t[i], depart_soc[i] = st.depart_s, st.soc_depart
    return Timeline(arrive_t, arrive_soc, depart_t, depart_soc, stop_at)


def busy_at(graph: Any, node: str, t: float) -> bool:
    """Whether ``node``'s pad is busy at mission time ``t``."""
    pad: Pad = graph.nodes[node].get("pad") or Pad()
    return any(b0 <= t < b1 for b0, b1 in pad.busy)


def busy_until(graph: Any, node: str, t: float) -> float:
    """When ``node``'s pad frees after mission time ``t``: the end of the run of busy windows
    (touching or overlapping) that holds ``t``; ``t`` itself when the pad is free then."""
    pad: Pad = graph.nodes[node].get("pad") or Pad()
    end = t
    windows = sorted(pad.busy)
    grew = True
    while grew:
        grew = False
        for b0, b1 in windows:
            if b0 <= end < b1:
                end, grew = b1, True
    return end


def conflicts(graph: Any, plan: Plan, idx: int, first_stop: int, *, shift: float) -> bool:
    """Whether a hop of ``plan`` from path index ``idx`` on left the network, or a stop from
    ``first_stop`` on (shifted by ``shift`` seconds) meets a pad's busy window."""
    rest = plan.path[idx:]
    if any(not graph.has_edge(a, b) for a, b in itertools.pairwise(rest)):
        return True
    for st in plan.stops[first_stop:]:
        pad: Pad = graph.nodes[st.node].get("pad") or Pad()
        lo, hi = st.arrive_s + shift, st.depart_s + shift
        if any(lo < b1 and b0 < hi for b0, b1 in pad.busy):
            return True
    return False


# ------------------------------------------------------------------------- reserve projections


@dataclass(frozen=True, slots=True)
class TurnBack:
    """Go back to the leg's start: going on would end at ``projected`` SoC, below reserve."""

    soc: float
    planned: float
    projected: float


def turn_back(
    profile: DroneProfile, nominal_drain: float, *, soc: float, planned: float,
    leg_soc0: float, covered_m: float, left_m: float, back_m: float,
) -> TurnBack | None:
    """A ``TurnBack`` when, at the drain per metre measured on this leg (``leg_soc0`` at its
    start, ``covered_m`` flown, ``left_m`` to go, ``back_m`` to its start), going on would
    end below the reserve and going back would not. Per metre, not per second: a hop steeper
    than the vehicle's climb or descent rate is flown slower than cruise."""
    nominal = nominal_drain / profile.speed_mps
    rate = max((leg_soc0 - soc) / covered_m, nominal)
    # The landing costs more under the same headwind that drains this leg faster.
    landing = profile.stop_soc * rate / nominal
    ahead = soc - rate * left_m - landing
    if ahead >= profile.reserve:
        return None
    behind = soc - rate * back_m - landing
    if behind > ahead and behind >= profile.reserve:
        return TurnBack(soc, planned, ahead)
    return None


def reserve_ahead(tl: Timeline, idx: int, *, planned: float, soc: float, stop_soc: float,
                  drain_factor: float) -> tuple[int, float] | None:
    """The next landing after path index ``idx`` (a stop, else the destination) and the SoC
    projected there, carrying today's deficit (``planned - soc``) and paying the landing at the
    drain measured so far; None when the vehicle lands here (a stop)."""
    if idx in tl.stop_at:
        return None  # landing here: the stop charges the deficit away (or replans on touchdown)
    j = min((i for i in tl.stop_at if i > idx), default=len(tl.arrive_soc) - 1)
    if j <= idx:
        return None
    return j, tl.arrive_soc[j] - (planned - soc) - stop_soc * drain_factor


# ------------------------------------------------------------------------- where to land instead


def free_pad_near(
    graph: Any, node: str, *, soc: float, profile: DroneProfile, reserve: float,
    payload_kg: float, destination: str, t: float,
) -> str | None:
    """The free pad joined to ``node`` best to land on at mission time ``t``: reachable above
    ``reserve`` at ``profile``'s drain, a charger first, then the nearest to the
    destination; None when there is none."""
    dest = graph.nodes[destination]
    best: tuple[bool, float, str] | None = None
    for m, data in graph[node].items():
        pad: Pad = graph.nodes[m].get("pad") or Pad()
        if busy_at(graph, m, t):
            continue
        need = flight_soc(profile, float(data["length"]), payload_kg)
        if soc - need - profile.stop_soc < reserve:
            continue
        a = graph.nodes[m]
        ahead = math.hypot(float(a["x"]) - float(dest["x"]), float(a["y"]) - float(dest["y"]))
        key = (not pad.charger, ahead, str(m))
        if best is None or key < best:
            best = key
    return None if best is None else best[2]


@dataclass(frozen=True, slots=True)
class BusyPadChoice:
    """What to do over a pad that is busy on arrival (``busy_pad_choice``).

    ``action``: ``hold`` (hover over it until ``until_s``, then land), ``divert`` (land on
    ``to`` instead) or ``land`` (neither is possible: land on it anyway). ``soc_after``: the
    SoC projected after that landing; ``hold_soc``: what holding would have left."""

    action: str
    node: str
    until_s: float
    to: str | None
    soc: float
    soc_after: float
    hold_soc: float
    reason: str


def busy_pad_choice(
    graph: Any, node: str, *, t: float, soc: float, profile: DroneProfile, reserve: float,
    payload_kg: float, destination: str, max_hold_s: float,
) -> BusyPadChoice:
    """Hold over ``node`` (busy at mission time ``t``) until it frees, or divert.

    Holding is priced as it flies: hovering drains at ``profile``'s drain with the parcel
    for every second until the pad frees (``busy_until``), and the landing costs
    ``stop_soc``; it is chosen when that leaves at least ``reserve`` and lasts at most
    ``max_hold_s``. Otherwise the best free pad joined to ``node`` in reach above
    ``reserve`` (``free_pad_near``) is landed on; with none, the drone lands on ``node``
    (reported: a conflict no choice avoids). ``profile``: the drain measured so far."""
    until = busy_until(graph, node, t)
    wait = max(until - t, 0.0)
    hold_soc = soc - wait * drain_rate(profile, payload_kg) - profile.stop_soc
    if wait <= max_hold_s and hold_soc >= reserve:
        return BusyPadChoice("hold", node, until, None, soc, hold_soc, hold_soc,
                             f"pad {node} is taken until {until:.1f} s: holding {wait:.1f} s "
                             f"over it leaves SoC {hold_soc:.3f}")
    why = (f"holding {wait:.0f} s would last over {max_hold_s:.0f} s" if wait > max_hold_s
           else f"holding {wait:.1f} s would leave SoC {hold_soc:.3f}, below the reserve "
           f"{reserve:.3f}")
    alt = free_pad_near(graph, node, soc=soc, profile=profile, reserve=reserve,
                        payload_kg=payload_kg, destination=destination, t=t)
    if alt is not None:
        need = flight_soc(profile, float(graph[node][alt]["length"]), payload_kg)
        after = soc - need - profile.stop_soc
        return BusyPadChoice("divert", node, until, alt, soc, after, hold_soc,
                             f"pad {node} is taken until {until:.1f} s and {why}: "
                             f"diverting to {alt}")
    return BusyPadChoice("land", node, until, None, soc, soc - profile.stop_soc, hold_soc,
                         f"pad {node} is taken until {until:.1f} s, {why} and no free pad "
                         "is in reach: landing on it")


def abort_landing(
    targets: Sequence[tuple[str, tuple[float, float, float]]], at: tuple[float, float, float],
    *, soc: float, profile: DroneProfile, reserve: float, payload_kg: float,
) -> tuple[str, bool]:
    """Where an abort lands: the nearest of ``targets`` (node, fly point) reachable from ``at``
    with ``reserve`` left, and True; else the horizontally nearest, and False."""
    best: tuple[float, str] | None = None
    for node, p in targets:
        d = math.dist(at, p)
        need = flight_soc(profile, d, payload_kg)
        if soc - need >= reserve and (best is None or d < best[0]):
            best = (d, node)
    if best is not None:
        return best[1], True
    node = min(targets, key=lambda np: math.dist(at[:2], np[1][:2]))[0]
    return node, False
