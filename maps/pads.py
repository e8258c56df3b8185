"""Pad edits on a built network: the one place that reads and replaces a node's ``Pad``.

Every edit returns a new graph object and never changes its argument in place: planners cache
tables per graph object, so an edited graph must be a different one.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from maps.model import Pad


def pad_of(graph: Any, node: str) -> Pad:
    """``node``'s pad on ``graph`` (a node without one has the default pad, a charger)."""
    pad = graph.nodes[node].get("pad")
    return pad if isinstance(pad, Pad) else Pad()


def with_busy(graph: Any, node: str, window: tuple[float, float]) -> Any:
    """A copy of ``graph`` on which ``node``'s pad is also busy during ``window``."""
    out = graph.copy()
    pad = pad_of(out, node)
    out.nodes[node]["pad"] = dataclasses.replace(pad, busy=(*pad.busy, window))
    return out


def without_busy(graph: Any, node: str) -> Any:
    """A copy of ``graph`` on which ``node``'s pad has no busy window."""
    out = graph.copy()
    out.nodes[node]["pad"] = dataclasses.replace(pad_of(out, node), busy=())
    return out


def without_chargers(graph: Any) -> Any:
    """A copy of ``graph`` on which no pad charges: the network as a vehicle that cannot charge
    on a pad sees it (a Tello that needs a battery swap, SITL that cannot reset its estimate).

    Landing, waiting and busy windows stay as they are; only ``pad.charger`` turns False, so
    every planner back-end (they all honour ``charger``) plans without charging stops.
    """
    out = graph.copy()
    for node in out.nodes:
        out.nodes[node]["pad"] = dataclasses.replace(pad_of(out, node), charger=False)
    out.graph["charging"] = False
    return out
