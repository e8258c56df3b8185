"""``skyway fly --vehicle tello:...`` end to end: the real djitellopy (unpatched) flies a delivery
over the test bed against the Tello SDK 2.0 emulator, over real UDP on loopback.

``fly`` runs in-process (``gcs.cli.main``), the emulator on a thread of this process (or as a
``skyway sim tello`` process) on its own loopback address (127.0.0.60 up: tests/test_tello.py
counts from .3, tests/test_tellosim.py from .40). ``fly`` in-process, not a subprocess:
djitellopy binds 0.0.0.0:8889/8890 for the life of a process, so a child could not bind them
after another Tello test ran in this worker.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from gcs.cli import main
from gcs.flightlog import read_log
from gcs.sim_tello import emulator_pads
from links.tellosim import Received, TelloEmulator
from maps.load import load_map
from maps.model import CityMap
from planners.energy import PROFILES, DroneProfile, load_profile
from tests.helpers_tello import IDLE_LAND_S, sdk_ok, timeline

# djitellopy binds UDP 8889/8890 process-wide: every Tello test runs in this one xdist worker.
pytestmark = pytest.mark.xdist_group("tello")

SPEEDUP = 20.0
LOW_SPEEDUP = SPEEDUP / 4  # the worn-pack flights: see test_tello_cannot_charge_...
_hosts = itertools.count(60)
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def testbed() -> CityMap:
    return load_map("testbed")


def _pads_cm(city: CityMap) -> dict[str, tuple[float, float, float]]:
    """Node id -> the centre of its mission pad in the emulator's world (centimetres)."""
    by_mid = {mid: (x, y, z) for mid, x, y, z in emulator_pads(city)}
    return {b.id: by_mid[b.mission_pad] for b in city.buildings if b.mission_pad}


def _emulator(
    city: CityMap, source: str, *, profile: DroneProfile | str = "tello-edu", soc: float = 1.0,
    speedup: float = SPEEDUP, state_hz: float = 10.0,
) -> TelloEmulator:
    mid = next(b.mission_pad for b in city.buildings if b.id == source)
    return TelloEmulator(host=f"127.0.0.{next(_hosts)}", pads=emulator_pads(city),
                         start_pad=mid, profile=profile, soc=soc, speedup=speedup,
                         state_hz=state_hz, idle_land_s=IDLE_LAND_S)


def _controls(emu: TelloEmulator) -> list[Received]:
    """Every command the emulator got, without the reads (the ``battery?`` keepalives)."""
    return [r for r in emu.log if not r.text.endswith("?")]


def _on_pad(emu: TelloEmulator, pad: tuple[float, float, float]) -> bool:
    """The emulator's drone stands on ``pad``'s roof, within 5 cm of its centre."""
    ex, ey, ez = emu.position
    return (not emu.flying and math.hypot(ex - pad[0], ey - pad[1]) <= 5.0
            and ez == pytest.approx(pad[2]))


def _socs(records: list[dict[str, Any]]) -> list[float]:
    """Every measured SoC a flight log records (events and the summary)."""
    keys = ("soc", "soc_arrive", "soc_depart", "min_soc")
    out = [float(r[k]) for r in records if r["kind"] != "start" for k in keys if k in r]
    for r in records:
        out += [float(s[k]) for s in r.get("stops", ()) if r["kind"] == "summary"
                for k in ("soc_arrive", "soc_depart")]
    return out


def test_fly_refuses_a_speedup_above_the_tello_emulators_limit(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
) -> None:
    from links.tellosim import MAX_SPEEDUP

    monkeypatch.setenv("SKYWAY_DATA_DIR", str(tmp_path))
    code = main(["fly", "--map", "testbed", "--drone", "tello-edu", "--from", "A", "--to", "H",
                 "--vehicle", "tello:127.0.0.59:18889", "--speedup", f"{2 * MAX_SPEEDUP:g}"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{MAX_SPEEDUP:g}x" in err[0] and "--speedup" in err[0]
    assert not (tmp_path / "flights").exists()


@pytest.mark.slow  # real UDP and the emulator's own clock: wall time
def test_fly_delivers_over_the_test_bed_on_the_tello_emulator(
    testbed: CityMap, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """A -> H flies over towers T1 and T2 (no mission pads) and lands on H's pad 8."""
    monkeypatch.setenv("SKYWAY_DATA_DIR", str(tmp_path))
    src, dst = "A", "H"
    common = ["--map", "testbed", "--drone", "tello-edu", "--from", src, "--to", dst, "--json"]
    assert main(["plan", *common]) == 0
    planned = json.loads(capsys.readouterr().out)
    assert planned["path"][0] == src and planned["path"][-1] == dst
    assert len(planned["path"]) >= 3, planned  # at least one node flown over
    pads = _pads_cm(testbed)
    emu = _emulator(testbed, src)
    with emu:
        rc = main(["fly", *common, "--vehicle", emu.url, "--speedup", str(SPEEDUP)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    out = json.loads(cap.out)
    assert out["delivered"] is True and out["outcome"] == "delivered"
    assert out["path"] == planned["path"] and out["stops"] == []

    # The emulator's drone stands on the destination's mission pad, on its roof.
    assert _on_pad(emu, pads[dst]), emu.position
    assert emu.events == [], timeline(emu.log)  # no collision, no landing by itself
    # Every command within the SDK's limits, each answered ``ok``; one take-off at the
    # source, and the landing re-centred over the destination's pad by its mission pad.
    got = _controls(emu)
    assert all(sdk_ok(r.text) and r.in_range for r in got), [r.text for r in got]
    assert all(r.reply == "ok" for r in got), [(r.text, r.reply) for r in got]
    texts = [r.text for r in got]
    assert texts[:3] == ["command", "mon", "mdirection 0"]
    assert texts.count("takeoff") == 1 and texts.count("land") == 1
    mid = next(b.mission_pad for b in testbed.buildings if b.id == dst)
    assert re.fullmatch(rf"go 0 0 \d+ \d+ m{mid}", texts[-2]) and texts[-1] == "land", texts

    # The flight log, written as it flew.
    log = Path(out["flight_log"])
    assert log.parent == tmp_path / "flights" and log.is_file()
    records = read_log(log)
    kinds = [r["kind"] for r in records]
    assert kinds[0] == "start" and kinds[-1] == "summary"
    assert records[0]["plan"]["path"] == planned["path"]
    assert records[0]["vehicle"] == emu.url
    legs = [(r["frm"], r["to"]) for r in records if r["kind"] == "leg_started"]
    assert legs == list(itertools.pairwise(planned["path"]))
    assert [r["node"] for r in records if r["kind"] == "delivered"] == [dst]
    assert records[-1]["delivered"] is True and records[-1]["path"] == out["path"]
    assert out["events"] >= sum(k not in ("start", "summary", "link_lag") for k in kinds)
    # How far the emulator's time ran ahead of the state packets the link had (vehicle s).
    lag = next(r for r in records if r["kind"] == "link_lag")
    # sampled at every runner event (how many depends on the machine's load): at least one
    # per leg flown
    assert lag["speedup"] == SPEEDUP and lag["samples"] >= len(legs)
    assert 0.0 <= lag["mean_s"] <= lag["p95_s"] <= lag["max_s"] < 10.0

    # ``skyway logs show ID`` prints it (rich: wide enough for the header on one line).
    monkeypatch.setenv("COLUMNS", "200")
    assert main(["logs", "show", log.stem]) == 0
    text = capsys.readouterr().out
    assert f"{log.stem}  {src} -> {dst}  vehicle {emu.url}" in text, text
    assert "outcome: delivered" in text
    assert main(["logs", "show", log.stem, "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["outcome"] == "delivered" and shown["stops"] == []
    assert shown["events"]["leg_started"] == len(planned["path"]) - 1
    assert shown["events"]["delivered"] == 1
    assert shown["planned_s"] == pytest.approx(planned["arrive_s"] - planned["depart_s"])
    assert shown["flown_s"] > 0


# A Tello EDU on a worn pack at a careful indoor cruise. On tello-edu itself no plan on the test
# bed ever stops to charge: its longest delivery drains 0.0025 SoC, less than one stop's landing
# and take-off (stop_soc 0.01), so a stop always costs more than it brings. Four times the drain
# at a quarter of the speed (0.012 SoC a metre) makes the hops past a stop worth more than it.
WORN = dataclasses.replace(PROFILES["tello-edu"], name="tello-worn", speed_mps=0.25,
                           drain_per_s=0.003, charge_per_s=0.002)


def _worn_drone(tmp_path: Path) -> Path:
    drone = tmp_path / "tello-worn.json"
    drone.write_text(json.dumps(WORN.to_json()), encoding="utf-8")
    assert load_profile(drone) == WORN
    return drone


# fly plans to reserve + 0.1; from 0.22 to 0.238 the plan must charge on the way
LOW = ("A", "H", "0.23")


def _fly_low(drone: Path, url: str, speedup: float) -> int:
    src, dst, soc = LOW
    return main(["fly", "--map", "testbed", "--drone", str(drone), "--vehicle", url,
                 "--from", src, "--to", dst, "--soc", soc, "--speedup", str(speedup), "--json"])


def _stayed_landed(
    rc: int, cap: Any, pads: dict[str, tuple[float, float, float]],
) -> tuple[str, list[dict[str, Any]]]:
    """What ``fly`` printed and logged when the Tello had to stay at its charging stop: the
    stop's node and the flight log's records."""
    assert cap.out, cap.err
    out = json.loads(cap.out)
    records = read_log(Path(out["flight_log"]))
    plan = records[0]["plan"]
    # The plan needs a charging stop on a pad with a mission pad.
    assert plan["feasible"] and plan["stops"], plan
    first = plan["stops"][0]
    stop, charge_s = first["node"], float(first["charge_s"])
    assert charge_s > 0 and stop in pads, plan

    assert rc == 4, cap.err
    err = cap.err.strip().splitlines()
    assert len(err) == 1, err
    assert re.search(rf"\b(at|from) {stop}\b", err[0]), err
    assert re.search(r"swap\w* (the )?battery", err[0]), err
    assert out["delivered"] is False and out["outcome"] == "aborted"
    assert out["path"] == plan["path"][: plan["path"].index(stop) + 1]
    # The stop as flown: the planned charge time waited, the battery as it landed.
    assert [s["node"] for s in out["stops"]] == [stop]
    flown = out["stops"][0]
    assert flown["depart_s"] - flown["arrive_s"] >= charge_s - 0.5
    # no charge and no reset: the pack as it landed (to the whole percent the Tello reports;
    # the touchdown reading may come from a state packet sent just before the motors stopped)
    assert flown["soc_arrive"] - 0.0101 <= flown["soc_depart"] <= flown["soc_arrive"]

    # The events: landed at the stop, waited the charge time, reported that the Tello cannot
    # charge or reset its battery, then no plan with charging and no lift-off.
    landed = [r for r in records if r["kind"] == "stop_reached"]
    assert [r["node"] for r in landed] == [stop]
    assert landed[0]["offset_m"] <= 0.05  # the backend's estimate, re-centred on the pad
    devs = [r for r in records if r["kind"] == "deviation"
            and re.search(r"cannot charge.*reset.*battery", r["reason"])]
    assert len(devs) == 1 and devs[0]["node"] == stop, records
    assert devs[0]["t"] >= landed[0]["t"] + charge_s - 0.5
    after = records[records.index(devs[0]):]
    assert not any(r["kind"] in ("leg_started", "delivered") for r in after)
    for r in records:
        if r["kind"] == "replanned":  # a replan may not count on charging
            assert all(float(s["charge_s"]) == 0 for s in r["plan"]["stops"]), r
    aborted = [r for r in records if r["kind"] == "aborted"]
    assert len(aborted) == 1 and aborted[0]["node"] == stop
    assert records[-1]["kind"] == "summary" and records[-1]["outcome"] == "aborted"
    # Never below the reserve, as the runner measured it.
    assert min(_socs(records)) >= WORN.reserve and out["min_soc"] >= WORN.reserve
    return stop, records


@pytest.mark.slow  # real UDP and the emulator's own clock: wall time
def test_tello_cannot_charge_so_it_stays_landed_at_the_stop(
    testbed: CityMap, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """A low battery makes the plan charge on the way; a Tello cannot, nor reset its estimate:
    it waits the planned charge time, reports it, finds no plan without charging and stays
    landed on the stop's pad (exit 4), never below the reserve."""
    monkeypatch.setenv("SKYWAY_DATA_DIR", str(tmp_path))
    drone = _worn_drone(tmp_path)
    pads = _pads_cm(testbed)
    # After each reply the backend waits for two fresh state packets: wall time, which a
    # speedup turns into hovering. At 10 Hz and 20x each wait would hover 4 s of the worn pack
    # away; at 50 Hz and 5x, 0.2 s. And a Tello lands by itself after 15 s without a
    # command: at 5x the ground station may stall for 3 wall seconds (a loaded machine's
    # scheduler, another build beside it) before it does.
    speedup = LOW_SPEEDUP
    emu = _emulator(testbed, LOW[0], profile=WORN, soc=float(LOW[2]), speedup=speedup,
                    state_hz=50.0)
    with emu:
        rc = _fly_low(drone, emu.url, speedup)
    stop, _records = _stayed_landed(rc, capsys.readouterr(), pads)
    # The emulator's pack never went below the reserve (it only drains: now is its lowest).
    assert emu.soc >= WORN.reserve
    # The emulator's drone stands on the stop's pad; it took off once, at the source.
    assert _on_pad(emu, pads[stop]), emu.position
    got = _controls(emu)
    texts = [r.text for r in got]
    assert texts.count("takeoff") == 1 and texts[-1] == "land", texts
    assert all(sdk_ok(r.text) and r.in_range for r in got), texts
    assert emu.events == [], timeline(emu.log)


@pytest.mark.slow  # real UDP and the emulator's own clock: wall time
def test_the_same_against_a_skyway_sim_tello_process(
    testbed: CityMap, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``skyway sim tello --drone PATH --soc X`` in its own process (its stock 10 Hz state),
    ``skyway fly`` with the same ``--soc``: the same stay at the stop."""
    monkeypatch.setenv("SKYWAY_DATA_DIR", str(tmp_path))
    drone = _worn_drone(tmp_path)
    host, speedup = f"127.0.0.{next(_hosts)}", LOW_SPEEDUP
    mid = next(b.mission_pad for b in testbed.buildings if b.id == LOW[0])
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs", "sim", "tello", "--host", host, "--drone", str(drone),
         "--soc", LOW[2], "--start-pad", str(mid), "--speedup", str(speedup), "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        assert proc.stdout is not None
        url = proc.stdout.readline().strip()
        if url != f"tello:{host}:18889":
            proc.kill()
            pytest.fail(f"skyway sim tello printed {url!r}: {proc.communicate()[1]}")
        rc = _fly_low(drone, url, speedup)
    finally:
        proc.terminate()
        proc.wait(timeout=5)
    _stayed_landed(rc, capsys.readouterr(), _pads_cm(testbed))
