"""``skyway fleet plan``, ``fleet compare`` and ``fleet run``: plan a fleet's orders, and fly
them (docs/fleet.md).

``fleet plan`` reads a fleet file and an order stream (a file, or standard input with
``--orders -``), plans with one strategy and prints the fleet plan JSON (``--json``) or a
table per drone and per order. ``fleet compare`` plans the same orders with every strategy
(or those named) and prints delivered, mean and p95 delivery time, makespan, pad utilisation
and planning time. ``fleet run`` plans with one strategy and flies every drone's legs at once
(``gcs.fleet_run``), then prints each drone's outcome and a summary. Orders that are malformed
or that no drone can serve are rejected with their reason while the rest are planned; a bad
map, fleet or drone file exits 2 naming it.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add ``skyway fleet plan``, ``skyway fleet compare`` and ``skyway fleet run``."""
    from gcs.cmd_map import add_network_options

    top = sub.add_parser("fleet", help="plan orders for a fleet of drones that share pads")
    fsub = top.add_subparsers(dest="fleet_command", metavar="SUBCOMMAND", parser_class=type(top))
    fsub.required = True
    for name, helptext, func in (
        ("plan", "assign orders to drones and plan their legs", cmd_plan),
        ("compare", "plan the same orders with each fleet strategy", cmd_compare),
        ("run", "plan the orders, then fly every drone's legs at once", cmd_run),
    ):
        p = fsub.add_parser(name, parents=[common], help=helptext)
        add_network_options(p)
        p.add_argument("--fleet", required=True, metavar="FILE", help="fleet file (JSON or TOML)")
        p.add_argument("--orders", required=True, metavar="FILE|-",
                       help="orders as JSON Lines ('-': standard input)")
        p.add_argument("--planner", default=None, metavar="NAME",
                       help="single-delivery back-end for legs with stops (default mixed)")
        if name in ("plan", "run"):
            p.add_argument("--strategy", default=None, metavar="NAME",
                           help="fleet strategy: greedy (default), batch, seed")
        if name == "run":
            from gcs.cliutil import speedup_value

            p.add_argument("--speedup", type=speedup_value, default=None, metavar="K|max",
                           help="playback speed: max (default with only sim vehicles) or K "
                                "times real time (default 1 with other vehicles)")
        else:
            p.add_argument("--strategies", default=None, metavar="A,B",
                           help="comma-separated strategies (default: all)")
        p.set_defaults(func=func)


def _load(args: argparse.Namespace) -> tuple[Any, list[Any], list[Any], list[Any], int]:
    """The network, drones, orders, rejected lines and order-line count named by ``args``."""
    from gcs.cliutil import UsageError
    from gcs.cmd_map import load_city
    from maps.network import build_network, without_chargers
    from planners.energy import DEFAULT_PROFILE, load_profile
    from planners.fleet_model import FleetError, parse_orders, read_fleet, read_lines
    from planners.registry import backends, default_planner

    planner = args.planner or default_planner()
    if planner not in {b.name for b in backends()}:
        msg = f"--planner: unknown planner {planner!r}"
        raise UsageError(msg)
    args.planner = planner
    city = load_city(args)
    default = load_profile(args.drone or city.drone or DEFAULT_PROFILE)
    nodes = {b.id for b in city.buildings}
    try:
        drones = read_fleet(args.fleet, nodes, default)
        lines = read_lines(args.orders, sys.stdin.read)
    except FleetError as exc:
        raise UsageError(str(exc)) from exc
    # One network for the fleet, for its widest drone: a corridor clear for it is clear for all.
    width = args.width or max(d.profile.width_m for d in drones)
    rng = args.max_range
    max_range = city.max_range_m if rng is None else (None if rng == float("inf") else rng)
    graph = build_network(city, width_m=width, clearance_m=args.clearance or 0.0,
                          max_range_m=max_range)
    if args.no_charging:
        graph = without_chargers(graph)
    orders, rejected, count = parse_orders(lines, graph)
    return graph, drones, orders, rejected, count


def _run(args: argparse.Namespace, strategy: str, loaded: tuple[Any, ...]) -> Any:
    from gcs.cliutil import UsageError
    from planners.fleet import plan_fleet
    from planners.fleet_model import FleetError

    graph, drones, orders, rejected, count = loaded
    try:
        return plan_fleet(graph, drones, orders, strategy=strategy, planner=args.planner,
                          rejected=rejected, order_lines=count)
    except FleetError as exc:
        raise UsageError(str(exc)) from exc


def cmd_plan(args: argparse.Namespace) -> int:
    """Plan the orders with one strategy; print the fleet plan."""
    from planners.fleet import DEFAULT_STRATEGY

    loaded = _load(args)
    fp = _run(args, args.strategy or DEFAULT_STRATEGY, loaded)
    if args.json:
        print(json.dumps(fp.to_json()))
    else:
        _print_plan(fp, loaded[1])
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    """Plan with one strategy, then fly the plan; exit 4 when any assigned order is not
    delivered."""
    from gcs.fleet_cli import run_and_report

    return run_and_report(args, _load(args), lambda strategy, loaded: _run(args, strategy,
                                                                          loaded))


def cmd_compare(args: argparse.Namespace) -> int:
    """Plan the same orders with each strategy; print a table (or JSON) of their figures."""
    from gcs.cliutil import UsageError
    from planners.fleet import strategies, summarise

    known = [s.name for s in strategies()]
    names = known if args.strategies is None else [
        t.strip() for t in args.strategies.split(",") if t.strip()]
    for n in names:
        if n not in known:
            msg = f"--strategies: unknown strategy {n!r}; available: {', '.join(known)}"
            raise UsageError(msg)
    loaded = _load(args)
    graph = loaded[0]
    slots = {str(v): d["pad"].slots for v, d in graph.nodes(data=True)}
    rows = [summarise(_run(args, n, loaded), slots) for n in names]
    if args.json:
        print(json.dumps([r.to_json() for r in rows]))
        return 0
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"fleet strategies: {len(loaded[1])} drones, {rows[0].orders} orders "
                    "(served: delivered; times in s)")
    for col in ("strategy", "served", "mean s", "p95 s", "makespan", "pad use",
                "plan ms", "ms/ord"):
        t.add_column(col, justify="left" if col == "strategy" else "right")
    for r in rows:
        t.add_row(r.strategy, f"{r.delivered}/{r.orders}", _num(r.mean_delivery_s),
                  _num(r.p95_delivery_s), f"{r.makespan_s:.1f}", f"{r.pad_utilisation:.1%}",
                  f"{r.plan_ms:.0f}", f"{r.ms_per_order:.1f}")
    Console().print(t)
    return 0


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f}"


def _print_plan(fp: Any, drones: list[Any]) -> None:
    """A table per drone (its legs in order) and one of the orders."""
    from rich.console import Console
    from rich.table import Table

    console = Console()
    for d in drones:
        t = Table(title=f"drone {d.id} ({d.profile.name}, from {d.start})")
        for col in ("order", "from", "to", "lift-off s", "SoC", "stops", "touchdown s",
                    "payload kg"):
            t.add_column(col, justify="left" if col in ("order", "from", "to") else "right")
        for a in fp.assignments:
            if a.drone != d.id:
                continue
            for leg in a.legs:
                t.add_row(a.order or "(move)", leg.source, leg.destination,
                          f"{leg.depart_s:.1f}", f"{leg.soc:.3f}", str(len(leg.plan.stops)),
                          f"{leg.touchdown_s:.1f}", f"{leg.payload_kg:g}")
        console.print(t)
    t = Table(title="orders")
    for col in ("order", "drone", "delivered s", "outcome"):
        t.add_column(col)
    for a in fp.assignments:
        if a.order is not None:
            t.add_row(a.order, a.drone, f"{fp.delivery_s[a.order]:.1f}",
                      f"touchdown {a.legs[-1].touchdown_s:.1f} s")
    for r in fp.rejected:
        t.add_row(r.order or f"line {r.line}", "", "", f"rejected: {r.reason}")
    console.print(t)
    mean = fp.mean_delivery_s
    console.print(f"{fp.delivered}/{fp.orders} delivered, mean delivery "
                  f"{'-' if mean is None else f'{mean:.1f} s'}, makespan {fp.makespan_s:.1f} s, "
                  f"planned in {fp.plan_ms:.0f} ms ({fp.strategy})")
