"""The map's local frame: east-north-up metres around an origin (lon, lat), with pyproj."""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache
from typing import Any

import numpy as np
import shapely

Transform = Callable[[Any, Any], tuple[np.ndarray, np.ndarray]]


@lru_cache(maxsize=64)
def local_projection(origin: tuple[float, float]) -> tuple[Transform, Transform]:
    """``(to_local, to_lonlat)`` for the east-north-up frame in metres around ``origin``.

    Both take and return arrays (or scalars) of x and y: ``to_local(lon, lat) -> (x, y)`` and
    ``to_lonlat(x, y) -> (lon, lat)``. The frame is pyproj's azimuthal equidistant projection
    centred on the origin, which is exact in distance and bearing from the origin and within
    millimetres of a tangent plane over a city.
    """
    from pyproj import Transformer

    lon0, lat0 = float(origin[0]), float(origin[1])
    local = f"+proj=aeqd +lat_0={lat0!r} +lon_0={lon0!r} +datum=WGS84 +units=m +no_defs"
    fwd = Transformer.from_crs("EPSG:4326", local, always_xy=True)
    inv = Transformer.from_crs(local, "EPSG:4326", always_xy=True)

    def to_local(lon: Any, lat: Any) -> tuple[np.ndarray, np.ndarray]:
        x, y = fwd.transform(np.asarray(lon, dtype=float), np.asarray(lat, dtype=float))
        return np.asarray(x), np.asarray(y)

    def to_lonlat(x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
        lon, lat = inv.transform(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        return np.asarray(lon), np.asarray(lat)

    return to_local, to_lonlat


def project_geometries(geoms: Any, transform: Transform) -> np.ndarray:
    """Apply an ``(x, y) -> (x, y)`` array transform to every coordinate of ``geoms`` at once."""

    def xy(coords: np.ndarray) -> np.ndarray:
        a, b = transform(coords[:, 0], coords[:, 1])
        return np.column_stack([a, b])

    return np.asarray(shapely.transform(np.asarray(geoms, dtype=object), xy))
