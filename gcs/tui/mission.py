"""Mission control for the ground station: fly the plan shown, show what the runner reports.

``MissionControl.fly`` checks that a plan and a connected vehicle at its source are there and
flies it with the ``MissionRunner`` in a worker, with a flight log. The runner flies where its
vehicle lives: an in-process sim's runner in the app's simulated world (``gcs.simworld``), on
the vehicle's own clock, so the flight does not depend on the screen's load. Every runner event
reaches the app as a Textual message (``MissionEvent``), in order, through the app's message
queue; the end of the mission follows them as ``MissionEnded``, so the app shows the result
only after every event. ``show`` matches the events by class: leg and ETA, planned SoC, stops,
charging, replans (the map and the plan table follow the plan in force), link loss, delivery,
abort.
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

from textual.css.query import NoMatches
from textual.message import Message

from gcs.events import (
    Aborted,
    Charging,
    Delivered,
    Event,
    LegStarted,
    LinkLostEvent,
    MissionResult,
    Progress,
    Replanned,
    StopReached,
)
from gcs.tui.base import GroundStation, sample_due
from gcs.tui.battery import BatteryGauge
from gcs.tui.commandbar import VehicleCommand
from gcs.tui.mapview import MapView
from gcs.tui.plantable import PlanTable
from gcs.tui.slots import LinkState, VehicleSlot
from gcs.tui.telemetry import TelemetryPanel
from links import LinkError
from planners import Plan, Request

AT_SOURCE_M = 5.0  # the vehicle must stand this close to the source to fly a plan


class MissionEvent(Message):
    """One runner event, for the app's ``on_mission_event``."""

    def __init__(self, event: Event) -> None:
        super().__init__()
        self.event = event


class MissionEnded(Message):
    """The mission is over (``result`` None: it failed or was stopped); after every event."""

    def __init__(self, result: MissionResult | None, end_t: float, log_name: str) -> None:
        super().__init__()
        self.result = result
        self.end_t = end_t
        self.log_name = log_name


class MissionControl:
    """Flies missions for ``app`` and shows their events."""

    def __init__(self, app: GroundStation) -> None:
        self.app = app
        self._charging_at: str | None = None
        self._sampled: float | None = None  # mission time of the gauge's last sample
        # Progress comes with every telemetry sample the runner takes, tens a second at a
        # high speedup: the latest one and the SoC samples since the last redraw wait for
        # ``flush`` (every ``SHOW_EVERY_S``, and before any other event), so the panels redraw
        # at a rate of their own whatever the speed.
        self._progress: Progress | None = None
        self._socs: list[float] = []

    # ----------------------------------------------------------------------------- flying
    def fly(self) -> None:
        """Fly the current plan on the selected vehicle."""
        app = self.app
        slot = app.vehicle_slot
        if app.plan is None or app.request is None:
            app.form.show_error("fly: plan a delivery first (p)")
            return
        if app.runner is not None:
            app.form.show_error("fly: a mission is already flying (a aborts it)")
            return
        if slot is None or slot.vehicle is None or slot.state != LinkState.CONNECTED:
            what = "no vehicle" if slot is None else f"{slot.url} is {slot.state.value}"
            app.form.show_error(f"fly: {what}; connect one in Vehicles (v)")
            return
        t = slot.telemetry
        if t is not None:
            sx, sy = app.scene.position(app.plan.source)
            away = ((t.x - sx) ** 2 + (t.y - sy) ** 2) ** 0.5
            if away > AT_SOURCE_M:
                near = app.scene.nearest(t.x, t.y)
                app.form.show_error(f"fly: {slot.url} is {away:.0f} m from the source "
                                    f"{app.plan.source}; it stands at {near}: plan from there")
                return
        app.form.show_error("")
        app.query_one(BatteryGauge).reset()
        self._sampled, self._progress, self._socs = None, None, []
        app.run_worker(self._job(slot, app.plan, app.request, app.planner_name),
                       group="mission", exclusive=True, exit_on_error=False)

    async def _job(self, slot: VehicleSlot, plan: Plan, request: Request, planner: str) -> None:
        from gcs.cmd_fly import log_writer
        from gcs.flightlog import FlightLog
        from gcs.runner import MissionError, MissionRunner, runner_options
        from gcs.vehicle_setup import choose_roof_landing

        app = self.app
        assert slot.vehicle is not None
        roof = choose_roof_landing(None, slot.vehicle.telemetry,
                                   float(app.graph.nodes[request.source]["z"]))
        runner = MissionRunner(slot.vehicle, app.graph, app.profile, plan, request,
                               planner=planner,
                               options=runner_options(app.graph, roof_landing=roof.policy))
        def post(ev: Event) -> None:
            app.post_message(MissionEvent(ev))

        runner.subscribe(post)
        flight_log = FlightLog.create(request.source, request.destination)
        flight_log.write({"kind": "start", "source": request.source,
                          "destination": request.destination, "vehicle": slot.url,
                          "map": app.setup.city.name, "drone": app.profile.name,
                          "planner": planner, "plan": plan.to_json(), "via": "gcs"})
        runner.subscribe(log_writer(flight_log))
        app.flight_log = flight_log.path
        app.log_event(f"fly {plan.source} → {plan.destination} on {slot.url}",
                      time_s=plan.depart_s, level="good")

        async def flight() -> MissionResult:
            try:
                return await runner.run()
            finally:
                flight_log.close()  # written where the runner's events are, never lost

        app.runner_world = slot.world
        app.runner = runner
        result: MissionResult | None = None
        try:
            result = await (slot.world.run(flight()) if slot.world is not None
                            else flight())
        except asyncio.CancelledError:
            app.log_event("mission stopped", level="warn")
            raise
        except (MissionError, LinkError) as exc:
            app.form.show_error(f"fly: {exc}")
            app.log_event(f"mission failed: {exc}", level="error")
        except Exception as exc:
            app.form.show_error(f"fly: {type(exc).__name__}: {exc}")
            app.log_event(f"mission failed: {type(exc).__name__}: {exc}", level="error")
        finally:
            app.post_message(MissionEnded(result, runner.now(), flight_log.path.name))

    def ended(self, message: MissionEnded) -> None:
        """After the mission's last event: clear it, carry its pad marks, show the result."""
        app = self.app
        self.flush()
        app.runner, app.runner_world = None, None
        with contextlib.suppress(NoMatches):  # the app may be closing down
            app.pads.carry_marks(message.end_t)
        result = message.result
        if result is None:
            return
        app.result = result
        level = "good" if result.delivered else "error"
        app.log_event(f"mission {result.outcome}: {result.reason or 'done'}; "
                      f"{len(result.stops)} stop(s), {result.replans} replan(s), "
                      f"SoC {result.soc * 100:.0f}%; log {message.log_name}",
                      time_s=message.end_t, level=level)
        if result.node:
            app.form.set_node("source", result.node)

    def abort(self) -> None:
        """Ask the runner to land at the nearest pad reachable with reserve."""
        app = self.app
        if app.runner is None:
            app.form.show_error("abort: no mission is flying")
            return
        app.in_flight(app.runner.abort)
        app.log_event("abort requested: landing at the nearest reachable pad", level="warn")

    def land_now(self) -> None:
        """Stop the mission and land where the vehicle is."""
        app = self.app
        app.cancel_workers("mission")
        app.runner, app.runner_world = None, None
        app.run_vehicle_command(VehicleCommand("land", (), "land"))

    # ----------------------------------------------------------------------------- showing
    def show(self, event: Event) -> None:
        """Show one runner event (matched by class); progress at the next ``flush``."""
        app = self.app
        t = event.t
        if isinstance(event, Progress | Charging | LegStarted | StopReached | Delivered):
            self._sample(t, event.soc)
        if isinstance(event, Progress):
            self._progress = event
            return
        self.flush()
        try:
            telemetry, battery = app.query_one(TelemetryPanel), app.query_one(BatteryGauge)
        except NoMatches:  # the app is closing down
            return
        match event:
            case Charging():
                battery.planned = event.target
                if self._charging_at != event.node:
                    self._charging_at = event.node
                    how = "waiting (vehicle cannot charge)" if event.simulated else "charging"
                    app.log_event(f"{how} at {event.node} to {event.target * 100:.0f}%",
                                  time_s=t)
                return
            case LegStarted():
                telemetry.leg = f"{event.leg + 1}/{event.legs} {event.frm} → {event.to}"
                battery.planned = event.planned_soc
                app.log_event(f"leg {event.leg + 1}/{event.legs}: {event.frm} → {event.to} "
                              f"({event.length_m:.0f} m), SoC {event.soc * 100:.0f}%", time_s=t)
            case StopReached():
                app.log_event(f"stop {event.node}: SoC {event.soc * 100:.0f}% "
                              f"(planned {event.planned_soc * 100:.0f}%)", time_s=t)
            case Replanned():
                self._replanned(event)
            case Delivered():
                telemetry.leg, telemetry.eta_s = f"delivered at {event.node}", None
                app.log_event(f"delivered at {event.node}, SoC {event.soc * 100:.0f}%",
                              time_s=t, level="good")
            case Aborted():
                telemetry.leg = f"aborted ({event.cause})"
                app.log_event(f"aborted ({event.cause}): {event.reason}", time_s=t,
                              level="error")
            case LinkLostEvent():
                app.log_event(f"link lost: heartbeat {event.heartbeat_age_s:.1f} s old",
                              time_s=t, level="error")
            case _:
                detail: Any = getattr(event, "reason", "") or ""
                app.log_event(f"{event.kind.replace('_', ' ')} {detail}".strip(), time_s=t,
                              level="warn")
        self._charging_at = None

    def flush(self) -> None:
        """Draw the progress and SoC samples that came since the last redraw."""
        progress, socs = self._progress, self._socs
        if progress is None and not socs:
            return
        self._progress, self._socs = None, []
        try:
            telemetry, battery = (self.app.query_one(TelemetryPanel),
                                  self.app.query_one(BatteryGauge))
        except NoMatches:  # the app is closing down
            return
        battery.record(*socs)
        if progress is not None:
            telemetry.eta_s = progress.eta_s
            battery.planned = progress.planned_soc

    def _sample(self, t: float, soc: float) -> None:
        """The gauge's SoC history in flight, from the runner's events: on mission time, so
        the same flight draws the same history at any playback speed."""
        if sample_due(self._sampled, t):
            self._sampled = t
            self._socs.append(soc)

    def _replanned(self, event: Replanned) -> None:
        app = self.app
        path = tuple(event.plan.get("path", ()))
        view = app.query_one(MapView)
        view.path = path
        view.stops = tuple(s["node"] for s in event.plan.get("stops", ()))
        if app.runner is not None:  # the table shows the plan in force
            app.query_one(PlanTable).show(app.runner.plan, event.soc, app.leg_length,
                                          show_timings=app.setup.show_timings)
        app.log_event(f"replanned at {event.at} ({event.why})"
                      f"{'; divert' if event.divert else ''}: {' → '.join(path)}",
                      time_s=event.t, level="warn")
