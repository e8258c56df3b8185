"""``skyway compare``: seeded random requests through several planner back-ends, side by side.

A rich progress bar (on stderr) while it runs, then a table on stdout, or with ``--json`` the
report of ``planners.compare.compare``. A back-end that refuses the map (``milp`` on a large
one) shows its reason in the table. ``--matrix`` runs planners.matrix's cells instead (busy
shares x starting-SoC floors, on this map and drone): median, p95 and max ms, solved, misses
and gap to ``exact`` per cell and back-end.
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
    p.add_argument("--matrix", action="store_true",
                   help="run the planner matrix on this map and drone: every busy share of "
                        "--busy times every starting-SoC floor of --soc-low, --requests each")
    p.add_argument("--busy", default="0,0.1,0.3", metavar="F,F",
                   help="with --matrix: shares of busy pads (default 0,0.1,0.3)")
    p.add_argument("--soc-low", default="0.35,1", metavar="X,X",
                   help="with --matrix: starting SoC drawn from [X, 1] per cell (default 0.35,1)")
    p.add_argument("--max-payload", type=float, default=None, metavar="KG",
                   help="with --matrix: payloads drawn from [0, KG] (default a quarter of the "
                        "drone's mass)")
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
    if args.matrix:
        return _matrix(args, names)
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


def _fractions(option: str, text: str, *, low_open: bool) -> list[float]:
    """The comma-separated numbers of ``option``, each in [0, 1] ((0, 1] when ``low_open``)."""
    from gcs.cliutil import UsageError

    out = []
    for part in text.split(","):
        try:
            v = float(part)
        except ValueError:
            msg = f"{option}: {part.strip()!r} is not a number"
            raise UsageError(msg) from None
        if not (0.0 < v <= 1.0 if low_open else 0.0 <= v <= 1.0):
            msg = f"{option}: {v:g} is not in {'(0, 1]' if low_open else '[0, 1]'}"
            raise UsageError(msg)
        out.append(v)
    return out


def _matrix(args: argparse.Namespace, names: list[str]) -> int:
    """``compare --matrix``: planners.matrix's cells on the user's map and drone."""
    from gcs.cliutil import UsageError

    busy = _fractions("--busy", args.busy, low_open=False)
    lows = _fractions("--soc-low", args.soc_low, low_open=True)
    if args.max_payload is not None and args.max_payload < 0:
        msg = f"--max-payload must be >= 0, got {args.max_payload:g}"
        raise UsageError(msg)

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn
    from rich.table import Table

    from gcs.cmd_map import network_from_args
    from planners.matrix import HEADER, Cell, CellStats, row_cells, run_cell

    city, graph, profile = network_from_args(args)
    if graph.number_of_nodes() < 2:
        msg = f"--map: {city.name!r} has {graph.number_of_nodes()} rooftop(s); compare needs 2"
        raise UsageError(msg)
    cells = [Cell(city=city.name, graph=graph, profile=profile, busy_fraction=b,
                  max_payload_kg=args.max_payload, soc_low=lo, requests=args.requests,
                  seed=args.seed) for b in busy for lo in lows]
    rows: list[CellStats] = []
    err = Console(stderr=True)
    with Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=err, transient=True) as bar:
        task = bar.add_task(f"matrix on {city.name}",
                            total=len(cells) * len(names) * args.requests)
        for cell in cells:
            rows += run_cell(cell, names, tick=lambda: bar.advance(task))
    if args.json:
        json.dump({"map": city.name, "drone": profile.name, "requests": args.requests,
                   "seed": args.seed, "cells": [r.to_json() for r in rows]}, sys.stdout)
        sys.stdout.write("\n")
    else:
        t = Table(title=f"planner matrix on {city.name} ({profile.name}), {args.requests} "
                        f"requests per cell, seed {args.seed}; gap: trip time over exact's")
        for k, col in enumerate(HEADER):
            t.add_column(col, justify="left" if k < 5 else "right", no_wrap=True)
        for r in rows:
            t.add_row(*row_cells(r))
        left_out = sorted(set(names) - {r.planner for r in rows})
        t.caption = f"refused this map: {', '.join(left_out)}" if left_out else None
        console = Console()
        if not console.is_terminal:
            console = Console(width=160)
        console.print(t)
    bad = sum(r.violations for r in rows)
    if bad:
        print(f"skyway: warning: {bad} plan(s) failed verification (a bug)", file=sys.stderr)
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
