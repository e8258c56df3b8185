"""The vehicle links controller: connects each vehicle slot (gcs.tui.slots) and keeps it current.

A slot is plain state (URL, vehicle, connection state, latest telemetry); ``VehicleLinks`` connects
it in a worker and fills it, with state, not errors. ``vehicle_options`` gives a simulator the
network's origin and pads, as ``skyway fly`` does.
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path
from typing import Any

from textual.widgets import Input

from gcs.tui.base import GroundStation
from gcs.tui.battery import BatteryGauge
from gcs.tui.commandbar import VehicleCommand
from gcs.tui.mapview import Drone, MapView
from gcs.tui.slots import LinkState, VehicleSlot
from gcs.tui.telemetry import TelemetryPanel
from links import BadVehicleUrl, LinkError, VehicleOptions
from links.simclock import LoopClock
from links.vehicle import StatusText
from planners import DroneProfile

LINK_STALE_S = 2.0  # no fresh telemetry (or heartbeat) for this long shows the link as lost
MIN_SPEEDUP, MAX_SPEEDUP = 0.25, 500.0  # the speed control's range (times real time)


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
        sim = slot.url == "sim" or slot.url.startswith("sim:")
        opts = vehicle_options(self.app.graph, self.app.profile, start=source,
                               speedup=self.app.speedup if sim else self.app.setup.speedup)
        try:
            vehicle = open_vehicle(slot.url, opts)
            slot.vehicle = vehicle
            self.app.log_event(f"connecting {slot.url}…")
            url = slot.url

            def said(st: StatusText) -> None:
                self.app.log_event(f"{url}: autopilot: {st.text}",
                                   level="warn" if st.severity <= 4 else "info")

            vehicle.subscribe_status(said)
            await vehicle.connect(timeout_s=self.app.setup.connect_timeout_s)
        except (BadVehicleUrl, LinkError, OSError, ImportError) as exc:
            slot.state, slot.detail = LinkState.FAILED, str(exc)
            self.app.log_event(f"{slot.url}: connection failed: {exc}", level="error")
            self.show_slots()
            return
        slot.state, slot.fresh_at = LinkState.CONNECTED, time.monotonic()
        self.app.log_event(f"{slot.url}: connected", level="good")
        self.show_slots()
        try:
            async for t in vehicle.stream(rate_hz=10.0):
                self._on_telemetry(slot, t)
        except LinkError as exc:
            slot.state, slot.detail = LinkState.LOST, str(exc)
            self.app.log_event(f"{slot.url}: {exc}", level="error")
            self.show_slots()

    def _on_telemetry(self, slot: VehicleSlot, t: Any) -> None:
        slot.telemetry, slot.fresh_at = t, time.monotonic()
        if slot.key != self.app.selected:
            return
        self.show_telemetry(slot)
        flying = self.app.runner is not None or t.armed
        last = self._last_sample.get(slot.key)
        if flying and (last is None or t.time_s - last >= 0.5 or t.time_s < last):
            self._last_sample[slot.key] = t.time_s
            self.app.query_one(BatteryGauge).record(t.soc)

    def show_telemetry(self, slot: VehicleSlot) -> None:
        panel = self.app.query_one(TelemetryPanel)
        panel.vehicle, panel.link_state = slot.url, slot.state.value
        sim = isinstance(getattr(slot.vehicle, "clock", None), LoopClock)
        panel.speedup = self.app.speedup if sim else self.app.setup.speedup
        panel.telemetry = slot.telemetry
        t = slot.telemetry
        if t is not None:
            self.app.query_one(BatteryGauge).soc = t.soc
            self.app.query_one(MapView).drone = Drone(t.x, t.y, t.heading_deg)

    def check_links(self) -> None:
        """Mark links lost when the vehicle says so or its telemetry went stale."""
        now = time.monotonic()
        for slot in self.app.slots.values():
            if slot.state not in (LinkState.CONNECTED, LinkState.LOST):
                continue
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
        also mid-flight: their clock runs on from where it is at the new rate. Vehicles over
        sockets (MAVLink, Tello) keep the speed their simulator was started with."""
        speedup = min(max(speedup, MIN_SPEEDUP), MAX_SPEEDUP)
        self.app.speedup = speedup
        changed = []
        for slot in self.app.slots.values():
            clock = getattr(slot.vehicle, "clock", None)
            if isinstance(clock, LoopClock):
                clock.set_speedup(speedup)
                changed.append(slot.url)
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
            self.app.runner = None
        self.app.run_worker(self._command(slot, command), group="commands",
                           exit_on_error=False)

    async def _command(self, slot: VehicleSlot, command: VehicleCommand) -> None:
        assert slot.vehicle is not None
        self.app.log_event(f"> {command.text} ({slot.url})")
        try:
            await getattr(slot.vehicle, command.method)(*command.args)
        except LinkError as exc:
            self.app.log_event(f"{command.text}: {exc}", level="error")
            return
        self.app.log_event(f"{command.text}: done", level="good")
