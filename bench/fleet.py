"""Benchmark the fleet strategies on Sydney: a seeded fleet and order stream, each strategy.

``--drones`` drones (default 20) on random free rooftops of ``sydney-cbd`` and ``--orders``
orders (default 500) with ready times spread over ``--hours`` (default 2), random rooftop
pairs, payloads of 0-5 kg, and a deadline 15 minutes after ready on a fifth of them. Each
strategy plans the same stream; printed per strategy: delivered, mean and p95 delivery time
(touchdown minus ready), makespan, pad utilisation, planning time per order and per batch of
50 (wall, and the process's CPU time: on a loaded machine the wall time is the CPU's share),
and the violations that the independent checker of tests/fleet_checker.py finds (it must
find none: no pad over its slots, no busy window met, every landed interval reserved, legs
joined in place, time and SoC).

Flown (``--fly-drones``, default 10, ``--fly-orders``, default 50, over ``--fly-hours``,
default 0.5): a second seeded stream planned with greedy and flown with ``skyway fleet run``'s
machinery on ``sim`` vehicles at max speed (``gcs.fleet_run.run_fleet``): orders delivered of
those assigned, touchdowns flown against the plan, drones that replanned, the reservation
conflicts as flown (landed intervals over a pad's slots: must be 0) and the wall time.
``--fly-only`` skips the strategy comparison.

    .venv/bin/python bench/fleet.py [--drones 20] [--orders 500] [--hours 2] [--seed 1]
    .venv/bin/python bench/fleet.py --fly-only [--fly-drones 10] [--fly-orders 50]
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from maps import build_network, load_map  # noqa: E402
from planners.energy import DEFAULT_PROFILE, load_profile  # noqa: E402
from planners.fleet import plan_fleet, strategies, summarise  # noqa: E402
from planners.fleet_model import parse_fleet, parse_orders  # noqa: E402
from tests.fleet_checker import check  # noqa: E402


def stream(nodes: list[str], free: list[str], args: argparse.Namespace) -> tuple[Any, list[str]]:
    """The seeded fleet object and order lines."""
    rng = random.Random(args.seed)
    fleet = {"drones": [{"id": f"d{k:02d}", "start": s}
                        for k, s in enumerate(rng.sample(free, args.drones))]}
    lines = []
    horizon = args.hours * 3600.0
    readies = sorted(rng.uniform(0, horizon) for _ in range(args.orders))
    for k, ready in enumerate(readies):
        a, b = rng.sample(nodes, 2)
        order: dict[str, Any] = {"id": f"o{k:03d}", "source": a, "destination": b,
                                 "payload_kg": round(rng.uniform(0, 5), 2),
                                 "ready_s": round(ready, 1)}
        if rng.random() < 0.2:
            order["deadline_s"] = round(ready + 900.0, 1)
        lines.append(json.dumps(order))
    return fleet, lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--drones", type=int, default=20)
    ap.add_argument("--orders", type=int, default=500)
    ap.add_argument("--hours", type=float, default=2.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--planner", default="mixed")
    ap.add_argument("--strategies", default=None, help="comma-separated (default: all)")
    ap.add_argument("--fly-drones", type=int, default=10)
    ap.add_argument("--fly-orders", type=int, default=50)
    ap.add_argument("--fly-hours", type=float, default=0.5)
    ap.add_argument("--fly-only", action="store_true", help="only the flown figure")
    ap.add_argument("--no-fly", action="store_true", help="only the strategy comparison")
    args = ap.parse_args()

    city = load_map("sydney-cbd")
    profile = load_profile(city.drone or DEFAULT_PROFILE)
    graph = build_network(city, width_m=profile.width_m, max_range_m=city.max_range_m)
    nodes = sorted(str(n) for n in graph.nodes)
    free = [n for n in nodes if not graph.nodes[n]["pad"].busy]
    fleet, lines = stream(nodes, free, args)
    drones = parse_fleet(fleet, set(nodes), profile)
    orders, rejected, count = parse_orders(lines, graph)
    slots = {n: graph.nodes[n]["pad"].slots for n in nodes}
    checker_drones = [{"id": d.id, "start": d.start, "soc": d.soc, "ready_s": d.ready_s,
                       "profile": d.profile} for d in drones]
    names = [s.name for s in strategies()]
    if args.fly_only:
        names = []
    if args.strategies:
        names = [n.strip() for n in args.strategies.split(",")]
    print(f"sydney-cbd: {graph.number_of_nodes()} rooftops, {args.drones} drones "
          f"({profile.name}), {count} orders over {args.hours:g} h, seed {args.seed}, "
          f"back-end {args.planner}")
    head = (f"{'strategy':<8} {'delivered':>9} {'mean s':>7} {'p95 s':>7} {'makespan s':>10} "
            f"{'pad use':>7} {'ms/order':>8} {'s/batch50':>9} {'cpu ms/o':>8} {'violations':>10}")
    print(head)
    print("-" * len(head))
    for name in names:
        cpu = time.process_time()
        fp = plan_fleet(graph, drones, orders, strategy=name, planner=args.planner,
                        rejected=rejected, order_lines=count)
        cpu_ms = (time.process_time() - cpu) * 1e3 / max(count, 1)
        s = summarise(fp, slots)
        bad = check(fp.to_json(), graph, checker_drones, lines)
        mean = "-" if s.mean_delivery_s is None else f"{s.mean_delivery_s:.2f}"
        p95 = "-" if s.p95_delivery_s is None else f"{s.p95_delivery_s:.1f}"
        print(f"{name:<8} {s.delivered:>5}/{s.orders:<3} {mean:>7} {p95:>7} "
              f"{s.makespan_s:>10.1f} {s.pad_utilisation:>7.1%} {s.ms_per_order:>8.1f} "
              f"{s.ms_per_order * 50 / 1e3:>9.2f} {cpu_ms:>8.1f} {len(bad):>10}")
        for v in bad[:5]:
            print(f"    violation: {v}")
    if not args.no_fly:
        fly(graph, nodes, free, profile, args)


def fly(graph: Any, nodes: list[str], free: list[str], profile: Any,
        args: argparse.Namespace) -> None:
    """Plan a smaller stream with greedy and fly it on ``sim`` at max speed; print the figure."""
    from gcs.fleet_run import planning_drones, run_fleet

    sub = argparse.Namespace(seed=args.seed, drones=args.fly_drones, orders=args.fly_orders,
                             hours=args.fly_hours)
    fleet, lines = stream(nodes, free, sub)
    drones = parse_fleet(fleet, set(nodes), profile)
    orders, rejected, count = parse_orders(lines, graph)
    fp = plan_fleet(graph, planning_drones(drones), orders, strategy="greedy",
                    planner=args.planner, rejected=rejected, order_lines=count)
    t0 = time.perf_counter()
    res = run_fleet(graph, drones, fp, speedup=None, planner=args.planner)
    wall = time.perf_counter() - t0
    s = res.summary()
    print()
    print(f"flown: {args.fly_drones} drones, {count} orders over {args.fly_hours:g} h on sim at "
          f"max speed (greedy plan, makespan {fp.makespan_s:.0f} s)")
    print(f"  delivered {s['delivered']}/{s['orders_assigned']} assigned "
          f"({fp.delivered} planned of {count}); {s['touchdowns']} touchdowns flown "
          f"{s['touchdown_late_mean_s']:+.2f} s from the plan on average "
          f"(latest {s['touchdown_late_max_s']:+.2f} s, earliest "
          f"{-s['touchdown_early_max_s']:+.2f} s)")
    print(f"  replanned: {len(s['replanned'])} drones; reservation changes "
          f"{s['reservation_changes']}; reservation conflicts as flown: {s['conflicts']}")
    print(f"  wall {wall:.1f} s for {fp.makespan_s:.0f} fleet seconds "
          f"({fp.makespan_s / wall:.0f}x real time)")


if __name__ == "__main__":
    main()
