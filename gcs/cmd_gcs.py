"""``skyway gcs``: the Textual ground station (gcs/tui/); with ``--fleet``, the fleet view."""

from __future__ import annotations

import argparse
from typing import Any

from gcs.cliutil import positive_number


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add ``skyway gcs [--vehicle URL]... [--speedup K] [--from A] [--to B] [--planner NAME]
    [--fleet F [--orders F] [--strategy NAME]]``."""
    from gcs.cmd_map import add_network_options

    p = sub.add_parser(
        "gcs", parents=[common], help="the Textual ground station: plan, fly and watch",
        description="Open the ground station on the map with the given vehicles connected "
        "(default: the in-process simulated vehicle) and a delivery ready to plan.",
    )
    p.add_argument("--vehicle", action="append", default=None, metavar="URL",
                   help="vehicle URL to connect at start (sim, mavlink:<conn>, tello:<ip>); "
                   "repeat for several (default: sim)")
    p.add_argument("--speedup", type=positive_number, default=10.0, metavar="K",
                   help="simulators run K times faster than real time (default 10)")
    p.add_argument("--from", dest="source", default=None, metavar="A",
                   help="pre-filled source node (default: a pair that needs a stop or two)")
    p.add_argument("--to", dest="destination", default=None, metavar="B",
                   help="pre-filled destination node")
    p.add_argument("--planner", default=None, metavar="NAME", help="pre-selected back-end")
    p.add_argument("--fleet", default=None, metavar="FILE",
                   help="fly this fleet of sim drones (JSON or TOML, as 'skyway fleet run') "
                   "and watch it in the fleet view")
    p.add_argument("--orders", default=None, metavar="FILE",
                   help="with --fleet: the orders to plan first (JSON Lines); more can be "
                   "typed or loaded while the fleet flies")
    p.add_argument("--strategy", default=None, metavar="NAME",
                   help="with --fleet: the fleet strategy for --orders (default greedy)")
    add_network_options(p)
    p.set_defaults(func=cmd_gcs)


def cmd_gcs(args: argparse.Namespace) -> int:
    """Load the map, build the network and run the ground station until the user quits."""
    from gcs.tui.app import SkywayApp

    SkywayApp(gcs_setup(args)).run()
    return 0


def gcs_setup(args: argparse.Namespace) -> Any:
    """What the ground station opens on (``gcs.tui.base.GcsSetup``), from the options;
    bad input is a ``UsageError``."""
    from gcs.cliutil import UsageError
    from gcs.cmd_map import network_from_args
    from gcs.tui.base import GcsSetup
    from gcs.tui.demo import demo_pair
    from planners.registry import backends, default_planner

    if args.json:
        msg = "--json: the ground station is interactive; use 'skyway fly --json' instead"
        raise UsageError(msg)
    city, graph, profile = network_from_args(args)
    names = [b.name for b in backends()]
    if args.planner is not None and args.planner not in names:
        msg = f"--planner: unknown planner {args.planner!r}; available: {', '.join(names)}"
        raise UsageError(msg)
    for opt, node in (("--from", args.source), ("--to", args.destination)):
        if node is not None and node not in graph:
            msg = f"{opt}: no node {node!r} in map {city.name!r}"
            raise UsageError(msg)
    planner = args.planner or default_planner()
    source, destination = args.source, args.destination
    if source is None or destination is None:
        from gcs.runner import RunnerOptions, planning_profile

        pair = demo_pair(graph, planning_profile(profile, RunnerOptions().reserve_margin), planner)
        if pair is not None:
            source = source or pair[0]
            destination = destination or pair[1]
    fleet = None
    if args.fleet is not None:
        city, graph, fleet = fleet_setup(args, planner)
    elif args.orders is not None or args.strategy is not None:
        msg = "--orders/--strategy: give the fleet they are for with --fleet"
        raise UsageError(msg)
    default = () if fleet is not None else ("sim",)
    setup = GcsSetup(city=city, graph=graph, profile=profile,
                     vehicles=tuple(args.vehicle or default), speedup=args.speedup,
                     source=source or "", destination=destination or "", planner=planner,
                     fleet=fleet)
    return setup


def fleet_setup(args: argparse.Namespace, planner: str) -> tuple[Any, Any, Any]:
    """The map, network and ``gcs.fleet_session.FleetSetup`` of ``--fleet`` and ``--orders``:
    the network built for the fleet's widest drone, the orders planned with ``--strategy``
    (with the reserve the runners keep in flight, as ``skyway fleet run`` plans)."""
    from gcs.cliutil import UsageError
    from gcs.cmd_map import network_from_args
    from gcs.fleet_run import in_process, planning_drones
    from gcs.fleet_session import FleetSetup
    from planners.fleet import DEFAULT_STRATEGY, plan_fleet
    from planners.fleet_model import FleetError, parse_orders, read_fleet, read_lines

    city, graph, profile = network_from_args(args)
    if args.orders == "-":
        msg = "--orders -: the ground station reads the terminal; give a file"
        raise UsageError(msg)
    try:
        drones = read_fleet(args.fleet, {b.id for b in city.buildings}, profile)
        widest = max(d.profile.width_m for d in drones)
        if args.width is None and widest > profile.width_m:
            args.width = widest  # a corridor clear for the widest drone is clear for all
            city, graph, profile = network_from_args(args)
        lines = read_lines(args.orders, lambda: "") if args.orders else []
        orders, rejected, count = parse_orders(lines, graph)
        other = next((d for d in drones if not in_process(d.vehicle)), None)
        if other is not None:
            msg = (f"--fleet: drone {other.id!r} flies {other.vehicle}; the ground station "
                   "flies fleets of sim drones ('skyway fleet run' flies the others)")
            raise UsageError(msg)
        planning = planning_drones(drones)
        fp = plan_fleet(graph, planning, orders, strategy=args.strategy or DEFAULT_STRATEGY,
                        planner=planner, rejected=rejected, order_lines=count)
    except FleetError as exc:
        raise UsageError(str(exc)) from exc
    from pathlib import Path

    setup = FleetSetup(drones=tuple(drones), planning=tuple(planning), plan=fp,
                       orders=tuple(orders), planner=planner, name=Path(args.fleet).stem)
    return city, graph, setup
