"""``skyway export``: QGC WPL read back by pymavlink's own loader, .plan checked against QGC's
JSON structure (docs.qgroundcontrol.com, Plan File Format)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil, mavwp

from gcs.cli import main
from gcs.export import ExportError, export_text, mission_items
from maps.load import local_projection
from planners.energy import DroneProfile
from planners.plan import Plan
from tests.helpers_flights import sydney_network, two_stop_request

M = mavutil.mavlink


@pytest.fixture(scope="module")
def sydney() -> tuple[Any, DroneProfile, Any, Plan]:
    graph, profile = sydney_network()
    req, plan = two_stop_request(graph, profile)
    return graph, profile, req, plan


def expected_commands(plan: Plan) -> list[int]:
    stops = {s.node for s in plan.stops}
    out = [M.MAV_CMD_NAV_TAKEOFF]
    for node in plan.path[1:]:
        out.append(M.MAV_CMD_NAV_WAYPOINT)
        if node in stops:
            out += [M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_DELAY, M.MAV_CMD_NAV_TAKEOFF]
    return [*out, M.MAV_CMD_NAV_LAND]


def lat_lon(graph: Any, node: str) -> tuple[float, float]:
    lon, lat = local_projection(graph.graph["origin"])[1](graph.nodes[node]["x"],
                                                          graph.nodes[node]["y"])
    return float(lat), float(lon)


def test_wpl_file_reads_back_with_pymavlink(sydney: Any, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    graph, _profile, req, plan = sydney
    out = tmp_path / "d.waypoints"
    code = main(["export", "--from", req.source, "--to", req.destination, "--payload",
                 str(req.payload_kg), "--format", "wpl", "--out", str(out),
                 "--ground-amsl", "584"])
    assert code == 0
    assert out.read_text().startswith("QGC WPL 110\n")
    loader = mavwp.MAVWPLoader()
    n = loader.load(str(out))
    cmds = expected_commands(plan)
    assert n == len(cmds) + 1  # item 0 is home
    home = loader.wp(0)
    assert (home.x, home.y) == pytest.approx(lat_lon(graph, req.source), abs=1e-7)
    # home is AMSL (the field's ground); every other altitude is above home, the map's heights
    assert home.frame == M.MAV_FRAME_GLOBAL and home.z == pytest.approx(584.0)
    items = [loader.wp(k) for k in range(1, n)]
    assert [w.command for w in items] == cmds
    assert [w.seq for w in items] == list(range(1, n))
    stops = {s.node: s for s in plan.stops}
    nodes = iter(plan.path[1:])
    for w in items:
        if w.command == M.MAV_CMD_NAV_WAYPOINT:
            node = next(nodes)
            assert (w.x, w.y) == pytest.approx(lat_lon(graph, node), abs=1e-7)
            assert w.z == pytest.approx(graph.nodes[node]["z"] + 2.0, abs=1e-6)
            assert w.frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT
        elif w.command == M.MAV_CMD_NAV_DELAY:
            st = stops[node]
            assert w.param1 == pytest.approx(st.wait_s + st.charge_s, abs=0.05)
    assert next(nodes, None) is None


def test_qgc_plan_has_qgc_structure(sydney: Any, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    graph, profile, req, plan = sydney
    out = tmp_path / "d.plan"
    assert main(["export", "--from", req.source, "--to", req.destination, "--payload",
                 str(req.payload_kg), "--format", "qgc-plan", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["fileType"] == "Plan" and doc["version"] == 1
    assert isinstance(doc["groundStation"], str)
    mission = doc["mission"]
    assert {"items", "plannedHomePosition", "firmwareType", "vehicleType", "cruiseSpeed",
            "hoverSpeed", "version"} <= set(mission)
    assert mission["version"] == 2 and mission["firmwareType"] == M.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert mission["vehicleType"] == M.MAV_TYPE_QUADROTOR
    assert mission["cruiseSpeed"] == profile.speed_mps
    home = mission["plannedHomePosition"]
    assert len(home) == 3 and home[:2] == pytest.approx(lat_lon(graph, req.source), abs=1e-7)
    assert home[2] == 0.0  # no --ground-amsl: the map's ground at sea level
    doc584 = json.loads(export_text(plan, graph, profile, fmt="qgc-plan", ground_amsl=584.0))
    assert doc584["mission"]["plannedHomePosition"][2] == 584.0
    assert doc584["mission"]["items"] == mission["items"]  # above home: unchanged
    items = mission["items"]
    assert [it["command"] for it in items] == expected_commands(plan)
    for k, it in enumerate(items, start=1):
        assert it["type"] == "SimpleItem" and it["doJumpId"] == k
        assert it["autoContinue"] is True
        assert len(it["params"]) == 7
        if it["frame"] == M.MAV_FRAME_GLOBAL_RELATIVE_ALT:
            assert it["Altitude"] == it["params"][6] and it["AltitudeMode"] == 1
    fence = doc["geoFence"]
    assert fence["version"] == 2 and fence["circles"] == []
    parts = sum(len(getattr(z.polygon, "geoms", [z.polygon])) for z in graph.graph["no_fly"])
    assert len(fence["polygons"]) == parts > 0
    for poly in fence["polygons"]:
        assert poly["inclusion"] is False and poly["version"] == 1
        assert len(poly["polygon"]) >= 3
        assert all(len(v) == 2 and -90 <= v[0] <= 90 and -180 <= v[1] <= 180
                   for v in poly["polygon"])
    assert doc["rallyPoints"] == {"points": [], "version": 2}


def test_export_errors_are_clear(sydney: Any, capsys: pytest.CaptureFixture[str]) -> None:
    graph, profile, req, plan = sydney
    with pytest.raises(ExportError, match="unknown export format 'kml'"):
        export_text(plan, graph, profile, fmt="kml")
    with pytest.raises(ExportError, match="clearance_m"):
        mission_items(plan, graph, clearance_m=-1.0)
    code = main(["export", "--from", "nowhere", "--to", req.destination, "--format", "wpl"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'nowhere'" in err[0]
