"""The loopback MAVLink simulator's honest speed limit.

The simulator runs over real sockets on the wall clock and cannot share the runner's clock:
the faster it runs, the more vehicle time passes between a telemetry sample and the runner's
reaction. This flies the same Sydney delivery (the first seeded request whose plan has a
charging stop) through ``MavSim`` and the MAVLink client at increasing speedups and compares
each flight with the one at the lowest speedup: the same stops, and SoC at every stop and at
the destination within 0.01. The limit is the highest speedup up to which every flight
matched; ``links.mavsim.MAX_SPEEDUP`` should not be above it.

Run: ``.venv/bin/python bench/mavsim_speed.py [--speedups 5,10,20,...] [--repeat N]``
(a few minutes: the reference flight runs at 5x). Prints one row per flight, then the limit.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import random
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import links.mavsim as mavsim_module
from gcs.cmd_fly import default_planner, vehicle_options
from gcs.runner import MissionRunner, RunnerOptions, planning_profile
from gcs.simtime import LinkLag
from links.mavsim import MavSim
from links.open import open_vehicle
from maps.load import load_map
from maps.network import build_network
from planners.energy import DEFAULT_PROFILE, DroneProfile, load_profile
from planners.plan import Plan, Request
from planners.registry import make_planner

SOC_TOL = 0.01
MARGIN = 0.05


@dataclass(frozen=True, slots=True)
class Outcome:
    """What a flight delivered: stops (node, SoC on arrival), SoC at the destination."""

    speedup: float
    delivered: bool
    stops: tuple[tuple[str, float], ...]
    dest_soc: float
    wall_s: float
    reason: str = ""
    lag: dict[str, Any] | None = None  # the flight's link_lag record (vehicle seconds)

    def lag_text(self) -> str:
        """p95 / max link lag, vehicle seconds."""
        lag = self.lag or {}
        return f"{lag.get('p95_s', 0.0):.2f}/{lag.get('max_s', 0.0):.2f}"

    def gap(self, ref: Outcome) -> float | None:
        """Worst SoC difference from ``ref``; None when the stops differ."""
        if not (self.delivered and ref.delivered) or [n for n, _ in self.stops] != [
                n for n, _ in ref.stops]:
            return None
        gaps = [abs(a - b) for (_, a), (_, b) in zip(self.stops, ref.stops, strict=True)]
        return max([*gaps, abs(self.dest_soc - ref.dest_soc)])


def pick_request(graph: Any, profile: DroneProfile, seed: int) -> tuple[Request, Plan]:
    """The first seeded request whose plan has one or two charging stops."""
    planner = make_planner(default_planner(), graph, planning_profile(profile, MARGIN))
    nodes = sorted(graph.nodes)
    rng = random.Random(seed)
    for _ in range(2000):
        a, b = rng.sample(nodes, 2)
        req = Request(source=a, destination=b)
        plan = planner.plan(req)
        if isinstance(plan, Plan) and 1 <= len(plan.stops) <= 2:
            return req, plan
    msg = "no request with a charging stop"
    raise SystemExit(msg)


def fly(graph: Any, profile: DroneProfile, req: Request, plan: Plan, speedup: float) -> Outcome:
    """Fly ``plan`` through a fresh simulator at ``speedup`` and the MAVLink client."""
    opts = vehicle_options(graph, profile, req.source, speedup=speedup)
    sim = MavSim("udpin:127.0.0.1:0", profile=profile, pads=opts.pads, origin=opts.origin,
                 start=opts.start, speedup=speedup, ready_after_s=1.0).start()

    async def go() -> Any:
        vehicle = open_vehicle(sim.url, opts)
        await vehicle.connect(timeout_s=30)
        try:
            runner = MissionRunner(vehicle, graph, profile, plan, req, planner=default_planner(),
                                   options=RunnerOptions(reserve_margin=MARGIN))
            runner.subscribe(lambda _ev: lag.sample(
                vehicle.telemetry.lag_s if vehicle.telemetry else math.inf))
            return await runner.run()
        finally:
            await vehicle.close()

    lag = LinkLag(speedup)
    w0 = time.monotonic()
    try:
        res = asyncio.run(go())
    finally:
        sim.stop()
    return Outcome(speedup, res.delivered, tuple((s.node, s.soc_arrive) for s in res.stops),
                   res.soc, time.monotonic() - w0, "" if res.delivered else res.reason,
                   lag.to_json())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speedups", default="5,10,20,30,40,60,80,120")
    ap.add_argument("--repeat", type=int, default=1, help="flights per speedup above the first")
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args()
    speedups = [float(v) for v in args.speedups.split(",")]
    mavsim_module.MAX_SPEEDUP = max(speedups)  # measure beyond the current limit
    city = load_map("sydney-cbd")
    profile = load_profile(city.drone or DEFAULT_PROFILE)
    graph = build_network(city, width_m=profile.width_m, max_range_m=city.max_range_m)
    req, plan = pick_request(graph, profile, args.seed)
    print(f"delivery {req.source} -> {req.destination}: planned stops "
          f"{[s.node for s in plan.stops]}, {plan.arrive_s - plan.depart_s:.0f} s of flight")
    ref = fly(graph, profile, req, plan, speedups[0])
    print(f"{'speedup':>8} {'wall s':>7} {'delivered':>9} {'worst dSoC':>10} "
          f"{'lag p95/max s':>13}  stops (SoC on arrival)")
    print(f"{ref.speedup:8g} {ref.wall_s:7.1f} {ref.delivered!s:>9} {'ref':>10} "
          f"{ref.lag_text():>13}  "
          + ", ".join(f"{n} {s:.3f}" for n, s in ref.stops) + f"; dest {ref.dest_soc:.3f}")
    limit = speedups[0]
    ok = True
    for k in speedups[1:]:
        for _ in range(args.repeat):
            out = fly(graph, profile, req, plan, k)
            gap = out.gap(ref)
            good = gap is not None and gap <= SOC_TOL + 1e-9
            shown = "stops differ" if gap is None else f"{gap:.3f}"
            print(f"{k:8g} {out.wall_s:7.1f} {out.delivered!s:>9} {shown:>10} "
                  f"{out.lag_text():>13}  "
                  + ", ".join(f"{n} {s:.3f}" for n, s in out.stops)
                  + f"; dest {out.dest_soc:.3f}" + ("" if good else "  MISMATCH")
                  + (f" ({out.reason})" if out.reason else ""), flush=True)
            ok = ok and good
        if ok:
            limit = k
    print(f"limit: the highest speedup with the same stops and SoC within {SOC_TOL} of "
          f"{speedups[0]:g}x at every speedup up to it: {limit:g}x "
          f"(links.mavsim.MAX_SPEEDUP = {MAX_SPEEDUP_NOW:g})")


MAX_SPEEDUP_NOW = mavsim_module.MAX_SPEEDUP

if __name__ == "__main__":
    main()
