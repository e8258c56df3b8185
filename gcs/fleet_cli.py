"""``skyway fleet run``: plan the orders with one strategy, fly them, print what was flown.

Per drone, its legs (lift-off and touchdown, planned and flown, outcome); then a summary:
orders delivered of those assigned, touchdowns flown against the plan, drones that replanned
and the reservation conflicts as flown (there must be none). ``--json``: one summary object
(``gcs.fleet_run.FleetRun.summary``). Exit 0 when every assigned order is delivered, 4 when any
is not; bad input (a mixed fleet at ``--speedup max`` included) exits 2 with one line.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable
from typing import Any


def run_and_report(args: argparse.Namespace, loaded: tuple[Any, ...],
                   plan: Callable[[str, tuple[Any, ...]], Any]) -> int:
    """Plan (``plan(strategy, loaded)``), fly with ``gcs.fleet_run.run_fleet``, report."""
    from gcs.cliutil import EXIT_ABORTED, EXIT_OK, UsageError
    from gcs.fleet_run import in_process, planning_drones, run_fleet
    from gcs.flightlog import FlightLog, data_dir, flights_dir, new_flight_id
    from planners.fleet import DEFAULT_STRATEGY

    graph, drones = loaded[0], loaded[1]
    sims = all(in_process(d.vehicle) for d in drones)
    speedup: float | None
    if args.speedup is None:
        speedup = None if sims else 1.0
    elif math.isinf(args.speedup):
        if not sims:
            other = next(d for d in drones if not in_process(d.vehicle))
            msg = (f"--speedup max needs every drone on the in-process vehicle (sim); drone "
                   f"{other.id!r} flies {other.vehicle}, in real time: give a number")
            raise UsageError(msg)
        speedup = None
    else:
        speedup = args.speedup
    for d in drones:
        scheme = d.vehicle.partition(":")[0]
        if scheme not in ("sim", "mavlink", "tello"):
            msg = f"--fleet: drone {d.id!r}: unknown vehicle {d.vehicle!r} (sim, mavlink:, tello:)"
            raise UsageError(msg)
    # Planned with the reserve the runners keep in flight; flown with the drones' own profiles.
    fp = plan(args.strategy or DEFAULT_STRATEGY,
              (loaded[0], planning_drones(list(drones)), *loaded[2:]))
    folder = flights_dir()  # each drone's flight log, with the single flights
    log = FlightLog(data_dir() / "fleets" / f"{new_flight_id('fleet', fp.strategy)}.jsonl")
    try:
        res = run_fleet(graph, drones, fp, speedup=speedup, planner=args.planner,
                        flights=folder, fleet_log=log, orders=loaded[2])
    except (ValueError, OSError) as exc:
        msg = f"fleet run: {exc}"
        raise UsageError(msg) from None
    finally:
        log.close()
    summary = res.summary()
    if args.json:
        print(json.dumps(summary))
    else:
        _print(res, summary)
    return EXIT_ABORTED if res.aborted or summary["undelivered"] else EXIT_OK


def _print(res: Any, s: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    t = Table(title="fleet run: legs as flown (fleet seconds)")
    for col in ("drone", "order", "from", "to", "lift-off plan", "flown", "touchdown plan",
                "flown", "outcome"):
        t.add_column(col, justify="left" if col in ("drone", "order", "from", "to", "outcome")
                     else "right")
    for d in res.drones:
        for g in d.legs:
            t.add_row(d.drone, g.order or "(move)", g.source, g.destination,
                      f"{g.planned_depart_s:.1f}",
                      "-" if math.isnan(g.depart_s) else f"{g.depart_s:.1f}",
                      f"{g.planned_touchdown_s:.1f}",
                      "-" if g.touchdown_s is None else f"{g.touchdown_s:.1f}",
                      g.outcome if not g.reason else f"{g.outcome}: {g.reason}")
    console.print(t)
    print(f"{s['delivered']}/{s['orders_assigned']} assigned orders delivered")
    print(f"{s['touchdowns']} touchdowns flown {s['touchdown_late_mean_s']:+.1f} s from the plan "
          f"on average (latest {s['touchdown_late_max_s']:+.1f} s, earliest "
          f"{-s['touchdown_early_max_s']:+.1f} s)")
    print(f"replanned: {', '.join(s['replanned']) or 'none'}; "
          f"reservation changes: {s['reservation_changes']}")
    print(f"reservation conflicts as flown: {s['conflicts']}")
    print(f"fleet log {s['fleet_log']}")
