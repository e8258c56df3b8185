"""The planner benchmarks' synthetic cities: built once, pickled in a cache directory."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

WIDTH_M = 2.0  # the widest drone's: one network per city serves every drone


def city(n: int, cache: Path | None) -> Any:
    """The synthetic city of ``n`` buildings' network (pickled in ``cache`` when given)."""
    path = cache / f"synth-{n}-w{WIDTH_M:g}.pickle" if cache else None
    if path is not None and path.exists():
        with path.open("rb") as fh:
            return pickle.load(fh)  # our own cache file
    from maps.network import build_network
    from maps.synth import synth_city

    c = synth_city(n, seed=1)
    graph = build_network(c, width_m=WIDTH_M, max_range_m=c.max_range_m)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("wb") as fh:
            pickle.dump(graph, fh)
    return graph
