"""The hop table's rows as ``exact``'s reach tables (planners.exact_hops.TableReach): the same
rooftops, distances and shortest paths as the per-node Dijkstra, the same plans, one build
when several threads ask at once."""

from __future__ import annotations

import gc
import itertools
import threading
import weakref
from dataclasses import replace

import networkx as nx
import numpy as np
import pytest

from maps.network import build_network
from maps.pads import with_busy
from maps.synth import synth_city
from planners.exact import ExactPlanner
from planners.exact_hops import KEEP, HopTable, hop_table
from planners.matrix import DRONES, Cell, cell_requests
from planners.plan import Plan
from planners.search import network_index
from planners.verify import verify
from tests.helpers_graphs import PROFILE


@pytest.mark.parametrize("seed", range(2))
def test_a_table_row_is_the_rooftops_reach_with_its_shortest_paths(seed: int) -> None:
    c = synth_city(250, seed=7 + seed)  # lines of sight shorter than a battery: paths zig-zag
    g = build_network(c, width_m=2.0, max_range_m=c.max_range_m)
    idx = network_index(g, DRONES["slow-charge"][0])
    table = HopTable(idx, idx.range_m)
    walked = 0
    for i in range(len(idx.ids)):
        want = idx.reach(i)
        for cut in (idx.range_m * (1 + 1e-12), idx.range_m / 2):
            got = table.reach(i, cut)
            keep = want.dist <= cut
            assert got.nodes.tolist() == want.nodes[keep].tolist()
            assert got.dist == pytest.approx(want.dist[keep], abs=1e-9)
            for j, dist in zip(got.nodes[::5].tolist(), got.dist[::5].tolist(), strict=True):
                assert got.distance_to(j) == dist
                path = got.path_to(j)
                assert path[0] == i and path[-1] == j
                length = sum(g.edges[idx.ids[u], idx.ids[v]]["length"]
                             for u, v in itertools.pairwise(path))  # edges, or KeyError
                assert length == pytest.approx(dist, abs=1e-9)
                walked += len(path) > 2
        outside = [j for j in range(len(idx.ids)) if j != i and j not in set(want.nodes.tolist())]
        assert all(table.reach(i, idx.range_m).distance_to(j) == float("inf") for j in outside)
    assert walked > 1000  # many paths zig-zag over other roofs: the walk back is exercised


@pytest.mark.parametrize(("drone", "busy"), [("slow-charge", 0.3), ("heavy-lift", 0.1)])
def test_exact_plans_the_same_on_the_table_rows_as_on_dijkstra(drone: str, busy: float) -> None:
    c = synth_city(250, seed=5)
    g = build_network(c, width_m=2.0, max_range_m=c.max_range_m)
    profile, payload = DRONES[drone]
    cell = Cell(city="synth-250", graph=g, profile=profile, busy_fraction=busy,
                max_payload_kg=payload, requests=40, seed=4)
    net, reqs = cell_requests(cell)
    # The same network with its rooftops in reverse order: another geometry to the hop table
    # (planners.exact_hops shares tables by it), so it has none unless it builds one.
    other = nx.Graph(**net.graph)
    other.add_nodes_from(reversed(list(net.nodes(data=True))))
    other.add_edges_from(net.edges(data=True))
    on_rows = ExactPlanner(net, profile)
    on_rows.prepare()
    on_dijkstra = ExactPlanner(other, profile, hops=False)
    planned = 0
    for r in reqs:
        a, b = on_rows.plan(r), on_dijkstra.plan(r)
        assert type(a) is type(b), r
        if isinstance(a, Plan) and isinstance(b, Plan):
            assert a.arrive_s == pytest.approx(b.arrive_s, abs=1e-6), r
            assert verify(a, net, profile, r) == []
            planned += 1
    assert hop_table(on_rows.idx).ready and not hop_table(on_dijkstra.idx).ready
    assert planned >= 30


def test_threads_asking_at_once_build_the_table_once() -> None:
    c = synth_city(250, seed=6)
    g: nx.Graph = build_network(c, width_m=2.0, max_range_m=c.max_range_m)
    table = HopTable(network_index(g, PROFILE), network_index(g, PROFILE).range_m)
    start = threading.Barrier(4)
    got: list[object] = []

    def ask() -> None:
        start.wait()
        pairs = table.pairs()
        assert pairs is not None
        got.append(pairs[0])

    threads = [threading.Thread(target=ask) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(got) == 4 and all(x is got[0] for x in got)  # one build, shared by all


def test_networks_of_one_geometry_share_a_table_and_none_outlives_its_network() -> None:
    c = synth_city(250, seed=8)
    g = build_network(c, width_m=2.0, max_range_m=c.max_range_m)
    profile = DRONES["slow-charge"][0]
    node = next(iter(g.nodes))
    busy = with_busy(g, node, (0.0, 600.0))  # a replan's network: other pads, same edges
    table = hop_table(network_index(g, profile))
    assert hop_table(network_index(busy, profile)) is table
    assert hop_table(network_index(busy, replace(profile, reserve=0.2))) is table  # a bit shorter
    assert hop_table(network_index(busy, replace(profile, reserve=0.4))) is not table  # far shorter
    edges = list(g.edges)

    def without(k: int) -> nx.Graph:  # another geometry: an edge fewer
        out = g.copy()
        out.remove_edge(*edges[k])
        return out

    fewer = without(0)
    assert hop_table(network_index(fewer, profile)) is not table
    # Nothing keeps a network or its index alive but the network itself. Its table is kept a
    # while (the last KEEP used) for the next network of that geometry, then let go.
    refs = [weakref.ref(fewer), weakref.ref(network_index(fewer, profile))]
    kept = weakref.ref(hop_table(network_index(fewer, profile)))
    del fewer
    gc.collect()
    assert [r() for r in refs] == [None, None]
    assert hop_table(network_index(without(0), profile)) is kept()  # a new copy finds it
    others = [without(k) for k in range(1, KEEP + 1)]
    for h in others:
        hop_table(network_index(h, profile))
    gc.collect()
    assert kept() is None


def test_a_table_over_its_cap_is_refused_and_one_at_it_is_built() -> None:
    c = synth_city(250, seed=9)
    g = build_network(c, width_m=2.0, max_range_m=c.max_range_m)
    idx = network_index(g, DRONES["slow-charge"][0])
    full = HopTable(idx, idx.range_m).pairs()
    assert full is not None
    count = len(full[0])
    at_cap = HopTable(idx, idx.range_m, max_pairs=count).pairs()  # the sample must not refuse it
    assert at_cap is not None and len(at_cap[0]) == count
    assert HopTable(idx, idx.range_m, max_pairs=count - 1).pairs() is None
    assert HopTable(idx, idx.range_m, max_pairs=count // 3).pairs() is None


@pytest.mark.parametrize("share", [0.03, 0.15, 0.6, 1.0])
def test_a_requests_pairs_are_those_of_the_table_among_its_rooftops(share: float) -> None:
    # Few rooftops: their rows are gathered; many: the whole table is masked. Same pairs.
    c = synth_city(250, seed=10)
    g = build_network(c, width_m=2.0, max_range_m=c.max_range_m)
    idx = network_index(g, DRONES["slow-charge"][0])
    table = HopTable(idx, idx.range_m)
    full = table.pairs()
    assert full is not None
    use = np.random.default_rng(int(share * 100)).random(len(idx.ids)) < share
    for max_m in (idx.range_m, idx.range_m / 3):
        got = table.among(use, max_m)
        assert got is not None
        a, b, d = full
        want = np.flatnonzero(use[a] & use[b] & (d <= max_m * (1 + 1e-12)))
        assert len(want) > 0
        for x, y in zip(got, (a[want], b[want], d[want]), strict=True):
            assert np.array_equal(x, y)  # the same pairs in the same (row-major) order
