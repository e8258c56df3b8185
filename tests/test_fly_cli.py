"""``skyway fly`` and ``skyway logs`` end to end: real processes, real UDP sockets, kill -9.

``fly --vehicle sim`` runs on simulated time at ``--speedup max`` (the default); the MAVLink
flights run over real sockets in real time (at 20x) and are marked ``slow``.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import pytest

from gcs.cli import main
from gcs.flightlog import read_log
from maps.load import load_map
from planners.energy import DroneProfile
from planners.plan import Plan, Request
from tests.helpers_flights import sydney_network, two_stop_request

ROOT = Path(__file__).resolve().parents[1]
SKYWAY = [sys.executable, "-m", "gcs"]


@pytest.fixture(scope="module")
def delivery() -> tuple[Any, DroneProfile, Request, Plan]:
    graph, profile = sydney_network()
    req, plan = two_stop_request(graph, profile)
    return graph, profile, req, plan


def _env(tmp_path: Path) -> dict[str, str]:
    return {**os.environ, "SKYWAY_DATA_DIR": str(tmp_path), "PYTHONPATH": str(ROOT)}


def test_fly_on_sim_prints_the_summary_and_keeps_a_log(
    delivery: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    _graph, _profile, req, plan = delivery
    # in-process (the console script's path is tests/test_cmd_plan.py's): a child process
    # would build the Sydney network again before it flies
    monkeypatch.setenv("SKYWAY_DATA_DIR", str(tmp_path))
    code = main(["fly", "--from", req.source, "--to", req.destination, "--payload",
                 str(req.payload_kg), "--json"])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    out = json.loads(cap.out)
    assert out["delivered"] is True
    assert out["path"] == list(plan.path)
    assert [s["node"] for s in out["stops"]] == [s.node for s in plan.stops]
    for s in out["stops"]:
        assert set(s) == {"node", "arrive_s", "soc_arrive", "soc_depart", "depart_s"}
        assert s["arrive_s"] < s["depart_s"] and s["soc_arrive"] < s["soc_depart"]
    log = Path(out["flight_log"])
    assert log.parent == tmp_path / "flights" and log.is_file()
    records = read_log(log)
    assert records[0]["kind"] == "start" and records[-1]["kind"] == "summary"
    assert out["events"] >= sum(r["kind"] not in ("start", "summary") for r in records)

    assert main(["logs", "list", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert [x["id"] for x in listed] == [log.stem] and listed[0]["outcome"] == "delivered"
    assert main(["logs", "show", log.stem[:15], "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert [s["node"] for s in shown["stops"]] == [s.node for s in plan.stops]
    assert shown["planned_s"] == pytest.approx(plan.arrive_s - plan.depart_s)
    assert shown["flown_s"] > 0 and shown["events"]["delivered"] == 1
    for s, planned in zip(shown["stops"], plan.stops, strict=True):
        assert s["planned_soc_depart"] == pytest.approx(planned.soc_depart)
    assert main(["logs", "show", log.stem]) == 0
    text = capsys.readouterr().out
    assert "planned" in text and plan.stops[0].node in text
    assert main(["logs", "show", "no-such-flight"]) == 2
    assert "no flight log" in capsys.readouterr().err


def test_fly_on_sim_over_the_testbed_flies_at_the_tables_scale(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
) -> None:
    """The testbed's own flight defaults (docs/maps.md): 40 cm over 24 cm roofs, pads a 10 cm
    disc. With a city's 2 m and 2 m the drone flew 3 m over the table and touched down on the
    higher tower T1 (no charger) when it meant T2; now it charges at T2 and lands on H."""
    monkeypatch.setenv("SKYWAY_DATA_DIR", str(tmp_path))
    code = main(["fly", "--map", "testbed", "--from", "A", "--to", "H", "--json"])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    out = json.loads(cap.out)
    assert out["delivered"] is True and out["path"][-1] == "H", out
    assert all(s["soc_depart"] > s["soc_arrive"] for s in out["stops"]), out["stops"]
    records = read_log(Path(out["flight_log"]))
    tops = {b.id: b.height for b in load_map("testbed").buildings}  # roof heights
    highest = max(r["z"] for r in records if r.get("kind") == "progress")
    assert highest <= max(tops[n] for n in out["path"]) + 0.4 + 0.05, highest
    for r in records:
        if r.get("kind") in ("stop_reached", "delivered"):
            assert r["offset_m"] <= 0.05, r  # within the arrival tolerance: on its pad
            if r["kind"] == "stop_reached":
                assert r["z"] == pytest.approx(tops[r["node"]], abs=0.01), r  # its own roof


def test_fly_exit_codes(delivery: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                        capsys: pytest.CaptureFixture[str]) -> None:
    _graph, _profile, req, _plan = delivery
    monkeypatch.setenv("SKYWAY_DATA_DIR", str(tmp_path))
    assert main(["fly", "--from", "atlantis", "--to", req.destination]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'atlantis'" in err[0] and "--from" in err[0]
    assert main(["fly", "--from", req.source, "--to", req.destination,
                 "--vehicle", "carrier-pigeon:1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "carrier-pigeon" in err[0]
    assert main(["fly", "--from", req.source, "--to", req.destination, "--payload", "400",
                 "--json"]) == 3
    cap = capsys.readouterr()
    assert json.loads(cap.out)["feasible"] is False
    assert "infeasible" in cap.err
    assert not (tmp_path / "flights").exists()  # nothing flew, nothing logged
    # planned for a vehicle that cannot charge, the two-stop delivery has no plan
    assert main(["fly", "--from", req.source, "--to", req.destination, "--payload",
                 str(req.payload_kg), "--no-charging"]) == 3
    assert "infeasible" in capsys.readouterr().err
    assert main(["fly", "--from", req.source, "--to", req.destination,
                 "--vehicle", "sim:solar"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'sim:solar'" in err[0] and "sim:charges|resets|drains" in err[0]
    assert not (tmp_path / "flights").exists()


@pytest.mark.parametrize("value", ["0", "-2", "fast", "inf", "nan"])
def test_fly_refuses_a_bad_speedup_in_one_line(
    delivery: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str], value: str,
) -> None:
    _graph, _profile, req, _plan = delivery
    monkeypatch.setenv("SKYWAY_DATA_DIR", str(tmp_path))
    with pytest.raises(SystemExit) as exc:
        main(["fly", "--from", req.source, "--to", req.destination, f"--speedup={value}"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--speedup" in err[0] and "'max'" in err[0] and value in err[0]
    # max is for the in-process vehicle only: a simulator over sockets runs in real time
    code = main(["fly", "--from", req.source, "--to", req.destination, "--speedup", "max",
                 "--vehicle", "mavlink:udpin:127.0.0.1:9"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--speedup max" in err[0] and "--vehicle sim" in err[0]
    assert not (tmp_path / "flights").exists()


@pytest.mark.slow  # the 200x flight waits on the wall clock
def test_fly_on_sim_is_the_same_flight_at_any_speedup(
    delivery: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """The issue's reproduction, on the two-stop delivery: the flown stops, SoC and events
    (as logged) are identical at 200x and at max."""
    _graph, _profile, req, _plan = delivery
    monkeypatch.setenv("SKYWAY_DATA_DIR", str(tmp_path))
    runs = []
    for speedup in ("200", "max"):
        assert main(["fly", "--from", req.source, "--to", req.destination, "--payload",
                     str(req.payload_kg), "--speedup", speedup, "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        records = [r for r in read_log(Path(out["flight_log"])) if r["kind"] != "start"]
        for r in records:
            r.pop("solve_wall_s", None)
            r.pop("wall", None)  # the log's wall-clock stamp
            r.get("plan", {}).pop("solve_ms", None)
            r.pop("flight_log", None)
        out.pop("flight_log")
        runs.append((out, records))
    assert runs[0][0]["delivered"] and len(runs[0][1]) > 10
    assert runs[0] == runs[1]


def test_fly_a_vehicle_that_cannot_charge_exits_4_on_the_pad_with_its_log(
    delivery: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``--vehicle sim:drains`` plays a Tello's battery: the first stop cannot charge, the
    runner stays there, and the exit, the message and the log say so."""
    _graph, _profile, req, plan = delivery
    monkeypatch.setenv("SKYWAY_DATA_DIR", str(tmp_path))
    code = main(["fly", "--from", req.source, "--to", req.destination, "--payload",
                 str(req.payload_kg), "--vehicle", "sim:drains", "--json"])
    cap = capsys.readouterr()
    assert code == 4
    out = json.loads(cap.out)
    first = plan.stops[0].node
    assert out["delivered"] is False and out["outcome"] == "aborted"
    assert [s["node"] for s in out["stops"]] == [first]
    assert "swap the battery" in out["reason"] and first in out["reason"]
    assert "not delivered" in cap.err and "swap the battery" in cap.err
    records = read_log(Path(out["flight_log"]))
    assert records[-1]["kind"] == "summary" and records[-1]["delivered"] is False
    assert any(r["kind"] == "deviation" and "cannot charge" in r["reason"] for r in records)


SIM_SCRIPT = textwrap.dedent("""
    import sys
    from gcs.cmd_fly import vehicle_options
    from links.mavsim import MavSim
    from maps.load import load_map
    from maps.network import build_network
    from planners.energy import DEFAULT_PROFILE, load_profile

    listen, source, payload, speedup = sys.argv[1], sys.argv[2], float(sys.argv[3]), 20.0
    city = load_map("sydney-cbd")
    profile = load_profile(city.drone or DEFAULT_PROFILE)
    graph = build_network(city, width_m=profile.width_m, max_range_m=city.max_range_m)
    opts = vehicle_options(graph, profile, source, speedup=speedup)
    sim = MavSim(listen, profile=profile, pads=opts.pads, origin=opts.origin,
                 start=opts.start, speedup=speedup, ready_after_s=1.0)
    sim.params["SIM_PAYLOAD_KG"] = payload
    sim.start()
    print(sim.url, flush=True)
    sim.run_forever()
""")


@pytest.mark.slow
def test_simulator_killed_mid_flight(delivery: Any, tmp_path: Path) -> None:
    """kill -9 the MAVLink simulator mid-leg: link loss logged within 3 s, clear exit 4."""
    _graph, _profile, req, _plan = delivery
    # The simulator binds a port of its own choosing and names it: a port picked here and
    # bound seconds later by another process may be taken meanwhile by a parallel test.
    sim = subprocess.Popen(
        [sys.executable, "-c", SIM_SCRIPT, "udpin:127.0.0.1:0", req.source,
         str(req.payload_kg)], env=_env(tmp_path), stdout=subprocess.PIPE, text=True, cwd=ROOT,
    )
    fly: subprocess.Popen[str] | None = None
    try:
        assert sim.stdout is not None
        url = sim.stdout.readline().strip()
        assert re.fullmatch(r"mavlink:udpout:127\.0\.0\.1:[1-9][0-9]*", url), url
        fly = subprocess.Popen(
            [*SKYWAY, "fly", "--vehicle", url, "--from", req.source, "--to", req.destination,
             "--payload", str(req.payload_kg), "--speedup", "20", "--link-timeout", "3",
             "--json"],
            env=_env(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            cwd=ROOT,
        )
        flights = tmp_path / "flights"
        deadline = time.monotonic() + 60
        log: Path | None = None
        while time.monotonic() < deadline:
            logs = sorted(flights.glob("*.jsonl")) if flights.is_dir() else []
            if logs and any(r["kind"] == "progress" for r in read_log(logs[0])):
                log = logs[0]
                break
            assert fly.poll() is None, fly.communicate()
            time.sleep(0.1)
        assert log is not None, "the flight never got going"
        os.kill(sim.pid, signal.SIGKILL)
        killed = time.time()
        sim.wait(timeout=10)
        out, err = fly.communicate(timeout=60)
    finally:
        for p in (sim, fly):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(timeout=10)
    assert fly.returncode == 4
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "link" in lines[0] and str(log) in lines[0]
    summary = json.loads(out)
    assert summary["delivered"] is False and summary["outcome"] == "link-lost"
    assert summary["flight_log"] == str(log)
    records = read_log(log)
    lost = [r for r in records if r["kind"] == "link_lost"]
    assert len(lost) == 1 and 0.0 <= lost[0]["wall"] - killed <= 3.0
    print(f"link loss logged {lost[0]['wall'] - killed:.2f} s after kill -9")
    ends = [r for r in records if r["kind"] == "aborted"]
    assert len(ends) == 1 and ends[0]["cause"] == "link"
    assert records[-1]["kind"] == "summary"
    assert log.with_suffix(".tlog").stat().st_size > 0  # the MAVLink tlog survives too


@pytest.mark.slow
def test_fly_over_mavlink_against_a_skyway_sim_mavlink_process(tmp_path: Path) -> None:
    """``skyway sim mavlink`` in one process, ``skyway fly --vehicle mavlink:...`` in another,
    over real UDP: delivered (exit 0), the summary names the path, the log and the tlog exist."""
    from links.frames import LocalFrame
    from links.vehicle import Origin

    graph, _profile = sydney_network()
    src = min(graph.nodes, key=lambda n: graph.nodes[n]["y"])
    dst = max(graph[src], key=lambda n: graph[src][n]["length"])  # one hop, no stop
    lon0, lat0 = graph.graph["origin"]
    a = graph.nodes[src]
    lat, lon, _ = LocalFrame(Origin(lat0, lon0, 0.0)).to_geodetic(a["x"], a["y"], 0.0)
    sim = subprocess.Popen(  # the simulator binds its own port and names it (as above)
        [*SKYWAY, "sim", "mavlink", "--listen", "udpin:127.0.0.1:0", "--speedup", "20",
         f"--home={lat:.9f},{lon:.9f}", "--ready-after", "1", "--battery", "resets"],
        env=_env(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        cwd=ROOT,
    )
    try:
        assert sim.stdout is not None
        url = sim.stdout.readline().strip()
        assert re.fullmatch(r"mavlink:udpout:127\.0\.0\.1:[1-9][0-9]*", url), url
        fly = subprocess.run(
            [*SKYWAY, "fly", "--vehicle", url, "--from", src, "--to", dst, "--speedup", "20",
             "--json"], env=_env(tmp_path), capture_output=True, text=True, cwd=ROOT,
            timeout=90,
        )
    finally:
        sim.kill()
        sim.wait(timeout=10)
    assert fly.returncode == 0, fly.stderr
    summary = json.loads(fly.stdout)
    assert summary["delivered"] is True and summary["outcome"] == "delivered"
    assert summary["path"] == [src, dst] and summary["stops"] == []
    assert summary["min_soc"] >= _profile.reserve
    log = Path(summary["flight_log"])
    assert log.parent == tmp_path / "flights"
    records = read_log(log)
    kinds = [r["kind"] for r in records]
    assert kinds[0] == "start" and kinds[-1] == "summary" and "delivered" in kinds
    assert log.with_suffix(".tlog").stat().st_size > 0
    # How far the simulator's time ran ahead of the state the link had seen (vehicle s):
    # never nothing over a socket, and well under a leg's flight
    lag = next(r for r in records if r["kind"] == "link_lag")
    assert lag["speedup"] == 20.0 and lag["samples"] >= 1
    assert lag["max_s"] > 0.0 and lag["mean_s"] <= lag["p95_s"] <= lag["max_s"] < 10.0
