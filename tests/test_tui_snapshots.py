"""SVG snapshots of the ground station's main screen: planned, and mid-flight on ``sim``.

Deterministic by construction: a fixed terminal size, solve times hidden, and the simulated
vehicle's clock held by the test (``HeldClock``): the copter only moves when the test advances
simulated time, so a mid-flight screen is the same on every run. Update with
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
from links.simclock import SimClock

SIZE = (150, 45)
SOURCE, DESTINATION = "gateway", "world-tower"  # across the CBD, with a charging stop


class HeldClock(SimClock):
    """A simulated clock that stands still until the test advances it: a paused simulator."""

    def __init__(self, start_s: float) -> None:
        super().__init__(1.0, start_s)
        self.t = start_s

    def now(self) -> float:
        return self.t

    def rebase(self, sim_s: float) -> None:
        self.t = sim_s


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
        vehicle: Any = slot.vehicle
        clock = HeldClock(vehicle.copter.state.time_s)
        vehicle.clock = clock  # the simulator now moves only when the test says so
        await _plan(pilot)
        await pilot.press("f")
        await _wait(pilot, lambda: app.runner is not None and slot.telemetry is not None
                    and slot.telemetry.armed)  # the runner armed and asked for take-off
        await pilot.pause(0.3)
        for _ in range(24):  # 48 simulated seconds, in steps the UI and the runner see each
            clock.t += 2.0
            await _wait(pilot, lambda: slot.telemetry is not None
                        and slot.telemetry.time_s >= clock.t - 2 * PHYSICS_DT)
            await pilot.pause(0.2)
        assert app.runner is not None, "still flying"
        t = slot.telemetry
        assert t is not None and t.armed and t.speed_mps > 1.0
        await pilot.pause(0.3)

    assert snap_compare(_app(sydney, ("sim",)), terminal_size=SIZE, run_before=fly_then_pause)
