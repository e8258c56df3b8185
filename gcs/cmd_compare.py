"""``skyway compare``: seeded random requests through several planner back-ends, side by side.

A rich progress bar (on stderr) while it runs, then a table on stdout, or with ``--json`` the
report of ``planners.compare.compare``. A back-end that refuses the map (``milp`` on a large
one) shows its reason in the table.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add ``skyway compare``."""
    from gcs.cmd_map import add_network_options

    p = sub.add_parser("compare", parents=[common],
                       help="run the same random requests through several planners")
    add_network_options(p)
    p.add_argument("--planners", default=None, metavar="A,B",
                   help="comma-separated back-ends (default: every registered one)")
    p.add_argument("--requests", type=int, default=100, metavar="N",
                   help="number of random requests (default 100)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (default 0)")
    p.add_argument("--busy-fraction", type=float, default=0.1, metavar="F",
                   help="share of pads given random busy windows (default 0.1)")
    p.add_argument("--outcomes", action="store_true",
                   help="with --json, also list every request's outcome per back-end")
    p.set_defaults(func=cmd_compare)


def _names(text: str | None) -> list[str]:
    """The back-ends named by ``--planners``; a usage error names an unknown one."""
    from gcs.cliutil import UsageError
    from planners.registry import backends

    known = [b.name for b in backends()]
    if text is None:
        return known
    names = [t.strip() for t in text.split(",") if t.strip()]
    if not names:
        msg = "--planners: name at least one planner"
        raise UsageError(msg)
    for name in names:
        if name not in known:
            msg = f"--planners: unknown planner {name!r}; available: {', '.join(known)}"
            raise UsageError(msg)
    if len(set(names)) != len(names):
        msg = f"--planners: a planner is named twice in {text!r}"
        raise UsageError(msg)
    return names


def cmd_compare(args: argparse.Namespace) -> int:
    """Run the comparison and print the table or JSON."""
    from gcs.cliutil import UsageError

    names = _names(args.planners)
    if args.requests < 1:
        msg = f"--requests must be >= 1, got {args.requests}"
        raise UsageError(msg)
    if not 0.0 <= args.busy_fraction <= 1.0:
        msg = f"--busy-fraction must be in [0, 1], got {args.busy_fraction}"
        raise UsageError(msg)

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    from gcs.cmd_map import network_from_args
    from planners.compare import compare

    city, graph, profile = network_from_args(args)
    if graph.number_of_nodes() < 2:
        msg = f"--map: {city.name!r} has {graph.number_of_nodes()} rooftop(s); compare needs 2"
        raise UsageError(msg)
    err = Console(stderr=True)
    with Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=err, transient=True) as bar:
        task = bar.add_task(f"compare on {city.name}", total=None)

        def tick(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        report = compare(graph, profile, names, requests=args.requests, seed=args.seed,
                         busy_fraction=args.busy_fraction, progress=tick)
    if args.json:
        out = report.to_json(outcomes=args.outcomes)
        out["map"] = city.name
        out["drone"] = profile.name
        json.dump(out, sys.stdout)
        sys.stdout.write("\n")
    else:
        _table(report, city.name, profile.name)
    bad = sum(s.violations + s.errors for s in report.stats)
    if bad:
        print(f"skyway: warning: {bad} plan(s) failed verification or crashed (a bug); "
              "see --json notes", file=sys.stderr)
    return 0


def _table(report: Any, map_name: str, drone: str) -> None:
    from rich.console import Console
    from rich.table import Table

    def num(v: float | None, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    t = Table(title=f"{report.requests} requests on {map_name} ({drone}), seed {report.seed}, "
                    f"busy windows on {report.busy_pads} pads; gap: trip time over the best")
    for col in ("planner", "solved", "infeas.", "missed", "trip s", "gap", "max gap", "med ms",
                "p95 ms", "bugs"):
        t.add_column(col, justify="left" if col == "planner" else "right", no_wrap=True)
    refusals = []
    for s in report.stats:
        if s.refused:
            t.add_row(s.planner, "refused", *["-"] * 8)
            refusals.append(f"{s.planner} refused: {s.refused}")
            continue
        t.add_row(s.planner, str(s.solved), str(s.infeasible), str(s.missed),
                  num(s.mean_trip_s, ".1f"),
                  "-" if s.mean_gap is None else f"{100 * s.mean_gap:.2f}%",
                  "-" if s.max_gap is None else f"{100 * s.max_gap:.2f}%",
                  num(s.median_ms, ".2f"), num(s.p95_ms, ".2f"),
                  str(s.violations + s.errors))
    t.caption = "; ".join(refusals) or None
    t.caption_justify = "left"
    console = Console()
    if not console.is_terminal:
        console = Console(width=120)  # a pipe or file gets the whole table, not 80 columns
    console.print(t)
