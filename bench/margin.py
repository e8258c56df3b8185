"""What reserve margin ``skyway fly`` needs: planned against flown SoC over seeded deliveries.

``skyway fly`` plans to ``reserve + reserve_margin`` (gcs/runner.py, ``planning_profile``)
because the energy model leaves out the source take-off and the destination landing. This
script measures how much that margin must be: a fixed, seeded set of Sydney deliveries (drone
cbd-demo, the default planner), chosen by planning so that it spans 0, 1, 2 and 3+ charging
stops, each re-planned and flown by the ``MissionRunner`` on the in-process ``sim`` vehicle at
every margin asked for. Per delivery it reports planned and flown SoC at the destination, the
lowest SoC flown minus the reserve, the runner's replans and turn-backs, and whether it was
delivered; per margin the worst of those, and how many requests are feasible at all (a bigger
margin makes some infeasible; counted over a larger planning-only sample too). It then splits
the plan-flight gap into its parts (take-off, landing, hops from or to rest, hops flown
through) and prints the smallest margin that kept every flight above the reserve with no
replan.

Time. The flights run on gcs.simtime's virtual-time loop, whose clock is vehicle time, shared
by the sim and the runner: each flight is the same sequence of steps at any speed, as fast as
the CPU allows, and two runs agree exactly (``--repeat`` checks it; ``--real N`` flies the last
N deliveries on the ordinary loop at ``--speedup`` to compare). Work handed to a thread (the
runner's replans) takes a fixed ``gcs.simtime.THREAD_COST_S`` of vehicle time.

The sim's battery failsafe (land below the reserve) is off by default, so that a flight that
would dip below the reserve shows by how much instead of ending early; ``--failsafe`` keeps it.
``--steep N`` flies plans with a hop steeper than ``STEEP`` instead; ``--mavlink N`` flies N
of the deliveries on the loopback MAVLink simulator too (UDP, real time, slower).

Findings (2026-12-13, 25x, seeds 7 and 11, 96 deliveries, flat margins): the plan-flight gap
is all flight time the model does not price, so it is a number of seconds times the payload's
drain rate. Take-off climb 1.0 s, landing 2.7 s, accelerating from rest about 0.5 s, braking to
rest about 1.5 s, a node flown past -0.9 to +2.0 s (turns). A stop costs about 5.8 s against
``stop_soc``'s 5.45 s at 0 kg (and 0.047 does not grow with payload); a segment into the
destination falls 5.4 to 8.6 s short of the plan (0.047 to 0.074 SoC at 0 kg, up to 0.111 at
20 kg). A flat 0.1 left 1 delivery of 96 (20 kg) 0.002 below the reserve; 0.125 kept all above
it by 0.012 or more, with no replan; below 0.1 the runner's own reserve projections replan. The
runner now scales the margin with the payload's drain (``planning_profile``; ``--flat`` plans
without it). Hops steeper than ``VERTICAL_MOVE_UZ`` are flown at the climb or descent rate and
cost tens of seconds more: no margin covers that (``--steep N``).

Run: ``.venv/bin/python bench/margin.py [--margins 0,0.05,0.075,0.1,0.125] [--per-bucket 8]
[--hover 0.125] [--repeat 3] [--real 2] [--steep 12] [--json FILE]`` (2 to 3 minutes, one
core).
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import itertools
import json
import math
import random
import statistics
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from gcs.cmd_fly import default_planner, vehicle_options
from gcs.runner import (
    Deviation,
    Event,
    LegStarted,
    MissionRunner,
    RunnerOptions,
    StopReached,
    planning_profile,
)
from gcs.simtime import run_virtual
from links.open import open_vehicle
from links.vehicle import LandedState
from maps.load import load_map
from maps.network import build_network
from planners.energy import (
    DEFAULT_PROFILE,
    DroneProfile,
    drain_rate,
    flight_soc,
    load_profile,
)
from planners.plan import Plan, Request
from planners.registry import make_planner

MARGINS = (0.0, 0.05, 0.075, 0.1, 0.125)
PAYLOADS = (0.0, 0.0, 5.0, 10.0, 20.0)  # kg; drawn per candidate request
SOCS = (1.0, 1.0, 1.0, 0.7, 0.5)  # SoC at departure; drawn per candidate request
BUCKETS = ("0", "1", "2", "3+")
# Plans with a hop steeper than this (|dz| / L) are reported apart: the sim flies moves steeper
# than links.kinematics.VERTICAL_MOVE_UZ (0.9) at its climb or descent rate, and a hop just
# under it can tip over mid-flight (see the module docstring).
STEEP = 0.85

# ------------------------------------------------------------------------------ the deliveries


def bucket(stops: int) -> str:
    """The stop-count bucket of a plan: 0, 1, 2 or 3+."""
    return "3+" if stops >= 3 else str(stops)


def select_deliveries(
    graph: Any, profile: DroneProfile, *, seed: int, per_bucket: int, tries: int = 20000,
) -> list[Request]:
    """Seeded random requests, ``per_bucket`` of each stop-count bucket as planned at margin 0.

    Candidates draw a source and destination, a payload and a departure SoC; each is planned
    with the default planner at ``reserve`` (margin 0, the most permissive), so the set holds
    requests that a larger margin makes infeasible. Deterministic for a seed.
    """
    rng = random.Random(seed)
    nodes = sorted(graph.nodes)
    planner = make_planner(default_planner(), graph, planning_profile(profile, 0.0))
    chosen: dict[str, list[Request]] = {b: [] for b in BUCKETS}
    seen: set[tuple[str, str]] = set()
    for _ in range(tries):
        src, dst = rng.sample(nodes, 2)
        req = Request(src, dst, payload_kg=rng.choice(PAYLOADS), soc=rng.choice(SOCS))
        if (src, dst) in seen:
            continue
        plan = planner.plan(req)
        if not isinstance(plan, Plan):
            continue
        b = bucket(len(plan.stops))
        if len(chosen[b]) < per_bucket:
            chosen[b].append(req)
            seen.add((src, dst))
        if all(len(v) >= per_bucket for v in chosen.values()):
            break
    missing = [b for b in BUCKETS if len(chosen[b]) < per_bucket]
    if missing:
        msg = f"only {[len(chosen[b]) for b in BUCKETS]} requests found for buckets {BUCKETS}"
        raise RuntimeError(msg)
    return [r for b in BUCKETS for r in chosen[b]]


def steepest_hop(graph: Any, path: Sequence[str]) -> float:
    """The largest vertical share |dz| / L of a hop on ``path`` (the sim caps climb and descent
    rates on moves steeper than ``links.kinematics.VERTICAL_MOVE_UZ``)."""
    return max((abs(float(graph.nodes[a]["z"]) - float(graph.nodes[b]["z"]))
                / float(graph[a][b]["length"]) for a, b in itertools.pairwise(path)),
               default=0.0)


def select_steep(
    graph: Any, profile: DroneProfile, *, seed: int, n: int, above: float = STEEP,
    tries: int = 20000,
) -> list[Request]:
    """Seeded requests whose plan at margin 0 flies a hop with vertical share over ``above``."""
    rng = random.Random(seed + 2)
    nodes = sorted(graph.nodes)
    planner = make_planner(default_planner(), graph, planning_profile(profile, 0.0))
    out: list[Request] = []
    for _ in range(tries):
        src, dst = rng.sample(nodes, 2)
        req = Request(src, dst, payload_kg=rng.choice(PAYLOADS), soc=rng.choice(SOCS))
        plan = planner.plan(req)
        if isinstance(plan, Plan) and steepest_hop(graph, plan.path) > above:
            out.append(req)
            if len(out) >= n:
                break
    return out


def feasible_share(
    graph: Any, profile: DroneProfile, margins: Sequence[float], *, seed: int, n: int,
) -> dict[float, int]:
    """How many of ``n`` seeded requests (the same draw as the flights) are feasible per margin."""
    rng = random.Random(seed + 1)
    nodes = sorted(graph.nodes)
    reqs = []
    for _ in range(n):
        src, dst = rng.sample(nodes, 2)
        reqs.append(Request(src, dst, payload_kg=rng.choice(PAYLOADS), soc=rng.choice(SOCS)))
    out = {}
    for m in margins:
        planner = make_planner(default_planner(), graph, planning_profile(profile, m))
        out[m] = sum(isinstance(planner.plan(r), Plan) for r in reqs)
    return out


# ----------------------------------------------------------------------------------- a flight


@dataclass(slots=True)
class Sample:
    """One telemetry sample: simulated time, landed state, SoC, horizontal speed."""

    t: float
    landed: LandedState
    soc: float
    speed: float


@dataclass(slots=True)
class Flight:
    """One delivery flown at one margin, and its plan-flight gap split into phases."""

    request: Request
    margin: float
    policy: str
    feasible: bool
    planned_stops: int = 0
    flown_stops: int = 0
    delivered: bool = False
    outcome: str = "infeasible"
    reason: str = ""
    planned_dest_soc: float = math.nan
    flown_dest_soc: float = math.nan
    min_soc: float = math.nan
    min_less_reserve: float = math.nan
    replans: int = 0
    turn_backs: int = 0
    steepest: float = 0.0  # the plan's steepest hop, |dz| / L
    planned_s: float = math.nan
    flown_s: float = math.nan
    wall_s: float = 0.0
    takeoffs: list[float] = field(default_factory=list)  # SoC each take-off climb cost
    landings: list[float] = field(default_factory=list)  # SoC each landing cost
    hops: list[tuple[str, float]] = field(default_factory=list)  # (class, flown - model SoC)
    segments: list[tuple[str, float]] = field(default_factory=list)  # (kind, shortfall)
    charge_short: list[float] = field(default_factory=list)  # planned - flown SoC at lift-off

    def row(self) -> dict[str, Any]:
        """The flight as a JSON record."""
        out = dataclasses.asdict(self)
        out["request"] = dataclasses.asdict(self.request)
        return out


async def _sample(vehicle: Any, out: list[Sample], period: float) -> None:
    """Record the vehicle's telemetry every ``period`` (loop seconds: half a sim tick)."""
    last_t = -math.inf
    while True:
        tel = vehicle.telemetry
        if tel is not None and tel.time_s != last_t:
            last_t = tel.time_s
            out.append(Sample(tel.time_s, tel.landed, tel.soc, tel.speed_mps))
        await asyncio.sleep(period)


async def fly(
    graph: Any, profile: DroneProfile, req: Request, plan: Plan, *, margin: float,
    speedup: float, policy: str = "land", failsafe: bool = False, virtual: bool = True,
    link: str = "sim",
) -> Flight:
    """Fly ``plan`` with the runner on a fresh ``sim`` vehicle (or, ``link="mavlink"``, the
    loopback MAVLink simulator over UDP on 127.0.0.1, in real time at ``speedup``) and
    measure it."""
    # On the virtual loop the loop's clock is vehicle time (gcs.simtime): the sim at 1x of it.
    sim_speedup = 1.0 if virtual and link == "sim" else speedup
    opts = vehicle_options(graph, profile, req.source, soc=req.soc, speedup=sim_speedup)
    mavsim: Any = None
    if link == "mavlink":
        from links.mavsim import MavSim

        mavsim = MavSim("udpin:127.0.0.1:0", profile=profile, pads=opts.pads,
                        origin=opts.origin, start=opts.start, soc=req.soc, speedup=speedup,
                        ready_after_s=1.0)
        mavsim.params["SIM_PAYLOAD_KG"] = req.payload_kg
        if not failsafe:
            mavsim.params["SIM_FS_SOC"] = 0.0
        mavsim.start()
        vehicle: Any = open_vehicle(mavsim.url, opts)
        try:
            await vehicle.connect(timeout_s=20)
        except BaseException:
            mavsim.stop()
            raise
    else:
        vehicle = open_vehicle("sim", opts)
        vehicle.payload_kg = req.payload_kg
        if not failsafe:
            vehicle.failsafe_soc = 0.0
        await vehicle.connect()
    options = RunnerOptions(reserve_margin=margin, roof_landing=policy)
    runner = MissionRunner(vehicle, graph, profile, plan, req, planner=default_planner(),
                           options=options)
    events: list[Event] = []
    runner.subscribe(lambda ev: events.append(ev) if not _is_progress(ev) else None)
    tel0 = vehicle.telemetry
    samples = [Sample(tel0.time_s, tel0.landed, tel0.soc, tel0.speed_mps)]
    sampler = asyncio.create_task(_sample(vehicle, samples, 0.05))
    w0 = time.monotonic()
    try:
        res = await runner.run()
    finally:
        sampler.cancel()
        await asyncio.gather(sampler, return_exceptions=True)
        await vehicle.close()
        if mavsim is not None:
            mavsim.stop()
    tel = vehicle.telemetry
    if tel is not None:
        samples.append(Sample(tel.time_s, tel.landed, tel.soc, tel.speed_mps))
    flight = Flight(
        request=req, margin=margin, policy=policy, feasible=True, planned_stops=len(plan.stops),
        flown_stops=len(res.stops), delivered=res.delivered, outcome=res.outcome,
        reason=res.reason, planned_dest_soc=planned_destination_soc(graph, profile, req, plan),
        flown_dest_soc=res.soc, replans=res.replans,
        turn_backs=sum(isinstance(e, Deviation) and e.reason.startswith("turning back")
                       for e in events),
        steepest=steepest_hop(graph, plan.path),
        planned_s=plan.arrive_s - plan.depart_s, flown_s=res.flown_s,
        wall_s=time.monotonic() - w0,
    )
    flight.min_soc = min([res.min_soc, *(s.soc for s in samples)])
    flight.min_less_reserve = flight.min_soc - profile.reserve
    if res.delivered and res.replans == 0:
        flight.charge_short = [p.soc_depart - f.soc_depart
                               for p, f in zip(plan.stops, res.stops, strict=True)]
    if res.delivered and res.replans == 0 and policy == "land":
        decompose(flight, graph, profile, plan, events, samples)
    return flight


def _is_progress(ev: Event) -> bool:
    return ev.kind in ("progress", "charging")


def planned_destination_soc(graph: Any, profile: DroneProfile, req: Request, plan: Plan) -> float:
    """The plan's SoC at the end of its last hop (the model prices no landing there)."""
    start = plan.path.index(plan.stops[-1].node) if plan.stops else 0
    soc = plan.stops[-1].soc_depart if plan.stops else req.soc
    length = sum(float(graph[a][b]["length"]) for a, b in itertools.pairwise(plan.path[start:]))
    return soc - flight_soc(profile, length, req.payload_kg)


def _soc_at(samples: Sequence[Sample], t: float) -> float:
    """The SoC sampled last at or before ``t``."""
    best = samples[0].soc
    for s in samples:
        if s.t > t + 1e-9:
            break
        best = s.soc
    return best


def decompose(
    flight: Flight, graph: Any, profile: DroneProfile, plan: Plan, events: Sequence[Event],
    samples: Sequence[Sample],
) -> None:
    """Split a flight flown as planned into take-offs, landings, hops and segment shortfalls.

    Phases come from the landed state: a take-off is ground -> the hover at the clearance where
    the runner starts the next leg (its ``LegStarted``), a landing is the ``LANDING`` state ->
    ground. A hop is one ``LegStarted`` to the next (or to the landing that follows); its error
    is its SoC minus the model's L / speed drain, classed by whether it starts from rest (after
    a take-off) and ends at rest (before a landing). A segment runs from one lift-off to the
    next touchdown; its shortfall is flown SoC minus what the plan priced (its hops, plus
    ``stop_soc`` when it ends at a stop): the margin the reserve needs at its end.
    """
    pay = flight.request.payload_kg
    legs = [e for e in events if isinstance(e, LegStarted)]
    stops = {e.node for e in events if isinstance(e, StopReached)}
    # Phase boundaries from the samples: (kind, t, soc) for landing and take-off state changes.
    changes: list[tuple[LandedState, float, float]] = []
    prev: LandedState | None = None
    for s in samples:
        if s.landed != prev:
            changes.append((s.landed, s.t, s.soc))
            prev = s.landed
    lift_offs = [(t, soc) for k, t, soc in changes if k is LandedState.TAKEOFF]
    landing_starts = [(t, soc) for k, t, soc in changes if k is LandedState.LANDING]
    touchdowns = [(t, soc) for k, t, soc in changes if k is LandedState.ON_GROUND][1:]
    if len(lift_offs) != len(touchdowns) or len(lift_offs) != len(plan.stops) + 1:
        return  # not flown as planned (a replan's landing, a turn-back): no phases to match
    # Ground SoC just before each lift-off (the charged-to SoC at stops, the request's at source).
    pre_lift = [_soc_at(samples, t - 1e-6) for t, _ in lift_offs]
    # Take-off climbs: pre-lift SoC -> the LegStarted that follows.
    by_time = sorted(legs, key=lambda e: e.t)
    rest_starts: set[int] = set()
    for (t, _), soc0 in zip(lift_offs, pre_lift, strict=False):
        nxt = next((i for i, e in enumerate(by_time) if e.t >= t - 1e-9), None)
        if nxt is None:
            continue
        rest_starts.add(nxt)
        flight.takeoffs.append(soc0 - by_time[nxt].soc)
    for (t0, s0), (t1, s1) in zip(landing_starts, touchdowns, strict=False):
        if t1 >= t0:
            flight.landings.append(s0 - s1)
    # Hops.
    for i, e in enumerate(by_time):
        model = flight_soc(profile, e.length_m, pay)
        ends_at_rest = e.to in stops or e.to == plan.destination
        if ends_at_rest:
            land_t = next((t for t, _ in landing_starts if t >= e.t), None)
            if land_t is None:
                continue
            end_soc = _soc_at(samples, land_t)
        elif i + 1 < len(by_time):
            end_soc = by_time[i + 1].soc
        else:
            continue
        cls = ("rest" if i in rest_starts else "pass") + "->" + ("rest" if ends_at_rest
                                                                else "pass")
        flight.hops.append((cls, (e.soc - end_soc) - model))
    # Segments: lift-off to touchdown, against the plan's price.
    path = plan.path
    rests = [0] + [path.index(st.node) for st in plan.stops] + [len(path) - 1]
    for k, ((a, b), soc0) in enumerate(zip(itertools.pairwise(rests), pre_lift, strict=False)):
        if k >= len(touchdowns):
            break
        model = sum(flight_soc(profile, float(graph[u][v]["length"]), pay)
                    for u, v in itertools.pairwise(path[a:b + 1]))
        last = b == len(path) - 1
        if not last:
            model += profile.stop_soc
        kind = ("source" if k == 0 else "stop") + "->" + ("destination" if last else "stop")
        flight.segments.append((kind, (soc0 - touchdowns[k][1]) - model))


def plan_and_fly(
    graph: Any, profile: DroneProfile, req: Request, *, margin: float, speedup: float,
    policy: str = "land", failsafe: bool = False, virtual: bool = True, link: str = "sim",
    flat: bool = False,
) -> Flight:
    """Plan ``req`` as ``skyway fly`` would at ``margin`` and fly it (sequentially); ``flat``
    plans it without scaling the margin by the payload's drain."""
    planner = make_planner(default_planner(), graph, planning_profile(
        profile, margin, payload_kg=0.0 if flat else req.payload_kg))
    plan = planner.plan(req)
    if not isinstance(plan, Plan):
        return Flight(request=req, margin=margin, policy=policy, feasible=False,
                      reason=str(getattr(plan, "reason", "")))
    virtual = virtual and link == "sim"
    coro = fly(graph, profile, req, plan, margin=margin, speedup=speedup, policy=policy,
               failsafe=failsafe, virtual=virtual, link=link)
    if virtual:
        result: Flight = run_virtual(coro)
        return result
    return asyncio.run(coro)


# ---------------------------------------------------------------------------------- reporting


def _f(v: float, width: int = 7, prec: int = 3) -> str:
    return f"{v:{width}.{prec}f}" if not math.isnan(v) else " " * (width - 3) + "n/a"


def print_flights(flights: Iterable[Flight]) -> None:
    """One line per delivery."""
    print(f"{'margin':>6} {'policy':<6} {'delivery':<26} {'kg':>4} {'soc0':>5} {'stops':>5} "
          f"{'dest plan':>9} {'flown':>7} {'min-res':>7} {'replan':>6} {'turn':>4} "
          f"{'steep':>5} {'plan s':>6} {'flown s':>7} outcome")
    for f in flights:
        r = f.request
        name = f"{r.source}->{r.destination}"[:26]
        stops = f"{f.planned_stops}/{f.flown_stops}" if f.feasible else "-"
        print(f"{f.margin:6.3f} {f.policy:<6} {name:<26} {r.payload_kg:4.0f} {r.soc:5.2f} "
              f"{stops:>5} {_f(f.planned_dest_soc, 9)} {_f(f.flown_dest_soc)} "
              f"{_f(f.min_less_reserve)} {f.replans:6d} {f.turn_backs:4d} {f.steepest:5.2f} "
              f"{_f(f.planned_s, 6, 0)} {_f(f.flown_s, 7, 0)} "
              f"{f.outcome if f.feasible else 'infeasible'}")


def summarise(flights: Sequence[Flight]) -> dict[str, Any]:
    """Per-margin figures over ``flights`` (all at one margin and policy)."""
    flown = [f for f in flights if f.feasible]
    gaps = [f.flown_dest_soc - f.planned_dest_soc for f in flown
            if f.delivered and f.replans == 0]
    return {
        "requests": len(flights),
        "feasible": len(flown),
        "delivered": sum(f.delivered for f in flown),
        "worst_min_less_reserve": min((f.min_less_reserve for f in flown), default=math.nan),
        "below_reserve": sum(f.min_less_reserve < 0 for f in flown),
        "replans": sum(f.replans for f in flown),
        "replanned_deliveries": sum(f.replans > 0 for f in flown),
        "turn_backs": sum(f.turn_backs for f in flown),
        "worst_dest_gap": min(gaps, default=math.nan),
        "mean_dest_gap": statistics.fmean(gaps) if gaps else math.nan,
        # The same three without the plans that fly a hop steeper than STEEP.
        "steep": sum(f.steepest > STEEP for f in flown),
        "mild_worst_min_less_reserve": min((f.min_less_reserve for f in flown
                                            if f.steepest <= STEEP), default=math.nan),
        "mild_below_reserve": sum(f.min_less_reserve < 0 for f in flown if f.steepest <= STEEP),
        "mild_replans": sum(f.replans + f.turn_backs for f in flown if f.steepest <= STEEP),
    }


def print_summary(rows: Sequence[tuple[float, str, dict[str, Any], int | None]]) -> None:
    """The per-margin table."""
    print(f"{'margin':>6} {'policy':<6} {'feasible':>8} {'sample':>9} {'delivered':>9} "
          f"{'worst min-res':>13} {'<reserve':>8} {'replans':>7} {'turn':>4} "
          f"{'dest gap worst':>14} {'mean':>7} | {'steep':>5} {'mild: worst':>11} "
          f"{'<reserve':>8} {'replans':>7}")
    for m, policy, s, share in rows:
        sample = f"{share}" if share is not None else "-"
        print(f"{m:6.3f} {policy:<6} {s['feasible']:>4}/{s['requests']:<3} {sample:>9} "
              f"{s['delivered']:>9} {_f(s['worst_min_less_reserve'], 13)} "
              f"{s['below_reserve']:>8} {s['replans']:>7} {s['turn_backs']:>4} "
              f"{_f(s['worst_dest_gap'], 14)} {_f(s['mean_dest_gap'])} | {s['steep']:>5} "
              f"{_f(s['mild_worst_min_less_reserve'], 11)} {s['mild_below_reserve']:>8} "
              f"{s['mild_replans']:>7}")
    print(f"(mild: without the plans that fly a hop steeper than {STEEP}, |dz| / L)")


def _stats(v: Sequence[float]) -> str:
    if not v:
        return "n/a"
    return (f"mean {statistics.fmean(v):+.4f}  min {min(v):+.4f}  max {max(v):+.4f}  "
            f"(n={len(v)})")


def print_decomposition(
    flights: Sequence[Flight], profile: DroneProfile, *, seconds: bool = False,
) -> dict[str, Any]:
    """The plan-flight gap by phase, over every flight flown as planned.

    ``seconds``: each SoC figure divided by the flight's drain rate (its payload's), i.e. the
    seconds of flight it is worth; those do not depend on the payload.
    """

    def unit(f: Flight) -> float:
        return drain_rate(profile, f.request.payload_kg) if seconds else 1.0

    take = [x / unit(f) for f in flights for x in f.takeoffs]
    land = [x / unit(f) for f in flights for x in f.landings]
    hops: dict[str, list[float]] = {}
    for f in flights:
        for cls, err in f.hops:
            hops.setdefault(cls, []).append(err / unit(f))
    segs: dict[str, list[float]] = {}
    for f in flights:
        for kind, short in f.segments:
            segs.setdefault(kind, []).append(short / unit(f))
    what = "seconds of flight" if seconds else "SoC"
    print(f"decomposition over {sum(bool(f.segments) for f in flights)} flights flown as "
          f"planned ({what}; model: hops L/speed, stop_soc {profile.stop_soc} per stop)")
    charged = [x / unit(f) for f in flights for x in f.charge_short]
    print(f"  charged short of soc_depart            {_stats(charged)}")
    print(f"  take-off climb (ground -> clearance)   {_stats(take)}")
    print(f"  landing (clearance -> ground)          {_stats(land)}")
    for cls in sorted(hops):
        print(f"  hop error {cls:<10} (flown - L/v) {_stats(hops[cls])}")
    for kind in sorted(segs):
        print(f"  segment {kind:<19} shortfall {_stats(segs[kind])}")
    return {"takeoff": take, "landing": land, "hops": hops, "segments": segs,
            "charge_short": charged}


# --------------------------------------------------------------------------------------- main


def _margins(text: str) -> tuple[float, ...]:
    return tuple(float(x) for x in text.split(",") if x.strip())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--margins", type=_margins, default=MARGINS)
    ap.add_argument("--per-bucket", type=int, default=8, help="deliveries per stop bucket")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--speedup", type=float, default=25.0)
    ap.add_argument("--hover", type=float, default=None, metavar="MARGIN",
                    help="also fly the hover roof-landing policy at this margin")
    ap.add_argument("--repeat", type=int, default=3,
                    help="fly the first N deliveries twice and compare (determinism)")
    ap.add_argument("--real", type=int, default=0,
                    help="fly the first N deliveries on the ordinary (wall-clock) loop too")
    ap.add_argument("--sample", type=int, default=1000,
                    help="planning-only requests for the feasibility count")
    ap.add_argument("--failsafe", action="store_true", help="keep the sim's battery failsafe")
    ap.add_argument("--steep", type=int, default=0, metavar="N",
                    help="fly N seeded requests whose plan has a hop steeper than 0.85 "
                         "(vertical share) instead of the stop buckets")
    ap.add_argument("--mavlink", type=int, default=0, metavar="N",
                    help="also fly N of the deliveries (spread over the buckets) on the "
                         "loopback MAVLink simulator, in real time at --mavlink-speedup")
    ap.add_argument("--mavlink-speedup", type=float, default=20.0)
    ap.add_argument("--flat", action="store_true",
                    help="plan the first time with the margin as given, not scaled by the "
                         "payload's drain as the runner does (its replans still scale it)")
    ap.add_argument("--quiet", action="store_true", help="no per-delivery lines")
    ap.add_argument("--json", type=Path, default=None, help="write every flight here")
    args = ap.parse_args()

    w0 = time.monotonic()
    city = load_map("sydney-cbd")
    profile = load_profile(city.drone or DEFAULT_PROFILE)
    graph = build_network(city, width_m=profile.width_m, max_range_m=city.max_range_m)
    if args.steep:
        reqs = select_steep(graph, profile, seed=args.seed, n=args.steep)
    else:
        reqs = select_deliveries(graph, profile, seed=args.seed, per_bucket=args.per_bucket)
    share = feasible_share(graph, profile, args.margins, seed=args.seed, n=args.sample)
    print(f"drone {profile.name}: reserve {profile.reserve}, stop_soc {profile.stop_soc}, "
          f"drain {profile.drain_per_s:.5f}/s; planner {default_planner()}; speedup "
          f"{args.speedup}; {len(reqs)} deliveries (seed {args.seed}); sim failsafe "
          f"{'on' if args.failsafe else 'off'}"
          + ("; first plans with flat margins" if args.flat else
             "; margins scaled by the payload's drain"))
    run = flight_runner(profile, graph, args)

    if args.repeat:
        worst = 0.0
        for req in reqs[-args.repeat:]:
            a = run(req, args.margins[-1], "land", True)
            b = run(req, args.margins[-1], "land", True)
            worst = max(worst, abs(a.flown_dest_soc - b.flown_dest_soc),
                        abs(a.min_soc - b.min_soc), abs(a.flown_s - b.flown_s))
        print(f"determinism: {args.repeat} deliveries flown twice, largest difference "
              f"(dest SoC, min SoC, flown s) {worst:.3g}")
    if args.real:
        diffs = []
        for req in reqs[-args.real:]:
            a = run(req, args.margins[-1], "land", True)
            b = run(req, args.margins[-1], "land", False)
            diffs.append((b.flown_dest_soc - a.flown_dest_soc, b.min_soc - a.min_soc,
                          b.flown_s - a.flown_s, b.wall_s))
        for d in diffs:
            print(f"wall-clock loop - virtual: dest SoC {d[0]:+.4f}, min SoC {d[1]:+.4f}, "
                  f"flown {d[2]:+.2f} s ({d[3]:.1f} wall s)")

    all_flights: list[Flight] = []
    rows: list[tuple[float, str, dict[str, Any], int | None]] = []
    for m in args.margins:
        flights = [run(req, m, "land", True) for req in reqs]
        all_flights += flights
        if not args.quiet:
            print_flights(flights)
        rows.append((m, "land", summarise(flights), share[m]))
    if args.hover is not None:
        flights = [run(req, args.hover, "hover", True) for req in reqs]
        all_flights += flights
        if not args.quiet:
            print_flights(flights)
        rows.append((args.hover, "hover", summarise(flights), None))
    if args.mavlink:
        step = max(len(reqs) // args.mavlink, 1)
        some = reqs[::step][:args.mavlink]
        for m in args.margins:
            flights = [plan_and_fly(graph, profile, req, margin=m, speedup=args.mavlink_speedup,
                                    failsafe=args.failsafe, link="mavlink") for req in some]
            for f in flights:
                f.policy = "mavlnk"
            all_flights += flights
            if not args.quiet:
                print_flights(flights)
            rows.append((m, "mavlnk", summarise(flights), None))
    print(f"feasible: of the {len(reqs)} deliveries; sample: of {args.sample} seeded requests "
          "(planning only)")
    print_summary(rows)
    land_flights = [f for f in all_flights if f.policy == "land"]
    parts = print_decomposition(land_flights, profile)
    print_decomposition(land_flights, profile, seconds=True)
    ok = [m for m, policy, s, _ in rows if policy == "land" and s["below_reserve"] == 0
          and s["replans"] == 0 and s["turn_backs"] == 0]
    ok_mild = [m for m, policy, s, _ in rows if policy == "land"
               and s["mild_below_reserve"] == 0 and s["mild_replans"] == 0]
    print(f"smallest margin with no flight below the reserve and no replan: "
          f"{min(ok) if ok else 'none of ' + str(args.margins)}; without plans steeper than "
          f"{STEEP}: {min(ok_mild) if ok_mild else 'none'}")
    need = max((x for f in land_flights for _, x in f.segments), default=math.nan)
    mild = max((x for f in land_flights if f.steepest <= STEEP for _, x in f.segments),
               default=math.nan)
    print(f"largest segment shortfall (the margin the reserve needs at a tight end): "
          f"{need:.4f}; on plans with no hop steeper than {STEEP}: {mild:.4f}")
    print(f"wall seconds: {time.monotonic() - w0:.1f}")
    if args.json is not None:
        args.json.write_text(json.dumps({
            "flights": [f.row() for f in all_flights],
            "summary": [{"margin": m, "policy": p, **s, "sample_feasible": sh}
                        for m, p, s, sh in rows],
            "decomposition": parts,
        }, indent=1, default=str))


def flight_runner(
    profile: DroneProfile, graph: Any, args: argparse.Namespace,
) -> Callable[[Request, float, str, bool], Flight]:
    """``run(req, margin, policy, virtual)`` with this invocation's options."""

    def run(req: Request, margin: float, policy: str, virtual: bool) -> Flight:
        return plan_and_fly(graph, profile, req, margin=margin, speedup=args.speedup,
                            policy=policy, failsafe=args.failsafe, virtual=virtual,
                            flat=args.flat)

    return run


if __name__ == "__main__":
    main()
