"""``skyway fleet run``: fleets of ``sim`` drones flown at once on the virtual-time loop.

The landed intervals as flown are checked here from the run's own record of them (touchdown
to lift-off per drone and pad), independently of the live reservation book that steered the
drones: no pad ever holds more drones than its slots.
"""

from __future__ import annotations

import json
import random
from pathlib import Path
from typing import Any

import pytest

from gcs.cli import main
from gcs.fleet_run import planning_drones, run_fleet
from maps import build_network, load_map, synth_geojson
from planners.energy import DEFAULT_PROFILE, load_profile
from planners.fleet import plan_fleet
from planners.fleet_model import Drone, Order
from tests.helpers_fleet import seeded_fleet
from tests.helpers_tello import IDLE_LAND_S

INF = float("inf")


@pytest.fixture(scope="module")
def city(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[str]]:
    """A seeded 40-building city, its pads one slot each."""
    raw = synth_geojson(40, seed=3)
    ids = [f["properties"]["id"] for f in raw["features"]
           if f["properties"].get("kind") != "no-fly"]
    path = tmp_path_factory.mktemp("fleetrun") / "city.geojson"
    path.write_text(json.dumps(raw))
    return path, ids


@pytest.fixture(scope="module")
def graph(city: tuple[Path, list[str]]) -> Any:
    c = load_map(str(city[0]))
    prof = load_profile(c.drone or DEFAULT_PROFILE)
    return build_network(c, width_m=prof.width_m, max_range_m=c.max_range_m)


def _files(tmp_path: Path, ids: list[str], drones: int, orders: int,
           seed: int) -> tuple[Path, Path]:
    fleet, lines = seeded_fleet(ids, drones, orders, seed, max_payload_kg=2.0,
                                ready_within_s=300.0)
    fpath, opath = tmp_path / "fleet.json", tmp_path / "orders.jsonl"
    fpath.write_text(json.dumps(fleet))
    opath.write_text("\n".join(lines) + "\n")
    return fpath, opath


def _occupancy(landed: list[dict[str, Any]]) -> dict[str, int]:
    """Most drones landed at once per pad, from [t0, t1) intervals (t1 None: to the end)."""
    out: dict[str, int] = {}
    for pad in {iv["pad"] for iv in landed}:
        ivs = [(iv["t0"], INF if iv["t1"] is None else iv["t1"])
               for iv in landed if iv["pad"] == pad]
        out[pad] = max(sum(1 for a, b in ivs if a <= t < b or a == t == b) for t, _ in ivs)
    return out


@pytest.fixture
def data_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    d = tmp_path / "data"
    monkeypatch.setenv("SKYWAY_DATA_DIR", str(d))
    return d


def test_four_sim_drones_deliver_every_order_without_pad_conflicts(
        tmp_path: Path, city: tuple[Path, list[str]], data_dir: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    fpath, opath = _files(tmp_path, city[1], 4, 8, seed=5)
    capsys.readouterr()
    code = main(["fleet", "run", "--map", str(city[0]), "--fleet", str(fpath),
                 "--orders", str(opath), "--speedup", "max", "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err
    s = json.loads(out)
    assert s["orders_assigned"] == 8 and s["delivered"] == 8 and s["undelivered"] == []
    assert s["conflicts"] == 0
    assert all(n <= 1 for n in _occupancy(s["landed"]).values())  # one slot per pad
    legs = [g for d in s["drones"] for g in d["legs"]]
    assert len(legs) == s["legs"] >= 8
    for g in legs:
        assert g["outcome"] == "delivered", g
        assert abs(g["touchdown_s"] - g["planned_touchdown_s"]) < 3.0, g
        assert g["depart_s"] >= g["planned_depart_s"] - 1e-6  # never before the plan
    # Each flying drone's flight log holds one start and one delivery per leg.
    for d in s["drones"]:
        if not d["legs"]:
            continue
        recs = [json.loads(x) for x in Path(d["flight_log"]).read_text().splitlines()]
        assert sum(r["kind"] == "start" for r in recs) == len(d["legs"])
        assert sum(r["kind"] == "delivered" for r in recs) == len(d["legs"])
    fleet_log = [json.loads(x) for x in Path(s["fleet_log"]).read_text().splitlines()]
    assert Path(s["fleet_log"]).parent == data_dir / "fleets"
    assert {r["order"] for r in fleet_log if r["kind"] == "assignment"} >= {
        f"o{k}" for k in range(8)}
    assert fleet_log[-1]["kind"] == "summary" and fleet_log[-1]["conflicts"] == 0


def test_the_plain_output_names_every_drone_and_the_conflicts(
        tmp_path: Path, city: tuple[Path, list[str]], data_dir: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    fpath, opath = _files(tmp_path, city[1], 3, 4, seed=8)
    capsys.readouterr()
    code = main(["fleet", "run", "--map", str(city[0]), "--fleet", str(fpath),
                 "--orders", str(opath)])
    out = capsys.readouterr().out
    assert code == 0
    assert "4/4 assigned orders delivered" in out
    assert "reservation conflicts as flown: 0" in out


def _strip_paths(s: dict[str, Any]) -> dict[str, Any]:
    s = dict(s, fleet_log="")
    s["drones"] = [dict(d, flight_log="") for d in s["drones"]]
    return s


def test_the_same_run_twice_is_identical(graph: Any, city: tuple[Path, list[str]]) -> None:
    prof = load_profile(DEFAULT_PROFILE)
    rng = random.Random(11)
    ids = city[1]
    drones = [Drone(f"d{k}", prof, s) for k, s in enumerate(rng.sample(ids, 3))]
    orders = []
    for k in range(6):
        a, b = rng.sample(ids, 2)
        orders.append(Order(f"o{k}", a, b, 1.0, round(rng.uniform(0, 200), 1), line=k + 1))
    fp = plan_fleet(graph, planning_drones(drones), orders, strategy="greedy")
    one = run_fleet(graph, drones, fp, speedup=None, hold={"d0": 60.0})
    two = run_fleet(graph, drones, fp, speedup=None, hold={"d0": 60.0})
    assert one.delivered and one.conflicts == []
    assert _strip_paths(one.summary()) == _strip_paths(two.summary())


def _late_pair(graph: Any) -> tuple[list[Drone], list[Order], str]:
    """Drone a stands on X and serves X -> Z at once; drone b flies Y -> X, landing on X
    right after a has left it (one slot)."""
    prof = load_profile(DEFAULT_PROFILE)
    x = sorted(graph.nodes)[0]
    y, z = sorted(graph.neighbors(x), key=lambda n: graph[x][n]["length"])[:2]
    drones = [Drone("a", prof, x), Drone("b", prof, y)]
    orders = [Order("o0", x, z, 1.0, 0.0, line=1), Order("o1", y, x, 1.0, 5.0, line=2)]
    return drones, orders, x


def test_a_late_drone_makes_the_next_one_wait_its_turn(graph: Any) -> None:
    drones, orders, x = _late_pair(graph)
    fp = plan_fleet(graph, planning_drones(drones), orders, strategy="greedy")
    plan_b = next(a for a in fp.assignments if a.drone == "b").legs[-1]
    assert plan_b.destination == x and plan_b.touchdown_s < 60.0  # b planned to land early
    res = run_fleet(graph, drones, fp, speedup=None, hold={"a": 200.0})
    assert sorted(res.delivered) == ["o0", "o1"]
    assert res.replanned == ["b"]
    assert res.conflicts == []
    landed = [iv.to_json() for iv in res.flown.intervals]
    a_off = next(iv["t1"] for iv in landed if iv["pad"] == x and iv["drone"] == "a")
    b_on = next(iv["t0"] for iv in landed if iv["pad"] == x and iv["drone"] == "b")
    assert a_off >= 200.0 and b_on >= a_off
    assert _occupancy(landed)[x] == 1
    assert res.reservation_changes >= 2  # a's stay stretched, b's bookings moved


def test_without_coordination_the_flown_check_finds_the_clash(graph: Any) -> None:
    drones, orders, x = _late_pair(graph)
    fp = plan_fleet(graph, planning_drones(drones), orders, strategy="greedy")
    res = run_fleet(graph, drones, fp, speedup=None, hold={"a": 200.0}, coordinate=False)
    assert [c["pad"] for c in res.conflicts] == [x]
    assert res.conflicts[0]["drones"] == ["a", "b"]
    assert _occupancy([iv.to_json() for iv in res.flown.intervals])[x] == 2


@pytest.mark.parametrize(("vehicle", "speedup", "needle"), [
    ("mavlink:udpin:127.0.0.1:14999", "max", "--speedup max needs every drone"),
    ("warp:drive", None, "unknown vehicle 'warp:drive'"),
])
def test_bad_input_exits_2_with_one_line(
        tmp_path: Path, city: tuple[Path, list[str]], data_dir: Path,
        capsys: pytest.CaptureFixture[str], vehicle: str, speedup: str | None,
        needle: str) -> None:
    fpath, opath = _files(tmp_path, city[1], 2, 2, seed=3)
    fleet = json.loads(fpath.read_text())
    fleet["drones"][1]["vehicle"] = vehicle
    fpath.write_text(json.dumps(fleet))
    argv = ["fleet", "run", "--map", str(city[0]), "--fleet", str(fpath),
            "--orders", str(opath)]
    if speedup:
        argv += ["--speedup", speedup]
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1
    assert not (data_dir / "fleets").exists()  # refused before anything flew


def test_bad_speedup_and_strategy_exit_2(tmp_path: Path, city: tuple[Path, list[str]],
                                         data_dir: Path) -> None:
    fpath, opath = _files(tmp_path, city[1], 2, 2, seed=3)
    base = ["fleet", "run", "--map", str(city[0]), "--fleet", str(fpath),
            "--orders", str(opath)]
    with pytest.raises(SystemExit) as bad:
        main([*base, "--speedup", "0"])
    assert bad.value.code == 2
    assert main([*base, "--strategy", "nope"]) == 2
    assert main([*base[:-2], "--orders", str(tmp_path / "missing.jsonl")]) == 2


def _windy_trio(graph: Any) -> tuple[list[Drone], list[Order], str]:
    """Drone a carries X -> Z (the farthest pad) and Z -> W from 100 s; drone b carries a
    parcel to Z, landing there just after a has left it (one slot)."""
    import networkx as nx

    prof = load_profile(DEFAULT_PROFILE)
    x = sorted(graph.nodes)[0]
    dist = nx.single_source_dijkstra_path_length(graph, x, weight="length")
    far = sorted(dist, key=lambda n: (dist[n], n))
    z, w = far[-1], far[len(far) // 2]
    y = sorted(graph.neighbors(z), key=lambda n: (graph[z][n]["length"], n))[0]
    drones = [Drone("a", prof, x, soc=0.9), Drone("b", prof, y)]
    orders = [Order("o0", x, z, 2.0, 0.0, line=1), Order("o1", z, w, 1.0, 100.0, line=2),
              Order("o2", y, z, 1.0, 105.0, line=3)]
    return drones, orders, z


@pytest.mark.parametrize("coordinate", [True, False])
def test_a_headwind_makes_a_late_and_b_replans(graph: Any, coordinate: bool) -> None:
    drones, orders, z = _windy_trio(graph)
    fp = plan_fleet(graph, planning_drones(drones), orders, strategy="greedy")
    planned = {(a.drone, a.order): a.legs[-1] for a in fp.assignments}
    assert planned[("b", "o2")].touchdown_s - planned[("a", "o1")].depart_s < 20.0
    res = run_fleet(graph, drones, fp, speedup=None, headwind={"a": 2.0},
                    coordinate=coordinate)
    assert sorted(res.delivered) == ["o0", "o1", "o2"]
    a_legs, b_legs = res.drones[0].legs, res.drones[1].legs
    assert a_legs[0].replans >= 1  # the headwind: a replanned in the air
    assert a_legs[1].depart_s > planned[("a", "o1")].depart_s + 10.0  # and left Z late
    landed = [iv.to_json() for iv in res.flown.intervals]
    a_off = next(iv["t1"] for iv in landed if iv["pad"] == z and iv["drone"] == "a")
    b_on = next(iv["t0"] for iv in landed if iv["pad"] == z and iv["drone"] == "b")
    if coordinate:
        assert "b" in res.replanned and b_legs[0].waited_s > 0.0
        assert res.conflicts == [] and b_on >= a_off
    else:  # flown as planned, b lands on a one-slot pad that a still holds
        assert [c["pad"] for c in res.conflicts] == [z] and b_on < a_off


@pytest.mark.parametrize("second", ["mavlink", "sim"])
@pytest.mark.slow
def test_loopback_mavlink_simulators_fly_a_fleet(graph: Any, second: str) -> None:
    """Two drones on the loopback MAVLink simulator (real UDP on 127.0.0.1, pymavlink), or
    one and a ``sim`` drone, in real time at 10x: both orders delivered, no pad conflict as
    flown, each touchdown within 10 s of its plan. Over sockets each reaction of the runner
    costs its wall-clock lag times the speedup (bench/mavsim_speed.py: 20x is that
    simulator's limit on an idle machine), so a loaded machine at 20x ran a 9 s leg 11.6 s
    late; 10x keeps the margin."""
    from gcs.cmd_fly import vehicle_options

    try:
        from links.mavsim import MavSim
    except ImportError as exc:  # the simulator is being reworked elsewhere
        pytest.skip(f"links.mavsim unavailable: {exc}")
    speedup = 10.0
    prof = load_profile(DEFAULT_PROFILE)
    x = sorted(graph.nodes)[0]
    y, z = sorted(graph.neighbors(x), key=lambda n: (graph[x][n]["length"], n))[:2]
    sims = []
    try:
        for start in (x, y) if second == "mavlink" else (x,):
            opts = vehicle_options(graph, prof, start, speedup=speedup)
            sims.append(MavSim("udpin:127.0.0.1:0", profile=prof, pads=opts.pads,
                               origin=opts.origin, start=opts.start, speedup=speedup,
                               ready_after_s=1.0).start())
    except TypeError as exc:
        for s in sims:
            s.stop()
        pytest.skip(f"links.mavsim.MavSim changed: {exc}")
    try:
        drones = [Drone("a", prof, x, vehicle=sims[0].url),
                  Drone("b", prof, y, vehicle=sims[1].url if second == "mavlink" else "sim")]
        orders = [Order("o0", x, z, 1.0, 0.0, line=1), Order("o1", y, x, 1.0, 5.0, line=2)]
        fp = plan_fleet(graph, planning_drones(drones), orders, strategy="greedy")
        with pytest.raises(ValueError, match="--speedup max needs every drone"):
            run_fleet(graph, drones, fp, speedup=None)
        res = run_fleet(graph, drones, fp, speedup=speedup)
    finally:
        for s in sims:
            s.stop()
    assert sorted(res.delivered) == ["o0", "o1"], [d.to_json() for d in res.drones]
    assert res.conflicts == []
    for d in res.drones:
        for g in d.legs:
            assert g.touchdown_s is not None
            assert abs(g.touchdown_s - g.planned_touchdown_s) < 10.0, g


@pytest.mark.xdist_group("tello")
@pytest.mark.slow
def test_a_tello_emulator_and_a_sim_drone_fly_one_fleet_on_the_test_bed() -> None:
    """The real djitellopy against the Tello SDK emulator over loopback UDP, and a ``sim``
    drone, in one fleet at 20x on the test bed: both delivered, no pad conflict as flown."""
    from gcs.sim_tello import emulator_pads
    from links.tellosim import TelloEmulator

    city = load_map("testbed")
    tello = load_profile("tello-edu")
    graph = build_network(city, width_m=tello.width_m, max_range_m=city.max_range_m)
    mid = next(b.mission_pad for b in city.buildings if b.id == "A")
    emu = TelloEmulator(host="127.0.0.250", pads=emulator_pads(city), start_pad=mid,
                        profile="tello-edu", soc=1.0, speedup=20.0, state_hz=10.0,
                        idle_land_s=IDLE_LAND_S)
    drones = [Drone("t", tello, "A", vehicle=emu.url), Drone("s", tello, "B")]
    orders = [Order("o0", "A", "H", 0.0, 0.0, line=1), Order("o1", "B", "C", 0.0, 0.0, line=2)]
    fp = plan_fleet(graph, planning_drones(drones), orders, strategy="greedy")
    with emu:
        res = run_fleet(graph, drones, fp, speedup=20.0)
    assert sorted(res.delivered) == ["o0", "o1"], [d.to_json() for d in res.drones]
    assert res.conflicts == []
    assert emu.events == []  # no collision, no landing by itself


def test_a_drone_that_cannot_go_on_ends_its_schedule_and_frees_its_bookings(
        graph: Any, tmp_path: Path) -> None:
    from gcs.flightlog import FlightLog, read_log

    drones, orders, _z = _windy_trio(graph)
    fp = plan_fleet(graph, planning_drones(drones), orders, strategy="greedy")
    log = FlightLog(tmp_path / "fleet.jsonl")
    with log:
        res = run_fleet(graph, drones, fp, speedup=None, headwind={"a": 4.0},
                        fleet_log=log, flights=tmp_path / "flights")
    assert res.aborted and res.delivered == ["o2"]
    assert res.summary()["undelivered"] == ["o0", "o1"]
    a_legs = res.drones[0].legs
    assert a_legs[0].outcome == "aborted" and a_legs[0].reason
    assert [g.outcome for g in a_legs[1:]] == ["not-flown"]
    assert res.conflicts == []
    recs = read_log(log.path)
    cancelled = [r for r in recs if r["kind"] == "reservation" and r["change"] == "cancelled"]
    assert cancelled and all(r["drone"] == "a" for r in cancelled)
    assert recs[-1]["kind"] == "summary" and recs[-1]["delivered"] == 1
    a_log = read_log(Path(res.drones[0].to_json()["flight_log"]))
    assert [r["kind"] for r in a_log].count("aborted") == 1


def test_played_at_200x_the_run_is_the_same_as_at_max(graph: Any) -> None:
    drones, orders, _x = _late_pair(graph)
    fp = plan_fleet(graph, planning_drones(drones), orders, strategy="greedy")
    fast = run_fleet(graph, drones, fp, speedup=None, hold={"a": 60.0})
    paced = run_fleet(graph, drones, fp, speedup=200.0, hold={"a": 60.0})
    assert fast.replanned == ["b"] and fast.conflicts == []
    assert _strip_paths(fast.summary()) == _strip_paths(paced.summary())
