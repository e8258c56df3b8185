"""Generate the bundled maps sydney-cbd.geojson and testbed.geojson (not imported at run time).

Run from the repository root: ``python maps/data/make_bundled.py``. The output is deterministic
(seeded) and committed; see README.md in this folder for what the maps are and are not.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Point, Polygon, box
from shapely.geometry.base import BaseGeometry

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))

from maps.load import (  # noqa: E402
    local_projection,
    parse_collection,
    project_geometries,
    write_geojson,
)

# ---------------------------------------------------------------------------------------------
# Sydney CBD (approximate)
# ---------------------------------------------------------------------------------------------
SYD_ORIGIN = (151.2080, -33.8700)  # near Pitt Street Mall / Sydney Tower
GRID_DEG = -11.0  # George St runs about 11 degrees east of north (Circular Quay to Central)

# Landmark towers: (id, name, lon, lat, height m, footprint (along-street m, across m), pad).
# Heights are the published architectural/roof heights (Wikipedia, CTBUH, SMH 2022); positions are
# approximate (street address to about 30 m).
LANDMARKS: list[tuple[str, str, float, float, float, tuple[float, float], Any]] = [
    ("sydney-tower", "Sydney Tower", 151.2089, -33.8705, 309.0, (0.0, 26.0), False),
    ("crown-sydney", "Crown Sydney", 151.2012, -33.8625, 271.3, (45.0, 40.0), True),
    ("salesforce-tower", "Salesforce Tower", 151.2086, -33.8624, 263.0, (55.0, 45.0), True),
    ("chifley-tower", "Chifley Tower", 151.2118, -33.8656, 244.0, (50.0, 45.0),
     {"busy": [[0.0, 900.0]]}),
    ("citigroup-centre", "Citigroup Centre", 151.2078, -33.8733, 243.0, (50.0, 45.0), True),
    ("deutsche-bank-place", "Deutsche Bank Place", 151.2112, -33.8668, 240.0, (45.0, 35.0),
     True),
    ("greenland-centre", "Greenland Centre", 151.2076, -33.8749, 235.0, (40.0, 35.0), True),
    ("world-tower", "World Tower", 151.2064, -33.8764, 230.0, (45.0, 40.0), True),
    ("mlc-centre", "MLC Centre", 151.2096, -33.8687, 228.0, (40.0, 40.0),
     {"busy": [[600.0, 1200.0], [3000.0, 3600.0]]}),
    ("governor-phillip-tower", "Governor Phillip Tower", 151.2110, -33.8639, 227.0,
     (45.0, 40.0), True),
    ("aurora-place", "Aurora Place", 151.2128, -33.8647, 219.0, (45.0, 35.0), True),
    ("international-tower-1", "International Towers Sydney, Tower One", 151.2020, -33.8640,
     217.0, (60.0, 45.0), True),
    ("quay-quarter-tower", "Quay Quarter Tower (former AMP Centre)", 151.2102, -33.8630, 216.0,
     (50.0, 40.0), {"charge_per_s": 0.02, "busy": []}),
    ("grosvenor-place", "Grosvenor Place", 151.2075, -33.8632, 180.0, (55.0, 45.0), True),
    ("international-tower-2", "International Towers Sydney, Tower Two", 151.2025, -33.8653,
     178.0, (55.0, 40.0), True),
    ("australia-square", "Australia Square", 151.2079, -33.8654, 170.0, (0.0, 46.0),
     {"charge_per_s": 0.02, "busy": [[1800.0, 2400.0]]}),
    ("international-tower-3", "International Towers Sydney, Tower Three", 151.2030, -33.8665,
     168.0, (55.0, 40.0), True),
    ("gateway", "Gateway (1 Macquarie Place)", 151.2098, -33.8621, 164.0, (45.0, 40.0), False),
]

# Seven no-fly zones at sensitive sites: (id, name, lon, lat, shape, size m, ceiling m or None).
# "box" sizes are (along-street, across); "circle" sizes are (radius,).
NO_FLY: list[tuple[str, str, float, float, str, tuple[float, ...], float | None]] = [
    ("nfz-government-house", "Government House", 151.2148, -33.8597, "circle", (110.0,), None),
    ("nfz-parliament-hospital", "Parliament House and Sydney Hospital", 151.2129, -33.8677,
     "box", (230.0, 70.0), None),
    ("nfz-circular-quay", "Circular Quay ferry wharves and Harbour Bridge approach", 151.2100,
     -33.8603, "box", (70.0, 330.0), 60.0),
    ("nfz-barracks-cathedral", "Hyde Park Barracks and St Mary's Cathedral", 151.2127, -33.8712,
     "box", (200.0, 90.0), 120.0),
    ("nfz-town-hall", "Sydney Town Hall and St Andrew's Cathedral", 151.2061, -33.8735, "box",
     (90.0, 60.0), 80.0),
    ("nfz-central-station", "Central Station", 151.2066, -33.8830, "circle", (140.0,), 100.0),
    ("nfz-opera-house", "Sydney Opera House and Bennelong Point", 151.2153, -33.8572, "circle",
     (150.0,), None),
]

# Open ground without buildings: Hyde Park (two halves) and Wynyard Park, as lon/lat centres with
# (along, across) sizes in metres.
PARKS: list[tuple[float, float, tuple[float, float]]] = [
    (151.2112, -33.8735, (560.0, 190.0)),  # Hyde Park, St James to Liverpool St
    (151.2063, -33.8660, (80.0, 45.0)),  # Wynyard Park
]


def _frame_axes(deg: float) -> tuple[np.ndarray, np.ndarray]:
    t = math.radians(deg)
    return np.array([-math.sin(t), math.cos(t)]), np.array([math.cos(t), math.sin(t)])


def _oriented_box(cx: float, cy: float, along: float, across: float, deg: float) -> Polygon:
    au, av = _frame_axes(deg)
    c = np.array([cx, cy])
    pts = [c + su * along / 2 * au + sv * across / 2 * av
           for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    return Polygon(pts)


def _footprint(cx: float, cy: float, size: tuple[float, ...], deg: float) -> BaseGeometry:
    if size[0] == 0.0:  # a round tower: a polygon approximating a circle of that diameter
        return Point(cx, cy).buffer(size[1] / 2, quad_segs=4)
    return _oriented_box(cx, cy, size[0], size[1], deg)


def _ll_feature(geom: BaseGeometry, props: dict[str, Any], to_lonlat: Any) -> dict[str, Any]:
    g = project_geometries([geom], to_lonlat)[0]
    g = shapely.set_precision(g, 0.0)
    ring = [[round(x, 8), round(y, 8)] for x, y in g.exterior.coords]
    return {"type": "Feature", "properties": props,
            "geometry": {"type": "Polygon", "coordinates": [ring]}}


def sydney() -> dict[str, Any]:
    """The approximate Sydney CBD collection."""
    rng = np.random.default_rng(2021)
    to_local, to_lonlat = local_projection(SYD_ORIGIN)
    au, av = _frame_axes(GRID_DEG)

    def local(lon: float, lat: float) -> tuple[float, float]:
        x, y = to_local(lon, lat)
        return float(x), float(y)

    landmarks: list[tuple[dict[str, Any], BaseGeometry]] = []
    for fid, name, lon, lat, h, size, pad in LANDMARKS:
        x, y = local(lon, lat)
        props: dict[str, Any] = {"id": fid, "name": name, "height": h}
        if pad is not True:
            props["pad"] = pad
        landmarks.append((props, _footprint(x, y, size, GRID_DEG)))

    zones: list[tuple[dict[str, Any], BaseGeometry]] = []
    for fid, name, lon, lat, kind, dims, ceiling in NO_FLY:
        x, y = local(lon, lat)
        geom = (Point(x, y).buffer(dims[0], quad_segs=8) if kind == "circle"
                else _oriented_box(x, y, dims[0], dims[1], GRID_DEG))
        zp: dict[str, Any] = {"id": fid, "kind": "no-fly", "name": name}
        if ceiling is not None:
            zp["ceiling"] = ceiling
        zones.append((zp, geom))
    parks = [_oriented_box(*local(lon, lat), s[0], s[1], GRID_DEG) for lon, lat, s in PARKS]

    # The street grid in the rotated frame: u along George St (north-north-east), v across it.
    # North-south streets (v, from Sussex St in the west to Macquarie St in the east) and the
    # cross streets (u, from Alfred St at Circular Quay down to Central).
    street_v = [-330.0, -235.0, -150.0, -70.0, 0.0, 105.0, 190.0, 280.0, 370.0]
    street_u = np.arange(-1500.0, 1000.0, 160.0).tolist()
    half_street = 10.0
    keep_out = shapely.union_all(
        [g.buffer(8.0) for _, g in landmarks] + [g.buffer(6.0) for _, g in zones] + parks
    )
    water = _harbour(local)
    filler: list[tuple[dict[str, Any], BaseGeometry]] = []
    n = 0
    for i in range(len(street_u) - 1):
        for j in range(len(street_v) - 1):
            ua, ub = street_u[i] + half_street, street_u[i + 1] - half_street
            va, vb = street_v[j] + half_street, street_v[j + 1] - half_street
            n_lots = int(rng.integers(2, 4))
            cuts = np.linspace(ua, ub, n_lots + 1)
            for k in range(n_lots):
                g = rng.uniform(2.0, 6.0, size=4)
                a0, a1 = cuts[k] + g[0], cuts[k + 1] - g[1]
                b0, b1 = va + g[2], vb - g[3]
                cu, cv = (a0 + a1) / 2, (b0 + b1) / 2
                c = cu * au + cv * av
                lot = _oriented_box(float(c[0]), float(c[1]), a1 - a0, b1 - b0, GRID_DEG)
                if lot.intersects(keep_out) or lot.intersects(water):
                    continue
                n += 1
                h = _filler_height(rng, float(np.hypot(*c)))
                props = {"id": f"syd-{n:03d}", "height": h}
                roll = rng.random()
                if roll < 0.04:
                    props["pad"] = False
                elif roll < 0.08:
                    t0 = float(rng.integers(0, 6)) * 600.0
                    props["pad"] = {"busy": [[t0, t0 + 600.0]]}
                filler.append((props, lot))

    features = [_ll_feature(g, p, to_lonlat) for p, g in landmarks + filler]
    features += [_ll_feature(g, p, to_lonlat) for p, g in zones]
    return {
        "type": "FeatureCollection",
        "skyway": {
            "name": "sydney-cbd",
            "origin": list(SYD_ORIGIN),
            "drone": "cbd-demo",
            "max_range_m": 800.0,
            "note": "approximate model of Sydney's CBD between Circular Quay and Central: the real "
                    "street grid's orientation and landmark towers at their published heights "
                    "in approximate positions, with generated low and mid-rise blocks between; "
                    "no-fly zones are illustrative, not CASA airspace. Not for navigation.",
        },
        "features": features,
    }


def _harbour(local: Any) -> BaseGeometry:
    """Water north of Circular Quay and west of the Sussex St ridge (Darling Harbour), roughly."""
    pts = [(151.1990, -33.8550), (151.2200, -33.8550), (151.2200, -33.8590),
           (151.2080, -33.8607), (151.2040, -33.8600), (151.2035, -33.8625),
           (151.2000, -33.8680), (151.2010, -33.8740), (151.1990, -33.8760)]
    return Polygon([local(lon, lat) for lon, lat in pts])


def _filler_height(rng: np.random.Generator, r: float) -> float:
    """A CBD block height: mostly 12-60 m, more mid-rises (60-140 m) near the core."""
    core = math.exp(-r / 700.0)
    if rng.random() < 0.25 * core:
        return round(float(rng.uniform(60.0, 140.0)), 1)
    return round(float(np.clip(rng.lognormal(math.log(28.0), 0.45), 10.0, 60.0)), 1)


# ---------------------------------------------------------------------------------------------
# Indoor test bed: a 3 m x 2 m tabletop, roofs 0.2-1.2 m, map metres are real tabletop metres
# ---------------------------------------------------------------------------------------------
TESTBED_ORIGIN = (151.1940, -33.8886)  # University of Sydney, Darlington campus (nominal)

# (id, name, x, y, height m, mission pad or None, pad): x east, y north of the table's centre.
TESTBED_ROOFS: list[tuple[str, str, float, float, float, int | None, Any]] = [
    ("A", "Rooftop A", -1.20, -0.70, 0.20, 1, True),
    ("B", "Rooftop B", -0.45, -0.75, 0.45, 2, True),
    ("C", "Rooftop C", 0.35, -0.70, 0.30, 3, True),
    ("D", "Rooftop D", 1.20, -0.65, 0.60, 4, True),
    ("E", "Rooftop E", -1.15, 0.10, 0.80, 5, True),
    ("F", "Rooftop F", 1.15, 0.15, 0.40, 6, {"busy": [[5.0, 15.0]]}),
    ("G", "Rooftop G", -0.40, 0.70, 0.35, 7, True),
    ("H", "Rooftop H", 0.90, 0.75, 0.25, 8, True),
    ("T1", "Tower T1", -0.30, -0.05, 1.20, None, False),
    ("T2", "Tower T2", 0.35, 0.20, 1.00, None, True),
]
TESTBED_NO_FLY: list[tuple[str, str, float, float, float, float, float | None]] = [
    ("nfz-1", "virtual barrier 1", 0.00, -0.40, 0.20, 0.20, None),
    ("nfz-2", "virtual barrier 2", 0.40, 0.70, 0.25, 0.15, 0.90),
    ("nfz-3", "virtual barrier 3", -0.80, 0.40, 0.18, 0.18, None),
]
ROOF_M = 0.24  # each model building is 24 cm square; a Tello EDU mission pad fits on top


def testbed() -> dict[str, Any]:
    """The tabletop test bed collection."""
    _, to_lonlat = local_projection(TESTBED_ORIGIN)
    feats: list[dict[str, Any]] = []
    for fid, name, x, y, h, mission, pad in TESTBED_ROOFS:
        props: dict[str, Any] = {"id": fid, "name": name, "height": h}
        if pad is not True:
            props["pad"] = pad
        if mission is not None:
            props["mission_pad"] = mission
        half = ROOF_M / 2
        feats.append(_ll_feature(box(x - half, y - half, x + half, y + half), props, to_lonlat))
    for fid, name, x, y, w, d, ceiling in TESTBED_NO_FLY:
        zp: dict[str, Any] = {"id": fid, "kind": "no-fly", "name": name}
        if ceiling is not None:
            zp["ceiling"] = ceiling
        feats.append(_ll_feature(box(x - w / 2, y - d / 2, x + w / 2, y + d / 2), zp, to_lonlat))
    return {
        "type": "FeatureCollection",
        "skyway": {
            "name": "testbed",
            "origin": list(TESTBED_ORIGIN),
            "drone": "tello-demo",
            "max_range_m": 1.5,
            # 24 cm roofs 0.2-1.2 m high: fly 40 cm over them (a Tello sees its mission pads
            # from 0.3-1.2 m), arrive within 5 cm of a roof's centre, land on a 10 cm disc.
            "fly_clearance_m": 0.4,
            "arrive_tolerance_m": 0.05,
            "pad_radius_m": 0.1,
            "scale": "map metres are tabletop metres: a Tello backend flies x100 in cm",
            "note": "indoor tabletop test bed after the seed paper's: a 3 m x 2 m table, ten model "
                    "rooftops 0.2-1.2 m high, Tello EDU mission pads 1-8 on eight of them, three "
                    "virtual-barrier no-fly zones.",
        },
        "features": feats,
    }


def main() -> None:
    for name, make in (("sydney-cbd", sydney), ("testbed", testbed)):
        collection = make()
        city = parse_collection(collection, source=name)  # validate before writing
        write_geojson(collection, HERE / f"{name}.geojson")
        print(f"{name}: {len(city.buildings)} buildings, {len(city.no_fly)} no-fly zones")


if __name__ == "__main__":
    main()
