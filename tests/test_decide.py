"""The runner's decisions (gcs.decide), called directly: no vehicle, no clock, no loop."""

from __future__ import annotations

import dataclasses
import functools

import pytest

from gcs.decide import (
    RunnerOptions,
    TurnBack,
    abort_landing,
    busy_at,
    conflicts,
    free_pad_near,
    measured_drain_factor,
    pass_tolerance,
    planning_profile,
    replan_profile,
    reserve_ahead,
    timeline,
    turn_back,
)
from maps.model import Pad
from planners.energy import PROFILES, drain_rate, flight_soc, flight_time
from planners.plan import Plan, Request, Stop
from tests.helpers_graphs import network

PROFILE = PROFILES["cbd-demo"]


def _plan(path: tuple[str, ...], stops: tuple[Stop, ...] = ()) -> Plan:
    return Plan(planner="x", source=path[0], destination=path[-1], depart_s=0.0, arrive_s=1.0,
                flight_s=1.0, charge_s=0.0, wait_s=0.0, path=path, stops=stops)


def test_planning_profile_scales_the_margin_with_the_payloads_drain() -> None:
    assert planning_profile(PROFILE, 0.0) is PROFILE
    assert planning_profile(PROFILE, 0.1).reserve == pytest.approx(PROFILE.reserve + 0.1)
    heavy = planning_profile(PROFILE, 0.1, payload_kg=20.0)
    scale = drain_rate(PROFILE, 20.0) / drain_rate(PROFILE, 0.0)
    assert scale > 1.0
    assert heavy.reserve == pytest.approx(PROFILE.reserve + 0.1 * scale)


def test_replan_profile_scales_every_cost_under_a_measured_headwind() -> None:
    calm = replan_profile(PROFILE, 0.1, 0.0, 1.01)
    assert calm == planning_profile(PROFILE, 0.1)
    windy = replan_profile(PROFILE, 0.1, 0.0, 1.4)
    k = 1.4 * 1.05
    assert windy.drain_per_s == pytest.approx(PROFILE.drain_per_s * k)
    assert windy.stop_soc == pytest.approx(PROFILE.stop_soc * k)
    assert windy.reserve == pytest.approx(PROFILE.reserve + 0.1 * k)
    assert measured_drain_factor(0.2, 0.0) == 1.0
    assert measured_drain_factor(0.1, 0.2) == 1.0  # never below the model
    assert measured_drain_factor(0.3, 0.2) == pytest.approx(1.5)


def test_pass_tolerance_is_bounded_by_half_a_hop_and_by_a_climb_into_the_node() -> None:
    g = network({"A": (0, 0, 10), "B": (100, 0, 10), "C": (100, 8, 10), "D": (200, 0, 40)})
    opts = RunnerOptions()
    lead = opts.pass_lead_s * PROFILE.speed_mps
    assert pass_tolerance(g, opts, PROFILE.speed_mps, "A", "B", "D") == pytest.approx(
        min(lead, 50.0))
    assert pass_tolerance(g, opts, PROFILE.speed_mps, "A", "B", "C") == pytest.approx(4.0)
    # climbing 30 m into D over 100 m: the shortcut may not sink more than 1 m over its roof
    assert pass_tolerance(g, opts, PROFILE.speed_mps, "B", "D", "B") == pytest.approx(
        max(1.0 * 100.0 / 30.0, opts.arrive_tolerance_m))
    fixed = dataclasses.replace(opts, pass_tolerance_m=7.5)
    assert pass_tolerance(g, fixed, PROFILE.speed_mps, "A", "B", "C") == 7.5


def test_the_timeline_prices_each_hop_and_takes_each_stop_from_the_plan() -> None:
    g = network({"A": (0, 0, 0), "B": (300, 0, 0), "C": (600, 0, 0)}, [("A", "B"), ("B", "C")])
    stop = Stop(node="B", arrive_s=30.0, soc_arrive=0.6, charge_s=100.0, soc_depart=0.9,
                wait_s=0.0, depart_s=130.0)
    req = Request("A", "C", payload_kg=5.0, soc=0.8)
    tl = timeline(g, _plan(("A", "B", "C"), (stop,)), req, PROFILE)
    assert tl.stop_at == {1: 0}
    assert tl.arrive_t[1] == pytest.approx(flight_time(PROFILE, 300.0))
    assert tl.arrive_soc[1] == pytest.approx(0.8 - flight_soc(PROFILE, 300.0, 5.0))
    assert (tl.depart_t[1], tl.depart_soc[1]) == (130.0, 0.9)
    assert tl.arrive_soc[2] == pytest.approx(0.9 - flight_soc(PROFILE, 300.0, 5.0))
    assert tl.next_stop_index(0, 1) == 0 and tl.next_stop_index(1, 1) == 1
    # A deficit carried past a node flown over is projected to the next landing
    assert reserve_ahead(tl, 1, planned=0.6, soc=0.6, stop_soc=0.05, drain_factor=1.0) is None
    j, ahead = reserve_ahead(tl, 0, planned=0.8, soc=0.7, stop_soc=0.05,
                             drain_factor=2.0) or (0, 0.0)
    assert j == 1 and ahead == pytest.approx(tl.arrive_soc[1] - 0.1 - 0.1)


def test_busy_windows_and_a_segment_gone_are_conflicts() -> None:
    busy = Pad(busy=((100.0, 200.0),))
    g = network({"A": (0, 0, 0), "B": (300, 0, 0, busy), "C": (600, 0, 0)},
                [("A", "B"), ("B", "C")])
    assert busy_at(g, "B", 150.0) and not busy_at(g, "B", 200.0) and not busy_at(g, "A", 150.0)
    stop = Stop(node="B", arrive_s=30.0, soc_arrive=0.6, charge_s=40.0, soc_depart=0.9,
                wait_s=0.0, depart_s=70.0)
    plan = _plan(("A", "B", "C"), (stop,))
    assert not conflicts(g, plan, 0, 0, shift=0.0)
    assert conflicts(g, plan, 0, 0, shift=40.0)  # late by 40 s: the stop meets the window
    assert not conflicts(g, plan, 0, 1, shift=40.0)  # that stop is behind
    g.remove_edge("B", "C")
    assert conflicts(g, plan, 0, 1, shift=0.0)


def test_turn_back_only_when_going_back_keeps_the_reserve() -> None:
    nominal = drain_rate(PROFILE, 0.0)
    kw = {"soc": 0.5, "planned": 0.6, "leg_soc0": 0.6}
    # a drain per metre far above nominal, 200 m flown, 800 m to go, 200 m back
    tb = turn_back(PROFILE, nominal, covered_m=200.0, left_m=800.0, back_m=200.0, **kw)
    assert isinstance(tb, TurnBack) and tb.projected < PROFILE.reserve
    # near the end of the leg going on is better
    assert turn_back(PROFILE, nominal, covered_m=800.0, left_m=10.0, back_m=800.0, **kw) is None


def test_free_pad_near_prefers_a_charger_then_the_destination_side() -> None:
    g = network({
        "N": (0, 0, 0), "busy": (50, 0, 0, Pad(busy=((0.0, 1e6),))),
        "plain": (0, 60, 0, Pad(charger=False)), "charger": (0, -60, 0, Pad(charger=True)),
        "far": (5000, 0, 0), "D": (0, 400, 0),
    }, [("N", "busy"), ("N", "plain"), ("N", "charger"), ("N", "far")])
    near = functools.partial(free_pad_near, g, "N", profile=PROFILE, reserve=PROFILE.reserve,
                             payload_kg=0.0, destination="D", t=10.0)
    assert near(soc=0.9) == "charger"
    g.nodes["charger"]["pad"] = Pad(charger=False)
    assert near(soc=0.9) == "plain"  # the nearer to D
    assert near(soc=PROFILE.reserve) is None


def test_abort_lands_at_the_nearest_reachable_target() -> None:
    targets = [("A", (0.0, 0.0, 2.0)), ("B", (100.0, 0.0, 2.0))]
    at = (70.0, 0.0, 2.0)
    land = functools.partial(abort_landing, targets, at, profile=PROFILE,
                             reserve=PROFILE.reserve, payload_kg=0.0)
    assert land(soc=0.9) == ("B", True)
    assert land(soc=PROFILE.reserve) == ("B", False)
