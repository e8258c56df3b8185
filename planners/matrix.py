"""The planner matrix: back-ends side by side over cities, drones, busy fractions and low SoC.

One *cell* is a network, a drone profile and a share of busy pads. Its requests are seeded
random pairs of distinct rooftops with a payload uniform in [0, ``max_payload_kg``] and a
starting SoC uniform in [``soc_low``, 1] (low SoC forces stops early, where busy windows and the
CC-CV curve bite); busy windows go on ``busy_fraction`` of the pads (planners.compare's
generator). Every back-end plans every request; every plan is checked with planners.verify.
Per cell and back-end: median, p95 and max solve ms, the share solved, misses (no plan where
``exact`` has one), checker violations, and the mean and max gap of the trip time to ``exact``.

``bench/planners.py`` runs the full matrix (synthetic cities of 250, 1,000 and 5,000 buildings,
three drone families); ``skyway compare --matrix`` runs it on the user's map and drone.
"""

from __future__ import annotations

import dataclasses
import math
import random
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import networkx as nx

from planners.compare import random_requests, typical_trip_s, with_busy_windows
from planners.energy import DroneProfile
from planners.plan import Plan, Request
from planners.registry import Prepares, make_planner
from planners.verify import verify

Tick = Callable[[], None]

# The matrix's drone families, each with its largest payload (kg): a fast-charging one, issue
# 13's slow-charging quadcopter (drains 1 %/s, charges 0.4 %/s CC-CV, 25 s per stop, up to
# 2.5 kg) and a heavy-lift airframe. Illustrative figures, not a vendor's.
DRONES: dict[str, tuple[DroneProfile, float]] = {  # profile, largest payload (kg)
    "fast-charge": (DroneProfile(
        name="fast-charge", speed_mps=15.0, mass_kg=5.0, width_m=1.0, drain_per_s=0.006,
        stop_s=15.0, stop_soc=0.01, reserve=0.15, charge_per_s=0.02, cv_knee=0.8,
        cv_slow=0.5), 1.0),
    "slow-charge": (DroneProfile(
        name="slow-charge", speed_mps=10.0, mass_kg=2.0, width_m=1.0, drain_per_s=0.01,
        stop_s=25.0, stop_soc=0.02, reserve=0.15, charge_per_s=0.004, cv_knee=0.8,
        cv_slow=0.4), 2.5),
    "heavy-lift": (DroneProfile(
        name="heavy-lift", speed_mps=10.0, mass_kg=25.0, width_m=2.0, drain_per_s=1 / 900,
        stop_s=30.0, stop_soc=0.01, reserve=0.2, charge_per_s=0.0025, cv_knee=0.9,
        cv_slow=0.3), 10.0),
}


@dataclass(frozen=True, slots=True)
class Cell:
    """One cell's setting: which network, drone, busy share, payloads and starting SoC."""

    city: str
    graph: nx.Graph
    profile: DroneProfile
    busy_fraction: float
    max_payload_kg: float | None  # None: a quarter of the airframe mass
    soc_low: float = 0.35
    requests: int = 100
    seed: int = 1


@dataclass(frozen=True, slots=True)
class CellStats:
    """One back-end's figures on one cell."""

    city: str
    drone: str
    busy_fraction: float
    soc_low: float
    planner: str
    requests: int
    median_ms: float
    p95_ms: float
    max_ms: float
    solved: float
    misses: int
    violations: int
    mean_gap: float | None
    max_gap: float | None
    fallbacks: int = 0
    setup_ms: float = 0.0  # the back-end's one-off set-up on this network (``Prepares``)

    def to_json(self) -> dict[str, Any]:
        """The figures as a JSON object."""
        return dataclasses.asdict(self)


def cell_requests(cell: Cell) -> tuple[nx.Graph, list[Request]]:
    """The cell's network with its busy windows, and its requests (seeded)."""
    rng = random.Random(cell.seed)
    reqs = random_requests(cell.graph, cell.profile, cell.requests, rng,
                           max_payload_kg=cell.max_payload_kg)
    reqs = [dataclasses.replace(r, soc=round(rng.uniform(cell.soc_low, 1.0), 3)) for r in reqs]
    g, _ = with_busy_windows(cell.graph, cell.profile, cell.busy_fraction, rng,
                             typical_trip_s(cell.graph, cell.profile, reqs))
    return g, reqs


def pct(xs: Sequence[float], q: float) -> float:
    """The ``q`` quantile of ``xs`` (nearest rank)."""
    s = sorted(xs)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


def run_cell(cell: Cell, planners: Sequence[str], *, tick: Tick | None = None) -> list[CellStats]:
    """Every back-end of ``planners`` on every request of ``cell``; ``exact`` is the reference
    for gaps and misses when it is among them. ``tick`` is called once per planned request.
    A back-end that refuses the network (its ``refusal``) is left out of the rows."""
    g, reqs = cell_requests(cell)
    planners = [n for n in planners
                if not getattr(make_planner(n, g, cell.profile), "refusal", None)]
    trips: dict[str, list[float | None]] = {}
    times: dict[str, list[float]] = {}
    bad: dict[str, int] = {}
    fell: dict[str, int] = {}
    setup: dict[str, float] = {}
    for name in planners:
        planner = make_planner(name, g, cell.profile)
        t0 = time.perf_counter()
        if isinstance(planner, Prepares):
            planner.prepare()  # timed apart: a ground station does it when it loads the map
        setup[name] = (time.perf_counter() - t0) * 1e3
        ms: list[float] = []
        out: list[float | None] = []
        violations = fallbacks = 0
        for r in reqs:
            t0 = time.perf_counter()
            res = planner.plan(r)
            ms.append((time.perf_counter() - t0) * 1e3)
            if isinstance(res, Plan):
                if verify(res, g, cell.profile, r):
                    violations += 1
                    out.append(None)
                else:
                    out.append(res.arrive_s - r.depart_s)
                fallbacks += res.fallback is not None
            else:
                out.append(None)
            if tick is not None:
                tick()
        trips[name], times[name], bad[name], fell[name] = out, ms, violations, fallbacks
    ref = trips.get("exact")
    rows = []
    for name in planners:
        out = trips[name]
        gaps: list[float] = []
        misses = 0
        if ref is not None:
            for t, e in zip(out, ref, strict=True):
                if e is None:
                    continue
                if t is None:
                    misses += 1
                elif e > 0:
                    gaps.append((t - e) / e)
        ms = times[name]
        rows.append(CellStats(
            city=cell.city, drone=cell.profile.name, busy_fraction=cell.busy_fraction,
            soc_low=cell.soc_low, planner=name, requests=len(reqs), median_ms=statistics.median(ms),
            p95_ms=pct(ms, 0.95), max_ms=max(ms),
            solved=sum(t is not None for t in out) / len(out), misses=misses,
            violations=bad[name], mean_gap=statistics.fmean(gaps) if gaps else None,
            max_gap=max(gaps) if gaps else None, fallbacks=fell[name],
            setup_ms=setup[name]))
    return rows


HEADER = ("city", "drone", "busy", "SoC", "back-end", "median ms", "p95 ms", "max ms", "solved",
          "missed", "bad", "mean gap", "max gap", "set-up ms")


def row_cells(s: CellStats) -> tuple[str, ...]:
    """One table row's cells, as text."""

    def gap(x: float | None) -> str:
        return "-" if x is None or math.isnan(x) else f"{round(100 * x, 2) + 0.0:.2f}%"

    return (s.city, s.drone, f"{100 * s.busy_fraction:.0f}%", f"{s.soc_low:g}-1", s.planner,
            f"{s.median_ms:.1f}", f"{s.p95_ms:.1f}", f"{s.max_ms:.1f}", f"{100 * s.solved:.1f}%",
            str(s.misses), str(s.violations), gap(s.mean_gap), gap(s.max_gap),
            f"{s.setup_ms:.0f}")


def markdown(rows: Sequence[CellStats]) -> str:
    """The matrix as a Markdown table."""
    lines = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    lines += ["| " + " | ".join(row_cells(s)) + " |" for s in rows]
    return "\n".join(lines)


__all__ = ["DRONES", "HEADER", "Cell", "CellStats", "cell_requests", "markdown", "pct",
           "row_cells", "run_cell"]
