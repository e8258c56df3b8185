"""``skyway plan`` and ``skyway planners``: plan deliveries on a map's network, list back-ends.

``skyway plan --from A --to B`` plans one request and prints a table of legs and stops (or the
plan JSON of docs/plans.md with ``--json``); ``skyway plan --batch FILE`` plans the JSON
Lines requests of FILE, loading the map and building the network once, and writes one plan JSON
per line, in order. Every plan goes through planners.verify before it is printed: a violation
is a bug in the back-end, reported on stderr with exit 1.

Exit codes: 0 planned; 2 bad input (an option, a batch line, or an unknown node on the command
line); 3 infeasible (``{"feasible": false, "reason": ...}``); in batch mode, 3 when any request
was infeasible (its line says why; an unknown node there is reported the same way, so that one
typo does not stop the batch), 1 when a plan failed verification.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from gcs.cliutil import EXIT_BUG, EXIT_INFEASIBLE


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add ``skyway plan`` and ``skyway planners``."""
    from gcs.cmd_map import add_network_options

    p = sub.add_parser("plan", parents=[common], help="plan a delivery (or a batch of them)")
    add_network_options(p)
    add_request_options(p, required=False)
    p.add_argument("--depart", type=float, default=0.0, metavar="S",
                   help="departure, seconds after the epoch")
    p.add_argument("--deadline", type=float, default=None, metavar="S",
                   help="latest arrival, seconds after the epoch")
    p.add_argument("--batch", metavar="FILE", default=None,
                   help="JSON Lines of requests; one plan JSON per line on stdout")
    p.set_defaults(func=cmd_plan)

    q = sub.add_parser("planners", parents=[common], help="list the planner back-ends")
    q.set_defaults(func=cmd_planners)


def add_request_options(p: argparse.ArgumentParser, *, required: bool) -> None:
    """The request options ``plan``, ``fly`` and ``export`` share: --from, --to, --planner,
    --payload, --soc."""
    p.add_argument("--from", dest="source", required=required, metavar="A",
                   help="source rooftop (node id)")
    p.add_argument("--to", dest="destination", required=required, metavar="B",
                   help="destination rooftop (node id)")
    p.add_argument("--planner", default=None, metavar="NAME",
                   help="back-end (see `skyway planners`; default mixed, else exact)")
    p.add_argument("--payload", type=float, default=0.0, metavar="KG", help="payload in kg")
    p.add_argument("--soc", type=float, default=1.0, metavar="X", help="SoC at departure (0-1)")


def cmd_planners(args: argparse.Namespace) -> int:
    """Print every back-end with its one-line summary."""
    from planners.registry import backends

    rows = [(b.name, b.summary) for b in backends()]
    if args.json:
        print(json.dumps([{"name": n, "summary": s} for n, s in rows]))
        return 0
    width = max(len(n) for n, _ in rows)
    for name, summary in rows:
        print(f"{name:<{width}}  {summary}")
    return 0


def cmd_plan(args: argparse.Namespace) -> int:
    """Plan one request or a batch; see the module docstring for the exit codes."""
    from gcs.cliutil import UsageError

    if args.batch is not None:
        if args.source or args.destination:
            msg = "--batch takes its requests from the file: drop --from/--to"
            raise UsageError(msg)
        lines = _read_batch(args.batch)
    elif not args.source or not args.destination:
        msg = "plan needs --from and --to (or --batch FILE)"
        raise UsageError(msg)

    from gcs.cmd_map import network_from_args
    from planners.plan import Request
    from planners.registry import default_planner, make_planner

    name = args.planner or default_planner()
    _city, graph, profile = network_from_args(args)
    try:
        planner = make_planner(name, graph, profile)
    except KeyError as exc:
        raise UsageError(str(exc.args[0])) from exc

    if args.batch is not None:
        return _run_batch(planner, graph, profile, lines)

    request = Request(source=args.source, destination=args.destination,
                      payload_kg=args.payload, soc=args.soc, depart_s=args.depart,
                      deadline_s=args.deadline)
    for field, node in (("--from", request.source), ("--to", request.destination)):
        if node not in graph:
            msg = f"{field}: unknown node {node!r} on map {graph.graph.get('name', args.map)!r}"
            raise UsageError(msg)
    result = planner.plan(request)
    if not result.feasible:
        if args.json:
            print(json.dumps(result.to_json()))
        else:
            print(f"infeasible: {result.reason}")  # type: ignore[union-attr]
        return EXIT_INFEASIBLE
    bugs = _check(result, graph, profile, request)
    if bugs:
        return EXIT_BUG
    if args.json:
        print(json.dumps(result.to_json()))
    else:
        _print_plan(result)
    return 0


def _read_batch(path: str) -> list[tuple[int, Any]]:
    """The batch file's requests as (line number, request); a bad line names its number."""
    from gcs.cliutil import UsageError
    from planners.plan import Request

    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
    except OSError as exc:
        msg = f"--batch {path}: cannot read ({exc.strerror})"
        raise UsageError(msg) from exc
    out: list[tuple[int, Any]] = []
    for no, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            raw = json.loads(line)
        except json.JSONDecodeError as exc:
            msg = f"{path}:{no}: not a JSON object ({exc.msg})"
            raise UsageError(msg) from exc
        out.append((no, Request.from_json(raw, where=f"{path}:{no}")))
    return out


def _run_batch(planner: Any, graph: Any, profile: Any, lines: list[tuple[int, Any]]) -> int:
    """Plan every request in order, one JSON line each. A back-end with once-per-network work
    (``planners.Prepares``) does it first, so no request's ``solve_ms`` carries it."""
    from planners.registry import Prepares

    if len(lines) > 1 and isinstance(planner, Prepares):
        planner.prepare()
    code = 0
    for _no, request in lines:
        result = planner.plan(request)
        if result.feasible:
            if _check(result, graph, profile, request):
                return EXIT_BUG
        else:
            code = EXIT_INFEASIBLE
        print(json.dumps(result.to_json()), flush=True)
    return code


def _check(plan: Any, graph: Any, profile: Any, request: Any) -> bool:
    """Run the independent checker; print any violation on stderr as a bug. True when bad."""
    from planners.verify import verify

    bad = verify(plan, graph, profile, request)
    if bad:
        print(f"skyway: bug: planner {plan.planner!r} returned a plan that breaks the model "
              f"({request.source} -> {request.destination}):", file=sys.stderr)
        for v in bad:
            print(f"  {v}", file=sys.stderr)
    return bool(bad)


def _print_plan(plan: Any) -> None:
    """The plan as a rich table of lift-off, stops (SoC in and out) and arrival, then its legs."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{plan.source} -> {plan.destination} ({plan.planner})")
    for col in ("step", "node", "at s", "SoC", "wait s", "charge s", "off s", "SoC off"):
        table.add_column(col, justify="left" if col in ("step", "node") else "right")
    table.add_row("lift-off", plan.source, f"{plan.depart_s:.1f}", "", "", "", "", "")
    for k, stop in enumerate(plan.stops):
        table.add_row(f"stop {k + 1}", stop.node, f"{stop.arrive_s:.1f}",
                      f"{stop.soc_arrive:.3f}", f"{stop.wait_s:.1f}", f"{stop.charge_s:.1f}",
                      f"{stop.depart_s:.1f}", f"{stop.soc_depart:.3f}")
    soc_end = "" if plan.soc_arrive is None else f"{plan.soc_arrive:.3f}"
    table.add_row("arrive", plan.destination, f"{plan.arrive_s:.1f}", soc_end, "", "", "", "")
    # Legs: the path cut at the stops, in order.
    legs: list[list[str]] = [[plan.path[0]]]
    marks = [s.node for s in plan.stops]
    for node in plan.path[1:]:
        legs[-1].append(node)
        if len(legs) <= len(marks) and node == marks[len(legs) - 1]:
            legs.append([node])
    console = Console()
    console.print(table)
    for k, leg in enumerate(legs, start=1):
        console.print(f"leg {k}: {' > '.join(leg)}")
    console.print(f"flight {plan.flight_s:.1f} s, charge {plan.charge_s:.1f} s, wait "
                  f"{plan.wait_s:.1f} s, {len(plan.stops)} stop(s); solved in "
                  f"{plan.solve_ms:.1f} ms")
    if getattr(plan, "fallback", None):
        console.print(f"(planned by the {plan.fallback} fallback: the {plan.planner} candidate "
                      "stage found no schedule)")
