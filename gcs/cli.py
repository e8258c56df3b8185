"""The ``skyway`` command line: one parser, with each command family in its own module.

Every command takes ``--map``, ``--drone`` and ``--json`` (docs/cli.md). Bad input exits 2 with
one line naming the culprit; an infeasible request exits 3. The pieces the command modules share
with this one (exit codes, ``UsageError``, argparse types) live in ``gcs.cliutil``.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from gcs.cliutil import (
    EXIT_ABORTED,
    EXIT_BAD_INPUT,
    EXIT_BUG,
    EXIT_INFEASIBLE,
    EXIT_OK,
    UsageError,
    common_parser,
    positive_number,
    speedup_value,
)
from links import BadVehicleUrl, LinkError
from maps import MapError
from planners import ProfileError, RequestError

# Re-exported for older importers; the command modules import them from gcs.cliutil.
__all__ = ["EXIT_ABORTED", "EXIT_BAD_INPUT", "EXIT_BUG", "EXIT_INFEASIBLE", "EXIT_OK",
           "UsageError", "build_parser", "common_parser", "main", "positive_number",
           "speedup_value"]

# Each module defines ``register(subparsers, common)``; handlers import heavy libraries lazily so
# that ``skyway --help`` stays fast.
COMMAND_MODULES = (
    "gcs.cmd_map", "gcs.cmd_plan", "gcs.cmd_compare", "gcs.cmd_sim", "gcs.cmd_fly", "gcs.cmd_logs",
    "gcs.cmd_export", "gcs.cmd_gcs", "gcs.cmd_fleet",
)

USER_ERRORS: tuple[type[BaseException], ...] = (
    MapError, ProfileError, RequestError, BadVehicleUrl, LinkError,
)


class _Parser(argparse.ArgumentParser):
    """argparse that exits 2 with one line, never a usage dump on stdout."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_BAD_INPUT, f"skyway: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """The full ``skyway`` parser."""
    parser = _Parser(prog="skyway", description="Drone delivery over a rooftop skyway network.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMAND_MODULES:
        # A fresh parent per module: argparse shares parent actions, so one module's
        # set_defaults(map=...) would otherwise change every command's default.
        importlib.import_module(name).register(sub, common_parser())
    return parser


# Options whose value may start with "-" (a southern latitude: ``--home -33.87,151.21,0``), which
# argparse would otherwise read as an option.
_SIGNED_VALUE_OPTIONS = ("--home",)


def _join_signed_values(argv: Sequence[str]) -> list[str]:
    out: list[str] = []
    it = iter(argv)
    for arg in it:
        if arg in _SIGNED_VALUE_OPTIONS:
            value = next(it, None)
            out.append(arg if value is None else f"{arg}={value}")
        else:
            out.append(arg)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; returns the process exit code."""
    argv = _join_signed_values(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        code = args.func(args)
    except UsageError as exc:
        print(f"skyway: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except USER_ERRORS as exc:
        print(f"skyway: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("skyway: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (``skyway ... | head``): not an error of ours.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_OK
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
