"""Pilot tests of the ground station (``App.run_test``): plan, fly on ``sim`` and on the MAVLink
simulator over UDP, infeasible requests, and link loss when the simulator dies mid-flight."""

from __future__ import annotations

import argparse
import asyncio
import io
import re
import time
from collections.abc import Callable
from typing import Any

import networkx as nx
import numpy as np
import pytest
from rich.console import Console
from textual.pilot import Pilot
from textual.widgets import DataTable, Input, ProgressBar, Static

from gcs.cmd_map import network_from_args
from gcs.tui.app import GcsSetup, SkywayApp
from gcs.tui.links import vehicle_options
from gcs.tui.mapview import MapView
from gcs.tui.slots import LinkState
from links.mavsim import MavSim
from planners.plan import Infeasible, Plan, Request
from planners.registry import make_planner
from tests.helpers_tui import logged

SIZE = (150, 45)


@pytest.fixture(scope="module")
def testbed() -> tuple[Any, Any, Any]:
    return network_from_args(argparse.Namespace(map="testbed", drone=None))


@pytest.fixture(scope="module")
def sydney() -> tuple[Any, Any, Any]:
    return network_from_args(argparse.Namespace(map="sydney-cbd", drone=None))


async def until(pilot: Pilot[Any], cond: Callable[[], bool], timeout: float, what: str) -> float:
    """Let the app run until ``cond()``; returns the wall seconds it took."""
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            app = pilot.app
            assert isinstance(app, SkywayApp)
            pytest.fail(f"timed out after {timeout} s waiting for {what}; form: "
                        f"{form_error(app)!r}; log: {app.event_log.lines_text[-6:]}")
        await pilot.pause(0.05)
    return time.monotonic() - t0


async def type_into(pilot: Pilot[Any], selector: str, text: str, *, keys: bool = True) -> None:
    """Focus a field, clear it and type ``text`` key by key (or paste it: ``keys=False``; a
    simulator busy on the CPU makes every simulated key press wait for the app to go idle)."""
    field = pilot.app.query_one(selector, Input)
    field.focus()
    await pilot.pause()
    assert field.has_focus, selector
    field.value = ""
    if keys:
        await pilot.press(*text)
    else:
        field.insert_text_at_cursor(text)
    assert field.value == text


def far_pair(graph: Any) -> tuple[str, str]:
    """The two nodes of the largest component farthest apart (a delivery that needs stops)."""
    comps: list[set[str]] = list(nx.connected_components(graph))
    biggest = max(len(c) for c in comps)
    nodes = sorted(next(c for c in comps if len(c) == biggest))
    xy = np.array([(graph.nodes[n]["x"], graph.nodes[n]["y"]) for n in nodes])
    d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    i, j = np.unravel_index(int(np.argmax(d)), d.shape)
    return nodes[int(i)], nodes[int(j)]


def rendered(widget: Any) -> str:
    """What a widget shows, as plain text."""
    console = Console(width=100, record=True, file=io.StringIO())
    console.print(widget.render())
    return console.export_text()


def form_error(app: SkywayApp) -> str:
    return str(app.query_one("#form-error", Static).render())


def test_enter_source_and_destination_plan_and_see_the_stops_table(sydney: Any) -> None:
    city, graph, profile = sydney
    # across the CBD: the cbd-demo drone cannot fly it on one charge
    src, dst = far_pair(graph)

    async def run() -> None:
        app = SkywayApp(GcsSetup(city=city, graph=graph, profile=profile, vehicles=(),
                                 planner="paper"))
        async with app.run_test(size=SIZE) as pilot:
            await type_into(pilot, "#source", src)
            await type_into(pilot, "#destination", dst)
            await pilot.press("enter")
            await until(pilot, lambda: app.plan is not None, 20, "a plan")
            plan = app.plan
            assert plan is not None and plan.source == src and plan.destination == dst
            assert plan.stops, "this delivery needs charging stops"
            table = app.query_one("#plan-rows", DataTable)
            assert table.row_count == len(plan.stops) + 2
            nodes = [table.get_row_at(i)[1] for i in range(table.row_count)]
            assert nodes == [src, *(s.node for s in plan.stops), dst]
            # the stop rows show the plan's SoC on arrival and the charge time
            first = table.get_row_at(1)
            assert first[5] == f"{plan.stops[0].soc_arrive * 100:.0f}%"
            summary = str(app.query_one("#plan-summary", Static).render())
            assert f"{len(plan.stops)} stop(s)" in summary and "solve" in summary
            view = app.query_one(MapView)
            assert view.path == plan.path and view.stops == tuple(s.node for s in plan.stops)
            assert (view.source, view.destination) == (src, dst)

    asyncio.run(run())


def test_infeasible_request_shows_its_reason_in_the_form(testbed: Any) -> None:
    city, graph, profile = testbed
    src, dst = "A", "H"
    soc = profile.reserve + 0.01  # barely above the reserve: no hop is possible
    expected = make_planner("exact", graph, profile).plan(Request(src, dst, soc=soc))
    assert isinstance(expected, Infeasible)

    async def run() -> None:
        app = SkywayApp(GcsSetup(city=city, graph=graph, profile=profile, vehicles=(),
                                 source=src, destination=dst, planner="exact"))
        async with app.run_test(size=SIZE) as pilot:
            await type_into(pilot, "#soc", f"{soc}")
            await pilot.press("enter")
            await until(pilot, lambda: "infeasible" in form_error(app), 20, "the reason")
            assert app.plan is None
            assert "exact" in form_error(app)
            assert app.query_one("#plan-rows", DataTable).row_count == 0
            # a field that is wrong names itself
            await type_into(pilot, "#destination", "Nowhere")
            await pilot.press("enter")
            await until(pilot, lambda: "destination: no node" in form_error(app), 5, "culprit")

    asyncio.run(run())


def _fly_and_wait(app: SkywayApp, pilot: Pilot[Any], timeout: float) -> Any:
    async def go() -> Any:
        before = app.result
        app.action_fly()  # the f key; pressed in tests without a CPU-busy simulator
        await until(pilot, lambda: (app.result is not before and app.runner is None)
                    or form_error(app).startswith("fly:"), timeout, "the mission to end")
        assert not form_error(app).startswith("fly:"), form_error(app)
        return app.result

    return go()


@pytest.mark.slow
def test_fly_on_sim_until_delivered_then_switch_to_mavlink_over_udp(sydney: Any) -> None:
    city, graph, profile = sydney
    src, dst = "world-tower", "international-tower-2"  # about 2 minutes with a charging stop
    hop = ("gateway", "quay-quarter-tower")  # one hop, no stop

    async def run() -> None:
        app = SkywayApp(GcsSetup(city=city, graph=graph, profile=profile, vehicles=("sim",),
                                 source=src, destination=dst, planner="mixed", speedup=30.0))
        async with app.run_test(size=SIZE) as pilot:
            await until(pilot, lambda: app.vehicle_slot is not None
                        and app.vehicle_slot.state == LinkState.CONNECTED, 10, "sim")
            app.action_plan()
            await until(pilot, lambda: app.plan is not None, 20, "a plan")
            assert app.plan is not None and app.plan.stops
            bar = app.query_one("#battery-bar", ProgressBar)
            result = await _fly_and_wait(app, pilot, 60)
            assert result is not None and result.delivered, result
            assert result.path[0] == src and result.path[-1] == dst and result.stops
            history = app.query_one("#battery").history  # type: ignore[attr-defined]
            assert len(history) >= 5 and min(history) < history[0] - 0.2
            # charged at a stop: SoC only ever rises on a pad, and the gauge saw it rise
            assert max(h - min(history[: i + 1]) for i, h in enumerate(history)) > 0.02
            # The gauge follows the telemetry (a landed sim charges on): wait for it, bounded.
            slot = app.vehicle_slot
            assert slot is not None
            await until(pilot, lambda: slot.telemetry is not None
                        and abs(bar.progress - slot.telemetry.soc * 100) <= 1.0, 5,
                        "the battery bar to show the telemetry's SoC")
            assert any(f"delivered at {dst}" in line for line in app.event_log.lines_text)
            assert app.flight_log is not None and app.flight_log.exists()
            # the source follows the drone: it now stands at the destination
            assert app.query_one("#source", Input).value == dst

            # a MAVLink simulator on UDP, standing elsewhere: connect it from the Vehicles panel
            opts = vehicle_options(graph, profile, start=hop[0], speedup=5.0)
            sim = MavSim("udpin:127.0.0.1:0", profile=profile, pads=opts.pads,
                         origin=opts.origin, start=opts.start, speedup=5.0,
                         ready_after_s=1.0).start()
            try:
                app.action_vehicles()
                await type_into(pilot, "#vehicle-url", sim.url, keys=False)
                await pilot.press("enter")
                await until(pilot, lambda: len(app.slots) == 2, 5, "a second vehicle slot")
                mav = app.vehicle_slot
                assert mav is not None and mav.url == sim.url
                await until(pilot, lambda: mav.state == LinkState.CONNECTED, 20, "MAVLink")
                assert mav.telemetry is not None
                app.action_delivery()
                await type_into(pilot, "#source", hop[0], keys=False)
                await type_into(pilot, "#destination", hop[1], keys=False)
                first = app.plan
                await pilot.press("enter")
                await until(pilot, lambda: app.plan is not first, 20, "a new plan")
                assert app.plan is not None and app.plan.path == hop
                result = await _fly_and_wait(app, pilot, 60)
                assert result is not None and result.delivered, result
                t = mav.telemetry
                hx, hy = graph.nodes[hop[1]]["x"], graph.nodes[hop[1]]["y"]
                assert t is not None and abs(t.x - hx) < 2.0 and abs(t.y - hy) < 2.0
                panel = rendered(app.query_one("#telemetry"))
                assert sim.url in panel
                # over a socket the panel says how far the vehicle runs ahead of its state
                assert re.search(r"lag \d+\.\d\d s", panel), panel
                # both vehicles are still listed, each with its own state
                assert {s.url for s in app.slots.values()} == {"sim", sim.url}
            finally:
                sim.stop()

    asyncio.run(run())


@pytest.mark.slow  # a flight paced in real time (the ground station plays for a watcher)
def test_mavlink_simulator_killed_mid_flight_shows_link_loss_within_3_s(sydney: Any) -> None:
    city, graph, profile = sydney
    src, dst = far_pair(graph)
    planner = make_planner("paper", graph, profile)
    assert isinstance(planner.plan(Request(src, dst)), Plan)

    async def run() -> None:
        opts = vehicle_options(graph, profile, start=src, speedup=2.0)
        sim = MavSim("udpin:127.0.0.1:0", profile=profile, pads=opts.pads, origin=opts.origin,
                     start=opts.start, speedup=2.0, ready_after_s=1.0).start()
        app = SkywayApp(GcsSetup(city=city, graph=graph, profile=profile,
                                 vehicles=(sim.url,), source=src, destination=dst,
                                 planner="paper", speedup=2.0))
        try:
            async with app.run_test(size=SIZE) as pilot:
                slot = next(iter(app.slots.values()))
                await until(pilot, lambda: slot.state == LinkState.CONNECTED, 20, "MAVLink")
                app.action_plan()
                await until(pilot, lambda: app.plan is not None, 20, "a plan")
                app.action_fly()
                await until(pilot, lambda: slot.telemetry is not None and slot.telemetry.armed
                            and slot.telemetry.z > graph.nodes[src]["z"] + 0.5, 20, "airborne")
                sim.stop()
                killed = time.monotonic()
                took = await until(pilot, lambda: slot.state == LinkState.LOST, 3.0,
                                   "link loss")
                assert took < 3.0 and time.monotonic() - killed < 3.0
                panel = rendered(app.query_one("#telemetry"))
                assert "LOST" in panel and sim.url in panel
                assert any("link lost" in line for line in app.event_log.lines_text)
                app.action_abort()  # the runner, left without a link, gives up on its own time
        finally:
            sim.stop()

    asyncio.run(run())


def test_fresh_start_prefills_a_delivery_that_needs_a_stop_or_two(sydney: Any) -> None:
    from gcs.runner import RunnerOptions, planning_profile
    from gcs.tui.demo import demo_pair

    _, graph, profile = sydney
    planning = planning_profile(profile, RunnerOptions().reserve_margin)
    pair = demo_pair(graph, planning, "mixed")
    assert pair is not None
    plan = make_planner("mixed", graph, planning).plan(Request(*pair))
    assert isinstance(plan, Plan) and 1 <= len(plan.stops) <= 2
    assert all(graph.nodes[n].get("name") for n in pair)  # landmarks, when the map names them


@pytest.mark.slow  # a flight paced in real time (the ground station plays for a watcher)
def test_abort_lands_at_a_rooftop_and_land_now_lands_where_it_is(sydney: Any) -> None:
    city, graph, profile = sydney
    src, dst = "world-tower", "international-tower-2"

    async def run() -> None:
        app = SkywayApp(GcsSetup(city=city, graph=graph, profile=profile, vehicles=("sim",),
                                 source=src, destination=dst, planner="mixed", speedup=20.0))
        async with app.run_test(size=SIZE) as pilot:
            slot = next(iter(app.slots.values()))
            await until(pilot, lambda: slot.state == LinkState.CONNECTED, 10, "sim")
            app.action_plan()
            await until(pilot, lambda: app.plan is not None, 20, "a plan")
            app.action_fly()
            await until(pilot, lambda: any(line.startswith("leg 1/")
                                           for line in app.event_log.lines_text), 20, "a leg")
            app.world.hold()  # on leg 1 when the operator aborts, however loaded the machine
            app.action_abort()
            app.world.release()
            await until(pilot, lambda: app.runner is None, 60, "the abort to land")
            result = app.result
            assert result is not None and not result.delivered and result.outcome == "aborted"
            assert result.node in graph  # it landed on a rooftop
            assert any("aborted (user)" in line for line in app.event_log.lines_text)
            # take off again by hand, then "Land now" lands where it hovers
            bar = app.query_one("#command", Input)
            bar.focus()
            await pilot.pause()
            for line in ("arm throttle", "takeoff 5"):
                bar.value = line
                await pilot.press("enter")
                await until(pilot, logged(app, f"{line}: done"), 30, line)
            app.action_land_now()
            await until(pilot, lambda: "land: done" in app.event_log.lines_text, 20, "landing")
            await until(pilot, lambda: slot.telemetry is not None
                        and slot.telemetry.landed.value == "on_ground", 5, "on the ground")

    asyncio.run(run())


def test_the_map_loads_with_the_planners_precomputing_off_the_screen(testbed: Any) -> None:
    # ``exact``'s hop table (planners.exact_hops) is built by a worker as the map loads, so the
    # first long trip does not wait for it; the testbed's short trips would never build it.
    from planners.exact_hops import hop_table

    city, graph, profile = testbed
    graph = graph.copy()  # an index of its own: no other test has built its table

    async def run() -> None:
        app = SkywayApp(GcsSetup(city=city, graph=graph, profile=profile, vehicles=(),
                                 planner="exact"))
        async with app.run_test(size=SIZE) as pilot:
            planner: Any = app.planners.get(app.graph, "exact")
            await until(pilot, lambda: hop_table(planner.idx).ready, 20, "the hop table")
            assert app.planners.get(app.graph, "exact") is planner  # made once, then kept

    asyncio.run(run())
