"""The reverse search over landings (planners.exact_bound): admissible against true optima on
seeded random networks, tighter than the distance bound where stops must leave the straight
line, and ``exact``'s plans unchanged by it on a seeded set of city requests."""

from __future__ import annotations

import math
from dataclasses import replace

import networkx as nx
import numpy as np
import pytest

from maps.model import Pad
from maps.network import build_network
from maps.synth import synth_city
from planners.energy import charge_time
from planners.exact import ExactPlanner
from planners.exact_bound import HopCosts, hop_potential, root_floor, via_floor
from planners.exact_hops import HopTable, hop_table
from planners.exact_rules import trip_floor
from planners.matrix import DRONES, Cell, cell_requests
from planners.plan import Plan, Request
from planners.search import network_index
from tests.helpers_graphs import PROFILE, Node, network, random_network


def potential(g: nx.Graph, req: Request, *, hops_over_network: bool = False,
              ) -> tuple[np.ndarray, HopCosts, np.ndarray]:
    """H over every rooftop (no bound: every node may be a landing), its costs and the
    network distances to the destination; hop lengths in straight lines or over the network
    (planners.exact_hops)."""
    idx = network_index(g, PROFILE)
    dst = idx.index[req.destination]
    per_m = idx.drain(req.payload_kg) / PROFILE.speed_mps
    costs = HopCosts(PROFILE, per_m, idx.max_rate)
    to_dst = idx.distances_from(dst)
    stops = np.ones(len(idx.ids), dtype=bool)
    stops[dst] = False
    pot = hop_potential(idx.xyz, costs, dst=dst, to_dst=to_dst, from_src=None, stops=stops,
                        max_pairs=10**7, table=hop_table(idx) if hops_over_network else None)
    assert pot is not None
    return pot, costs, to_dst


def true_left(g: nx.Graph, node: str, dst: str, soc: float, payload: float) -> float:
    """The least time from a touchdown at ``node`` with ``soc`` to ``dst``, no busy windows:
    charge there to a level on a fine grid (or not), then the exact optimum lifting off."""
    pad = g.nodes[node]["pad"]
    rate = PROFILE.charge_per_s if pad.charge_per_s is None else pad.charge_per_s
    levels = [soc] + ([x / 50 for x in range(51) if x / 50 > soc] if pad.charger else [])
    planner = ExactPlanner(g, PROFILE, hops=False)
    best = math.inf
    for lev in levels:
        out = planner.plan(Request(node, dst, payload_kg=payload, soc=lev))
        if isinstance(out, Plan):
            best = min(best, charge_time(PROFILE, soc, lev, rate) + out.arrive_s)
    return best


@pytest.mark.parametrize("over_network", [False, True])
def test_hop_bound_never_exceeds_the_true_time_left(over_network: bool) -> None:
    checked = 0
    for seed in range(4):
        g = random_network(seed, 6, side_m=2000.0, busy_p=0.0)
        ids = list(g.nodes)
        dst = ids[-1]
        payload = [0.0, 0.3][seed % 2]
        pot, costs, _ = potential(g, Request(ids[0], dst, payload_kg=payload),
                                  hops_over_network=over_network)
        idx = network_index(g, PROFILE)
        for node in ids[:-1]:
            for soc in (0.15, 0.6):
                truth = true_left(g, node, dst, soc, payload)
                bound = float(pot[idx.index[node]] - costs.credit(soc))
                if math.isfinite(truth):
                    assert bound <= truth + 1e-6, (seed, node, soc, bound, truth)
                    checked += 1
                # Energy-infeasible pruning: H is infinite only where nothing reaches the goal.
                if not math.isfinite(bound):
                    assert not math.isfinite(truth)
    assert checked >= 12


@pytest.mark.parametrize("seed", range(8))
def test_root_floor_is_below_the_optimum_and_busy_windows_only_add(seed: int) -> None:
    g = random_network(100 + seed, 7, side_m=2400.0, busy_p=0.4)
    ids = list(g.nodes)
    idx = network_index(g, PROFILE)
    for k, soc in enumerate((1.0, 0.6)):
        req = Request(ids[k], ids[-1], soc=soc, depart_s=20.0)
        pot, costs, to_dst = potential(g, req)
        floor = root_floor(idx.xyz, costs, pot, src=idx.index[req.source],
                           dst=idx.index[req.destination], to_dst=to_dst, soc0=soc,
                           depart=req.depart_s)
        out = ExactPlanner(g, PROFILE, hops=False).plan(req)
        if isinstance(out, Plan):
            assert floor <= out.arrive_s + 1e-6
        near = via_floor(costs, depart=req.depart_s, soc0=soc, to_dst=to_dst,
                         from_src=idx.distances_from(idx.index[req.source]))
        if isinstance(out, Plan):
            for stop in out.stops:
                assert near[idx.index[stop.node]] <= out.arrive_s + 1e-6


def test_hop_bound_is_exact_on_a_plan_that_lands_at_the_reserve_off_the_line() -> None:
    # A to C is 1,600 m: too far for one battery, and the only pad between, B, lies off the
    # line. The distance bound flies the 1,600 m; the hop bound flies A-B-C, as the plan does.
    nodes = {"A": (0.0, 0.0, 0.0), "B": (800.0, 300.0, 0.0), "C": (1600.0, 0.0, 0.0)}
    g = network(nodes)
    hop = math.dist((0, 0), (800, 300))
    soc = PROFILE.reserve + PROFILE.stop_soc + hop / 1000.0  # lands at B with the reserve
    req = Request("A", "C", soc=soc)
    pot, costs, to_dst = potential(g, req)
    idx = network_index(g, PROFILE)
    floor = root_floor(idx.xyz, costs, pot, src=0, dst=2, to_dst=to_dst, soc0=soc, depart=0.0)
    out = ExactPlanner(g, PROFILE, hops=False).plan(req)
    assert isinstance(out, Plan) and [s.node for s in out.stops] == ["B"]
    assert floor == pytest.approx(out.arrive_s, abs=1e-6)
    old = trip_floor(PROFILE, req, 1600.0, PROFILE.drain_per_s, PROFILE.charge_per_s)
    assert old < floor - 10.0


def test_hop_bound_prunes_what_no_battery_can_leave() -> None:
    # D hangs 950 m off the rest: no battery flies that hop, so no SoC at D reaches C.
    nodes: dict[str, Node] = {"A": (0.0, 0.0, 0.0), "B": (600.0, 0.0, 0.0),
                              "C": (1200.0, 0.0, 0.0), "D": (600.0, 950.0, 0.0, Pad())}
    g = network(nodes)
    pot, _, _ = potential(g, Request("A", "C"))
    idx = network_index(g, PROFILE)
    assert math.isinf(pot[idx.index["D"]])
    assert math.isfinite(pot[idx.index["A"]]) and math.isfinite(pot[idx.index["B"]])


@pytest.fixture(scope="module")
def city() -> nx.Graph:
    c = synth_city(250, seed=3)
    return build_network(c, width_m=2.0, max_range_m=c.max_range_m)


@pytest.mark.parametrize(("drone", "busy"), [("slow-charge", 0.3), ("slow-charge", 0.0),
                                             ("heavy-lift", 0.3), ("fast-charge", 0.1)])
def test_plans_unchanged_on_seeded_city_requests(city: nx.Graph, drone: str, busy: float
                                                 ) -> None:
    profile, payload = DRONES[drone]
    cell = Cell(city="synth-250", graph=city, profile=profile, busy_fraction=busy,
                max_payload_kg=payload, requests=75, seed=11)
    g, reqs = cell_requests(replace(cell, soc_low=0.3))
    new = ExactPlanner(g, profile)
    old = ExactPlanner(g, profile, hops=False)
    planned = 0
    for r in reqs:
        a, b = new.plan(r), old.plan(r)
        assert type(a) is type(b), (r, a, b)
        if isinstance(a, Plan) and isinstance(b, Plan):
            assert a.arrive_s == pytest.approx(b.arrive_s, abs=1e-6), r
            planned += 1
    assert planned > len(reqs) // 2


@pytest.mark.parametrize("chunk", range(4))
def test_searches_with_the_hop_bound_on_every_trip_keep_the_optimum(chunk: int) -> None:
    # Forced on for every trip (hop_landings -1) on the busy random networks of the brute-force
    # tests: the same arrivals as the search without it.
    same = 0
    for seed in range(chunk * 25, chunk * 25 + 25):
        g = random_network(seed, 8, side_m=2000.0, busy_p=0.5, edge_p=0.9)
        ids = list(g.nodes)
        for k, soc in enumerate((1.0, 0.55)):
            req = Request(ids[k], ids[-1 - k], payload_kg=0.2 * k, soc=soc, depart_s=40.0 * k)
            a = ExactPlanner(g, PROFILE, hop_landings=-1.0).plan(req)
            b = ExactPlanner(g, PROFILE, hops=False).plan(req)
            assert type(a) is type(b), (seed, req, a, b)
            if isinstance(a, Plan) and isinstance(b, Plan):
                assert a.arrive_s == pytest.approx(b.arrive_s, abs=1e-6), (seed, req)
                same += len(a.stops) > 0
    assert same >= 8


@pytest.mark.parametrize("seed", range(3))
def test_the_hop_table_holds_every_pair_within_range_at_its_network_distance(seed: int) -> None:
    g = random_network(300 + seed, 14, side_m=2500.0, edge_p=0.5)
    idx = network_index(g, PROFILE)
    table = HopTable(idx, idx.range_m)
    got = table.pairs()
    assert got is not None
    a, b, d = got
    assert np.all(a < b)  # each pair once
    assert np.all(np.diff(a) >= 0) and np.all(np.diff(b)[np.diff(a) == 0] > 0)  # row-major
    truth = dict(nx.all_pairs_dijkstra_path_length(g, weight="length"))
    want = {(i, j): truth[u][v] for i, u in enumerate(idx.ids) for j, v in enumerate(idx.ids)
            if i < j and v in truth[u] and truth[u][v] <= idx.range_m}
    held = {(int(i), int(j)): float(x) for i, j, x in zip(a, b, d, strict=True)}
    assert held.keys() == want.keys()
    assert all(held[k] == pytest.approx(want[k], abs=1e-9) for k in want)
    # A request's pairs: both rooftops among those it may land on, no longer than its hop.
    use = np.random.default_rng(seed).random(len(idx.ids)) < 0.6
    some = table.among(use, idx.range_m / 2)
    assert some is not None
    assert {(int(i), int(j)) for i, j in zip(some[0], some[1], strict=True)} == {
        (i, j) for (i, j), x in want.items() if use[i] and use[j] and x <= idx.range_m / 2}


def test_network_hops_tighten_the_bound_where_lines_of_sight_are_missing() -> None:
    # Half the pairs within reach have no edge: their hops zig-zag over other roofs, and H
    # with network lengths is at least H with straight lines everywhere, and above it somewhere.
    tighter = 0
    for seed in range(4):
        g = random_network(400 + seed, 16, side_m=2500.0, busy_p=0.0, edge_p=0.4)
        ids = list(g.nodes)
        req = Request(ids[0], ids[-1])
        line, _, _ = potential(g, req)
        net, _, _ = potential(g, req, hops_over_network=True)
        finite = np.isfinite(line)
        assert np.all(np.isinf(line) <= np.isinf(net))  # where no line path exists, no path
        assert np.all(net[finite] >= line[finite] - 1e-6)
        tighter += int(np.sum(net[finite] > line[finite] + 1.0))
    assert tighter >= 6


def test_a_table_too_big_to_keep_leaves_the_straight_lines() -> None:
    g = random_network(7, 10, side_m=1500.0)
    idx = network_index(g, PROFILE)
    assert HopTable(idx, idx.range_m, max_pairs=3).pairs() is None


def test_prepare_builds_the_hop_table_once_for_every_later_plan(city: nx.Graph) -> None:
    profile, payload = DRONES["slow-charge"]
    g, reqs = cell_requests(Cell(city="synth-250", graph=city, profile=profile, busy_fraction=0.0,
                                 max_payload_kg=payload, requests=20, seed=2))
    planner = ExactPlanner(g, profile)
    table = hop_table(planner.idx)
    planner.prepare()
    first = table.pairs()
    assert first is not None and len(first[0]) > 0
    for r in reqs:
        planner.plan(r)
    again = table.pairs()
    assert again is not None and again[0] is first[0]  # the same arrays: never built again


@pytest.mark.parametrize("drone", sorted(DRONES))
@pytest.mark.parametrize("payload", [0.0, 0.4, 1.5])
def test_hop_weights_from_their_lines_are_the_weights(drone: str, payload: float) -> None:
    profile, _ = DRONES[drone]
    per_m = (profile.drain_per_s + 0.002 * payload) / profile.speed_mps
    costs = HopCosts(profile, per_m, profile.charge_per_s)
    d = np.concatenate([np.linspace(0.0, 1.2 * costs.last_m, 2001), [costs.hop_m, costs.last_m]])
    for last in (False, True):
        want = costs.weights(d, np.full(len(d), last))
        got = costs.hop_weights(d, last=last)
        assert np.array_equal(np.isinf(got), np.isinf(want))
        fin = np.isfinite(want)
        assert fin.sum() > 1000
        assert np.all(got[fin] <= want[fin])  # never above: the bound stays admissible
        assert np.allclose(got[fin], want[fin], rtol=1e-10, atol=0)
