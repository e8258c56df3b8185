"""Time the ``exact`` back-end on the 5,000-building synthetic city (issue 3: p95 < 50 ms).

The same setup as bench/planners.py (synth_city(5000, seed=1), the city's own range and drone,
planners.compare's seeded requests and busy windows on a fraction of the pads), exact alone:
a *first pass* with a fresh planner (every new node pays its reach table) and a *repeat pass*
over the same requests (tables cached). Prints median and p95 wall ms of each pass, the share
solved, and verification failures. The built network is cached in a pickle (``--cache``) so that
repeated runs skip the few seconds of network construction; ``--save`` writes the arrivals, and
``--check`` compares them with a saved run (any difference beyond 1e-9 relative is printed).

    .venv/bin/python bench/exact.py [--requests 500] [--seed 1] [--busy-fraction 0.1]
"""

from __future__ import annotations

import argparse
import json
import pickle
import random
import statistics
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from _timing import add_request_options, pct, time_requests

from planners.compare import random_requests, typical_trip_s, with_busy_windows
from planners.energy import DEFAULT_PROFILE, load_profile
from planners.exact import ExactPlanner


def city_graph(n: int, cache: Path | None) -> tuple[Any, Any]:
    """The synthetic city's network and drone, from ``cache`` when it is there."""
    if cache is not None and cache.exists():
        with cache.open("rb") as fh:
            graph, name = pickle.load(fh)  # our own cache file
        return graph, load_profile(name)
    from maps.network import build_network
    from maps.synth import synth_city

    city = synth_city(n, seed=1)
    profile = load_profile(city.drone or DEFAULT_PROFILE)
    graph = build_network(city, width_m=profile.width_m, max_range_m=city.max_range_m)
    if cache is not None:
        with cache.open("wb") as fh:
            pickle.dump((graph, profile.name), fh)
    return graph, profile


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_request_options(ap)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/skyway_bench_exact_city.pkl"))
    ap.add_argument("--save", type=Path, default=None)
    ap.add_argument("--check", type=Path, default=None)
    ap.add_argument("--profile", action="store_true", help="cProfile the first pass")
    ap.add_argument("--impl", type=Path, default=None,
                    help="take ExactPlanner from this file instead (a saved older version)")
    args = ap.parse_args()
    graph, profile = city_graph(args.buildings, args.cache)
    rng = random.Random(args.seed)
    reqs = random_requests(graph, profile, args.requests, rng)
    g, busy = with_busy_windows(graph, profile, args.busy_fraction, rng,
                                typical_trip_s(graph, profile, reqs))
    print(f"{g.number_of_nodes()} nodes, {g.number_of_edges()} edges, drone {profile.name}, "
          f"{len(reqs)} requests (seed {args.seed}), busy windows on {busy} pads")
    cls: Any = ExactPlanner
    if args.impl is not None:
        import importlib.util

        spec = importlib.util.spec_from_file_location("exact_impl", args.impl)
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        sys.modules["exact_impl"] = mod  # dataclasses look their module up
        spec.loader.exec_module(mod)
        cls = mod.ExactPlanner
    planner = cls(g, profile)
    if args.profile:
        import cProfile
        import pstats

        prof = cProfile.Profile()
        prof.enable()
        first = time_requests(planner, reqs, g, profile)
        prof.disable()
        pstats.Stats(prof).sort_stats("tottime").print_stats(25)
    else:
        first = time_requests(planner, reqs, g, profile)
    again = time_requests(planner, reqs, g, profile)
    for label, got in (("first pass", first), ("repeat pass", again)):
        ms = got.ms
        print(f"{label:<12} median {statistics.median(ms):7.2f} ms  p95 {pct(ms, 0.95):7.2f} ms"
              f"  max {max(ms):8.2f} ms  solved {100 * got.solved:5.1f}%  bad {got.bad}")
    trips = first.trips
    if args.save is not None:
        args.save.write_text(json.dumps(trips))
    if args.check is not None:
        ref = json.loads(args.check.read_text())
        diff = 0
        for k, (a, b) in enumerate(zip(trips, ref, strict=True)):
            same = (a is None and b is None) or (
                a is not None and b is not None and abs(a - b) <= 1e-9 * max(abs(b), 1.0))
            if not same:
                diff += 1
                print(f"  request {k}: {a} now, {b} before")
        print(f"check against {args.check}: {diff} differ")


if __name__ == "__main__":
    main()
