"""One delivery flown by the mission runner on the in-process ``sim`` vehicle, on simulated time.

``fly_sim`` is what ``skyway fly --vehicle sim`` does without the CLI around it: a fresh
vehicle on the request's source, the runner, and every event recorded. Run it with
``gcs.simtime.run_virtual`` (``simulate`` does), so that the vehicle and the runner share the
loop's clock: the same request gives the same stops, SoC and events at any playback speed.
Benchmarks and tests use it to fly seeded deliveries and compare them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from gcs.runner import Event, MissionResult, MissionRunner, RunnerOptions
from gcs.simtime import run_virtual
from planners.energy import DroneProfile
from planners.plan import Plan, Request
from planners.registry import default_planner

# Fields that measure the machine, not the flight (the replan's wall time, and the planner's
# ``solve_ms`` in a replanned plan): left out of ``record``.
WALL_FIELDS = frozenset({"solve_wall_s", "solve_ms"})


@dataclass(slots=True)
class SimFlight:
    """A flown delivery: the runner's result, its events, and the wall seconds it took."""

    result: MissionResult
    events: list[Event] = field(default_factory=list)
    wall_s: float = 0.0

    def records(self) -> list[dict[str, Any]]:
        """Every event as a flight-log record without wall-clock fields (comparable)."""
        return [record(ev) for ev in self.events]

    def outcome(self) -> dict[str, Any]:
        """What the flight did: outcome, path, stops (node, times, SoC), replans, final SoC."""
        r = self.result
        return {"delivered": r.delivered, "outcome": r.outcome, "path": list(r.path),
                "stops": [s.to_json() for s in r.stops], "replans": r.replans,
                "soc": round(r.soc, 4), "min_soc": round(r.min_soc, 4),
                "flown_s": round(r.flown_s, 3)}


def record(ev: Event) -> dict[str, Any]:
    """``ev.to_json()`` without the fields that measure wall time (also inside a plan)."""
    return _strip(ev.to_json())


def _strip(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in WALL_FIELDS}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


async def fly_sim(
    graph: Any, profile: DroneProfile, request: Request, plan: Plan, *,
    planner: str | None = None, options: RunnerOptions | None = None,
    battery: str = "charges", drain_factor: float = 1.0, failsafe: bool = True,
    hook: Callable[[MissionRunner, Event], None] | None = None,
    bound_s: float = 24 * 3600.0,
) -> SimFlight:
    """Fly ``plan`` on a fresh ``sim`` vehicle at ``request.source`` and record every event.

    ``drain_factor`` plays a headwind; ``failsafe`` False turns off the sim's land-below-
    reserve failsafe; ``hook(runner, event)`` sees each event as it happens (to mark a pad
    busy, to abort). ``bound_s``: loop seconds after which the flight is given up
    (``TimeoutError``)."""
    import asyncio

    from gcs.cmd_fly import vehicle_options
    from links.open import open_vehicle

    opts = vehicle_options(graph, profile, request.source, soc=request.soc, speedup=1.0)
    url = "sim" if battery == "charges" else f"sim:{battery}"
    vehicle: Any = open_vehicle(url, opts)
    vehicle.payload_kg = request.payload_kg
    vehicle.drain_factor = drain_factor
    if not failsafe:
        vehicle.failsafe_soc = 0.0
    await vehicle.connect()
    runner = MissionRunner(vehicle, graph, profile, plan, request,
                           planner=planner or default_planner(), options=options)
    flight_events: list[Event] = []
    runner.subscribe(flight_events.append)
    if hook is not None:
        runner.subscribe(lambda ev: hook(runner, ev))
    w0 = time.perf_counter()
    try:
        result = await asyncio.wait_for(runner.run(), timeout=bound_s)
    finally:
        await vehicle.close()
    return SimFlight(result=result, events=flight_events, wall_s=time.perf_counter() - w0)


def simulate(
    graph: Any, profile: DroneProfile, request: Request, plan: Plan, *,
    speedup: float | None = None, **kw: Any,
) -> SimFlight:
    """``fly_sim`` on a fresh virtual-time loop played at ``speedup`` (None: max)."""
    w0 = time.perf_counter()
    flight = run_virtual(fly_sim(graph, profile, request, plan, **kw), speedup)
    flight.wall_s = time.perf_counter() - w0
    return flight
