"""Seeded fleets and order streams the fleet tests share.

Test modules import these from here, not from each other.
"""

from __future__ import annotations

import json
import random
from collections.abc import Sequence
from typing import Any


def seeded_fleet(
    nodes: Sequence[str], drones: int, orders: int, seed: int, *, max_payload_kg: float,
    ready_within_s: float,
) -> tuple[dict[str, Any], list[str]]:
    """A fleet file's object (``drones`` drones on distinct rooftops) and ``orders`` order
    lines (JSONL) between distinct rooftops of ``nodes``, drawn from one seeded generator."""
    rng = random.Random(seed)
    fleet = {"drones": [{"id": f"d{k}", "start": s}
                        for k, s in enumerate(rng.sample(list(nodes), drones))]}
    lines = []
    for k in range(orders):
        a, b = rng.sample(list(nodes), 2)
        lines.append(json.dumps({"id": f"o{k}", "source": a, "destination": b,
                                 "payload_kg": round(rng.uniform(0, max_payload_kg), 2),
                                 "ready_s": round(rng.uniform(0, ready_within_s), 1)}))
    return fleet, lines
