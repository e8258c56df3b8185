"""``skyway sim mavlink`` and ``skyway sim tello``: loopback vehicle simulators for a person."""

from __future__ import annotations

import argparse
from typing import Any

from gcs import sim_mavlink, sim_tello


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add the ``sim`` group and its two simulators."""
    p = sub.add_parser("sim", help="run a loopback vehicle simulator until interrupted")
    group = p.add_subparsers(dest="simulator", metavar="SIMULATOR", parser_class=type(p))
    group.required = True
    from gcs.cliutil import common_parser

    # A fresh parent each: argparse shares a parent's actions, so one simulator's
    # ``set_defaults(map=...)`` would otherwise change the other's default.
    sim_mavlink.register(group, common)
    sim_tello.register(group, common_parser())
