"""The delivery a fresh ``skyway gcs`` opens with: a source/destination pair needing a stop or two.

Chosen by asking a planner back-end about a few far-apart pairs of the network's largest
component, so it fits whatever map and drone are loaded.
"""

from __future__ import annotations

from typing import Any

import networkx as nx
import numpy as np

from planners import DroneProfile, Plan, Request


def demo_pair(graph: Any, profile: DroneProfile, planner: str, *, tries: int = 12,
              want_stops: tuple[int, int] = (1, 2)) -> tuple[str, str] | None:
    """A (source, destination) whose plan has ``want_stops`` stops, else the nearest to that."""
    from planners import make_planner

    if graph.number_of_nodes() < 2:
        return None
    comps: list[set[str]] = list(nx.connected_components(graph))
    biggest = max(len(c) for c in comps)
    nodes = sorted(str(n) for n in next(c for c in comps if len(c) == biggest))
    if len(nodes) < 2:
        return None
    named = [n for n in nodes if graph.nodes[n].get("name")]
    worker = make_planner(planner, graph, profile)
    best: tuple[float, tuple[str, str]] | None = None
    for group in (named, nodes):  # landmarks first: "Gateway -> World Tower" reads well
        if len(group) < 2:
            continue
        for a, b in _far_pairs(graph, group, tries):
            result = worker.plan(Request(source=a, destination=b))
            if not isinstance(result, Plan):
                continue
            n = len(result.stops)
            if want_stops[0] <= n <= want_stops[1]:
                return a, b
            miss = float(min(abs(n - want_stops[0]), abs(n - want_stops[1])))
            if best is None or miss < best[0]:
                best = (miss, (a, b))
    return None if best is None else best[1]


def _far_pairs(graph: Any, nodes: list[str], tries: int) -> list[tuple[str, str]]:
    """Up to ``tries`` pairs of ``nodes``, spread from the farthest apart to medium distances."""
    xy = np.array([(graph.nodes[n]["x"], graph.nodes[n]["y"]) for n in nodes], dtype=float)
    d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    far = np.argsort(d, axis=None, kind="stable")[::-1]
    pairs: list[tuple[str, str]] = []
    step = max(len(far) // (tries * 40), 1)
    for k in far[::step]:
        i, j = divmod(int(k), len(nodes))
        if i < j:
            pairs.append((nodes[i], nodes[j]))
        if len(pairs) >= tries:
            break
    return pairs
