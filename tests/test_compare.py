"""``planners.compare`` and ``skyway compare``: structure, determinism, refusals, CLI errors."""

from __future__ import annotations

import json

import pytest

from gcs.cli import main
from planners.compare import CompareReport, compare, with_busy_windows
from tests.helpers_graphs import PROFILE, line, random_network


def _strip_times(report: CompareReport) -> dict[str, object]:
    out = report.to_json(outcomes=True)
    for s in out["backends"]:
        s.pop("median_ms")
        s.pop("p95_ms")
    return out


def test_report_structure_and_counts() -> None:
    g = random_network(3, 12, side_m=1500.0, busy_p=0.0)
    rep = compare(g, PROFILE, ["paper", "exact", "mixed", "milp"], requests=25, seed=7,
                  busy_fraction=0.3)
    assert rep.planners == ("paper", "exact", "mixed", "milp")
    assert rep.requests == 25 and len(rep.outcomes) == 25
    assert rep.busy_pads == round(0.3 * 12)
    by = {s.planner: s for s in rep.stats}
    for s in rep.stats:
        assert s.refused is None
        assert s.violations == 0 and s.errors == 0, s.notes
        assert s.solved + s.infeasible == 25
        assert s.median_ms is not None and s.p95_ms is not None and s.p95_ms >= s.median_ms
    # exact is the optimum: never a gap, never missing a request another back-end solved.
    assert by["exact"].missed == 0 and by["exact"].max_gap == pytest.approx(0.0, abs=1e-6)
    assert by["milp"].max_gap == pytest.approx(0.0, abs=1e-6)
    assert by["exact"].solved >= max(s.solved for s in rep.stats)
    for s in rep.stats:
        if s.solved:
            assert s.mean_gap is not None and s.max_gap is not None
            assert 0.0 <= s.mean_gap <= s.max_gap
    # The per-request trip times agree with the stats.
    exact_trips = [o.trip_s[1] for o in rep.outcomes if o.trip_s[1] is not None]
    assert len(exact_trips) == by["exact"].solved
    assert by["exact"].mean_trip_s == pytest.approx(sum(exact_trips) / len(exact_trips))
    assert by["exact"].solved > 10  # the comparison is about something
    doc = json.loads(json.dumps(rep.to_json()))
    assert [b["planner"] for b in doc["backends"]] == list(rep.planners)


def test_same_seed_same_result_other_seed_other_requests() -> None:
    g = random_network(5, 10, side_m=1500.0)
    a = compare(g, PROFILE, ["exact", "mixed"], requests=15, seed=11, busy_fraction=0.5)
    b = compare(g, PROFILE, ["exact", "mixed"], requests=15, seed=11, busy_fraction=0.5)
    c = compare(g, PROFILE, ["exact", "mixed"], requests=15, seed=12, busy_fraction=0.5)
    assert _strip_times(a) == _strip_times(b)
    assert [o.request for o in a.outcomes] != [o.request for o in c.outcomes]


def test_busy_windows_go_on_a_copy() -> None:
    import random

    g = line(100.0, "ABCDEFGHIJ")
    h, k = with_busy_windows(g, PROFILE, 0.5, random.Random(1), 100.0)
    assert k == 5
    assert sum(bool(h.nodes[v]["pad"].busy) for v in h) == 5
    assert all(not g.nodes[v]["pad"].busy for v in g)  # the caller's network is untouched
    for v in h:
        for t0, t1 in h.nodes[v]["pad"].busy:
            assert 0.0 <= t0 < t1


def test_milp_plans_a_large_graph_on_its_corridor() -> None:
    # Over 30 nodes milp no longer refuses: it solves the request's corridor.
    g = line(300.0, [f"n{k:02d}" for k in range(31)])  # type: ignore[arg-type]
    rep = compare(g, PROFILE, ["mixed", "milp"], requests=5, seed=0, busy_fraction=0.0)
    milp = rep.stats[1]
    assert milp.refused is None
    assert milp.solved == 5 and milp.violations == 0
    assert rep.stats[0].solved == 5


def test_unknown_planner_is_an_error() -> None:
    with pytest.raises(ValueError, match="'nope'"):
        compare(line(100.0), PROFILE, ["nope"], requests=1, seed=0, busy_fraction=0.0)


def test_cli_json_on_the_testbed(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["compare", "--map", "testbed", "--requests", "6", "--seed", "3",
                 "--planners", "paper,exact,mixed", "--json"])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["map"] == "testbed" and doc["requests"] == 6
    assert [b["planner"] for b in doc["backends"]] == ["paper", "exact", "mixed"]
    assert all(b["violations"] == 0 and b["errors"] == 0 for b in doc["backends"])


def test_cli_table_shows_milp_on_a_large_map(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["compare", "--requests", "3", "--planners", "mixed,milp"])
    assert code == 0
    out = capsys.readouterr().out
    assert "mixed" in out and "milp" in out and "refused" not in out


@pytest.mark.parametrize(("argv", "culprit"), [
    (["--planners", "paper,bogus"], "'bogus'"),
    (["--requests", "0"], "--requests"),
    (["--busy-fraction", "1.5"], "--busy-fraction"),
])
def test_cli_bad_input_exits_2(argv: list[str], culprit: str,
                               capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compare", "--map", "testbed", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert culprit in err and len(err.splitlines()) == 1


def test_every_back_end_delivers_in_place_when_source_is_destination() -> None:
    """A request from a rooftop to itself is a plan with no flight in every back-end."""
    from planners.plan import Plan, Request
    from planners.registry import backends, make_planner

    g = random_network(3, 12, side_m=1500.0, busy_p=0.0)
    node = sorted(g.nodes)[3]
    req = Request(node, node, soc=0.6, depart_s=40.0)
    for b in backends():
        out = make_planner(b.name, g, PROFILE).plan(req)
        assert isinstance(out, Plan), (b.name, out)
        assert out.path == (node,) and out.stops == (), b.name
        assert out.arrive_s == 40.0 and out.flight_s == 0.0, b.name
        assert out.soc_arrive == 0.6, b.name


def test_compare_matrix_json_has_every_cell_and_back_end(capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    code = main(["compare", "--matrix", "--map", "testbed", "--requests", "8", "--seed", "2",
                 "--planners", "exact,mixed,paper", "--busy", "0,0.3", "--soc-low", "0.4,1",
                 "--json"])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["map"] == "testbed" and doc["requests"] == 8
    cells = doc["cells"]
    assert len(cells) == 2 * 2 * 3
    assert {(c["busy_fraction"], c["soc_low"]) for c in cells} == {
        (0.0, 0.4), (0.0, 1.0), (0.3, 0.4), (0.3, 1.0)}
    for c in cells:
        assert c["requests"] == 8 and c["violations"] == 0
        assert c["median_ms"] <= c["p95_ms"] <= c["max_ms"]
        if c["planner"] in ("exact", "mixed"):  # mixed falls back on exact: never a miss
            assert c["misses"] == 0
        if c["planner"] == "exact":
            assert c["max_gap"] == pytest.approx(0.0, abs=1e-9)


def test_compare_matrix_runs_milp_on_a_large_map(capsys: pytest.CaptureFixture[str]
                                                   ) -> None:
    assert main(["compare", "--matrix", "--requests", "2", "--planners", "mixed,milp",
                 "--busy", "0", "--soc-low", "1"]) == 0
    out = capsys.readouterr().out
    assert "mixed" in out and "milp" in out and "refused this map" not in out


@pytest.mark.parametrize(("argv", "culprit"), [
    (["--busy", "0,1.5"], "--busy"),
    (["--busy", "half"], "--busy"),
    (["--soc-low", "0"], "--soc-low"),
    (["--max-payload", "-1"], "--max-payload"),
])
def test_compare_matrix_bad_input_exits_2_naming_the_option(
        argv: list[str], culprit: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compare", "--matrix", "--map", "testbed", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert culprit in err and len(err.splitlines()) == 1
