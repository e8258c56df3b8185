"""Flights the runner tests share: the bundled Sydney network, a delivery with two stops.

Test modules import these from here, not from each other.
"""

from __future__ import annotations

import functools
from typing import Any

import pytest

from gcs.runner import RunnerOptions, planning_profile
from maps.load import load_map
from maps.network import build_network
from planners.energy import DEFAULT_PROFILE, DroneProfile, load_profile
from planners.plan import Plan, Request
from planners.registry import default_planner, make_planner

MARGIN = RunnerOptions().reserve_margin


@functools.cache
def sydney_network() -> tuple[Any, DroneProfile]:
    """The bundled Sydney network for its default drone, built once per test session."""
    city = load_map("sydney-cbd")
    profile = load_profile(city.drone or DEFAULT_PROFILE)
    graph = build_network(city, width_m=profile.width_m, max_range_m=city.max_range_m)
    return graph, profile


def two_stop_request(graph: Any, profile: DroneProfile) -> tuple[Request, Plan]:
    key = (id(graph), profile)
    if key not in _REQUESTS:
        _REQUESTS[key] = _two_stop_request(graph, profile)
    return _REQUESTS[key]


_REQUESTS: dict[tuple[int, DroneProfile], tuple[Request, Plan]] = {}


def _two_stop_request(graph: Any, profile: DroneProfile) -> tuple[Request, Plan]:
    """A south-to-north delivery with the lightest parcel that needs >= 2 charging stops.

    Among the southern and northern ends of the map it takes the pair whose plan climbs and
    descends least steeply: the simulated copter climbs at 3 m/s and descends at 2 m/s, so a
    steep roof-to-roof hop takes longer than the energy model's 3D length at cruise speed
    (``vertical_excess_s``; a gap the model does not price, see gcs/runner.py).
    """
    nodes = sorted(graph.nodes, key=lambda n: graph.nodes[n]["y"])
    planners = {kg: make_planner(default_planner(), graph,
                                 planning_profile(profile, MARGIN, payload_kg=kg))
                for kg in (0.0, 2.0, 4.0, 6.0)}
    best: tuple[float, Request, Plan] | None = None
    for src in nodes[:6]:
        for dst in nodes[-8:]:
            for payload, planner in planners.items():
                req = Request(src, dst, payload_kg=payload)
                plan = planner.plan(req)
                if isinstance(plan, Plan) and len(plan.stops) >= 2:
                    steep = sum(vertical_excess_s(graph, profile, a, b)
                                for a, b in zip(plan.path, plan.path[1:], strict=False))
                    if best is None or steep < best[0]:
                        best = (steep, req, plan)
                    break
    if best is None:
        pytest.fail("no south-north request on the map needs two stops")
    return best[1], best[2]


def vertical_excess_s(graph: Any, profile: DroneProfile, a: str, b: str) -> float:
    """Seconds the simulator's climb/descent limits add to hop a-b over the model's L / speed."""
    from links.kinematics import Kinematics

    kin = Kinematics(profile)  # the simulators' default vertical rates
    climb, descent = kin.climb_mps, kin.descent_mps
    length = float(graph[a][b]["length"])
    dz = float(graph.nodes[b]["z"]) - float(graph.nodes[a]["z"])
    vz = abs(dz) / length * profile.speed_mps
    limit = climb if dz > 0 else descent
    return 0.0 if vz <= limit else length / profile.speed_mps * (vz / limit - 1.0)
