"""Export a planned delivery as a QGroundControl ``.plan`` file or a ``QGC WPL 110`` mission.

The mission follows the runner's policies (gcs/runner.py): take off at the source to the roof
height plus ``clearance_m``, a ``NAV_WAYPOINT`` over every node of the path at its roof height plus
the clearance (the line-of-sight segments lifted), and at each stop a waypoint over it, then
``NAV_LAND`` on it, ``NAV_DELAY`` for the planned wait plus charge time (the vehicle is on the
ground, so a delay rather than a loiter) and ``NAV_TAKEOFF`` again; the delivery ends with
``NAV_LAND`` at the destination.

Altitudes use ``MAV_FRAME_GLOBAL_RELATIVE_ALT`` above home, and home is the source rooftop point
at the map's ground level, as ArduPilot SITL flies it: relative altitudes are then the map's own
heights above ground. The map has no ground elevation, so home's AMSL altitude
(``plannedHomePosition``, the WPL home item) is ``ground_amsl``, the field's altitude the user
gives (0 when not given; a vehicle replaces home with where it arms anyway). The geofence
carries every no-fly zone as an exclusion polygon
(``inclusion: false``); QGC polygons are two-dimensional, so a zone's floor and ceiling are
dropped and the zone is closed at every height (the conservative reading).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

from planners.energy import DroneProfile
from planners.plan import Plan

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_DELAY = 93
MAV_FRAME_GLOBAL = 0
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_TYPE_QUADROTOR = 2
FORMATS = ("qgc-plan", "wpl")


class ExportError(ValueError):
    """A plan cannot be exported; the message names the node or field."""


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One MAVLink mission item (MISSION_ITEM_INT fields, in degrees and metres)."""

    command: int
    frame: int
    params: tuple[float, float, float, float]
    lat: float
    lon: float
    alt: float
    autocontinue: bool = True


def _to_lonlat(graph: Any) -> Any:
    from maps.load import local_projection

    origin = graph.graph.get("origin")
    if origin is None:
        msg = "network has no 'origin' graph attribute: cannot place it on the globe"
        raise ExportError(msg)
    return local_projection((float(origin[0]), float(origin[1])))[1]


def _latlon(graph: Any, node: str) -> tuple[float, float]:
    if node not in graph:
        msg = f"plan names node {node!r}, which is not in the network"
        raise ExportError(msg)
    a = graph.nodes[node]
    lon, lat = _to_lonlat(graph)(float(a["x"]), float(a["y"]))
    return float(lat), float(lon)


def mission_items(plan: Plan, graph: Any, *, clearance_m: float = 2.0) -> list[MissionItem]:
    """The plan as mission items, without the home item (see the module docstring)."""
    if clearance_m < 0:
        msg = f"clearance_m must be >= 0, got {clearance_m}"
        raise ExportError(msg)
    nan = math.nan
    rel = MAV_FRAME_GLOBAL_RELATIVE_ALT

    def alt(node: str) -> float:
        return float(graph.nodes[node]["z"]) + clearance_m

    stops = {s.node: s for s in plan.stops}
    src = plan.path[0]
    lat, lon = _latlon(graph, src)
    items = [MissionItem(MAV_CMD_NAV_TAKEOFF, rel, (0.0, 0.0, 0.0, nan), lat, lon, alt(src))]
    for node in plan.path[1:]:
        lat, lon = _latlon(graph, node)
        items.append(MissionItem(MAV_CMD_NAV_WAYPOINT, rel, (0.0, 0.0, 0.0, nan), lat, lon,
                                 alt(node)))
        if node == plan.destination:
            items.append(MissionItem(MAV_CMD_NAV_LAND, rel, (0.0, 0.0, 0.0, nan), lat, lon, 0.0))
            break
        stop = stops.get(node)
        if stop is None:
            continue
        items.append(MissionItem(MAV_CMD_NAV_LAND, rel, (0.0, 0.0, 0.0, nan), lat, lon, 0.0))
        items.append(MissionItem(MAV_CMD_NAV_DELAY, MAV_FRAME_MISSION,
                                 (round(stop.wait_s + stop.charge_s, 1), -1.0, -1.0, -1.0),
                                 0.0, 0.0, 0.0))
        items.append(MissionItem(MAV_CMD_NAV_TAKEOFF, rel, (0.0, 0.0, 0.0, nan), lat, lon,
                                 alt(node)))
    return items


def _fence_polygons(graph: Any) -> list[list[list[float]]]:
    """Each no-fly zone part as a QGC polygon: ``[[lat, lon], ...]`` without the closing vertex."""
    to_lonlat = _to_lonlat(graph)
    out: list[list[list[float]]] = []
    for zone in graph.graph.get("no_fly", ()):
        geom = zone.polygon
        for part in getattr(geom, "geoms", [geom]):
            coords = list(part.exterior.coords)[:-1]
            xs = [c[0] for c in coords]
            ys = [c[1] for c in coords]
            lons, lats = to_lonlat(xs, ys)
            out.append([[float(a), float(o)] for a, o in zip(lats, lons, strict=True)])
    return out


def _num(v: float) -> float | None:
    return None if math.isnan(v) else v


def qgc_plan(
    plan: Plan, graph: Any, profile: DroneProfile, *, clearance_m: float = 2.0,
    ground_amsl: float = 0.0,
) -> dict[str, Any]:
    """The delivery as a QGroundControl plan object (``fileType: "Plan"``, version 1)."""
    home_lat, home_lon = _latlon(graph, plan.path[0])
    items: list[dict[str, Any]] = []
    for k, it in enumerate(mission_items(plan, graph, clearance_m=clearance_m), start=1):
        entry: dict[str, Any] = {
            "autoContinue": it.autocontinue, "command": it.command, "doJumpId": k,
            "frame": it.frame,
            "params": [_num(p) for p in it.params] + [it.lat, it.lon, it.alt],
            "type": "SimpleItem",
        }
        if it.frame == MAV_FRAME_GLOBAL_RELATIVE_ALT:
            entry.update({"AMSLAltAboveTerrain": None, "Altitude": it.alt, "AltitudeMode": 1})
        items.append(entry)
    polygons = [{"inclusion": False, "polygon": poly, "version": 1}
                for poly in _fence_polygons(graph)]
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": polygons, "version": 2},
        "groundStation": "skyway",
        "mission": {
            "cruiseSpeed": profile.speed_mps,
            "firmwareType": MAV_AUTOPILOT_ARDUPILOTMEGA,
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": profile.speed_mps,
            "items": items,
            "plannedHomePosition": [home_lat, home_lon, float(ground_amsl)],
            "vehicleType": MAV_TYPE_QUADROTOR,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


def _fmt(v: float) -> str:
    if math.isnan(v):
        return "0"
    return repr(float(v)) if v != int(v) else str(int(v))


def wpl_text(plan: Plan, graph: Any, *, clearance_m: float = 2.0,
             ground_amsl: float = 0.0) -> str:
    """The delivery as a ``QGC WPL 110`` file: item 0 is home, tab-separated fields."""
    home_lat, home_lon = _latlon(graph, plan.path[0])
    home = MissionItem(MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL, (0.0, 0.0, 0.0, 0.0), home_lat,
                       home_lon, float(ground_amsl))
    lines = ["QGC WPL 110"]
    for seq, it in enumerate([home, *mission_items(plan, graph, clearance_m=clearance_m)]):
        fields = [str(seq), "1" if seq == 0 else "0", str(it.frame), str(it.command),
                  *(_fmt(p) for p in it.params), _fmt(it.lat), _fmt(it.lon), _fmt(it.alt),
                  "1" if it.autocontinue else "0"]
        lines.append("\t".join(fields))
    return "\n".join(lines) + "\n"


def export_text(
    plan: Plan, graph: Any, profile: DroneProfile, *, fmt: str, clearance_m: float = 2.0,
    ground_amsl: float = 0.0,
) -> str:
    """The file contents for ``fmt`` (``qgc-plan`` or ``wpl``)."""
    if fmt == "qgc-plan":
        doc = qgc_plan(plan, graph, profile, clearance_m=clearance_m, ground_amsl=ground_amsl)
        return json.dumps(doc, indent=4) + "\n"
    if fmt == "wpl":
        return wpl_text(plan, graph, clearance_m=clearance_m, ground_amsl=ground_amsl)
    msg = f"unknown export format {fmt!r}; formats: {', '.join(FORMATS)}"
    raise ExportError(msg)
