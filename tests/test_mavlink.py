"""The MAVLink backend flying the loopback simulator over real UDP and TCP sockets on 127.0.0.1."""

from __future__ import annotations

import asyncio
import math
import random
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links import (
    CommandDenied,
    LandedState,
    LinkError,
    LinkLost,
    LinkTimeout,
    PadSpec,
    VehicleOptions,
    open_vehicle,
)
from links.mavlink import MavlinkVehicle, MissionItem
from links.mavsim import MavSim
from planners.energy import PROFILES, drain_rate
from tests.helpers_net import free_port

PROFILE = PROFILES["cbd-demo"]
PAD = PadSpec(x=120.0, y=-40.0, z=25.0, radius_m=3.0, name="roof")
SPEEDUP = 20.0


def endpoints(transport: str) -> tuple[str, str]:
    """(simulator listen string, vehicle URL) on a free port."""
    if transport == "udp":
        port = free_port()
        return f"udpout:127.0.0.1:{port}", f"mavlink:udpin:127.0.0.1:{port}"
    port = free_port(socket.SOCK_STREAM)
    return f"tcpin:127.0.0.1:{port}", f"mavlink:tcp:127.0.0.1:{port}"


@pytest.fixture
def sim_udp() -> Iterator[tuple[MavSim, str]]:
    listen, url = endpoints("udp")
    sim = MavSim(listen, profile=PROFILE, pads=(PAD,), speedup=SPEEDUP, ready_after_s=2.0)
    with sim:
        yield sim, url


def backend(url: str, **kw: object) -> MavlinkVehicle:
    v = open_vehicle(url, VehicleOptions(profile=PROFILE, **kw))  # type: ignore[arg-type]
    assert isinstance(v, MavlinkVehicle)
    return v


@pytest.mark.parametrize("transport", ["udp", "tcp"])
@pytest.mark.slow
def test_delivery_pattern(transport: str) -> None:
    listen, url = endpoints(transport)

    async def fly() -> None:
        sim = MavSim(
            listen, profile=PROFILE, pads=(PAD,), speedup=SPEEDUP, ready_after_s=2.0, soc=0.6,
            battery="charges",  # this pad charges (the default is SITL's, which only drains)
        )
        with sim:
            v = backend(url)
            await v.connect(timeout_s=10.0)
            try:
                assert v.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
                assert v.vehicle_type == mavlink.MAV_TYPE_QUADROTOR
                assert (v.view.target_system, v.view.target_component) == (1, 1)
                t = v.telemetry
                assert t is not None and t.soc == 0.6
                await v.arm()
                t_lift = v.telemetry.time_s  # type: ignore[union-attr]
                await v.takeoff(30.0)
                t = v.telemetry
                assert t is not None and t.armed and t.mode == "GUIDED"
                assert abs(t.z - 30.0) < 0.5
                for x, y in ((50.0, 0.0), (50.0, -40.0), (120.0, -40.0)):
                    await v.goto(x, y, 30.0, tolerance_m=1.0)
                    t = v.telemetry
                    assert t is not None
                    assert math.dist((t.x, t.y, t.z), (x, y, 30.0)) <= 1.5
                # the energy model's drain over the airborne time; SoC comes in whole % at
                # 5 Hz, so it may lag by a fifth of a wall second (8 s simulated)
                expected = 0.6 - drain_rate(PROFILE) * (t.time_s - t_lift)
                lag = drain_rate(PROFILE) * 0.3 * SPEEDUP
                assert expected - 0.02 <= t.soc <= expected + lag
                soc_air = t.soc
                await v.land()
                t = v.telemetry
                assert t is not None and t.landed is LandedState.ON_GROUND and not t.armed
                assert abs(t.z - PAD.z) < 0.05
                assert math.hypot(t.x - PAD.x, t.y - PAD.y) < 1.5
                # on the pad's charger (about 60 simulated seconds for +20 %)
                end = time.monotonic() + 10.0
                while (t := v.telemetry) is not None and t.soc <= soc_air + 0.2:
                    assert time.monotonic() < end, f"SoC stuck at {t.soc} after landing"
                    await asyncio.sleep(0.05)
                assert t is not None and not t.armed and t.landed is LandedState.ON_GROUND
                soc_charged = t.soc
                assert soc_charged > soc_air + 0.2
                await v.arm()  # charging stops once armed (16 simulated seconds: +5 % if not)
                soc_at_arm = sim.copter.state.soc
                await asyncio.sleep(0.4)
                assert sim.copter.state.soc == soc_at_arm
                soc_armed = v.telemetry.soc  # type: ignore[union-attr]
                assert soc_armed >= soc_charged
                await v.takeoff(10.0)
                t = v.telemetry
                assert t is not None and abs(t.z - (PAD.z + 10.0)) < 0.5
                await v.goto(PAD.x, PAD.y - 40.0, PAD.z + 10.0)
                await v.goto(PAD.x, PAD.y, PAD.z + 10.0)
                t = v.telemetry
                assert t is not None and t.soc < soc_armed - 0.03
                await v.land()
                t = v.telemetry
                assert t is not None and t.landed is LandedState.ON_GROUND
                assert abs(t.z - PAD.z) < 0.05
            finally:
                await v.close()

    asyncio.run(fly())


@pytest.mark.slow
def test_mission_and_fence_round_trip(sim_udp: tuple[MavSim, str]) -> None:
    sim, url = sim_udp
    items = [
        MissionItem(mavlink.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 20.0),
        MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, 40.0, 10.0, 20.0, param1=2.0),
        MissionItem(mavlink.MAV_CMD_NAV_LOITER_TIME, 40.0, -30.0, 25.0, param1=5.0),
        MissionItem(mavlink.MAV_CMD_NAV_LAND, 120.0, -40.0, 0.0),
    ]
    fence = [
        [(200.0, 200.0), (260.0, 200.0), (260.0, 260.0)],
        [(-100.0, -100.0), (-60.0, -100.0), (-60.0, -60.0), (-100.0, -60.0)],
    ]

    async def go() -> None:
        v = backend(url)
        await v.connect(timeout_s=10.0)
        try:
            await v.missions.upload_mission(items)
            back = await v.missions.download_mission()
            assert [i.command for i in back] == [i.command for i in items]
            for a, b in zip(items, back, strict=True):
                assert math.dist((a.x, a.y, a.z), (b.x, b.y, b.z)) < 0.05
                assert a.param1 == b.param1
            assert len(sim.missions[0]) == len(items) + 1  # seq 0 is home
            await v.fence.upload_fence(fence)
            got = await v.fence.download_fence()
            assert [len(r) for r in got] == [3, 4]
            for ring_a, ring_b in zip(fence, got, strict=True):
                for p, q in zip(ring_a, ring_b, strict=True):
                    assert math.dist(p, q) < 0.05
            assert sim.copter.in_fence(230.0, 220.0) and not sim.copter.in_fence(0.0, 0.0)
            await v.fence.upload_fence([])
            assert await v.fence.download_fence() == [] and sim.copter.fence == []
            # Home and the EKF origin come from the vehicle (asked for, never assumed); the
            # targets go above home (GLOBAL_RELATIVE_ALT_INT), so the map's z is the sim's.
            assert v.state.home is not None and v.state.ekf_origin is not None
            assert v.ground_amsl == pytest.approx(v.state.home[2])
            await v.arm()
            await v.takeoff(12.0)
            await v.goto(-20.0, 15.0, 14.0)
            await v.goto(25.0, -10.0, 18.0)
            s = sim.copter.state
            assert math.dist((s.x, s.y, s.z), (25.0, -10.0, 18.0)) < 1.5
        finally:
            await v.close()

    asyncio.run(go())


@pytest.mark.slow
def test_radio_dropout_mid_flight_and_reconnect() -> None:
    """The simulator stops mid-air with its state kept (a radio dropout, as the GCS sees it) and
    resumes on the same endpoint: the backend notices after its heartbeat timeout (1 s here, to
    keep the test short), re-dials TCP and carries on without re-arming. The default 3 s
    timeout against a SIGKILLed and restarted simulator process is test_links_subprocess.py."""
    listen, url = endpoints("tcp")
    sim = MavSim(listen, profile=PROFILE, speedup=SPEEDUP, ready_after_s=1.0, gcs_timeout_s=30.0)
    sim.rates[mavlink.MAVLINK_MSG_ID_HEARTBEAT] = 5.0  # so that 1 s of silence is a loss

    async def go() -> None:
        sim.start()
        v = backend(url, heartbeat_timeout_s=1.0)
        await v.connect(timeout_s=10.0)
        try:
            await v.arm()
            await v.takeoff(15.0)
            sim.stop()  # silent mid-flight
            killed = time.monotonic()
            while v.link_ok:
                await asyncio.sleep(0.02)
                assert time.monotonic() - killed < 5.0
            lost_after = time.monotonic() - killed
            assert lost_after <= 1.0 + 0.5  # the verdict is due 1 s after the last heartbeat
            t = v.telemetry
            assert t is not None and not t.link_ok and t.heartbeat_age_s >= 1.0
            with pytest.raises(LinkLost):
                await v.goto(10.0, 0.0, 15.0)
            sim.start()  # the vehicle comes back on the same endpoint
            back = time.monotonic()
            while not v.link_ok:
                await asyncio.sleep(0.02)
                assert time.monotonic() - back < 10.0
            await v.goto(10.0, 0.0, 15.0)
            t = v.telemetry
            assert t is not None and t.link_ok and abs(t.x - 10.0) < 1.0 and t.armed
        finally:
            await v.close()
            sim.stop()

    asyncio.run(go())


@pytest.mark.slow
def test_signing_rejects_unsigned_and_accepts_signed(tmp_path: Path) -> None:
    key_file = tmp_path / "key"
    key_file.write_text("correct horse battery staple\n")
    from links.mavlink import signing_key_from

    key = signing_key_from(key_file.read_bytes())
    listen, url = endpoints("udp")
    port = int(listen.rsplit(":", 1)[1])
    sim = MavSim(listen, profile=PROFILE, speedup=SPEEDUP, ready_after_s=0.5, signing_key=key)

    async def go() -> None:
        with sim:
            # An unsigned client: its arm command is ignored (no ack, not armed).
            raw = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
            try:
                assert raw.wait_heartbeat(timeout=5) is not None
                time.sleep(0.2)
                raw.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                          1, 0, 0, 0, 0, 0, 0)
                assert raw.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0) is None
                assert sim.stats["unsigned_rejected"] >= 1 and not sim.copter.state.armed
            finally:
                raw.close()
            # Our backend with the key: accepted, and it signs everything.
            v = backend(url, signing_key=key_file, require_signing=True)
            await v.connect(timeout_s=10.0)
            try:
                await v.arm()
                assert sim.copter.state.armed
                assert v.mav.signing.goodsig_count > 0
            finally:
                await v.close()

    asyncio.run(go())


@pytest.mark.slow
def test_require_signing_refuses_an_unsigned_vehicle(
    sim_udp: tuple[MavSim, str], tmp_path: Path
) -> None:
    _, url = sim_udp
    key_file = tmp_path / "key"
    key_file.write_text("a" * 64)

    async def go() -> None:
        v = backend(url, signing_key=key_file, require_signing=True)
        try:
            with pytest.raises(LinkTimeout, match="no heartbeat"):
                await v.connect(timeout_s=1.5)
            assert v.mav.signing.reject_count > 0
        finally:
            await v.close()

    asyncio.run(go())


@pytest.mark.slow
def test_commands_denied_with_mav_result(sim_udp: tuple[MavSim, str]) -> None:
    sim, url = sim_udp

    async def go() -> None:
        v = backend(url)
        await v.connect(timeout_s=10.0)
        try:
            assert await v.set_battery(0.05)
            end = time.monotonic() + 5.0
            while (t := v.telemetry) is None or t.soc != pytest.approx(0.05):
                assert time.monotonic() < end, "the reset battery never showed in telemetry"
                await asyncio.sleep(0.02)
            with pytest.raises(CommandDenied) as exc:
                await v.arm()
            assert exc.value.result == mavlink.MAV_RESULT_FAILED
            assert "Battery" in str(exc.value) and "arm" in str(exc.value)
            with pytest.raises(CommandDenied) as exc2:
                await v.takeoff(10.0)  # not armed
            assert exc2.value.result == mavlink.MAV_RESULT_FAILED
            assert await v.set_battery(0.9)
            assert sim.copter.state.soc == pytest.approx(0.9)
            assert await v.set_param("SIM_DRAIN_FACTOR", 1.5) == 1.5
            assert sim.params["SIM_DRAIN_FACTOR"] == 1.5
            v.sim.payload_kg = 2.5  # fire-and-forget PARAM_SET, as ``skyway fly`` sets it
            deadline = time.monotonic() + 2.0
            while sim.params["SIM_PAYLOAD_KG"] != 2.5 and time.monotonic() < deadline:
                await asyncio.sleep(0.02)
            assert sim.params["SIM_PAYLOAD_KG"] == 2.5 and v.sim.payload_kg == 2.5
            with pytest.raises(LinkTimeout, match="NO_SUCH_PARAM"):
                await v.set_param("NO_SUCH_PARAM", 1.0, timeout_s=0.1)
        finally:
            await v.close()

    asyncio.run(go())


@pytest.mark.slow
def test_stream_fallback_when_set_message_interval_is_refused() -> None:
    listen, url = endpoints("udp")
    sim = MavSim(listen, profile=PROFILE, speedup=SPEEDUP, ready_after_s=0.5, legacy_streams=True)

    async def go() -> None:
        with sim:
            v = backend(url)
            await v.connect(timeout_s=10.0)
            try:
                gpi = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
                assert sim.rates[gpi] == 10.0  # set by REQUEST_DATA_STREAM(POSITION, 10 Hz)
                t0 = v.stats["rx"]
                await asyncio.sleep(1.0)
                assert v.stats["rx"] - t0 > 30
            finally:
                await v.close()

    asyncio.run(go())


@pytest.mark.slow
def test_stream_fallback_when_set_message_interval_is_ignored() -> None:
    listen, url = endpoints("udp")
    sim = MavSim(
        listen, profile=PROFILE, speedup=SPEEDUP, ready_after_s=0.5, silent_message_interval=True,
    )

    async def go() -> None:
        with sim:
            v = backend(url)
            await v.connect(timeout_s=15.0)
            try:
                gpi = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
                assert sim.rates[gpi] == 10.0  # set by REQUEST_DATA_STREAM(POSITION, 10 Hz)
            finally:
                await v.close()

    asyncio.run(go())


@pytest.mark.slow
def test_tlog_records_both_directions(sim_udp: tuple[MavSim, str], tmp_path: Path) -> None:
    _, url = sim_udp
    tlog = tmp_path / "flight.tlog"

    async def go() -> None:
        v = backend(url, tlog=tlog)
        await v.connect(timeout_s=10.0)
        await v.arm()
        await v.close()

    asyncio.run(go())
    log = mavutil.mavlink_connection(str(tlog))
    sources: set[int] = set()
    types: set[str] = set()
    while (m := log.recv_match()) is not None:
        sources.add(m.get_srcSystem())
        types.add(m.get_type())
    assert {1, 255} <= sources
    assert {"HEARTBEAT", "COMMAND_LONG", "COMMAND_ACK", "GLOBAL_POSITION_INT"} <= types


def test_backend_reader_survives_fuzz() -> None:
    rng = random.Random(4)
    v = backend("mavlink:udpin:127.0.0.1:0")
    sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    good = sender.heartbeat_encode(2, 3, 129, 4, 4).pack(sender)
    pos = sender.global_position_int_encode(1000, -338688000, 1512093000, 5000, 5000, 0, 0, 0,
                                            0).pack(sender)
    for i in range(400):
        chunk = bytearray(rng.randbytes(rng.randint(1, 300)))
        if i % 3 == 0:  # a valid frame with a flipped byte
            frame = bytearray(pos)
            frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
            chunk += frame
        v.feed(bytes(chunk))
    assert v.stats["bad"] > 0
    # a datagram after garbage parses whole; a stream resyncs once the bad frame is flushed
    assert v.feed(good + pos, datagram=True) == 2
    v.feed(rng.randbytes(50) + b"\xfd\xfe")  # leaves the parser inside a bogus 254-byte frame
    assert v.feed(good) == 0
    v.feed(bytes(300))
    assert v.feed(good + pos) == 2
    assert v.view.target_system == 1 and v.state.mode == "GUIDED" and v.state.armed
    t = v.telemetry
    assert t is not None and t.alt == pytest.approx(5.0)


@pytest.mark.slow
def test_connect_sets_the_failsafe_timeout_before_it_enables_the_failsafe() -> None:
    """The autopilot's FS_GCS_TIMEOUT before we connect is 0.1 vehicle s: enabled first, the
    failsafe would go off between our two PARAM_SETs (with the default 5 s it did in 5 of 8
    connects at 20x), and a copter in the air would land."""
    listen, url = endpoints("udp")
    with MavSim(listen, profile=PROFILE, speedup=SPEEDUP, ready_after_s=1.0,
                gcs_timeout_s=0.1) as sim:
        v = backend(url)

        async def go() -> None:
            try:
                await v.connect(timeout_s=10.0)
                assert v.gcs_failsafe
                await asyncio.sleep(0.3)  # any STATUSTEXT the sim said by then is here
            finally:
                await v.close()

        asyncio.run(go())
        assert sim.params["FS_GCS_ENABLE"] == 5.0
        assert sim.params["FS_GCS_TIMEOUT"] == pytest.approx(3.0 * SPEEDUP, rel=0.1)
        assert not sim.autopilot.gcs_failsafe
        assert [t.text for t in v.state.texts if "Failsafe" in t.text] == []


@pytest.mark.slow
def test_change_speed_hold_and_return_home(sim_udp: tuple[MavSim, str]) -> None:
    sim, url = sim_udp

    async def go() -> None:
        v = backend(url)
        await v.connect(timeout_s=10.0)
        watcher: asyncio.Future[None] | None = None
        try:
            await v.arm()
            await v.takeoff(10.0)
            s = sim.copter.state
            top = [0.0]
            held = [False]  # the copter has taken DO_CHANGE_SPEED and come down to it

            async def watch() -> None:
                # The target goes first and DO_CHANGE_SPEED after it (GUIDED resets the speed
                # when it enters position control), so until the command arrives the copter
                # speeds up towards its 15 m/s cruise: under load, past 5 m/s at 20x. From the
                # moment it has slowed to the new speed it must hold it.
                while True:
                    held[0] |= sim.copter.kin.cruise_mps == 5.0 and s.speed_mps <= 5.0 + 1e-6
                    if held[0]:
                        top[0] = max(top[0], s.speed_mps)
                    await asyncio.sleep(0.002)

            watcher = asyncio.ensure_future(watch())
            await v.goto(40.0, 0.0, 10.0, speed_mps=5.0)  # the target, then DO_CHANGE_SPEED
            assert sim.copter.kin.cruise_mps == 5.0
            assert 4.0 < top[0] <= 5.0 + 1e-6  # PROFILE cruises at 15 m/s
            task = asyncio.ensure_future(v.goto(-60.0, 0.0, 10.0))
            while s.speed_mps < 4.0:
                await asyncio.sleep(0.005)
            await v.hold()  # BRAKE: stop and hold where it is (LOITER needs a pilot)
            with pytest.raises(LinkError, match="BRAKE"):
                await task
            end = time.monotonic() + 5.0
            while s.speed_mps > 0.05:
                assert time.monotonic() < end, "did not stop in BRAKE"
                await asyncio.sleep(0.01)
            assert -60.0 < s.x < 40.0 and sim.copter.mode == "BRAKE"
            await v.return_home()  # RTL: climb to RTL_ALT, fly home, land, disarm
            assert sim.copter.mode == "RTL"
            end = time.monotonic() + 10.0
            while s.armed or s.landed is not LandedState.ON_GROUND:
                assert time.monotonic() < end, "RTL did not land"
                await asyncio.sleep(0.01)
            assert math.hypot(s.x, s.y) < 1.0
        finally:
            if watcher is not None:
                watcher.cancel()
            await v.close()

    asyncio.run(go())
