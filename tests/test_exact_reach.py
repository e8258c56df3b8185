"""Reach tables cut to a request's leg range (planners.exact_reach): the shared tables' rooftops
within the step's limit, at the same distances and along the same paths."""

from __future__ import annotations

import numpy as np

from planners.exact_reach import STEP, RangeReach
from planners.search import NetworkIndex, network_index
from tests.helpers_graphs import PROFILE, random_network


def test_cut_tables_are_the_full_ones_within_the_limit() -> None:
    g = random_network(5, 60, side_m=6000.0)
    idx = network_index(g, PROFILE)
    full = idx.range_m
    for legs in (0.7 * full, 0.5 * full, 0.3 * full):
        ranged = RangeReach(NetworkIndex(g, PROFILE))  # afresh: no wider table built yet
        step, limit = ranged.limit(legs)
        assert step > 0 and legs <= limit < legs * STEP + 1e-9
        reach = ranged.tables(legs)
        for i in range(0, 60, 7):
            cut, whole = reach(i), idx.reach(i)
            inside = whole.dist <= limit * (1 + 1e-12)
            assert np.array_equal(cut.nodes, whole.nodes[inside])
            assert np.allclose(cut.dist, whole.dist[inside])
            for j in cut.nodes[:5].tolist():
                assert cut.path_to(j)[0] == i and cut.path_to(j)[-1] == j
                assert cut.distance_to(j) == whole.distance_to(j)
    # Within a step of the full range, or beyond it: the shared tables themselves.
    ranged = RangeReach(idx)
    assert ranged.limit(0.9 * full) == (0, full)
    assert ranged.tables(2 * full) == idx.reach


def test_wider_tables_serve_shorter_ranges() -> None:
    g = random_network(6, 60, side_m=6000.0)
    idx = network_index(g, PROFILE)
    ranged = RangeReach(idx)
    full = idx.range_m
    wide = ranged.tables(0.5 * full)(3)
    assert ranged.tables(0.3 * full)(3) is wide  # the wider step's table, already built
    assert ranged.tables(0.3 * full)(4) is not idx.reach(4)
    small = RangeReach(network_index(random_network(6, 20, side_m=250.0), PROFILE))
    assert small.tables(0.3 * full) == small.idx.reach  # the cut would span half the network
