"""The ground station's simulated world: a paced virtual clock on its own thread.

Its ``sim`` vehicles and the runners flying them share that clock, off the screen's loop, so
a delivery flown in the ground station is the same flight at any playback speed and under
any load; the clock can be held and stepped (a paused simulator).
"""

from __future__ import annotations

import asyncio
import threading
import time
from typing import Any

import pytest

from gcs.simworld import SimWorld
from gcs.tui.app import GcsSetup, SkywayApp
from gcs.tui.slots import LinkState
from maps import load_map
from tests.helpers_flights import sydney_network


def test_work_runs_on_the_worlds_thread_and_its_clock_is_vehicle_time() -> None:
    world = SimWorld(None)  # max: sleeping takes no wall time
    try:
        async def nap() -> tuple[str, float]:
            loop = asyncio.get_running_loop()
            t0 = loop.time()
            await asyncio.sleep(3600.0)
            return threading.current_thread().name, loop.time() - t0

        w0 = time.monotonic()
        name, slept = world.submit(nap()).result(timeout=30)
        assert name == "skyway-simworld" and slept == pytest.approx(3600.0)
        assert time.monotonic() - w0 < 30  # an hour of vehicle time, not of the wall clock
    finally:
        world.close()


def test_a_held_world_stands_still_until_advanced() -> None:
    world = SimWorld(None)
    try:
        world.hold()
        t0 = world.now()
        done = threading.Event()

        async def wake_at(seconds: float) -> float:
            await asyncio.sleep(seconds)
            done.set()
            return asyncio.get_running_loop().time()

        fut = world.submit(wake_at(5.0))
        assert not done.wait(0.3) and world.now() == t0  # held: the timer is not due
        world.advance(2.0)
        assert not done.wait(0.3)
        assert world.now() == pytest.approx(t0 + 2.0)  # it ran 2 s and stopped again
        world.advance(3.0)
        assert fut.result(timeout=10) == pytest.approx(t0 + 5.0)
        world.release()
        assert world.submit(wake_at(100.0)).result(timeout=10) == pytest.approx(t0 + 105.0)
    finally:
        world.close()


def test_cancelling_the_caller_cancels_the_work_in_the_world() -> None:
    world = SimWorld(10.0)
    cancelled = threading.Event()

    async def forever() -> None:
        try:
            await asyncio.sleep(1e9)
        except asyncio.CancelledError:
            cancelled.set()
            raise

    async def caller() -> None:
        task = asyncio.ensure_future(world.run(forever()))
        await asyncio.sleep(0.1)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    try:
        asyncio.run(caller())
        assert cancelled.wait(5.0)
    finally:
        world.close()
    with pytest.raises(RuntimeError, match="closed"):
        world.submit(forever())


def _fly_in_the_ground_station(speedup: float) -> Any:
    graph, profile = sydney_network()
    city = load_map("sydney-cbd")

    async def run() -> Any:
        app = SkywayApp(GcsSetup(city=city, graph=graph, profile=profile, vehicles=("sim",),
                                 source="world-tower", destination="international-tower-2",
                                 planner="mixed", speedup=speedup))
        async with app.run_test(size=(150, 45)) as pilot:
            for _ in range(600):
                slot = app.vehicle_slot
                if slot is not None and slot.state == LinkState.CONNECTED and app.plan:
                    break
                if slot is not None and slot.state == LinkState.CONNECTED and not app.plan:
                    app.action_plan()
                    await pilot.pause(0.5)
                await pilot.pause(0.05)
            assert app.plan is not None and app.plan.stops
            app.action_fly()
            for _ in range(2400):  # bounded: 120 s of wall time
                if app.result is not None and app.runner is None:
                    break
                await pilot.pause(0.05)
            return app.result

    return asyncio.run(run())


def test_the_ground_station_flies_the_same_delivery_at_20x_and_200x() -> None:
    """The runner shares the sim's clock in the ground station too: the same stops and SoC an
    order of magnitude of playback speed apart (the screen's load never enters the flight)."""
    slow, fast = _fly_in_the_ground_station(20.0), _fly_in_the_ground_station(200.0)
    assert slow is not None and fast is not None
    assert slow.delivered and fast.delivered, (slow, fast)
    assert slow.replans == fast.replans == 0
    assert [s.node for s in slow.stops] == [s.node for s in fast.stops]
    assert slow.stops  # the delivery charges on the way: the stop is part of what matches
    for a, b in zip(slow.stops, fast.stops, strict=True):
        assert a.soc_arrive == pytest.approx(b.soc_arrive, abs=0.01)
        assert a.soc_depart == pytest.approx(b.soc_depart, abs=0.01)
    assert slow.soc == pytest.approx(fast.soc, abs=0.01)
    assert slow.flown_s == pytest.approx(fast.flown_s, abs=1.0)
