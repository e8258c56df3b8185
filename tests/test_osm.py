"""maps.osm: importing the shipped real OSM extracts (XML and PBF) and the height rules."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import osmium
import pytest
from pyproj import Geod
from shapely.geometry import Polygon

from gcs.cli import main
from maps.load import load_map
from maps.heights import FLOOR_M
from maps.model import MapError
from maps.osm import ATTRIBUTION, load_osm, parse_height, read_osm

DATA = Path(__file__).parent / "data"
MOSCOW = DATA / "moscow-solyanka.osm"
LONDON = DATA / "london-salusbury.osm"


@pytest.mark.parametrize(
    ("text", "metres"),
    [("12", 12.0), ("12.5", 12.5), ("12 m", 12.0), ("12m", 12.0), ("7.5 metres", 7.5),
     ("12,5", 12.5), ("40ft", 12.192), ("40 ft", 12.192), ("10 feet", 3.048), ("33'", 10.0584),
     ("12'6\"", 3.81), (" 3 ", 3.0)],
)
def test_parse_height_units(text: str, metres: float) -> None:
    assert parse_height(text) == pytest.approx(metres)


@pytest.mark.parametrize("text", ["tall", "", "12 storeys", "m", "1.2.3"])
def test_parse_height_refuses_non_lengths(text: str) -> None:
    assert parse_height(text) is None


def _pbf_copy(src: Path, dst: Path) -> Path:
    """Write ``src`` again as .osm.pbf with pyosmium."""
    with osmium.SimpleWriter(str(dst)) as writer:
        for obj in osmium.FileProcessor(str(src)):
            writer.add(obj)
    return dst


def _way_rings(path: Path) -> dict[str, list[tuple[float, float]]]:
    """Way rings (lon, lat) straight from the XML, independently of osmium."""
    root = ET.parse(path).getroot()
    nodes = {n.attrib["id"]: (float(n.attrib["lon"]), float(n.attrib["lat"]))
             for n in root.iter("node")}
    return {w.attrib["id"]: [nodes[nd.attrib["ref"]] for nd in w.iter("nd")]
            for w in root.iter("way")}


def _geodesic_area(ring: list[tuple[float, float]]) -> float:
    area, _ = Geod(ellps="WGS84").geometry_area_perimeter(Polygon(ring))
    return abs(area)


def test_moscow_extract_ways_and_multipolygon_relation() -> None:
    city = load_osm(MOSCOW)
    by_id = {b.id: b for b in city.buildings}
    assert set(by_id) == {"way/25009838", "way/45814283", "relation/365808"}
    assert by_id["way/25009838"].height == 9.0  # building:levels 3
    assert by_id["way/25009838"].name == "Опекунский совет"
    assert by_id["way/45814283"].height == 6.0
    rel = by_id["relation/365808"]
    assert rel.height == 6.0 and rel.footprint.geom_type == "Polygon"
    assert len(rel.footprint.interiors) == 1  # the courtyard (inner way 45814282)
    rings = _way_rings(MOSCOW)
    expected = _geodesic_area(rings["45814281"]) - _geodesic_area(rings["45814282"])
    assert rel.footprint.area == pytest.approx(expected, rel=2e-3)
    assert by_id["way/25009838"].footprint.area == pytest.approx(
        _geodesic_area(rings["25009838"]), rel=2e-3)


def test_london_extract_names_and_levels() -> None:
    city = load_osm(LONDON)
    got = sorted((b.id, b.name, b.height) for b in city.buildings)
    assert got == [("way/345630019", "Shampoo Hair Salon", 6.0), ("way/345630057", "Londis", 3.0)]
    a, b = city.buildings
    assert a.footprint.touches(b.footprint) or a.footprint.intersection(b.footprint).area < 0.5


@pytest.mark.parametrize("src", [MOSCOW, LONDON], ids=["moscow", "london"])
def test_pbf_copy_imports_identically(tmp_path: Path, src: Path) -> None:
    pbf = _pbf_copy(src, tmp_path / (src.stem + ".osm.pbf"))
    assert pbf.read_bytes()[:16] != src.read_bytes()[:16]  # really a different encoding
    xml_city, pbf_city = load_map(src), load_map(pbf)
    assert [b.id for b in pbf_city.buildings] == [b.id for b in xml_city.buildings]
    assert [b.height for b in pbf_city.buildings] == [b.height for b in xml_city.buildings]
    assert pbf_city.origin == pytest.approx(xml_city.origin, abs=1e-7)
    for a, b in zip(xml_city.buildings, pbf_city.buildings, strict=True):
        assert a.footprint.symmetric_difference(b.footprint).area < 0.01


def test_collection_properties_and_attribution() -> None:
    raw = read_osm(MOSCOW)
    assert raw["skyway"]["attribution"] == ATTRIBUTION
    props = {f["properties"]["id"]: f["properties"] for f in raw["features"]}
    assert props["way/25009838"] == {"id": "way/25009838", "height": 9.0,
                                     "building:levels": 3.0, "name": "Опекунский совет",
                                     "height_source": "levels"}
    assert raw["features"][0]["geometry"]["type"] == "Polygon"


HEIGHTS_OSM = """<?xml version="1.0" encoding="UTF-8"?>
<osm version="0.6">
 <node id="1" lat="0.0000" lon="0.0000"/><node id="2" lat="0.0000" lon="0.0002"/>
 <node id="3" lat="0.0002" lon="0.0002"/><node id="4" lat="0.0002" lon="0.0000"/>
 <node id="5" lat="0.0010" lon="0.0000"/><node id="6" lat="0.0010" lon="0.0002"/>
 <node id="7" lat="0.0012" lon="0.0002"/><node id="8" lat="0.0012" lon="0.0000"/>
 <node id="9" lat="0.0020" lon="0.0000"/><node id="10" lat="0.0020" lon="0.0002"/>
 <node id="11" lat="0.0022" lon="0.0002"/><node id="12" lat="0.0022" lon="0.0000"/>
 <way id="100"><nd ref="1"/><nd ref="2"/><nd ref="3"/><nd ref="4"/><nd ref="1"/>
  <tag k="building" v="office"/><tag k="height" v="40ft"/><tag k="min_height" v="3 m"/></way>
 <way id="101"><nd ref="5"/><nd ref="6"/><nd ref="7"/><nd ref="8"/><nd ref="5"/>
  <tag k="building" v="yes"/></way>
 <way id="102"><nd ref="9"/><nd ref="10"/><nd ref="11"/><nd ref="12"/><nd ref="9"/>
  <tag k="building" v="no"/><tag k="height" v="5"/></way>
</osm>
"""


def test_height_units_min_height_and_skipped_buildings(tmp_path: Path) -> None:
    path = tmp_path / "h.osm"
    path.write_text(HEIGHTS_OSM, encoding="utf-8")
    # By default every footprint is an obstacle: way/101 gets an estimated height.
    with pytest.warns(UserWarning, match=r"1 building\(s\) .* estimated height \(way/101;"):
        city = load_osm(path)
    b, est = city.buildings
    assert (b.id, b.height, b.min_height) == ("way/100", pytest.approx(12.192), 3.0)
    assert (b.height_source, b.obstacle_only) == ("tagged", False)
    assert (est.id, est.height_source, est.obstacle_only) == ("way/101", "floor", True)
    assert est.height == FLOOR_M
    # Skipping it takes an explicit option, and the warning says the network is unsafe.
    with pytest.warns(UserWarning, match=r"skipped 1 building\(s\) .* \(way/101\).*UNSAFE"):
        skipped = load_osm(path, skip_untagged=True)
    assert [x.id for x in skipped.buildings] == ["way/100"]
    with pytest.warns(UserWarning, match="estimated"):
        filled = load_osm(path, default_height=7.0)
    assert {x.id: x.height for x in filled.buildings} == {"way/100": pytest.approx(12.192),
                                                          "way/101": 7.0}
    assert filled.buildings[1].height_source == "default"
    with pytest.warns(UserWarning, match="obstacles and landing pads"):
        pads = load_osm(path, pads_on_estimated=True)
    assert not pads.buildings[1].obstacle_only


def test_broken_osm_file_names_it(tmp_path: Path) -> None:
    bad = tmp_path / "bad.osm"
    bad.write_text("this is not xml", encoding="utf-8")
    with pytest.raises(MapError, match=r"bad\.osm: not a readable OSM file"):
        load_map(bad)
    with pytest.raises(MapError, match=r"missing\.osm\.pbf: OSM file not found"):
        load_map(tmp_path / "missing.osm.pbf")


def test_cli_import_writes_a_loadable_map(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "moscow.geojson"
    assert main(["map", "import", str(MOSCOW), "--out", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["buildings"] == 3
    written = json.loads(out.read_text(encoding="utf-8"))
    assert written["skyway"]["attribution"] == ATTRIBUTION
    back, direct = load_map(out), load_osm(MOSCOW)
    assert back.buildings == direct.buildings  # identical, geometry to the last bit
    assert back.origin == direct.origin and back.name == "moscow-solyanka"


def test_cli_import_bad_input_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["map", "import", str(tmp_path / "nope.osm"), "--out",
                 str(tmp_path / "o.geojson")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nope.osm: OSM file not found" in err
