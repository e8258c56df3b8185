"""The mission runner's foundation: its state, its clock, its events and the vehicle's moves.

``RunnerBase`` holds what every part of a flight needs: the flight state (``FlightState``),
mission time from the vehicle clock (``now``), event emission to subscribers and queues,
vehicle commands that wait out a lost link, and the moves a leg, a stop and a replan all use
(take off, fly to a node, touch down, charge). The decisions it reads are the pure functions
of ``gcs.decide``; the replan machinery (``gcs.replan``), the stops (``gcs.stops``) and the
flight's story (``gcs.runner``) build on it. A mission ends early by ``MissionEnds`` (the link
stayed down, or the vehicle stays landed with no way on), and by task cancellation when the
user aborts (``MissionRunner.abort``).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from gcs.decide import (
    RunnerOptions,
    Timeline,
    busy_at,
    fly_target,
    hop_length,
    measured_drain_factor,
    replan_profile,
    timeline,
)
from gcs.events import (
    Aborted,
    Charging,
    Deviation,
    Event,
    FlownStop,
    LinkLostEvent,
    LinkRestored,
    MissionError,
    MissionResult,
    Subscriber,
)
from links.sim import SimVehicle
from links.vehicle import LandedState, LinkError, LinkLost, Telemetry, Vehicle
from maps.model import Pad
from planners.energy import DroneProfile, drain_rate
from planners.plan import Plan, Request

MIN_TAKEOFF_M = 0.1  # a take-off lifts off by at least this, whatever the clearance


class MissionEnds(Exception):
    """The mission ends here: ``cause`` link (the link stayed down) or battery/vehicle (landed
    at ``node``, or away from any pad, with no way on); the runner reports it as aborted."""

    def __init__(self, reason: str, cause: str, node: str | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.cause = cause
        self.node = node


@dataclass(slots=True)
class FlightState:
    """Mutable flight state."""

    plan: Plan
    request: Request
    timeline: Timeline
    idx: int = 0
    flown: list[str] = field(default_factory=list)
    stops: list[FlownStop] = field(default_factory=list)
    replans: int = 0
    min_soc: float = 1.0
    replan_why: str | None = None
    flight_drop_measured: float = 0.0
    flight_drop_planned: float = 0.0


class RunnerBase:
    """State, clock, events, commands and moves shared by the runner's parts."""

    def __init__(
        self, vehicle: Vehicle, graph: Any, profile: DroneProfile, plan: Plan, request: Request,
        *, planner: str = "exact", options: RunnerOptions | None = None,
    ) -> None:
        self.vehicle = vehicle
        self.graph = graph
        self.profile = profile
        self.planner_name = planner
        self.options = options or RunnerOptions()
        self._subs: list[Subscriber] = []
        self._queues: list[asyncio.Queue[Event]] = []
        self._events = 0
        # Abort is task cancellation: ``abort()`` cancels the task running ``run()``.
        self._abort_requested = False
        self._task: asyncio.Task[Any] | None = None
        self._clock0: float | None = None
        self._graph_changed = False
        self._charging_lost = False  # the vehicle proved it can neither charge nor reset
        missing = [n for n in plan.path if n not in graph]
        if missing:
            msg = f"plan names node {missing[0]!r}, which is not on the map"
            raise MissionError(msg)
        self._s = FlightState(plan=plan, request=request,
                         timeline=timeline(graph, plan, request, profile))
        self._last_tel: Telemetry | None = None
        self._depart0 = plan.depart_s

    def subscribe(self, callback: Subscriber) -> None:
        """Call ``callback(event)`` for every event (synchronously, in emission order)."""
        self._subs.append(callback)

    def queue(self, maxsize: int = 0) -> asyncio.Queue[Event]:
        """A new asyncio queue that receives every event from now on."""
        q: asyncio.Queue[Event] = asyncio.Queue(maxsize)
        self._queues.append(q)
        return q

    @property
    def plan(self) -> Plan:
        """The plan in force."""
        return self._s.plan

    def now(self) -> float:
        """Mission time from the vehicle clock."""
        tel = self.vehicle.telemetry
        if tel is None or self._clock0 is None:
            return self._s.plan.depart_s
        return tel.time_s - self._clock0

    def _target(self, node: str) -> tuple[float, float, float]:
        return fly_target(self.graph, node, self.options.clearance_m)

    def _offset(self, node: str, tel: Telemetry) -> float:
        a = self.graph.nodes[node]
        return math.hypot(tel.x - float(a["x"]), tel.y - float(a["y"]))

    def _hop_length(self, a: str, b: str) -> float:
        return hop_length(self.graph, a, b)

    def _busy_now(self, node: str) -> bool:
        return busy_at(self.graph, node, self.now())

    def _next_stop_index(self) -> int:
        return self._s.timeline.next_stop_index(self._s.idx, len(self._s.plan.stops))

    async def _takeoff(self, node: str) -> None:
        tel = self._tel()
        if tel.armed and tel.landed != LandedState.ON_GROUND:  # hovering at the roof (hover)
            await self._fly_to(node)
            return
        if not tel.armed:
            await self._command(self.vehicle.arm)
            tel = self._tel()
        height = max(self._target(node)[2] - tel.z, self.options.clearance_m, MIN_TAKEOFF_M)
        await self._command(lambda: self.vehicle.takeoff(height))

    async def _fly_to(self, node: str) -> None:
        """Fly straight to ``node``'s fly point at cruise, until within the arrival tolerance."""
        x, y, z = self._target(node)
        await self._command(lambda: self.vehicle.goto(
            x, y, z, speed_mps=self.profile.speed_mps,
            tolerance_m=self.options.arrive_tolerance_m,
        ))

    async def _touch_down(self, node: str) -> None:
        tel = self._tel()
        if tel.landed != LandedState.ON_GROUND and (
                self._offset(node, tel) > self.options.arrive_tolerance_m):
            # Handed over early at a node flown past (or braked short): get over the pad first.
            await self._fly_to(node)
        if self.options.roof_landing == "land":
            await self._command(self.vehicle.land)
        else:
            a = self.graph.nodes[node]
            await self._command(lambda: self.vehicle.goto(
                float(a["x"]), float(a["y"]), float(a["z"]),
                tolerance_m=self.options.arrive_tolerance_m,
            ))
            await self._command(self.vehicle.hold)

    @property
    def _can_charge(self) -> bool:
        """Whether a stop charges: a vehicle whose pads charge, landed on them (not hovering)."""
        return self.vehicle.can_charge and self.options.roof_landing == "land"

    def _finish_stop(self, node: str, arrive_t: float, soc_arrive: float) -> None:
        self._s.stops.append(FlownStop(
            node=node, arrive_s=arrive_t, soc_arrive=soc_arrive, soc_depart=self._tel().soc,
            depart_s=self.now(),
        ))

    async def _charge_to(self, node: str, target: float) -> None:
        """Wait on the pad until the reported SoC reaches ``target``."""
        pad: Pad = self.graph.nodes[node].get("pad") or Pad()
        rate = pad.charge_per_s or self.profile.charge_per_s
        tol = self.options.charge_tolerance
        start_t = self.now()
        start_soc = self._tel().soc
        from planners.energy import charge_time

        budget = 1.5 * charge_time(self.profile, start_soc, target, rate) + 30.0
        last_emit = -math.inf
        while True:
            tel = self._tel()
            self._note(tel)
            if tel.soc >= target - tol:
                break
            now = self.now()
            if now - start_t > budget:
                self._emit(Deviation(t=now, node=node, soc=tel.soc, planned_soc=target,
                                     reason="pad charged slower than planned"))
                self._s.replan_why = self._s.replan_why or f"slow charging at {node}"
                break
            if now - last_emit >= self.options.charge_report_s:
                last_emit = now
                eta = now + charge_time(self.profile, tel.soc, target, rate)
                self._emit(Charging(t=now, node=node, soc=tel.soc, target=target, eta_s=eta))
            # Poll finely: a fast pad charges a lot in one tick.
            await self._pause(self.options.tick_s / 5)
        tel = self._tel()
        self._emit(Charging(t=self.now(), node=node, soc=tel.soc, target=target, eta_s=self.now()))

    def _lose_charging(self) -> None:
        """From now on plan as if no pad charged: this vehicle cannot use a charger."""
        if self._charging_lost:
            return
        from maps.network import without_chargers

        self._charging_lost = True
        self.graph = without_chargers(self.graph)  # a new object: planners cache per graph

    def _nominal_drain(self) -> float:
        return drain_rate(self.profile, self._s.request.payload_kg)

    def drain_factor(self) -> float:
        """Measured over planned flight drain so far (>= 1): the replanner's headwind model."""
        s = self._s
        return measured_drain_factor(s.flight_drop_measured, s.flight_drop_planned)

    def _replan_profile(self) -> DroneProfile:
        return replan_profile(self.profile, self.options.reserve_margin,
                              self._s.request.payload_kg, self.drain_factor())

    def _rate(self) -> float:
        """Vehicle seconds per loop second: an in-process simulator played faster than real
        time on an ordinary loop (the ground station) runs its clock ``speedup`` times the
        loop's; 1 for any other vehicle, and on simulated time, where the loop's clock is the
        vehicle's (gcs.simtime)."""
        return self.vehicle.clock.speedup if isinstance(self.vehicle, SimVehicle) else 1.0

    async def _pause(self, vehicle_s: float) -> None:
        """Sleep ``vehicle_s`` of vehicle time: the runner checks on the vehicle's clock, so
        that it reacts as finely at any playback speed."""
        await asyncio.sleep(vehicle_s / self._rate())

    async def _wait_for(self, task: asyncio.Future[Any], vehicle_s: float) -> bool:
        """Wait up to ``vehicle_s`` of vehicle time for ``task``; whether it is done."""
        done, _ = await asyncio.wait({task}, timeout=vehicle_s / self._rate())
        return bool(done)

    def _link_down(self, tel: Telemetry) -> bool:
        return (not tel.link_ok) or tel.heartbeat_age_s > self.options.link_loss_s

    async def _await_link(self) -> None:
        """Wait up to ``link_timeout_s`` for the link; the mission ends (``MissionEnds``, cause
        link) if it stays silent."""
        tel = self.vehicle.telemetry
        last = self._last_tel or tel
        self._emit(LinkLostEvent(
            t=self.now(), heartbeat_age_s=tel.heartbeat_age_s if tel else math.inf,
            x=last.x if last else math.nan, y=last.y if last else math.nan,
            z=last.z if last else math.nan,
        ))
        clock = asyncio.get_running_loop().time  # wall time, or vehicle time on a virtual loop
        lost_at = clock()
        while clock() - lost_at < self.options.link_timeout_s:
            await asyncio.sleep(self.options.tick_s)
            tel = self.vehicle.telemetry
            if tel is not None and not self._link_down(tel):
                self._emit(LinkRestored(t=self.now(), outage_s=clock() - lost_at))
                if tel.landed == LandedState.ON_GROUND:
                    msg = "link restored but the vehicle's failsafe had landed it"
                    raise MissionEnds(msg, "link")
                return
        msg = (f"link to {self.vehicle.url} lost for {self.options.link_timeout_s:.0f} s; "
               "the vehicle's own failsafe (RTL/LAND) is in charge")
        raise MissionEnds(msg, "link")

    async def _command(self, fn: Callable[[], Any]) -> Any:
        """Run a vehicle command; on link loss wait for the link and retry once."""
        try:
            return await fn()
        except LinkLost:
            await self._await_link()
            return await fn()

    async def _safe_disarm(self) -> None:
        with contextlib.suppress(LinkError):
            tel = self.vehicle.telemetry
            if tel is not None and tel.armed:
                await self.vehicle.disarm()

    def _tel(self) -> Telemetry:
        tel = self.vehicle.telemetry
        if tel is None:
            msg = f"{self.vehicle.url}: no telemetry (is the vehicle connected?)"
            raise MissionError(msg)
        return tel

    def _note(self, tel: Telemetry) -> None:
        self._last_tel = tel
        self._s.min_soc = min(self._s.min_soc, tel.soc)

    def _emit(self, event: Event) -> None:
        self._events += 1
        for cb in list(self._subs):
            cb(event)
        for q in self._queues:
            q.put_nowait(event)

    def _finish_aborted(self, reason: str, cause: str, node: str | None) -> MissionResult:
        tel = self.vehicle.telemetry or self._last_tel
        soc = tel.soc if tel else math.nan
        self._emit(Aborted(t=self.now(), reason=reason, cause=cause, node=node, soc=soc))
        return self._result(False, "link-lost" if cause == "link" else "aborted", reason, node)

    def _result(
        self, delivered: bool, outcome: str, reason: str, node: str | None
    ) -> MissionResult:
        s = self._s
        tel = self.vehicle.telemetry or self._last_tel
        if tel is not None and outcome != "link-lost":
            s.min_soc = min(s.min_soc, tel.soc)
        return MissionResult(
            delivered=delivered, outcome=outcome, reason=reason, path=tuple(s.flown),
            stops=tuple(s.stops), events=self._events, plan=s.plan, replans=s.replans,
            soc=tel.soc if tel else math.nan, min_soc=s.min_soc, node=node,
            flown_s=self.now() - self._depart0 if self._clock0 is not None else 0.0,
        )
