"""Saving and loading a built network (GeoJSON, nodes as Points, edges as LineStrings)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import networkx as nx
import pytest
from shapely import Point, box

from maps.load import load_map, local_projection
from maps.model import Building, CityMap, MapError, NoFlyZone, Pad
from maps.netio import load_network, save_network
from maps.network import build_network
from maps.synth import synth_city

ORIGIN = (151.2093, -33.8688)


def hand_city() -> CityMap:
    blds = (
        Building("A", box(0, 0, 10, 10), 20.0, name="Alpha", mission_pad=1),
        Building("B", box(100, 0, 110, 10), 35.5,
                 pad=Pad(charger=False, charge_per_s=0.002, busy=((10.0, 20.0), (50.0, 80.5)))),
        Building("C", box(50, 40, 70, 60), 12.25, pad=Pad(charge_per_s=0.01)),
        Building("D", box(-60, 30, -40, 45), 60.0, name="Dé, ünïcode", min_height=5.0),
        Building("E", box(50, 2, 55, 8), 90.0),  # blocks A-B
    )
    zones = (
        NoFlyZone("Z1", box(-20, -80, 20, -40), name="Barracks"),
        NoFlyZone("Z2", Point(150, 150).buffer(20), floor=10.0, ceiling=120.0),
        NoFlyZone("Z3", box(200, 200, 220, 230), restriction="PROHIBITED",
                  applicability=({"permanent": "NO", "startDateTime": "2026-01-01T00:00:00Z"},)),
    )
    return CityMap("hand", ORIGIN, blds, zones)


def strict_json(path: Path) -> dict[str, object]:
    def reject(name: str) -> None:
        msg = f"non-standard JSON constant {name}"
        raise AssertionError(msg)

    return json.loads(path.read_text(encoding="utf-8"), parse_constant=reject)


def assert_same(G: nx.Graph, H: nx.Graph) -> None:
    assert list(G.nodes(data=True)) == list(H.nodes(data=True))
    assert list(G.edges(data=True)) == list(H.edges(data=True))
    assert G.graph == H.graph
    assert nx.utils.graphs_equal(G, H)


def test_round_trip_is_exact(tmp_path: Path) -> None:
    G = build_network(hand_city(), width_m=1.5, clearance_m=0.5, max_range_m=400.0)
    assert 0 < G.number_of_edges() < G.graph["candidate_pairs"]  # some pairs blocked
    out = tmp_path / "net.geojson"
    save_network(G, out)
    H = load_network(out)
    assert_same(G, H)
    assert H.nodes["B"]["pad"] == Pad(charger=False, charge_per_s=0.002,
                                      busy=((10.0, 20.0), (50.0, 80.5)))
    assert H.graph["no_fly"][1].ceiling == 120.0 and math.isinf(H.graph["no_fly"][0].ceiling)
    z3 = H.graph["no_fly"][2]
    assert z3.restriction == "PROHIBITED" and z3.applicability == G.graph["no_fly"][2].applicability
    # And again: a loaded network saves to the same file.
    again = tmp_path / "again.geojson"
    save_network(H, again)
    assert again.read_bytes() == out.read_bytes()


def test_round_trip_of_synthetic_and_bundled_networks(tmp_path: Path) -> None:
    for city in (synth_city(150, seed=4), load_map("testbed")):
        G = build_network(city, width_m=0.5, max_range_m=city.max_range_m)
        assert G.number_of_edges() > 0
        out = tmp_path / f"{city.name}.geojson"
        save_network(G, out)
        assert_same(G, load_network(out))


def test_file_is_geojson_with_points_lines_and_lonlat(tmp_path: Path) -> None:
    G = build_network(hand_city(), width_m=1.5)
    out = tmp_path / "net.geojson"
    save_network(G, out)
    raw = strict_json(out)
    assert raw["type"] == "FeatureCollection"
    meta = raw["skyway"]
    assert isinstance(meta, dict) and meta["kind"] == "network" and meta["origin"] == list(ORIGIN)
    feats = raw["features"]
    assert isinstance(feats, list)
    kinds = [(f["geometry"]["type"], f["properties"]["kind"]) for f in feats]
    assert kinds.count(("Point", "node")) == 5
    assert kinds.count(("LineString", "edge")) == G.number_of_edges()
    assert kinds.count(("Polygon", "no-fly")) == 3
    to_local, _ = local_projection(ORIGIN)
    points = {}
    for f in feats:
        p, g = f["properties"], f["geometry"]
        if p["kind"] == "node":
            lon, lat, z = g["coordinates"]
            assert -180 <= lon <= 180 and -90 <= lat <= 90
            x, y = to_local(lon, lat)
            assert (float(x), float(y)) == pytest.approx((p["x"], p["y"]), abs=1e-6)
            assert z == p["z"] == G.nodes[p["id"]]["z"]
            points[p["id"]] = g["coordinates"]
    for f in feats:
        p, g = f["properties"], f["geometry"]
        if p["kind"] == "edge":
            assert g["coordinates"] == [points[p["source"]], points[p["target"]]]
            assert p["length"] == G.edges[p["source"], p["target"]]["length"]


def test_loaded_network_rebuilds_identically(tmp_path: Path) -> None:
    """A saved network is what build_network gives for the same map and options."""
    city = synth_city(120, seed=9)
    G = build_network(city, width_m=2.0, max_range_m=300.0)
    out = tmp_path / "n.geojson"
    save_network(G, out)
    H = load_network(out)
    again = build_network(city, width_m=2.0, max_range_m=300.0)
    assert sorted(H.edges) == sorted(again.edges)


def test_load_errors_name_the_culprit(tmp_path: Path) -> None:
    missing = tmp_path / "none.geojson"
    with pytest.raises(MapError, match=r"none\.geojson: cannot read"):
        load_network(missing)
    bad = tmp_path / "bad.geojson"
    bad.write_text("{not json", encoding="utf-8")
    with pytest.raises(MapError, match=r"bad.geojson: not JSON \(invalid JSON at line 1"):
        load_network(bad)
    a_map = tmp_path / "map.geojson"
    a_map.write_text(json.dumps({"type": "FeatureCollection", "features": []}), encoding="utf-8")
    with pytest.raises(MapError, match=r"map\.geojson: not a skyway network file"):
        load_network(a_map)

    G = build_network(hand_city(), width_m=1.5)
    good = tmp_path / "good.geojson"
    save_network(G, good)
    raw = strict_json(good)
    feats = raw["features"]
    assert isinstance(feats, list)
    k = next(i for i, f in enumerate(feats) if f["properties"]["kind"] == "edge")
    feats[k]["properties"]["target"] = "nowhere"
    broken = tmp_path / "broken.geojson"
    broken.write_text(json.dumps(raw), encoding="utf-8")
    with pytest.raises(MapError, match=f"broken.geojson: feature {k}: .*unknown node 'nowhere'"):
        load_network(broken)
    feats[0]["properties"]["x"] = "five"
    broken.write_text(json.dumps(raw), encoding="utf-8")
    with pytest.raises(MapError, match="feature 0: node 'A' field 'x' must be a number"):
        load_network(broken)


def test_save_errors_name_the_culprit(tmp_path: Path) -> None:
    G = build_network(hand_city(), width_m=1.5)
    with pytest.raises(MapError, match=r"n\.geojson: cannot write"):
        save_network(G, tmp_path / "no" / "such" / "n.geojson")
    G.nodes["C"]["rating"] = math.nan
    with pytest.raises(MapError, match="network node 'C'"):
        save_network(G, tmp_path / "n.geojson")
