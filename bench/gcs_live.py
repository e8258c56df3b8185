"""Benchmark the ground station while a delivery flies: the CPU it takes to show the flight.

Plans and flies one delivery on a bundled map (default Sydney, world-tower to
international-tower-2 with ``mixed``) on the in-process simulated vehicle at ``--speedup``
(default 10) in Textual's headless driver at ``--cols`` x ``--rows`` cells (default 150x45),
``--runs`` times. Printed per run: the flight's wall time, the CPU time the whole process used
meanwhile (the screen, and the simulated world's thread flying the vehicle and the runner), as
a share of one core, and how many times the screen was painted.

    .venv/bin/python bench/gcs_live.py [--map sydney-cbd] [--from world-tower]
        [--to international-tower-2] [--speedup 10] [--cols 150] [--rows 45] [--runs 3]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


async def _fly(args: argparse.Namespace) -> tuple[float, float, int]:
    """One flight: (wall s, CPU s, screen updates) from lift-off to the mission's end."""
    from gcs.cmd_map import network_from_args
    from gcs.tui.app import SkywayApp
    from gcs.tui.base import GcsSetup
    from gcs.tui.slots import LinkState

    city, graph, profile = network_from_args(argparse.Namespace(map=args.map, drone=None))
    app = SkywayApp(GcsSetup(city=city, graph=graph, profile=profile, vehicles=("sim",),
                             source=args.source, destination=args.destination,
                             planner=args.planner, speedup=args.speedup))
    painted = 0

    async with app.run_test(size=(args.cols, args.rows)) as pilot:
        screen = app.screen
        paint = screen._compositor_refresh  # what the screen's update timer calls

        def counted() -> None:
            nonlocal painted
            painted += 1
            paint()

        screen._compositor_refresh = counted  # type: ignore[method-assign]

        async def until(cond: object, what: str, timeout_s: float = 300.0) -> None:
            end = time.monotonic() + timeout_s
            while not cond():  # type: ignore[operator]
                if time.monotonic() > end:
                    msg = f"timed out waiting for {what}: {app.event_log.lines_text[-3:]}"
                    raise SystemExit(msg)
                await pilot.pause(0.05)

        slot = next(iter(app.slots.values()))
        await until(lambda: slot.state == LinkState.CONNECTED, "the sim to connect")
        app.action_plan()
        await until(lambda: app.plan is not None, "a plan")
        painted = 0
        c0, w0 = time.process_time(), time.perf_counter()
        app.action_fly()
        await until(lambda: app.runner is not None, "the mission to start")
        await until(lambda: app.runner is None, "the mission to end")
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        if app.result is None or not app.result.delivered:
            msg = f"the delivery failed: {app.event_log.lines_text[-3:]}"
            raise SystemExit(msg)
    return wall, cpu, painted


def main() -> None:
    """Parse options and run."""
    # Run as a script, this folder comes first on sys.path, where bench/planners.py and
    # bench/links.py would shadow the packages of the same names.
    here = Path(__file__).resolve().parent
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != here]
    sys.path.insert(0, str(ROOT))
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--map", default="sydney-cbd")
    ap.add_argument("--from", dest="source", default="world-tower")
    ap.add_argument("--to", dest="destination", default="international-tower-2")
    ap.add_argument("--planner", default="mixed")
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--cols", type=int, default=150)
    ap.add_argument("--rows", type=int, default=45)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    shares = []
    for run in range(1, args.runs + 1):
        wall, cpu, painted = asyncio.run(_fly(args))
        shares.append(cpu / wall)
        print(f"run {run}: flight {wall:.1f} s wall at {args.speedup:g}x, {cpu:.2f} s CPU "
              f"({100 * cpu / wall:.0f}% of a core), {painted} screen updates "
              f"({painted / wall:.1f} a second), {args.cols}x{args.rows} cells")
    print(f"median: {100 * statistics.median(shares):.0f}% of a core while the flight shows")


if __name__ == "__main__":
    main()
