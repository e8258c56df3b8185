"""A fleet flying on ``sim`` reacts to a late drone: a drone in the air holds over its busy
destination (or diverts), a drone not yet departed plans its leg anew against the live
bookings, and an order goes to an idle drone that delivers it sooner.

The hold-or-divert decision is a pure function (``gcs.decide.busy_pad_choice``), tested here
on a hand-built network; the fleet runs are checked with the independent checker of
tests/fleet_checker.py (landed intervals as flown never over a pad's slots).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import networkx as nx
import pytest

from gcs.decide import busy_pad_choice, busy_until
from gcs.fleet_run import planning_drones, run_fleet
from gcs.flightlog import FlightLog, read_log
from maps import build_network, load_map, synth_geojson
from maps.model import Pad
from planners.energy import DEFAULT_PROFILE, DroneProfile, drain_rate, load_profile
from planners.fleet import plan_fleet
from planners.fleet_model import Drone, Order
from tests.fleet_checker import check_flown

# ------------------------------------------------------------------ the decision, directly


def _triangle(busy: tuple[tuple[float, float], ...], *, b_busy: bool = False,
              far_m: float = 60.0) -> nx.Graph:
    """Pad A (busy as given) joined to B (``far_m`` away) and C (500 m); ``b_busy``: B and C
    are taken too."""
    taken = ((0.0, 1e6),) if b_busy else ()
    g = nx.Graph()
    g.add_node("A", x=0.0, y=0.0, z=10.0, pad=Pad(busy=busy))
    g.add_node("B", x=far_m, y=0.0, z=10.0, pad=Pad(busy=taken))
    g.add_node("C", x=0.0, y=500.0, z=10.0, pad=Pad(charger=False, busy=taken))
    g.add_edge("A", "B", length=far_m)
    g.add_edge("A", "C", length=500.0)
    return g


@pytest.fixture(scope="module")
def prof() -> DroneProfile:
    return load_profile(DEFAULT_PROFILE)


def test_busy_until_runs_through_touching_windows() -> None:
    g = _triangle(((10.0, 20.0), (20.0, 30.0), (40.0, 50.0)))
    assert busy_until(g, "A", 12.0) == 30.0
    assert busy_until(g, "A", 35.0) == 35.0  # free then
    assert busy_until(g, "A", 45.0) == 50.0


def test_holding_is_chosen_when_the_hover_to_the_free_slot_is_affordable(
        prof: DroneProfile) -> None:
    g = _triangle(((0.0, 30.0),))
    c = busy_pad_choice(g, "A", t=10.0, soc=0.8, profile=prof, reserve=prof.reserve,
                        payload_kg=2.0, destination="A", max_hold_s=600.0)
    assert c.action == "hold" and c.until_s == 30.0 and c.to is None
    # priced as it flies: 20 s of hover with the parcel, then the landing
    want = 0.8 - 20.0 * drain_rate(prof, 2.0) - prof.stop_soc
    assert c.soc_after == pytest.approx(want)
    assert c.soc_after >= prof.reserve


def test_a_hover_below_the_reserve_diverts_to_a_free_pad_in_reach(prof: DroneProfile) -> None:
    g = _triangle(((0.0, 60.0),))
    soc = prof.reserve + prof.stop_soc + 0.2  # 60 s of hover would take ~0.5
    c = busy_pad_choice(g, "A", t=0.0, soc=soc, profile=prof, reserve=prof.reserve,
                        payload_kg=0.0, destination="A", max_hold_s=600.0)
    assert c.action == "divert" and c.to == "B"
    assert c.hold_soc < prof.reserve <= c.soc_after
    assert "below the reserve" in c.reason


def test_a_hold_longer_than_allowed_diverts_even_with_charge_to_spare(
        prof: DroneProfile) -> None:
    g = _triangle(((0.0, 100.0),))
    rich = dataclasses.replace(prof, drain_per_s=1e-5)  # hovering costs next to nothing
    c = busy_pad_choice(g, "A", t=0.0, soc=1.0, profile=rich, reserve=prof.reserve,
                        payload_kg=0.0, destination="A", max_hold_s=50.0)
    assert c.action == "divert" and c.hold_soc >= prof.reserve
    assert busy_pad_choice(g, "A", t=0.0, soc=1.0, profile=rich, reserve=prof.reserve,
                           payload_kg=0.0, destination="A",
                           max_hold_s=200.0).action == "hold"


def test_with_no_free_pad_in_reach_it_lands_and_says_so(prof: DroneProfile) -> None:
    g = _triangle(((0.0, 1e6),), b_busy=True)
    c = busy_pad_choice(g, "A", t=0.0, soc=0.9, profile=prof, reserve=prof.reserve,
                        payload_kg=0.0, destination="A", max_hold_s=600.0)
    assert c.action == "land" and c.to is None and "no free pad" in c.reason
    # out of reach: B and C too far for the SoC left
    g2 = _triangle(((0.0, 1e6),), far_m=3000.0)
    c2 = busy_pad_choice(g2, "A", t=0.0, soc=0.3, profile=prof, reserve=prof.reserve,
                         payload_kg=0.0, destination="A", max_hold_s=600.0)
    assert c2.action == "land"


# --------------------------------------------------------------------------- fleets on sim


@pytest.fixture(scope="module")
def graph(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """The seeded 40-building city of tests/test_fleet_run.py, one slot per pad."""
    path = tmp_path_factory.mktemp("fleetdyn") / "city.geojson"
    path.write_text(json.dumps(synth_geojson(40, seed=3)))
    c = load_map(str(path))
    p = load_profile(c.drone or DEFAULT_PROFILE)
    return build_network(c, width_m=p.width_m, max_range_m=c.max_range_m)


def _kinds(recs: list[dict[str, Any]], kind: str) -> list[dict[str, Any]]:
    return [r for r in recs if r["kind"] == kind]


def test_a_drone_in_the_air_holds_over_its_destination_until_the_late_drone_leaves(
        graph: Any, prof: DroneProfile, tmp_path: Path) -> None:
    """a stands on X charging for X -> Z; b flies Y -> X (one hop, no node between) to land
    as a leaves. Once b is in the air, a turns late by 15 s: b holds over X until a has
    left, then lands."""
    x = sorted(graph.nodes)[0]
    y, z = sorted(graph.neighbors(x), key=lambda n: (graph[x][n]["length"], n))[:2]
    drones = [Drone("a", prof, x, soc=0.2), Drone("b", prof, y)]
    orders = [Order("o0", x, z, 1.0, 2.0, line=1), Order("o1", y, x, 1.0, 2.0, line=2)]
    fp = plan_fleet(graph, planning_drones(drones), orders, strategy="greedy")
    legs = {a.drone: a.legs[-1] for a in fp.assignments}
    assert legs["b"].plan.path == (y, x)  # one hop: nowhere to replan on the way
    t_a = legs["a"].depart_s
    assert legs["b"].touchdown_s >= t_a - 1e-6 > legs["b"].depart_s  # b flies as a waits
    log = FlightLog(tmp_path / "fleet.jsonl")
    with log:
        res = run_fleet(graph, drones, fp, speedup=None, hold={"a": (t_a - 1.0, t_a + 15.0)},
                        fleet_log=log, flights=tmp_path / "flights", orders=orders)
    assert sorted(res.delivered) == ["o0", "o1"] and not res.aborted
    assert res.conflicts == []
    landed = [iv.to_json() for iv in res.flown.intervals]
    assert check_flown(landed, graph) == []
    a_off = next(iv["t1"] for iv in landed if iv["pad"] == x and iv["drone"] == "a")
    b_on = next(iv["t0"] for iv in landed if iv["pad"] == x and iv["drone"] == "b")
    assert a_off >= t_a + 15.0 - 1e-6 and b_on >= a_off
    b_run = next(d for d in res.drones if d.drone == "b")
    assert b_run.legs[0].depart_s < t_a - 1.0  # in the air when a turned late
    # the decision, in b's flight log and in the fleet log
    assert b_run.log is not None
    held = [r for r in _kinds(read_log(b_run.log), "busy_pad") if r["action"] == "hold"]
    assert held and held[0]["node"] == x and held[0]["until_s"] >= t_a + 15.0 - 1e-3
    assert held[0]["soc_after"] >= prof.reserve
    fleet = read_log(log.path)
    holds = [r for r in _kinds(fleet, "busy_pad") if r["drone"] == "b"]
    assert holds and holds[0]["action"] == "hold"
    assert any(r["change"] == "moved" and r["drone"] == "b" and "holds over" in r["why"]
               for r in _kinds(fleet, "reservation"))


def test_a_drone_not_yet_departed_plans_its_leg_anew_around_a_late_drone(
        graph: Any, prof: DroneProfile, tmp_path: Path) -> None:
    """b (on a pad without a charger, low SoC) must stop to charge on its way; the drone on
    that stop's pad is 200 s late. Before lifting off b plans the leg again against the live
    bookings: another charger, landing long before waiting its turn would."""
    y = sorted(graph.nodes)[0]
    g = graph.copy()
    g.nodes[y]["pad"] = dataclasses.replace(g.nodes[y]["pad"], charger=False)
    dist = nx.single_source_dijkstra_path_length(g, y, weight="length")
    d = sorted(dist, key=lambda n: (-dist[n], n))[0]
    alone = plan_fleet(g, planning_drones([Drone("b", prof, y, soc=0.4)]),
                       [Order("o1", y, d, 1.0, 0.0, line=1)], strategy="greedy")
    stops = alone.assignments[0].legs[-1].plan.stops
    assert len(stops) == 1
    s = stops[0].node
    w = next(n for n in sorted(g.neighbors(s), key=lambda n: (g[s][n]["length"], n))
             if n not in alone.assignments[0].legs[-1].plan.path)
    drones = [Drone("a", prof, s), Drone("b", prof, y, soc=0.4)]
    orders = [Order("o0", s, w, 1.0, 0.0, line=1), Order("o1", y, d, 1.0, 0.0, line=2)]
    fp = plan_fleet(g, planning_drones(drones), orders, strategy="greedy")
    b_plan = next(a for a in fp.assignments if a.drone == "b").legs[-1]
    assert [st.node for st in b_plan.plan.stops] == [s]  # planned through a's pad
    log = FlightLog(tmp_path / "fleet.jsonl")
    with log:
        res = run_fleet(g, drones, fp, speedup=None, hold={"a": 200.0}, fleet_log=log,
                        orders=orders)
    assert sorted(res.delivered) == ["o0", "o1"] and res.conflicts == []
    assert check_flown([iv.to_json() for iv in res.flown.intervals], g) == []
    assert "b" in res.replanned
    rec = [r for r in _kinds(read_log(log.path), "replan_before_lift_off")
           if r["drone"] == "b"]
    assert rec and rec[0]["chosen"] == "new" and s not in rec[0]["new_stops"]
    assert rec[0]["new_touchdown_s"] < rec[0]["wait_touchdown_s"] - 100.0
    b_leg = next(dr for dr in res.drones if dr.drone == "b").legs[0]
    assert b_leg.touchdown_s is not None and b_leg.touchdown_s < 200.0  # a still held then
    assert b_leg.waited_s == 0.0
    on_s = [iv for iv in res.flown.intervals if iv.pad == s and iv.drone == "b"]
    assert on_s == []  # b never landed on the late drone's pad


def test_a_late_drones_order_goes_to_an_idle_drone_that_delivers_it_sooner(
        graph: Any, prof: DroneProfile, tmp_path: Path) -> None:
    """a is planned for X -> Z (it stands nearest X) and is held until 300 s; c stands idle
    a little farther away: the order is given to c, which delivers it long before a could."""
    x = sorted(graph.nodes)[0]
    p, z, q = sorted(graph.neighbors(x), key=lambda n: (graph[x][n]["length"], n))[:3]
    drones = [Drone("a", prof, p), Drone("c", prof, q)]
    orders = [Order("o0", x, z, 1.0, 60.0, line=1)]
    fp = plan_fleet(graph, planning_drones(drones), orders, strategy="greedy")
    assert [a.drone for a in fp.assignments] == ["a"]
    planned_td = fp.assignments[0].legs[-1].touchdown_s
    log = FlightLog(tmp_path / "fleet.jsonl")
    with log:
        res = run_fleet(graph, drones, fp, speedup=None, hold={"a": 300.0}, fleet_log=log,
                        orders=orders)
    assert res.delivered == ["o0"] and not res.aborted and res.conflicts == []
    assert check_flown([iv.to_json() for iv in res.flown.intervals], graph) == []
    assert len(res.reassigned) == 1
    r = res.reassigned[0]
    assert (r["order"], r["from"], r["to"]) == ("o0", "a", "c")
    assert r["touchdown_s"] < r["instead_of_s"] - 200.0
    a_run, c_run = res.drones
    assert [g.outcome for g in a_run.legs] == ["reassigned", "reassigned"]
    c_last = c_run.legs[-1]
    assert c_last.order == "o0" and c_last.destination == z and c_last.outcome == "delivered"
    assert c_last.touchdown_s is not None and c_last.touchdown_s < planned_td + 30.0 < 300.0
    assert c_run.legs[0].depart_s >= 60.0 - 30.0  # not before the order needs it
    fleet = read_log(log.path)
    moved = _kinds(fleet, "reassigned")
    assert len(moved) == 1 and moved[0]["to"] == "c"
    changes = {(x["drone"], x["change"]) for x in _kinds(fleet, "reservation")}
    assert ("a", "cancelled") in changes and ("c", "booked") in changes
    s = res.summary()
    assert s["reassigned"] == res.reassigned and s["undelivered"] == []
    assert all(iv.pad != x for iv in res.flown.intervals if iv.drone == "a")
