"""Benchmark the ground station's fleet view: a seeded Sydney fleet flown in it, headless.

``--drones`` drones (default 10) and ``--orders`` orders (default 50, over ``--hours``, default
0.5; the stream of ``bench/fleet.py``) planned with greedy, flown in ``skyway gcs --fleet`` at
``--speedup`` (default 50) in Textual's headless test driver, with ``--typed`` more orders
(default 5) handed in while the fleet flies, one every 200 fleet seconds. Printed: orders
delivered, reservation conflicts as flown (must be 0), the wall time against the fleet time
(how well the fleet's paced clock kept up), how far its loop fell behind the pace at worst, and
the cost of one refresh of the fleet view (median and p95 ms of ``FleetPanel.show``).

    .venv/bin/python bench/fleet_gcs.py [--drones 10] [--orders 50] [--speedup 50] [--seed 1]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import random
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.fleet import stream  # noqa: E402
from gcs.cmd_map import network_from_args  # noqa: E402
from gcs.fleet_run import planning_drones  # noqa: E402
from gcs.fleet_session import FleetSetup  # noqa: E402
from gcs.tui.app import GcsSetup, SkywayApp  # noqa: E402
from gcs.tui.fleetview import FleetPanel  # noqa: E402
from planners.fleet import plan_fleet  # noqa: E402
from planners.fleet_model import Order, parse_fleet, parse_orders  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--drones", type=int, default=10)
    ap.add_argument("--orders", type=int, default=50)
    ap.add_argument("--hours", type=float, default=0.5)
    ap.add_argument("--typed", type=int, default=5)
    ap.add_argument("--speedup", type=float, default=50.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=900.0, help="wall seconds at most")
    args = ap.parse_args()
    os.environ.setdefault("SKYWAY_DATA_DIR", tempfile.mkdtemp(prefix="skyway-bench-"))
    city, graph, profile = network_from_args(argparse.Namespace(map="sydney-cbd", drone=None))
    nodes = sorted(str(n) for n in graph.nodes)
    fleet, lines = stream(nodes, nodes, args)
    drones = parse_fleet(fleet, set(nodes), profile)
    orders, rejected, count = parse_orders(lines, graph)
    planning = planning_drones(drones)
    fp = plan_fleet(graph, planning, orders, rejected=rejected, order_lines=count)
    setup = GcsSetup(city=city, graph=graph, profile=profile, vehicles=(),
                     speedup=args.speedup,
                     fleet=FleetSetup(tuple(drones), tuple(planning), fp, tuple(orders)))
    app = SkywayApp(setup)
    rng = random.Random(args.seed + 1)
    pairs = [rng.sample(nodes, 2) for _ in range(args.typed)]
    typed = [Order(f"n{k}", a, b, 1.0) for k, (a, b) in enumerate(pairs)]
    costs: list[float] = []

    async def run() -> tuple[Any, float, float]:
        async with app.run_test(size=(170, 50)) as pilot:
            panel = app.query_one(FleetPanel)
            show = panel.show

            def timed(snap: Any) -> None:
                t = time.perf_counter()
                show(snap)
                costs.append((time.perf_counter() - t) * 1e3)

            panel.show = timed  # type: ignore[method-assign]
            t0 = time.monotonic()
            given = 0
            while time.monotonic() - t0 < args.timeout:
                await pilot.pause(0.25)
                s = panel.snap
                if s is None:
                    continue
                if given < len(typed) and s.t >= 200.0 * (given + 1):
                    panel.add_order(typed[given])
                    given += 1
                done = all(o.state in ("delivered", "rejected", "failed") for o in s.orders)
                if (given == len(typed) and done and len(s.orders) >= len(orders) + given
                        and all(d.state in ("idle", "aborted") for d in s.drones)):
                    break
            wall = time.monotonic() - t0
            loop = panel.session._loop if panel.session is not None else None
            return panel.snap, wall, (loop.behind_s if loop is not None else 0.0)

    snap, wall, behind = asyncio.run(run())
    states = [o.state for o in snap.orders]
    costs.sort()
    print(f"fleet view: {args.drones} drones, {count} orders + {args.typed} typed while "
          f"flying, Sydney, greedy, at {args.speedup:g}x")
    print(f"  delivered {states.count('delivered')}/{len(states)} "
          f"(rejected {states.count('rejected')}, failed {states.count('failed')}); "
          f"reservation conflicts as flown: {snap.conflicts}")
    print(f"  wall {wall:.1f} s for {snap.t:.0f} fleet seconds ({snap.t / wall:.1f}x); "
          f"worst lag behind the pace {behind:.2f} s")
    if costs:
        print(f"  one refresh of the fleet view: median {costs[len(costs) // 2]:.1f} ms, "
              f"p95 {costs[int(0.95 * (len(costs) - 1))]:.1f} ms ({len(costs)} refreshes)")


if __name__ == "__main__":
    main()
