"""maps.load: bundled maps, projection, validation errors naming their culprit, round trips."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np
import pytest
import shapely
from pyproj import Geod

from maps.load import (
    bundled_path,
    load_map,
    local_projection,
    map_to_geojson,
    parse_collection,
    write_geojson,
)
from maps.model import MapError, Pad
from maps.network import build_network
from planners.energy import load_profile

ORIGIN = (151.2, -33.87)


def _square(x: float, y: float, half: float = 10.0) -> list[list[list[float]]]:
    """A lon/lat square ring around local (x, y) metres of ORIGIN."""
    _, to_lonlat = local_projection(ORIGIN)
    xs = np.array([x - half, x + half, x + half, x - half, x - half])
    ys = np.array([y - half, y - half, y + half, y + half, y - half])
    lon, lat = to_lonlat(xs, ys)
    return [np.column_stack([lon, lat]).tolist()]


def _building(fid: str, x: float, y: float, **props: Any) -> dict[str, Any]:
    p: dict[str, Any] = {"id": fid, "height": 20.0}
    p.update(props)
    return {"type": "Feature", "properties": p,
            "geometry": {"type": "Polygon", "coordinates": _square(x, y)}}


def _collection(*features: dict[str, Any]) -> dict[str, Any]:
    return {"type": "FeatureCollection", "skyway": {"name": "t", "origin": list(ORIGIN)},
            "features": list(features)}


def _good() -> dict[str, Any]:
    zone = {"type": "Feature", "properties": {"id": "z1", "kind": "no-fly", "ceiling": 50.0},
            "geometry": {"type": "Polygon", "coordinates": _square(0.0, 100.0, 20.0)}}
    return _collection(_building("a", 0, 0), _building("b", 60, 0, name="Bee"), zone)


def _write(tmp_path: Path, obj: Any, name: str = "m.geojson") -> Path:
    p = tmp_path / name
    p.write_text(obj if isinstance(obj, str) else json.dumps(obj), encoding="utf-8")
    return p


# --- bundled maps -------------------------------------------------------------------------


def test_sydney_cbd_has_its_landmarks_zones_and_honest_label() -> None:
    city = load_map("sydney-cbd")
    assert len(city.buildings) >= 150
    assert len(city.no_fly) == 7
    assert sum(math.isfinite(z.ceiling) for z in city.no_fly) >= 2
    by_name = {b.name: b for b in city.buildings if b.name}
    assert by_name["Sydney Tower"].height == 309.0
    assert by_name["Crown Sydney"].height == pytest.approx(271.3)
    assert by_name["Salesforce Tower"].height == 263.0
    assert by_name["Governor Phillip Tower"].height == 227.0
    assert by_name["Australia Square"].height == 170.0
    assert city.drone == "cbd-demo" and city.max_range_m == 800.0
    raw = json.loads(bundled_path("sydney-cbd").read_text(encoding="utf-8"))
    assert "approximate" in raw["skyway"]["note"]
    pads = [b.pad for b in city.buildings]
    assert any(not p.charger for p in pads) and any(p.busy for p in pads)
    # Inside the CBD box between Circular Quay and Central.
    lon, lat = local_projection(city.origin)[1](*shapely.get_coordinates(
        shapely.centroid(np.array([b.footprint for b in city.buildings]))).T)
    assert lat.min() > -33.886 and lat.max() < -33.859
    assert lon.min() > 151.199 and lon.max() < 151.216


def test_sydney_grid_is_rotated_like_george_street() -> None:
    """The generated lots' sides run about 11 degrees east of north, like the real grid."""
    city = load_map("sydney-cbd")
    angles = []
    for b in city.buildings:
        if b.name:
            continue
        x, y = np.asarray(b.footprint.exterior.coords).T
        dx, dy = np.diff(x), np.diff(y)
        k = int(np.argmax(np.hypot(dx, dy)))
        angles.append(math.degrees(math.atan2(dy[k], dx[k])) % 90.0)
    med = float(np.median(angles))  # a side at -11 deg from north is at 79 deg mod 90
    assert 75.0 < med < 82.0


def test_testbed_has_eight_mission_pads_spaced_apart() -> None:
    city = load_map("testbed")
    assert 8 <= len(city.buildings) <= 12
    assert 2 <= len(city.no_fly) <= 3
    pads = {b.mission_pad: b for b in city.buildings if b.mission_pad is not None}
    assert sorted(pads) == list(range(1, 9))
    assert all(0.2 <= b.height <= 1.2 for b in city.buildings)
    roofs = [shapely.point_on_surface(b.footprint) for b in pads.values()]
    gaps = [a.distance(b) for i, a in enumerate(roofs) for b in roofs[i + 1:]]
    assert min(gaps) > 0.5
    assert city.drone == "tello-demo"


@pytest.mark.parametrize(("name", "drone"), [("sydney-cbd", "cbd-demo"), ("testbed", "tello-demo")])
def test_bundled_networks_are_connected(name: str, drone: str) -> None:
    city = load_map(name)
    width = load_profile(drone).width_m
    graph = build_network(city, width_m=width, max_range_m=city.max_range_m)
    assert graph.number_of_nodes() == len(city.buildings)
    assert nx.is_connected(graph)
    assert graph.number_of_edges() < len(city.buildings) * (len(city.buildings) - 1) / 2


# --- projection ---------------------------------------------------------------------------


def test_local_frame_is_enu_metres_matching_geodesic_distances() -> None:
    to_local, to_lonlat = local_projection(ORIGIN)
    lon = np.array([151.2, 151.21, 151.19, 151.2])
    lat = np.array([-33.87, -33.87, -33.88, -33.86])
    x, y = to_local(lon, lat)
    assert (x[0], y[0]) == pytest.approx((0.0, 0.0), abs=1e-6)
    assert x[1] > 900 and abs(y[1]) < 5  # east
    assert y[3] > 1100 and abs(x[3]) < 1e-6  # north
    _, _, dist = Geod(ellps="WGS84").inv(np.full(4, ORIGIN[0]), np.full(4, ORIGIN[1]), lon, lat)
    assert np.hypot(x, y) == pytest.approx(dist, abs=1e-3)
    lon2, lat2 = to_lonlat(x, y)
    assert lon2 == pytest.approx(lon, abs=1e-10) and lat2 == pytest.approx(lat, abs=1e-10)


def test_origin_defaults_to_centroid_of_buildings(tmp_path: Path) -> None:
    raw = _good()
    del raw["skyway"]
    city = load_map(_write(tmp_path, raw))
    centroid = shapely.union_all([b.footprint for b in city.buildings]).centroid
    assert (centroid.x, centroid.y) == pytest.approx((0.0, 0.0), abs=0.01)
    assert city.origin != ORIGIN
    assert city.name == "m"


def test_good_map_loads_with_fields(tmp_path: Path) -> None:
    city = load_map(_write(tmp_path, _good()))
    a, b = city.buildings
    assert (a.id, a.height, a.pad) == ("a", 20.0, Pad())
    assert b.name == "Bee"
    assert a.footprint.area == pytest.approx(400.0, rel=1e-6)
    assert a.footprint.centroid.x == pytest.approx(0.0, abs=1e-6)
    (z,) = city.no_fly
    assert (z.id, z.floor, z.ceiling) == ("z1", 0.0, 50.0)
    assert z.polygon.centroid.y == pytest.approx(100.0, abs=1e-6)


def test_levels_fallback_and_string_heights(tmp_path: Path) -> None:
    raw = _collection(_building("a", 0, 0, height=None, **{"building:levels": 4}),
                      _building("b", 60, 0, height="40ft"))
    city = load_map(_write(tmp_path, raw))
    assert city.buildings[0].height == 12.0
    assert city.buildings[1].height == pytest.approx(12.192)


def test_pads_parse(tmp_path: Path) -> None:
    raw = _collection(
        _building("a", 0, 0, pad=False),
        _building("b", 60, 0, pad={"charge_per_s": 0.004, "busy": [[10, 20], [0, 5]]}),
        _building("c", 120, 0, pad=True, mission_pad=3),
    )
    a, b, c = load_map(_write(tmp_path, raw)).buildings
    assert a.pad == Pad(charger=False)
    assert b.pad == Pad(charge_per_s=0.004, busy=((0.0, 5.0), (10.0, 20.0)))
    assert c.pad == Pad() and c.mission_pad == 3


def test_round_trip_through_geojson(tmp_path: Path) -> None:
    city = load_map("testbed")
    out = tmp_path / "t.geojson"
    write_geojson(map_to_geojson(city), out)
    back = load_map(out)
    assert [b.id for b in back.buildings] == [b.id for b in city.buildings]
    assert [(b.height, b.pad, b.mission_pad, b.name) for b in back.buildings] == [
        (b.height, b.pad, b.mission_pad, b.name) for b in city.buildings]
    for a, b in zip(city.buildings, back.buildings, strict=True):
        assert shapely.equals_exact(a.footprint, b.footprint, tolerance=1e-6)
    assert [(z.id, z.ceiling) for z in back.no_fly] == [(z.id, z.ceiling) for z in city.no_fly]
    assert (back.drone, back.max_range_m, back.origin) == (city.drone, city.max_range_m,
                                                           city.origin)
    flight = (city.fly_clearance_m, city.arrive_tolerance_m, city.pad_radius_m)
    assert flight == (0.4, 0.05, 0.1)  # the table's scale, not a city's
    assert (back.fly_clearance_m, back.arrive_tolerance_m, back.pad_radius_m) == flight


def test_the_maps_flight_defaults_ride_on_its_network() -> None:
    """The testbed's are graph attributes of its network; Sydney sets none (a city's defaults)."""
    from gcs.runner import runner_options

    tb = load_map("testbed")
    g = build_network(tb, width_m=0.1, max_range_m=tb.max_range_m)
    assert (g.graph["fly_clearance_m"], g.graph["arrive_tolerance_m"],
            g.graph["pad_radius_m"]) == (0.4, 0.05, 0.1)
    opts = runner_options(g)
    assert (opts.clearance_m, opts.arrive_tolerance_m) == (0.4, 0.05)
    assert runner_options(g, clearance_m=0.7).clearance_m == 0.7  # --fly-clearance wins
    syd = load_map("sydney-cbd")
    assert (syd.fly_clearance_m, syd.arrive_tolerance_m, syd.pad_radius_m) == (None, None, None)


# --- validation: every error names the culprit --------------------------------------------


def _mutate(fn: Any) -> dict[str, Any]:
    raw = copy.deepcopy(_good())
    fn(raw)
    return raw


def _props(i: int, **kv: Any) -> Any:
    def fn(raw: dict[str, Any]) -> None:
        raw["features"][i]["properties"].update(kv)
    return fn


def _bowtie_unrepairable(raw: dict[str, Any]) -> None:
    ring = raw["features"][0]["geometry"]["coordinates"][0]
    raw["features"][0]["geometry"]["coordinates"] = [[ring[0], ring[1], ring[0], ring[1],
                                                      ring[0]]]


BAD: list[tuple[str, Any, str]] = [
    ("missing-height", _props(0, height=None), r"feature 0 \('a'\): missing field 'height'"),
    ("negative-height", _props(1, height=-3), r"feature 1 \('b'\): field 'height' must be >= 0"),
    ("bad-height", _props(1, height="tall"), r"feature 1 \('b'\): field 'height'"),
    ("bad-levels", _props(0, height=None, **{"building:levels": "many"}),
     r"feature 0 \('a'\): field 'building:levels'"),
    ("duplicate-id", _props(1, id="a"),
     r"feature 1 \('a'\): duplicate id 'a' \(first used by feature 0\)"),
    ("missing-id", _props(0, id=None), r"feature 0: field 'id' must be a non-empty string"),
    ("unknown-kind", _props(1, kind="park"), r"feature 1 \('b'\): unknown kind 'park'"),
    ("floor-above-ceiling", _props(2, floor=80.0, ceiling=50.0),
     r"feature 2 \('z1'\): no-fly floor 80 m is not below its ceiling 50 m"),
    ("negative-floor", _props(2, floor=-1), r"feature 2 \('z1'\): field 'floor'"),
    ("pad-string", _props(0, pad="yes"), r"feature 0 \('a'\): field 'pad' must be true, false"),
    ("pad-rate", _props(0, pad={"charge_per_s": 0}),
     r"feature 0 \('a'\): field 'pad.charge_per_s' must be a number > 0"),
    ("pad-busy-order", _props(0, pad={"busy": [[5, 3]]}),
     r"feature 0 \('a'\): field 'pad.busy\[0\]' must have t0 < t1"),
    ("pad-busy-shape", _props(0, pad={"busy": [[1]]}),
     r"feature 0 \('a'\): field 'pad.busy\[0\]' must be \[t0, t1\]"),
    ("pad-unknown-key", _props(0, pad={"speed": 1}),
     r"feature 0 \('a'\): field 'pad' has unknown key 'speed'"),
    ("mission-pad-range", _props(0, mission_pad=9),
     r"feature 0 \('a'\): field 'mission_pad' must be an integer in 1..8"),
    ("mission-pad-zero", _props(0, mission_pad=0), r"feature 0 \('a'\): field 'mission_pad'"),
    ("mission-pad-type", _props(0, mission_pad="3"), r"feature 0 \('a'\): field 'mission_pad'"),
    ("mission-pad-dup", lambda r: (_props(0, mission_pad=2)(r), _props(1, mission_pad=2)(r)),
     r"feature 1 \('b'\): mission_pad 2 already on 'a'"),
    ("min-height", _props(0, min_height=25.0), r"feature 0 \('a'\): field 'min_height'"),
    ("point-geometry", lambda r: r["features"][0].update(
        geometry={"type": "Point", "coordinates": [151.2, -33.87]}),
     r"feature 0 \('a'\): geometry must be a Polygon or MultiPolygon, got 'Point'"),
    ("no-geometry", lambda r: r["features"][1].pop("geometry"),
     r"feature 1 \('b'\): missing or invalid 'geometry'"),
    ("projected-coords", lambda r: r["features"][0]["geometry"].update(
        coordinates=[[[0, 0], [300, 0], [300, 300], [0, 0]]]),
     r"feature 0 \('a'\): coordinates must be \[lon, lat\]"),
    ("malformed-coords", lambda r: r["features"][0]["geometry"].update(coordinates=[[[1]]]),
     r"feature 0 \('a'\): malformed Polygon coordinates"),
    ("unrepairable", _bowtie_unrepairable,
     r"feature 0 \('a'\): invalid polygon that cannot be repaired"),
    ("not-a-feature", lambda r: r["features"].append([1, 2]), r"feature 3: not a GeoJSON Feature"),
    ("bad-origin", lambda r: r["skyway"].update(origin=[500, 0]), r"skyway.origin must be"),
    ("bad-range", lambda r: r["skyway"].update(max_range_m=-5), r"skyway.max_range_m"),
    ("bad-clearance", lambda r: r["skyway"].update(fly_clearance_m=-0.1),
     r"skyway.fly_clearance_m must be a number >= 0, got -0.1"),
    ("bad-tolerance", lambda r: r["skyway"].update(arrive_tolerance_m=0),
     r"skyway.arrive_tolerance_m must be a number > 0, got 0"),
    ("bad-pad-radius", lambda r: r["skyway"].update(pad_radius_m="wide"),
     r"skyway.pad_radius_m must be a number > 0, got 'wide'"),
    ("no-buildings", lambda r: r.update(features=r["features"][2:]), r"the map has no buildings"),
    ("not-collection", lambda r: r.update(type="Feature"),
     r"not GeoJSON: want a FeatureCollection"),
    ("features-not-list", lambda r: r.update(features={}), r"'features' must be a list"),
]


@pytest.mark.parametrize(("mutate", "message"), [(m, msg) for _, m, msg in BAD],
                         ids=[case for case, _, _ in BAD])
def test_bad_map_names_the_culprit(tmp_path: Path, mutate: Any, message: str) -> None:
    path = _write(tmp_path, _mutate(mutate))
    with pytest.raises(MapError, match=message) as info:
        load_map(path)
    assert str(info.value).startswith(str(path))
    assert "\n" not in str(info.value)


def test_self_intersecting_polygon_is_repaired_with_a_warning(tmp_path: Path) -> None:
    _, to_lonlat = local_projection(ORIGIN)
    xs, ys = np.array([0.0, 20.0, 20.0, 0.0, 0.0]), np.array([0.0, 20.0, 0.0, 20.0, 0.0])
    lon, lat = to_lonlat(xs, ys)  # a bow tie: two triangles meeting at (10, 10)
    raw = _good()
    raw["features"][1]["geometry"]["coordinates"] = [np.column_stack([lon, lat]).tolist()]
    with pytest.warns(UserWarning, match=r"feature 1 \('b'\): invalid polygon .* repaired"):
        city = load_map(_write(tmp_path, raw))
    fixed = city.buildings[1].footprint
    assert fixed.is_valid
    assert fixed.area == pytest.approx(200.0, rel=1e-4)


@pytest.mark.parametrize(
    ("text", "message"),
    [("{not json", r"not GeoJSON \(invalid JSON at line 1 column 2\)"),
     ("[1, 2]", r"not GeoJSON: want a FeatureCollection"),
     ('"hello"', r"not GeoJSON")],
)
def test_not_geojson_names_the_file(tmp_path: Path, text: str, message: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(MapError, match=message) as info:
        load_map(path)
    assert str(path) in str(info.value)


def test_unknown_names_and_paths(tmp_path: Path) -> None:
    with pytest.raises(MapError, match=r"unknown map 'atlantis'"):
        load_map("atlantis")
    with pytest.raises(MapError, match=r"nope\.geojson: map file not found"):
        load_map(tmp_path / "nope.geojson")
    odd = _write(tmp_path, "x", name="m.csv")
    with pytest.raises(MapError, match=r"m\.csv: unknown map format '\.csv'"):
        load_map(odd)


def test_parse_collection_reports_its_source() -> None:
    raw = _mutate(_props(0, height=-1))
    with pytest.raises(MapError, match=r"^inline: feature 0 \('a'\)"):
        parse_collection(raw, source="inline")
