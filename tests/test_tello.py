"""The Tello backend: the real djitellopy (unpatched), through ``TelloVehicle``, against the
Tello SDK 2.0 emulator over real UDP on loopback.

djitellopy keeps process-wide sockets (0.0.0.0:8889 and :8890) and a per-address slot, so each
test runs its own emulator on its own loopback address (127.0.0.3, .4, ...) and closes the
vehicle (which frees djitellopy's slot) before the next one.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import re
import sys
import time
from collections.abc import Awaitable, Callable, Iterator
from contextlib import contextmanager

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gcs.sim_tello import emulator_pads, mission_pads
from links import (
    CommandDenied,
    LandedState,
    LinkError,
    LinkTimeout,
    Telemetry,
    VehicleOptions,
    open_vehicle,
)
from links.tello import TelloVehicle, check_sdk, split_go, split_steps
from links.tellosim import TelloEmulator
from maps.load import load_map
from planners.energy import PROFILES
from tests.helpers_tello import GO, IDLE_LAND_S, TURN, sdk_ok

# djitellopy binds UDP 8889/8890 process-wide, and the emulator a fixed loopback port: under
# pytest-xdist every Tello test runs in the one worker of this group.
pytestmark = pytest.mark.xdist_group("tello")

SPEEDUP = 20.0
_hosts = itertools.count(3)



@contextmanager
def flight(
    pads: list[tuple[int, float, float, float]], *, start_pad: int = 1, mode: str = "rotate",
    profile: str = "tello-edu", soc: float = 1.0, keepalive_s: float = 5.0,
    speedup: float = SPEEDUP, idle_land_s: float = IDLE_LAND_S, **emu_kw: float,
) -> Iterator[tuple[TelloEmulator, TelloVehicle]]:
    """An emulator on a fresh loopback address and a (not yet connected) vehicle for it.

    Fault tests run at a lower ``speedup``: resolving a lost reply takes wall-clock time (state
    packets come at 10 Hz of wall time) and a Tello lands after 15 s of its time without a
    command, which at 20x is 0.75 s: flights give it ``IDLE_LAND_S`` unless the idle auto-land
    is what they test.
    """
    host = f"127.0.0.{next(_hosts)}"
    emu = TelloEmulator(host=host, pads=pads, start_pad=start_pad, profile=profile, soc=soc,
                        speedup=speedup, idle_land_s=idle_land_s,
                        **emu_kw)  # type: ignore[arg-type]
    start = next((x / 100, y / 100, z / 100) for m, x, y, z in pads if m == start_pad)
    opts = VehicleOptions(start=start, speedup=speedup, profile=PROFILES[profile],
                          tello_mode=mode)
    vehicle = open_vehicle(emu.url, opts)
    assert isinstance(vehicle, TelloVehicle)
    vehicle.reply_base_s = 0.4
    vehicle.keepalive_s = keepalive_s
    vehicle.set_mission_pads({m: (x / 100, y / 100, z / 100) for m, x, y, z in pads})
    with emu:
        try:
            yield emu, vehicle
        finally:
            asyncio.run(vehicle.close())


def run(vehicle: TelloVehicle, body: Callable[[], Awaitable[None]], timeout: float = 30) -> None:
    """Connect, run ``body`` under a timeout (a hang fails the test), in one event loop."""
    async def main() -> None:
        try:
            await vehicle.connect(timeout_s=3.0)
            await asyncio.wait_for(body(), timeout)
        finally:
            await vehicle.close()

    asyncio.run(main())


def controls(emu: TelloEmulator) -> list[str]:
    """Every command text the emulator got, without the reads (``battery?`` keepalives)."""
    return [r.text for r in emu.log if not r.text.endswith("?")]


# ------------------------------------------------------------------------ pure arithmetic


@given(st.floats(-3000, 3000))
def test_split_steps_sum_and_limits(total: float) -> None:
    steps = split_steps(total)
    assert sum(steps) == round(abs(total)) * (1 if total >= 0 else -1)
    assert all(20 <= abs(s) <= 500 for s in steps)


@given(st.tuples(*[st.floats(-2000, 2000)] * 3))
def test_split_go_sum_and_limits(vec: tuple[float, float, float]) -> None:
    steps = split_go(vec)
    assert tuple(sum(s[i] for s in steps) for i in range(3)) == tuple(round(c) for c in vec)
    for s in steps:
        check_sdk(f"go {s[0]} {s[1]} {s[2]} 50")  # raises on a broken limit


def test_check_sdk_refuses_out_of_range() -> None:
    for bad in ("forward 10", "forward 501", "cw 0", "cw 361", "speed 5", "go 10 10 10 50",
                "go 600 0 0 50", "go 100 0 0 101"):
        with pytest.raises(ValueError, match="SDK limits"):
            check_sdk(bad)
    check_sdk("go 0 0 21 10 m3")


# ----------------------------------------------------------------------- the full delivery


@pytest.mark.slow
def test_delivery_on_testbed_pads_with_real_djitellopy() -> None:
    """Take off at pad 1 (A), land on pads 3 (C) and 8 (H) on the way, land at pad 5 (E)."""
    city = load_map("testbed")
    pads = emulator_pads(city)
    where = mission_pads(city)
    cruise = 1.4  # metres: above every rooftop of the test bed (T1 is 1.2 m)
    route = [3, 8, 5]
    with flight(pads) as (emu, v):
        socs: list[float] = []

        async def body() -> None:
            tel = v.telemetry
            assert tel is not None
            socs.append(tel.soc)
            for mid in route:
                await v.takeoff(cruise - v.telemetry.z)  # type: ignore[union-attr]
                x, y, _ = where[mid]
                await v.goto(x, y, cruise, tolerance_m=0.05)
                await v.land()
                socs.append(v.telemetry.soc)  # type: ignore[union-attr]

        run(v, body)
        got = controls(emu)
        # The command sequence: SDK mode, pads on; per leg take off, climb, turn to face the
        # next pad, fly straight, re-centre over the pad by its mission pad, land.
        shape = [re.sub(r"\d+", "N", c) for c in got]
        leg = ["takeoff", "up N", "cw N|ccw N", "speed N", "forward N", "go N N N N mN", "land"]
        assert shape[:3] == ["command", "mon", "mdirection N"]
        legs = shape[3:]
        assert len(legs) == 3 * len(leg), got
        for i, cmd in enumerate(legs):
            assert re.fullmatch(leg[i % len(leg)], cmd), (i, got)
        # each landing re-centres over the right pad: m3, m8, m5
        assert [c.split()[-1] for c in got if c.startswith("go ")] == ["m3", "m8", "m5"]
        # headings: each turn faces the next pad from the last one (to a degree)
        heading, prev = 0.0, where[1]
        for c, mid in zip([c for c in got if TURN.match(c)], route, strict=True):
            bearing = math.degrees(math.atan2(where[mid][0] - prev[0], where[mid][1] - prev[1]))
            want = ((bearing - heading) + 180) % 360 - 180
            word, deg = c.split()
            turned = int(deg) if word == "cw" else -int(deg)
            assert abs(turned - want) <= 1.0, (c, want)
            heading, prev = (heading + turned) % 360, where[mid]
        assert all(sdk_ok(c) for c in got), [c for c in got if not sdk_ok(c)]
        assert all(r.in_range for r in emu.log)
        # the emulator's drone stands on pad 5, on its roof; no collision on the way
        px, py, pz = next(p[1:] for p in pads if p[0] == 5)
        ex, ey, ez = emu.position
        assert math.hypot(ex - px, ey - py) <= 2.0 and ez == pytest.approx(pz)
        assert not emu.flying and emu.events == []
        tel = v.telemetry
        assert tel is not None and tel.landed is LandedState.ON_GROUND
        assert math.hypot(tel.x - where[5][0], tel.y - where[5][1]) <= 0.02
        assert tel.z == pytest.approx(where[5][2], abs=0.02)
        # the battery falls over the flight and never rises (no charging on a Tello)
        assert socs[-1] < socs[0]
        assert socs == sorted(socs, reverse=True)


@pytest.mark.slow
def test_drift_makes_the_backend_recentre_on_arrival() -> None:
    """A drifting Tello overshoots; over a target pad the backend corrects with ``go 0 0 z mN``."""
    pads = [(1, 0.0, 0.0, 20.0), (2, 300.0, 0.0, 20.0)]
    with flight(pads, drift=0.1) as (emu, v):
        async def body() -> None:
            await v.takeoff(0.8)
            await v.goto(3.0, 0.0, 1.0, tolerance_m=0.05)

        run(v, body)
        got = controls(emu)
        assert got[-2:] == ["forward 300", "go 0 0 80 100 m2"]
        assert emu.position[0] == pytest.approx(300.0, abs=1.0)
        assert emu.flying


@pytest.mark.slow
def test_long_leg_is_split_in_rotate_and_go_modes() -> None:
    pads = [(1, 0.0, 0.0, 20.0), (4, 0.0, 1234.0, 20.0)]
    for mode in ("rotate", "go"):
        with flight(pads, mode=mode) as (emu, v):
            async def body() -> None:
                await v.takeoff(0.8)
                await v.goto(0.0, 12.34, 1.0, tolerance_m=0.05)
                await v.land()

            run(v, body)
            got = controls(emu)
            assert all(sdk_ok(c) for c in got), got
            if mode == "rotate":
                fwd = [int(c.split()[1]) for c in got if c.startswith("forward")]
                assert fwd == [412, 411, 411]
            else:
                # pad 1 is in view but 1234 cm is beyond a ``go ... m1``: body-frame steps
                go = [c.split() for c in got if GO.match(c) and not c.endswith("m4")]
                assert len(go) == 3 and sum(int(g[1]) for g in go) == 1234
                assert all(int(g[1]) <= 500 and g[2:4] == ["0", "0"] for g in go)
                assert [c for c in got if c.startswith("go")][-1] == "go 0 0 80 100 m4"
            ex, ey, _ = emu.position
            assert math.hypot(ex, ey - 1234.0) <= 2.0
            assert not emu.flying


# --------------------------------------------------------------------- errors and faults


@pytest.mark.slow
def test_error_replies_raise_typed_errors_without_hanging() -> None:
    pads = [(1, 0.0, 0.0, 20.0), (2, 300.0, 0.0, 20.0)]
    for reply in ("error", "out of range", "error Motor Stop"):
        caught: list[CommandDenied] = []
        with flight(pads) as (emu, v):
            emu.reply_next("forward", reply)

            async def body(caught: list[CommandDenied] = caught) -> None:
                await v.takeoff(0.8)
                t0 = time.monotonic()
                try:
                    await v.goto(3.0, 0.0, 1.0)
                except CommandDenied as exc:
                    caught.append(exc)
                assert time.monotonic() - t0 < 2.0

            run(v, body)
            assert len(caught) == 1 and caught[0].result == reply
            assert caught[0].command.startswith("forward")
            assert emu.executed_moves("forward") == []


@pytest.mark.slow
def test_a_busy_tello_is_asked_again_once_idle_and_the_move_runs_once() -> None:
    """``error Not Joystick``: the Tello was busy and did not run the command; the backend
    waits until the drone is idle and sends it again (a load-delayed reply had let an earlier
    ``land`` go out while a move still ran)."""
    pads = [(1, 0.0, 0.0, 20.0), (2, 300.0, 0.0, 20.0)]
    with flight(pads, speedup=5.0) as (emu, v):
        emu.reply_next("forward", "error Not Joystick")
        emu.reply_next("land", "error Not Joystick")

        async def body() -> None:
            await v.takeoff(0.8)
            await v.goto(3.0, 0.0, 1.0, tolerance_m=0.05)
            await v.land()

        run(v, body)
        assert [r.reply for r in emu.log if r.text == "forward 300"] == ["error Not Joystick",
                                                                         "ok"]
        assert emu.executed_moves("forward") == ["forward 300"]
        assert [r.reply for r in emu.log if r.text == "land"] == ["error Not Joystick", "ok"]
        assert sum("busy" in e for e in v.events) == 2, v.events
        assert math.hypot(emu.x - 300.0, emu.y) <= 2.0 and not emu.flying


@pytest.mark.slow
def test_a_tello_that_stays_busy_is_refused_after_a_bounded_number_of_tries() -> None:
    from links.tello_link import BUSY_RETRIES

    pads = [(1, 0.0, 0.0, 20.0), (2, 300.0, 0.0, 20.0)]
    with flight(pads, speedup=5.0) as (emu, v):
        for _ in range(BUSY_RETRIES + 1):
            emu.reply_next("forward", "error Not Joystick")
        caught: list[CommandDenied] = []

        async def body() -> None:
            await v.takeoff(0.8)
            try:
                await v.goto(3.0, 0.0, 1.0)
            except CommandDenied as exc:
                caught.append(exc)

        run(v, body)
        assert len(caught) == 1 and caught[0].result == "error Not Joystick"
        assert caught[0].command.startswith("forward")
        assert [r.text for r in emu.log].count("forward 300") == BUSY_RETRIES + 1
        assert emu.executed_moves("forward") == [] and emu.flying


@pytest.mark.slow
def test_lost_reply_is_resolved_on_the_pad_in_view_without_a_second_move() -> None:
    pads = [(1, 0.0, 0.0, 20.0), (2, 300.0, 0.0, 20.0)]
    with flight(pads, speedup=5.0) as (emu, v):
        emu.drop_next_reply("forward")

        async def body() -> None:
            await v.takeoff(0.8)
            await v.goto(3.0, 0.0, 1.0, tolerance_m=0.05)
            await v.land()

        run(v, body)
        assert emu.executed_moves("forward") == ["forward 300"]
        assert [r.reply for r in emu.log if r.text == "forward 300"] == [None]
        assert any("lost" in e for e in v.events)
        assert math.hypot(emu.x - 300.0, emu.y) <= 2.0 and not emu.flying


@pytest.mark.slow
def test_lost_takeoff_reply_is_judged_on_the_height() -> None:
    pads = [(1, 0.0, 0.0, 20.0)]
    with flight(pads, speedup=5.0) as (emu, v):
        emu.drop_next_reply("takeoff")

        async def body() -> None:
            await v.takeoff(0.8)

        run(v, body)
        assert [r.text for r in emu.log].count("takeoff") == 1
        assert emu.flying and any("'takeoff'" in e and "ran" in e for e in v.events)
        assert v.telemetry is not None and v.telemetry.landed is LandedState.IN_AIR


@pytest.mark.slow
def test_lost_reply_that_the_state_cannot_judge_raises_and_is_not_resent() -> None:
    pads = [(1, 0.0, 0.0, 20.0)]
    with flight(pads, speedup=5.0) as (emu, v):
        emu.drop_next_reply("forward")
        caught: list[LinkTimeout] = []

        async def body() -> None:
            await v.takeoff(0.8)
            try:
                await v.goto(0.0, 3.0, 1.0)  # no pad at the far end: nothing to judge by
            except LinkTimeout as exc:
                caught.append(exc)

        run(v, body)
        assert len(caught) == 1 and "not re-sent" in str(caught[0])
        assert emu.executed_moves("forward") == ["forward 300"]
        assert [r.text for r in emu.log].count("forward 300") == 1


@pytest.mark.slow
def test_late_reply_is_not_taken_for_the_next_command() -> None:
    pads = [(1, 0.0, 0.0, 20.0), (2, 300.0, 0.0, 20.0)]
    with flight(pads, speedup=5.0) as (emu, v):
        emu.delay_next_reply("cw", 1.7)  # the turn ends at 0.2 s; its timeout is 1.7 s

        async def body() -> None:
            await v.takeoff(0.8)
            await v.goto(3.0, 0.0, 1.0, tolerance_m=0.05)

        run(v, body)
        assert emu.executed_moves("cw") == ["cw 90"]
        assert emu.executed_moves("forward") == ["forward 300"]
        # the turn's late "ok" was consumed as the turn's, so the forward got its own reply
        assert [r.reply for r in emu.log if r.text == "forward 300"] == ["ok"]
        assert math.hypot(emu.x - 300.0, emu.y) <= 2.0
        assert any("late reply" in e for e in v.events)


@pytest.mark.slow
def test_a_late_read_reply_is_not_taken_for_a_move() -> None:
    """A keepalive ``battery?`` answered late lands in the middle of a move: it is not its reply."""
    pads = [(1, 0.0, 0.0, 20.0)]
    with flight(pads, keepalive_s=2.0) as (emu, v):
        emu.delay_next_reply("battery?", 1.5)

        async def body() -> None:
            await v.takeoff(0.8)
            await asyncio.sleep(0.2)  # the keepalive goes out; its reply comes 1.5 s later
            await v.goto(0.0, 5.0, 1.0, speed_mps=0.1)  # 10 cm/s: 2.5 s of wall time

        run(v, body)
        assert emu.executed_moves("forward") == ["forward 500"]
        assert any(e.startswith("ignored '") and "'forward 500'" in e for e in v.events)
        assert emu.y == pytest.approx(500.0, abs=0.5) and emu.flying


@pytest.mark.slow
def test_command_lost_on_the_way_is_sent_again_once() -> None:
    """A turn that never arrived (yaw unchanged) is safe to re-send: it runs exactly once."""
    pads = [(1, 0.0, 0.0, 20.0), (2, 300.0, 0.0, 20.0)]
    with flight(pads, speedup=5.0) as (emu, v):
        emu.ignore_next("cw")

        async def body() -> None:
            await v.takeoff(0.8)
            await v.goto(3.0, 0.0, 1.0, tolerance_m=0.05)

        run(v, body)
        assert emu.executed_moves("cw") == ["cw 90"]
        assert any("did not run" in e for e in v.events)
        assert math.hypot(emu.x - 300.0, emu.y) <= 2.0


@pytest.mark.slow
def test_low_battery_auto_land_is_reported() -> None:
    pads = [(1, 0.0, 0.0, 20.0)]
    # Half a metre into the 10 s leg the pack sags to just above the auto-land level, which
    # the profile's drain crosses 0.7 s later, off the pad's roof: the auto-land always
    # interrupts the move, however slowly a loaded machine got the take-off done.
    with flight(pads, profile="tello-edu", speedup=5.0) as (emu, v):
        caught: list[CommandDenied] = []
        seen: list[LandedState] = []

        async def sag() -> None:
            while emu.y < 50.0:
                await asyncio.sleep(0.005)
            emu.set_battery(emu.auto_land_soc + 0.0005)

        async def body() -> None:
            await v.takeoff(0.8)
            sagging = asyncio.ensure_future(sag())
            try:
                await v.goto(0.0, 5.0, 1.0, speed_mps=0.5)  # the battery runs out on the way
            except CommandDenied as exc:
                caught.append(exc)
            await sagging
            deadline = time.monotonic() + 10.0  # the landing takes 0.4 s of wall time
            while time.monotonic() < deadline:
                tel = v.telemetry
                assert tel is not None
                if not seen or seen[-1] is not tel.landed:
                    seen.append(tel.landed)
                if tel.landed is LandedState.ON_GROUND:
                    break
                await asyncio.sleep(0.01)
            final.append(v.telemetry)  # while connected (close() says "disconnected")

        final: list[Telemetry | None] = []
        run(v, body)
        assert emu.events == ["auto-land (battery)"] and not emu.flying
        assert len(caught) == 1 and caught[0].result == "error Auto land"
        assert seen == [LandedState.LANDING, LandedState.ON_GROUND]
        tel = final[0]
        assert tel is not None and tel.mode == "auto-land" and tel.soc <= 0.1
        assert tel.z == pytest.approx(0.0, abs=0.05)  # on the floor, off the pad's roof


@pytest.mark.slow
def test_keepalive_stops_the_idle_auto_land() -> None:
    pads = [(1, 0.0, 0.0, 20.0)]
    for keepalive_s, stays_up in ((5.0, True), (1e6, False)):
        states: list[LandedState] = []
        with flight(pads, keepalive_s=keepalive_s, idle_land_s=15.0) as (emu, v):

            async def body(states: list[LandedState] = states) -> None:
                await v.takeoff(0.8)
                await asyncio.sleep(20.0 / SPEEDUP)  # 20 s of vehicle time hovering
                await asyncio.sleep(0.2)
                states.append(v.telemetry.landed)  # type: ignore[union-attr]

            run(v, body)
            assert emu.flying is stays_up
            assert states == [LandedState.IN_AIR if stays_up else LandedState.ON_GROUND]
            reads = [r.text for r in emu.log if r.text == "battery?"]
            assert (len(reads) >= 4) is stays_up
            assert emu.events == ([] if stays_up else ["auto-land (idle)"])


@pytest.mark.slow
def test_land_on_a_tello_already_down_is_done_not_refused() -> None:
    """``land`` on a Tello that came down on its own (its idle auto-land) is done, not an
    error; refused in the air (``error Motor Stop`` with the drone still up), it raises."""
    pads = [(1, 0.0, 0.0, 20.0)]
    with flight(pads, keepalive_s=1e6, idle_land_s=15.0) as (emu, v):
        landed: list[LandedState] = []

        async def body() -> None:
            await v.takeoff(0.8)
            await asyncio.sleep(20.0 / SPEEDUP + 0.2)  # idle: it lands itself
            assert not emu.flying
            await v.land()
            landed.append(v.telemetry.landed)  # type: ignore[union-attr]

        run(v, body)
        assert emu.events == ["auto-land (idle)"] and landed == [LandedState.ON_GROUND]
    with flight(pads) as (emu, v):
        caught: list[CommandDenied] = []
        emu.reply_next("land", "error Motor Stop")

        async def refused() -> None:
            await v.takeoff(0.8)
            try:
                await v.land()
            except CommandDenied as exc:
                caught.append(exc)

        run(v, refused)
        assert len(caught) == 1 and caught[0].result == "error Motor Stop" and emu.flying


@pytest.mark.slow
def test_hold_interrupts_a_move() -> None:
    pads = [(1, 0.0, 0.0, 20.0)]
    with flight(pads) as (emu, v):
        caught: list[LinkError] = []

        async def body() -> None:
            await v.takeoff(0.8)
            task = asyncio.ensure_future(v.goto(0.0, 5.0, 1.0))
            await asyncio.sleep(1.0 / SPEEDUP + 0.1)
            await v.hold()
            try:
                await task
            except LinkError as exc:
                caught.append(exc)

        run(v, body)
        assert caught and "interrupted" in str(caught[0])
        assert controls(emu)[-1] == "stop"
        assert 0.0 < emu.y < 500.0 and emu.flying


@pytest.mark.slow
def test_emergency_stops_the_motors_and_the_backend_knows() -> None:
    pads = [(1, 0.0, 0.0, 20.0)]
    with flight(pads) as (emu, v):
        async def body() -> None:
            await v.takeoff(0.8)
            await v.emergency()
            end = time.monotonic() + 5.0
            while emu.flying:
                assert time.monotonic() < end, "the emulator never got 'emergency'"
                await asyncio.sleep(0.01)
            tel = v.telemetry
            assert tel is not None and not tel.armed and tel.mode == "emergency"
            with pytest.raises(CommandDenied, match="not flying"):
                await v.goto(0.0, 1.0, 1.0)

        run(v, body)
        assert emu.events == ["emergency"] and controls(emu)[-1] == "emergency"


@pytest.mark.slow
def test_scale_maps_metres_to_test_bed_centimetres() -> None:
    """At 50 cm per map metre the 3 m between two test-bed pads is 6 map metres."""
    pads = [(1, 0.0, 0.0, 20.0), (2, 300.0, 0.0, 20.0)]
    emu = TelloEmulator(host=f"127.0.0.{next(_hosts)}", pads=pads, start_pad=1, speedup=SPEEDUP,
                        idle_land_s=IDLE_LAND_S)
    opts = VehicleOptions(start=(0.0, 0.0, 0.4), speedup=SPEEDUP, profile=PROFILES["tello-edu"],
                          tello_cm_per_m=50.0)
    v = open_vehicle(emu.url, opts)
    assert isinstance(v, TelloVehicle)
    v.reply_base_s = 0.4
    v.set_mission_pads({1: (0.0, 0.0, 0.4), 2: (6.0, 0.0, 0.4)})
    with emu:
        async def body() -> None:
            await v.takeoff(1.6)  # 80 cm: the Tello's own take-off height
            await v.goto(6.0, 0.0, 2.0, speed_mps=1.0, tolerance_m=0.1)  # 50 cm/s
            await v.land()

        run(v, body)
    got = controls(emu)
    assert "forward 300" in got and "speed 50" in got and got[-1] == "land"
    assert all(sdk_ok(c) for c in got), got
    assert math.hypot(emu.x - 300.0, emu.y) <= 2.0 and not emu.flying
    tel = v.telemetry
    assert tel is not None and math.hypot(tel.x - 6.0, tel.y) <= 0.05
    assert tel.z == pytest.approx(0.4, abs=0.02)


@pytest.mark.slow
def test_return_home_flies_back_to_the_source_and_lands() -> None:
    pads = [(1, 0.0, 0.0, 20.0), (2, 300.0, 0.0, 20.0)]
    with flight(pads) as (emu, v):
        async def body() -> None:
            await v.takeoff(0.8)
            await v.goto(3.0, 0.0, 1.0, tolerance_m=0.05)
            await v.return_home()

        run(v, body)
        assert math.hypot(emu.x, emu.y) <= 2.0 and emu.z == pytest.approx(20.0)
        assert not emu.flying
        assert controls(emu)[-2:] == ["go 0 0 80 100 m1", "land"]


@pytest.mark.slow  # waits out the timeout
def test_no_emulator_is_a_timeout_naming_the_vehicle() -> None:
    opts = VehicleOptions(speedup=SPEEDUP)
    v = open_vehicle(f"tello:127.0.0.{next(_hosts)}:18889", opts)

    async def main() -> None:
        try:
            await v.connect(timeout_s=1.0)
        finally:
            await v.close()

    with pytest.raises(LinkTimeout, match=r"tello:127\.0\.0\.\d+:18889: command"):
        asyncio.run(main())


def test_missing_djitellopy_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "djitellopy", None)  # makes ``import djitellopy`` fail
    with pytest.raises(LinkError, match=r"pip install 'skyway-gcs\[tello\]'"):
        open_vehicle("tello:192.168.10.1", VehicleOptions())


def test_url_port_and_mode_are_checked() -> None:
    from links import BadVehicleUrl

    v = open_vehicle("tello:", VehicleOptions())
    assert isinstance(v, TelloVehicle) and (v.ip, v.port) == ("192.168.10.1", 8889)
    with pytest.raises(BadVehicleUrl, match="port 'x'"):
        open_vehicle("tello:127.0.0.2:x", VehicleOptions())
    with pytest.raises(BadVehicleUrl, match="tello_mode 'fly'"):
        open_vehicle("tello:127.0.0.2", VehicleOptions(tello_mode="fly"))
