"""Building heights from OSM tags, and conservative estimates where OSM has none.

Most OSM buildings carry no height. Every footprint is still an obstacle, so a building without
``height`` or ``building:levels`` gets an estimated height, never below ``FLOOR_M``:

- ``tagged``: ``height`` (with units), plus nothing else;
- ``levels``: ``building:levels`` x 3 m, plus the roof (``roof:height``, else ``roof:levels``
  x 3 m);
- ``outline``: a ``building:part`` without its own height takes its outline's tagged height
  (an outline's height is its tallest part's);
- ``estimated-type``: the typical height of its ``building=*`` type (``TYPE_HEIGHT_M``), raised
  by hints (``roof:levels``, ``roof:height``, ``building:min_level``: at least one level above
  the lowest);
- ``estimated-nearby``: the median height of the tagged buildings nearby (at least
  ``NEARBY_MIN`` of them within ``NEARBY_M``), when that is higher than the type's;
- ``floor``: nothing to go on, or every estimate below it: ``FLOOR_M``;
- ``default``: the height the user gave for buildings without tags.

An estimate is the largest of these that apply, so it errs towards blocking a line of sight.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import numpy.typing as npt

from maps.units import parse_height, parse_levels

LEVEL_M = 3.0
FLOOR_M = 8.0  # no estimate is lower: above the eaves of a two-storey house, any shed
NEARBY_M = 200.0
NEARBY_MIN = 3
NEARBY_K = 9
ESTIMATED = frozenset({"outline", "estimated-type", "estimated-nearby", "floor", "default"})

# Typical heights of building types, rounded up (metres). Unknown types and "yes" have none.
TYPE_HEIGHT_M: Mapping[str, float] = {
    **dict.fromkeys(("shed", "garage", "garages", "carport", "hut", "kiosk", "container",
                     "roof", "service", "toilets", "bunker", "greenhouse", "cabin"), 5.0),
    **dict.fromkeys(("house", "detached", "semidetached_house", "terrace", "bungalow",
                     "farm", "farm_auxiliary", "barn", "stable", "static_caravan"), 10.0),
    **dict.fromkeys(("residential", "apartments", "dormitory", "hotel"), 15.0),
    **dict.fromkeys(("industrial", "warehouse", "retail", "supermarket", "commercial",
                     "school", "kindergarten", "public", "civic", "sports_hall"), 12.0),
    **dict.fromkeys(("office", "hospital", "university", "college", "government"), 20.0),
    **dict.fromkeys(("church", "cathedral", "chapel", "mosque", "temple", "synagogue"), 30.0),
}


def tagged_height(tags: Mapping[str, str]) -> tuple[float | None, str | None, float]:
    """(height, its source, min_height) from the tags alone; height None when untagged.

    min_height comes from ``min_height``, else ``building:min_level`` x 3 m (0 when neither).
    """
    min_h = 0.0
    if tags.get("min_height") is not None:
        min_h = parse_height(tags["min_height"]) or 0.0
    elif tags.get("building:min_level") is not None:
        min_h = (parse_levels(tags["building:min_level"]) or 0.0) * LEVEL_M
    raw = tags.get("height")
    if raw is not None:
        h = parse_height(raw)
        if h is not None and h > 0:
            return h, "tagged", min_h
    levels = parse_levels(tags.get("building:levels"))
    if levels is not None and levels > 0:
        return levels * LEVEL_M + _roof(tags), "levels", min_h
    return None, None, min_h


def _roof(tags: Mapping[str, str]) -> float:
    rh = parse_height(tags["roof:height"]) if tags.get("roof:height") else None
    if rh is not None and rh > 0:
        return rh
    rl = parse_levels(tags.get("roof:levels"))
    return rl * LEVEL_M if rl else 0.0


def hinted_height(tags: Mapping[str, str], min_height: float) -> float | None:
    """A height from the type and hints (see the module docstring), None without any."""
    kind = tags.get("building") or tags.get("building:part") or ""
    h = TYPE_HEIGHT_M.get(kind)
    roof = _roof(tags)
    if roof:
        h = max(h or 0.0, LEVEL_M + roof)
    if min_height > 0:
        h = max(h or 0.0, min_height + LEVEL_M)
    return h


def nearby_medians(xy: npt.NDArray[np.float64], known_xy: npt.NDArray[np.float64],
                   known_h: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Per point: the median height of the known buildings near it, NaN with too few."""
    out = np.full(len(xy), np.nan)
    if len(known_xy) < NEARBY_MIN or not len(xy):
        return out
    from scipy.spatial import cKDTree  # here: scipy.spatial takes longer to import than maps

    k = min(NEARBY_K, len(known_xy))
    dist, idx = cKDTree(known_xy).query(xy, k=k, distance_upper_bound=NEARBY_M)
    dist, idx = dist.reshape(len(xy), k), idx.reshape(len(xy), k)
    found = np.isfinite(dist)
    h = np.where(found, known_h[np.minimum(idx, len(known_h) - 1)], np.nan)
    enough = found.sum(axis=1) >= NEARBY_MIN
    if enough.any():
        out[enough] = np.nanmedian(h[enough], axis=1)
    return out


def estimate(hint: float | None, nearby: float) -> tuple[float, str]:
    """The estimated height and its source from a type/hint height and a nearby median."""
    best, source = FLOOR_M, "floor"
    if hint is not None and hint > best:
        best, source = hint, "estimated-type"
    if np.isfinite(nearby) and nearby > best:
        best, source = float(nearby), "estimated-nearby"
    return best, source
