"""The MAVLink client and the runner on a real ArduCopter (SITL), one booted instance shared in
file order: cold boot, a refused arm, take-off and gotos, the fence, a two-stop delivery, and
a ground station killed mid-delivery. SITL starts on the ground at the source roof's point of a
generated city (no buildings in SITL); its battery is shrunk (BATT_CAPACITY) so that the city
needs charging stops, and every flight starts from a battery reset (MAV_CMD_BATTERY_RESET).
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from gcs.cmd_fly import vehicle_options
from gcs.runner import Charging, Delivered, MissionRunner, RunnerOptions, StopReached
from gcs.vehicle_setup import choose_roof_landing, ground_start_request
from links import LandedState, open_vehicle
from links.mavlink import MavlinkVehicle
from links.vehicle import CommandDenied, StatusText
from planners.plan import Plan, Request
from planners.registry import default_planner, make_planner
from tests.sitl.conftest import Sitl, SitlFactory
from tests.sitl.helpers import (
    CAPACITY_MAH,
    GROUND_AMSL,
    city_geojson,
    city_network,
    node_home,
    small_battery_profile,
)

pytestmark = pytest.mark.xdist_group("sitl-shared")

SOURCE, DESTINATION = "b00018", "b00012"
START_SOC = 0.65  # a part-charged battery, so that the short route needs two stops
# The hover stops' brake, 2 m descent and climb and the climbs between roofs cost SITL more than
# the model prices, magnified by the shrunk battery: plan with a wider margin.
RESERVE_MARGIN = 0.15
M = mavutil.mavlink


@pytest.fixture(scope="module")
def world() -> tuple[Any, Any]:
    profile = small_battery_profile()
    return city_network(profile), profile


@pytest.fixture(scope="module")
def sitl(sitl_module_factory: SitlFactory, world: tuple[Any, Any]) -> Sitl:
    graph, _ = world
    return sitl_module_factory(home=node_home(graph, SOURCE),
                               params={"BATT_CAPACITY": CAPACITY_MAH})


def client(sitl: Sitl, graph: Any, profile: Any) -> MavlinkVehicle:
    opts = vehicle_options(graph, profile, SOURCE)
    v = open_vehicle(f"mavlink:{sitl.url}", opts)
    assert isinstance(v, MavlinkVehicle)
    return v


def test_cold_boot_connect_learns_home_and_is_ready(sitl: Sitl, world: tuple[Any, Any]) -> None:
    graph, profile = world

    async def go() -> None:
        v = client(sitl, graph, profile)
        texts: list[StatusText] = []
        t0 = time.monotonic()
        v.subscribe_status(texts.append)
        await v.connect()  # the default timeout covers a cold boot
        ready_s = time.monotonic() - t0
        try:
            st = v.state
            assert st.home is not None and st.home[2] == pytest.approx(GROUND_AMSL, abs=0.5)
            assert st.ekf_origin is not None and st.ekf_flags is not None and st.ekf_ok
            assert v.ground_amsl == pytest.approx(GROUND_AMSL, abs=0.5)
            t = v.telemetry
            assert t is not None and t.gps_ok and t.ekf_ok
            # on the ground at home: z is above home, and home is below the source roof
            src = graph.nodes[SOURCE]
            assert abs(t.z) < 0.5 and t.alt == pytest.approx(GROUND_AMSL, abs=0.5)
            assert math.hypot(t.x - src["x"], t.y - src["y"]) < 1.0
            assert choose_roof_landing(None, t, float(src["z"])).policy == "hover"
            assert v.gcs_failsafe  # FS_GCS_ENABLE / FS_GCS_TIMEOUT confirmed
            # SITL tells its boot story in STATUSTEXTs; the subscriber saw them
            assert any("EKF3" in x.text for x in texts), [x.text for x in texts]
            print(f"connect-to-ready {ready_s:.1f} s wall (cold boot, speedup {sitl.speedup:g})")
        finally:
            await v.close()

    asyncio.run(go())


def test_a_refused_arm_says_why(sitl: Sitl, world: tuple[Any, Any]) -> None:
    graph, profile = world

    async def go() -> None:
        v = client(sitl, graph, profile)
        texts: list[StatusText] = []
        v.subscribe_status(texts.append)
        await v.connect()
        try:
            await v.set_param("BATT_ARM_VOLT", 30.0)  # above the pack: a pre-arm failure
            with pytest.raises(CommandDenied, match=r"(?i)batt") as exc:
                await v.arm(timeout_s=5.0)
            assert "refused" in str(exc.value)
            await asyncio.sleep(0.2)  # the callback runs on this loop
            assert any("batt" in x.text.lower() for x in texts), [x.text for x in texts]
        finally:
            await v.set_param("BATT_ARM_VOLT", 0.0)
            await v.close()

    asyncio.run(go())


def test_fly_prints_the_autopilots_refusal(sitl: Sitl, world: tuple[Any, Any],
                                          tmp_path: Path) -> None:
    """``skyway fly`` shows the autopilot's own words when it refuses to arm, and exits 4."""
    _, profile = world
    city = city_geojson(tmp_path / "city.geojson")
    prof = tmp_path / "drone.json"
    prof.write_text(json.dumps(profile.to_json()))
    watch = mavutil.mavlink_connection(sitl.watch_url, source_system=254)
    try:
        watch.wait_heartbeat(timeout=10)
        watch.mav.param_set_send(watch.target_system, 1, b"BATT_ARM_VOLT", 30.0,
                                 M.MAV_PARAM_TYPE_REAL32)
        assert watch.recv_match(type="PARAM_VALUE", blocking=True, timeout=5) is not None
        out = subprocess.run(
            [sys.executable, "-m", "gcs.cli", "fly", "--map", str(city), "--drone", str(prof),
             "--vehicle", f"mavlink:{sitl.url}", "--from", SOURCE, "--to", DESTINATION],
            capture_output=True, text=True, timeout=80, check=False,
        )
    finally:
        watch.mav.param_set_send(watch.target_system, 1, b"BATT_ARM_VOLT", 0.0,
                                 M.MAV_PARAM_TYPE_REAL32)
        echo = None
        deadline = time.monotonic() + 10
        while echo is None and time.monotonic() < deadline:
            m = watch.recv_match(type="PARAM_VALUE", blocking=True, timeout=1)
            if m is not None and m.param_id == "BATT_ARM_VOLT":
                echo = m
        watch.close()
    assert echo is not None and echo.param_value == 0.0, "BATT_ARM_VOLT was not restored"
    assert out.returncode == 4, out.stderr
    said = [ln for ln in out.stderr.splitlines() if ln.startswith("autopilot: ")]
    assert any("batt" in ln.lower() for ln in said), out.stderr
    assert "arm: refused" in out.stderr and "roof policy hover" in out.stderr


def test_take_off_two_gotos_and_land_within_2_m(sitl: Sitl, world: tuple[Any, Any]) -> None:
    graph, profile = world
    src = graph.nodes[SOURCE]
    x0, y0 = float(src["x"]), float(src["y"])

    async def go() -> None:
        v = client(sitl, graph, profile)
        await v.connect()
        try:
            assert await v.set_battery(1.0)
            await v.arm()
            await v.takeoff(8.0)
            for x, y, z in ((x0 + 20.0, y0, 10.0), (x0, y0, 10.0)):
                await v.goto(x, y, z, speed_mps=5.0)
                t = v.telemetry
                assert t is not None and math.dist((t.x, t.y, t.z), (x, y, z)) <= 1.0
            await v.land()
            t = v.telemetry
            assert t is not None and t.landed is LandedState.ON_GROUND
            off = math.hypot(t.x - x0, t.y - y0)
            assert off <= 2.0 and abs(t.z) < 0.5, (off, t.z)
            print(f"landed {off:.2f} m from the point, z {t.z:.2f} m")
        finally:
            await v.close()

    asyncio.run(go())


def test_no_fly_fence_uploads_and_reads_back(sitl: Sitl, world: tuple[Any, Any]) -> None:
    graph, profile = world
    rings = []
    for zone in graph.graph["no_fly"]:
        for part in getattr(zone.polygon, "geoms", [zone.polygon]):
            rings.append([(float(x), float(y)) for x, y in list(part.exterior.coords)[:-1]])
    assert rings

    async def go() -> None:
        v = client(sitl, graph, profile)
        await v.connect()
        try:
            await v.fence.upload_fence(rings)
            back = await v.fence.download_fence()
            assert [len(r) for r in back] == [len(r) for r in rings]
            for ra, rb in zip(rings, back, strict=True):
                for p, q in zip(ra, rb, strict=True):
                    assert math.dist(p, q) < 0.05  # 1e-7 degrees on the wire
            await v.fence.upload_fence([])
            assert await v.fence.download_fence() == []
        finally:
            await v.close()

    asyncio.run(go())


def test_two_stop_delivery_hovers_and_resets_the_battery(
    sitl: Sitl, world: tuple[Any, Any],
) -> None:
    graph, profile = world
    from gcs.runner import planning_profile

    req = ground_start_request(Request(source=SOURCE, destination=DESTINATION, soc=START_SOC),
                               profile,
                               float(graph.nodes[SOURCE]["z"]), RunnerOptions().clearance_m)
    plan = make_planner(default_planner(), graph,
                        planning_profile(profile, RESERVE_MARGIN)).plan(req)
    assert isinstance(plan, Plan) and len(plan.stops) == 2

    async def go() -> tuple[Any, list[Any], list[Any]]:
        v = client(sitl, graph, profile)
        await v.connect()
        try:
            assert await v.set_battery(START_SOC)
            tel = v.telemetry
            assert tel is not None
            roof = choose_roof_landing(None, tel, float(graph.nodes[SOURCE]["z"]))
            runner = MissionRunner(v, graph, profile, plan, req, planner=default_planner(),
                                   options=RunnerOptions(roof_landing=roof.policy,
                                                         reserve_margin=RESERVE_MARGIN))
            events: list[Any] = []
            runner.subscribe(events.append)
            worst: list[Any] = []
            res = await asyncio.wait_for(runner.run(), timeout=85)
            return res, events, worst
        finally:
            await v.close()

    res, events, _ = asyncio.run(go())
    assert res.delivered, "\n".join([res.reason] + [json.dumps(e.to_json()) for e in events
                                                      if e.kind not in ("progress",)])
    stops = [e for e in events if isinstance(e, StopReached)]
    assert [e.node for e in stops] == [s.node for s in plan.stops]
    for e in stops:
        planned = graph.nodes[e.node]
        assert e.offset_m <= 3.0
        assert abs(e.z - float(planned["z"])) <= 1.5  # hovering at roof height above home
    charging = [e for e in events if isinstance(e, Charging)]
    assert charging and all(e.simulated for e in charging)
    # the battery estimate was reset to the plan at each stop (BATTERY_RESET accepted)
    for s, st in zip(res.stops, plan.stops, strict=True):
        assert s.soc_depart == pytest.approx(st.soc_depart, abs=0.05)
    done = [e for e in events if isinstance(e, Delivered)]
    assert done and res.node == DESTINATION


def test_killed_ground_station_leaves_the_copter_landing(
    sitl: Sitl, world: tuple[Any, Any], tmp_path: Path,
) -> None:
    """``skyway fly`` SIGKILLed mid-delivery: the GCS failsafe it set (FS_GCS_ENABLE land)
    lands the copter; a watcher on SITL's second port sees LAND within 60 s of vehicle time."""
    _, profile = world
    city = city_geojson(tmp_path / "city.geojson")
    prof = tmp_path / "drone.json"
    prof.write_text(json.dumps(profile.to_json()))
    # whoever flew last left the copter at the destination: fly back to the source
    watch = mavutil.mavlink_connection(sitl.watch_url, source_system=254)  # no heartbeats
    fly: subprocess.Popen[str] | None = None
    try:
        watch.wait_heartbeat(timeout=10)
        watch.mav.command_long_send(watch.target_system, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 2e5, 0, 0, 0, 0, 0)
        watch.mav.command_long_send(watch.target_system, 1, M.MAV_CMD_BATTERY_RESET, 0, 0xFF,
                                    100, 0, 0, 0, 0, 0)  # the last delivery left it low
        fly = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", "fly", "--map", str(city), "--drone", str(prof),
             "--vehicle", f"mavlink:{sitl.url}", "--from", DESTINATION, "--to", SOURCE],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        t_boot = 0.0
        alt = 0.0
        mode = ""
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # until it cruises well above the ground
            m = watch.recv_match(blocking=True, timeout=0.5)
            if m is None:
                continue
            if m.get_type() == "GLOBAL_POSITION_INT":
                t_boot, alt = m.time_boot_ms / 1000.0, m.relative_alt / 1000.0
            elif m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                mode = mavutil.mode_string_v10(m)
            if alt > 8.0 and mode == "GUIDED":
                break
        assert alt > 8.0, f"the delivery never got going ({mode}, {alt:.1f} m)"
        os.kill(fly.pid, signal.SIGKILL)
        fly.wait(timeout=10)
        killed_at = t_boot
        land_at: float | None = None
        landed_at: float | None = None
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and landed_at is None:
            m = watch.recv_match(blocking=True, timeout=0.5)
            if m is None:
                continue
            if m.get_type() == "GLOBAL_POSITION_INT":
                t_boot, alt = m.time_boot_ms / 1000.0, m.relative_alt / 1000.0
            elif m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                mode = mavutil.mode_string_v10(m)
                armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                if mode in ("LAND", "RTL") and land_at is None:
                    land_at = t_boot
                if land_at is not None and not armed:
                    landed_at = t_boot
        assert land_at is not None, f"never landing: mode {mode} at {alt:.1f} m"
        assert land_at - killed_at <= 60.0
        assert landed_at is not None, f"still flying at {alt:.1f} m"
        print(f"failsafe LAND {land_at - killed_at:.1f} s and landed {landed_at - killed_at:.1f} "
              "s of vehicle time after the kill")
    finally:
        if fly is not None and fly.poll() is None:
            fly.kill()
            fly.wait(timeout=10)
        watch.close()
