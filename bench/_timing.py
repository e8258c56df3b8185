"""What the planner benchmarks share: their request options and the timing loop (wall time per
``plan`` call, every plan verified).

Imported by bench/exact.py and bench/planners.py (run as scripts, so this folder is on
``sys.path``); not a benchmark itself.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from planners.energy import DroneProfile
from planners.plan import Plan, Request
from planners.verify import verify


@dataclass(frozen=True, slots=True)
class Timing:
    """One pass over the requests: wall ms per call, trip seconds (None: no verified plan), and
    how many plans failed verification."""

    ms: list[float]
    trips: list[float | None]
    bad: int

    @property
    def solved(self) -> float:
        """The share of requests with a verified plan."""
        return sum(t is not None for t in self.trips) / len(self.trips)


def add_request_options(ap: argparse.ArgumentParser) -> None:
    """The options that fix a run's requests: how many, their seed, the share of busy pads, and
    the synthetic city's size (the defaults are the issue's 500 requests on 5,000 buildings)."""
    ap.add_argument("--requests", type=int, default=500)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--busy-fraction", type=float, default=0.1)
    ap.add_argument("--buildings", type=int, default=5000)


def pct(xs: Sequence[float], q: float) -> float:
    """The ``q`` quantile of ``xs`` (nearest rank)."""
    s = sorted(xs)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


def time_requests(planner: Any, reqs: Sequence[Request], graph: Any,
                  profile: DroneProfile) -> Timing:
    """Time ``planner.plan`` on each request and verify what it returns against ``graph``."""
    ms: list[float] = []
    trips: list[float | None] = []
    bad = 0
    for r in reqs:
        t0 = time.perf_counter()
        res = planner.plan(r)
        ms.append((time.perf_counter() - t0) * 1e3)
        if isinstance(res, Plan):
            if verify(res, graph, profile, r):
                bad += 1
                trips.append(None)
            else:
                trips.append(res.arrive_s - r.depart_s)
        else:
            trips.append(None)
    return Timing(ms, trips, bad)


__all__ = ["Timing", "add_request_options", "pct", "time_requests"]
