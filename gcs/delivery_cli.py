"""The delivery options and steps ``skyway fly`` and ``skyway export`` share: the request and
network flags, the network they name, the checked request planned, and the infeasible report."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING, Any

from gcs.cliutil import EXIT_INFEASIBLE
from planners.registry import default_planner

if TYPE_CHECKING:
    from planners.energy import DroneProfile
    from planners.plan import Request


def add_delivery_options(p: argparse.ArgumentParser) -> None:
    """The request, clearance, reserve-margin and network options of ``fly`` and ``export``."""
    from gcs.cmd_plan import add_request_options

    add_request_options(p, required=True)
    p.add_argument("--fly-clearance", type=float, default=None, metavar="M",
                   help="flight height above the roofs (default: the map's, else 2 m)")
    p.add_argument("--reserve-margin", type=float, default=0.1, metavar="X",
                   help="plan to the drone's reserve plus X of SoC, scaled by the "
                        "payload's drain (default 0.1; 0.15 with 20 kg on cbd-demo): the model "
                        "prices hops and stops but not the source take-off, the destination "
                        "landing, braking, accelerating and turns (up to 0.074 SoC without a "
                        "parcel on Sydney, 0.111 with 20 kg; bench/margin.py)")
    from gcs.cmd_map import add_network_options

    add_network_options(p)


def delivery_network(args: argparse.Namespace) -> tuple[Any, Any, DroneProfile]:
    """``(city, graph, profile)`` for the command's ``--map`` and ``--drone``."""
    from gcs.cmd_map import network_from_args

    return network_from_args(args)


def plan_delivery(
    args: argparse.Namespace, graph: Any, profile: DroneProfile,
) -> tuple[str, Request, Any]:
    """Check the request against the network and plan it."""
    from gcs.cliutil import UsageError
    from planners.plan import Request
    from planners.registry import make_planner

    for opt, node in (("--from", args.source), ("--to", args.destination)):
        if node not in graph:
            msg = f"{opt}: unknown node {node!r} on map {graph.graph.get('name', '?')!r}"
            raise UsageError(msg)
    from gcs.runner import planning_profile

    name = args.planner or default_planner()
    request = Request(source=args.source, destination=args.destination,
                      payload_kg=args.payload, soc=args.soc)
    if not 0.0 <= args.reserve_margin < 1.0 - profile.reserve:
        top = 1.0 - profile.reserve
        msg = f"--reserve-margin must be in [0, {top:.2f}), got {args.reserve_margin}"
        raise UsageError(msg)
    if args.fly_clearance is not None and args.fly_clearance < 0:
        msg = f"--fly-clearance must be >= 0, got {args.fly_clearance}"
        raise UsageError(msg)
    try:
        planner = make_planner(name, graph, planning_profile(profile, args.reserve_margin,
                                                             payload_kg=args.payload))
    except KeyError as exc:
        raise UsageError(f"--planner: {exc.args[0]}") from None
    return name, request, planner.plan(request)


def report_infeasible(args: argparse.Namespace, result: Any) -> int:
    """Print why ``result`` is infeasible (and its JSON with ``--json``); the exit code."""
    import json

    if args.json:
        print(json.dumps(result.to_json()))
    print(f"skyway: infeasible: {result.reason}", file=sys.stderr)
    return EXIT_INFEASIBLE
