"""``skyway export``: a planned delivery written as a QGC ``.plan`` or WPL mission
(gcs/export.py)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from gcs.cliutil import EXIT_OK
from gcs.decide import runner_options
from gcs.delivery_cli import (
    add_delivery_options,
    delivery_network,
    plan_delivery,
    report_infeasible,
)


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add ``export``."""
    ex = sub.add_parser("export", parents=[common],
                        help="write a planned delivery as a QGC .plan or WPL mission")
    add_delivery_options(ex)
    ex.add_argument("--format", dest="fmt", choices=("qgc-plan", "wpl"), default="qgc-plan")
    ex.add_argument("--ground-amsl", type=float, default=0.0, metavar="M",
                    help="the ground under the map, metres AMSL: home's altitude in the "
                         "mission (default 0; altitudes are above home either way)")
    ex.add_argument("--out", type=Path, default=None, metavar="FILE",
                    help="output file (default: stdout)")
    ex.set_defaults(func=_cmd_export)


def _cmd_export(args: argparse.Namespace) -> int:
    from gcs.export import export_text
    from planners.plan import Plan

    _city, graph, profile = delivery_network(args)
    _, _, result = plan_delivery(args, graph, profile)
    if not isinstance(result, Plan):
        return report_infeasible(args, result)
    clearance = runner_options(graph, clearance_m=args.fly_clearance).clearance_m
    text = export_text(result, graph, profile, fmt=args.fmt, clearance_m=clearance,
                       ground_amsl=args.ground_amsl)
    if args.out is None:
        sys.stdout.write(text)
        return EXIT_OK
    try:
        args.out.write_text(text, encoding="utf-8")
    except OSError as exc:
        from gcs.cliutil import UsageError

        raise UsageError(f"--out: cannot write {args.out} ({exc.strerror})") from None
    if args.json:
        import json

        print(json.dumps({"out": str(args.out), "format": args.fmt, "path": list(result.path),
                          "stops": [s.node for s in result.stops]}))
    else:
        print(f"wrote {args.fmt} for {' -> '.join(result.path)} to {args.out}")
    return EXIT_OK
