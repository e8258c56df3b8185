"""What the ``skyway`` parser and every command module share: exit codes, the usage error, the
argparse types and the options every command takes.

A module of its own, below both sides: ``gcs.cli`` loads the ``gcs.cmd_*`` modules to build
its parser, and they import these from here, not from ``gcs.cli`` (no import circle).
Exit codes (docs/cli.md): 0 success, 1 a bug (a plan that fails its own verification), 2 bad
input, 3 infeasible request, 4 delivery aborted.
"""

from __future__ import annotations

import argparse
import math

EXIT_OK = 0
EXIT_BUG = 1
EXIT_BAD_INPUT = 2
EXIT_INFEASIBLE = 3
EXIT_ABORTED = 4


class UsageError(ValueError):
    """A command-line value is wrong; the message names the option."""


def positive_number(text: str) -> float:
    """An argparse type: a finite number > 0 (speedups, timeouts, factors)."""
    try:
        value = float(text)
    except ValueError:
        msg = f"not a number: {text!r}"
        raise argparse.ArgumentTypeError(msg) from None
    if not (value > 0 and math.isfinite(value)):
        msg = f"must be a number > 0, got {text}"
        raise argparse.ArgumentTypeError(msg)
    return value


def speedup_value(text: str) -> float:
    """An argparse type: ``--speedup``, a finite number > 0, or ``max`` (``math.inf``)."""
    from gcs.simtime import parse_speedup

    try:
        value = parse_speedup(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return math.inf if value is None else value


def common_parser() -> argparse.ArgumentParser:
    """The options every command takes."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--map", default="sydney-cbd", metavar="NAME|PATH",
                   help="bundled map name (sydney-cbd, testbed) or a GeoJSON/OSM file")
    p.add_argument("--drone", default=None, metavar="NAME|PATH",
                   help="drone profile name or a JSON/TOML profile file")
    p.add_argument("--json", action="store_true", help="machine-readable output on stdout")
    return p
