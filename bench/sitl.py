"""Deliveries on ArduCopter SITL: planned against flown time and SoC per stop, the worst position
error at each node, connect-to-ready time; and the drain that calibrates ``sitl-quad``.

    python bench/sitl.py [--deliveries N] [--seed S] [--speedup K] [--calibrate]

SITL comes from $SKYWAY_SITL_DIR or ../shared/sitl beside the repository. ``--calibrate``
measures SITL's battery drain (its default quad, BATT_CAPACITY shrunk 5-fold so that the
1 % steps of battery_remaining resolve it; scaled back to the stock 3300 mAh) while climbing,
hovering and cruising at the profile's speed. Deliveries run on a seeded synthetic city around
a home that is not in the repository, chained (each starts where the last one landed), with
the shrunk battery so that they need charging stops; the profile flown is ``sitl-quad`` with
its drain scaled by the same factor.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import random
import signal
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs.cmd_fly import vehicle_options  # noqa: E402
from gcs.runner import MissionRunner, RunnerOptions, StopReached, planning_profile  # noqa: E402
from gcs.vehicle_setup import choose_roof_landing, ground_start_request  # noqa: E402
from links import open_vehicle  # noqa: E402
from planners.plan import Plan, Request  # noqa: E402
from planners.registry import default_planner, make_planner  # noqa: E402
from tests.sitl.conftest import SitlFactory, sitl_dir  # noqa: E402
from tests.sitl.helpers import (  # noqa: E402
    CAPACITY_MAH,
    city_network,
    node_home,
    small_battery_profile,
)

SCALE = 3300.0 / CAPACITY_MAH


async def _full(v: Any) -> Any:
    """Reset the battery estimate to 100 % and wait until telemetry shows it."""
    await v.set_battery(1.0)
    t0 = time.monotonic()
    while v.telemetry.soc < 0.97:
        if time.monotonic() - t0 > 5.0:
            msg = f"battery reset not shown: SoC {v.telemetry.soc}"
            raise RuntimeError(msg)
        await asyncio.sleep(0.05)
    return v.telemetry


async def calibrate(factory: SitlFactory, speed: float) -> None:
    sitl = factory(params={"BATT_CAPACITY": CAPACITY_MAH})
    from links import Origin, VehicleOptions

    v = open_vehicle(f"mavlink:{sitl.url}", VehicleOptions(origin=Origin(*sitl.home[:2])))
    await v.connect()
    try:
        await v.arm()
        t0 = await _full(v)
        await v.takeoff(30.0)
        t1 = v.telemetry
        climb = (t0.soc - t1.soc) / (t1.time_s - t0.time_s)
        climb_s = t1.time_s - t0.time_s
        t0 = await _full(v)
        while v.telemetry.time_s - t0.time_s < 20.0:
            await asyncio.sleep(0.1)
        t1 = v.telemetry
        hover, hs = (t0.soc - t1.soc) / (t1.time_s - t0.time_s), t1.time_s - t0.time_s
        t2 = await _full(v)
        await v.goto(150.0, 0.0, 30.0, speed_mps=speed, tolerance_m=2.0)
        t3 = v.telemetry
        cruise = (t2.soc - t3.soc) / (t3.time_s - t2.time_s)
        await v.land()
        print(f"SITL drain, stock 3300 mAh (x{SCALE:.0f} battery measured, 1 % steps):")
        print(f"  climb to 30 m ({climb_s:.1f} s): {climb / SCALE:.5f} SoC/s")
        print(f"  hover ({hs:.0f} s): {hover / SCALE:.5f} SoC/s")
        print(f"  150 m at {speed:g} m/s from rest ({t3.time_s - t2.time_s:.0f} s): "
              f"{cruise / SCALE:.5f} SoC/s")
    finally:
        await v.close()


def _pairs(graph: Any, profile: Any, n: int, seed: int,
           soc: float) -> list[tuple[str, Plan]]:
    """``n`` chained deliveries: each from the last one's destination, at least one stop."""
    rng = random.Random(seed)
    pl = make_planner(default_planner(), graph, planning_profile(profile, 0.1))
    nodes = sorted(graph.nodes)
    low = [u for u in nodes if graph.nodes[u]["z"] < 30.0]
    src = rng.choice(low)
    out: list[tuple[str, Plan]] = []
    tries = 0
    while len(out) < n and tries < 500:
        tries += 1
        dst = rng.choice(low)
        if dst == src:
            continue
        req = ground_start_request(Request(source=src, destination=dst, soc=soc), profile,
                                   float(graph.nodes[src]["z"]), 2.0)
        r = pl.plan(req)
        if isinstance(r, Plan) and 1 <= len(r.stops) <= 2:
            out.append((src, r))
            src = dst
    return out


async def deliveries(factory: SitlFactory, n: int, seed: int, speedup: float,
                     stock: bool) -> None:
    from planners.energy import PROFILES

    # stock: SITL's own 3300 mAh battery and sitl-quad, starting low so that stops are needed
    profile = PROFILES["sitl-quad"] if stock else small_battery_profile()
    soc = 0.38 if stock else 1.0
    params = {} if stock else {"BATT_CAPACITY": CAPACITY_MAH}
    graph = city_network(profile)
    chain = _pairs(graph, profile, n, seed, soc)
    sitl = factory(speedup=speedup, home=node_home(graph, chain[0][0]),
                   params=params)
    rows: list[str] = []
    for k, (src, plan) in enumerate(chain):
        opts = vehicle_options(graph, profile, src)
        v = open_vehicle(f"mavlink:{sitl.url}", opts)
        w0 = time.monotonic()
        await v.connect()
        ready = time.monotonic() - w0
        try:
            await v.set_battery(soc)
            roof = choose_roof_landing(None, v.telemetry, float(graph.nodes[src]["z"]))
            req = ground_start_request(Request(source=src, destination=plan.destination, soc=soc),
                                       profile, float(graph.nodes[src]["z"]), 2.0)
            runner = MissionRunner(v, graph, profile, plan, req, planner=default_planner(),
                                   options=RunnerOptions(roof_landing=roof.policy))
            events: list[Any] = []
            runner.subscribe(events.append)
            marks: dict[str, float] = {}  # vehicle clock at the first leg's start

            def mark(e: Any, v: Any = v, marks: dict[str, float] = marks) -> None:
                if e.kind == "leg_started":
                    marks.setdefault("lift", v.telemetry.time_s)

            runner.subscribe(mark)
            worst: dict[str, float] = {u: math.inf for u in plan.path}

            arrived: list[tuple[float, float]] = []  # (vehicle s, SoC) over the destination

            async def watch(v: Any = v, plan: Plan = plan, worst: dict[str, float] = worst,
                            arrived: list[tuple[float, float]] = arrived) -> None:
                while True:
                    t = v.telemetry
                    for u in plan.path:
                        a = graph.nodes[u]
                        zs = (float(a["z"]), float(a["z"]) + 2.0)
                        d = min(math.dist((t.x, t.y, t.z), (a["x"], a["y"], z)) for z in zs)
                        worst[u] = min(worst[u], d)
                    if not arrived and worst[plan.destination] <= 1.5:
                        arrived.append((t.time_s, t.soc))
                    await asyncio.sleep(0.05)

            task = asyncio.ensure_future(watch())
            res = await runner.run()
            task.cancel()
        finally:
            await v.close()
        t0 = next((e.t for e in events if e.kind == "leg_started"), 0.0)
        lift = next((e for e in events if e.kind == "leg_started"), None)
        print(f"delivery {k + 1}: {' > '.join(plan.path)}: {res.outcome}"
              + ("" if res.delivered else f" ({res.reason})")
              + f"; connect-to-ready {ready:.1f} s wall{' (cold boot)' if k == 0 else ''}; "
              f"worst node error {max(worst.values()):.2f} m "
              f"({max(worst, key=worst.__getitem__)})")
        print("  node errors (m): " + ", ".join(f"{u} {d:.2f}" for u, d in worst.items()))
        stops = {e.node: e for e in events if isinstance(e, StopReached)}
        if lift is not None:  # plan time 0: at the source roof's fly height, the climb done
            rows.append(f"  {k + 1:>3} {'(roof)':>7} {0.0:8.1f} {0.0:8.1f} {req.soc:7.3f} "
                        f"{lift.soc:7.3f} {lift.soc - req.soc:+7.3f}      -")
        for st, flown in zip(plan.stops, res.stops, strict=False):
            e = stops.get(st.node)
            rows.append(f"  {k + 1:>3} {st.node:>7} {st.arrive_s:8.1f} {flown.arrive_s - t0:8.1f}"
                        f" {st.soc_arrive:7.3f} {flown.soc_arrive:7.3f} "
                        f"{flown.soc_arrive - st.soc_arrive:+7.3f} "
                        f"{e.offset_m if e else math.nan:6.2f}")
        if arrived and plan.soc_arrive is not None and "lift" in marks:
            ta, sa = arrived[0]
            rows.append(f"  {k + 1:>3} {plan.destination:>7} {plan.arrive_s:8.1f} "
                        f"{ta - marks['lift']:8.1f} {plan.soc_arrive:7.3f} {sa:7.3f} "
                        f"{sa - plan.soc_arrive:+7.3f}      -")
    print("planned against flown, per stop (time from the lift-off at the source roof's fly "
          "height; the destination row at the arrival over it, before the landing):")
    print("  del    stop  plan t  flown t plan SoC flown SoC  diff  offset m")
    print("\n".join(rows))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--deliveries", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--calibrate", action="store_true")
    ap.add_argument("--stock", action="store_true",
                    help="SITL's stock battery and sitl-quad, from 38 %% SoC (else the 5x "
                         "shrunk battery of the tests, from 100 %%)")
    args = ap.parse_args()
    root = sitl_dir()
    if root is None:
        print("no SITL: set $SKYWAY_SITL_DIR", file=sys.stderr)
        return 2
    factory = SitlFactory(root)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))  # so that SITL is stopped
    try:
        if args.calibrate:
            asyncio.run(calibrate(factory, small_battery_profile().speed_mps))
        else:
            asyncio.run(deliveries(factory, args.deliveries, args.seed, args.speedup,
                                   args.stock))
    finally:
        factory.stop_all()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
