"""The ``mixed`` back-end: hand cases with known optima, and random networks against ``exact``.

Hand cases use tests.helpers_graphs.PROFILE: 10 m/s, 0.1 % SoC per metre, stops cost 10 s and
0.02 SoC, reserve 0.1, charging 1 %/s below the 0.8 knee and half that above. The expected
arrival times are worked out by hand in each test's comment.
"""

from __future__ import annotations

import itertools
import math
import warnings

import networkx as nx
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maps.model import Pad
from planners.exact import ExactPlanner
from planners.levels import LevelSolver
from planners.milp import MilpPlanner
from planners.mixed import MixedPlanner
from planners.plan import Infeasible, Plan, Request
from planners.registry import make_planner
from planners.timeline import Schedule, path_data, timeline
from planners.verify import verify
from tests.helpers_graphs import PROFILE, line, network, random_network


def _plan(graph: nx.Graph, req: Request, **kw: object) -> Plan:
    res = MixedPlanner(graph, PROFILE, **kw).plan(req)  # type: ignore[arg-type]
    assert isinstance(res, Plan), res
    assert verify(res, graph, PROFILE, req) == []
    return res


def test_registered_and_direct_flight_needs_no_stop() -> None:
    g = line(500.0, "AB")
    planner = make_planner("mixed", g, PROFILE)
    assert planner.name == "mixed"
    res = planner.plan(Request("A", "B"))
    assert isinstance(res, Plan)
    assert res.stops == () and res.path == ("A", "B")
    assert res.arrive_s == pytest.approx(50.0)  # 500 m at 10 m/s
    assert res.soc_arrive == pytest.approx(0.5)


def test_two_stops_on_a_line() -> None:
    # A-B-C-D 800 m apart: each hop uses 0.8 SoC, so the drone must land at B and at C.
    g = line(800.0)
    res = _plan(g, Request("A", "D"))
    assert [s.node for s in res.stops] == ["B", "C"]
    # B: land with 0.18, charge to 0.92 (0.62 at CC = 62 s, 0.12 at CV = 24 s).
    # C: land with 0.10, charge to 0.90 (70 s + 20 s). Flight 240 s, stops 20 s.
    assert res.arrive_s == pytest.approx(240 + 20 + 86 + 90)
    assert res.arrive_s == pytest.approx(_milp(g, Request("A", "D")), rel=1e-6)


def test_two_small_charges_beat_filling_up_at_one() -> None:
    # A-B 800 m, B-C 450 m, C-D 450 m; B can reach D only on a full battery.
    g = network({"A": (0, 0, 0), "B": (800, 0, 0), "C": (1250, 0, 0), "D": (1700, 0, 0)},
                [("A", "B"), ("B", "C"), ("C", "D"), ("B", "D")])
    g.edges["B", "D"]["length"] = 900.0
    req = Request("A", "D")
    res = _plan(g, req)
    # Fill up at B only: 0.18 -> 1.0 = 62 s + 40 s, one stop: 170 + 10 + 102 = 282 s.
    data = path_data(g, PROFILE, ["A", "B", "C", "D"], 0.0)
    one = timeline(g, PROFILE, req, data, Schedule((1,), (1.0,), (0.0,)), planner="t")
    assert isinstance(one, Plan) and one.arrive_s == pytest.approx(282.0)
    # Charge a little twice: B 0.18 -> 0.57 (39 s), C 0.10 -> 0.55 (45 s): 170 + 20 + 84.
    assert [s.node for s in res.stops] == ["B", "C"]
    assert all(s.soc_depart <= PROFILE.cv_knee for s in res.stops)
    assert res.arrive_s == pytest.approx(274.0)


def test_lp_shifts_charge_to_the_faster_pad() -> None:
    # A-B 800, B-C 500, C-D 500 (B cannot reach D), B charges twice as fast as C. Just enough
    # at B (0.18 -> 0.62: 22 s) then C (0.10 -> 0.60: 50 s) is 72 s; the LP charges at B to
    # the knee (31 s) and only 0.28 -> 0.60 at C (32 s): 63 s. Flight 180 s, stops 20 s.
    fast = Pad(charge_per_s=0.02)
    g = line(0.0, "ABCD", pads={"B": fast})
    for (u, v), length in {("A", "B"): 800.0, ("B", "C"): 500.0, ("C", "D"): 500.0}.items():
        g.edges[u, v]["length"] = length
    req = Request("A", "D")
    res = _plan(g, req)
    assert [s.node for s in res.stops] == ["B", "C"]
    assert res.stops[0].soc_depart >= PROFILE.cv_knee - 1e-6  # charged more where it is fast
    assert 0 < res.stops[1].charge_s < 40.0  # ... and only a little at C
    assert res.arrive_s == pytest.approx(180 + 20 + 63, rel=1e-6)
    assert res.arrive_s == pytest.approx(_milp(g, req), rel=1e-6)


def test_busy_pad_forces_a_wait() -> None:
    # A-B 500, B-C 800, C-D 800. Unhindered: B lands at 60 s with 0.48, charges to 0.92 (32 s
    # CC + 24 s CV), lifts off at 116 s and lands at C at 206 s; C lands with 0.10 and charges
    # to 0.90 (70 s + 20 s): 210 s flight + 20 s stops + 56 s + 90 s = 376 s.
    # C is busy 190-260 s, so C's touchdown moves to 260 s: 54 s more at B (it cannot wait at
    # the source). The best use of them: charge B to full (16 s more) and wait 38 s; C then
    # lands with 0.18 and needs 62 s + 20 s, 8 s less: 376 + 54 - 8 = 422 s.
    g = line(0.0, "ABCD", pads={"C": Pad(busy=((190.0, 260.0),))})
    for (u, v), length in {("A", "B"): 500.0, ("B", "C"): 800.0, ("C", "D"): 800.0}.items():
        g.edges[u, v]["length"] = length
    req = Request("A", "D")
    free = _plan(_copy_without_busy(g), req)
    assert free.arrive_s == pytest.approx(376.0)
    res = _plan(g, req)
    assert [s.node for s in res.stops] == ["B", "C"]
    assert res.stops[1].arrive_s == pytest.approx(260.0, abs=1e-3)
    assert res.stops[0].soc_depart == pytest.approx(1.0, abs=1e-6)
    assert res.wait_s == pytest.approx(38.0, abs=1e-3)
    assert res.arrive_s == pytest.approx(422.0, abs=1e-3)
    assert res.arrive_s == pytest.approx(_milp(g, req), rel=1e-6)


def test_busy_pad_forces_a_detour() -> None:
    # A-B-C and A-E-C; B is on the shorter route but busy when the drone would land.
    g = network({"A": (0, 0, 0), "B": (800, 0, 0), "C": (1600, 0, 0),
                 "E": (800, 150, 0, Pad())},
                [("A", "B"), ("B", "C"), ("A", "E"), ("E", "C")])
    g.nodes["B"]["pad"] = Pad(busy=((85.0, 400.0),))
    req = Request("A", "C")
    res = _plan(g, req)
    assert "E" in res.path and [s.node for s in res.stops] == ["E"]
    assert res.arrive_s == pytest.approx(_milp(g, req), rel=1e-6)


def test_relocation_moves_the_stop_off_the_a_star_path() -> None:
    # S-P-T is the shortest route (1,400 m), but landing at P (0.38 left) needs 0.9 for P-T: 42 s
    # CC + 20 s CV. Q, off that route and next to neither hop's both ends, lands with 0.178 and
    # needs 0.703 for Q-T, all CC: 52.5 s. S-Q-T flies 5.3 m more: 203.0 s against 212 s.
    g = network({"S": (0, 0, 0), "P": (600, 0, 0), "T": (1400, 0, 0), "Q": (800, 60, 0)},
                [("S", "P"), ("P", "T"), ("S", "Q"), ("Q", "T")])
    req = Request("S", "T")
    fixed = _plan(g, req, candidates=1, relocate=0)
    assert [s.node for s in fixed.stops] == ["P"]
    assert fixed.arrive_s == pytest.approx(212.0)
    moved = _plan(g, req, candidates=1)
    assert [s.node for s in moved.stops] == ["Q"]
    assert moved.arrive_s == pytest.approx(_milp(g, req), rel=1e-6)
    assert moved.arrive_s == pytest.approx(203.05, abs=0.01)


def test_payload_makes_a_segment_infeasible() -> None:
    g = line(850.0, "AB")
    assert isinstance(MixedPlanner(g, PROFILE).plan(Request("A", "B")), Plan)
    res = MixedPlanner(g, PROFILE).plan(Request("A", "B", payload_kg=0.5))
    assert isinstance(res, Infeasible)
    assert "segment" in res.reason and "0.5 kg" in res.reason


def test_unknown_node_and_deadline_reasons() -> None:
    g = line(800.0)
    planner = MixedPlanner(g, PROFILE)
    res = planner.plan(Request("A", "Z"))
    assert isinstance(res, Infeasible) and "'Z'" in res.reason
    best = planner.plan(Request("A", "D"))
    assert isinstance(best, Plan)
    late = planner.plan(Request("A", "D", deadline_s=best.arrive_s - 1.0))
    assert isinstance(late, Infeasible)
    assert "deadline" in late.reason and f"{best.arrive_s:.1f}" in late.reason
    ok = planner.plan(Request("A", "D", deadline_s=best.arrive_s + 1.0))
    assert isinstance(ok, Plan) and ok.arrive_s == pytest.approx(best.arrive_s)


def test_lp_always_matches_the_dp_when_rates_are_uniform() -> None:
    g = line(800.0)
    req = Request("A", "D", soc=0.95)
    assert _plan(g, req, lp_always=True).arrive_s == pytest.approx(_plan(g, req).arrive_s,
                                                                   rel=1e-6)


def test_every_lp_solve_is_polished_the_first_and_the_warm_ones() -> None:
    """OSQP's polishing turns its approximate LP solution into the exact vertex; ``levels`` asks
    for it on every solve by the name the installed OSQP knows (``polishing`` from 1.0 on, where
    the old ``polish`` is deprecated and warns)."""
    levels = LevelSolver()
    g = line(800.0)
    planner = MixedPlanner(g, PROFILE, lp_always=True, levels=levels)
    polished = []
    for soc in (1.0, 1.0, 0.97):  # one compiled LP, solved cold, then warm
        with warnings.catch_warnings():
            warnings.simplefilter("error", DeprecationWarning)
            assert isinstance(planner.plan(Request("A", "D", soc=soc)), Plan)
        (lp,) = levels._lps.values()
        polished.append(lp.problem.solver_stats.extra_stats.info.status_polish)
    assert polished == [1, 1, 1]  # 1: polished; 0: not tried


@settings(max_examples=40)
@given(seed=st.integers(0, 10_000), n=st.integers(5, 10), payload=st.sampled_from([0.0, 0.3]),
       soc=st.sampled_from([1.0, 0.6]))
def test_mixed_verifies_and_is_never_better_than_exact(seed: int, n: int, payload: float,
                                                       soc: float) -> None:
    g = random_network(seed, n, side_m=1200.0)
    nodes = sorted(g.nodes)
    req = Request(nodes[0], nodes[-1], payload_kg=payload, soc=soc)
    mix = MixedPlanner(g, PROFILE).plan(req)
    ex = ExactPlanner(g, PROFILE).plan(req)
    if isinstance(mix, Plan):
        assert verify(mix, g, PROFILE, req) == []
        assert isinstance(ex, Plan), f"mixed found a plan where exact has none: {ex}"
        assert mix.arrive_s >= ex.arrive_s * (1 - 1e-6)
    else:
        assert mix.reason


def _milp(g: nx.Graph, req: Request) -> float:
    res = MilpPlanner(g, PROFILE).plan(req)
    assert isinstance(res, Plan), res
    assert verify(res, g, PROFILE, req) == []
    return res.arrive_s


def _copy_without_busy(g: nx.Graph) -> nx.Graph:
    h = g.copy()
    for v in h.nodes:
        h.nodes[v]["pad"] = Pad()
    return h


@settings(max_examples=30)
@given(seed=st.integers(0, 10_000), n=st.integers(20, 40), payload=st.sampled_from([0.0, 0.3]))
def test_candidate_paths_are_shortest_under_their_penalties(seed: int, n: int,
                                                            payload: float) -> None:
    # The first A* runs on the straight line, the penalised re-run on network distances to the
    # destination (one scipy Dijkstra): each candidate must still be a shortest path for the
    # weights it was searched with (the first candidate's edges penalised once for the second).
    g = random_network(seed, n, side_m=3000.0, edge_p=0.3)
    nodes = sorted(g.nodes)
    planner = MixedPlanner(g, PROFILE, candidates=2)
    for k in range(4):
        _check_candidates(g, planner, Request(nodes[k], nodes[-1 - k], payload_kg=payload))


def _check_candidates(g: nx.Graph, planner: MixedPlanner, req: Request) -> None:
    payload = req.payload_kg
    per_m = 0.001 * ((PROFILE.mass_kg + payload) / PROFILE.mass_kg) ** 1.5
    used: set[frozenset[str]] = set()

    def weight(u: str, v: str, d: dict[str, float]) -> float | None:
        # a segment can cost at most the battery above the reserve (from the source: the
        # request's SoC); a node flown over pays no landing
        cap = (req.soc if u == req.source else 1.0) - PROFILE.reserve
        if d["length"] * per_m > cap + 1e-12:
            return None
        return d["length"] * (1.0 + planner.penalty * (frozenset((u, v)) in used))

    paths = list(planner._paths(req))
    try:
        first = nx.shortest_path_length(g, req.source, req.destination, weight=weight)
    except nx.NetworkXNoPath:
        assert paths == []
        return
    assert 1 <= len(paths) <= 2
    for path in paths:
        best = nx.shortest_path_length(g, req.source, req.destination, weight=weight)
        got = sum(weight(u, v, g.edges[u, v]) or math.inf for u, v in itertools.pairwise(path))
        assert path[0] == req.source and path[-1] == req.destination
        assert got == pytest.approx(best, rel=1e-12)
        used.update(frozenset(e) for e in itertools.pairwise(path))
    assert sum(g.edges[e]["length"] for e in itertools.pairwise(paths[0])) == pytest.approx(first)


def test_a_segment_into_a_node_flown_over_may_use_the_whole_battery() -> None:
    """A->B->C with no stop: the first hop leaves less than a landing's SoC above the reserve,
    which is fine because B is flown over. (A bound that charged every hop a landing refused
    such routes; on the test bed, A->H at 11 % on a Tello EDU.)"""
    g = network({"A": (0, 0, 0), "B": (590, 0, 0), "C": (600, 0, 0)}, [("A", "B"), ("B", "C")])
    # 600 m at 0.1 %/m = 0.6 SoC; from 0.7 that ends at 0.1, the reserve; A->B alone leaves
    # 0.11, under the reserve plus a landing (0.12): fine, B is flown over.
    req = Request("A", "C", soc=0.7)
    res = _plan(g, req)
    assert res.path == ("A", "B", "C") and res.stops == ()
    assert res.arrive_s == pytest.approx(60.0)
    exact = ExactPlanner(g, PROFILE).plan(req)
    assert isinstance(exact, Plan) and exact.arrive_s == pytest.approx(res.arrive_s)


def test_near_the_reserve_mixed_solves_every_test_bed_request_exact_solves() -> None:
    from maps.load import load_map
    from maps.network import build_network
    from planners.energy import PROFILES

    prof = PROFILES["tello-edu"]
    g = build_network(load_map("testbed"), width_m=prof.width_m)
    mixed, exact = MixedPlanner(g, prof), ExactPlanner(g, prof)
    checked = 0
    for a, b in itertools.permutations(sorted(g.nodes), 2):
        for extra in (0.0005, 0.001, 0.002, 0.005, 0.01):
            req = Request(a, b, soc=prof.reserve + extra)
            want, got = exact.plan(req), mixed.plan(req)
            if isinstance(want, Plan):
                checked += 1
                assert isinstance(got, Plan), (req, got)
                assert got.arrive_s <= want.arrive_s * 1.01 + 1e-9, (req, got, want)
    assert checked > 50


def test_one_planner_of_each_back_end_plans_from_four_threads_at_once() -> None:
    # The LP of ``mixed`` is compiled once and re-solved with new parameters; two threads on
    # one problem at once would read each other's data. Four threads share one planner of each
    # back-end and start together; every plan must pass the checker and match a serial run.
    import threading
    from concurrent.futures import ThreadPoolExecutor

    g = random_network(11, 12, side_m=1500.0, busy_p=0.5)
    nodes = sorted(g.nodes)
    every = [Request(a, b, payload_kg=0.2 * (i % 3), soc=1.0 - 0.1 * (i % 4))
             for i, (a, b) in enumerate(itertools.permutations(nodes, 2))]
    for name, count in (("mixed", 96), ("exact", 96), ("paper", 96), ("milp", 12)):
        reqs = every[:count]
        serial = [make_planner(name, g, PROFILE).plan(r) for r in reqs]
        shared = make_planner(name, g, PROFILE)
        start = threading.Barrier(4)

        def work(part: int, planner: object = shared, reqs: list[Request] = reqs,
                 start: threading.Barrier = start) -> list[tuple[int, object]]:
            start.wait(timeout=60)
            return [(i, planner.plan(reqs[i]))  # type: ignore[attr-defined]
                    for i in range(part, len(reqs), 4)]

        with ThreadPoolExecutor(4) as pool:
            got = [x for chunk in pool.map(work, range(4)) for x in chunk]
        assert len(got) == len(reqs)
        lp_used = 0
        for i, res in got:
            want = serial[i]
            assert isinstance(res, Plan) == isinstance(want, Plan), (name, reqs[i], res, want)
            if isinstance(res, Plan) and isinstance(want, Plan):
                assert verify(res, g, PROFILE, reqs[i]) == [], (name, reqs[i])
                assert res.arrive_s == pytest.approx(want.arrive_s, rel=1e-6), (name, reqs[i])
                rates = {g.nodes[st.node]["pad"].charge_per_s for st in res.stops}
                lp_used += res.wait_s > 0 or len(rates) > 1  # plans whose levels the LP set
        assert sum(isinstance(w, Plan) for w in serial) > len(reqs) // 2
        if name == "mixed":
            assert lp_used >= 5  # the LP ran in the threads, not only the stop DP


@pytest.fixture(scope="module")
def small_cities() -> dict[int, nx.Graph]:
    """Two small seeded synthetic cities, built at the widest matrix drone's width."""
    from maps.network import build_network
    from maps.synth import synth_city

    out = {}
    for n in (60, 120):
        city = synth_city(n, seed=n)
        out[n] = build_network(city, width_m=2.0, max_range_m=city.max_range_m)
    return out


@pytest.mark.slow
def test_mixed_never_misses_a_delivery_exact_plans_across_the_matrix(
        small_cities: dict[int, nx.Graph]) -> None:
    # The matrix on small cities: three drone families, 0/10/30 % busy pads, starting SoC
    # 0.35-1, 2,160 seeded requests. Wherever exact has a plan, mixed has one too (its
    # candidate stage, or exact as the last resort, marked so); every plan passes the checker.
    from planners.matrix import DRONES, Cell, cell_requests

    total = fallbacks = 0
    for n, g0 in small_cities.items():
        for drone, (profile, payload) in DRONES.items():
            for busy in (0.0, 0.1, 0.3):
                cell = Cell(f"synth-{n}", g0, profile, busy, payload, requests=120,
                            seed=n + int(100 * busy))
                g, reqs = cell_requests(cell)
                mixed, exact = MixedPlanner(g, profile), ExactPlanner(g, profile)
                for r in reqs:
                    want, got = exact.plan(r), mixed.plan(r)
                    total += 1
                    if isinstance(got, Plan):
                        assert verify(got, g, profile, r) == [], (drone, busy, r)
                        assert got.planner == "mixed"
                        fallbacks += got.fallback == "exact"
                        # the optional plan-JSON field says which stage planned it
                        assert got.to_json().get("fallback") == got.fallback
                    if isinstance(want, Plan):
                        assert isinstance(got, Plan), (drone, busy, r, got)
                        assert got.arrive_s >= want.arrive_s * (1 - 1e-6) - 1e-6
    assert total == 2160
    assert fallbacks > 0  # the candidate stage alone misses some: the last resort is needed
