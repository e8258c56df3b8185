"""The planner benchmarks' synthetic cities: built once, pickled in a cache directory."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

from planners.energy import DroneProfile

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


# Drone families beyond the matrix's three, to try its targets on drones it was not tuned on
# (``bench/planners.py --drones tiny-battery,crawl-charge,quick``): profile, largest payload.
MORE_DRONES: dict[str, tuple[DroneProfile, float]] = {
    "tiny-battery": (DroneProfile(
        name="tiny-battery", speed_mps=12.0, mass_kg=1.5, width_m=0.8, drain_per_s=0.02,
        stop_s=20.0, stop_soc=0.02, reserve=0.2, charge_per_s=0.01, cv_knee=0.8,
        cv_slow=0.3), 1.0),
    "crawl-charge": (DroneProfile(
        name="crawl-charge", speed_mps=8.0, mass_kg=3.0, width_m=1.0, drain_per_s=0.008,
        stop_s=40.0, stop_soc=0.03, reserve=0.25, charge_per_s=0.0015, cv_knee=0.7,
        cv_slow=0.5), 2.0),
    "quick": (DroneProfile(
        name="quick", speed_mps=20.0, mass_kg=4.0, width_m=1.0, drain_per_s=0.012,
        stop_s=10.0, stop_soc=0.005, reserve=0.1, charge_per_s=0.03, cv_knee=0.9,
        cv_slow=0.2), 1.5),
}
