"""Save and load a built skyway network as GeoJSON, so that a big city is built once.

The file is a GeoJSON FeatureCollection (RFC 7946, lon/lat via the map's local frame, see
``maps.load.local_projection``):

- a node is a Point feature ``{"kind": "node", "id", "x", "y", "z", "name", "pad",
  "mission_pad", "building", ...}`` at its roof (lon, lat, z);
- an edge is a LineString feature ``{"kind": "edge", "source", "target", "length",
  "length_xy", ...}`` from roof to roof;
- a no-fly zone is a Polygon feature ``{"kind": "no-fly", "id", "name", "floor", "ceiling",
  "local"}`` (``ceiling`` null when unbounded), with ``restriction`` and ``applicability`` when
  the zone has them (airspace imported from ED-269);
- the graph attributes sit in the top-level ``"skyway"`` member with ``"kind": "network"``.

The local x, y, z (and each zone's local geometry) are kept in the properties, so a round trip
gives back identical nodes, edges and attributes; lon/lat are there for GIS tools and people.
A pad is written in full (``{"charger", "charge_per_s", "busy"}``) so nothing is lost.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import networkx as nx
from shapely.geometry import mapping, shape

from maps.load import local_projection, parse_pad, project_geometries, read_json
from maps.model import MapError, NoFlyZone, Pad

FORMAT_KIND = "network"
FORMAT_VERSION = 1
# Node attributes written by name (the rest of a node's attributes follow as they are).
_NODE_FIELDS = ("x", "y", "z", "name", "pad", "mission_pad", "building")


def save_network(G: nx.Graph, path: str | Path) -> None:
    """Write network ``G`` (as ``maps.network.build_network`` makes it) to ``path``.

    Strict JSON, one feature per line; a value JSON cannot hold (NaN, an object) is an error
    naming the node, edge or attribute.
    """
    collection = network_to_geojson(G)
    head = json.dumps({k: v for k, v in collection.items() if k != "features"},
                      ensure_ascii=False, separators=(",", ":"), allow_nan=False)
    lines = []
    for f in collection["features"]:
        try:
            lines.append(json.dumps(f, ensure_ascii=False, separators=(",", ":"),
                                    allow_nan=False))
        except (TypeError, ValueError) as exc:
            msg = f"{_where(f['properties'])}: cannot be saved as JSON ({exc})"
            raise MapError(msg) from exc
    text = head[:-1] + ',"features":[\n' + ",\n".join(lines) + "\n]}\n"
    try:
        Path(path).write_text(text, encoding="utf-8")
    except OSError as exc:
        msg = f"{path}: cannot write ({exc.strerror})"
        raise MapError(msg) from exc


def _where(props: Mapping[str, Any]) -> str:
    if props.get("kind") == "edge":
        return f"network edge {props.get('source')!r}-{props.get('target')!r}"
    return f"network {props.get('kind')} {props.get('id')!r}"


def load_network(path: str | Path) -> nx.Graph:
    """Read a network written by ``save_network``; errors name the file and the feature."""
    p = Path(path)
    raw = read_json(p, source=str(p), what="JSON")
    return network_from_geojson(raw, source=str(p))


def network_to_geojson(G: nx.Graph) -> dict[str, Any]:
    """The network as a GeoJSON FeatureCollection (see the module docstring)."""
    origin = _origin(G.graph.get("origin"), "network graph attribute 'origin'")
    _, to_lonlat = local_projection(origin)
    nodes = list(G.nodes(data=True))
    lon, lat = to_lonlat([float(d["x"]) for _, d in nodes], [float(d["y"]) for _, d in nodes])
    where = {n: k for k, (n, _) in enumerate(nodes)}
    features: list[dict[str, Any]] = []
    for k, (n, d) in enumerate(nodes):
        missing = [f for f in ("x", "y", "z") if f not in d]
        if missing:
            msg = f"network node {n!r}: missing attribute {missing[0]!r}"
            raise MapError(msg)
        props: dict[str, Any] = {"kind": "node", "id": n}
        for key in _NODE_FIELDS:
            if key in d:
                value = d[key]
                props[key] = value.to_json() if isinstance(value, Pad) else value
        props.update({key: v for key, v in d.items() if key not in props})
        features.append(_feature("Point", [float(lon[k]), float(lat[k]), float(d["z"])], props))
    for u, v, d in G.edges(data=True):
        a, b = where[u], where[v]
        coords = [[float(lon[a]), float(lat[a]), float(nodes[a][1]["z"])],
                  [float(lon[b]), float(lat[b]), float(nodes[b][1]["z"])]]
        props = {"kind": "edge", "source": u, "target": v, **d}
        features.append(_feature("LineString", coords, props))
    zones: tuple[NoFlyZone, ...] = tuple(G.graph.get("no_fly", ()))
    geoms: list[Any] = (list(project_geometries([z.polygon for z in zones], to_lonlat))
                        if zones else [])
    for z, g in zip(zones, geoms, strict=True):
        gj = mapping(g)
        props = {"kind": "no-fly", "id": z.id, "name": z.name, "floor": z.floor,
                 "ceiling": z.ceiling if math.isfinite(z.ceiling) else None,
                 "local": _lists(mapping(z.polygon))}
        if z.restriction is not None:
            props["restriction"] = z.restriction
        if z.applicability:
            props["applicability"] = [dict(a) for a in z.applicability]
        features.append(_feature(gj["type"], _lists(gj["coordinates"]), props))
    meta: dict[str, Any] = {"kind": FORMAT_KIND, "version": FORMAT_VERSION}
    for key, value in G.graph.items():
        if key == "no_fly":
            continue
        meta[key] = list(value) if key == "origin" else value
    _check_json(meta, "network graph attributes")
    return {"type": "FeatureCollection", "skyway": meta, "features": features}


def network_from_geojson(raw: object, *, source: str = "network") -> nx.Graph:
    """The network from a collection made by ``network_to_geojson``."""
    if not isinstance(raw, dict) or raw.get("type") != "FeatureCollection":
        msg = f"{source}: not a GeoJSON FeatureCollection"
        raise MapError(msg)
    meta = raw.get("skyway")
    if not isinstance(meta, dict) or meta.get("kind") != FORMAT_KIND:
        msg = (f"{source}: not a skyway network file (the 'skyway' member must have "
               f"\"kind\": \"{FORMAT_KIND}\"; a map file is loaded with --map instead)")
        raise MapError(msg)
    if meta.get("version") != FORMAT_VERSION:
        msg = f"{source}: unsupported network file version {meta.get('version')!r}"
        raise MapError(msg)
    features = raw.get("features")
    if not isinstance(features, list):
        msg = f"{source}: 'features' must be a list"
        raise MapError(msg)
    G = nx.Graph()
    for key, value in meta.items():
        if key not in ("kind", "version"):
            G.graph[key] = value
    G.graph["origin"] = _origin(meta.get("origin"), f"{source}: skyway.origin")
    zones: list[NoFlyZone] = []
    edges: list[tuple[int, Mapping[str, Any]]] = []
    for k, f in enumerate(features):
        props = f.get("properties") if isinstance(f, dict) else None
        if not isinstance(props, dict):
            msg = f"{source}: feature {k}: missing 'properties'"
            raise MapError(msg)
        kind = props.get("kind")
        where = f"{source}: feature {k}"
        if kind == "node":
            _add_node(G, props, where)
        elif kind == "edge":
            edges.append((k, props))
        elif kind == "no-fly":
            zones.append(_zone(props, where))
        else:
            msg = f"{where}: unknown 'kind' {kind!r} (expected node, edge or no-fly)"
            raise MapError(msg)
    for k, props in edges:
        attrs = {key: v for key, v in props.items() if key not in ("kind", "source", "target")}
        u, v = props.get("source"), props.get("target")
        for end in (u, v):
            if end not in G:
                msg = f"{source}: feature {k}: edge names unknown node {end!r}"
                raise MapError(msg)
        if "length" not in attrs:
            msg = f"{source}: feature {k}: edge {u!r}-{v!r} has no 'length'"
            raise MapError(msg)
        G.add_edge(u, v, **attrs)
    G.graph["no_fly"] = tuple(zones)
    return G


def _add_node(G: nx.Graph, props: Mapping[str, Any], where: str) -> None:
    if "id" not in props:
        msg = f"{where}: node has no 'id'"
        raise MapError(msg)
    n = props["id"]
    if n in G:
        msg = f"{where}: duplicate node id {n!r}"
        raise MapError(msg)
    attrs = {key: v for key, v in props.items() if key not in ("kind", "id")}
    for key in ("x", "y", "z"):
        if not isinstance(attrs.get(key), int | float) or isinstance(attrs.get(key), bool):
            msg = f"{where}: node {n!r} field {key!r} must be a number"
            raise MapError(msg)
        attrs[key] = float(attrs[key])
    attrs["pad"] = parse_pad(attrs.get("pad", True), f"{where}: node {n!r}")
    G.add_node(n, **attrs)


def _zone(props: Mapping[str, Any], where: str) -> NoFlyZone:
    try:
        polygon = shape(props["local"])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        msg = f"{where}: no-fly zone needs its local geometry in 'local'"
        raise MapError(msg) from exc
    floor, ceiling = props.get("floor", 0.0), props.get("ceiling")
    if not isinstance(floor, int | float) or not (ceiling is None
                                                    or isinstance(ceiling, int | float)):
        msg = f"{where}: no-fly zone 'floor' and 'ceiling' must be numbers (ceiling may be null)"
        raise MapError(msg)
    restriction = props.get("restriction")
    applicability = props.get("applicability") or []
    if not (restriction is None or isinstance(restriction, str)) or not isinstance(
            applicability, list):
        msg = f"{where}: no-fly zone 'restriction' must be a string, 'applicability' a list"
        raise MapError(msg)
    return NoFlyZone(id=str(props.get("id")), polygon=polygon, floor=float(floor),
                     ceiling=math.inf if ceiling is None else float(ceiling),
                     name=props.get("name"), restriction=restriction,
                     applicability=tuple(applicability))


def _origin(value: object, where: str) -> tuple[float, float]:
    ok = isinstance(value, list | tuple) and len(value) == 2 and all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
        for v in value)
    if not ok:
        msg = f"{where} must be [lon, lat], got {value!r}"
        raise MapError(msg)
    assert isinstance(value, list | tuple)
    return (float(value[0]), float(value[1]))


def _feature(kind: str, coords: Any, props: dict[str, Any]) -> dict[str, Any]:
    return {"type": "Feature", "properties": props,
            "geometry": {"type": kind, "coordinates": coords}}


def _check_json(obj: Mapping[str, Any], where: str) -> None:
    """Fail early, naming the attribute, on values strict JSON cannot hold."""
    for key, value in obj.items():
        try:
            json.dumps(value, allow_nan=False)
        except (TypeError, ValueError) as exc:
            msg = f"{where}: attribute {key!r} cannot be saved as JSON ({value!r})"
            raise MapError(msg) from exc


def _lists(obj: Any) -> Any:
    if isinstance(obj, list | tuple):
        return [_lists(v) for v in obj]
    if isinstance(obj, dict):
        return {k: _lists(v) for k, v in obj.items()}
    return obj
