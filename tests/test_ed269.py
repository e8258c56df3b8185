"""maps.ed269: UAS geographical zones (EUROCAE ED-269 JSON) as no-fly zones with their bands."""

from __future__ import annotations

import copy
import json
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
import shapely

from gcs.cli import main
from maps.ed269 import load_ed269, parse_ed269
from maps.geojson import parse_collection
from maps.load import load_map
from maps.model import MapError
from maps.units import FEET_M
from maps.zonetime import may_be_active, parse_instant

DATA = Path(__file__).parent / "data"
SAMPLE = DATA / "ed269-sample.json"
KOTKA = DATA / "kotka.osm.pbf"


def _bands(zones: Any) -> dict[str, tuple[float, float | None]]:
    return {f["properties"]["id"]: (f["properties"].get("floor", 0.0),
                                    f["properties"].get("ceiling"))
            for f in zones.features}


def test_metres_feet_agl_and_amsl_become_bands_above_the_ground() -> None:
    zones = load_ed269(SAMPLE, ground_amsl=10.0, authorisation_as_no_fly=True)
    bands = _bands(zones)
    assert bands["KOT-P1"] == (0.0, 120.0)  # metres, AGL
    assert bands["KOT-P2"] == (pytest.approx(100 * FEET_M), pytest.approx(400 * FEET_M))
    # AMSL less the ground's 10 m elevation, in feet then metres.
    assert bands["KOT-A1#1"] == (pytest.approx(200 * FEET_M - 10), pytest.approx(
        1000 * FEET_M - 10))
    assert bands["KOT-A1#2"] == (10.0, 140.0)
    assert zones.unrestricted == ["KOT-N1"] and "KOT-N1" not in bands
    assert zones.authorisation == ["KOT-A1 (REQ_AUTHORISATION)"]
    assert zones.timed == ["KOT-P1", "KOT-P2"]


def test_authorisation_zones_are_listed_and_left_out_by_default() -> None:
    zones = load_ed269(SAMPLE, ground_amsl=10.0)
    assert set(_bands(zones)) == {"KOT-P1", "KOT-P2"}
    assert zones.authorisation == ["KOT-A1 (REQ_AUTHORISATION)"]


def test_circle_radius_in_feet_holds_the_whole_circle() -> None:
    zones = load_ed269(SAMPLE, ground_amsl=0.0, authorisation_as_no_fly=True)
    raw = {"type": "FeatureCollection", "skyway": {"origin": [26.954, 60.531]},
           "features": [{"type": "Feature", "properties": {"id": "b", "height": 5},
                         "geometry": {"type": "Polygon", "coordinates": [[
                             [26.96, 60.54], [26.961, 60.54], [26.961, 60.541],
                             [26.96, 60.54]]]}}, *zones.features]}
    city = parse_collection(raw)
    circle = next(z for z in city.no_fly if z.id == "KOT-P2")
    radius = 500 * FEET_M
    disc = shapely.Point(0.0, 0.0).buffer(radius, 256)
    assert circle.polygon.contains(disc.buffer(-0.01))
    assert circle.polygon.area < disc.area * 1.01
    assert circle.restriction == "PROHIBITED"
    assert circle.applicability[0]["schedule"][0]["startTime"] == "07:00"


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda z: z["features"][0]["geometry"][0].update(uomDimensions="KM"),
         "zone 'KOT-P1': field 'geometry[0].uomDimensions' must be M or FT, got 'KM'"),
        (lambda z: z["features"][0]["geometry"][0].update(lowerLimit="low"),
         "zone 'KOT-P1': field 'geometry[0].lowerLimit' must be a number"),
        (lambda z: z["features"][1]["geometry"][0].update(upperVerticalReference="QNH"),
         "zone 'KOT-P2': field 'geometry[0].upperVerticalReference' must be AGL, AMSL or WGS84"),
        (lambda z: z["features"][1]["geometry"][0]["horizontalProjection"].update(radius=-1),
         "zone 'KOT-P2': field 'geometry[0].horizontalProjection' Circle field 'radius'"),
        (lambda z: z["features"][0].update(restriction="MAYBE"),
         "zone 'KOT-P1': field 'restriction' must be one of"),
        (lambda z: z["features"][0]["geometry"][0].update(lowerLimit=500),
         "zone 'KOT-P1': field 'geometry[0].lowerLimit' must be below its upperLimit"),
        (lambda z: z["features"][0].pop("identifier"),
         "zone 0: field 'identifier' must be a non-empty string"),
    ],
)
def test_bad_input_names_the_zone_and_field(mutate: Any, message: str) -> None:
    raw = json.loads(SAMPLE.read_text(encoding="utf-8"))
    bad = copy.deepcopy(raw)
    mutate(bad)
    with pytest.raises(MapError) as info:
        parse_ed269(bad, source="z.json", ground_amsl=0.0)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_amsl_without_ground_elevation_names_the_zone() -> None:
    with pytest.raises(MapError, match=r"zone 'KOT-A1': field 'geometry\[0\]"
                                       r"\.lowerVerticalReference' is AMSL.*--ground-amsl"):
        load_ed269(SAMPLE)


def test_cli_import_merges_zones_and_bad_zones_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "kotka.geojson"
    code = main(["map", "import", str(KOTKA), "--out", str(out), "--zones", str(SAMPLE),
                 "--ground-amsl", "10", "--authorisation-as-no-fly", "--json"])
    res = capsys.readouterr()
    assert code == 0
    report = json.loads(res.out)
    assert report["zones_added"] == 4 and report["health"]["no_fly_zones"] == 4
    city = load_map(out)
    assert {z.id for z in city.no_fly} == {"KOT-P1", "KOT-P2", "KOT-A1#1", "KOT-A1#2"}
    assert "KOT-A1 (REQ_AUTHORISATION)" in res.err
    # Zones into an existing GeoJSON map, then a bad zone file: one line, exit 2.
    again = tmp_path / "again.geojson"
    assert main(["map", "import", str(out), "--out", str(again), "--zones", str(SAMPLE),
                 "--ground-amsl", "10"]) == 2  # duplicate ids with the zones already there
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "KOT-P1" in err
    bad = json.loads(SAMPLE.read_text(encoding="utf-8"))
    bad["features"][2]["geometry"][1]["uomDimensions"] = "yards"
    bad_path = tmp_path / "bad.json"
    bad_path.write_text(json.dumps(bad), encoding="utf-8")
    assert main(["map", "import", str(KOTKA), "--out", str(tmp_path / "x.geojson"),
                 "--zones", str(bad_path), "--ground-amsl", "10"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "zone 'KOT-A1': field 'geometry[1].uomDimensions' must be M or FT" in err


def _one(geometry: dict[str, Any]) -> dict[str, Any]:
    return {"features": [{"identifier": "Z", "restriction": "PROHIBITED",
                          "geometry": [geometry]}]}


def test_wgs84_needs_the_ground_ellipsoid_height_and_low_bands_are_clipped() -> None:
    square = {"type": "Polygon", "coordinates": [[[0, 0], [0.001, 0], [0.001, 0.001],
                                                  [0, 0.001], [0, 0]]]}
    g = {"uomDimensions": "M", "lowerLimit": 30, "lowerVerticalReference": "WGS84",
         "upperLimit": 90, "upperVerticalReference": "WGS84", "horizontalProjection": square}
    with pytest.raises(MapError, match=r"zone 'Z'.*is WGS84.*--ground-wgs84"):
        parse_ed269(_one(g))
    zones = parse_ed269(_one(g), ground_wgs84=50.0)
    # 30-90 m above the ellipsoid over ground 50 m above it: 0-40 m above the ground.
    assert _bands(zones) == {"Z": (0.0, 40.0)}
    # A band wholly below the ground is dropped, and said so.
    low = parse_ed269(_one(g), ground_wgs84=95.0)
    assert low.features == [] and low.below_ground == ["Z"]
    # No upperLimit: unbounded.
    open_top = dict(g, lowerVerticalReference="AGL", lowerLimit=0)
    del open_top["upperLimit"]
    assert _bands(parse_ed269(_one(open_top))) == {"Z": (0.0, None)}


def _utc(text: str) -> datetime:
    t = parse_instant(text)
    assert t is not None
    return t


WEEKDAYS_7_19 = [{"permanent": "NO", "startDateTime": "2026-01-01T00:00:00Z",
                  "endDateTime": "2026-12-31T23:59:59Z",
                  "schedule": [{"day": ["MON", "TUE", "WED", "THU", "FRI"],
                                "startTime": "07:00", "endTime": "19:00"}]}]


@pytest.mark.parametrize(
    ("start", "hours", "active"),
    [("2026-06-03T10:00Z", 1, True),  # a Wednesday, in hours
     ("2026-06-03T19:30Z", 1, False),  # after hours
     ("2026-06-03T18:30Z", 1, True),  # the span reaches into the window
     ("2026-06-06T10:00Z", 5, False),  # a Saturday
     ("2026-06-07T23:00Z", 9, True),  # Sunday night into Monday morning
     ("2027-02-01T10:00Z", 1, False),  # after endDateTime
     ("2025-06-02T10:00Z", 24 * 30, False)],  # before startDateTime
)
def test_time_windows_say_when_a_zone_may_be_active(start: str, hours: float,
                                                    active: bool) -> None:
    t0 = _utc(start)
    assert may_be_active(WEEKDAYS_7_19, t0, t0 + timedelta(hours=hours)) is active
    assert may_be_active([], t0, t0) and may_be_active([{"permanent": "YES"}], t0, t0)
    assert may_be_active([{"permanent": "NO", "startDateTime": "soon"}], t0, t0)  # unreadable


def test_cli_zones_at_leaves_out_zones_inactive_through_the_flights(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "kotka.geojson"
    assert main(["map", "import", str(KOTKA), "--out", str(out), "--zones", str(SAMPLE),
                 "--ground-amsl", "10"]) == 0
    capsys.readouterr()
    assert main(["map", "build", "--map", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["no_fly_zones"] == 2
    # Saturday: the weekday helipad zone KOT-P2 is inactive, KOT-P1 is permanent.
    assert main(["map", "build", "--map", str(out), "--zones-at", "2026-06-06T10:00Z",
                 "--json"]) == 0
    res = capsys.readouterr()
    assert json.loads(res.out)["no_fly_zones"] == 1 and "left out: KOT-P2" in res.err
    try:
        code = main(["map", "build", "--map", str(out), "--zones-at", "next tuesday"])
    except SystemExit as exc:  # argparse refusing an option value
        code = int(exc.code or 0)
    assert code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--zones-at" in err
