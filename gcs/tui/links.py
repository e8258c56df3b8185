"""The vehicle links controller: connects each vehicle slot (gcs.tui.slots) and keeps it current.

A slot is plain state (URL, vehicle, connection state, latest telemetry); ``VehicleLinks`` connects
it in a worker and fills it, with state, not errors. ``vehicle_options`` gives a simulator the
network's origin and pads, as ``skyway fly`` does.

An in-process ``sim`` vehicle lives in the app's simulated world (``gcs.simworld``): its physics
and the runner flying it share that world's paced virtual clock, off the app's loop, so what it
does never depends on how busy the screen is. The app talks to it through the world and reads
its telemetry snapshots at the screen's pace. Vehicles over sockets (MAVLink, Tello) run their
own clocks and stay on the app's loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import deque
from collections.abc import Coroutine, Sequence
from pathlib import Path
from typing import Any, TypeVar

from textual.css.query import NoMatches
from textual.widgets import Input

from gcs.tui.base import SAMPLE_EVERY_S, GroundStation, sample_due
from gcs.tui.battery import BatteryGauge
from gcs.tui.commandbar import VehicleCommand
from gcs.tui.mapview import Drone, MapView
from gcs.tui.slots import LinkState, VehicleSlot
from gcs.tui.telemetry import TelemetryPanel
from links import BadVehicleUrl, LinkError, VehicleOptions
from links.vehicle import StatusText, Telemetry
from planners import DroneProfile

T = TypeVar("T")

LINK_STALE_S = 2.0  # no fresh telemetry (or heartbeat) for this long shows the link as lost
MIN_SPEEDUP, MAX_SPEEDUP = 0.25, 500.0  # the speed control's range (times real time)
CLOSE_S = 2.0  # wall seconds a vehicle gets to close when the app quits


def is_sim(url: str) -> bool:
    """Whether ``url`` names the in-process simulated vehicle."""
    return url == "sim" or url.startswith("sim:")


def vehicle_options(graph: Any, profile: DroneProfile, *, start: str | None = None,
                    speedup: float = 1.0, tlog: Path | None = None) -> VehicleOptions:
    """Options for ``open_vehicle``, as ``skyway fly`` makes them; the start roof defaults to the
    first node when ``start`` is not a node."""
    from gcs.cmd_fly import vehicle_options as fly_options

    node = start if start is not None and start in graph else next(iter(graph.nodes))
    opts: VehicleOptions = fly_options(graph, profile, node, speedup=speedup, tlog=tlog)
    return opts


class VehicleLinks:
    """The ground station's vehicle links: connect each slot in a worker, stream its
    telemetry, watch for stale links, send command-bar commands, set the sim's speed."""

    def __init__(self, app: GroundStation) -> None:
        self.app = app
        self._seq = 0
        self._last_sample: dict[str, float] = {}
        # In-process sims whose snapshots ``paint`` reads, with the SoC samples their world took.
        self._watched: dict[str, tuple[VehicleSlot, deque[Telemetry]]] = {}
        # The selected vehicle's SoC samples since the last paint, and the telemetry on the
        # screen: the panels redraw once a paint, however fast telemetry comes.
        self._socs: list[float] = []
        self._shown: Telemetry | None = None

    def connect(self, url: str) -> VehicleSlot:
        """Add a vehicle slot for ``url`` and connect it in a worker; failures become its state."""
        self._seq += 1
        slot = VehicleSlot(key=f"v{self._seq}", url=url)
        self.app.slots[slot.key] = slot
        if self.app.selected is None:
            self.app.selected = slot.key
        self.show_slots()
        self.app.run_worker(self._link(slot), group="links", exit_on_error=False)
        return slot

    def select(self, key: str) -> None:
        """Fly missions with the vehicle in slot ``key``."""
        if key in self.app.slots:
            self.app.selected = key
            slot = self.app.slots[key]
            self.app.log_event(f"selected vehicle {slot.url}")
            self._socs = []  # the previous vehicle's
            self.app.query_one(BatteryGauge).reset()
            self.show_slots()
            self.show_telemetry(slot)

    def show_slots(self) -> None:
        from gcs.tui.vehicles import VehiclesPanel

        with contextlib.suppress(Exception):
            self.app.query_one(VehiclesPanel).show(self.app.slots.values(), self.app.selected)

    async def _link(self, slot: VehicleSlot) -> None:
        from links import open_vehicle

        source = self.app.names.get(self.app.query_one("#source", Input).value.strip())
        sim = is_sim(slot.url)
        # An in-process sim runs at speedup 1 of its world's clock; the world is paced.
        opts = vehicle_options(self.app.graph, self.app.profile, start=source,
                               speedup=1.0 if sim else self.app.setup.speedup)
        app_loop = asyncio.get_running_loop()
        try:
            vehicle = open_vehicle(slot.url, opts)
            slot.vehicle = vehicle
            if sim:
                slot.world = self.app.world
            self.app.log_event(f"connecting {slot.url}…")
            url = slot.url

            def said(st: StatusText) -> None:
                app_loop.call_soon_threadsafe(
                    lambda: self.app.log_event(f"{url}: autopilot: {st.text}",
                                               level="warn" if st.severity <= 4 else "info"))

            vehicle.subscribe_status(said)
            await self.on_vehicle(slot, vehicle.connect(
                timeout_s=self.app.setup.connect_timeout_s))
        except (BadVehicleUrl, LinkError, OSError, ImportError) as exc:
            slot.state, slot.detail = LinkState.FAILED, str(exc)
            self.app.log_event(f"{slot.url}: connection failed: {exc}", level="error")
            self.show_slots()
            return
        slot.state, slot.fresh_at = LinkState.CONNECTED, time.monotonic()
        self.app.log_event(f"{slot.url}: connected", level="good")
        self.show_slots()
        if slot.hosted():
            await self._watch(slot)
            return
        try:
            async for t in vehicle.stream(rate_hz=10.0):
                self.take(slot, t)
        except LinkError as exc:
            slot.state, slot.detail = LinkState.LOST, str(exc)
            self.app.log_event(f"{slot.url}: {exc}", level="error")
            self.show_slots()

    async def _watch(self, slot: VehicleSlot) -> None:
        """Keep an in-process sim's SoC history as sampled in its world every ``SAMPLE_EVERY_S``
        vehicle seconds, at any speed, for ``paint`` to show with its latest snapshot (only a
        reference, safe to read); until the link's worker is cancelled."""
        assert slot.vehicle is not None and slot.world is not None
        vehicle = slot.vehicle
        samples: deque[Telemetry] = deque(maxlen=10_000)

        async def sample() -> None:
            while True:
                if vehicle.telemetry is not None:
                    samples.append(vehicle.telemetry)
                await asyncio.sleep(SAMPLE_EVERY_S)

        sampler = slot.world.submit(sample())
        self._watched[slot.key] = (slot, samples)
        try:
            await asyncio.Event().wait()
        finally:
            self._watched.pop(slot.key, None)
            sampler.cancel()

    def paint(self) -> None:
        """Show what came since the last paint (every ``SHOW_EVERY_S`` wall seconds): each
        in-process sim's latest snapshot and samples, and the selected vehicle's telemetry."""
        for watched, samples in list(self._watched.values()):
            taken = [samples.popleft() for _ in range(len(samples))]
            t = watched.vehicle.telemetry if watched.vehicle is not None else None
            if t is not None and (t is not watched.telemetry or taken):
                self.take(watched, t, taken)
        selected = self.app.vehicle_slot
        if selected is None or (selected.telemetry is self._shown and not self._socs):
            return
        socs, self._socs = self._socs, []
        with contextlib.suppress(NoMatches):  # the app is closing down
            self.app.query_one(BatteryGauge).record(*socs)
            self.show_telemetry(selected)

    async def on_vehicle(self, slot: VehicleSlot, coro: Coroutine[Any, Any, T]) -> T:
        """Await a call on ``slot``'s vehicle where the vehicle lives (its world, or here)."""
        if slot.world is not None:
            return await slot.world.run(coro)
        return await coro

    async def close_all(self) -> None:
        """Close every vehicle (each gets ``CLOSE_S``), then stop the simulated world."""
        for slot in self.app.slots.values():
            if slot.vehicle is not None:
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(self.on_vehicle(slot, slot.vehicle.close()), CLOSE_S)
        await asyncio.to_thread(self.app.world.close)

    def take(self, slot: VehicleSlot, t: Telemetry,
             samples: Sequence[Telemetry] | None = None) -> None:
        """Take ``t`` as the slot's telemetry, for the next ``paint``; the battery gauge
        records ``samples`` (default: ``t``) at most every ``SAMPLE_EVERY_S`` vehicle seconds
        while the vehicle flies by hand (in a mission, mission control records the runner's SoC
        instead)."""
        slot.telemetry, slot.fresh_at = t, time.monotonic()
        if slot.key != self.app.selected:
            return
        for s in () if self.app.runner is not None else (t,) if samples is None else samples:
            if s.armed and sample_due(self._last_sample.get(slot.key), s.time_s):
                self._last_sample[slot.key] = s.time_s
                self._socs.append(s.soc)

    def show_telemetry(self, slot: VehicleSlot) -> None:
        panel = self.app.query_one(TelemetryPanel)
        self._shown = slot.telemetry
        panel.vehicle, panel.link_state = slot.url, slot.state.value
        panel.speedup = self.app.speedup if slot.hosted() else self.app.setup.speedup
        panel.telemetry = slot.telemetry
        t = slot.telemetry
        if t is not None:
            self.app.query_one(BatteryGauge).soc = t.soc
            self.app.query_one(MapView).drone = Drone(t.x, t.y, t.heading_deg)

    def check_links(self) -> None:
        """Mark links lost when the vehicle says so or its telemetry went stale."""
        now = time.monotonic()
        for slot in self.app.slots.values():
            if slot.state not in (LinkState.CONNECTED, LinkState.LOST) or slot.hosted():
                continue  # an in-process sim has no link to lose
            t = slot.telemetry
            stale = now - slot.fresh_at > LINK_STALE_S
            lost = stale or (t is not None and (not t.link_ok
                                                or t.heartbeat_age_s > LINK_STALE_S))
            new = LinkState.LOST if lost else LinkState.CONNECTED
            if new != slot.state:
                slot.state = new
                slot.detail = "" if not lost else (
                    f"no telemetry for {now - slot.fresh_at:.1f} s" if stale or t is None
                    else f"heartbeat {t.heartbeat_age_s:.1f} s old")
                self.app.log_event(f"{slot.url}: {'link lost' if lost else 'link restored'}"
                               f"{': ' + slot.detail if lost else ''}",
                               level="error" if lost else "good")
                self.show_slots()
                if slot.key == self.app.selected:
                    self.show_telemetry(slot)

    def set_speed(self, speedup: float) -> None:
        """Play the in-process simulated vehicles at ``speedup`` times real time from now on,
        also mid-flight: their world's clock runs on from where it is at the new rate. Vehicles
        over sockets (MAVLink, Tello) keep the speed their simulator was started with."""
        speedup = min(max(speedup, MIN_SPEEDUP), MAX_SPEEDUP)
        self.app.speedup = speedup
        self.app.world.set_speedup(speedup)
        changed = [slot.url for slot in self.app.slots.values() if slot.hosted()]
        self.app.query_one(TelemetryPanel).speedup = speedup
        where = ", ".join(changed) if changed else "no simulated vehicle yet"
        self.app.log_event(f"speed {speedup:g}x ({where})")

    def command(self, command: VehicleCommand) -> None:
        """Send a command to the selected vehicle (in a worker); refusals are logged."""
        slot = self.app.vehicle_slot
        if slot is None or slot.vehicle is None or slot.state != LinkState.CONNECTED:
            self.app.log_event(f"{command.text}: no connected vehicle selected", level="error")
            return
        if self.app.runner is not None and command.method not in ("land", "return_home", "hold"):
            self.app.log_event(f"{command.text}: a mission is flying; abort it first",
                               level="error")
            return
        if self.app.runner is not None:
            self.app.cancel_workers("mission")
            self.app.runner, self.app.runner_world = None, None
        self.app.run_worker(self._command(slot, command), group="commands",
                           exit_on_error=False)

    async def _command(self, slot: VehicleSlot, command: VehicleCommand) -> None:
        assert slot.vehicle is not None
        self.app.log_event(f"> {command.text} ({slot.url})")
        try:
            await self.on_vehicle(slot, getattr(slot.vehicle, command.method)(*command.args))
        except LinkError as exc:
            self.app.log_event(f"{command.text}: {exc}", level="error")
            return
        self.app.log_event(f"{command.text}: done", level="good")
