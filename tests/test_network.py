"""Line-of-sight network: hand-made cities with known answers (docs/maps.md).

Roofs sit on 10 m boxes along y = 5 (``point_on_surface`` of a box is its centre), so a segment
from the box at x = 0..10 to the one at x = 100..110 runs along y = 5 from x = 5 to x = 105 and
s = (x - 5) / 100. A 2 m wide drone's corridor is then the strip 4 <= y <= 6, 5 <= x <= 105.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely import Point, Polygon, box

from maps.model import Building, CityMap, MapError, NoFlyZone, Pad
from maps.network import build_network

ORIGIN = (151.2093, -33.8688)


def roof(bid: str, x0: float, height: float, **kw: object) -> Building:
    """A 10 x 10 m building whose roof point is (x0 + 5, 5)."""
    return Building(bid, box(x0, 0, x0 + 10, 10), height, **kw)  # type: ignore[arg-type]


def city(*buildings: Building, no_fly: tuple[NoFlyZone, ...] = ()) -> CityMap:
    return CityMap(name="hand", origin=ORIGIN, buildings=tuple(buildings), no_fly=no_fly)


def linked(c: CityMap, a: str = "A", b: str = "B", **kw: float) -> bool:
    """Is a-b an edge? Checked both with the geometry-free first pass and without it."""
    kw.setdefault("width_m", 2.0)
    fast = build_network(c, **kw).has_edge(a, b)  # type: ignore[arg-type]
    exact = build_network(c, shadow_m=0.0, piece_m=7.0, **kw).has_edge(a, b)  # type: ignore[arg-type]
    assert fast == exact
    return fast


def test_tall_building_between_roofs_blocks() -> None:
    c = city(roof("A", 0, 20), roof("B", 100, 20), roof("C", 50, 30))
    G = build_network(c, width_m=2.0)
    assert not G.has_edge("A", "B")
    # C itself sees both ends: only the building in between was in the way.
    assert G.has_edge("A", "C") and G.has_edge("C", "B")


def test_lower_building_does_not_block() -> None:
    assert linked(city(roof("A", 0, 20), roof("B", 100, 20), roof("C", 50, 12)))


def test_building_level_with_the_line_does_not_block_but_clearance_makes_it() -> None:
    c = city(roof("A", 0, 20), roof("B", 100, 20), roof("C", 50, 20))
    assert linked(c)  # "at or below the line does not block"
    assert not linked(c, clearance_m=0.5)
    c_low = city(roof("A", 0, 20), roof("B", 100, 20), roof("C", 50, 19))
    assert linked(c_low, clearance_m=0.5)
    assert not linked(c_low, clearance_m=1.5)


@pytest.mark.parametrize(
    ("edge_y", "blocks"),
    [
        (5.9, True),  # grazes the corridor 0.9 m from the centre line, inside w/2 = 1 m
        (6.0, True),  # touches the corridor's edge exactly: it meets the corridor
        (6.1, False),  # 0.1 m outside the corridor
    ],
)
def test_building_grazing_the_corridor_edge(edge_y: float, blocks: bool) -> None:
    tower = Building("T", box(45, edge_y, 55, edge_y + 20), 80.0)
    c = city(roof("A", 0, 20), roof("B", 100, 20), tower)
    assert linked(c) is not blocks
    # A narrower drone slips past the grazing tower.
    assert linked(c, width_m=1.0)


def test_corridor_has_flat_caps_so_a_tower_behind_a_roof_does_not_block() -> None:
    # 2 m wide slabs with roofs at (5, 5) and (105, 5); a 4 m wide drone. The tower stands
    # 1.1 m behind A's roof point: a round cap (radius 2 m) would reach it, the flat cap does not.
    a, b = Building("A", box(4, 0, 6, 10), 20.0), Building("B", box(104, 0, 106, 10), 20.0)
    behind = Building("T", box(3.0, 4.5, 3.9, 5.5), 90.0)
    assert linked(city(a, b, behind), width_m=4.0)
    ahead = Building("T", box(6.1, 4.5, 7.0, 5.5), 90.0)
    assert not linked(city(a, b, ahead), width_m=4.0)


def test_sloped_line_clears_near_high_end_not_near_low_end() -> None:
    # z(s) = 10 + 40 s from A (x = 5, 10 m) to B (x = 105, 50 m).
    lo, hi = roof("A", 0, 10), roof("B", 100, 50)
    near_high = Building("H", box(80, 0, 90, 10), 38.0)  # s in [0.75, 0.85]: z >= 40 > 38
    near_low = Building("L", box(20, 0, 30, 10), 38.0)  # s in [0.15, 0.25]: z from 16 < 38
    assert linked(city(lo, hi, near_high))
    assert not linked(city(lo, hi, near_low))
    # The line is lowest where the footprint starts: 40 m at s = 0.75.
    assert linked(city(lo, hi, Building("H", box(80, 0, 90, 10), 40.0)))
    assert not linked(city(lo, hi, Building("H", box(80, 0, 90, 10), 40.5)))
    # Same rule with the segment's ends swapped in the map (B listed first, sloping down).
    assert not linked(city(hi, lo, near_low), "B", "A")
    assert linked(city(hi, lo, near_high), "B", "A")


def test_only_the_part_of_the_footprint_inside_the_corridor_counts() -> None:
    # A slanted tower whose footprint spans x = 20..90 but meets the strip y <= 6 only for
    # x >= 83.67 (s >= 0.787, z >= 41.5): 41 m clears, 42 m blocks.
    slant = [(85, 5.5), (90, 5.5), (90, 30), (20, 30)]
    lo, hi = roof("A", 0, 10), roof("B", 100, 50)
    assert linked(city(lo, hi, Building("S", Polygon(slant), 41.0)))
    assert not linked(city(lo, hi, Building("S", Polygon(slant), 42.0)))


def test_raised_structure_blocks_only_lines_through_it() -> None:
    # A skybridge between 30 and 40 m over the path.
    bridge = dict(min_height=30.0)
    under = city(roof("A", 0, 20), roof("B", 100, 20), roof("C", 50, 40, **bridge))
    through = city(roof("A", 0, 35), roof("B", 100, 35), roof("C", 50, 40, **bridge))
    over = city(roof("A", 0, 45), roof("B", 100, 45), roof("C", 50, 40, **bridge))
    assert linked(under)
    assert not linked(through)
    assert linked(over)
    # Clearance applies below the structure too.
    assert not linked(city(roof("A", 0, 29.5), roof("B", 100, 29.5),
                           roof("C", 50, 40, **bridge)), clearance_m=1.0)


@pytest.mark.parametrize(
    ("floor", "ceiling", "blocks"),
    [
        (0.0, math.inf, True),  # default band: closed all the way up
        (0.0, 15.0, False),  # ceiling below the flight line (20 m)
        (0.0, 20.0, True),  # ceiling at the line: the band touches it
        (25.0, math.inf, False),  # floor above the line
        (15.0, 25.0, True),  # band around the line
    ],
)
def test_no_fly_zone_band(floor: float, ceiling: float, blocks: bool) -> None:
    zone = NoFlyZone("Z", box(45, -10, 55, 20), floor=floor, ceiling=ceiling)
    c = city(roof("A", 0, 20), roof("B", 100, 20), no_fly=(zone,))
    assert linked(c) is not blocks


def test_no_fly_zone_uses_the_line_height_where_the_zone_is() -> None:
    # z(s) = 10 + 40 s; a zone capped at 35 m over x = 80..90 (z 40..44) is flown over, but the
    # same zone over x = 20..30 (z 16..20) is entered.
    lo, hi = roof("A", 0, 10), roof("B", 100, 50)
    high = NoFlyZone("Z", box(80, -10, 90, 20), ceiling=35.0)
    low = NoFlyZone("Z", box(20, -10, 30, 20), ceiling=35.0)
    assert linked(city(lo, hi, no_fly=(high,)))
    assert not linked(city(lo, hi, no_fly=(low,)))


def test_no_fly_zone_beside_the_corridor_does_not_block() -> None:
    zone = NoFlyZone("Z", box(45, 6.1, 55, 30))
    assert linked(city(roof("A", 0, 20), roof("B", 100, 20), no_fly=(zone,)))
    zone_in = NoFlyZone("Z", box(45, 5.9, 55, 30))
    assert not linked(city(roof("A", 0, 20), roof("B", 100, 20), no_fly=(zone_in,)))


def test_max_range_cuts_on_3d_length() -> None:
    # xy 60 m, height difference 80 m: 3D length exactly 100 m.
    c = city(roof("A", 0, 10), roof("B", 60, 90))
    assert linked(c, max_range_m=100.0)
    assert not linked(c, max_range_m=99.9)
    assert build_network(c, width_m=2.0, max_range_m=99.9).number_of_nodes() == 2


def test_zero_width_drone_uses_the_centre_line() -> None:
    tower = Building("T", box(45, 5.2, 55, 20), 80.0)
    c = city(roof("A", 0, 20), roof("B", 100, 20), tower)
    assert linked(c, width_m=0.0)
    assert not linked(c, width_m=0.5)


def test_attributes() -> None:
    pad = Pad(charger=False, busy=((0.0, 60.0),))
    zone = NoFlyZone("Z", box(40, 40, 60, 60), ceiling=100.0, name="Park")
    c = city(
        roof("A", 0, 20, name="Alpha", pad=pad, mission_pad=3),
        roof("B", 100, 40),
        no_fly=(zone,),
    )
    G = build_network(c, width_m=1.5, clearance_m=0.5, max_range_m=300.0)
    assert dict(G.nodes["A"]) == {
        "x": 5.0, "y": 5.0, "z": 20.0, "name": "Alpha", "pad": pad, "mission_pad": 3,
        "building": "A",
    }
    assert G.nodes["B"]["pad"] == Pad() and G.nodes["B"]["mission_pad"] is None
    e = G.edges["A", "B"]
    assert e["length_xy"] == pytest.approx(100.0)
    assert e["length"] == pytest.approx(math.hypot(100.0, 20.0))
    assert G.graph["name"] == "hand" and G.graph["origin"] == ORIGIN
    assert (G.graph["width_m"], G.graph["clearance_m"], G.graph["max_range_m"]) == (1.5, 0.5,
                                                                                    300.0)
    assert G.graph["no_fly"] == (zone,)
    assert G.graph["candidate_pairs"] == 1
    assert 0.0 < G.graph["build_s"] < 5.0


def test_every_node_present_even_when_isolated() -> None:
    c = city(roof("A", 0, 20), roof("B", 100, 20), roof("C", 50, 300))
    G = build_network(c, width_m=2.0, max_range_m=10.0)
    assert sorted(G.nodes) == ["A", "B", "C"]
    assert G.number_of_edges() == 0 and G.graph["candidate_pairs"] == 0


def test_tuning_knobs_do_not_change_the_network() -> None:
    rng = np.random.default_rng(3)
    blds = []
    for k in range(40):
        x, y = (k % 8) * 25.0 + rng.uniform(0, 8), (k // 8) * 25.0 + rng.uniform(0, 8)
        blds.append(Building(f"b{k}", box(x, y, x + rng.uniform(4, 14), y + rng.uniform(4, 14)),
                             float(rng.uniform(5, 60))))
    zones = (NoFlyZone("Z", box(60, 30, 90, 70), ceiling=40.0),)
    c = CityMap("rand", ORIGIN, tuple(blds), zones)
    ref = build_network(c, width_m=2.0, max_range_m=150.0)
    assert 0 < ref.number_of_edges() < ref.graph["candidate_pairs"]
    for kw in ({"chunk_pairs": 7}, {"piece_m": 3.0}, {"piece_m": 1000.0}, {"shadow_m": 0.0},
               {"shadow_m": 1000.0}):
        G = build_network(c, width_m=2.0, max_range_m=150.0, **kw)
        assert list(G.edges(data=True)) == list(ref.edges(data=True))


@pytest.mark.parametrize(
    ("option", "value"),
    [("width_m", -1.0), ("width_m", math.nan), ("clearance_m", -0.5), ("max_range_m", 0.0)],
)
def test_bad_options_name_the_option(option: str, value: float) -> None:
    kw: dict[str, float] = {"width_m": 1.0, option: value}
    with pytest.raises(MapError, match=option):
        build_network(city(roof("A", 0, 20), roof("B", 100, 20)), **kw)  # type: ignore[arg-type]


def test_first_pass_shadows_settle_only_blocked_pairs() -> None:
    """The geometry-free shadow pass is active, and every pair it settles is truly blocked."""
    import shapely

    from maps.los import Obstacles as _Obstacles
    from maps.los import segments_of as _segments
    from maps.network import candidate_pairs
    from maps.shadow import near_taller as _near_taller
    from maps.shadow import shadowed as _shadowed

    rng = np.random.default_rng(5)
    blds = []
    for k in range(60):
        x, y = (k % 10) * 20.0 + rng.uniform(0, 5), (k // 10) * 20.0 + rng.uniform(0, 5)
        blds.append(Building(f"b{k}", box(x, y, x + rng.uniform(6, 14), y + rng.uniform(6, 14)),
                             float(rng.uniform(5, 60))))
    c = CityMap("rand", ORIGIN, tuple(blds))
    fp = np.array([b.footprint for b in blds])
    z = np.array([b.height for b in blds])
    xy = shapely.get_coordinates(shapely.point_on_surface(fp))
    pa, pb = candidate_pairs(xy, z, max_range_m=None)
    houses = _Obstacles.of(fp, np.full(len(z), -np.inf), z, strict=True)
    shadowed = _shadowed(_segments(pa, pb, xy, z, 2.0),
                         _near_taller(xy, z, z, fp, pa, pb, near_m=200.0), houses)
    exact = build_network(c, width_m=2.0, shadow_m=0.0)
    blocked = np.array([not exact.has_edge(f"b{i}", f"b{j}") for i, j in zip(pa, pb, strict=True)])
    assert shadowed.sum() > 0.3 * blocked.sum() > 0
    assert not (shadowed & ~blocked).any()


def test_multipolygon_blocks_only_where_a_part_meets_the_corridor() -> None:
    from shapely import MultiPolygon

    # Two towers of one building, either side of the corridor (4 <= y <= 6): the line passes
    # between them; moving one part onto the line blocks it.
    apart = MultiPolygon([box(45, -10, 55, 3.5), box(45, 6.5, 55, 20)])
    onto = MultiPolygon([box(45, -10, 55, 4.5), box(45, 6.5, 55, 20)])
    assert linked(city(roof("A", 0, 20), roof("B", 100, 20), Building("T", apart, 90.0)))
    assert not linked(city(roof("A", 0, 20), roof("B", 100, 20), Building("T", onto, 90.0)))
    # A courtyard building whose hole the corridor crosses still blocks at its walls.
    court = box(40, -20, 60, 30).difference(box(42, -18, 58, 28))
    assert not linked(city(roof("A", 0, 20), roof("B", 100, 20), Building("C", court, 30.0)))


def test_tiny_cities() -> None:
    assert build_network(city(), width_m=1.0).number_of_nodes() == 0
    G = build_network(city(roof("A", 0, 20)), width_m=1.0, max_range_m=50.0)
    assert list(G.nodes) == ["A"] and G.number_of_edges() == 0


@pytest.mark.parametrize("width_m", [0.0, 2.0])
def test_cheap_meeting_certificates_agree_with_geos(width_m: float) -> None:
    """``_meets`` settles most pairs without GEOS; every answer must be GEOS's ``intersects``."""
    import shapely

    from maps.los import Obstacles as _Obstacles
    from maps.los import meets_piece as _meets
    from maps.los import pieces_of as _pieces
    from maps.los import segments_of as _segments

    rng = np.random.default_rng(11)
    n = 300
    # Random roofs in a 200 m square, each pair's corridor piece over a random [u0, u1].
    xy = rng.uniform(0, 200, size=(2 * n, 2))
    z = rng.uniform(0, 50, size=2 * n)
    seg = _segments(np.arange(n), np.arange(n, 2 * n), xy, z, width_m)
    u0 = rng.uniform(0, 0.5, size=n)
    pcs = _pieces(seg, np.arange(n), u0, u0 + rng.uniform(0.1, 0.5, size=n))
    # Obstacles: boxes, rotated triangles (concave unions), courtyards and multipolygons.
    geoms = []
    for k in range(120):
        x, y = rng.uniform(0, 200, size=2)
        w, h = rng.uniform(1, 30, size=2)
        g = box(x, y, x + w, y + h)
        if k % 4 == 1:
            g = g.union(box(x + w / 3, y - h, x + w / 2, y + 2 * h))
        elif k % 4 == 2:
            g = g.difference(box(x + 0.5, y + 0.5, x + w - 0.5, y + h - 0.5))
        elif k % 4 == 3:
            g = shapely.MultiPolygon([g, box(x + w + 5, y, x + w + 9, y + 4)])
        geoms.append(g)
    # Grazers: boxes whose side lies exactly on (or a hair off) a corridor's edge or cap.
    half = width_m / 2
    for i in range(20):
        ax, ay = seg.ax[i], seg.ay[i]
        ex, ey = ax + seg.dx[i] * pcs.s0[i], ay + seg.dy[i] * pcs.s0[i]
        geoms.append(box(ex - 5, ey - 5, ex, ey))  # meets the cap's corner region
        ux, uy = -seg.dy[i] / seg.length[i], seg.dx[i] / seg.length[i]
        side = shapely.Point(ex + ux * (half + 1e-12 * (i % 2)), ey + uy * (half + 1e-12 * (i % 2)))
        geoms.append(side.buffer(3.0, quad_segs=2))
    top = 25.0
    obs = _Obstacles.of(np.array(geoms, dtype=object), np.full(len(geoms), -np.inf),
                        np.full(len(geoms), top), strict=True)
    q_pc, ob = (a.ravel() for a in np.meshgrid(np.arange(n), np.arange(len(geoms))))
    got, inside = _meets(seg, pcs, q_pc, ob, obs)
    want = shapely.intersects(obs.geoms[ob], pcs.geoms[q_pc])
    assert 0.005 * len(want) < want.sum() < 0.5 * len(want)  # both answers well represented
    assert np.array_equal(got, want)
    # "inside" claims the flight line is below the top somewhere over the intersection: check
    # it with the intersection's vertices projected onto the segment (the paper's rule).
    flagged = np.flatnonzero(inside)
    assert 0 < len(flagged) < want.sum()
    for k in flagged[:: max(1, len(flagged) // 150)].tolist():
        i = int(q_pc[k])
        inter = shapely.intersection(obs.geoms[ob[k]], pcs.geoms[i])
        line = shapely.LineString([xy[i], xy[n + i]])
        s = shapely.line_locate_point(line, shapely.points(shapely.get_coordinates(inter)),
                                      normalized=True)
        assert min(z[i] + (z[n + i] - z[i]) * s) < top


def test_graph_is_what_add_edges_from_builds() -> None:
    """The fast adjacency fill gives an ordinary networkx graph, edge for edge and in order."""
    import networkx as nx

    from maps.synth import synth_city

    G = build_network(synth_city(120, seed=3), width_m=1.0, max_range_m=300.0)
    H = nx.Graph(**G.graph)
    H.add_nodes_from(G.nodes(data=True))
    H.add_edges_from(G.edges(data=True))
    assert G.number_of_edges() > 100
    assert nx.utils.graphs_equal(G, H)
    assert list(G.edges) == list(H.edges) and all(list(G[n]) == list(H[n]) for n in G)
    a, b = next(iter(G.edges))
    assert G[a][b] is G[b][a]  # one shared edge dict, as add_edges_from makes
    G.remove_edge(a, b)
    assert not G.has_edge(b, a) and G.number_of_edges() == H.number_of_edges() - 1


def test_pad_edits_return_new_graphs_and_leave_the_original() -> None:
    from maps.pads import pad_of, with_busy, without_busy, without_chargers

    city = CityMap("pads", (0.0, 0.0), (
        Building("A", box(0, 0, 10, 10), 20.0),
        Building("B", box(50, 0, 60, 10), 20.0, pad=Pad(charge_per_s=0.01)),
    ))
    G = build_network(city, width_m=1.0)
    busy = with_busy(G, "A", (5.0, 9.0))
    assert busy is not G and pad_of(busy, "A").busy == ((5.0, 9.0),)
    assert pad_of(G, "A") == Pad()
    twice = with_busy(busy, "A", (20.0, 30.0))
    assert pad_of(twice, "A").busy == ((5.0, 9.0), (20.0, 30.0))
    free = without_busy(twice, "A")
    assert free is not twice and pad_of(free, "A").busy == () and pad_of(twice, "A").busy
    bare = without_chargers(busy)
    assert not pad_of(bare, "A").charger and not pad_of(bare, "B").charger
    assert pad_of(bare, "B").charge_per_s == 0.01 and pad_of(bare, "A").busy == ((5.0, 9.0),)
    assert bare.graph["charging"] is False and "charging" not in busy.graph
    assert pad_of(busy, "B").charger


def test_obstacle_only_and_covered_roofs_are_no_nodes_but_block() -> None:

    city = CityMap("roofs", (0.0, 0.0), (
        Building("A", box(0, 0, 10, 10), 20.0),
        Building("B", box(100, 0, 110, 10), 20.0),
        Building("wall", box(50, -20, 55, 30), 40.0, obstacle_only=True),
        Building("podium", box(200, 0, 260, 60), 10.0),
        Building("inside", box(220, 20, 240, 40), 5.0),  # within the podium's volume
        Building("tower", box(200, 0, 230, 30), 50.0),  # on the podium's corner
    ))
    G = build_network(city, width_m=1.0)
    assert set(G.nodes) == {"A", "B", "podium", "tower"}
    assert not G.has_edge("A", "B")  # the obstacle-only wall blocks it
    p = Point(G.nodes["podium"]["x"], G.nodes["podium"]["y"])
    assert city.buildings[3].footprint.contains(p)
    assert not city.buildings[5].footprint.intersects(p)  # not under the tower
