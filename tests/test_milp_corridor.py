"""The city-scale ``milp``: one MILP per request on its corridor, never worse than ``mixed``.

Seeded requests on a generated city with busy windows (planners.matrix's slow-charging drone,
starting SoC down to 0.35): every milp plan passes the checker, and whenever ``mixed``'s plan
lies in the corridor, milp arrives no later.
"""

from __future__ import annotations

import dataclasses
from typing import cast

import networkx as nx
import pytest

from maps.network import build_network
from maps.synth import synth_city
from planners.corridor import corridor
from planners.energy import DroneProfile, flight_soc
from planners.matrix import DRONES, Cell, cell_requests
from planners.milp_corridor import CorridorMilpPlanner
from planners.plan import Plan, Request
from planners.registry import make_planner
from planners.verify import verify


@pytest.fixture(scope="module")
def cell() -> tuple[object, object, list[Request]]:
    c = synth_city(120, seed=3)
    graph = build_network(c, width_m=2.0, max_range_m=c.max_range_m)
    profile, payload = DRONES["slow-charge"]
    g, reqs = cell_requests(Cell(city="t", graph=graph, profile=profile, busy_fraction=0.3,
                                 max_payload_kg=payload, requests=24, seed=5))
    return g, profile, reqs


def test_registered_milp_uses_the_corridor_on_a_large_graph(
        cell: tuple[object, object, list[Request]]) -> None:
    g, profile, _ = cell
    assert isinstance(make_planner("milp", g, profile), CorridorMilpPlanner)  # type: ignore[arg-type]


def test_never_later_than_mixed_and_always_checked(
        cell: tuple[object, object, list[Request]]) -> None:
    g, profile, reqs = cell
    milp = CorridorMilpPlanner(g, profile, time_limit_s=5.0)  # type: ignore[arg-type]
    mixed = make_planner("mixed", g, profile)  # type: ignore[arg-type]
    compared = solved_by_milp = 0
    for r in reqs:
        mi, mx = milp.plan(r), mixed.plan(r)
        assert isinstance(mi, Plan) == isinstance(mx, Plan), (r, mi, mx)
        if not isinstance(mi, Plan) or not isinstance(mx, Plan):
            continue
        assert mi.planner == "milp"
        assert verify(mi, g, profile, r) == [], r  # type: ignore[arg-type]
        solved_by_milp += milp.last_status.startswith("milp")
        cor = milp.last_corridor
        if cor is not None and cor.holds(mx.path):
            compared += 1
            assert mi.arrive_s <= mx.arrive_s + 1e-6, (r, mi.arrive_s, mx.arrive_s)
    assert compared >= len(reqs) // 2  # with stops: mixed's path is in its corridor
    assert solved_by_milp >= 1  # the MILP's own answer, not the incumbent handed back


def test_corridor_keeps_the_given_path_and_respects_the_cap(
        cell: tuple[object, object, list[Request]]) -> None:
    g, profile, reqs = cell
    mixed = make_planner("mixed", g, profile)  # type: ignore[arg-type]
    for r in reqs[:8]:
        mx = mixed.plan(r)
        if not isinstance(mx, Plan) or len(mx.path) < 3:
            continue
        cor = corridor(g, profile, dataclasses.replace(r), [list(mx.path)],  # type: ignore[arg-type]
                       max_nodes=len(mx.path) + 5, max_flight_m=1e9)
        assert cor.holds(mx.path)
        assert len(cor.nodes) <= len(mx.path) + 5
        assert all(u != r.destination and v != r.source for u, v, _ in cor.arcs)


def test_flow_form_agrees_with_the_checker_and_mixed(
        cell: tuple[object, object, list[Request]]) -> None:
    # The arc-flow form (SoC and time carried on arcs) plans the same requests, never later
    # than mixed on its corridor.
    g, profile, reqs = cell
    milp = CorridorMilpPlanner(g, profile, flow=True, time_limit_s=5.0)  # type: ignore[arg-type]
    mixed = make_planner("mixed", g, profile)  # type: ignore[arg-type]
    for r in reqs[:6]:
        mi, mx = milp.plan(r), mixed.plan(r)
        if not isinstance(mx, Plan):
            continue
        assert isinstance(mi, Plan), (r, mi)
        assert verify(mi, g, profile, r) == [], r  # type: ignore[arg-type]
        if milp.last_corridor is not None and milp.last_corridor.holds(mx.path):
            assert mi.arrive_s <= mx.arrive_s + 1e-6, (r, mi.arrive_s, mx.arrive_s)


_CORRIDOR_ARCS = """
import hashlib, sys
from maps.network import build_network
from maps.synth import synth_city
from planners.corridor import corridor
from planners.matrix import DRONES, Cell, cell_requests
from planners.registry import make_planner
c = synth_city(120, seed=3)
graph = build_network(c, width_m=2.0, max_range_m=c.max_range_m)
profile, payload = DRONES["slow-charge"]
g, reqs = cell_requests(Cell(city="t", graph=graph, profile=profile, busy_fraction=0.3,
                             max_payload_kg=payload, requests=6, seed=5))
mixed = make_planner("mixed", g, profile)
out = []
for r in reqs:
    mx = mixed.plan(r)
    if hasattr(mx, "path"):
        cor = corridor(g, profile, r, [list(mx.path)], max_flight_m=1e9)
        out.append(repr((cor.nodes, cor.arcs)))
print(len(out), hashlib.sha256("".join(out).encode()).hexdigest())
"""


@pytest.mark.slow
def test_corridor_arcs_do_not_depend_on_string_hashing() -> None:
    # The MILP's rows follow the corridor's arcs; a networkx subgraph view iterates a set of
    # names, whose order changes with PYTHONHASHSEED, and so did the MILP's plans.
    import os
    import subprocess
    import sys

    got = []
    for seed in ("1", "2"):
        env = {**os.environ, "PYTHONHASHSEED": seed}
        run = subprocess.run([sys.executable, "-c", _CORRIDOR_ARCS], env=env, text=True,
                             capture_output=True, timeout=120, check=True)
        got.append(run.stdout.split())
    assert int(got[0][0]) >= 3  # some corridors were built
    assert got[0] == got[1]


def test_corridor_arcs_are_every_flyable_edge_between_its_rooftops_both_ways(
        cell: tuple[object, object, list[Request]]) -> None:
    g = cast("nx.Graph", cell[0])
    profile = cast(DroneProfile, cell[1])
    mixed = make_planner("mixed", g, profile)
    checked = 0
    for r in cell[2][:6]:
        mx = mixed.plan(r)
        if not isinstance(mx, Plan):
            continue
        cor = corridor(g, profile, r, [list(mx.path)], max_flight_m=1e9)
        keep = set(cor.nodes)
        want = {(a, b) for a in keep for b in g[a]
                if b in keep and b != r.source and a != r.destination
                and flight_soc(profile, float(g[a][b]["length"]), r.payload_kg)
                <= 1.0 - profile.reserve + 1e-12}
        arcs = [(u, v) for u, v, _ in cor.arcs]
        assert len(arcs) == len(set(arcs))
        assert set(arcs) == want
        checked += 1
    assert checked >= 3
