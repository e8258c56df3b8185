"""A corpus of seeded runner flights on simulated time: what the mission runner does, recorded.

Fifteen flights on the bundled Sydney map, flown by ``gcs.simflight.simulate`` at max speed:
the seeded deliveries of bench/margin.py (0 to 3+ planned stops), two of them against a
headwind (replans, diverts), the two-stop delivery with a pad turning busy mid-flight, with one
turning busy on the way in to a stop, with an abort, with a SITL-like battery (resets), with a
Tello-like battery (drains) and under the hover roof policy. Per
flight the corpus keeps the outcome, every event that is not ``progress`` or ``charging`` in
full, the event count per kind, and a digest of all event records (wall-clock fields left out).
``tests/test_runner_corpus.py`` replays them and compares: the runner's refactors must leave
every flight identical.

Write it (before a refactor, never to make a failing comparison pass):
``.venv/bin/python -m tests.helpers_corpus --write`` (about 20 s).
"""

from __future__ import annotations

import argparse
import collections
import hashlib
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs.runner import Event, LegStarted, MissionRunner, Progress, RunnerOptions, planning_profile
from gcs.simflight import SimFlight, simulate
from planners.plan import Plan, Request
from planners.registry import default_planner, make_planner
from tests.helpers_flights import MARGIN, sydney_network, two_stop_request

CORPUS = Path(__file__).resolve().parent / "data" / "runner_corpus.json"
QUIET = ("progress", "charging")

Hook = Callable[[MissionRunner, Event], None]


@dataclass(frozen=True)
class Case:
    """One corpus flight: a request (None: the two-stop delivery) and how it is flown."""

    name: str
    request: Request | None = None
    headwind: float = 1.0
    battery: str = "charges"
    roof_landing: str = "land"
    hook: str | None = None  # a name in HOOKS


def _busy_first_stop(plan: Plan) -> Hook:
    marked: list[bool] = []

    def hook(runner: MissionRunner, ev: Event) -> None:
        if isinstance(ev, LegStarted) and not marked:
            marked.append(True)
            runner.mark_busy(plan.stops[0].node, (0.0, 1e6))

    return hook


def _busy_on_the_way_in(plan: Plan) -> Hook:
    first = plan.stops[0].node
    marked: list[bool] = []

    def hook(runner: MissionRunner, ev: Event) -> None:
        if isinstance(ev, LegStarted) and ev.to == first and not marked:
            marked.append(True)
            runner.mark_busy(first, (runner.now(), runner.now() + 3600.0))

    return hook


def _abort_mid_leg(plan: Plan) -> Hook:
    done: list[bool] = []

    def hook(runner: MissionRunner, ev: Event) -> None:
        if isinstance(ev, Progress) and not done and ev.t > 60.0:
            done.append(True)
            runner.abort()

    return hook


HOOKS: dict[str, Callable[[Plan], Hook]] = {
    "busy-first-stop": _busy_first_stop,
    "busy-on-the-way-in": _busy_on_the_way_in,
    "abort-mid-leg": _abort_mid_leg,
}


def cases() -> list[Case]:
    """The corpus flights, in order."""
    margin_reqs = [  # bench/margin.py select_deliveries(seed=7, per_bucket=2)
        Request("syd-150", "syd-062", payload_kg=10.0, soc=1.0),
        Request("syd-022", "syd-033", payload_kg=5.0, soc=0.5),
        Request("syd-014", "syd-244", payload_kg=0.0, soc=1.0),
        Request("syd-029", "syd-207", payload_kg=10.0, soc=1.0),
        Request("syd-070", "syd-214", payload_kg=10.0, soc=0.5),
        Request("chifley-tower", "syd-059", payload_kg=10.0, soc=0.5),
        Request("syd-007", "syd-247", payload_kg=10.0, soc=0.5),
    ]
    out = [Case(f"seed7-{k}", r) for k, r in enumerate(margin_reqs)]
    out += [
        Case("seed7-2-headwind", margin_reqs[2], headwind=1.3),
        Case("two-stop-headwind", headwind=1.4),
        Case("two-stop-busy", hook="busy-first-stop"),
        Case("two-stop-busy-way-in", hook="busy-on-the-way-in"),
        Case("two-stop-abort", hook="abort-mid-leg"),
        Case("two-stop-resets", battery="resets"),
        Case("two-stop-drains", battery="drains"),
        Case("two-stop-hover", roof_landing="hover"),
    ]
    return out


def fly_case(case: Case) -> SimFlight:
    """Plan the case's request as ``skyway fly`` does and fly it at max speed."""
    graph, profile = sydney_network()
    if case.request is None:
        req, plan = two_stop_request(graph, profile)
    else:
        req = case.request
        planned = make_planner(default_planner(), graph, planning_profile(
            profile, MARGIN, payload_kg=req.payload_kg)).plan(req)
        assert isinstance(planned, Plan), (case.name, planned)
        plan = planned
    hook = HOOKS[case.hook](plan) if case.hook else None
    return simulate(graph, profile, req, plan, drain_factor=case.headwind,
                    battery=case.battery, hook=hook,
                    options=RunnerOptions(roof_landing=case.roof_landing))


def summarise(flight: SimFlight) -> dict[str, Any]:
    """What the corpus keeps of a flight (see the module docstring)."""
    records = flight.records()
    text = json.dumps(records, sort_keys=True)
    return {
        "outcome": flight.outcome(),
        "events": [r for r in records if r["kind"] not in QUIET],
        "counts": dict(sorted(collections.Counter(r["kind"] for r in records).items())),
        "digest": hashlib.sha256(text.encode()).hexdigest(),
    }


def record_corpus() -> dict[str, Any]:
    """Fly every case; the corpus as a JSON-ready dict."""
    return {c.name: summarise(fly_case(c)) for c in cases()}


def main() -> None:
    ap = argparse.ArgumentParser(description="record the runner-flight corpus")
    ap.add_argument("--write", action="store_true", help=f"write {CORPUS}")
    args = ap.parse_args()
    corpus = record_corpus()
    for name, c in corpus.items():
        o = c["outcome"]
        print(f"{name:<22} {o['outcome']:<10} stops {len(o['stops'])} replans {o['replans']} "
              f"SoC {o['soc']:.3f} events {sum(c['counts'].values())} {c['digest'][:12]}")
    if args.write:
        CORPUS.parent.mkdir(parents=True, exist_ok=True)
        CORPUS.write_text(json.dumps(corpus, indent=1, sort_keys=True) + "\n")
        print(f"wrote {CORPUS}", file=sys.stderr)


if __name__ == "__main__":
    main()
