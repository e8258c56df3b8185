"""Pilot tests of the ground station's controls: map zoom, pan and picking, compare, help,
command palette, the MAVProxy command bar on ``sim``, pads marked busy or free from the command
bar (before planning and mid-flight), failed connections, and ``skyway gcs``."""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import io
from typing import Any

import pytest
from rich.console import Console
from textual import events
from textual.command import CommandPalette
from textual.widgets import DataTable, Input, Static

from gcs.cli import main
from gcs.cmd_map import network_from_args
from gcs.tui.app import GcsSetup, SkywayApp
from gcs.tui.commandbar import (
    DEFAULT_BUSY_S,
    CommandError,
    CommandSuggester,
    PadCommand,
    VehicleCommand,
    parse_command,
)
from gcs.tui.help import HelpScreen
from gcs.tui.mapview import BUSY_GLYPH, FG, FG_BUSY, MapView
from gcs.tui.pads import busy_windows
from gcs.tui.slots import LinkState
from links.vehicle import LandedState
from planners.plan import Plan, Request
from planners.registry import backends, make_planner
from tests.helpers_tui import logged, submit

SIZE = (150, 45)


@pytest.fixture(scope="module")
def testbed() -> tuple[Any, Any, Any]:
    return network_from_args(argparse.Namespace(map="testbed", drone=None))


@pytest.fixture(scope="module")
def sydney() -> tuple[Any, Any, Any]:
    return network_from_args(argparse.Namespace(map="sydney-cbd", drone=None))


def _app(net: tuple[Any, Any, Any], **kw: Any) -> SkywayApp:
    city, graph, profile = net
    kw.setdefault("vehicles", ())
    return SkywayApp(GcsSetup(city=city, graph=graph, profile=profile, **kw))


async def _until(pilot: Any, cond: Any, timeout: float = 30.0) -> None:
    for _ in range(int(timeout / 0.05)):
        if cond():
            return
        await pilot.pause(0.05)
    pytest.fail(f"timed out; log: {pilot.app.event_log.lines_text[-5:]}")


def test_map_zooms_pans_and_click_picks_the_nearest_node(testbed: Any) -> None:
    _, graph, _ = testbed

    async def run() -> None:
        app = _app(testbed, source="A", destination="H")
        async with app.run_test(size=SIZE) as pilot:
            view = app.query_one(MapView)
            await pilot.pause()
            fitted = view.view
            await pilot.press("plus")
            zoomed = view.view
            assert zoomed.m_per_dot == pytest.approx(fitted.m_per_dot / 1.5)
            await pilot.press("right")
            assert view.view.cx == pytest.approx(zoomed.cx + 16 * zoomed.m_per_dot)
            await pilot.press("0")
            assert view.view == fitted
            # click on the cell holding node "C": the source field gets it, then destination
            for node, field in (("C", "#source"), ("E", "#destination")):
                cell = view.view.cell_of(graph.nodes[node]["x"], graph.nodes[node]["y"])
                assert cell is not None
                await pilot.click(MapView, offset=(cell[0] + 1, cell[1] + 1))  # inside border
                await pilot.pause()
                assert app.query_one(field, Input).value == node
            assert (view.source, view.destination) == ("C", "E")

    asyncio.run(run())


def test_mouse_wheel_zooms_and_a_drag_pans_without_picking(testbed: Any) -> None:
    async def run() -> None:
        app = _app(testbed, source="A", destination="H")
        async with app.run_test(size=SIZE) as pilot:
            view = app.query_one(MapView)
            await pilot.pause()
            fitted = view.view
            # the wheel: the terminal sends a scroll event at the pointer's cell
            view.post_message(events.MouseScrollUp(view, 20, 10, 0, -1, 0, False, False, False))
            await pilot.pause()
            assert view.view.m_per_dot == pytest.approx(fitted.m_per_dot / 1.25)
            view.post_message(events.MouseScrollDown(view, 20, 10, 0, 1, 0, False, False, False))
            await pilot.pause()
            assert view.view.m_per_dot == pytest.approx(fitted.m_per_dot)
            # a drag of 4 columns right and 2 rows down moves the map with the pointer
            before = view.view
            await pilot.mouse_down(MapView, offset=(10, 10))
            await pilot.hover(MapView, offset=(14, 12))
            await pilot.mouse_up(MapView, offset=(14, 12))
            await pilot.pause()
            assert view.view.cx == pytest.approx(before.cx - 4 * 2 * before.m_per_dot)
            assert view.view.cy == pytest.approx(before.cy + 2 * 4 * before.m_per_dot)
            # a drag is not a click: the form keeps its source and destination
            assert app.query_one("#source", Input).value == "A"
            assert app.query_one("#destination", Input).value == "H"

    asyncio.run(run())


def test_compare_runs_every_backend_side_by_side(testbed: Any) -> None:
    _, graph, profile = testbed
    names = [b.name for b in backends()]

    async def run() -> None:
        app = _app(testbed, source="A", destination="H", planner="exact")
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("c")
            table = app.query_one("#compare-rows", DataTable)
            await _until(pilot, lambda: table.row_count == len(names), 60)
            rows = [table.get_row_at(i) for i in range(table.row_count)]
            assert sorted(r[0] for r in rows) == sorted(names)
            exact = make_planner("exact", graph, profile).plan(Request("A", "H"))
            assert isinstance(exact, Plan)
            best = [r for r in rows if r[3] == "best"]
            assert best and float(best[0][2]) == pytest.approx(exact.arrive_s, abs=0.1)

    asyncio.run(run())


def test_help_screen_and_command_palette_list_every_action(testbed: Any) -> None:
    async def run() -> None:
        app = _app(testbed, source="A", destination="H")
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("question_mark")
            await pilot.pause()
            assert isinstance(app.screen, HelpScreen)
            console = Console(width=100, record=True, file=io.StringIO())
            console.print(app.screen.query_one("#help-keys", Static).content)
            keys = console.export_text()
            for word in ("Plan", "Compare", "Fly", "Abort", "Land now", "Zoom in", "takeoff 10",
                         "pad busy NODE [SECONDS]", "pad free NODE"):
                assert word in keys, word
            await pilot.press("escape")
            assert not isinstance(app.screen, HelpScreen)
            titles = [c.title for c in app.get_system_commands(app.screen)]
            for _, title, _ in SkywayApp.ACTIONS:
                assert title in titles
            # every action has a key binding shown in the footer
            bound = {b.action for b in SkywayApp.BINDINGS if hasattr(b, "action")}
            assert {a for a, _, _ in SkywayApp.ACTIONS} <= bound
            await pilot.press("ctrl+p")
            await pilot.pause()
            assert isinstance(app.screen, CommandPalette)
            await pilot.press(*"compare back")
            await pilot.pause(0.5)
            await pilot.press("enter")
            await pilot.pause(0.3)
            assert not isinstance(app.screen, CommandPalette)
            table = app.query_one("#compare-rows", DataTable)  # the palette ran "compare"
            await _until(pilot, lambda: table.row_count == len(backends()), 60)

    asyncio.run(run())


def test_command_bar_flies_the_selected_sim_with_mavproxy_words(testbed: Any) -> None:
    city, graph, profile = testbed
    # The testbed drone hovers 4.5 s on a charge: at 5x that is under a wall second, less
    # than a loaded machine may take between two typed commands. These words are the point
    # here, not the battery: a drone that hovers for minutes.
    enduring = dataclasses.replace(profile, drain_per_s=profile.drain_per_s / 50)

    async def run() -> None:
        app = _app((city, graph, enduring), vehicles=("sim",), source="A", speedup=5.0)
        async with app.run_test(size=SIZE) as pilot:
            slot = next(iter(app.slots.values()))
            await _until(pilot, lambda: slot.state == LinkState.CONNECTED)
            z0 = slot.telemetry.z  # type: ignore[union-attr]
            await pilot.press("colon")
            bar = app.query_one("#command", Input)
            for line in ("mode guided", "arm throttle", "takeoff 3"):
                bar.insert_text_at_cursor(line)  # typed at once: see test_tui_app.type_into
                await pilot.press("enter")
                await _until(pilot, logged(app, f"{line}: done"))
            # "done" is the vehicle's word; the slot's telemetry shows it a poll later.
            await _until(pilot, lambda: slot.telemetry is not None
                         and slot.telemetry.landed == LandedState.IN_AIR, 5)
            t = slot.telemetry
            assert t is not None and t.armed and z0 + 2.0 < t.z < z0 + 3.5  # climbed about 3 m
            bar.insert_text_at_cursor("takeoff x")
            await pilot.press("enter")
            await _until(pilot, lambda: any("not a number" in s for s in app.event_log.lines_text))
            bar.insert_text_at_cursor("land")
            await pilot.press("enter")
            await _until(pilot, lambda: "land: done" in app.event_log.lines_text, 20)
            await _until(pilot, lambda: slot.telemetry is not None
                         and slot.telemetry.landed == LandedState.ON_GROUND, 5)
            assert slot.telemetry is not None and slot.telemetry.z < z0 + 0.5

    asyncio.run(run())


@pytest.mark.slow
def test_connection_failures_show_as_state_not_tracebacks(testbed: Any) -> None:
    async def run() -> None:
        app = _app(testbed, vehicles=("bogus:thing",), connect_timeout_s=1.0, source="A",
                   destination="H")
        async with app.run_test(size=SIZE) as pilot:
            bad = next(iter(app.slots.values()))
            await _until(pilot, lambda: bad.state == LinkState.FAILED)
            assert "bogus:thing" in bad.detail
            # nothing listens on this TCP port: refused, shown in the vehicles table
            await pilot.press("v")
            url = app.query_one("#vehicle-url", Input)
            url.insert_text_at_cursor("mavlink:tcp:127.0.0.1:9")
            await pilot.press("enter")
            await _until(pilot, lambda: len(app.slots) == 2)
            tcp = app.vehicle_slot
            assert tcp is not None and tcp.url == "mavlink:tcp:127.0.0.1:9"
            await _until(pilot, lambda: tcp.state == LinkState.FAILED, 15)
            table = app.query_one("#vehicle-rows", DataTable)
            states = [str(table.get_row_at(i)[2]) for i in range(table.row_count)]
            assert states.count("failed") == 2
            app.action_plan()
            await _until(pilot, lambda: app.plan is not None)
            app.action_fly()
            assert "connect one" in str(app.query_one("#form-error").render())

    asyncio.run(run())


def test_skyway_gcs_rejects_bad_options_with_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["gcs", "--map", "testbed", "--from", "Nowhere"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["skyway: error: --from: no node 'Nowhere' in map 'testbed'"]
    assert main(["gcs", "--map", "testbed", "--planner", "nope"]) == 2
    assert "--planner: unknown planner 'nope'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["gcs", "--speedup", "0"])
    assert exc.value.code == 2


# djitellopy binds UDP 8889/8890 process-wide, and the emulator a fixed loopback port: under
# pytest-xdist every Tello test runs in the one worker of this group.
@pytest.mark.xdist_group("tello")
@pytest.mark.slow
def test_switch_between_sim_and_a_tello_emulator_each_with_its_own_telemetry(
    testbed: Any,
) -> None:
    from links.tellosim import TelloEmulator

    emulator = TelloEmulator(start=(0.0, 0.0, 0.0), speedup=5.0).start()

    async def run() -> None:
        app = _app(testbed, vehicles=("sim",), source="A", speedup=5.0)
        async with app.run_test(size=SIZE) as pilot:
            sim = next(iter(app.slots.values()))
            await _until(pilot, lambda: sim.state == LinkState.CONNECTED)
            await pilot.press("v")
            pilot.app.query_one("#vehicle-url", Input).insert_text_at_cursor(emulator.url)
            await pilot.press("enter")
            await _until(pilot, lambda: len(app.slots) == 2)
            tello = app.vehicle_slot
            assert tello is not None and tello.url == emulator.url
            await _until(pilot, lambda: tello.state == LinkState.CONNECTED
                         and tello.telemetry is not None, 20)
            assert tello.telemetry is not None and sim.telemetry is not None
            assert tello.telemetry is not sim.telemetry
            # pick the sim again from the table: its row is the first
            table = app.query_one("#vehicle-rows", DataTable)
            table.focus()
            table.move_cursor(row=0)
            await pilot.press("enter")
            await _until(pilot, lambda: app.selected == sim.key)
            assert str(table.get_row_at(0)[0]) == "▶" and str(table.get_row_at(1)[0]) == ""

    try:
        asyncio.run(run())
    finally:
        emulator.close()


# ------------------------------------------------------------------ pads busy / free (issue 6)
NAMES = {"Tower 2": "t2", "t2": "t2", "World Tower": "world-tower", "world-tower": "world-tower"}


@pytest.mark.parametrize(("line", "expected"), [
    ("pad busy world-tower", PadCommand("busy", "world-tower", DEFAULT_BUSY_S,
                                        "pad busy world-tower")),
    ("pad busy WORLD-TOWER 90", PadCommand("busy", "world-tower", 90.0,
                                           "pad busy WORLD-TOWER 90")),
    ("pad busy world tower 1e2", PadCommand("busy", "world-tower", 100.0,
                                            "pad busy world tower 1e2")),
    # a name ending in a number is the node, not a duration
    ("pad busy Tower 2", PadCommand("busy", "t2", DEFAULT_BUSY_S, "pad busy Tower 2")),
    ("pad busy tower 2 30", PadCommand("busy", "t2", 30.0, "pad busy tower 2 30")),
    ("pad free World Tower", PadCommand("free", "world-tower", 0.0, "pad free World Tower")),
])
def test_pad_words_parse_to_pad_commands_with_nodes_resolved(
    line: str, expected: PadCommand,
) -> None:
    got = parse_command(line, names=NAMES)
    assert got == expected and not isinstance(got, VehicleCommand)


@pytest.mark.parametrize(("line", "needle"), [
    ("pad busy Nowhere", "pad busy: no node or building named 'Nowhere'"),
    ("pad busy Nowhere 60", "pad busy: no node or building named 'Nowhere'"),
    ("pad busy world-tower soon", "pad busy: seconds 'soon' is not a number"),
    ("pad busy world-tower -5", "pad busy: seconds must be a positive number, got '-5'"),
    ("pad busy world-tower inf", "seconds must be a positive number"),
    ("pad free", "pad free: name a node"),
    ("pad frob world-tower", "pad: expected 'pad busy NODE [SECONDS]' or 'pad free NODE'"),
    ("pad free Nowhere", "pad free: no node or building named 'Nowhere'"),
])
def test_bad_pad_words_say_what_is_wrong(line: str, needle: str) -> None:
    with pytest.raises(CommandError) as exc:
        parse_command(line, names=NAMES)
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_command_bar_completes_node_names_after_a_pad_verb() -> None:
    suggester = CommandSuggester(["pad busy ", "takeoff 10"], NAMES)
    # the Input casefolds what was typed before asking (case-insensitive suggester)
    assert asyncio.run(suggester.get_suggestion("pad busy wor")) == "pad busy World Tower"
    assert asyncio.run(suggester.get_suggestion("pad free t")) == "pad free t2"
    assert asyncio.run(suggester.get_suggestion("pad busy zz")) is None
    assert asyncio.run(suggester.get_suggestion("pad b")) == "pad busy "
    assert asyncio.run(suggester.get_suggestion("tak")) == "takeoff 10"


async def _command(pilot: Any, line: str) -> None:
    """Enter a line in the command bar; returns once the app has taken it."""
    await submit(pilot, "#command", line, timeout=30.0)


def _cell_text(view: MapView, node: str, graph: Any) -> tuple[str, Any]:
    """The glyph and style the map draws in the cell of ``node``."""
    cell = view.view.cell_of(graph.nodes[node]["x"], graph.nodes[node]["y"])
    assert cell is not None
    col, row = cell
    chars = [(ch, seg.style) for seg in view.redraw()[row] for ch in seg.text]
    return chars[col]


def test_pad_busy_before_planning_is_avoided_and_pad_free_lets_plans_use_it(sydney: Any) -> None:
    graph = sydney[1]
    src, dst = "world-tower", "international-tower-2"
    pad = "international-tower-3"  # where this delivery charges on the bundled network
    name = graph.nodes[pad]["name"]
    windows0 = busy_windows(graph, pad)

    async def run() -> None:
        app = _app(sydney, source=src, destination=dst, planner="mixed")
        async with app.run_test(size=SIZE) as pilot:
            await _command(pilot, f"pad busy {name}")  # by building name, as the form takes
            assert f"pad {pad} busy for 600 s (0:00–10:00): the next plan avoids it" \
                in app.event_log.lines_text
            assert app.graph is not graph and busy_windows(app.graph, pad)[-1] == (0.0, 600.0)
            assert busy_windows(graph, pad) == windows0  # never edited in place
            assert app.query_one(MapView).busy == (pad,)
            app.query_one(MapView).focus()
            await pilot.press("p")
            await _until(pilot, lambda: app.plan is not None)
            avoided = app.plan
            assert avoided is not None and avoided.path[-1] == dst
            assert pad not in [s.node for s in avoided.stops] and avoided.stops
            assert all(not (st.node == pad and st.arrive_s < 600.0) for st in avoided.stops)

            # freed with the plan shown: it is planned again and may stop there again
            await _command(pilot, f"pad free {pad}")
            assert f"pad {pad} free: planning the delivery shown again" in app.event_log.lines_text
            await _until(pilot, lambda: app.plan is not avoided)
            freed = app.plan
            assert freed is not None and pad in [s.node for s in freed.stops]
            assert freed.arrive_s <= avoided.arrive_s + 1e-6  # one constraint fewer
            assert busy_windows(app.graph, pad) == ()
            assert app.query_one(MapView).busy == ()
            table = app.query_one("#plan-rows", DataTable)
            assert pad in [table.get_row_at(i)[1] for i in range(table.row_count)]

            # busy while it does not meet the shown plan's stop: the plan stands
            stop = next(st for st in freed.stops if st.node == pad)
            await _command(pilot, f"pad busy {pad} {stop.arrive_s / 2:.0f}")
            assert app.plan is freed
            assert app.event_log.lines_text[-1].endswith("the next plan avoids it")
            # busy over the stop: the shown plan lands there, so it is planned again
            await _command(pilot, f"pad busy {pad}")
            assert f"pad {pad} busy for 600 s: the plan shown lands there; planning again" \
                in app.event_log.lines_text
            await _until(pilot, lambda: app.plan is not freed)
            assert app.plan is not None and pad not in [s.node for s in app.plan.stops]
            table = app.query_one("#plan-rows", DataTable)
            assert pad not in [table.get_row_at(i)[1] for i in range(table.row_count)]

    asyncio.run(run())


def test_a_busy_pad_is_drawn_distinctly_until_it_is_freed(testbed: Any) -> None:
    _, graph, _ = testbed
    pad = "C"  # off the A -> H path: nothing else is drawn in its cell

    async def run() -> None:
        app = _app(testbed, source="A", destination="H")
        async with app.run_test(size=SIZE) as pilot:
            view = app.query_one(MapView)
            glyph, _ = _cell_text(view, pad, graph)
            assert glyph != BUSY_GLYPH
            await _command(pilot, "pad busy rooftop c 30")
            assert view.busy == (pad,)
            glyph, style = _cell_text(view, pad, graph)
            assert glyph == BUSY_GLYPH and style.color.name == FG[FG_BUSY]
            await _command(pilot, "pad free C")
            assert view.busy == ()
            assert _cell_text(view, pad, graph)[0] != BUSY_GLYPH

    asyncio.run(run())


def test_bad_pad_lines_give_a_one_line_reason_and_change_nothing(testbed: Any) -> None:
    _, graph, _ = testbed

    async def run() -> None:
        app = _app(testbed, source="A", destination="H")
        async with app.run_test(size=SIZE) as pilot:
            for line, reason in (
                ("pad busy Nowhere", "command: pad busy: no node or building named 'Nowhere'"),
                ("pad busy C soon", "command: pad busy: seconds 'soon' is not a number"),
                ("pad busy C 0", "command: pad busy: seconds must be a positive number, "
                                 "got '0'"),
                ("pad", "command: pad: expected 'pad busy NODE [SECONDS]' or 'pad free NODE'"),
                ("pad free Nowhere", "command: pad free: no node or building named 'Nowhere'"),
            ):
                before = len(app.event_log.lines_text)
                await _command(pilot, line)
                assert app.event_log.lines_text[before:] == [reason], line
            assert app.graph is graph and app.query_one(MapView).busy == ()
            # freeing a pad that is not busy says so and leaves the network alone
            assert busy_windows(graph, "C") == ()
            await _command(pilot, "pad free C")
            assert app.event_log.lines_text[-1] == "pad C was not busy" and app.graph is graph

    asyncio.run(run())


@pytest.mark.slow  # a flight paced in real time (the ground station plays for a watcher)
def test_pad_busy_mid_flight_on_sim_replans_at_the_next_node_and_still_delivers(
    sydney: Any,
) -> None:
    _, graph, _ = sydney
    src, dst = "world-tower", "international-tower-2"

    async def run() -> None:
        app = _app(sydney, vehicles=("sim",), source=src, destination=dst, planner="mixed",
                   speedup=10.0)
        async with app.run_test(size=SIZE) as pilot:
            slot = next(iter(app.slots.values()))
            await _until(pilot, lambda: slot.state == LinkState.CONNECTED)
            app.action_plan()
            await _until(pilot, lambda: app.plan is not None)
            plan = app.plan
            assert plan is not None and plan.stops
            first = plan.stops[0].node
            assert plan.path[1] != first  # a node to replan at before the stop
            app.action_fly()
            # As soon as the mission runs (lifting off): the replan is due at the first node
            # flown past.
            await _until(pilot, lambda: app.runner is not None)
            runner = app.runner
            assert runner is not None
            # The operator pauses the simulation while typing (the world keeps flying at 10x
            # however slow the screen is: a loaded machine could type past the node).
            app.world.hold()
            await _command(pilot, f"pad busy {first} 3600")  # outlasts the flight
            assert f"pad {first} busy for 3600 s: replanning at the next node" \
                in app.event_log.lines_text
            # the map shows it once the mission's network has it (in the simulated world)
            await _until(pilot, lambda: app.query_one(MapView).busy == (first,))
            app.world.release()
            assert app.graph is graph  # the mission's network changed, not the app's
            await _until(pilot, lambda: app.runner is None, 60)
            result = app.result
            assert result is not None and result.delivered, result
            replans = [line for line in app.event_log.lines_text
                       if line.startswith(f"replanned at {plan.path[1]} (pad {first} busy")]
            assert replans, "\n".join(app.event_log.lines_text)
            assert first not in [s.node for s in result.stops], "\n".join(
                app.event_log.lines_text)
            table = app.query_one("#plan-rows", DataTable)
            rows = [table.get_row_at(i)[1] for i in range(table.row_count)]
            assert first not in rows and rows[0] == plan.path[1] and rows[-1] == dst
            # what is left of the window carries over to the next plan on the app's network
            left = [line for line in app.event_log.lines_text
                    if line.startswith(f"pad {first} stays busy for ")]
            assert len(left) == 1
            t0, t1 = busy_windows(runner.graph, first)[-1]
            assert t1 - t0 == pytest.approx(3600.0)
            start, end = busy_windows(app.graph, first)[-1]
            assert start == 0.0 and t1 - runner.now() <= end < t1 - t0 - 10.0
            assert busy_windows(graph, first) == ()

    asyncio.run(run())


@pytest.mark.slow  # a flight paced in real time (the ground station plays for a watcher)
def test_the_speed_changes_mid_flight_by_key_and_by_command(
    sydney: tuple[Any, Any, Any],
) -> None:
    """``]`` doubles the simulated vehicle's playback speed, ``[`` halves it, ``speed K`` sets
    it, mid-flight: the sim's world clock runs on from where it is at the new rate, the
    telemetry panel shows it, and the delivery still lands. ``speed max`` and ``speed 0`` are
    refused. Even at 200x while the commands are typed the runner keeps up: it shares the
    sim's clock, so the flight is the one planned whatever the speed."""
    from gcs.tui.telemetry import TelemetryPanel

    async def run() -> None:
        app = _app(sydney, vehicles=("sim",), source="world-tower",
                   destination="international-tower-2", planner="mixed", speedup=10.0)
        async with app.run_test(size=SIZE) as pilot:
            slot = next(iter(app.slots.values()))
            await _until(pilot, lambda: slot.state == LinkState.CONNECTED)
            world = app.world
            assert slot.world is world and world.speedup == 10.0
            app.action_plan()
            await _until(pilot, lambda: app.plan is not None)
            plan = app.plan
            assert plan is not None
            app.action_fly()
            await _until(pilot, lambda: app.runner is not None)
            await _until(pilot, lambda: slot.telemetry is not None and slot.telemetry.armed)
            app.query_one(MapView).focus()
            await pilot.press("right_square_bracket")
            assert world.speedup == 20.0 and app.speedup == 20.0
            assert app.query_one(TelemetryPanel).speedup == 20.0
            t0 = world.now()
            await pilot.press("left_square_bracket")
            assert world.speedup == 10.0
            assert world.now() >= t0  # the clock runs on, it does not jump back
            await _command(pilot, "speed 200")
            assert world.speedup == 200.0 and "speed 200x (sim)" in app.event_log.lines_text
            for bad in ("speed max", "speed 0", "speed fast"):
                before = len(app.event_log.lines_text)
                await _command(pilot, bad)
                assert world.speedup == 200.0
                new = app.event_log.lines_text[before:]  # the flight logs on meanwhile
                assert any(line.startswith("command: speed") for line in new), new
            await _until(pilot, lambda: app.runner is None, 90)
            result = app.result
            assert result is not None and result.delivered, result
            assert result.replans == 0 and [s.node for s in result.stops] == [
                s.node for s in plan.stops], result

    asyncio.run(run())
