"""Load a city map: a bundled name, a GeoJSON file or an OSM extract, validated and projected.

This is the dispatcher: GeoJSON maps are parsed by ``maps.geojson``, OSM extracts imported by
``maps.osm``, both in the local frame of ``maps.frame``. The names they define are re-exported
here, where callers have always found them.
"""

from __future__ import annotations

from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from maps.frame import Transform, local_projection, project_geometries
from maps.geojson import (
    LEVEL_HEIGHT_M,
    MISSION_PADS,
    map_to_geojson,
    parse_collection,
    parse_pad,
    read_json,
    write_geojson,
)
from maps.model import CityMap, MapError

BUNDLED: tuple[str, ...] = ("sydney-cbd", "testbed")
GEOJSON_SUFFIXES = (".geojson", ".json")
OSM_SUFFIXES = (".osm", ".osm.pbf", ".pbf", ".osm.bz2", ".osm.gz")

__all__ = [
    "BUNDLED", "GEOJSON_SUFFIXES", "LEVEL_HEIGHT_M", "MISSION_PADS", "OSM_SUFFIXES",
    "Transform", "bundled_path", "load_map", "local_projection", "map_to_geojson",
    "parse_collection", "parse_pad", "project_geometries", "read_json", "save_map",
    "write_geojson",
]


def bundled_path(name: str) -> Path:
    """The file of a bundled map, found with importlib.resources."""
    if name not in BUNDLED:
        msg = f"unknown bundled map {name!r}; bundled: {', '.join(BUNDLED)}"
        raise MapError(msg)
    ref = resources.files("maps").joinpath("data", f"{name}.geojson")
    return Path(str(ref))


def load_map(name_or_path: str | Path) -> CityMap:
    """A bundled map by name, or a GeoJSON (.geojson/.json) or OSM (.osm, .osm.pbf) file."""
    key = str(name_or_path)
    if key in BUNDLED:
        return _load_geojson(bundled_path(key), source=key)
    path = Path(key)
    lower = path.name.lower()
    if lower.endswith(OSM_SUFFIXES):
        from maps.osm import load_osm

        return load_osm(path)
    if not path.suffix:
        msg = f"unknown map {key!r}: not a bundled map ({', '.join(BUNDLED)}) nor a file path"
        raise MapError(msg)
    if not path.exists():
        msg = f"{path}: map file not found"
        raise MapError(msg)
    if not lower.endswith(GEOJSON_SUFFIXES):
        msg = f"{path}: unknown map format {path.suffix!r} (want .geojson, .json, .osm or .osm.pbf)"
        raise MapError(msg)
    return _load_geojson(path, source=str(path))


def _load_geojson(path: Path, *, source: str) -> CityMap:
    return parse_collection(read_json(path, source=source, what="GeoJSON"), source=source)


def save_map(city: CityMap, path: str | Path, *, extra: Mapping[str, Any] | None = None) -> None:
    """Write ``city`` as GeoJSON (see ``maps.geojson.map_to_geojson``)."""
    write_geojson(map_to_geojson(city, extra=extra), path)
