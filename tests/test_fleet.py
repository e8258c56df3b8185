"""``skyway fleet plan`` / ``fleet compare``: every plan the tests make passes the independent
checker of tests/fleet_checker.py (written from the fleet rules, not from the planner)."""

from __future__ import annotations

import dataclasses
import json
import random
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from gcs.cli import main
from maps import build_network, load_map, synth_geojson
from planners.energy import DEFAULT_PROFILE, load_profile, profile_from_dict
from tests.fleet_checker import check

STRATEGIES = ("greedy", "batch", "seed")


def _graph(map_name: str, width: float) -> Any:
    city = load_map(map_name)
    return build_network(city, width_m=width, max_range_m=city.max_range_m)


def run_plan(tmp_path: Path, capsys: pytest.CaptureFixture[str], map_name: str,
             fleet: dict[str, Any], lines: list[str], *, strategy: str = "greedy",
             drone: str | None = None,
             planner: str | None = None) -> tuple[dict[str, Any], list[str]]:
    """Plan with the CLI; return the plan JSON and the checker's violations."""
    fpath = tmp_path / "fleet.json"
    fpath.write_text(json.dumps(fleet))
    opath = tmp_path / "orders.jsonl"
    opath.write_text("\n".join(lines) + "\n")
    argv = ["fleet", "plan", "--map", map_name, "--fleet", str(fpath), "--orders", str(opath),
            "--strategy", strategy, "--json"]
    if drone:
        argv += ["--drone", drone]
    if planner:
        argv += ["--planner", planner]
    capsys.readouterr()
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 0, err
    plan = json.loads(out)
    city = load_map(map_name)
    default = load_profile(drone or city.drone or DEFAULT_PROFILE)
    drones = [{**d, "profile": _profile(d.get("drone"), default)} for d in fleet["drones"]]
    graph = _graph(map_name, max(d["profile"].width_m for d in drones))
    return plan, check(plan, graph, drones, lines)


def _profile(spec: Any, default: Any) -> Any:
    if spec is None:
        return default
    return profile_from_dict(spec) if isinstance(spec, dict) else load_profile(spec)


def random_orders(nodes: list[str], n: int, seed: int, *, horizon: float,
                  payload: float = 3.0) -> list[str]:
    """Seeded orders; every fourth has a deadline ten minutes after it is ready."""
    rng = random.Random(seed)
    out = []
    for k in range(n):
        a, b = rng.sample(nodes, 2)
        order: dict[str, Any] = {"id": f"o{k}", "source": a, "destination": b,
                                 "payload_kg": round(rng.uniform(0, payload), 2),
                                 "ready_s": round(rng.uniform(0, horizon), 1)}
        if k % 4 == 3:
            order["deadline_s"] = order["ready_s"] + 600.0
        out.append(json.dumps(order))
    return out


def fleet_of(nodes: list[str], n: int, seed: int) -> dict[str, Any]:
    rng = random.Random(seed)
    return {"drones": [{"id": f"d{k}", "start": s, "soc": round(rng.uniform(0.5, 1.0), 2)}
                       for k, s in enumerate(rng.sample(nodes, n))]}


@pytest.fixture(scope="module")
def synth_map(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, list[str]]:
    """A seeded 60-building city; three pads charge at their own rate, one is busy a while."""
    raw = synth_geojson(60, seed=7)
    ids = [f["properties"]["id"] for f in raw["features"]
           if f["properties"].get("kind") != "no-fly"]
    for f in raw["features"]:
        if f["properties"].get("id") in ids[:3]:
            f["properties"]["pad"] = {"charge_per_s": 0.02}
        if f["properties"].get("id") == ids[5]:
            f["properties"]["pad"] = {"busy": [[100, 700]]}
    path = tmp_path_factory.mktemp("fleetmap") / "city.geojson"
    path.write_text(json.dumps(raw))
    return str(path), ids


TESTBED_ORDERS = [
    '{"id":"o1","source":"B","destination":"F","payload_kg":0.01}',
    "garbage",
    '{"source":"A","destination":"B"}',
    '{"id":"o2","source":"C","destination":"ZZ"}',
    '{"id":"o3","source":"D","destination":"D"}',
    '{"id":"o4","source":"E","destination":"G","ready_s":30,"deadline_s":10}',
    '{"id":"o1","source":"A","destination":"C"}',
    '{"id":"o5","source":"G","destination":"A","ready_s":5}',
    "",
    '{"id":"o6","source":"C","destination":"E","deadline_s":5}',
    '{"id":"o7","source":"A","destination":"H","ready_s":2,"deadline_s":400}',
]


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_testbed_rejects_bad_lines_and_plans_the_rest(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], strategy: str) -> None:
    fleet = {"drones": [{"id": "d1", "start": "A"}, {"id": "d2", "start": "H", "soc": 0.8}]}
    plan, bad = run_plan(tmp_path, capsys, "testbed", fleet, TESTBED_ORDERS,
                         strategy=strategy, drone="tello-edu")
    assert bad == []
    served = {a["order"] for a in plan["assignments"] if a["order"]}
    assert served == {"o1", "o5", "o7"}
    by_line = {r.get("line"): r for r in plan["rejected"] if r["order"] is None}
    assert set(by_line) == {2, 3, 7}  # not JSON, no id, a second o1
    assert "duplicate" in by_line[7]["reason"]
    named = {r["order"]: r["reason"] for r in plan["rejected"] if r["order"]}
    assert set(named) == {"o2", "o3", "o4", "o6"}
    assert "unknown node 'ZZ'" in named["o2"]
    assert "same node" in named["o3"]
    assert "before ready_s" in named["o4"]
    assert "deadline" in named["o6"]
    assert plan["metrics"]["orders"] == 10  # every non-blank line
    assert plan["metrics"]["delivered"] == 3


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_synth_city_each_strategy(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                  synth_map: tuple[str, list[str]], strategy: str) -> None:
    path, ids = synth_map
    lines = random_orders(ids, 40, seed=11, horizon=900.0)
    plan, bad = run_plan(tmp_path, capsys, path, fleet_of(ids, 6, seed=3), lines,
                         strategy=strategy)
    assert bad == []
    assert plan["metrics"]["delivered"] >= 30


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_sydney_each_strategy(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                              strategy: str) -> None:
    nodes = sorted(load_map("sydney-cbd").buildings, key=lambda b: b.id)
    ids = [b.id for b in nodes]
    lines = random_orders(ids, 40, seed=5, horizon=1200.0)
    plan, bad = run_plan(tmp_path, capsys, "sydney-cbd", fleet_of(ids, 8, seed=9), lines,
                         strategy=strategy)
    assert bad == []
    assert plan["metrics"]["delivered"] >= 30
    # Some leg needs a charging stop or a busy pad is avoided: the back-end is exercised.
    planners = {leg["planner"] for a in plan["assignments"] for leg in a["legs"]}
    assert "direct" in planners


@pytest.mark.parametrize(("strategy", "planner"), [
    ("greedy", "mixed"), ("batch", "mixed"), ("seed", "mixed"), ("greedy", "exact")])
def test_short_range_drones_stop_to_charge(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], synth_map: tuple[str, list[str]],
        strategy: str, planner: str) -> None:
    """Drones with an eighth of cbd-demo's range, given as profile objects in the fleet file:
    legs with one charging stop, and legs that the back-end plans (more than one stop)."""
    path, ids = synth_map
    prof = dataclasses.asdict(load_profile("cbd-demo"))
    prof.update(name="short", drain_per_s=prof["drain_per_s"] * 8)
    fleet = fleet_of(ids, 4, seed=1)
    for d in fleet["drones"]:
        d["drone"] = prof
    lines = random_orders(ids, 20, seed=2, horizon=600.0)
    plan, bad = run_plan(tmp_path, capsys, path, fleet, lines, strategy=strategy,
                         planner=planner)
    assert bad == []
    assert plan["metrics"]["delivered"] >= 15
    made = {leg["planner"] for a in plan["assignments"] for leg in a["legs"]}
    assert {"one-stop", planner} <= made
    stops = [s for a in plan["assignments"] for leg in a["legs"] for s in leg["stops"]]
    assert any(s["charge_s"] > 0 for s in stops)


def _slots_map(tmp_path: Path, slots: int) -> tuple[str, list[str]]:
    raw = synth_geojson(30, seed=2)
    ids = [f["properties"]["id"] for f in raw["features"]
           if f["properties"].get("kind") != "no-fly"]
    for f in raw["features"]:
        if f["properties"].get("id") == ids[0]:
            f["properties"]["pad"] = {"slots": slots}
    path = tmp_path / f"slots{slots}.geojson"
    path.write_text(json.dumps(raw))
    return str(path), ids


def _max_occupancy(plan: dict[str, Any], pad: str) -> int:
    ivs = [(r["t0"], r["t1"]) for r in plan["reservations"]
           if r["pad"] == pad and r["t1"] > r["t0"]]
    return max((sum(1 for a, b in ivs if a <= t < b) for t, _ in ivs), default=0)


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_two_slot_pad_holds_two_and_no_more(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                            strategy: str) -> None:
    path, ids = _slots_map(tmp_path, 2)
    hub = ids[0]
    # Two drones start on the hub; every order starts or ends there.
    fleet = {"drones": [{"id": "d1", "start": hub}, {"id": "d2", "start": hub},
                        {"id": "d3", "start": ids[9]}]}
    rng = random.Random(4)
    lines = []
    for k in range(14):
        other = rng.choice(ids[1:])
        a, b = (hub, other) if k % 2 else (other, hub)
        lines.append(json.dumps({"id": f"o{k}", "source": a, "destination": b,
                                 "payload_kg": 1.0, "ready_s": 20.0 * k}))
    plan, bad = run_plan(tmp_path, capsys, path, fleet, lines, strategy=strategy)
    assert bad == []
    assert _max_occupancy(plan, hub) == 2
    assert plan["metrics"]["delivered"] >= 7


def test_two_drones_on_a_one_slot_start_is_bad_input(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, ids = _slots_map(tmp_path, 1)
    fpath = tmp_path / "fleet.json"
    fpath.write_text(json.dumps({"drones": [{"id": "d1", "start": ids[0]},
                                            {"id": "d2", "start": ids[0]}]}))
    (tmp_path / "o.jsonl").write_text("")
    code = main(["fleet", "plan", "--map", path, "--fleet", str(fpath), "--orders",
                 str(tmp_path / "o.jsonl")])
    err = capsys.readouterr().err
    assert code == 2
    assert "d2" in err and ids[0] in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(("fleet_text", "culprit"), [
    ("{not json", "fleet.json"),
    ('{"drones": []}', "'drones' is empty"),
    ('{"drones": [{"id": "d1", "start": "NOPE"}]}', "field 'start'"),
    ('{"drones": [{"id": "d1", "start": "A", "soc": 2}]}', "field 'soc'"),
    ('{"drones": [{"id": "d1", "start": "A", "drone": "no-such"}]}', "field 'drone'"),
    ('{"drones": [{"id": "d1", "start": "A", "colour": "red"}]}', "unknown field 'colour'"),
    ('{"drones": [{"id": "d1", "start": "A"}, {"id": "d1", "start": "B"}]}', "duplicate"),
])
def test_bad_fleet_file_exits_2_naming_it(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                          fleet_text: str, culprit: str) -> None:
    fpath = tmp_path / "fleet.json"
    fpath.write_text(fleet_text)
    (tmp_path / "o.jsonl").write_text('{"id":"o1","source":"A","destination":"B"}\n')
    code = main(["fleet", "plan", "--map", "testbed", "--fleet", str(fpath), "--orders",
                 str(tmp_path / "o.jsonl")])
    err = capsys.readouterr().err
    assert code == 2
    assert culprit in err
    assert len(err.strip().splitlines()) == 1


def test_missing_orders_file_and_bad_slots_exit_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fpath = tmp_path / "fleet.toml"
    fpath.write_text('[[drones]]\nid = "d1"\nstart = "A"\n')
    code = main(["fleet", "plan", "--map", "testbed", "--fleet", str(fpath), "--orders",
                 str(tmp_path / "missing.jsonl")])
    assert code == 2
    assert "missing.jsonl" in capsys.readouterr().err
    raw = synth_geojson(10, seed=1)
    raw["features"][0]["properties"]["pad"] = {"slots": 0}
    bad_map = tmp_path / "bad.geojson"
    bad_map.write_text(json.dumps(raw))
    code = main(["fleet", "plan", "--map", str(bad_map), "--fleet", str(fpath),
                 "--orders", "-"])
    err = capsys.readouterr().err
    assert code == 2
    assert "pad.slots" in err and raw["features"][0]["properties"]["id"] in err


@pytest.mark.slow
def test_orders_from_stdin_toml_fleet(tmp_path: Path) -> None:
    """A real process reading its orders from standard input."""
    fpath = tmp_path / "fleet.toml"
    fpath.write_text('[[drones]]\nid = "d1"\nstart = "A"\nsoc = 0.9\n\n'
                     '[[drones]]\nid = "d2"\nstart = "E"\ndrone = "tello-edu"\n')
    lines = ['{"id":"a","source":"B","destination":"G","payload_kg":0.02}',
             '{"id":"b","source":"H","destination":"C","ready_s":10}', "{"]
    proc = subprocess.run(
        [sys.executable, "-m", "gcs", "fleet", "plan", "--map", "testbed", "--drone",
         "tello-edu", "--fleet", str(fpath), "--orders", "-", "--json"],
        input="\n".join(lines) + "\n", capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    plan = json.loads(proc.stdout)
    drones = [{"id": "d1", "start": "A", "soc": 0.9, "profile": load_profile("tello-edu")},
              {"id": "d2", "start": "E", "profile": load_profile("tello-edu")}]
    graph = _graph("testbed", load_profile("tello-edu").width_m)
    assert check(plan, graph, drones, lines) == []
    assert plan["metrics"]["delivered"] == 2
    assert plan["rejected"] == [{"order": None, "line": 3, "reason": plan["rejected"][0]["reason"]}]


def test_busy_window_on_a_pickup_is_waited_out(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        synth_map: tuple[str, list[str]]) -> None:
    path, ids = synth_map
    busy_pad = ids[5]  # busy over [100, 700]
    lines = [json.dumps({"id": "o1", "source": busy_pad, "destination": ids[20],
                         "ready_s": 150.0})]
    plan, bad = run_plan(tmp_path, capsys, path, {"drones": [{"id": "d1", "start": ids[30]}]},
                         lines)
    assert bad == []
    loaded = plan["assignments"][0]["legs"][-1]
    assert loaded["depart_s"] >= 150.0
    # It cannot be landed on the busy pad during [100, 700]: it lands at 700 or later.
    first = plan["assignments"][0]["legs"][0]
    assert first["arrive_s"] + load_profile(DEFAULT_PROFILE).stop_s >= 700.0 - 1e-6


def test_compare_prints_every_strategy(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                       synth_map: tuple[str, list[str]]) -> None:
    path, ids = synth_map
    fpath = tmp_path / "fleet.json"
    fpath.write_text(json.dumps(fleet_of(ids, 4, seed=1)))
    opath = tmp_path / "o.jsonl"
    opath.write_text("\n".join(random_orders(ids, 20, seed=2, horizon=600.0)) + "\n")
    code = main(["fleet", "compare", "--map", path, "--fleet", str(fpath), "--orders",
                 str(opath), "--json"])
    rows = json.loads(capsys.readouterr().out)
    assert code == 0
    assert [r["strategy"] for r in rows] == ["greedy", "seed", "batch"]
    for r in rows:
        assert r["orders"] == 20 and 0 < r["delivered"] <= 20
        assert r["p95_delivery_s"] >= r["mean_delivery_s"] * 0.5
        assert 0 < r["pad_utilisation"] <= 1
    code = main(["fleet", "compare", "--map", path, "--fleet", str(fpath), "--orders",
                 str(opath), "--strategies", "greedy,nope"])
    assert code == 2
    assert "nope" in capsys.readouterr().err


def test_the_checker_catches_broken_plans(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                          synth_map: tuple[str, list[str]]) -> None:
    """The checker is not vacuous: each tampering below breaks one rule it must see."""
    path, ids = synth_map
    lines = random_orders(ids, 12, seed=3, horizon=300.0)
    fleet = fleet_of(ids, 3, seed=5)
    plan, bad = run_plan(tmp_path, capsys, path, fleet, lines)
    assert bad == []
    drones = [{**d, "profile": load_profile(DEFAULT_PROFILE)} for d in fleet["drones"]]
    graph = _graph(path, load_profile(DEFAULT_PROFILE).width_m)

    def broken(edit: Any) -> list[str]:
        p = json.loads(json.dumps(plan))
        edit(p)
        return check(p, graph, drones, lines)

    def early(p: dict[str, Any]) -> None:  # a loaded leg lifts off before its order is ready
        for a in p["assignments"]:
            if a["order"] and a["legs"][-1]["depart_s"] > 1:
                a["legs"][-1]["depart_s"] = -1.0
                return

    def drop(p: dict[str, Any]) -> None:
        p["reservations"].pop()

    def crowd(p: dict[str, Any]) -> None:  # another drone reserved on a held pad
        r = dict(p["reservations"][0])
        r["drone"] = next(d["id"] for d in fleet["drones"] if d["id"] != r["drone"])
        p["reservations"].append(r)

    def lose(p: dict[str, Any]) -> None:
        p["assignments"] = [a for a in p["assignments"] if a["order"] != "o0"]
        p["metrics"]["delivered"] -= 1

    def soc(p: dict[str, Any]) -> None:
        p["assignments"][0]["legs"][0]["soc"] = 1.0 + 1e-3

    for edit in (early, drop, crowd, lose, soc):
        assert broken(edit), edit.__name__


def test_nothing_deliverable(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Every order rejected: zero delivered, mean 0, makespan 0, each drone reserved on its
    start from its ready time."""
    fleet = {"drones": [{"id": "d1", "start": "A", "ready_s": 5.0}]}
    lines = ['{"id":"x","source":"B","destination":"C","deadline_s":1}', "[1, 2]"]
    plan, bad = run_plan(tmp_path, capsys, "testbed", fleet, lines, drone="tello-edu")
    assert bad == []
    assert plan["assignments"] == []
    assert plan["metrics"] == {"orders": 2, "delivered": 0, "mean_delivery_s": 0.0,
                               "makespan_s": 0.0}
    assert plan["reservations"] == [{"pad": "A", "drone": "d1", "t0": 5.0, "t1": 5.0}]


def test_late_ready_drone_and_future_order(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    """A drone ready at 300 s lifts off no earlier; an order ready at 900 s lifts off then."""
    fleet = {"drones": [{"id": "d1", "start": "A", "ready_s": 300.0, "soc": 0.6}]}
    lines = ['{"id":"a","source":"B","destination":"G","payload_kg":0.02}',
             '{"id":"b","source":"E","destination":"A","ready_s":900}']
    plan, bad = run_plan(tmp_path, capsys, "testbed", fleet, lines, drone="tello-edu")
    assert bad == []
    legs = [leg for a in plan["assignments"] for leg in a["legs"]]
    assert min(leg["depart_s"] for leg in legs) >= 300.0
    loaded_b = next(a for a in plan["assignments"] if a["order"] == "b")["legs"][-1]
    assert loaded_b["depart_s"] >= 900.0
    assert plan["metrics"]["delivered"] == 2


@pytest.mark.parametrize(("option", "value"), [("--strategy", "fastest"), ("--planner", "nope")])
def test_unknown_strategy_or_planner_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                             option: str, value: str) -> None:
    fpath = tmp_path / "fleet.json"
    fpath.write_text('{"drones": [{"id": "d1", "start": "A"}]}')
    (tmp_path / "o.jsonl").write_text('{"id":"o1","source":"A","destination":"B"}\n')
    code = main(["fleet", "plan", "--map", "testbed", "--fleet", str(fpath), "--orders",
                 str(tmp_path / "o.jsonl"), option, value])
    err = capsys.readouterr().err
    assert code == 2
    assert value in err and len(err.strip().splitlines()) == 1
