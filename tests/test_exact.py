"""The ``exact`` back-end: hand cases, infeasible reasons, and properties on random networks
(its plans verify, it is never later than ``paper``, and it matches a brute-force enumeration
on tiny networks)."""

from __future__ import annotations

import itertools
import math
import random
from dataclasses import replace

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maps.model import Pad
from planners.energy import DroneProfile
from planners.exact import ExactPlanner
from planners.paper import PaperPlanner
from planners.plan import Infeasible, Plan, PlanResult, Request
from planners.registry import make_planner
from planners.verify import verify
from tests.helpers_graphs import PROFILE, Node, line, network, random_network


def solve(g: nx.Graph, req: Request, profile: DroneProfile = PROFILE) -> Plan:
    out = ExactPlanner(g, profile).plan(req)
    assert isinstance(out, Plan), out
    assert verify(out, g, profile, req) == []
    return out


def test_registered() -> None:
    planner = make_planner("exact", line(100.0), PROFILE)
    assert planner.name == "exact"


def test_direct_destination_needs_no_stop() -> None:
    g = line(300.0, all_pairs=True)  # A-D is 900 m: 90 s, 0.9 SoC; reserve 0.1 is exactly met
    plan = solve(g, Request("A", "D"))
    assert plan.stops == ()
    assert plan.path == ("A", "D")
    assert plan.arrive_s == pytest.approx(90.0)


def test_two_stops_on_a_line() -> None:
    plan = solve(line(800.0), Request("A", "D"))
    assert [s.node for s in plan.stops] == ["B", "C"]
    # Hand optimum (see tests/test_verify.py): charge B to 0.92 (86 s), C to 0.9 (90 s).
    assert plan.arrive_s == pytest.approx(436.0)
    assert [s.soc_depart for s in plan.stops] == pytest.approx([0.92, 0.90])


def test_busy_pad_forces_a_detour() -> None:
    # From A (no waiting at the source) the direct pad B is busy at touchdown (90 s); B2 is a
    # little off the line and free, so the drone detours through it.
    nodes: dict[str, Node] = {
        "A": (0.0, 0.0, 0.0), "B": (800.0, 0.0, 0.0, Pad(busy=((60.0, 400.0),))),
        "B2": (780.0, 120.0, 0.0), "D": (1600.0, 0.0, 0.0),
    }
    g = network(nodes, [("A", "B"), ("A", "B2"), ("B", "D"), ("B2", "D")])
    plan = solve(g, Request("A", "D"))
    assert [s.node for s in plan.stops] == ["B2"]
    free = network({**nodes, "B": (800.0, 0.0, 0.0)},
                   [("A", "B"), ("A", "B2"), ("B", "D"), ("B2", "D")])
    assert solve(free, Request("A", "D")).arrive_s < plan.arrive_s


def test_busy_pad_forces_a_wait() -> None:
    # On the line, C is busy from 200 s to 320 s. From B the drone cannot reach C before the
    # window, so it charges longer at B (the waiting spent charging) and lands at C at 320 s.
    g = line(800.0, pads={"C": Pad(busy=((200.0, 320.0),))})
    plan = solve(g, Request("A", "D"))
    b, c = plan.stops
    assert c.node == "C" and c.arrive_s == pytest.approx(320.0)
    assert b.depart_s == pytest.approx(320.0 - 90.0)
    free = solve(line(800.0), Request("A", "D"))
    assert plan.arrive_s > free.arrive_s
    # With the extra time at B spent charging, less charging is needed at C.
    assert b.soc_depart > free.stops[0].soc_depart


def test_cc_cv_two_small_charges_beat_one_big_one() -> None:
    # Knee at 0.6 and CV at a tenth of the rate: topping up at B to reach D directly
    # (0.15 -> 0.9) costs 0.45 s-units in CC and 0.3 in CV (3.45 / rate); charging a little at
    # B and a little at C stays in CC (0.35 + 0.4) / rate plus one more stop.
    prof = replace(PROFILE, cv_knee=0.6, cv_slow=0.1, stop_soc=0.0, stop_s=1.0)
    g = line(400.0, all_pairs=True)
    req = Request("A", "D", soc=0.55)
    plan = solve(g, req, prof)
    assert [s.node for s in plan.stops] == ["B", "C"]
    one_stop = 0.15 / 0.01 + 0.3 / 0.001  # B from 0.15 to 0.9 (above the knee at 0.6)
    assert plan.charge_s == pytest.approx((0.35 + 0.4) / 0.01)
    assert plan.charge_s < one_stop
    paper = PaperPlanner(g, prof).plan(req)
    assert isinstance(paper, Plan)
    assert len(paper.stops) == 1 and plan.arrive_s < paper.arrive_s


def test_payload_makes_a_segment_infeasible() -> None:
    g = line(800.0, "AB")
    assert isinstance(ExactPlanner(g, PROFILE).plan(Request("A", "B")), Plan)
    out = ExactPlanner(g, PROFILE).plan(Request("A", "B", payload_kg=0.5))
    assert isinstance(out, Infeasible)
    assert "payload 0.5 kg too heavy" in out.reason and "'A'-'B'" in out.reason


def test_segment_too_long_says_by_how_much() -> None:
    g = line(1000.0, "ABC")
    out = ExactPlanner(g, PROFILE).plan(Request("A", "C"))
    assert isinstance(out, Infeasible)
    assert "1000.0 m" in out.reason and "short" in out.reason


def test_unknown_node_is_named() -> None:
    out = ExactPlanner(line(100.0), PROFILE).plan(Request("A", "nowhere"))
    assert isinstance(out, Infeasible)
    assert "'nowhere'" in out.reason and "destination" in out.reason


def test_disconnected_means_no_fly_zones() -> None:
    g = network({"A": (0, 0, 0), "B": (100, 0, 0), "C": (200, 0, 0)}, [("A", "B")])
    out = ExactPlanner(g, PROFILE).plan(Request("A", "C"))
    assert isinstance(out, Infeasible)
    assert "no path avoids the no-fly zones" in out.reason


def test_deadline_reports_the_best_arrival() -> None:
    out = ExactPlanner(line(800.0), PROFILE).plan(Request("A", "D", deadline_s=400.0))
    assert isinstance(out, Infeasible)
    assert "436.0" in out.reason
    assert isinstance(ExactPlanner(line(800.0), PROFILE).plan(
        Request("A", "D", deadline_s=436.5)), Plan)


def test_source_equals_destination() -> None:
    plan = solve(line(100.0), Request("B", "B", depart_s=7.0))
    assert plan.path == ("B",) and plan.arrive_s == 7.0


def test_no_charger_pad_can_only_wait() -> None:
    g = line(800.0, pads={"B": Pad(charger=False)})
    out = ExactPlanner(g, PROFILE).plan(Request("A", "D"))
    assert isinstance(out, Infeasible)  # B cannot charge, and C is out of reach without it


# -- properties ---------------------------------------------------------------------------------


def brute_force(g: nx.Graph, prof: DroneProfile, req: Request, *, max_stops: int = 2,
                grid: int = 20) -> float:
    """Earliest arrival over stop sequences, shortest paths and a grid of charge levels.

    Written from docs/plans.md directly: at each stop charge to a level on the grid (or not at
    all), then, if the next pad is busy at touchdown, wait here until touchdown falls at the
    window's end. Every plan it builds is valid, so exact must be no later.
    """
    mass = prof.mass_kg
    drain = prof.drain_per_s * ((mass + req.payload_kg) / mass) ** 1.5
    dist = dict(nx.all_pairs_dijkstra_path_length(g, weight="length"))

    def t_empty(s: float, rate: float) -> float:
        k = prof.cv_knee
        return s / rate if s <= k else k / rate + (s - k) / (rate * prof.cv_slow)

    def pad(n: str) -> Pad:
        got = g.nodes[n]["pad"]
        return got if isinstance(got, Pad) else Pad()

    def free_at(n: str, a: float, d: float) -> bool:
        return all(not (a < w1 and d > w0) for w0, w1 in pad(n).busy if w1 > w0)

    def next_free(n: str, t: float) -> float:
        for w0, w1 in sorted(pad(n).busy):
            if w0 < t < w1:
                return w1
        return t

    best = math.inf
    others = [n for n in g.nodes if n != req.destination]
    levels = [k / grid for k in range(grid + 1)]
    for count in range(max_stops + 1):
        for seq in itertools.product(others, repeat=count):
            route = [req.source, *seq, req.destination]
            if any(a == b or b not in dist[a] for a, b in itertools.pairwise(route)):
                continue

            def go(k: int, t: float, soc: float, landed: float | None, route: list[str] = route
                   ) -> float:
                """Best arrival from route[k], lifting off at t with soc (landed since)."""
                here, there = route[k], route[k + 1]
                d = dist[here][there]
                soc_next = soc - d / prof.speed_mps * drain
                if k + 1 == len(route) - 1:
                    return t + d / prof.speed_mps if soc_next >= prof.reserve - 1e-9 else math.inf
                touch = t + d / prof.speed_mps + prof.stop_s
                free = next_free(there, touch)
                if free > touch:  # wait here (landed) for the next pad to be free
                    if landed is None or not free_at(here, landed, t + free - touch):
                        return math.inf
                    t, touch = t + free - touch, free
                s_in = soc_next - prof.stop_soc
                if s_in < prof.reserve - 1e-9:
                    return math.inf
                p = pad(there)
                rate = prof.charge_per_s if p.charge_per_s is None else p.charge_per_s
                out = math.inf
                for lev in [s_in] + ([x for x in levels if x > s_in] if p.charger else []):
                    dep = touch + (t_empty(lev, rate) - t_empty(s_in, rate) if lev > s_in else 0)
                    if free_at(there, touch, dep):
                        out = min(out, go(k + 1, dep, lev, touch))
                return out

            best = min(best, go(0, req.depart_s, req.soc, None))
    return best


requests = st.tuples(
    st.integers(0, 10_000), st.integers(4, 6), st.integers(0, 5), st.integers(0, 5),
    st.sampled_from([0.0, 0.0, 0.2, 0.5]), st.sampled_from([1.0, 1.0, 0.8, 0.5]),
    st.sampled_from([0.0, 0.0, 40.0, 150.0]),
)


def _case(args: tuple[int, int, int, int, float, float, float]) -> tuple[nx.Graph, Request]:
    seed, n, i, j, payload, soc, depart = args
    g = random_network(seed, n, side_m=1300.0, busy_p=0.5, edge_p=0.9)
    ids = list(g.nodes)
    src = ids[i % n]
    dst = ids[(i + 1 + j % (n - 1)) % n]  # never the source
    return g, Request(src, dst, payload_kg=payload, soc=soc, depart_s=depart)


def _check(g: nx.Graph, req: Request, out: PlanResult) -> None:
    if isinstance(out, Plan):
        assert verify(out, g, PROFILE, req) == []
    else:
        assert out.reason


@settings(max_examples=250)
@given(requests)
def test_exact_plans_verify_and_beat_paper(args: tuple[int, int, int, int, float, float, float]
                                           ) -> None:
    g, req = _case(args)
    exact = ExactPlanner(g, PROFILE).plan(req)
    paper = PaperPlanner(g, PROFILE).plan(req)
    _check(g, req, exact)
    _check(g, req, paper)
    if isinstance(paper, Plan):
        assert isinstance(exact, Plan)
        assert exact.arrive_s <= paper.arrive_s + 1e-6 * max(1.0, paper.arrive_s)


@settings(max_examples=250)
@given(requests)
def test_exact_matches_brute_force(args: tuple[int, int, int, int, float, float, float]) -> None:
    g, req = _case(args)
    exact = ExactPlanner(g, PROFILE).plan(req)
    brute = brute_force(g, PROFILE, req)
    if math.isfinite(brute):
        assert isinstance(exact, Plan), exact
        assert exact.arrive_s <= brute + 1e-6 * max(1.0, brute)
    if isinstance(exact, Plan):
        assert verify(exact, g, PROFILE, req) == []


def test_brute_force_is_not_vacuous() -> None:
    # The enumerator finds the hand optimum of the two-stop line (its grid holds 0.9 and the
    # 0.92 of B is reached with 0.95 instead: a little later), and nothing on a broken one.
    brute = brute_force(line(800.0), PROFILE, Request("A", "D"))
    assert 436.0 <= brute <= 436.0 + 20.0
    assert brute_force(line(1000.0, "ABC"), PROFILE, Request("A", "C")) == math.inf


@pytest.mark.parametrize("upper_bound", [True, False])
def test_incumbent_does_not_change_the_optimum(upper_bound: bool) -> None:
    g = random_network(7, 12, side_m=3000.0, busy_p=0.4)
    ids = list(g.nodes)
    a = ExactPlanner(g, PROFILE, upper_bound=upper_bound).plan(Request(ids[0], ids[-1]))
    b = ExactPlanner(g, PROFILE, upper_bound=not upper_bound).plan(Request(ids[0], ids[-1]))
    assert type(a) is type(b)
    if isinstance(a, Plan) and isinstance(b, Plan):
        assert a.arrive_s == pytest.approx(b.arrive_s, rel=1e-9)


@settings(max_examples=50)
@given(st.integers(0, 10_000), st.integers(5, 9), st.integers(0, 8), st.integers(0, 8),
       st.sampled_from([0.5, 0.8]), st.sampled_from([0.0, 0.05]), st.sampled_from([0.0, 0.4]))
def test_heuristic_is_admissible(seed: int, n: int, i: int, j: int, knee: float,
                                 stop_soc: float, busy_p: float) -> None:
    # A* with the heuristic finds what uniform-cost search (the same search with h = 0) finds.
    prof = replace(PROFILE, cv_knee=knee, stop_soc=stop_soc)
    g = random_network(seed, n, side_m=2200.0, busy_p=busy_p)
    ids = list(g.nodes)
    req = Request(ids[i % n], ids[(i + 1 + j % (n - 1)) % n])  # never the source
    planner = ExactPlanner(g, prof)
    got = planner._search(req, planner.idx.index[req.source], planner.idx.index[req.destination],
                          weight=0.0, bound=math.inf)
    assert not isinstance(got, Infeasible)
    out = planner.plan(req)
    if isinstance(out, Plan):
        assert out.arrive_s == pytest.approx(got[0], rel=1e-9)
    else:
        assert got[1] is None


def test_synthetic_city_plans_verify() -> None:
    from maps.network import build_network
    from maps.synth import synth_city
    from planners.energy import PROFILES

    prof = PROFILES["cbd-demo"]
    city = synth_city(400, seed=3)
    g = build_network(city, width_m=prof.width_m, max_range_m=500.0)
    ids = sorted(g.nodes)
    rng = random.Random(5)
    exact, paper = ExactPlanner(g, prof), PaperPlanner(g, prof)
    stops = 0
    for _ in range(25):
        req = Request(rng.choice(ids), rng.choice(ids), payload_kg=rng.choice([0.0, 15.0]),
                      soc=rng.choice([1.0, 0.4]))
        a, b = exact.plan(req), paper.plan(req)
        for out in (a, b):
            if isinstance(out, Plan):
                assert verify(out, g, prof, req) == []
            else:
                assert out.reason
        if isinstance(b, Plan):
            assert isinstance(a, Plan) and a.arrive_s <= b.arrive_s * (1 + 1e-9)
        stops += isinstance(a, Plan) and bool(a.stops)
    assert stops >= 3


# -- the bounded searches (trial bounds, subnetworks, network-distance heuristic) ----------------

@settings(max_examples=60)
@given(st.integers(0, 10_000), st.integers(8, 18), st.integers(0, 17), st.integers(0, 17),
       st.sampled_from([0.0, 0.3]), st.sampled_from([1.0, 0.6]), st.sampled_from([0.0, 0.5]))
def test_trial_bounds_and_subnetworks_keep_the_optimum(
    seed: int, n: int, i: int, j: int, payload: float, soc: float, busy_p: float,
) -> None:
    # Three routes to the optimum: trial bounds on subnetworks (the default), the incumbents on
    # the full tables, and no bound at all. They must agree, and the default's plan verifies.
    g = random_network(seed, n, side_m=3500.0, busy_p=busy_p)
    ids = list(g.nodes)
    req = Request(ids[i % n], ids[(i + 1 + j % (n - 1)) % n], payload_kg=payload, soc=soc)
    outs = [ExactPlanner(g, PROFILE, **kw).plan(req) for kw in
            ({}, {"trials": (), "subnetwork": 0.0}, {"upper_bound": False})]
    assert len({type(o) for o in outs}) == 1, outs
    if isinstance(outs[0], Plan):
        assert verify(outs[0], g, PROFILE, req) == []
        for other in outs[1:]:
            assert isinstance(other, Plan)
            assert outs[0].arrive_s == pytest.approx(other.arrive_s, rel=1e-9)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_subnetwork_tables_are_the_induced_subgraphs(seed: int) -> None:
    from planners.search import network_index

    g = random_network(seed, 16, side_m=3000.0)
    idx = network_index(g, PROFILE)
    rng = random.Random(seed)
    keep = np.array([rng.random() < 0.6 for _ in idx.ids])
    kept = [k for k in range(len(keep)) if keep[k]]
    sub = g.subgraph([idx.ids[k] for k in kept])
    reach, distances = idx.reach_within(keep)
    for k in kept:
        want = nx.single_source_dijkstra_path_length(sub, idx.ids[k], weight="length")
        table = reach(k)
        got = {idx.ids[int(v)]: float(d) for v, d in zip(table.nodes, table.dist, strict=True)}
        near = {v: d for v, d in want.items() if v != idx.ids[k] and d <= idx.range_m}
        assert got.keys() == near.keys()
        for v, d in near.items():
            assert got[v] == pytest.approx(d, rel=1e-12)
            path = table.path_to(idx.index[v])
            assert all(keep[p] for p in path)
            assert sum(g.edges[idx.ids[a], idx.ids[b]]["length"]
                       for a, b in itertools.pairwise(path)) == pytest.approx(d, rel=1e-12)
        every = distances(k)
        for v in idx.ids:
            assert every[idx.index[v]] == pytest.approx(want.get(v, math.inf), rel=1e-12)
    full = nx.single_source_dijkstra_path_length(g, idx.ids[0], weight="length")
    assert idx.distances_from(0).tolist() == pytest.approx([full[v] for v in idx.ids], rel=1e-12)
    with pytest.raises(ValueError, match="outside the subnetwork"):
        reach(next(k for k in range(len(keep)) if not keep[k]))


def test_synthetic_city_trials_use_small_subnetworks() -> None:
    from maps.network import build_network
    from maps.synth import synth_city
    from planners.energy import PROFILES

    prof = PROFILES["cbd-demo"]
    city = synth_city(400, seed=3)
    g = build_network(city, width_m=prof.width_m, max_range_m=500.0)
    ids = sorted(g.nodes)
    rng = random.Random(11)
    fast, slow = ExactPlanner(g, prof), ExactPlanner(g, prof, trials=(), subnetwork=0.0)
    small = 0
    for _ in range(20):
        a_id, b_id = rng.sample(ids, 2)
        req = Request(a_id, b_id, payload_kg=rng.choice([0.0, 10.0]))
        a, b = fast.plan(req), slow.plan(req)
        assert type(a) is type(b)
        if isinstance(a, Plan) and isinstance(b, Plan):
            assert verify(a, g, prof, req) == []
            assert a.arrive_s == pytest.approx(b.arrive_s, rel=1e-9)
            src, dst = fast.idx.index[req.source], fast.idx.index[req.destination]
            reach, _ = fast._reach_for(req, src, dst, a.arrive_s * 1.03)
            small += reach != fast.idx.reach  # a subnetwork, not the full tables
    assert small >= 10


def test_h_stays_admissible_when_many_more_stops_than_the_minimum_pay() -> None:
    # CV charging ten times slower than CC and cheap landings: the fastest plan charges only in
    # CC (0.1 -> 0.5 at each stop), so it lands 7 times where 3 full batteries would do. The
    # search's bound must consider that many landings; when it tried only the fewest + 2, it
    # overestimated, pruned this plan and returned one a second later (worse than mixed's).
    prof = DroneProfile(name="slow-cv", speed_mps=10.0, mass_kg=1.0, width_m=0.5,
                        drain_per_s=0.01, stop_s=1.0, stop_soc=0.0, reserve=0.1,
                        charge_per_s=0.01, cv_knee=0.5, cv_slow=0.1)
    names = [f"p{i:02d}" for i in range(21)]
    g = line(150.0, names)  # 3,000 m: 300 s of flight, 2.1 SoC to charge, at best 210 s in CC
    req = Request(names[0], names[-1])
    ex = ExactPlanner(g, prof).plan(req)
    mixed = make_planner("mixed", g, prof).plan(req)
    assert isinstance(ex, Plan) and isinstance(mixed, Plan)
    assert verify(ex, g, prof, req) == []
    assert ex.arrive_s == pytest.approx(300.0 + 210.0 + len(ex.stops) * 1.0)
    assert ex.arrive_s == pytest.approx(517.0)
    assert ex.arrive_s <= mixed.arrive_s + 1e-6
