"""Pads hold ``slots`` drones at once (default 1): parsed, validated, written and round-tripped."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from maps import MapError, Pad, build_network, load_map, map_to_geojson, synth_geojson
from maps.load import parse_pad
from maps.netio import load_network, save_network


def test_slots_default_and_parse() -> None:
    assert parse_pad(True, "b").slots == 1
    assert parse_pad({"charge_per_s": 0.01}, "b").slots == 1
    pad = parse_pad({"slots": 3, "busy": [[0, 10]]}, "b")
    assert pad == Pad(busy=((0.0, 10.0),), slots=3)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2", None])
def test_bad_slots_name_the_feature(bad: object) -> None:
    with pytest.raises(MapError, match=r"tower-7: field 'pad.slots' must be an integer >= 1"):
        parse_pad({"slots": bad}, "tower-7")


def test_slots_written_only_when_not_one() -> None:
    assert Pad().to_json() is True
    assert Pad(charger=False).to_json() is False
    assert Pad(slots=2).to_json() == {"busy": [], "slots": 2}
    assert parse_pad(Pad(slots=2, charger=False).to_json(), "x") == Pad(charger=False, slots=2)


def test_slots_survive_map_and_network_round_trips(tmp_path: Path) -> None:
    raw = synth_geojson(12, seed=4)
    first = raw["features"][0]["properties"]
    first["pad"] = {"slots": 2}
    path = tmp_path / "city.geojson"
    path.write_text(json.dumps(raw))
    city = load_map(str(path))
    assert city.buildings[0].pad.slots == 2
    again = tmp_path / "again.geojson"
    again.write_text(json.dumps(map_to_geojson(city)))
    assert load_map(str(again)).buildings[0].pad.slots == 2
    graph = build_network(city, width_m=1.0)
    net = tmp_path / "net.geojson"
    save_network(graph, net)
    assert load_network(net).nodes[first["id"]]["pad"].slots == 2
