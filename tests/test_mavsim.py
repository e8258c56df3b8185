"""The loopback MAVLink simulator as a vehicle: third-party GCS, AUTO missions, fence, failsafes,
arming checks, fuzzing and the ``skyway sim mavlink`` command."""

from __future__ import annotations

import asyncio
import math
import os
import random
import re
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links import CommandDenied, LandedState, LinkError, PadSpec, VehicleOptions, open_vehicle
from links.mavlink import MavlinkVehicle, MissionItem
from links.mavsim import MavSim
from planners.energy import PROFILES
from tests.helpers_autopilot import (
    Autopilot,
    auto_disarm,
    boot_sequence,
    fly_frames,
    home_requests,
    wait_ready,
)
from tests.helpers_net import free_port

PROFILE = PROFILES["cbd-demo"]
SPEEDUP = 20.0


def wait_for(pred: object, timeout: float, what: str) -> None:
    assert callable(pred)
    end = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.02)


@pytest.fixture
def sim() -> Iterator[MavSim]:
    port = free_port()
    s = MavSim(f"udpout:127.0.0.1:{port}", profile=PROFILE, speedup=SPEEDUP, ready_after_s=1.0,
               pads=(PadSpec(60.0, 40.0, 20.0, radius_m=3.0),))
    with s:
        yield s


@pytest.fixture
def gcs(sim: MavSim) -> Iterator[mavutil.mavfile]:
    """A plain pymavlink client (not our backend) on the simulator's port."""
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{sim.port}", source_system=255)
    assert conn.wait_heartbeat(timeout=5) is not None
    conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    yield conn
    conn.close()


TEXTS: list[str] = []


def command(conn: mavutil.mavfile, cmd: int, *params: float) -> int:
    """COMMAND_LONG and its ack's MAV_RESULT; STATUSTEXTs seen meanwhile go to TEXTS."""
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, cmd, 0, *p)
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        m = conn.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=0.2)
        if m is None:
            continue
        if m.get_type() == "STATUSTEXT":
            TEXTS.append(m.text)
        elif m.command == cmd:
            return int(m.result)
    raise AssertionError(f"no ack for {cmd}")


@pytest.mark.slow
def test_mavproxy_flies_the_simulator(sim: MavSim, tmp_path: Path) -> None:
    """A third-party GCS (MAVProxy's command line) connects, arms, takes off, goes, lands."""
    pytest.importorskip("MAVProxy", reason="MAVProxy: pip install --no-deps MAVProxy")
    exe = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) or shutil.which(
        "mavproxy.py"
    )
    assert exe is not None
    proc = subprocess.Popen(
        [sys.executable, exe, f"--master=udpin:127.0.0.1:{sim.port}", "--nodtr",
         "--default-modules=mode,cmdlong,arm,param", f"--state-basedir={tmp_path}"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "HOME": str(tmp_path)},
    )
    assert proc.stdin is not None
    s = sim.copter.state

    def say(line: str) -> None:
        assert proc.stdin is not None
        proc.stdin.write(line + "\n")
        proc.stdin.flush()

    try:
        wait_for(lambda: sim.stats["rx"] > 0 and sim.autopilot.gcs_seen_s is not None, 15.0,
                 "MAVProxy heartbeat")
        wait_for(lambda: sim.copter.ready, 5.0, "EKF ready")
        say("mode guided")
        wait_for(lambda: s.mode == "GUIDED", 5.0, "GUIDED")
        say("arm throttle")
        wait_for(lambda: s.armed, 5.0, "armed")
        say("takeoff 10")
        wait_for(lambda: s.landed is LandedState.IN_AIR and abs(s.z - 10.0) < 0.5, 10.0,
                 "at 10 m")
        lat, lon, _ = sim.frame.to_geodetic(60.0, 40.0, 0.0)
        say(f"guided {lat:.7f} {lon:.7f} 30")
        wait_for(lambda: math.dist((s.x, s.y, s.z), (60.0, 40.0, 30.0)) < 1.0, 10.0, "goto")
        say("mode land")
        wait_for(lambda: s.landed is LandedState.ON_GROUND, 10.0, "landed")
        assert s.z == 20.0 and not s.armed  # on the pad's roof, auto-disarmed
        assert math.hypot(s.x - 60.0, s.y - 40.0) < 1.5
    finally:
        proc.kill()
        out = proc.communicate(timeout=5)[0]
    assert "Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED" in out


@pytest.mark.slow
def test_arming_refused_until_ready_and_below_reserve() -> None:
    """As on SITL: an arm in GUIDED before the position estimate fails with ArduPilot's text;
    one below the battery reserve fails too; then it arms."""
    port = free_port()
    with MavSim(f"udpout:127.0.0.1:{port}", profile=PROFILE, speedup=5.0, ready_after_s=20.0) as s:
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
        try:
            # stream requests made while the heartbeat says BOOT are lost, as on SITL
            hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5,
                                 condition="HEARTBEAT.system_status!=1")
            assert hb is not None
            assert command(conn, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                           mavlink.MAVLINK_MSG_ID_SYS_STATUS, 1e5) == 0
            sys_status = conn.recv_match(type="SYS_STATUS", blocking=True, timeout=2)
            assert not sys_status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_GPS
            assert command(conn, mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == mavlink.MAV_RESULT_ACCEPTED
            # the EKF origin is set (GPS and AHRS bits up), the position estimate is not
            wait_for(lambda: s.autopilot.ekf_origin is not None, 10.0, "the EKF origin")
            TEXTS.clear()
            res = command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            assert res == mavlink.MAV_RESULT_FAILED
            assert "Arm: Need Position Estimate" in TEXTS
            conn.recv_match(type="SYS_STATUS", blocking=True, timeout=2)
            sys_status = conn.recv_match(type="SYS_STATUS", blocking=True, timeout=2)
            health = sys_status.onboard_control_sensors_health
            assert not health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
            assert not s.copter.state.armed
            wait_for(lambda: s.autopilot.position_ok, 10.0, "the position estimate")
            assert command(conn, mavlink.MAV_CMD_BATTERY_RESET, 255, 5) == 0
            TEXTS.clear()
            assert command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 4  # FAILED
            assert any("Battery" in t for t in TEXTS)
            assert command(conn, mavlink.MAV_CMD_BATTERY_RESET, 255, 80) == 0
            assert command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            assert s.copter.state.armed
            assert command(conn, 31999) == mavlink.MAV_RESULT_UNSUPPORTED
        finally:
            conn.close()


@pytest.mark.slow
def test_auto_mission_executes(sim: MavSim) -> None:
    url = f"mavlink:udpin:127.0.0.1:{sim.port}"
    reached: list[int] = []

    async def go() -> None:
        v = open_vehicle(url, VehicleOptions(profile=PROFILE))
        assert isinstance(v, MavlinkVehicle)
        await v.connect(timeout_s=10.0)
        try:
            await v.missions.upload_mission([
                MissionItem(mavlink.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 15.0),
                MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, 30.0, 0.0, 15.0),
                MissionItem(mavlink.MAV_CMD_NAV_LOITER_TIME, 30.0, 30.0, 25.0, param1=10.0),
                MissionItem(mavlink.MAV_CMD_NAV_LAND, 60.0, 40.0, 0.0),
            ])
            await v.arm()
            await v.set_mode("AUTO")
            s = sim.copter.state
            max_z = 0.0
            end = time.monotonic() + 15.0
            while time.monotonic() < end:
                max_z = max(max_z, s.z)
                if s.landed is LandedState.ON_GROUND and sim.mission_seq >= 4:
                    break
                await asyncio.sleep(0.02)
            reached.append(sim.mission_seq)
            assert s.landed is LandedState.ON_GROUND and not s.armed
            assert math.hypot(s.x - 60.0, s.y - 40.0) < 1.0 and s.z == 20.0  # on the pad
            assert 24.0 < max_z < 26.0  # climbed to the loiter item's height
        finally:
            await v.close()

    asyncio.run(go())
    assert reached == [4]


@pytest.mark.slow
def test_fence_refuses_targets_inside_and_brakes(sim: MavSim, gcs: mavutil.mavfile) -> None:
    sim.copter.set_fence([[(100.0, -50.0), (200.0, -50.0), (200.0, 50.0), (100.0, 50.0)]])
    assert command(gcs, mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == 0
    wait_for(lambda: sim.copter.ready, 5.0, "ready")
    assert command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert command(gcs, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 20) == 0
    s = sim.copter.state
    wait_for(lambda: s.landed is LandedState.IN_AIR, 5.0, "airborne")
    lat, lon, _ = sim.frame.to_geodetic(150.0, 0.0, 0.0)
    res = command(gcs, mavlink.MAV_CMD_DO_REPOSITION, -1, 0, 0, 0, lat, lon, 20)
    assert res == mavlink.MAV_RESULT_DENIED
    lat, lon, _ = sim.frame.to_geodetic(300.0, 0.0, 0.0)
    assert command(gcs, mavlink.MAV_CMD_DO_REPOSITION, -1, 0, 0, 0, lat, lon, 20) == 0
    wait_for(lambda: s.mode == "BRAKE" and s.speed_mps < 0.05, 10.0, "braked")
    assert 85.0 < s.x < 100.0  # stopped short of the zone's western edge
    # heartbeats queued before the brake are still in the socket (1 Hz of vehicle time)
    hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=2,
                        condition="HEARTBEAT.custom_mode==17")
    assert hb is not None and hb.custom_mode == 17


@pytest.mark.parametrize(("enable", "mode"), [(1, "RTL"), (5, "LAND")])
@pytest.mark.slow
def test_gcs_heartbeat_loss_triggers_the_failsafe(enable: int, mode: str) -> None:
    """FS_GCS_ENABLE (1: RTL, 5: LAND) after FS_GCS_TIMEOUT vehicle seconds without a GCS
    heartbeat, with ArduPilot's STATUSTEXT; off by default, as on SITL."""
    port = free_port()
    with MavSim(f"udpout:127.0.0.1:{port}", profile=PROFILE, speedup=SPEEDUP, ready_after_s=0.5,
                start=(10.0, 10.0, 0.0)) as s:
        assert s.params["FS_GCS_ENABLE"] == 0
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)

        def beat() -> bool:
            conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            return s.autopilot.position_ok

        try:
            conn.wait_heartbeat(timeout=5)
            for name, value in (("FS_GCS_ENABLE", enable), ("FS_GCS_TIMEOUT", 40.0)):
                conn.mav.param_set_send(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
                pv = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=2)
                assert pv is not None and pv.param_id == name and pv.param_value == value
            assert command(conn, mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == 0
            wait_for(beat, 5.0, "ready")
            assert command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            beat()
            TEXTS.clear()
            assert command(conn, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 20) == 0
            st = s.copter.state
            # no more GCS heartbeats: after 40 vehicle seconds (1 s wall) the failsafe acts
            wait_for(lambda: s.copter.mode == mode, 5.0, mode)
            assert st.landed is not LandedState.ON_GROUND and st.z > 5.0
            text = conn.recv_match(type="STATUSTEXT", blocking=True, timeout=2,
                                   condition="STATUSTEXT.text=='GCS Failsafe'")
            assert text is not None and text.severity == mavlink.MAV_SEVERITY_WARNING
            wait_for(lambda: st.landed is LandedState.ON_GROUND, 15.0, "landed")
            assert not st.armed
            if mode == "RTL":
                assert math.hypot(st.x - 10.0, st.y - 10.0) < 1.0  # at home
        finally:
            conn.close()


@pytest.mark.slow
def test_battery_failsafe_with_drain_param(sim: MavSim, gcs: mavutil.mavfile) -> None:
    gcs.mav.param_set_send(1, 1, b"SIM_DRAIN_FACTOR", 30.0, mavlink.MAV_PARAM_TYPE_REAL32)
    pv = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=2)
    assert pv is not None and pv.param_id == "SIM_DRAIN_FACTOR" and pv.param_value == 30.0
    assert command(gcs, mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == 0
    wait_for(lambda: sim.copter.ready, 5.0, "ready")
    assert command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert command(gcs, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 50) == 0
    st = sim.copter.state
    wait_for(lambda: sim.copter.mode == "LAND", 5.0, "battery failsafe LAND")
    assert st.soc < PROFILE.reserve and st.z < 50.0
    wait_for(lambda: st.landed is LandedState.ON_GROUND, 10.0, "landed")
    gcs.mav.param_request_list_send(1, 1)
    names = set()
    while (m := gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)) is not None:
        names.add(m.param_id)
    assert {"SIM_DRAIN_FACTOR", "SYSID_THISMAV", "FS_GCS_ENABLE"} <= names


@pytest.mark.slow
def test_simulator_survives_fuzz(sim: MavSim, gcs: mavutil.mavfile) -> None:
    rng = random.Random(7)
    codec = mavlink.MAVLink(None, srcSystem=255, srcComponent=0)
    frame = codec.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0,
                                      0, 0, 0).pack(codec)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for i in range(300):
            data = bytearray(rng.randbytes(rng.randint(1, 400)))
            if i % 2:
                bad = bytearray(frame)
                bad[rng.randrange(1, len(bad))] ^= 1 << rng.randrange(8)
                data += bad
            s.sendto(bytes(data), sim.address)
    wait_for(lambda: sim.stats["bad"] > 100, 5.0, "garbage parsed")
    seen = [-1]

    def drained() -> bool:  # the socket buffer may drop datagrams until it is read empty
        time.sleep(0.1)
        done = sim.stats["bad"] == seen[0]
        seen[0] = sim.stats["bad"]
        return done

    wait_for(drained, 5.0, "garbage drained")
    assert not sim.copter.state.armed  # no corrupted arm command got through
    assert sim._thread is not None and sim._thread.is_alive()
    assert command(gcs, mavlink.MAV_CMD_DO_SET_MODE, 1, 5) == mavlink.MAV_RESULT_ACCEPTED


@pytest.mark.slow
def test_cli_prints_url_first_and_serves() -> None:
    # Port 0: the simulator binds a port of its own and its first line must name it (a port
    # picked here could be taken by a parallel test before the simulator binds it).
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs", "sim", "mavlink", "--listen", "tcpin:127.0.0.1:0",
         "--speedup", "20", "--map", "testbed", "--ready-after", "0.5"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline().strip()
        assert re.fullmatch(r"mavlink:tcp:127\.0\.0\.1:[1-9][0-9]*", first), first

        async def go() -> None:
            v = open_vehicle(first, VehicleOptions(profile=PROFILE))
            await v.connect(timeout_s=10.0)
            try:
                t = v.telemetry
                assert t is not None and t.link_ok and t.mode == "STABILIZE"
                await v.arm()
                assert v.telemetry is not None and v.telemetry.armed
            finally:
                await v.close()

        asyncio.run(go())
    finally:
        proc.terminate()
        proc.wait(timeout=5)


@pytest.mark.parametrize(
    ("args", "culprit"),
    [
        (["--listen", "serial:/dev/ttyS0"], "--listen"),
        (["--home", "95,0"], "--home"),
        (["--speedup", "0"], "--speedup"),
        (["--speedup", "100000"], "limit"),
        (["--ready-after", "-1"], "--ready-after"),
    ],
)
def test_cli_bad_input_exits_2(
    args: list[str], culprit: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from gcs.cli import main

    assert main(["sim", "mavlink", *args]) == 2
    err = capsys.readouterr().err
    assert culprit in err and "Traceback" not in err
    assert err.count("\n") == 1


@pytest.mark.slow
def test_goto_into_fence_via_backend_raises(sim: MavSim) -> None:
    sim.copter.set_fence([[(40.0, -20.0), (80.0, -20.0), (80.0, 20.0), (40.0, 20.0)]])

    async def go() -> None:
        v = open_vehicle(f"mavlink:udpin:127.0.0.1:{sim.port}", VehicleOptions(profile=PROFILE))
        await v.connect(timeout_s=10.0)
        try:
            await v.arm()
            await v.takeoff(10.0)
            with pytest.raises(LinkError, match="BRAKE"):
                await v.goto(150.0, 0.0, 10.0)
            t = v.telemetry
            assert t is not None and 20.0 < t.x < 40.0
            with pytest.raises(CommandDenied):
                await v.disarm()  # flying
        finally:
            await v.close()

    asyncio.run(go())


# --- faithful to ArduCopter SITL (the same scenarios run on SITL in tests/sitl/) ---------------
def _autopilot(sim: MavSim) -> Autopilot:
    return Autopilot.connect(sim.url.removeprefix("mavlink:"))


@pytest.mark.slow
def test_boot_sequence_is_sitls() -> None:
    """Heartbeats only until asked; an early arm refused with ArduPilot's text; the EKF origin
    and the pre-arm bit (in STABILIZE) before the position estimate; EKF flags none ->
    attitude/velocity -> position; GLOBAL_POSITION_INT zeros before the GPS fix; home 584 m."""
    from links.mavsim_autopilot import SITL_BOOT_S

    with MavSim("tcpin:127.0.0.1:0", profile=PROFILE, speedup=5.0,  # GPS fix 1.9 s wall in
                ready_after_s=SITL_BOOT_S) as sim:
        ap = _autopilot(sim)
        try:
            rec = boot_sequence(ap, timeout_s=20.0)
        finally:
            ap.close()
    assert rec.telemetry_before_asking == []
    assert rec.early_arm == mavlink.MAV_RESULT_FAILED and rec.early_arm_texts
    assert rec.origin_arm == mavlink.MAV_RESULT_FAILED
    assert "Arm: Need Position Estimate" in rec.origin_arm_texts
    assert rec.milestones == ["origin", "prearm", "position"]
    assert rec.ekf_flags[-2:] == [0xA7, 0x33F]
    assert rec.zero_position_first and not rec.position_before_gps
    assert rec.origin_alt_m == pytest.approx(584.0) and rec.home_alt_m == pytest.approx(584.0)
    texts = [t for _, t in ap.texts]
    order = ["EKF3 IMU0 initialised", "EKF3 IMU0 origin set", "EKF3 IMU0 is using GPS"]
    assert [texts.index(t) for t in order] == sorted(texts.index(t) for t in order)


@pytest.mark.slow
def test_frames_of_position_targets_are_sitls() -> None:
    """RELATIVE_ALT targets above home, GLOBAL_INT in AMSL, LOCAL_NED from the EKF origin
    (where it booted, here 25 m east of the map origin, on a home 584 m AMSL)."""
    with MavSim("tcpin:127.0.0.1:0", profile=PROFILE, speedup=SPEEDUP, ready_after_s=2.0,
                start=(25.0, 0.0, 0.0)) as sim:
        ap = _autopilot(sim)
        try:
            wait_ready(ap, 10.0)
            where = fly_frames(ap)
            home = ap.last["HOME_POSITION"]
            g = ap.last["GLOBAL_POSITION_INT"]
        finally:
            ap.close()
        s = sim.copter.state
    assert home.altitude == pytest.approx(584_000, abs=10)
    assert where["relative"][:2] == pytest.approx((15.0, 30.0), abs=1.0)
    assert where["amsl"][0] == pytest.approx(20.0, abs=0.5)
    assert where["local_ned"] == pytest.approx((8.0, 10.0, 0.0, -8.0), abs=1.0)
    assert g.alt / 1000 == pytest.approx(584.0 + s.z, abs=0.2)  # AMSL
    assert (s.x, s.y) == pytest.approx((25.0, 10.0), abs=1.0)  # NED is from the boot point


@pytest.mark.slow
def test_set_gps_global_origin_is_ignored_once_set_and_terrain_frame_is_amsl() -> None:
    with MavSim("tcpin:127.0.0.1:0", profile=PROFILE, speedup=SPEEDUP, ready_after_s=1.0) as sim:
        ap = _autopilot(sim)
        try:
            wait_ready(ap, 10.0)
            before = sim.autopilot.ekf_origin
            ap.conn.mav.set_gps_global_origin_send(1, int(-35.0e7), int(149.0e7), 100_000, 0)
            ap.pump(0.3)
            assert sim.autopilot.ekf_origin == before
            assert ap.last["GPS_GLOBAL_ORIGIN"].latitude == round(sim.origin.lat * 1e7)
            ap.set_mode(4)
            assert ap.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            assert ap.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0) == 0
            ap.wait(lambda: sim.copter.state.landed is LandedState.IN_AIR, 10.0, "airborne")
            home = ap.last["HOME_POSITION"]
            # 12 m "above terrain": SITL has no terrain data and flies it into the ground
            ap.conn.mav.set_position_target_global_int_send(
                0, 1, 1, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, 0b110111111000,
                home.latitude, home.longitude, 12.0, 0, 0, 0, 0, 0, 0, 0, 0)
            ap.wait(lambda: sim.copter.state.landed is LandedState.ON_GROUND, 10.0, "ground")
            assert sim.copter.state.armed  # a GUIDED touchdown: armed until DISARM_DELAY
            ap.wait(lambda: not ap.armed, 5.0, "the auto-disarm")
        finally:
            ap.close()


@pytest.mark.slow
def test_auto_disarm_after_disarm_delay_on_the_ground() -> None:
    with MavSim("tcpin:127.0.0.1:0", profile=PROFILE, speedup=SPEEDUP, ready_after_s=1.0) as sim:
        ap = _autopilot(sim)
        try:
            wait_ready(ap, 10.0)
            delay, texts = auto_disarm(ap)
        finally:
            ap.close()
    assert delay == pytest.approx(10.0, abs=2.0)  # vehicle seconds (DISARM_DELAY), +- jitter
    assert "Disarming motors" in texts


def test_battery_only_drains_and_resets_by_default() -> None:
    sim = MavSim("udpin:127.0.0.1:0", profile=PROFILE)
    assert sim.params["SIM_PAD_CHARGE"] == 0 and sim.params["SIM_BATT_RESET"] == 1
    assert MavSim("udpin:127.0.0.1:0", battery="charges").params["SIM_PAD_CHARGE"] == 1
    assert sim.origin.alt == 584.0


def test_speedup_above_the_limit_is_refused() -> None:
    from links.mavsim import MAX_SPEEDUP, SpeedupTooHigh

    MavSim("udpin:127.0.0.1:0", speedup=MAX_SPEEDUP)
    with pytest.raises(SpeedupTooHigh, match=f"limit of {MAX_SPEEDUP:g}x"):
        MavSim("udpin:127.0.0.1:0", speedup=MAX_SPEEDUP * 1.5)


@pytest.mark.slow
def test_tcp_boot_waits_for_the_first_client_and_zero_boot_is_ready_at_once() -> None:
    """As SITL: over TCP the boot starts when the first client connects. ``ready_after_s=0``
    (the fast mode) has the position estimate, home and origin from the first moment."""
    with MavSim("tcpin:127.0.0.1:0", profile=PROFILE, speedup=SPEEDUP) as sim:
        time.sleep(0.3)  # 6 vehicle seconds of a 3 s boot, if it were running
        assert sim.copter.state.time_s == 0.0 and not sim.autopilot.position_ok
        ap = _autopilot(sim)
        try:
            ap.wait(lambda: sim.autopilot.position_ok, 5.0, "the boot once connected")
        finally:
            ap.close()
    fast = MavSim("udpin:127.0.0.1:0", profile=PROFILE, ready_after_s=0.0)
    assert fast.autopilot.position_ok and fast.autopilot.home_set
    assert fast.autopilot.ekf_origin == (0.0, 0.0, 0.0)


def _upload_mission(ap: Autopilot, items: list[tuple[int, int, float, float, float, float]]) -> int:
    """Upload (frame, command, param1, x, y, z) items over the mission protocol (seq 0 is
    home); the MISSION_ACK's result."""
    conn = ap.conn
    conn.mav.mission_count_send(1, 1, len(items), mavlink.MAV_MISSION_TYPE_MISSION)
    sent = 0
    end = time.monotonic() + 10.0
    while time.monotonic() < end:
        m = conn.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"],
                            blocking=True, timeout=0.5)
        if m is None:
            continue
        if m.get_type() == "MISSION_ACK":
            assert sent == len(items)
            return int(m.type)
        frame, cmd, p1, lat, lon, z = items[m.seq]
        conn.mav.mission_item_int_send(1, 1, m.seq, frame, cmd, 0, 1, p1, 0, 0, 0,
                                       round(lat * 1e7), round(lon * 1e7), z,
                                       mavlink.MAV_MISSION_TYPE_MISSION)
        sent = max(sent, m.seq + 1)
    raise AssertionError("mission upload timed out")


@pytest.mark.slow
def test_auto_mission_items_in_amsl_and_relative_frames() -> None:
    """Mission items in MAV_FRAME_GLOBAL_INT are AMSL and in GLOBAL_RELATIVE_ALT_INT above
    home (584 m AMSL here), as SITL reads them."""
    with MavSim("tcpin:127.0.0.1:0", profile=PROFILE, speedup=SPEEDUP, ready_after_s=0.5) as sim:
        ap = _autopilot(sim)
        f = sim.frame
        try:
            wait_ready(ap, 10.0)
            home = f.to_geodetic(0.0, 0.0, 0.0)
            a, b = f.to_geodetic(30.0, 0.0, 0.0), f.to_geodetic(30.0, 30.0, 0.0)
            rel, amsl = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_INT
            items = [
                (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, home[0], home[1],
                 584.0),
                (rel, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 10.0),
                (amsl, mavlink.MAV_CMD_NAV_WAYPOINT, 0, a[0], a[1], 584.0 + 25.0),
                (rel, mavlink.MAV_CMD_NAV_LOITER_TIME, 20.0, b[0], b[1], 15.0),
                (rel, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0.0),
            ]
            assert _upload_mission(ap, items) == mavlink.MAV_MISSION_ACCEPTED
            ap.set_mode(4)
            assert ap.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            ap.set_mode(3)  # AUTO
            s = sim.copter.state
            highest = 0.0

            def at_b() -> bool:
                nonlocal highest
                highest = max(highest, s.z)
                return sim.mission_seq == 3 and math.dist((s.x, s.y), (30.0, 30.0)) < 1.0

            ap.wait(at_b, 20.0, "the loiter item")
            assert 24.0 < highest < 26.0  # the AMSL item: 25 m above the 584 m ground
            assert s.z == pytest.approx(15.0, abs=0.5)  # the relative one: 15 m above home
            ap.wait(lambda: s.landed is LandedState.ON_GROUND, 30.0, "landed")
        finally:
            ap.close()


@pytest.mark.slow
def test_home_and_origin_before_and_after_they_exist() -> None:
    """As SITL: GET_HOME_POSITION fails and REQUEST_MESSAGE sends nothing before home is set;
    then HOME_POSITION and GPS_GLOBAL_ORIGIN come unasked."""
    with MavSim("tcpin:127.0.0.1:0", profile=PROFILE, speedup=5.0, ready_after_s=20.0) as sim:
        ap = _autopilot(sim)
        try:
            rec = home_requests(ap, timeout_s=10.0)
        finally:
            ap.close()
    assert rec.get_home_early == mavlink.MAV_RESULT_FAILED
    assert rec.request_home_early == mavlink.MAV_RESULT_ACCEPTED and not rec.home_sent_early
    assert rec.announced == ["GPS_GLOBAL_ORIGIN", "HOME_POSITION"]
    assert rec.get_home_late == mavlink.MAV_RESULT_ACCEPTED


@pytest.mark.slow
def test_loiter_without_rc_sinks_and_lands_brake_holds() -> None:
    """As on SITL, where no RC means a low throttle: LOITER descends and lands (and the
    auto-disarm follows); BRAKE holds its height."""
    with MavSim("tcpin:127.0.0.1:0", profile=PROFILE, speedup=SPEEDUP, ready_after_s=0.5) as sim:
        ap = _autopilot(sim)
        s = sim.copter.state
        try:
            wait_ready(ap, 10.0)
            ap.set_mode(4)
            assert ap.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            assert ap.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 20.0) == 0
            ap.wait(lambda: s.landed is LandedState.IN_AIR and s.z > 19.5, 10.0, "at 20 m")
            ap.set_mode(17)  # BRAKE
            t0 = s.time_s
            ap.wait(lambda: s.time_s > t0 + 10.0, 5.0, "10 s in BRAKE")
            assert s.z == pytest.approx(20.0, abs=0.5)
            ap.set_mode(5)  # LOITER
            ap.wait(lambda: s.landed is LandedState.ON_GROUND, 15.0, "sank and landed")
            ap.wait(lambda: not ap.armed, 5.0, "the auto-disarm")
        finally:
            ap.close()
