"""A generated city around a SITL home, and the profiles the SITL tests fly it with."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from maps.network import build_network
from maps.synth import synth_city, synth_geojson
from planners.energy import PROFILES, DroneProfile

# Not a place in the repo: a field west of Canberra. SITL's home goes on the source roof's
# point, on the ground (no buildings in SITL), at this AMSL altitude.
CITY_ORIGIN = (149.0312, -35.2809)  # lon, lat
GROUND_AMSL = 611.0
CITY_SEED = 11
CITY_BUILDINGS = 30
# SITL's 3300 mAh battery shrunk fivefold (BATT_CAPACITY), so that a few hundred metres need
# charging stops; the profile's drain grows by the same factor.
CAPACITY_MAH = 660.0


def city_geojson(path: Path) -> Path:
    """Write the test city to ``path``; returns it."""
    doc = synth_geojson(CITY_BUILDINGS, seed=CITY_SEED, origin=CITY_ORIGIN, n_no_fly=1,
                        name="sitl-field")
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path


def city_network(profile: DroneProfile) -> Any:
    """The test city's skyway network for ``profile``."""
    city = synth_city(CITY_BUILDINGS, seed=CITY_SEED, origin=CITY_ORIGIN, n_no_fly=1,
                      name="sitl-field")
    return build_network(city, width_m=profile.width_m, clearance_m=0.0,
                         max_range_m=city.max_range_m)


def small_battery_profile() -> DroneProfile:
    """``sitl-quad`` on the shrunk battery: drain times 3300 / CAPACITY_MAH; a pad's charge
    (waited out, then reset) fast enough for a short test."""
    base = PROFILES["sitl-quad"]
    k = 3300.0 / CAPACITY_MAH
    return dataclasses.replace(base, name="sitl-quad-small", drain_per_s=base.drain_per_s * k,
                               stop_soc=base.stop_soc * k, charge_per_s=0.05)


def node_home(graph: Any, node: str) -> tuple[float, float, float]:
    """(lat, lon, AMSL) of ``node``'s point on the ground: where SITL starts."""
    from links.frames import LocalFrame
    from links.vehicle import Origin

    lon, lat = graph.graph["origin"]
    a = graph.nodes[node]
    la, lo, _ = LocalFrame(Origin(lat, lon, 0.0)).to_geodetic(float(a["x"]), float(a["y"]), 0.0)
    return la, lo, GROUND_AMSL
