"""The in-process ``sim`` vehicle: flight, pads, charging, energy, failsafe, telemetry.

Every flight runs on the virtual-time loop (gcs.simtime): the loop's clock is vehicle time, so
sleeps below are vehicle seconds and the tests are deterministic and take no idle wall time.
"""

from __future__ import annotations

import asyncio
import math

import pytest

from gcs.simtime import run_virtual
from links import (
    BadVehicleUrl,
    CommandDenied,
    LandedState,
    LinkError,
    Origin,
    PadSpec,
    VehicleOptions,
)
from links.copter import Copter
from links.frames import LocalFrame
from links.kinematics import Kinematics
from links.open import open_vehicle
from links.sim import SimVehicle
from planners.energy import PROFILES, drain_rate

PROFILE = PROFILES["cbd-demo"]
PAD = PadSpec(x=120.0, y=-40.0, z=25.0, radius_m=3.0, name="roof")


def run(coro: object) -> object:
    return run_virtual(coro)  # type: ignore[arg-type]


def make(**kw: object) -> SimVehicle:
    opts = VehicleOptions(profile=PROFILE, pads=(PAD,), speedup=1.0, **kw)  # type: ignore[arg-type]
    v = open_vehicle("sim", opts)
    assert isinstance(v, SimVehicle)
    return v


def test_delivery_pattern_with_recharge() -> None:
    async def fly() -> None:
        v = make()
        await v.connect()
        try:
            await v.arm()
            await v.takeoff(30.0)
            t = v.telemetry
            assert t is not None and t.armed and abs(t.z - 30.0) < 0.5
            assert t.landed is LandedState.IN_AIR and t.mode == "GUIDED"
            for x, y in ((50.0, 0.0), (50.0, -40.0), (120.0, -40.0)):
                await v.goto(x, y, 30.0, tolerance_m=1.0)
                t = v.telemetry
                assert t is not None and math.dist((t.x, t.y, t.z), (x, y, 30.0)) <= 1.5
            await v.land()
            t = v.telemetry
            assert t is not None
            assert t.landed is LandedState.ON_GROUND and not t.armed
            assert abs(t.z - PAD.z) < 1e-6 and math.hypot(t.x - PAD.x, t.y - PAD.y) < 1.5
            soc_landed = t.soc
            assert soc_landed < 0.9
            await asyncio.sleep(30.0)  # on the charger
            t2 = v.telemetry
            assert t2 is not None and t2.soc > soc_landed + 0.1
            await v.arm()
            await v.takeoff(10.0)
            t3 = v.telemetry
            assert t3 is not None and abs(t3.z - (PAD.z + 10.0)) < 0.5
            await v.land()
            t4 = v.telemetry
            assert t4 is not None and t4.landed is LandedState.ON_GROUND and t4.soc < t3.soc
        finally:
            await v.close()

    run(fly())


def test_drain_matches_energy_model_and_drain_factor() -> None:
    k = Kinematics(PROFILE)
    k.state.armed = True
    k.set_target(0.0, 0.0, 50.0)
    k.advance(60.0)
    used_hover = 1.0 - k.state.soc
    assert used_hover == pytest.approx(60.0 * drain_rate(PROFILE), rel=1e-3)
    k2 = Kinematics(PROFILE, payload_kg=20.0, drain_factor=1.5)
    k2.state.armed = True
    k2.set_target(0.0, 0.0, 50.0)
    k2.advance(20.0)
    assert 1.0 - k2.state.soc == pytest.approx(20.0 * 1.5 * drain_rate(PROFILE, 20.0), rel=1e-3)


def test_charging_follows_cc_cv_curve() -> None:
    pad = PadSpec(0.0, 0.0, 10.0, charge_per_s=0.02)
    k = Kinematics(PROFILE, pads=(pad,))
    k.state.soc = 0.5
    assert k.state.z == 10.0  # starts on the roof under it
    k.advance(10.0)
    assert k.state.soc == pytest.approx(0.7, abs=1e-3)  # CC: 0.02/s
    k.state.soc = PROFILE.cv_knee
    k.advance(10.0)  # CV above the knee
    assert k.state.soc == pytest.approx(PROFILE.cv_knee + 10 * 0.02 * PROFILE.cv_slow, abs=1e-3)
    k.advance(1000.0)
    assert k.state.soc == 1.0


def test_no_charger_pad_and_bare_ground_do_not_charge() -> None:
    k = Kinematics(PROFILE, pads=(PadSpec(0.0, 0.0, 10.0, charger=False),))
    k.state.soc = 0.5
    k.advance(30.0)
    assert k.state.soc == 0.5
    k2 = Kinematics(PROFILE, pads=(PadSpec(100.0, 0.0, 10.0),))
    k2.state.soc = 0.5
    k2.advance(30.0)
    assert k2.state.soc == 0.5 and k2.state.z == 0.0


def test_bounded_acceleration_and_cruise_speed() -> None:
    k = Kinematics(PROFILE)
    k.state.armed = True
    k.state.z = 20.0
    k.state.landed = LandedState.IN_AIR
    k.set_target(1000.0, 0.0, 20.0)
    prev = 0.0
    top = 0.0
    for _ in range(1000):
        k.step(0.02)
        v = k.state.speed_mps
        assert v - prev <= k.max_accel * 0.02 + 1e-9
        prev = v
        top = max(top, v)
    assert top == pytest.approx(PROFILE.speed_mps, rel=1e-6)


@pytest.mark.parametrize("slope", [0.3, 0.85, 0.89, -0.85, -0.89])
def test_a_sloped_hop_is_flown_at_cruise_all_the_way(slope: float) -> None:
    """A roof-to-roof hop under the near-vertical threshold (0.9) flies along the line at
    cruise, as the energy model prices it, even when the vehicle drifts a little steeper on the
    way; the climb rate bounds only near-vertical moves."""
    k = Kinematics(PROFILE)
    k.state.armed, k.state.z, k.state.landed = True, 10.0, LandedState.IN_AIR
    # Blending in from a level hop at cruise: the vehicle runs on ahead of the sloped line,
    # so the line from it to the target turns steeper than the hop for a while.
    k.state.z, k.state.vx = 200.0, PROFILE.speed_mps
    length = 100.0
    dz = slope * length
    k.set_target(math.sqrt(length**2 - dz**2), 0.0, 200.0 + dz)
    t = 0.0
    while k.distance_to(*k.target or (0.0, 0.0, 0.0)) > 0.5 and t < 200.0:
        k.step(0.02)
        t += 0.02
    # L / cruise plus the turn and the braking (2 s each at most)
    assert t <= length / PROFILE.speed_mps + 4.5, t
    steep = Kinematics(PROFILE)
    steep.state.armed, steep.state.z, steep.state.landed = True, 10.0, LandedState.IN_AIR
    steep.set_target(10.0, 0.0, 110.0)  # 0.995: near vertical, the climb rate bounds it
    for _ in range(500):
        steep.step(0.02)
        assert steep.state.vz <= steep.climb_mps + 1e-9


def test_arm_refused_below_reserve_and_failsafe_lands() -> None:
    async def fly() -> None:
        v = make(soc=PROFILE.reserve - 0.01)
        await v.connect()
        try:
            with pytest.raises(CommandDenied) as exc:
                await v.arm()
            assert exc.value.result == 4 and "Battery" in str(exc.value)
            assert await v.set_battery(PROFILE.reserve + 0.15)
            await v.arm()
            await v.takeoff(20.0)
            v.drain_factor = 20.0
            with pytest.raises(LinkError, match="LAND"):
                await v.goto(2000.0, 0.0, 20.0)
            t = v.telemetry
            assert t is not None and t.mode == "LAND"
            await v.land()
            t = v.telemetry
            assert t is not None and t.landed is LandedState.ON_GROUND and t.z == 0.0
        finally:
            await v.close()

    run(fly())


def test_return_home_and_hold() -> None:
    async def fly() -> None:
        v = make(start=(5.0, 5.0, 0.0))
        await v.connect()
        try:
            await v.arm()
            await v.takeoff(20.0)
            await v.goto(80.0, 0.0, 20.0)
            await v.hold()
            t = v.telemetry
            assert t is not None and t.mode == "LOITER"
            await v.return_home()
            for _ in range(500):
                await asyncio.sleep(2.0)
                t = v.telemetry
                assert t is not None
                if t.landed is LandedState.ON_GROUND:
                    break
            assert t.landed is LandedState.ON_GROUND and not t.armed
            assert math.hypot(t.x - 5.0, t.y - 5.0) < 1.0
        finally:
            await v.close()

    run(fly())


def test_telemetry_geodetic_matches_local_frame() -> None:
    async def fly() -> None:
        origin = Origin(-33.87, 151.21, 12.0)
        v = make(origin=origin, start=(300.0, -200.0, 0.0))
        await v.connect()
        try:
            t = v.telemetry
            assert t is not None
            x, y, z = LocalFrame(origin).to_local(t.lat, t.lon, t.alt)
            assert (x, y, z) == pytest.approx((300.0, -200.0, 0.0), abs=1e-3)
            assert t.lat < origin.lat and t.lon > origin.lon  # south-east of the origin
            assert t.alt == pytest.approx(12.0)
        finally:
            await v.close()

    run(fly())


def test_commands_before_connect_and_bad_takeoff() -> None:
    async def fly() -> None:
        v = make()
        with pytest.raises(LinkError, match="not connected"):
            await v.arm()
        await v.connect()
        try:
            with pytest.raises(CommandDenied, match="not armed"):
                await v.takeoff(10.0)
            with pytest.raises(CommandDenied, match="not flying"):
                await v.goto(10.0, 0.0, 10.0)
        finally:
            await v.close()

    run(fly())


def test_fence_refuses_target_and_brakes_at_border() -> None:
    c = Copter(PROFILE)
    c.set_fence([[(100.0, -50.0), (200.0, -50.0), (200.0, 50.0), (100.0, 50.0)]])
    assert c.set_mode("GUIDED") is None and c.arm() is None and c.takeoff(20.0) is None
    c.advance(20.0)
    assert c.goto(150.0, 0.0, 20.0) is not None  # inside: refused
    assert c.goto(300.0, 0.0, 20.0) is None  # beyond: flies, but brakes at the border
    c.advance(60.0)
    assert c.mode == "BRAKE"
    assert 80.0 < c.state.x < 100.0 and c.state.speed_mps < 0.1


@pytest.mark.parametrize(("url", "charges", "resets"), [
    ("sim", True, True), ("sim:charges", True, True), ("sim:resets", False, True),
    ("sim:drains", False, False),
])
def test_sim_battery_kinds(url: str, charges: bool, resets: bool) -> None:
    """``sim:resets`` has ArduPilot SITL's battery (drains on a charger pad, accepts a reset),
    ``sim:drains`` a real Tello's (drains, refuses a reset)."""
    opts = VehicleOptions(profile=PROFILE, pads=(PAD,), start=(PAD.x, PAD.y, PAD.z),
                          soc=0.5, speedup=1.0)
    v = open_vehicle(url, opts)
    assert isinstance(v, SimVehicle) and v.url == (url if url != "sim:charges" else "sim")
    assert v.can_charge is charges

    async def go() -> tuple[bool, float, float]:
        await v.connect()
        try:
            t0 = v.telemetry
            assert t0 is not None
            await asyncio.sleep(40.0)  # on the charger pad, disarmed
            t1 = v.telemetry
            assert t1 is not None
            return await v.set_battery(0.9), t0.soc, t1.soc
        finally:
            await v.close()

    accepted, before, after = run_virtual(go())
    assert accepted is resets
    assert (after > before) is charges
    assert v.copter.state.soc == pytest.approx(0.9 if resets else after, abs=0.02)


def test_an_unknown_sim_battery_is_refused() -> None:
    with pytest.raises(BadVehicleUrl, match="battery"):
        VehicleOptions(battery="solar")
    with pytest.raises(BadVehicleUrl, match="sim:solar"):
        open_vehicle("sim:solar")
