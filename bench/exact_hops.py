"""Hop lengths of ``exact``'s reverse search over landings: straight lines or the network's.

On the planner matrix's cells (planners.matrix, the same seeded cities, drones, requests and
busy windows as bench/planners.py; by default the 5,000-building city and the slow-charging
drone, whose trips land 10-16 times), ``exact`` twice over the same requests: with the hops'
straight lines (``network_hops=False``) and with their network lengths from the hop table
(planners.exact_hops, built by ``prepare`` and timed apart as set-up). Prints per cell and
variant the set-up seconds, median / p95 / max solve ms, the labels expanded at p95 and at
most, and whether the two found the same arrivals (to 1e-9 s).

    .venv/bin/python bench/exact_hops.py [--sizes 5000] [--drones slow-charge] [--requests 100]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from _cities import city

from planners.exact import ExactPlanner
from planners.matrix import DRONES, Cell, cell_requests, pct
from planners.plan import Plan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="5000")
    ap.add_argument("--drones", default="slow-charge")
    ap.add_argument("--busy", default="0,0.1,0.3")
    ap.add_argument("--requests", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/skyway-bench"),
                    help="where built networks are pickled ('' for none)")
    args = ap.parse_args()
    cache = args.cache if str(args.cache) else None
    print("| city | drone | busy | hops | set-up s | ms (med / p95 / max) | labels (p95 / max) |")
    print("|---|---|---|---|---|---|---|")
    for n in (int(x) for x in args.sizes.split(",")):
        graph = city(n, cache)
        for drone in args.drones.split(","):
            profile, payload = DRONES[drone]
            for busy in (float(x) for x in args.busy.split(",")):
                cell = Cell(city=f"synth-{n}", graph=graph, profile=profile, busy_fraction=busy,
                            max_payload_kg=payload, requests=args.requests, seed=args.seed)
                g, reqs = cell_requests(cell)
                arrivals: list[list[float | None]] = []
                for network in (False, True):
                    planner = ExactPlanner(g, profile, network_hops=network)
                    t0 = time.perf_counter()
                    planner.prepare()
                    setup = time.perf_counter() - t0
                    ms: list[float] = []
                    labels: list[float] = []
                    got: list[float | None] = []
                    for r in reqs:
                        t1 = time.perf_counter()
                        res = planner.plan(r)
                        ms.append((time.perf_counter() - t1) * 1e3)
                        labels.append(planner.last_labels)
                        got.append(res.arrive_s if isinstance(res, Plan) else None)
                    arrivals.append(got)
                    med = sorted(ms)[len(ms) // 2]
                    print(f"| synth-{n} | {drone} | {100 * busy:.0f}% | "
                          f"{'network' if network else 'straight'} | {setup:.1f} | "
                          f"{med:.1f} / {pct(ms, 0.95):.1f} / {max(ms):.1f} | "
                          f"{pct(labels, 0.95):.0f} / {max(labels):.0f} |", flush=True)
                same = all((a is None) == (b is None) and (a is None or b is None
                                                           or abs(a - b) <= 1e-9)
                           for a, b in zip(*arrivals, strict=True))
                print(f"|  |  |  | same arrivals: {'yes' if same else 'NO'} |  |  |  |")


if __name__ == "__main__":
    main()
