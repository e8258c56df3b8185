"""The ground station as a fleet view (``App.run_test``): the README's fleet example flown end to
end on ``sim`` drones at a high speedup, on the fleet's own paced simulated clock; the fleet
table, the orders queue, the pad strips, a drone selected into the single-vehicle panels, an
order typed while the fleet flies, and the testbed's scale in centimetres.

Every wait is bounded and waits for a state, never for a time: the fleet's outcome does not
depend on how fast this machine runs it. The fleet plan is checked by the independent checker
(``tests.fleet_checker``), the landed intervals as flown against the pads' slots here.
"""

from __future__ import annotations

import io
import json
import re
import shlex
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from rich.console import Console
from textual.pilot import Pilot
from textual.widgets import DataTable, RichLog, Static, TabbedContent

from gcs.cli import build_parser, main
from gcs.cmd_gcs import gcs_setup
from gcs.fleet_session import Booking, FleetSnapshot
from gcs.tui.app import SkywayApp
from gcs.tui.fleetview import FleetPanel
from gcs.tui.mapview import MapView, scale_label
from gcs.tui.occupancy import BOOKED, LANDED, strip
from gcs.tui.telemetry import TelemetryPanel
from tests.fleet_checker import check
from tests.helpers_fleet import seeded_fleet
from tests.helpers_tui import submit

ROOT = Path(__file__).resolve().parents[1]
SIZE = (170, 50)
SPEEDUP = "60"  # fleet seconds per wall second, when the machine keeps up
INF = float("inf")
TYPED = ("aurora-place", "grosvenor-place")  # the order typed while the fleet flies


def readme_gcs_fleet_command() -> list[str]:
    """The README's fleet example in the ground station: its ``skyway gcs --fleet`` line."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    lines = [ln.strip() for ln in text.splitlines()
             if re.match(r"(\.venv/bin/)?skyway gcs .*--fleet", ln.strip())]
    assert lines, "the README shows no 'skyway gcs --fleet' example"
    words = shlex.split(lines[0])
    return words[words.index("gcs"):]


@pytest.fixture
def data_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    d = tmp_path / "data"
    monkeypatch.setenv("SKYWAY_DATA_DIR", str(d))
    monkeypatch.chdir(ROOT)  # the README's paths are relative to the clone
    return d


def app_for(argv: list[str]) -> SkywayApp:
    args = build_parser().parse_args(argv)
    return SkywayApp(gcs_setup(args))


def snap_of(app: SkywayApp) -> FleetSnapshot | None:
    return app.query_one(FleetPanel).snap


s0 = FleetSnapshot(t=0.0, drones=(), orders=(), pads={}, slots={}, events={},
                   fleet_lines=(), conflicts=0, speedup=None)  # before the first


async def until(pilot: Pilot[Any], cond: Callable[[], bool], timeout: float, what: str) -> None:
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            app = pilot.app
            assert isinstance(app, SkywayApp)
            s = snap_of(app)
            pytest.fail(f"timed out after {timeout} s waiting for {what}; fleet at "
                        f"{s.t if s else None} s, orders "
                        f"{[(o.id, o.state) for o in s.orders] if s else None}; log: "
                        f"{app.event_log.lines_text[-6:]}")
        await pilot.pause(0.05)


async def enter_order(pilot: Pilot[Any], text: str) -> None:
    """Enter ``text`` in the new-order field; returns once the panel has taken it."""
    await submit(pilot, "#fleet-order", text)


def all_delivered(app: SkywayApp, ids: set[str]) -> Callable[[], bool]:
    def cond() -> bool:
        s = snap_of(app)
        if s is None:
            return False
        got = {o.id: o.state for o in s.orders}
        return (ids <= set(got) and all(got[i] == "delivered" for i in ids)
                and all(d.state == "idle" for d in s.drones))
    return cond


def column(table: DataTable[Any], key: str) -> list[str]:
    return [str(table.get_cell(r, key)) for r in table.rows]


def peak_landed(flown: tuple[tuple[str, str, float, float | None], ...]) -> dict[str, int]:
    """Most drones landed at once per pad, from the flown [t0, t1) intervals (None: open)."""
    out: dict[str, int] = {}
    for pad in {f[0] for f in flown}:
        ivs = [(t0, INF if t1 is None else t1) for p, _d, t0, t1 in flown if p == pad]
        out[pad] = max(sum(1 for a, b in ivs if a <= t < b or a == t == b) for t, _ in ivs)
    return out


def rendered(renderable: Any) -> str:
    console = Console(width=160, record=True, file=io.StringIO())
    console.print(renderable)
    return console.export_text()


def test_the_readme_fleet_example_flies_end_to_end_in_the_ground_station(
        data_dir: Path) -> None:
    argv = [*readme_gcs_fleet_command(), "--speedup", SPEEDUP]
    args = build_parser().parse_args(argv)
    fleet_file, orders_file = Path(args.fleet), Path(args.orders)
    order_lines = orders_file.read_text().splitlines()
    order_ids = {json.loads(ln)["id"] for ln in order_lines if ln.strip()}
    app = SkywayApp(gcs_setup(args))
    setup = app.setup.fleet
    assert setup is not None
    # The plan the ground station flies passes the independent checker.
    drones = [{"id": d.id, "start": d.start, "soc": d.soc, "ready_s": d.ready_s,
               "profile": d.profile} for d in setup.planning]
    assert check(setup.plan.to_json(), app.graph, drones, order_lines) == []
    assert {a.order for a in setup.plan.assignments if a.order} == order_ids

    async def run() -> None:
        async with app.run_test(size=SIZE) as pilot:
            await until(pilot, all_delivered(app, order_ids), 180, "every order delivered")
            s = snap_of(app)
            assert s is not None and not s.error
            # The fleet table: every drone, idle at the end, with its SoC.
            table = app.query_one("#fleet-drones", DataTable)
            await until(pilot, lambda: column(table, "state") == ["idle"] * len(s.drones),
                        10, "the fleet table to show the final states")
            assert column(table, "drone") == [d.id for d in setup.drones]
            assert all(c.endswith("%") for c in column(table, "SoC"))
            # The orders queue: every order, delivered, with its touchdown.
            orders = app.query_one("#fleet-orders", DataTable)
            assert set(column(orders, "order")) == order_ids
            assert set(column(orders, "state")) == {"delivered"}
            assert all(c != "-" for c in column(orders, "ETA"))
            # Pad strips (drawn when their tab shows): a pad a drone delivered to shows
            # its landing.
            app.query_one("#side", TabbedContent).active = "tab-pads"
            strips = app.query_one("#fleet-pads", Static)
            dest = json.loads(order_lines[0])["destination"]
            await until(pilot, lambda: f"{dest} " in str(strips.render()), 10, "the strips")
            pads = str(strips.render())
            row = next(ln for ln in pads.splitlines() if ln.strip().startswith(f"{dest} "))
            assert LANDED in row, pads
            # As flown: no pad ever held more drones than its slots.
            assert s.conflicts == 0
            slots = {str(v): a["pad"].slots for v, a in app.graph.nodes(data=True)}
            assert all(n <= slots[p] for p, n in peak_landed(s.flown).items()), s.flown
            # Every drone on the map with its label and heading, the selected one (the
            # first) as the drone arrow.
            view = app.query_one(MapView)
            assert {m.label for m in view.fleet} == {d.id for d in setup.drones}
            first = next(d for d in s.drones if d.id == setup.drones[0].id)
            assert first.telemetry is not None and view.drone is not None
            assert (view.drone.x, view.drone.y) == (first.telemetry.x, first.telemetry.y)
            frame = "\n".join("".join(seg.text for seg in row) for row in view.frame())
            assert all(d.id in frame for d in setup.drones), frame
            assert re.fullmatch(r"1 dot ≈ \d+\.\d m", str(view.border_subtitle))
            # Every drone's events in the event log, prefixed by the drone.
            for d in setup.drones:
                assert any(ln.startswith(f"{d.id}: delivered") or
                           ln.startswith(f"{d.id}: at ") for ln in app.event_log.lines_text)
        assert fleet_file.exists()

    import asyncio

    asyncio.run(run())
    logs = list((data_dir / "fleets").glob("*.jsonl"))
    assert len(logs) == 1
    recs = [json.loads(x) for x in logs[0].read_text().splitlines()]
    assert {r["order"] for r in recs if r["kind"] == "assignment" and r["order"]} == order_ids
    end = recs[-1]  # written when the ground station closed
    assert end["kind"] == "summary" and end["delivered"] == len(order_ids)
    assert end["undelivered"] == [] and end["conflicts"] == 0


def test_select_a_drone_and_type_orders_while_the_fleet_flies(data_dir: Path,
                                                               tmp_path: Path) -> None:
    # Real time at first, so that the order typed goes in while the plan is still being flown
    # (its last touchdown is some 600 s in); then 80x to fly the rest.
    app = app_for([*readme_gcs_fleet_command(), "--speedup", "1"])
    setup = app.setup.fleet
    assert setup is not None
    second = setup.drones[1].id

    async def run() -> None:
        async with app.run_test(size=SIZE) as pilot:
            await until(pilot, lambda: snap_of(app) is not None, 30, "a first snapshot")
            # Type orders while the fleet flies: one to plan, one with an unknown node.
            app.query_one("#side", TabbedContent).active = "tab-orders"
            await pilot.pause()
            note = app.query_one("#fleet-order-note", Static)
            await enter_order(pilot, f"{TYPED[0]} {TYPED[1]} 1.0")
            assert "n1" in str(note.render())
            await enter_order(pilot, f"{TYPED[0]} NOWHERE")
            assert "rejected" in str(note.render())
            more = tmp_path / "more.jsonl"  # loaded from a file: one good line, one bad
            more.write_text(json.dumps({"id": "l1", "source": "crown-sydney",
                                        "destination": "gateway", "payload_kg": 0.5})
                            + "\nnot json\n")
            await enter_order(pilot, f"load {more}")
            assert str(note.render()) == "handed to the fleet: l1; 1 line(s) rejected"
            assert any("unknown node 'NOWHERE'" in ln for ln in app.event_log.lines_text)
            await until(pilot, lambda: any(ln.text.startswith("order n1 ")
                                           for ln in (snap_of(app) or s0).fleet_lines),
                        30, "n1 planned")
            s = snap_of(app)
            assert s is not None
            given = next(ln for ln in s.fleet_lines if ln.text.startswith("order n1 "))
            assert given.text.startswith(f"order n1 {TYPED[0]} → {TYPED[1]}: to "), given
            assert given.t < setup.plan.makespan_s  # the fleet was flying its plan then
            app.set_speed(80.0)
            await until(pilot, lambda: (snap_of(app) or s0).speedup == 80.0, 10, "80x")
            # Select the second drone: its telemetry, its events, its arrow on the map.
            app.query_one("#side", TabbedContent).active = "tab-fleet"
            table = app.query_one("#fleet-drones", DataTable)
            table.focus()
            await pilot.press("down")
            panel = app.query_one(FleetPanel)
            await until(pilot, lambda: panel.selected == second, 10, "the second drone")
            tel = app.query_one(TelemetryPanel)
            await until(pilot, lambda: tel.vehicle.startswith(second), 10, "its telemetry")
            await until(pilot, lambda: tel.telemetry is not None, 10, "its telemetry")
            log = app.query_one("#fleet-events", RichLog)
            assert log.border_title == f"{second} events"
            await until(pilot, lambda: bool(log.lines), 10, "its events")
            assert f"at {setup.drones[1].start}" in "".join(
                seg.text for ln in log.lines for seg in ln)
            view = app.query_one(MapView)
            assert tel.telemetry is not None and view.drone is not None
            await until(pilot, lambda: view.drone is not None and tel.telemetry is not None
                        and (view.drone.x, view.drone.y) == (tel.telemetry.x, tel.telemetry.y),
                        10, "its arrow on the map")
            ids = {o.id for o in setup.orders} | {"n1", "l1"}
            await until(pilot, all_delivered(app, ids), 180, "n1 and the rest delivered")
            s = snap_of(app)
            assert s is not None
            n1 = next(o for o in s.orders if o.id == "n1")
            assert n1.typed and n1.drone in {d.id for d in setup.drones}
            assert any(ln.text.startswith("assigned n1") for ln in s.events[n1.drone])
            assert any(ln.text == f"delivered n1 at {TYPED[1]}" for ln in s.events[n1.drone])
            assert s.conflicts == 0
            slots = {str(v): a["pad"].slots for v, a in app.graph.nodes(data=True)}
            assert all(n <= slots[p] for p, n in peak_landed(s.flown).items()), s.flown
            orders = app.query_one("#fleet-orders", DataTable)
            await until(pilot, lambda: "n1" in column(orders, "order"), 10, "n1 in the queue")
            # An order with an id already used is refused by the fleet, not planned twice.
            panel.add_order(setup.orders[0])
            await until(pilot, lambda: any("already used" in ln
                                           for ln in app.event_log.lines_text),
                        10, "the duplicate refused")

    import asyncio

    asyncio.run(run())


def test_a_strip_shows_landed_booked_and_now() -> None:
    bs = [Booking("d1", 0.0, 10.0, True), Booking("d2", 20.0, 30.0, False)]
    s = strip(bs, 1, 40.0, 8, now=15.0)
    assert s[0:2] == LANDED * 2 and s[3] == "│" and s[4:6] == BOOKED * 2
    assert s[6:] == "··"
    # A drone landed as flown and still there: landed until now, then booked for good.
    here = [Booking("d3", 5.0, None, True), Booking("d3", 15.0, None, False)]
    s = strip(here, 1, 40.0, 8, now=15.0)
    assert s == "·" + LANDED * 2 + "│" + BOOKED * 4


def test_the_scale_label_reads_centimetres_below_a_metre() -> None:
    assert scale_label(2.5) == "1 dot ≈ 2.5 m"
    assert scale_label(0.0137) == "1 dot ≈ 1.4 cm"
    assert scale_label(0.25) == "1 dot ≈ 25 cm"


def test_the_testbed_map_scale_reads_in_centimetres(data_dir: Path) -> None:
    """The testbed is 3 m across: a dot is a centimetre or two, not "0.0 m"."""
    import asyncio

    app = app_for(["gcs", "--map", "testbed", "--vehicle", "sim"])

    async def run() -> None:
        async with app.run_test(size=SIZE) as pilot:
            view = app.query_one(MapView)
            await until(pilot, lambda: bool(view.border_subtitle), 10, "the scale label")
            assert re.fullmatch(r"1 dot ≈ \d\.\d cm", str(view.border_subtitle)), \
                view.border_subtitle
            await pilot.press("m", "minus", "minus")  # zoomed out: still centimetres
            assert re.fullmatch(r"1 dot ≈ \d+(\.\d)? cm", str(view.border_subtitle)), \
                view.border_subtitle

    asyncio.run(run())


def test_gcs_fleet_bad_input_exits_2(tmp_path: Path, data_dir: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["gcs", "--map", "testbed", "--orders", "x.jsonl"]) == 2
    assert "--fleet" in capsys.readouterr().err
    mav = tmp_path / "mav.json"
    mav.write_text(json.dumps({"drones": [{"id": "m", "start": "A",
                                           "vehicle": "mavlink:udpin:127.0.0.1:14550"}]}))
    assert main(["gcs", "--map", "testbed", "--fleet", str(mav)]) == 2
    assert "drone 'm' flies mavlink" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"drones": [{"id": "x", "start": "NOWHERE"}]}))
    assert main(["gcs", "--map", "testbed", "--fleet", str(bad)]) == 2
    assert "'start'" in capsys.readouterr().err
    fleet = ROOT / "examples" / "sydney-fleet.json"
    assert main(["gcs", "--fleet", str(fleet), "--orders", "-"]) == 2
    assert "--orders -" in capsys.readouterr().err
    assert main(["gcs", "--fleet", str(fleet), "--strategy", "nope"]) == 2
    assert "nope" in capsys.readouterr().err


def _sydney_fleet(seed: int, drones: int, orders: int) -> tuple[Any, list[Any], list[Any],
                                                                list[str], list[str]]:
    import argparse

    from gcs.cmd_map import network_from_args
    from planners.fleet_model import parse_fleet, parse_orders

    _city, graph, prof = network_from_args(argparse.Namespace(map="sydney-cbd", drone=None))
    nodes = sorted(str(n) for n in graph.nodes)
    fleet, lines = seeded_fleet(nodes, drones, orders, seed, max_payload_kg=3.0,
                                ready_within_s=600.0)
    ds = parse_fleet(fleet, set(nodes), prof)
    os_, _rej, _n = parse_orders(lines, graph)
    return graph, ds, os_, lines, nodes


def test_orders_given_while_a_sydney_fleet_flies_are_delivered_without_conflicts() -> None:
    """Headless and deterministic: on the virtual clock at max speed, orders handed in at
    fixed fleet times (as the ground station hands them in) are planned against the live
    book, flown and delivered; the flown landings never overfill a pad."""
    import asyncio
    import random

    from gcs.fleet_orders import LiveOrders
    from gcs.fleet_run import fly_fleet, open_vehicles, planning_drones
    from gcs.simtime import run_virtual
    from planners.fleet import plan_fleet
    from planners.fleet_model import Order

    graph, drones, orders, lines, nodes = _sydney_fleet(7, 4, 8)
    planning = planning_drones(drones)
    fp = plan_fleet(graph, planning, orders)
    drone_dicts = [{"id": d.id, "start": d.start, "soc": d.soc, "ready_s": d.ready_s,
                    "profile": d.profile} for d in planning]
    assert check(fp.to_json(), graph, drone_dicts, lines) == []
    live = LiveOrders(graph, planning, fp, orders, "mixed")
    rng = random.Random(3)
    given = [Order(f"n{k}", *rng.sample(nodes, 2), 1.0) for k in range(4)]
    slots = {str(v): a["pad"].slots for v, a in graph.nodes(data=True)}

    async def fly() -> list[dict[str, Any]]:
        task = asyncio.ensure_future(fly_fleet(graph, drones, fp, open_vehicles(graph, drones),
                                               live=live))
        for k, order in enumerate(given):
            while live.ctx is None or live.ctx.now() < 150.0 * (k + 1):
                await asyncio.sleep(1.0)
            assert live.add(order) is None, order
        wanted = {o.id for o in orders} | {o.id for o in given}
        while not (all(live.orders[i].state == "delivered" for i in wanted)
                   and all(live._idle(d) for d in live.drones)):
            assert not live.ended, live.ended
            await asyncio.sleep(5.0)
        out = live.ctx.flown.conflicts(slots)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        return out

    assert run_virtual(fly(), None) == []
    for order in given:
        st = live.orders[order.id]
        assert st.typed and st.state == "delivered" and st.touchdown_s is not None
        assert st.touchdown_s >= st.order.ready_s  # ready when given: never before
        assert any(ln.text.startswith(f"assigned {order.id}") for ln in live.events[st.drone])
