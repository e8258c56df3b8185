"""``skyway map ...`` through gcs.cli.main: exit codes, JSON shapes, defaults, bad input."""

from __future__ import annotations

import argparse
import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest
import shapely
from shapely.geometry import Point

from gcs.cli import main
from gcs.cmd_map import network_from_args
from maps.load import load_map

SVG = "{http://www.w3.org/2000/svg}"


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse refusing an option value
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def _json(capsys: pytest.CaptureFixture[str], *argv: str) -> Any:
    code, out, err = _run(capsys, *argv, "--json")
    assert code == 0, err
    return json.loads(out)


def test_build_json_on_testbed_uses_the_maps_defaults(capsys: pytest.CaptureFixture[str]) -> None:
    got = _json(capsys, "map", "build", "--map", "testbed")
    assert set(got) == {"nodes", "edges", "no_fly_zones", "seconds"}
    assert (got["nodes"], got["no_fly_zones"]) == (10, 3)
    assert 9 <= got["edges"] < 45 and 0 <= got["seconds"] < 5
    # Default range is the map's 1.5 m; lifting it can only add edges.
    wide = _json(capsys, "map", "build", "--map", "testbed", "--max-range", "none")
    assert wide["edges"] > got["edges"]


def test_edges_match_node_positions_and_range(capsys: pytest.CaptureFixture[str]) -> None:
    edges = _json(capsys, "map", "edges", "--map", "testbed")
    info = _json(capsys, "map", "info", "--map", "testbed")
    nodes = {n["id"]: n for n in info["nodes"]}
    assert edges and all(len(e) == 3 for e in edges)
    for a, b, length in edges:
        pa, pb = nodes[a], nodes[b]
        d = math.dist((pa["x"], pa["y"], pa["z"]), (pb["x"], pb["y"], pb["z"]))
        assert length == pytest.approx(d, abs=2e-3)
        assert length <= 1.5 + 1e-9
    assert len({(a, b) for a, b, _ in edges}) == len(edges)


def test_width_override_removes_edges(capsys: pytest.CaptureFixture[str]) -> None:
    thin = _json(capsys, "map", "edges", "--map", "testbed", "--max-range", "none")
    wide = _json(capsys, "map", "edges", "--map", "testbed", "--max-range", "none",
                 "--width", "0.6")
    assert {tuple(e[:2]) for e in wide} < {tuple(e[:2]) for e in thin}
    high = _json(capsys, "map", "edges", "--map", "testbed", "--max-range", "none",
                 "--clearance", "0.5")
    assert len(high) < len(thin)


def test_info_json(capsys: pytest.CaptureFixture[str]) -> None:
    info = _json(capsys, "map", "info", "--map", "testbed")
    assert set(info) == {"name", "origin", "buildings", "no_fly_zones", "nodes"}
    assert info["name"] == "testbed" and info["buildings"] == 10 and info["no_fly_zones"] == 3
    assert info["origin"] == [151.194, -33.8886]
    city = load_map("testbed")
    for node, b in zip(info["nodes"], city.buildings, strict=True):
        assert set(node) == {"id", "name", "x", "y", "z", "pad", "mission_pad"}
        assert node["id"] == b.id and node["z"] == b.height
        assert b.footprint.buffer(1e-3).contains(Point(node["x"], node["y"]))
    assert sorted(n["mission_pad"] for n in info["nodes"] if n["mission_pad"]) == list(range(1, 9))
    assert {"busy": [[5.0, 15.0]]} in [n["pad"] for n in info["nodes"]]


def test_default_map_is_sydney(capsys: pytest.CaptureFixture[str]) -> None:
    info = _json(capsys, "map", "info")
    assert info["name"] == "sydney-cbd" and info["no_fly_zones"] == 7
    code, out, _ = _run(capsys, "map", "build")
    assert code == 0 and "sydney-cbd" in out and "edges" in out


def test_network_from_args_defaults_and_overrides() -> None:
    ns = argparse.Namespace(map="sydney-cbd", drone=None)
    city, graph, profile = network_from_args(ns)
    assert profile.name == "cbd-demo"
    assert graph.graph["width_m"] == profile.width_m == 3.085
    assert graph.graph["max_range_m"] == 800.0 == city.max_range_m
    ns = argparse.Namespace(map="testbed", drone="tello-edu", width=0.2, clearance=0.05,
                            max_range=2.0)
    _, graph, profile = network_from_args(ns)
    assert profile.name == "tello-edu"
    assert (graph.graph["width_m"], graph.graph["clearance_m"], graph.graph["max_range_m"]) == (
        0.2, 0.05, 2.0)


def test_build_out_writes_a_network_that_loads_back(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    netio = pytest.importorskip("maps.netio")  # written in parallel by the network engineer
    out = tmp_path / "net.geojson"
    got = _json(capsys, "map", "build", "--map", "testbed", "--out", str(out))
    graph = netio.load_network(out)
    assert graph.number_of_nodes() == got["nodes"] and graph.number_of_edges() == got["edges"]
    code, _, err = _run(capsys, "map", "build", "--map", "testbed", "--out",
                        str(tmp_path / "no" / "such" / "dir" / "n.geojson"))
    assert code == 2 and err.count("\n") == 1 and "n.geojson" in err
    code, _, err = _run(capsys, "map", "info", "--map", str(out))
    assert code == 2 and "net.geojson: a saved skyway network" in err


def test_render_svg_draws_every_building_zone_and_edge(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    svg = tmp_path / "t.svg"
    report = _json(capsys, "map", "render", "--map", "testbed", "--svg", str(svg))
    root = ET.parse(svg).getroot()
    groups = {g.get("id"): g for g in root.iter(f"{SVG}g")}
    assert len(groups["buildings"].findall(f"{SVG}path")) == 10
    assert len(groups["no-fly"].findall(f"{SVG}path")) == 3
    assert len(groups["edges"].findall(f"{SVG}line")) == report["edges"] > 0
    fills = {p.get("fill") for p in groups["buildings"].findall(f"{SVG}path")}
    assert len(fills) > 3  # shaded by height
    assert all("hatch" in p.get("fill", "") for p in groups["no-fly"].findall(f"{SVG}path"))


def test_render_svg_with_a_path() -> None:
    from maps.network import build_network
    from maps.render import render_svg

    city = load_map("testbed")
    graph = build_network(city, width_m=0.098, max_range_m=1.5)
    text = render_svg(city, graph, path_nodes=["A", "B", "C"])
    root = ET.fromstring(text)
    (line,) = [p for p in root.iter(f"{SVG}polyline") if p.get("id") == "path"]
    assert len(line.get("points", "").split()) == 3


def _bad_map(tmp_path: Path) -> Path:
    p = tmp_path / "bad.geojson"
    p.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"id": "x", "height": -1},
         "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [0.001, 0], [0, 0.001],
                                                          [0, 0]]]}}]}), encoding="utf-8")
    return p


BAD_CLI: list[tuple[list[str], str]] = [
    (["map", "build", "--map", "atlantis"], "unknown map 'atlantis'"),
    (["map", "build", "--map", "{tmp}/missing.geojson"], "missing.geojson: map file not found"),
    (["map", "info", "--map", "{bad}"],
     "bad.geojson: feature 0 ('x'): field 'height' must be >= 0"),
    (["map", "build", "--drone", "zeppelin"], "unknown drone profile 'zeppelin'"),
    (["map", "build", "--width", "0"], "--width"),
    (["map", "edges", "--max-range", "-1"], "--max-range"),
    (["map", "edges", "--clearance", "-2"], "--clearance"),
    (["map", "render", "--map", "testbed", "--svg", "{tmp}/no/such/dir/x.svg"], "--svg"),
    (["map", "import", "{tmp}/none.osm", "--out", "{tmp}/o.geojson"], "none.osm"),
]


@pytest.mark.parametrize(("argv", "culprit"), BAD_CLI, ids=[c for _, c in BAD_CLI])
def test_bad_input_exits_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], culprit: str
) -> None:
    bad = _bad_map(tmp_path)
    args = [a.format(tmp=tmp_path, bad=bad) for a in argv]
    code, out, err = _run(capsys, *args)
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("skyway: error:")
    assert culprit in err
    assert "Traceback" not in err and out == ""


def test_osm_warnings_are_one_line_each(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    osm = tmp_path / "h.osm"
    osm.write_text(
        '<?xml version="1.0"?><osm version="0.6">'
        '<node id="1" lat="0" lon="0"/><node id="2" lat="0" lon="0.0002"/>'
        '<node id="3" lat="0.0002" lon="0.0002"/><node id="4" lat="0.0002" lon="0"/>'
        '<node id="5" lat="0.001" lon="0"/><node id="6" lat="0.001" lon="0.0002"/>'
        '<node id="7" lat="0.0012" lon="0.0002"/>'
        '<way id="1"><nd ref="1"/><nd ref="2"/><nd ref="3"/><nd ref="4"/><nd ref="1"/>'
        '<tag k="building" v="yes"/><tag k="height" v="9"/></way>'
        '<way id="2"><nd ref="5"/><nd ref="6"/><nd ref="7"/><nd ref="5"/>'
        '<tag k="building" v="yes"/></way></osm>', encoding="utf-8")
    code, out, err = _run(capsys, "map", "info", "--map", str(osm), "--json")
    info = json.loads(out)
    # Every footprint is an obstacle: way/2 has an estimated height, so it is no node.
    assert code == 0 and info["buildings"] == 2 and [n["id"] for n in info["nodes"]] == ["way/1"]
    assert err.count("\n") == 1 and "skyway: warning:" in err and "way/2" in err
    assert "estimated height" in err
    with pytest.warns(UserWarning, match="way/2"):
        assert all(shapely.is_valid(b.footprint) for b in load_map(osm).buildings)


def test_map_check_reports_every_building_as_table_and_json(
        capsys: pytest.CaptureFixture[str]) -> None:
    kotka = Path(__file__).parent / "data" / "kotka.osm.pbf"
    code, out, err = _run(capsys, "map", "check", str(kotka), "--json")
    assert code == 0
    report = json.loads(out)
    assert report["buildings"] == 2219 and report["estimated_heights"] == 2209
    assert report["obstacle_only"] == 2209 and report["pads"] == 10
    assert report["height_sources"]["levels"] == 10
    assert err.count("\n") == 1 and "estimated height" in err
    code, out, _ = _run(capsys, "map", "check", "--map", "testbed")
    assert code == 0 and "mission pads" in out and "8" in out
    code, out, err = _run(capsys, "map", "check", "nope.geojson")
    assert code == 2 and err.count("\n") == 1 and "nope.geojson" in err


def test_map_import_ends_with_the_health_summary_and_unsafe_skip(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    kotka = Path(__file__).parent / "data" / "kotka.osm.pbf"
    out_map = tmp_path / "k.geojson"
    code, out, _ = _run(capsys, "map", "import", str(kotka), "--out", str(out_map))
    assert code == 0 and "2219 buildings" in out and "2209 estimated heights" in out
    assert "UNSAFE" not in out
    code, out, err = _run(capsys, "map", "import", str(kotka), "--out", str(out_map),
                          "--skip-untagged")
    assert code == 0 and "10 buildings" in out and "UNSAFE for flight" in out
    assert "UNSAFE" in err


def test_map_check_counts_repaired_polygons_zones_and_overlaps(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    def sq(x: float, y: float, s: float) -> list[list[list[float]]]:
        return [[[x, y], [x + s, y], [x + s, y + s], [x, y + s], [x, y]]]

    bowtie = [[[0.002, 0], [0.0022, 0.0002], [0.0022, 0], [0.002, 0.0002], [0.002, 0]]]
    feats = [
        {"type": "Feature", "properties": {"id": "outer", "height": 20},
         "geometry": {"type": "Polygon", "coordinates": sq(0, 0, 0.001)}},
        {"type": "Feature", "properties": {"id": "inner", "height": 30},
         "geometry": {"type": "Polygon", "coordinates": sq(0.0004, 0.0004, 0.0002)}},
        {"type": "Feature", "properties": {"id": "side", "height": 10},
         "geometry": {"type": "Polygon", "coordinates": sq(0.0009, 0.0004, 0.0004)}},
        {"type": "Feature", "properties": {"id": "bowtie", "height": 10},
         "geometry": {"type": "Polygon", "coordinates": bowtie}},
        {"type": "Feature", "properties": {"id": "z", "kind": "no-fly", "floor": 5,
                                           "ceiling": 60, "restriction": "PROHIBITED"},
         "geometry": {"type": "Polygon", "coordinates": sq(0.004, 0, 0.001)}},
    ]
    path = tmp_path / "m.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": feats}),
                    encoding="utf-8")
    code, out, err = _run(capsys, "map", "check", str(path), "--json")
    assert code == 0 and "repaired" in err
    r = json.loads(out)
    assert (r["buildings"], r["repaired_polygons"], r["nested_footprints"]) == (4, 1, 1)
    assert r["overlapping_footprints"] == 1 and r["covered_roofs"] >= 1
    assert r["zones"] == [{"id": "z", "name": None, "floor": 5.0, "ceiling": 60.0,
                           "restriction": "PROHIBITED", "time_windows": 0}]
    assert r["height_sources"] == {"given": 4} and r["pads"] == 4


def test_render_dashes_the_estimated_roofs(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                           ) -> None:
    kotka = Path(__file__).parent / "data" / "kotka.osm.pbf"
    svg = tmp_path / "k.svg"
    code, _, _ = _run(capsys, "map", "render", "--map", str(kotka), "--svg", str(svg),
                      "--no-edges")
    text = svg.read_text(encoding="utf-8")
    assert code == 0 and text.count("<path") >= 2219
    assert text.count('stroke-dasharray="3,2"') == 2209 and text.count("no pad)") == 2209
