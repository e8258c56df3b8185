"""``skyway gcs``: the Textual ground station (gcs/tui/)."""

from __future__ import annotations

import argparse
from typing import Any

from gcs.cliutil import positive_number


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add ``skyway gcs [--vehicle URL]... [--speedup K] [--from A] [--to B] [--planner NAME]``."""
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
    add_network_options(p)
    p.set_defaults(func=cmd_gcs)


def cmd_gcs(args: argparse.Namespace) -> int:
    """Load the map, build the network and run the ground station until the user quits."""
    from gcs.cliutil import UsageError
    from gcs.cmd_map import network_from_args
    from gcs.tui.app import GcsSetup, SkywayApp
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
    setup = GcsSetup(city=city, graph=graph, profile=profile,
                     vehicles=tuple(args.vehicle or ("sim",)), speedup=args.speedup,
                     source=source or "", destination=destination or "", planner=planner)
    SkywayApp(setup).run()
    return 0
