"""The optimising strategy against greedy on bench/fleet.py's seeded Sydney streams.

``batch`` keeps greedy's plan of a batch as its warm start when that serves the batch
better, so from the same start it never delivers fewer of a batch's orders, nor as many
later in total. The streams here are bench/fleet.py's generator at a fifth of its length
(20 drones, 60 orders over 0.24 h: the same rate); every plan passes the independent checker.
Each test plans for some seconds of CPU: the timeout allows for a loaded machine.
"""

from __future__ import annotations

import argparse
from typing import Any

import pytest

from bench.fleet import stream
from maps import build_network, load_map
from planners.energy import DEFAULT_PROFILE, load_profile
from planners.fleet import plan_fleet
from planners.fleet_model import parse_fleet, parse_orders
from tests.fleet_checker import check


@pytest.fixture(scope="module")
def sydney() -> tuple[Any, Any, list[str], list[str]]:
    city = load_map("sydney-cbd")
    prof = load_profile(city.drone or DEFAULT_PROFILE)
    graph = build_network(city, width_m=prof.width_m, max_range_m=city.max_range_m)
    nodes = sorted(str(n) for n in graph.nodes)
    free = [n for n in nodes if not graph.nodes[n]["pad"].busy]
    return graph, prof, nodes, free


def _plans(sydney: tuple[Any, Any, list[str], list[str]], seed: int, orders: int,
           hours: float) -> tuple[Any, Any, Any, list[str], list[dict[str, Any]]]:
    graph, prof, nodes, free = sydney
    fleet, lines = stream(nodes, free, argparse.Namespace(seed=seed, drones=20, orders=orders,
                                                          hours=hours))
    drones = parse_fleet(fleet, set(nodes), prof)
    got, rejected, count = parse_orders(lines, graph)
    kw: dict[str, Any] = {"rejected": rejected, "order_lines": count}
    greedy = plan_fleet(graph, drones, got, strategy="greedy", **kw)
    batch = plan_fleet(graph, drones, got, strategy="batch", **kw)
    who = [{"id": d.id, "start": d.start, "soc": d.soc, "ready_s": d.ready_s,
            "profile": d.profile} for d in drones]
    return graph, greedy, batch, lines, who


@pytest.mark.timeout(900)
@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_batch_delivers_at_least_what_greedy_does(
        sydney: tuple[Any, Any, list[str], list[str]], seed: int) -> None:
    graph, greedy, batch, lines, who = _plans(sydney, seed, 60, 0.24)
    assert batch.delivered >= greedy.delivered, (seed, batch.rejected)
    assert check(batch.to_json(), graph, who, lines) == []
    assert check(greedy.to_json(), graph, who, lines) == []


@pytest.mark.timeout(900)
def test_one_batch_is_never_served_worse_than_greedy_from_the_same_start(
        sydney: tuple[Any, Any, list[str], list[str]]) -> None:
    """Up to 50 orders are one batch: the warm start bounds the result by greedy's."""
    for seed in (3, 7):
        _graph, greedy, batch, _lines, _who = _plans(sydney, seed, 40, 0.16)
        assert batch.delivered >= greedy.delivered
        if batch.delivered == greedy.delivered:
            total = sum(batch.delivery_s.values())
            assert total <= sum(greedy.delivery_s.values()) + 1e-6
