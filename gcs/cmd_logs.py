"""``skyway logs list|show``: the flight logs (gcs/flightlog.py, docs/flightlog.md) as tables
or JSON."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

from gcs.cliutil import EXIT_OK

if TYPE_CHECKING:
    from gcs.flightlog import FlightSummary


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add ``logs`` (list, show)."""
    logs = sub.add_parser("logs", help="list flight logs, or show one")
    group = logs.add_subparsers(dest="logs_command", metavar="ACTION", parser_class=type(logs))
    group.required = True
    ls = group.add_parser("list", parents=[common], help="every flight log, oldest first")
    ls.set_defaults(func=_cmd_logs_list)
    show = group.add_parser("show", parents=[common],
                            help="planned vs flown time, SoC per stop, events")
    show.add_argument("flight_id", metavar="ID", help="a flight id (or a unique prefix)")
    show.add_argument("--events", action="store_true", help="list every event too")
    show.set_defaults(func=_cmd_logs_show)


def _cmd_logs_list(args: argparse.Namespace) -> int:
    import json

    from gcs.flightlog import flights_dir, list_logs

    logs = list_logs()
    if args.json:
        print(json.dumps([s.to_json() for s in logs]))
        return EXIT_OK
    if not logs:
        print(f"no flight logs in {flights_dir()}")
        return EXIT_OK
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"flight logs in {flights_dir()}")
    for col in ("id", "from", "to", "vehicle", "outcome", "planned s", "flown s", "stops",
                "events"):
        t.add_column(col)
    for s in logs:
        t.add_row(s.id, s.source, s.destination, s.vehicle, s.outcome, _f(s.planned_s),
                  _f(s.flown_s), str(len(s.stops)), str(s.records))
    Console().print(t)
    return EXIT_OK


def _f(v: float | None, spec: str = ".1f") -> str:
    return "-" if v is None else format(v, spec)


def _cmd_logs_show(args: argparse.Namespace) -> int:
    import json

    from gcs.cliutil import UsageError
    from gcs.flightlog import FlightLogError, find_log, read_log, summarize

    try:
        path = find_log(args.flight_id)
        summary = summarize(path)
    except FlightLogError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        out = summary.to_json()
        if args.events:
            out["records"] = read_log(path)
        print(json.dumps(out))
        return EXIT_OK
    _print_summary(summary, read_log(path) if args.events else None)
    return EXIT_OK


def _print_summary(s: FlightSummary, records: list[dict[str, Any]] | None) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console()
    con.print(f"[bold]{s.id}[/]  {s.source} -> {s.destination}  vehicle {s.vehicle}  "
              f"planner {s.planner}")
    con.print(f"outcome: {s.outcome}" + (f" ({s.reason})" if s.reason else ""))
    con.print(f"planned {_f(s.planned_s)} s, flown {_f(s.flown_s)} s, final SoC "
              f"{_f(s.soc_final, '.1%')}")
    t = Table(title="stops")
    for col in ("node", "arrive s", "SoC in (plan)", "SoC out (plan)", "depart s"):
        t.add_column(col)
    for st in s.stops:
        t.add_row(st.node, _f(st.arrive_s), f"{_f(st.soc_arrive, '.1%')} "
                  f"({_f(st.planned_soc_arrive, '.1%')})", f"{_f(st.soc_depart, '.1%')} "
                  f"({_f(st.planned_soc_depart, '.1%')})", _f(st.depart_s))
    con.print(t)
    con.print("events: " + ", ".join(f"{k} {n}" for k, n in sorted(s.events.items())))
    if s.tlog:
        con.print(f"tlog: {s.tlog}")
    if records:
        for r in records:
            if r.get("kind") in ("progress", "charging"):
                continue
            con.print(f"  {_f(r.get('t'))}  {r.get('kind')}  "
                      + ", ".join(f"{k}={v}" for k, v in r.items()
                                  if k not in ("kind", "t", "wall", "plan")), highlight=False)
