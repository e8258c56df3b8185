"""Benchmark the planner back-ends on the Sydney map and a 5,000-building synthetic city.

For each map: ``--requests`` seeded random requests (planners.compare's generator: random rooftop
pairs, random payloads, busy windows on ``--busy-fraction`` of the pads), each back-end timed per
call; every plan is verified. Printed per back-end: median and p95 solve time, share solved, mean
and max gap to ``exact`` (trip time, over the requests both solved), the share within 1 % of
exact (of the requests exact solved), and verification failures. ``mixed c=N`` rows are the
``mixed`` back-end with N candidate paths (the registered default is marked).

    .venv/bin/python bench/planners.py [--requests 500] [--seed 1] [--busy-fraction 0.1]
"""

from __future__ import annotations

import argparse
import random
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from _timing import Timing, add_request_options, pct, time_requests

from planners.compare import random_requests, typical_trip_s, with_busy_windows
from planners.energy import DroneProfile
from planners.mixed import MixedPlanner
from planners.registry import make_planner


def sydney() -> tuple[str, Any, DroneProfile]:
    """The bundled Sydney CBD map, built as ``skyway`` builds it by default."""
    from gcs.cmd_map import network_from_args

    ns = argparse.Namespace(map="sydney-cbd", drone=None, width=None, clearance=None,
                            max_range=None)
    city, graph, profile = network_from_args(ns)
    return city.name, graph, profile


def synthetic(n: int, seed: int) -> tuple[str, Any, DroneProfile]:
    """A synthetic city of ``n`` buildings, with its own range and the default drone."""
    from maps.network import build_network
    from maps.synth import synth_city
    from planners.energy import DEFAULT_PROFILE, load_profile

    city = synth_city(n, seed=seed)
    profile = load_profile(getattr(city, "drone", None) or DEFAULT_PROFILE)
    graph = build_network(city, width_m=profile.width_m,
                          max_range_m=getattr(city, "max_range_m", None))
    return city.name, graph, profile


def run(name: str, graph: Any, profile: DroneProfile, *, requests: int, seed: int,
        busy_fraction: float) -> None:
    """Time every back-end on one map and print its table."""
    rng = random.Random(seed)
    reqs = random_requests(graph, profile, requests, rng)
    g, busy = with_busy_windows(graph, profile, busy_fraction, rng,
                                typical_trip_s(graph, profile, reqs))
    default_c = MixedPlanner(g, profile).candidates
    makers: list[tuple[str, Callable[[], Any]]] = [
        ("paper", lambda: make_planner("paper", g, profile)),
        ("exact", lambda: make_planner("exact", g, profile)),
        *[(f"mixed c={c}" + (" (default)" if c == default_c else ""),
           lambda c=c: MixedPlanner(g, profile, candidates=c)) for c in (1, 2, 3)],
        ("milp", lambda: make_planner("milp", g, profile)),
    ]
    print(f"\n{name}: {g.number_of_nodes()} nodes, {g.number_of_edges()} edges, drone "
          f"{profile.name}, {len(reqs)} requests (seed {seed}), busy windows on {busy} pads")
    trips: dict[str, list[float | None]] = {}
    rows: list[tuple[str, Timing | str]] = []
    for label, make in makers:
        planner = make()
        refusal = getattr(planner, "refusal", None)
        if refusal:
            rows.append((label, f"refused: {refusal}"))
            continue
        planner.plan(reqs[0])  # warm-up: compile, caches
        got = time_requests(planner, reqs, g, profile)
        trips[label] = got.trips
        rows.append((label, got))
    ex = trips.get("exact")
    print("(ms per request: each planner.plan call, after the back-end's per-network set-up "
          "and one warm-up request)")
    print(f"{'back-end':<20} {'median ms':>10} {'p95 ms':>9} {'solved':>8} {'mean gap':>9} "
          f"{'max gap':>8} {'<=1% of exact':>14} {'bad':>4}")
    for label, data in rows:
        if isinstance(data, str):
            print(f"{label:<20} {data}")
            continue
        ms, out = data.ms, data.trips
        gaps = []
        within = 0
        ex_solved = 0
        if ex is not None:
            for t, e in zip(out, ex, strict=True):
                if e is None:
                    continue
                ex_solved += 1
                if t is not None:
                    gaps.append((t - e) / e)
                    within += (t - e) / e <= 0.01
        mg = f"{100 * statistics.fmean(gaps):.2f}%" if gaps else "-"
        xg = f"{100 * max(gaps):.2f}%" if gaps else "-"
        w = f"{100 * within / ex_solved:.1f}%" if ex_solved else "-"
        print(f"{label:<20} {statistics.median(ms):>10.2f} {pct(ms, 0.95):>9.2f} "
              f"{100 * data.solved:>7.1f}% {mg:>9} {xg:>8} {w:>14} {data.bad:>4}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_request_options(ap)
    ap.add_argument("--only", choices=("sydney", "synthetic"), default=None)
    args = ap.parse_args()
    kw = {"requests": args.requests, "seed": args.seed, "busy_fraction": args.busy_fraction}
    if args.only in (None, "sydney"):
        run(*sydney(), **kw)
    if args.only in (None, "synthetic"):
        t0 = time.perf_counter()
        built = synthetic(args.buildings, seed=1)
        print(f"(synthetic city built in {time.perf_counter() - t0:.1f} s)")
        run(*built, **kw)


if __name__ == "__main__":
    main()
