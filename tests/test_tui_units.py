"""Unit tests of the ground station's pure parts: rasteriser, command words, form parsing, rows."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest
from shapely.geometry import box

from gcs.tui.commandbar import CommandError, VehicleCommand, parse_command
from gcs.tui.form import FormError, parse_number, resolve_node
from gcs.tui.plantable import clock, plan_rows
from gcs.tui.scene import (
    Scene,
    View,
    clip_segments,
    heading_arrow,
    pack_bits,
    segment_bits,
    shade_index,
)
from maps.model import Building, CityMap, NoFlyZone
from planners.plan import Plan, Stop


def _city() -> tuple[CityMap, nx.Graph]:
    """Two towers 100 m apart (10 m and 40 m tall) and a no-fly square north of them."""
    a = Building("a", box(0, 0, 20, 20), 10.0)
    b = Building("b", box(100, 0, 120, 20), 40.0)
    zone = NoFlyZone("z", box(40, 60, 80, 100))
    city = CityMap("two", (151.2, -33.87), (a, b), (zone,))
    g = nx.Graph()
    g.add_node("a", x=10.0, y=10.0, z=10.0)
    g.add_node("b", x=110.0, y=10.0, z=40.0)
    g.add_edge("a", "b", length=104.4)
    return city, g


def test_view_maps_metres_to_cells_and_back() -> None:
    view = View(cx=0.0, cy=0.0, m_per_dot=1.0, cols=10, rows=5)
    assert view.cell_of(0.1, -0.1) == (5, 2)
    assert view.cell_of(-10.5, 0.0) is None  # left of the first dot column
    x, y = view.to_metres(5, 2)
    assert view.cell_of(x, y) == (5, 2)


def test_static_layer_shades_buildings_by_height_and_marks_no_fly() -> None:
    city, g = _city()
    scene = Scene(city, g)
    view = View(cx=60.0, cy=50.0, m_per_dot=2.0, cols=40, rows=16)
    layer = scene.static_layer(view)
    ca, cb = view.cell_of(10, 10), view.cell_of(110, 10)
    cz, empty = view.cell_of(60, 80), view.cell_of(60, 40)
    assert ca and cb and cz and empty
    assert layer.height[ca[1], ca[0]] == pytest.approx(10.0)
    assert layer.height[cb[1], cb[0]] == pytest.approx(40.0)
    assert layer.height[empty[1], empty[0]] == 0.0
    assert layer.nofly[cz[1], cz[0]] and not layer.nofly[ca[1], ca[0]]
    shades = shade_index(layer.height, scene.max_height, 8)
    assert shades[cb[1], cb[0]] == 8 and 0 < shades[ca[1], ca[0]] < 8
    # the edge a-b is drawn along y = 10: every cell between the towers on that row has dots
    row = ca[1]
    assert all(layer.edge_bits[row, c] for c in range(ca[0], cb[0] + 1))
    assert not layer.edge_bits[cz[1]].any()


def test_segment_bits_draws_one_dot_wide_lines() -> None:
    view = View(cx=4.0, cy=-4.0, m_per_dot=1.0, cols=4, rows=2)  # 8 x 8 dots over [0,8]x[-8,0]
    bits = segment_bits(view, np.array([[0.5, -0.5, 7.5, -0.5]]))  # along the top dot row
    assert bits[0].tolist() == [0x09, 0x09, 0x09, 0x09]  # dots (0,0) and (0,1) of each cell
    assert not bits[1].any()
    diag = segment_bits(view, np.array([[0.5, -0.5, 7.5, -7.5]]))
    assert bin(int(diag.astype(int).sum())).count("1") >= 2 and diag[0, 0] & 0x01
    mask = np.zeros((8, 8), dtype=bool)
    mask[3, 1] = True
    assert pack_bits(mask, 2, 4)[0, 0] == 0x80


def test_clip_segments_keeps_the_inside_part_only() -> None:
    segs = np.array([[-10.0, 5.0, 30.0, 5.0], [50.0, 50.0, 60.0, 60.0]])
    out = clip_segments(segs, 20.0, 10.0)
    assert out.shape == (1, 4)
    assert out[0, 0] == pytest.approx(0.0) and out[0, 2] == pytest.approx(20.0, abs=1e-6)


def test_nearest_node_and_heading_arrows() -> None:
    city, g = _city()
    scene = Scene(city, g)
    assert scene.nearest(90.0, 0.0) == "b" and scene.nearest(-5.0, 3.0) == "a"
    assert [heading_arrow(h) for h in (0, 44, 90, 180, 270, 359)] == ["↑", "↗", "→", "↓", "←", "↑"]


@pytest.mark.parametrize(("line", "expected"), [
    ("mode guided", VehicleCommand("hold", (), "mode guided")),
    ("MODE RTL", VehicleCommand("return_home", (), "mode rtl")),
    ("arm throttle", VehicleCommand("arm", (), "arm throttle")),
    ("takeoff 10", VehicleCommand("takeoff", (10.0,), "takeoff 10")),
    ("land", VehicleCommand("land", (), "land")),
    ("rtl", VehicleCommand("return_home", (), "rtl")),
    ("goto 1 2 3.5", VehicleCommand("goto", (1.0, 2.0, 3.5), "goto 1 2 3.5")),
])
def test_mavproxy_words_parse_to_vehicle_commands(line: str, expected: VehicleCommand) -> None:
    assert parse_command(line) == expected


def test_speed_parses_to_a_speed_command() -> None:
    from gcs.tui.commandbar import SpeedCommand

    assert parse_command("speed 50") == SpeedCommand(50.0, "speed 50")
    assert parse_command("Speed 2.5") == SpeedCommand(2.5, "speed 2.5")


@pytest.mark.parametrize(("line", "needle"), [
    ("takeoff", "height"), ("takeoff -3", "> 0"), ("takeoff ten", "not a number"),
    ("mode acro", "expected one of"), ("fly away", "unknown command"), ("", "empty"),
    ("speed", "speed K"), ("speed 0", "number > 0"), ("speed max", "real time"),
    ("speed quick", "not a number"), ("speed inf", "number > 0"),
])
def test_bad_commands_say_what_is_wrong(line: str, needle: str) -> None:
    with pytest.raises(CommandError, match=needle):
        parse_command(line)


def test_form_resolves_ids_and_names_and_checks_numbers() -> None:
    names = {"a": "a", "Town Hall": "b", "b": "b"}
    assert resolve_node("town hall", names, field="source") == "b"
    assert resolve_node(" a ", names, field="source") == "a"
    with pytest.raises(FormError, match="destination: no node"):
        resolve_node("nowhere", names, field="destination")
    assert parse_number("80%", field="soc", lo=0, hi=1) == pytest.approx(0.8)
    with pytest.raises(FormError, match=r"soc: must be in \[0, 1\]"):
        parse_number("1.5", field="soc", lo=0, hi=1)
    with pytest.raises(FormError, match="payload: 'x' is not a number"):
        parse_number("x", field="payload", lo=0)


def test_plan_rows_split_the_path_into_legs_at_stops() -> None:
    stop = Stop("c", arrive_s=40.0, soc_arrive=0.3, wait_s=5.0, charge_s=60.0, depart_s=105.0,
                soc_depart=0.9)
    plan = Plan(planner="t", source="a", destination="d", depart_s=0.0, arrive_s=150.0,
                flight_s=80.0, charge_s=60.0, wait_s=5.0, path=("a", "b", "c", "d"),
                stops=(stop,), soc_arrive=0.5)
    lengths = {("a", "b"): 10.0, ("b", "c"): 20.0, ("c", "d"): 40.0}
    rows = plan_rows(plan, 1.0, lambda u, v: lengths[(u, v)])
    assert [(r.kind, r.node, r.hops, r.leg_m) for r in rows] == [
        ("depart", "a", 0, 0.0), ("stop", "c", 2, 30.0), ("arrive", "d", 1, 40.0)]
    assert rows[1].charge_s == 60.0 and rows[1].soc_out == 0.9 and rows[2].soc_in == 0.5
    assert clock(125.4) == "2:05" and clock(3725) == "1:02:05"
