"""``skyway map ...``: build, list, describe, import, synthesise and draw skyway maps.

``network_from_args`` is the one place that turns ``--map``, ``--drone``, ``--width``,
``--clearance`` and ``--max-range`` into a loaded map, a built network and a drone profile; the
plan and fly commands use it too. Defaults come from the map's "skyway" member: its ``drone``
(sydney-cbd: cbd-demo, testbed: tello-demo) and its ``max_range_m`` (sydney-cbd: 800 m,
testbed: 1.5 m); without them, ``planners.energy.DEFAULT_PROFILE`` and no range limit.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gcs.cliutil import positive_number

if TYPE_CHECKING:
    import networkx as nx

    from maps.model import CityMap
    from planners.energy import DroneProfile


def _usage(msg: str) -> Exception:
    from gcs.cliutil import UsageError

    return UsageError(msg)


def _range_arg(text: str) -> float:
    """``--max-range``: metres > 0, or "none" for no limit (stored as inf)."""
    if text.strip().lower() in ("none", "inf", "off"):
        return math.inf
    try:
        value = float(text)
    except ValueError:
        msg = f"want metres or 'none', got {text!r}"
        raise argparse.ArgumentTypeError(msg) from None
    if not value > 0 or math.isnan(value):
        msg = f"must be > 0 metres, got {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return value


def _metres(*, positive: bool) -> Any:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            msg = f"want a number of metres, got {text!r}"
            raise argparse.ArgumentTypeError(msg) from None
        if not math.isfinite(value) or (value <= 0 if positive else value < 0):
            msg = f"must be {'> 0' if positive else '>= 0'} metres, got {text!r}"
            raise argparse.ArgumentTypeError(msg)
        return value

    return parse


def add_network_options(p: argparse.ArgumentParser) -> None:
    """The options ``network_from_args`` reads: --width, --clearance, --max-range,
    --no-charging, --zones-at, --zones-for."""
    p.add_argument("--width", type=_metres(positive=True), default=None, metavar="M",
                   help="corridor width in metres (default: the drone's width_m)")
    p.add_argument("--clearance", type=_metres(positive=False), default=0.0,
                   metavar="M", help="vertical clearance over buildings in metres (default 0)")
    p.add_argument("--max-range", type=_range_arg, default=None, metavar="M",
                   help="longest edge in metres, or 'none' (default: the map's max_range_m)")
    p.add_argument("--no-charging", action="store_true",
                   help="no pad charges: plan for a vehicle that cannot charge on a pad (a "
                        "Tello needs a battery swap; SITL cannot always reset its estimate)")
    p.add_argument("--zones-at", type=_instant, default=None, metavar="ISO",
                   help="UTC start of the flights (ISO 8601): zones whose time windows keep "
                        "them inactive all through --zones-for are left out (default: every "
                        "zone is always active)")
    p.add_argument("--zones-for", type=positive_number, default=3 * 3600.0,
                   metavar="S", help="seconds the flights span from --zones-at (default 3 h)")


def _instant(text: str) -> Any:
    from maps.zonetime import parse_instant

    t = parse_instant(text)
    if t is None:
        msg = f"want an ISO 8601 date-time such as 2026-06-01T09:00Z, got {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return t


def load_city(args: argparse.Namespace) -> CityMap:
    """The map named by ``--map``, with its load warnings printed as one line each on stderr."""
    from maps.load import load_map

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        city = load_map(getattr(args, "map", None) or "sydney-cbd")
    for w in caught:
        print(f"skyway: warning: {w.message}", file=sys.stderr)
    return city


def network_from_args(args: argparse.Namespace) -> tuple[CityMap, nx.Graph, DroneProfile]:
    """Load ``--map``, pick the drone and build the network, per the options on ``args``.

    Reads ``map``, ``drone``, and, when present, ``width``, ``clearance``, ``max_range``,
    ``no_charging``, ``zones_at`` and ``zones_for`` (see ``add_network_options``); missing
    attributes take their defaults.
    """
    from maps.network import build_network
    from planners.energy import DEFAULT_PROFILE, load_profile

    city = load_city(args)
    at = getattr(args, "zones_at", None)
    if at is not None:
        from datetime import timedelta

        from maps.zonetime import active_zones

        span = float(getattr(args, "zones_for", 3 * 3600.0))
        active = active_zones(city, at, at + timedelta(seconds=span))
        left = sorted({z.id for z in city.no_fly} - {z.id for z in active.no_fly})
        if left:
            print(f"skyway: note: zones inactive through the flights, left out: "
                  f"{', '.join(left)}", file=sys.stderr)
        city = active
    profile = load_profile(getattr(args, "drone", None) or city.drone or DEFAULT_PROFILE)
    width = getattr(args, "width", None) or profile.width_m
    clearance = getattr(args, "clearance", None) or 0.0
    rng = getattr(args, "max_range", None)
    max_range = city.max_range_m if rng is None else (None if math.isinf(rng) else rng)
    graph = build_network(city, width_m=width, clearance_m=clearance, max_range_m=max_range)
    if getattr(args, "no_charging", False):
        from maps.network import without_chargers

        graph = without_chargers(graph)
    return city, graph, profile


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add ``skyway map build|edges|info|import|check|synth|render``."""
    top = sub.add_parser("map", help="build, inspect, import and draw skyway maps")
    msub = top.add_subparsers(dest="map_command", metavar="SUBCOMMAND",
                              parser_class=type(top))
    msub.required = True

    p = msub.add_parser("build", parents=[common], help="build the line-of-sight network")
    add_network_options(p)
    p.add_argument("--out", metavar="FILE", help="write the network as GeoJSON")
    p.set_defaults(func=cmd_build)

    p = msub.add_parser("edges", parents=[common], help="list every edge as [a, b, length_m]")
    add_network_options(p)
    p.set_defaults(func=cmd_edges)

    p = msub.add_parser("info", parents=[common], help="the map's name, origin, counts and nodes")
    p.set_defaults(func=cmd_info)

    p = msub.add_parser("import", parents=[common],
                        help="convert an OSM extract to a map, or add zones to a map")
    p.add_argument("file", metavar="FILE", help=".osm or .osm.pbf extract, or a GeoJSON map")
    p.add_argument("--out", required=True, metavar="FILE", help="GeoJSON map to write")
    p.add_argument("--default-height", type=_metres(positive=True),
                   default=None, metavar="M",
                   help="height for buildings with no height or levels (default: estimated)")
    p.add_argument("--pads-on-estimated", action="store_true",
                   help="make roofs with an estimated height landing pads too (default: they "
                        "are obstacles only)")
    p.add_argument("--skip-untagged", action="store_true",
                   help="leave out buildings with no height or levels: UNSAFE, the network "
                        "then ignores real buildings")
    p.add_argument("--zones", metavar="FILE", action="append", default=[],
                   help="merge the UAS geographical zones of an ED-269 JSON file as no-fly zones")
    p.add_argument("--ground-amsl", type=float, default=None, metavar="M",
                   help="the ground's elevation above mean sea level, for AMSL zone limits")
    p.add_argument("--ground-wgs84", type=float, default=None, metavar="M",
                   help="the ground's height above the WGS84 ellipsoid, for WGS84 zone limits")
    p.add_argument("--authorisation-as-no-fly", action="store_true",
                   help="treat zones that need an authorisation (REQ_AUTHORISATION, "
                        "CONDITIONAL) as no-fly")
    p.set_defaults(func=cmd_import)

    p = msub.add_parser("check", parents=[common], help="a health report of a map")
    p.add_argument("file", metavar="MAP", nargs="?", default=None,
                   help="the map (default: --map)")
    p.set_defaults(func=cmd_check)

    p = msub.add_parser("synth", parents=[common], help="write a synthetic city")
    p.add_argument("--buildings", type=int, required=True, metavar="N")
    p.add_argument("--seed", type=int, default=0, metavar="S")
    p.add_argument("--no-fly", type=int, default=None, metavar="K",
                   help="number of no-fly zones (default: 3 + N // 2000, at most 10)")
    p.add_argument("--out", required=True, metavar="FILE", help="GeoJSON map to write")
    p.set_defaults(func=cmd_synth)

    p = msub.add_parser("render", parents=[common], help="draw the map and network as SVG")
    add_network_options(p)
    p.add_argument("--svg", required=True, metavar="FILE", help="SVG file to write")
    p.add_argument("--no-edges", action="store_true", help="draw the map without the network")
    p.set_defaults(func=cmd_render)


def _emit(obj: Any) -> None:
    print(json.dumps(obj, ensure_ascii=False))


def _table(title: str, rows: list[tuple[str, str]]) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title=title, show_header=False)
    t.add_column(style="bold")
    t.add_column(justify="right")
    for k, v in rows:
        t.add_row(k, v)
    Console().print(t)


def cmd_build(args: argparse.Namespace) -> int:
    """``skyway map build``."""
    city, graph, profile = network_from_args(args)
    seconds = float(graph.graph.get("build_s", 0.0))
    if args.out:
        from maps.netio import save_network

        try:
            save_network(graph, args.out)
        except OSError as exc:
            raise _usage(f"--out {args.out}: cannot write ({exc.strerror})") from exc
    if args.json:
        _emit({"nodes": graph.number_of_nodes(), "edges": graph.number_of_edges(),
               "no_fly_zones": len(city.no_fly), "seconds": seconds})
        return 0
    rng = graph.graph.get("max_range_m")
    rows = [
        ("nodes", str(graph.number_of_nodes())),
        ("edges", str(graph.number_of_edges())),
        ("no-fly zones", str(len(city.no_fly))),
        ("seconds", f"{seconds:.3f}"),
        ("drone", profile.name),
        ("width", f"{graph.graph.get('width_m', profile.width_m):g} m"),
        ("max range", "none" if rng is None else f"{rng:g} m"),
    ]
    if args.out:
        rows.append(("written", str(args.out)))
    _table(f"skyway network: {city.name}", rows)
    return 0


def cmd_edges(args: argparse.Namespace) -> int:
    """``skyway map edges``."""
    _, graph, _ = network_from_args(args)
    edges = sorted(
        (sorted((str(a), str(b))), float(d["length"])) for a, b, d in graph.edges(data=True)
    )
    rows = [[a, b, round(length, 3)] for (a, b), length in edges]
    if args.json:
        _emit(rows)
        return 0
    for a, b, length in rows:
        print(f"{a}\t{b}\t{length:.3f}")
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    """``skyway map info``."""
    from maps.roofs import roofs_of

    city = load_city(args)
    roofs = roofs_of(city)
    nodes = [
        {"id": b.id, "name": b.name, "x": round(float(p[0]), 3), "y": round(float(p[1]), 3),
         "z": b.height, "pad": b.pad.to_json(), "mission_pad": b.mission_pad}
        for b, p, ok in zip(city.buildings, roofs.xy, roofs.node.tolist(), strict=True) if ok
    ]
    if args.json:
        _emit({"name": city.name, "origin": list(city.origin), "buildings": len(city.buildings),
               "no_fly_zones": len(city.no_fly), "nodes": nodes})
        return 0
    tallest = max(city.buildings, key=lambda b: b.height)
    rows = [
        ("origin (lon, lat)", f"{city.origin[0]:.6f}, {city.origin[1]:.6f}"),
        ("buildings", str(len(city.buildings))),
        ("no-fly zones", str(len(city.no_fly))),
        ("tallest", f"{tallest.name or tallest.id} ({tallest.height:g} m)"),
        ("mission pads", str(sum(b.mission_pad is not None for b in city.buildings))),
        ("default drone", city.drone or "-"),
        ("default max range", "-" if city.max_range_m is None else f"{city.max_range_m:g} m"),
    ]
    _table(f"map: {city.name} ({city.source})", rows)
    return 0


def _caught(fn: Any) -> tuple[Any, list[str]]:
    """``fn()`` and the messages of the warnings it raised."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = fn()
    return out, [str(w.message) for w in caught]


def cmd_import(args: argparse.Namespace) -> int:
    """``skyway map import FILE --out F [--zones Z ...]``."""
    from maps.ed269 import Zones, load_ed269
    from maps.geojson import parse_collection, read_json, write_geojson
    from maps.health import map_health
    from maps.load import OSM_SUFFIXES
    from maps.osm import import_osm

    zones = Zones()
    for zfile in args.zones:
        z = load_ed269(zfile, ground_amsl=args.ground_amsl, ground_wgs84=args.ground_wgs84,
                       authorisation_as_no_fly=args.authorisation_as_no_fly)
        zones.features += z.features
        zones.authorisation += z.authorisation
        zones.unrestricted += z.unrestricted
        zones.below_ground += z.below_ground
        zones.timed += z.timed
    src = Path(args.file)
    if src.name.lower().endswith(OSM_SUFFIXES):
        city, msgs = _caught(lambda: import_osm(
            src, args.out, default_height=args.default_height,
            pads_on_estimated=args.pads_on_estimated, skip_untagged=args.skip_untagged,
            extra_features=zones.features))
    else:
        if not src.exists():
            raise _usage(f"{src}: map file not found")
        raw = read_json(src, source=str(src), what="GeoJSON")
        if isinstance(raw, dict) and isinstance(raw.get("features"), list):
            raw["features"] = raw["features"] + zones.features
        city, msgs = _caught(lambda: parse_collection(raw, source=str(src)))
        write_geojson(raw, args.out)
    for m in msgs:
        print(f"skyway: warning: {m}", file=sys.stderr)
    if zones.authorisation:
        what = "no-fly" if args.authorisation_as_no_fly else "left out"
        print(f"skyway: warning: zones that need an authorisation ({what}; "
              f"--authorisation-as-no-fly makes them no-fly): {', '.join(zones.authorisation)}",
              file=sys.stderr)
    if zones.timed:
        print("skyway: warning: zones with time windows are kept as always active: "
              + ", ".join(zones.timed), file=sys.stderr)
    health = map_health(city, repaired=sum("repaired" in m for m in msgs),
                        refused=sum("refused" in m for m in msgs))
    unsafe = bool(args.skip_untagged) and any("UNSAFE" in m for m in msgs)
    if args.json:
        _emit({"out": str(args.out), "buildings": len(city.buildings),
               "origin": list(city.origin), "zones_added": len(zones.features),
               "zones_needing_authorisation": zones.authorisation,
               "unsafe_for_flight": unsafe, "health": health})
    else:
        print(f"wrote {args.out}: {len(city.buildings)} buildings from {src.name}")
        print(f"  {health['estimated_heights']} estimated heights "
              f"({health['obstacle_only']} obstacles only), {health['pads']} pads, "
              f"{health['parts']} parts, {health['nested_footprints']} nested footprints, "
              f"{health['no_fly_zones']} no-fly zones ({len(zones.features)} added)")
        if unsafe:
            print("  UNSAFE for flight: buildings without heights were left out, so lines of "
                  "sight may pass through them")
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    """``skyway map check MAP``: the health report."""
    from maps.health import health_rows, map_health
    from maps.load import load_map

    name = args.file or getattr(args, "map", None) or "sydney-cbd"
    city, msgs = _caught(lambda: load_map(name))
    for m in msgs:
        print(f"skyway: warning: {m}", file=sys.stderr)
    report = map_health(city, repaired=sum("repaired" in m for m in msgs),
                        refused=sum("refused" in m for m in msgs))
    if args.json:
        _emit(report)
        return 0
    _table(f"map check: {city.name} ({city.source})", health_rows(report))
    return 0


def cmd_synth(args: argparse.Namespace) -> int:
    """``skyway map synth --buildings N --seed S --out F``."""
    from maps.load import parse_collection, write_geojson
    from maps.synth import synth_geojson

    if args.buildings < 1:
        raise _usage(f"--buildings: must be >= 1, got {args.buildings}")
    if args.no_fly is not None and args.no_fly < 0:
        raise _usage(f"--no-fly: must be >= 0, got {args.no_fly}")
    collection = synth_geojson(args.buildings, seed=args.seed, n_no_fly=args.no_fly)
    city = parse_collection(collection, source=str(args.out))
    write_geojson(collection, args.out)
    if args.json:
        _emit({"out": str(args.out), "buildings": len(city.buildings),
               "no_fly_zones": len(city.no_fly)})
    else:
        print(f"wrote {args.out}: {len(city.buildings)} buildings, "
              f"{len(city.no_fly)} no-fly zones (seed {args.seed})")
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    """``skyway map render --svg FILE``."""
    from maps.render import render_svg

    if args.no_edges:
        city, graph = load_city(args), None
    else:
        city, graph, _ = network_from_args(args)
    svg = render_svg(city, graph)
    try:
        Path(args.svg).write_text(svg, encoding="utf-8")
    except OSError as exc:
        raise _usage(f"--svg {args.svg}: cannot write ({exc.strerror})") from exc
    if args.json:
        _emit({"svg": str(args.svg), "buildings": len(city.buildings),
               "edges": 0 if graph is None else graph.number_of_edges()})
    else:
        print(f"wrote {args.svg}")
    return 0
