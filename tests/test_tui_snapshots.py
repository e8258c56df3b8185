"""SVG snapshots of the ground station's main screen: planned, and mid-flight on ``sim``.

Deterministic by construction: a fixed terminal size, solve times hidden, and the ground
station's simulated world held by the test (``SimWorld.hold``): the copter and the runner flying
it only move when the test advances simulated time, so a mid-flight screen is the same on
every run. Update with
``pytest tests/test_tui_snapshots.py --snapshot-update`` after checking the new pictures.
"""

from __future__ import annotations

import argparse
from typing import Any

import pytest
from textual.pilot import Pilot

from gcs.cmd_map import network_from_args
from gcs.tui.app import GcsSetup, SkywayApp
from gcs.tui.slots import LinkState
from links.kinematics import PHYSICS_DT

SIZE = (150, 45)
SOURCE, DESTINATION = "gateway", "world-tower"  # across the CBD, with a charging stop


@pytest.fixture(scope="module")
def sydney() -> tuple[Any, Any, Any]:
    city, graph, profile = network_from_args(argparse.Namespace(map="sydney-cbd", drone=None))
    assert SOURCE in graph and DESTINATION in graph
    return city, graph, profile


def _app(sydney: tuple[Any, Any, Any], vehicles: tuple[str, ...]) -> SkywayApp:
    city, graph, profile = sydney
    return SkywayApp(GcsSetup(city=city, graph=graph, profile=profile, vehicles=vehicles,
                              source=SOURCE, destination=DESTINATION, planner="mixed",
                              show_timings=False))


async def _wait(pilot: Pilot[Any], cond: Any, timeout: float = 20.0) -> None:
    for _ in range(int(timeout / 0.05)):
        if cond():
            return
        await pilot.pause(0.05)
    pytest.fail("timed out")


async def _plan(pilot: Pilot[Any]) -> None:
    app = pilot.app
    assert isinstance(app, SkywayApp)
    await pilot.press("p")
    await _wait(pilot, lambda: app.plan is not None)
    assert app.plan is not None and app.plan.stops
    await pilot.pause(0.2)


def test_snapshot_planned(snap_compare: Any, sydney: Any) -> None:
    assert snap_compare(_app(sydney, ()), terminal_size=SIZE, run_before=_plan)


def test_snapshot_mid_flight(snap_compare: Any, sydney: Any) -> None:
    async def fly_then_pause(pilot: Pilot[Any]) -> None:
        app = pilot.app
        assert isinstance(app, SkywayApp)
        slot = app.vehicle_slot
        assert slot is not None
        await _wait(pilot, lambda: slot.state == LinkState.CONNECTED)
        world = app.world
        await _plan(pilot)
        await pilot.press("f")
        await _wait(pilot, lambda: app.runner is not None)
        await _wait(pilot, lambda: slot.telemetry is not None)
        assert slot.telemetry is not None
        v0 = slot.telemetry.time_s  # vehicle time when the world was held (its last tick)
        for step in range(1, 25):  # 48 simulated seconds, in steps the UI and the runner see
            world.advance(2.0)
            due = v0 + 2.0 * step - 2 * PHYSICS_DT
            await _wait(pilot, lambda due=due: slot.telemetry is not None
                        and slot.telemetry.time_s >= due)
            await pilot.pause(0.2)
        assert app.runner is not None, "still flying"
        t = slot.telemetry
        assert t is not None and t.armed and t.speed_mps > 1.0
        await pilot.pause(0.3)

    app = _app(sydney, ("sim",))
    # Held from its first instant (the vehicle connects at world time 0, its physics ticks
    # from there): the simulator and the runner move only when the test says so, and then as
    # fast as the CPU goes: the same steps at any speed, on any machine.
    app.world.hold()
    app.world.set_speedup(None)
    assert snap_compare(app, terminal_size=SIZE, run_before=fly_then_pause)
