"""City maps and the line-of-sight skyway network built over their rooftops."""

from maps.ed269 import load_ed269, parse_ed269
from maps.health import map_health
from maps.load import BUNDLED, load_map, local_projection, map_to_geojson, save_map
from maps.model import Building, CityMap, MapError, NoFlyZone, Pad
from maps.netio import load_network, save_network
from maps.network import build_network
from maps.osm import import_osm, load_osm
from maps.pads import pad_of, with_busy, without_busy, without_chargers
from maps.render import render_svg
from maps.roofs import roofs_of
from maps.synth import synth_city, synth_geojson

__all__ = [
    "BUNDLED",
    "Building",
    "CityMap",
    "MapError",
    "NoFlyZone",
    "Pad",
    "build_network",
    "import_osm",
    "load_ed269",
    "load_map",
    "load_network",
    "load_osm",
    "local_projection",
    "map_health",
    "map_to_geojson",
    "pad_of",
    "parse_ed269",
    "render_svg",
    "roofs_of",
    "save_map",
    "save_network",
    "synth_city",
    "synth_geojson",
    "with_busy",
    "without_busy",
    "without_chargers",
]
