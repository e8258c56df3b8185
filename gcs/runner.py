"""The mission runner: flies a verified plan on any ``Vehicle`` and reports what happens.

Flight-altitude policy. Skyway edges are straight line-of-sight segments from roof to roof, so the
runner flies each hop ``a -> b`` as a straight line to ``(x_b, y_b, z_b + clearance)``: the LoS
segment lifted by a small clearance (``RunnerOptions.clearance_m``, 2 m by default). Take-off
climbs vertically to ``z + clearance`` above the roof it stands on.

Rooftop-landing policy (``RunnerOptions.roof_landing``):

- ``"land"`` (default): the vehicle lands where it hovers. Our simulators know the pads' roof
  heights, so they touch down on the roof; ArduPilot SITL has no buildings, so it really lands
  on home's ground below the roof point.
- ``"hover"``: a descent to the roof height ``h`` above home, holding there for the stop; for SITL
  runs that should keep the building heights. After the delivery the vehicle lands (SITL: on
  the ground below), so that it is not left hovering to its battery failsafe.

Either way the stop is reached within ``arrive_tolerance_m`` (1 m) horizontally, well inside 2 m.

Nodes flown past (not stops) are handed over early: the next hop's goto goes out
``pass_lead_s`` of cruise before the node (about a bounded-acceleration copter's braking
distance; see ``MissionRunner.pass_tolerance`` for the geometric bounds), so that the vehicle
blends through at speed and a run of hops costs what the energy model says, sum(L) / speed,
instead of a brake and a re-acceleration at every node.

Plan and flight agreement, and the reserve margin. The energy model (design.md sections 2 and
3) prices a hop at L / speed and each intermediate stop's landing and take-off at the profile's
``stop_s`` / ``stop_soc``; the cbd-demo figures are what that costs on our simulators (brake,
descend the 2 m clearance, climb it again, accelerate: 5.5 s and 0.047 SoC; bench/fly.py). What
the model leaves out is flight time, measured over 96 seeded Sydney deliveries by
bench/margin.py: the lift-off from the source (about 1.5 s), the landing at the destination
(about 4.2 s), braking into and accelerating out of every stop beyond ``stop_s`` (about 2 s a
leg) and turns at nodes flown past (-0.9 to +2 s each). The segment into the destination ends
5.4 to 8.6 s of flight short of the plan: 0.047 to 0.074 SoC without a parcel, up to 0.111 with
20 kg, since seconds cost SoC at the payload's drain rate. The runner therefore plans to
``reserve + reserve_margin`` scaled by that drain (``planning_profile``): the default 0.1 (0.15
with 20 kg) kept every one of those deliveries above the reserve with no replan, where a flat
0.1 left a 20 kg one 0.002 below it. A deviation beyond ``soc_margin`` replans. Hops steeper
than the near-vertical threshold of the simulators (0.9; WPNAV_SPEED_UP/DN bound far gentler
slopes on ArduCopter) are flown at the climb or descent rate, which no margin covers: the SoC
checks in flight and the replans catch them.

Charging watches the vehicle's *reported* SoC until the planned ``soc_depart``, not the clock.
Vehicles that cannot charge (``vehicle.can_charge`` False: SITL, a real Tello) wait the planned
charge time on the vehicle clock and then call ``vehicle.set_battery(soc_depart)`` (ArduPilot:
MAV_CMD_BATTERY_RESET). When that is unsupported (a Tello, whose battery needs a swap), the
deviation is reported and the rest is replanned on the measured SoC over the network without
pad charging (``maps.without_chargers``): the planners then know that no stop ahead charges.
When no such plan exists the vehicle stays landed on that pad, and the reason names the pad
and says to swap the battery and fly on from there. Under the ``hover`` policy no vehicle
charges (it is in the air): the stop takes the same path, and while it hovers the battery
estimate follows the pad's charging curve by repeated resets, so that the vehicle's own
low-battery failsafe does not fire during the wait. A stop that only waits (no charge planned)
resets nothing: the estimate stays what the vehicle measures.

Failsafes: a measured SoC below the plan's prediction by ``soc_margin`` (a headwind, a heavier
payload) replans at the next node with the same planner, a drain rate scaled by the measured
excess, and ``soc`` = the measured SoC; the new plan may divert to another pad. A pad that turns
busy before arrival (``mark_busy``) replans too. On link loss the runner waits
``link_timeout_s`` for the link to return, then leaves the vehicle to its own failsafe (RTL or
LAND) and aborts. ``abort()`` lands at the nearest rooftop reachable with reserve. A vehicle
that comes down on its own mid-leg is seen at once: on a pad of either end of the segment (the
straight line of a steep descent can meet the roof it leaves) the runner plans on from there
without that segment; anywhere else it stays down and reports where. Every step is
an ``Event`` delivered to subscribers (callbacks or asyncio queues) and to the flight log.

Mission time ``t`` is in seconds after the plan's epoch, on the vehicle clock: lift-off from the
source is the plan's ``depart_s``.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import functools
import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

from links.vehicle import LandedState, LinkError, LinkLost, Telemetry, Vehicle
from maps.model import Pad
from planners.energy import DroneProfile, drain_rate, flight_soc, flight_time
from planners.plan import Infeasible, Plan, Request


class MissionError(RuntimeError):
    """A mission cannot start (the plan fails verification, the vehicle is not ready)."""


# --------------------------------------------------------------------------------------- events


@dataclass(frozen=True, slots=True)
class Event:
    """Base of every runner event; ``t`` is mission seconds after the plan's epoch."""

    kind: ClassVar[str] = "event"
    t: float

    def to_json(self) -> dict[str, Any]:
        """The event as a flight-log record."""
        out: dict[str, Any] = {"kind": self.kind}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = round(v, 4) if isinstance(v, float) else v
        return out


@dataclass(frozen=True, slots=True)
class LegStarted(Event):
    """Lift-off or departure over ``frm`` towards ``to`` (leg ``leg`` of ``legs``)."""

    kind: ClassVar[str] = "leg_started"
    frm: str
    to: str
    leg: int
    legs: int
    length_m: float
    soc: float
    planned_soc: float


@dataclass(frozen=True, slots=True)
class Progress(Event):
    """Where the vehicle is on the current leg."""

    kind: ClassVar[str] = "progress"
    frm: str
    to: str
    x: float
    y: float
    z: float
    distance_left_m: float
    soc: float
    planned_soc: float
    eta_s: float
    stops_ahead: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class StopReached(Event):
    """Touchdown (or hover, by policy) at a stop."""

    kind: ClassVar[str] = "stop_reached"
    node: str
    soc: float
    planned_soc: float
    x: float
    y: float
    z: float
    offset_m: float  # horizontal distance from the rooftop point


@dataclass(frozen=True, slots=True)
class Charging(Event):
    """Charging (or, on a vehicle that cannot, waiting) at a stop."""

    kind: ClassVar[str] = "charging"
    node: str
    soc: float
    target: float
    eta_s: float
    simulated: bool = False  # True: the vehicle cannot charge; the runner waits the plan's time


@dataclass(frozen=True, slots=True)
class Deviation(Event):
    """The vehicle's state departs from the plan (reported, then acted on)."""

    kind: ClassVar[str] = "deviation"
    node: str
    soc: float
    planned_soc: float
    reason: str


@dataclass(frozen=True, slots=True)
class Replanned(Event):
    """A new plan from ``at``; ``divert`` when it lands somewhere the old plan did not."""

    kind: ClassVar[str] = "replanned"
    why: str
    at: str
    soc: float
    divert: bool
    plan: dict[str, Any]
    solve_wall_s: float = 0.0  # wall seconds the replan took (the vehicle hovers or waits)


@dataclass(frozen=True, slots=True)
class LinkLostEvent(Event):
    """The link went silent."""

    kind: ClassVar[str] = "link_lost"
    heartbeat_age_s: float
    x: float
    y: float
    z: float


@dataclass(frozen=True, slots=True)
class LinkRestored(Event):
    """The link came back after ``outage_s`` wall seconds."""

    kind: ClassVar[str] = "link_restored"
    outage_s: float


@dataclass(frozen=True, slots=True)
class Delivered(Event):
    """The package is at the destination."""

    kind: ClassVar[str] = "delivered"
    node: str
    soc: float
    offset_m: float


@dataclass(frozen=True, slots=True)
class Aborted(Event):
    """The mission ended without delivery; ``cause`` is user, link, battery, plan or vehicle."""

    kind: ClassVar[str] = "aborted"
    reason: str
    cause: str
    node: str | None
    soc: float


# Keep the spec's name available; the class is suffixed so it does not shadow links' LinkLost.
LinkLostEv = LinkLostEvent


@dataclass(frozen=True, slots=True)
class FlownStop:
    """A stop as flown, in mission time (design.md section 4's summary)."""

    node: str
    arrive_s: float
    soc_arrive: float
    soc_depart: float
    depart_s: float

    def to_json(self) -> dict[str, Any]:
        """The stop object of ``skyway fly --json``."""
        return {
            "node": self.node, "arrive_s": round(self.arrive_s, 3),
            "soc_arrive": round(self.soc_arrive, 4), "soc_depart": round(self.soc_depart, 4),
            "depart_s": round(self.depart_s, 3),
        }


@dataclass(frozen=True, slots=True)
class MissionResult:
    """How a mission ended."""

    delivered: bool
    outcome: str  # delivered, aborted, link-lost
    reason: str
    path: tuple[str, ...]  # nodes flown over, as flown
    stops: tuple[FlownStop, ...]
    events: int
    plan: Plan  # the plan in force at the end
    replans: int
    soc: float
    min_soc: float
    node: str | None  # where it ended (None: between nodes)
    flown_s: float


# --------------------------------------------------------------------------------------- options


@dataclass(frozen=True, slots=True)
class RunnerOptions:
    """Mission policies; see the module docstring."""

    clearance_m: float = 2.0
    roof_landing: str = "land"  # "land" or "hover"
    arrive_tolerance_m: float = 1.0  # at stops and the destination
    # Over a node flown past, start the next hop this close (None: ``pass_lead_s`` of cruise,
    # bounded by the geometry; see ``pass_tolerance``).
    pass_tolerance_m: float | None = None
    pass_lead_s: float = 1.5
    soc_margin: float = 0.1
    reserve_margin: float = 0.1  # replans keep SoC >= reserve + this (see planning_profile)
    link_timeout_s: float = 10.0  # loop seconds (wall; vehicle time on a virtual loop) to wait
    # for a lost link
    link_loss_s: float = 2.0  # heartbeat age (1 Hz heartbeats: two missed) taken as a lost link
    tick_s: float = 0.05  # loop seconds between progress checks (see gcs.simtime)
    charge_report_s: float = 1.0  # mission seconds between Charging events while charging
    charge_tolerance: float = 0.002
    late_tolerance_s: float = 5.0
    replan_hover_s: float = 10.0  # vehicle seconds to hover for a replan before landing
    replan_hover_soc: float = 0.03  # SoC a replan may hover away (planned for) before landing
    verify: bool = True

    def __post_init__(self) -> None:
        if self.roof_landing not in ("land", "hover"):
            msg = f"roof_landing must be 'land' or 'hover', got {self.roof_landing!r}"
            raise ValueError(msg)
        if self.clearance_m < 0:
            msg = f"clearance_m must be >= 0, got {self.clearance_m}"
            raise ValueError(msg)


@dataclass(slots=True)
class _Timeline:
    """The plan's predicted time and SoC at each path index."""

    arrive_t: list[float]
    arrive_soc: list[float]  # after the hop in, before any stop cost
    depart_t: list[float]
    depart_soc: list[float]
    stop_at: dict[int, int]  # path index -> stop index


Subscriber = Callable[[Event], None]


def planning_profile(profile: DroneProfile, margin: float, *,
                     payload_kg: float = 0.0) -> DroneProfile:
    """``profile`` with the reserve raised by ``margin``: what the runner plans with.

    The energy model prices a hop at L / speed and a stop's landing and take-off at the fixed
    ``stop_soc``; a vehicle also spends seconds it does not price (the source take-off, the
    destination landing, accelerating and braking, turns). Seconds cost SoC at the drain rate,
    which grows with the parcel, so the margin scales with the payload's drain: ``margin``
    itself without a parcel, 1.5 times it with 20 kg on cbd-demo (module docstring).
    """
    if margin <= 0:
        return profile
    scale = drain_rate(profile, payload_kg) / drain_rate(profile, 0.0)
    return dataclasses.replace(profile, reserve=min(profile.reserve + margin * scale, 0.95))


class _TurnBack(Exception):
    """Internal: go back to the leg's start (``projected`` SoC at its end is below reserve)."""

    def __init__(self, soc: float, planned: float, projected: float) -> None:
        super().__init__(f"turn back at SoC {soc:.3f}")
        self.soc = soc
        self.planned = planned
        self.projected = projected


class _Abort(Exception):
    """Internal: the user asked to abort."""


class _LinkDown(Exception):
    """Internal: the link was lost and did not return in time."""


@dataclass(slots=True)
class _State:
    """Mutable flight state."""

    plan: Plan
    request: Request
    timeline: _Timeline
    idx: int = 0
    flown: list[str] = field(default_factory=list)
    stops: list[FlownStop] = field(default_factory=list)
    replans: int = 0
    min_soc: float = 1.0
    replan_why: str | None = None
    flight_drop_measured: float = 0.0
    flight_drop_planned: float = 0.0


class MissionRunner:
    """Executes a plan on a connected vehicle; ``await run()`` returns a ``MissionResult``."""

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
        self._abort = False
        self._clock0: float | None = None
        self._graph_changed = False
        self._charging_lost = False  # the vehicle proved it can neither charge nor reset
        missing = [n for n in plan.path if n not in graph]
        if missing:
            msg = f"plan names node {missing[0]!r}, which is not on the map"
            raise MissionError(msg)
        self._s = _State(plan=plan, request=request, timeline=self._timeline(plan, request))
        self._last_tel: Telemetry | None = None
        self._depart0 = plan.depart_s

    # ----------------------------------------------------------------------- public controls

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

    def abort(self) -> None:
        """Ask the runner to land at the nearest rooftop reachable with reserve."""
        self._abort = True

    def mark_busy(self, node: str, window: tuple[float, float]) -> None:
        """Make ``node``'s pad busy during ``window`` (mission seconds); replans if it matters."""
        if node not in self.graph:
            msg = f"mark_busy: unknown node {node!r}"
            raise KeyError(msg)
        t0, t1 = float(window[0]), float(window[1])
        if not t1 > t0:
            msg = f"mark_busy: window {window!r} must have t1 > t0"
            raise ValueError(msg)
        # A new graph object, not an in-place edit: planners cache per-graph tables.
        graph = self.graph.copy()
        pad: Pad = graph.nodes[node].get("pad") or Pad()
        graph.nodes[node]["pad"] = dataclasses.replace(pad, busy=(*pad.busy, (t0, t1)))
        self.update_graph(graph, why=f"pad {node} busy {t0:.0f}-{t1:.0f} s")

    def update_graph(self, graph: Any, *, why: str = "the network changed") -> None:
        """Fly on ``graph`` from now on; replans at the next node if a stop ahead conflicts."""
        if self._charging_lost and graph.graph.get("charging", True):
            from maps.network import without_chargers

            graph = without_chargers(graph)
        self.graph = graph
        self._graph_changed = True
        if self._conflicts(self._s, shift=0.0) and self._s.replan_why is None:
            self._s.replan_why = why

    def now(self) -> float:
        """Mission time from the vehicle clock."""
        tel = self.vehicle.telemetry
        if tel is None or self._clock0 is None:
            return self._s.plan.depart_s
        return tel.time_s - self._clock0

    # ----------------------------------------------------------------------------- the mission

    async def run(self) -> MissionResult:
        """Fly the mission to the end (delivered or aborted)."""
        s = self._s
        if self.options.verify:
            self._verify(s.plan, s.request)
        tel = self._tel()
        off = self._offset(s.plan.path[0], tel)
        if off > 2.0:
            a = self.graph.nodes[s.plan.path[0]]
            msg = (f"the vehicle is {off:.0f} m from the source {s.plan.path[0]!r} "
                   f"(at local {tel.x:.0f}, {tel.y:.0f}; the source is at {a['x']:.0f}, "
                   f"{a['y']:.0f}); start it there (skyway sim mavlink --home=LAT,LON)")
            raise MissionError(msg)
        self._clock0 = tel.time_s - s.plan.depart_s
        try:
            await self._upload_fence()
            await self._takeoff(s.plan.path[0])
            s.flown.append(s.plan.path[0])
            return await self._fly()
        except _Abort:
            return await self._do_abort()
        except _LinkDown as exc:
            return self._finish_aborted(str(exc), "link", None)
        except _StayLanded as exc:
            await self._safe_disarm()
            return self._finish_aborted(exc.reason, "battery" if exc.node else "vehicle",
                                        exc.node or None)
        except LinkError as exc:
            return self._finish_aborted(f"vehicle error: {exc}", "vehicle", None)

    async def _fly(self) -> MissionResult:
        s = self._s
        while True:
            plan, tl = s.plan, s.timeline
            here = plan.path[s.idx]
            if s.idx == len(plan.path) - 1:
                return await self._deliver(here)
            nxt = plan.path[s.idx + 1]
            tel = self._tel()
            length = self._hop_length(here, nxt)
            leg = len(s.flown) - 1
            self._emit(LegStarted(
                t=self.now(), frm=here, to=nxt, leg=leg, legs=leg + len(plan.path) - 1 - s.idx,
                length_m=length, soc=tel.soc,
                planned_soc=tl.depart_soc[s.idx],
            ))
            soc_before, t_before = tel.soc, self.now()
            try:
                reached = await self._fly_leg(here, nxt)
            except _TouchedDown as td:
                await self._touched_down(td)
                continue
            tel = self._tel()
            # Measured drop against the model's for the hop flown: the ratio carries a headwind
            # and the take-off, landing and acceleration overheads into the replanner's drain.
            s.flight_drop_measured += max(soc_before - tel.soc, 0.0)
            if reached == nxt:
                s.flight_drop_planned += flight_soc(self.profile, length, s.request.payload_kg)
            else:
                s.flight_drop_planned += self._nominal_drain() * max(self.now() - t_before, 0.0)
            if self._abort:
                raise _Abort
            if reached != nxt:
                s.flown.append(reached)
                await self._recover(reached, f"turned back to {reached}: the battery would not "
                                    f"reach {nxt} with reserve")
                continue
            s.idx += 1
            s.flown.append(nxt)
            self._check_deviation(nxt, tel.soc)
            if s.replan_why is None and self._graph_changed:
                late = self.now() - tl.arrive_t[s.idx]
                if self._conflicts(s, shift=late):
                    s.replan_why = f"a pad ahead turned busy (at {nxt}, {late:+.0f} s late)"
            # Replan in the air at a node flown past, and at a stop whose pad is busy now: the
            # vehicle must not land there (a stop with a free pad replans on the ground).
            in_air = s.idx not in tl.stop_at or self._busy_now(nxt)
            if s.replan_why and nxt != plan.destination and in_air:
                why, s.replan_why = s.replan_why, None
                if await self._replan(nxt, tel.soc, why, airborne=True):
                    await self._over(nxt)
                    continue
                busy = self._busy_now(nxt)  # after the solve: a window may have ended
                alt = self._free_pad_near(nxt) if busy else None
                if alt is not None:
                    # Too little charge to plan on from the air, and this pad is taken: land
                    # on the best free pad in reach (the real reserve, not the planning one).
                    self._emit(Deviation(
                        t=self.now(), node=nxt, soc=self._tel().soc, planned_soc=tel.soc,
                        reason=f"pad {nxt} is busy and no plan leaves from the air here: "
                               f"diverting to {alt} to land"))
                    await self._divert(nxt, alt)
                    s.flown.append(alt)
                    nxt = alt
                elif busy:
                    self._emit(Deviation(
                        t=self.now(), node=nxt, soc=self._tel().soc, planned_soc=tel.soc,
                        reason=f"pad {nxt} is busy and no free pad is in reach: landing on it"))
                await self._recover(nxt, why)
                continue
            if s.idx in tl.stop_at:
                await self._stop(nxt, plan.stops[tl.stop_at[s.idx]])

    # ---------------------------------------------------------------------------- hops, stops

    def _target(self, node: str) -> tuple[float, float, float]:
        a = self.graph.nodes[node]
        return float(a["x"]), float(a["y"]), float(a["z"]) + self.options.clearance_m

    async def _takeoff(self, node: str) -> None:
        tel = self._tel()
        if tel.armed and tel.landed != LandedState.ON_GROUND:  # hovering at the roof (hover)
            await self._fly_to(node)
            return
        if not tel.armed:
            await self._command(self.vehicle.arm)
            tel = self._tel()
        height = max(self._target(node)[2] - tel.z, self.options.clearance_m, 1.0)
        await self._command(lambda: self.vehicle.takeoff(height))

    async def _fly_leg(self, a: str, b: str) -> str:
        """Fly to ``b``'s target, emitting progress; returns the node reached: ``b``, or ``a``
        when the battery would not reach ``b`` with reserve and turning back would."""
        dest = b
        # From rest (lift-off), the first metres also pay the acceleration: about half a
        # stop's cost, which the turn-back projection leaves out of the leg's drain per metre.
        s0 = self._s
        from_rest = s0.idx == 0 or s0.idx in s0.timeline.stop_at
        leg0 = (self._tel().soc - (0.5 * self.profile.stop_soc if from_rest else 0.0),
                self.now())
        # in the air when the leg begins: a touchdown from here on is not the plan's
        airborne = self._tel().landed != LandedState.ON_GROUND
        s = self._s
        passing = (s.idx + 1 < len(s.plan.path) - 1 and (s.idx + 1) not in s.timeline.stop_at)
        pass_tol = (self.pass_tolerance(a, b, s.plan.path[s.idx + 2]) if passing
                    else self.options.arrive_tolerance_m)
        while True:
            x, y, z = self._target(dest)
            tol = pass_tol if dest == b else self.options.arrive_tolerance_m
            task = asyncio.ensure_future(self.vehicle.goto(
                x, y, z, speed_mps=self.profile.speed_mps, tolerance_m=tol,
            ))
            try:
                await self._watch(task, a if dest == b else b, dest, leg0,
                                  may_turn_back=dest == b, airborne=airborne)
                return dest
            except LinkLost:
                await self._await_link()
            except _TurnBack as tb:
                self._emit(Deviation(t=self.now(), node=a, soc=tb.soc, planned_soc=tb.planned,
                                     reason=f"turning back to {a}: {b} would be reached with "
                                     f"SoC {tb.projected:.3f}, below the reserve"))
                dest = a
            finally:
                if not task.done():
                    task.cancel()
                # Collect the command's outcome (a LinkLost the watch already acted on, say).
                await asyncio.gather(task, return_exceptions=True)

    def pass_tolerance(self, a: str, b: str, c: str) -> float:
        """How close to ``b``'s target the hop ``a -> b`` hands over to ``b -> c`` (metres).

        Waiting for arrival at every node flown past makes the vehicle brake to a stop and
        accelerate again there: a few seconds of drain per node that the energy model (L /
        speed per hop) does not price. Handing over ``pass_lead_s`` of cruise early (about
        the braking distance of a bounded-acceleration copter) lets it blend through at speed.
        The shortcut from the hand-over point towards ``c`` flies inside the triangle a-b-c,
        so it is bounded: by half of either hop (never skip one), and where a hop climbs into
        ``b`` or descends out of it, by the distance at which the shortcut would sink half the
        fly clearance below the flight line over ``b``'s roof.
        """
        if self.options.pass_tolerance_m is not None:
            return self.options.pass_tolerance_m
        pa, pb, pc = (self.graph.nodes[n] for n in (a, b, c))
        ab = math.hypot(pb["x"] - pa["x"], pb["y"] - pa["y"])
        bc = math.hypot(pc["x"] - pb["x"], pc["y"] - pb["y"])
        tol = min(self.options.pass_lead_s * self.profile.speed_mps, 0.5 * ab, 0.5 * bc)
        sink = 0.5 * self.options.clearance_m  # the most the shortcut may sink over b's roof
        climb_in = float(pb["z"]) - float(pa["z"])  # rising into b: the shortcut starts low
        drop_out = float(pb["z"]) - float(pc["z"])  # falling out of b: the shortcut dives
        if climb_in > 0:
            tol = min(tol, sink * ab / climb_in)
        if drop_out > 0:
            tol = min(tol, sink * bc / drop_out)
        return max(tol, self.options.arrive_tolerance_m)

    async def _watch(
        self, task: asyncio.Future[None], a: str, b: str, leg0: tuple[float, float], *,
        may_turn_back: bool, airborne: bool,
    ) -> None:
        """Wait for ``task`` while reporting progress and checking link, abort and SoC;
        ``airborne``: the leg began in the air, so a touchdown is not the plan's."""
        s = self._s
        bx, by, bz = self._target(b)
        ax, ay, az = self._target(a)
        total = math.dist((ax, ay, az), (bx, by, bz)) or 1.0
        while True:
            done, _ = await asyncio.wait({task}, timeout=self.options.tick_s)
            if done:
                task.result()  # raises the vehicle's error, LinkLost included
                return
            if self._abort:
                raise _Abort
            tel = self.vehicle.telemetry
            if tel is None or self._link_down(tel):
                raise LinkLost(self.vehicle.url, "goto", "no heartbeat")
            if tel.landed != LandedState.ON_GROUND:
                airborne = True
            elif airborne:
                # Down on its own mid-leg: a roof in the way, or the vehicle's own failsafe.
                raise _TouchedDown(a, b)
            self._note(tel)
            left = math.dist((tel.x, tel.y, tel.z), (bx, by, bz))
            frac = min(max(1.0 - left / total, 0.0), 1.0)
            tl = s.timeline
            soc0, soc1 = tl.depart_soc[s.idx], tl.arrive_soc[s.idx + 1]
            planned = soc0 + frac * (soc1 - soc0)
            t = self.now()
            eta = t + left / self.profile.speed_mps + (s.plan.arrive_s - tl.arrive_t[s.idx + 1])
            ahead = tuple(st.node for k, st in enumerate(s.plan.stops)
                          if k >= self._next_stop_index())
            self._emit(Progress(
                t=t, frm=a, to=b, x=tel.x, y=tel.y, z=tel.z, distance_left_m=left, soc=tel.soc,
                planned_soc=planned, eta_s=eta, stops_ahead=ahead,
            ))
            deviating = tel.soc < planned - self.options.soc_margin
            if deviating and s.replan_why is None:
                s.replan_why = (f"SoC {tel.soc:.3f} below the plan's {planned:.3f} "
                                f"on {a}->{b}")
            # Past half the leg, the reserve projection runs whatever the deviation: a deficit
            # under ``soc_margin`` can still eat the plan's reserve margin (a stalled
            # hand-over, a long hover). Earlier, the leg's measured drain per metre is too
            # noisy (whole-percent SoC, stale samples, the turn at the last node) to act on
            # unless the deviation confirms it.
            if may_turn_back and (deviating or left <= 0.5 * total):
                self._maybe_turn_back(tel, leg0, left, total, (ax, ay, az), planned)

    def _maybe_turn_back(
        self, tel: Telemetry, leg0: tuple[float, float], left: float, total: float,
        back: tuple[float, float, float], planned: float,
    ) -> None:
        """Raise ``_TurnBack`` when, at the drain per metre measured on this leg, going on would
        end below the reserve and going back would not. Per metre, not per second: a hop
        steeper than the vehicle's climb or descent rate is flown slower than cruise."""
        soc0, t0 = leg0
        covered = total - left
        if self.now() - t0 < 2.0 or covered < 0.2 * total:
            return
        nominal = self._nominal_drain() / self.profile.speed_mps
        rate = max((soc0 - tel.soc) / covered, nominal)
        # The landing costs more under the same headwind that drains this leg faster.
        landing = self.profile.stop_soc * rate / nominal
        ahead = tel.soc - rate * left - landing
        if ahead >= self.profile.reserve:
            return
        behind = tel.soc - rate * math.dist((tel.x, tel.y, tel.z), back) - landing
        if behind > ahead and behind >= self.profile.reserve:
            raise _TurnBack(tel.soc, planned, ahead)

    def _next_stop_index(self) -> int:
        tl = self._s.timeline
        later = [k for i, k in tl.stop_at.items() if i > self._s.idx]
        return min(later) if later else len(self._s.plan.stops)

    async def _touched_down(self, td: _TouchedDown) -> None:
        """The vehicle came down on its own flying ``td.frm -> td.to``. On a pad of either
        end (a roof it clipped, say: the straight line of a steep descent meets the roof it
        leaves): plan on from there without that segment. Anywhere else: stay down."""
        tel = self._tel()
        self._note(tel)
        node = min((td.frm, td.to), key=lambda n: self._offset(n, tel))
        if self._offset(node, tel) > 2.0:
            msg = (f"the vehicle came down at local ({tel.x:.0f}, {tel.y:.0f}, {tel.z:.0f}) "
                   f"flying {td.frm} -> {td.to}, away from any pad (its own failsafe?)")
            raise _StayLanded("", msg)
        why = (f"touched down on {node} flying {td.frm} -> {td.to}: planning on without "
               "that segment")
        self._emit(Deviation(t=self.now(), node=node, soc=tel.soc, planned_soc=tel.soc,
                             reason=why))
        graph = self.graph.copy()  # a new object: planners cache per graph
        if graph.has_edge(td.frm, td.to):  # each touchdown takes one segment: no loop
            graph.remove_edge(td.frm, td.to)
        self.update_graph(graph, why=why)
        self._s.replan_why = None  # the recovery below replans on the ground anyway
        if node != self._s.flown[-1]:
            self._s.flown.append(node)
        await self._recover(node, why)

    def _free_pad_near(self, node: str) -> str | None:
        """The free pad joined to ``node`` that is best to land on now: reachable above the
        reserve at the drain measured so far, a charger first, then the nearest to the
        destination; None when there is none."""
        tel = self._tel()
        prof = self._replan_profile()
        dest = self.graph.nodes[self._s.request.destination]
        best: tuple[bool, float, str] | None = None
        for m, data in self.graph[node].items():
            pad: Pad = self.graph.nodes[m].get("pad") or Pad()
            if self._busy_now(m):
                continue
            need = flight_soc(prof, float(data["length"]), self._s.request.payload_kg)
            if tel.soc - need - prof.stop_soc < self.profile.reserve:
                continue
            a = self.graph.nodes[m]
            ahead = math.hypot(float(a["x"]) - float(dest["x"]), float(a["y"]) - float(dest["y"]))
            key = (not pad.charger, ahead, str(m))
            if best is None or key < best:
                best = key
        return None if best is None else best[2]

    async def _divert(self, frm: str, to: str) -> None:
        """Fly the edge ``frm -> to`` outside any plan (a divert), reporting it as a leg."""
        tel = self._tel()
        self._emit(LegStarted(t=self.now(), frm=frm, to=to, leg=len(self._s.flown) - 1,
                              legs=len(self._s.flown), length_m=self._hop_length(frm, to),
                              soc=tel.soc, planned_soc=tel.soc))
        await self._fly_to(to)

    async def _over(self, node: str) -> None:
        """Get over ``node``'s fly point if the vehicle is not there (or on its roof).

        A node flown past is handed over early, on a line that suits the old next hop. After
        a replan in the air the new first hop starts at the node, and from the hand-over point
        its line may cut through the node's roof (say, towards a lower rooftop), so the
        vehicle first flies to where the new plan begins."""
        tel = self._tel()
        if tel.landed == LandedState.ON_GROUND:
            return
        if math.dist((tel.x, tel.y, tel.z), self._target(node)) > self.options.arrive_tolerance_m:
            await self._fly_to(node)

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

    def _offset(self, node: str, tel: Telemetry) -> float:
        a = self.graph.nodes[node]
        return math.hypot(tel.x - float(a["x"]), tel.y - float(a["y"]))

    async def _stop(self, node: str, stop: Any) -> None:
        """Land, charge to the planned SoC (or wait and reset), wait, take off again."""
        s = self._s
        await self._touch_down(node)
        tel = self._tel()
        self._note(tel)
        arrive_t = self.now()
        self._emit(StopReached(
            t=arrive_t, node=node, soc=tel.soc, planned_soc=stop.soc_arrive, x=tel.x, y=tel.y,
            z=tel.z, offset_m=self._offset(node, tel),
        ))
        soc_arrive = tel.soc
        target = stop.soc_depart
        if tel.soc < stop.soc_arrive - self.options.soc_margin:
            self._emit(Deviation(t=arrive_t, node=node, soc=tel.soc, planned_soc=stop.soc_arrive,
                                 reason="SoC at touchdown below the plan"))
            s.replan_why = s.replan_why or f"SoC {tel.soc:.3f} at {node} below the plan"
        if s.replan_why:
            # Replan from the ground here: the new plan decides how much to charge.
            why, s.replan_why = s.replan_why, None
            if self._can_charge:
                await self._charge_to(node, min(max(target, tel.soc), 1.0))
            ok = await self._replan_on_ground(node, why)
            self._finish_stop(node, arrive_t, soc_arrive)
            if not ok:
                raise _StayLanded(node, self._no_way_on(node, why))
            await self._takeoff(node)
            return
        if self._can_charge:
            await self._charge_to(node, target)
        elif stop.charge_s > 0 or stop.soc_depart > stop.soc_arrive:
            await self._wait_uncharged(node, stop)
        if s.replan_why is None and stop.wait_s > 0:
            await self._wait_until(stop.depart_s, node)
        self._finish_stop(node, arrive_t, soc_arrive)
        if s.replan_why:
            why, s.replan_why = s.replan_why, None
            if not await self._replan_on_ground(node, why):
                raise _StayLanded(node, self._no_way_on(node, why))
        await self._takeoff(node)

    def _no_way_on(self, node: str, why: str) -> str:
        """Why a vehicle stays landed at ``node``: what a person can do about it."""
        if not self._charging_lost:
            return "no feasible plan from here: " + why
        dest = self._s.request.destination
        return (f"landed at {node} with SoC {self._tel().soc:.0%}: the vehicle cannot charge "
                f"on a pad or reset its battery estimate, and {dest} is out of reach without "
                f"charging; swap the battery and fly on with 'skyway fly --from {node} "
                f"--to {dest}'")

    async def _replan_on_ground(self, node: str, why: str) -> bool:
        """Replan from a pad; if no plan exists, charge full (where possible) and try again."""
        if await self._replan(node, self._tel().soc, why, airborne=False):
            return True
        pad: Pad = self.graph.nodes[node].get("pad") or Pad()
        if not (self._can_charge and pad.charger) or self._tel().soc >= 0.99:
            return False
        await self._charge_to(node, 1.0)
        return await self._replan(node, self._tel().soc, why + " (after a full charge)",
                                  airborne=False)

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
            if self._abort:
                raise _Abort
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
            await asyncio.sleep(self.options.tick_s / 5)
        tel = self._tel()
        self._emit(Charging(t=self.now(), node=node, soc=tel.soc, target=target, eta_s=self.now()))

    async def _wait_uncharged(self, node: str, stop: Any) -> None:
        """A vehicle that cannot charge: wait the planned charge time, then reset the estimate."""
        start, end = self.now(), self.now() + stop.charge_s
        tel = self._tel()
        self._emit(Charging(t=self.now(), node=node, soc=tel.soc, target=stop.soc_depart,
                            eta_s=end, simulated=True))
        if self.options.roof_landing == "hover" and tel.landed != LandedState.ON_GROUND:
            # Hovering drains while the plan charges: follow the pad's charging curve with
            # battery resets, so that the vehicle's own low-battery failsafe stays quiet.
            from planners.energy import soc_after_charge

            pad: Pad = self.graph.nodes[node].get("pad") or Pad()
            soc0 = stop.soc_arrive
            while self.now() < end:
                if self._abort:
                    raise _Abort
                curve = soc_after_charge(self.profile, soc0, self.now() - start,
                                         pad.charge_per_s)
                if not await self._command(functools.partial(self.vehicle.set_battery, curve)):
                    break
                self._note(self._tel())
                await asyncio.sleep(max(self.options.tick_s, 0.1))
        await self._wait_until(end, node)
        ok = await self._command(lambda: self.vehicle.set_battery(stop.soc_depart))
        tel = self._tel()
        for _ in range(40 if ok else 0):  # let the new estimate arrive (about 2 s at most)
            if tel.soc >= stop.soc_depart - 0.015:
                break
            await asyncio.sleep(self.options.tick_s)
            tel = self._tel()
        if not ok or tel.soc < stop.soc_depart - self.options.soc_margin:
            self._emit(Deviation(
                t=self.now(), node=node, soc=tel.soc, planned_soc=stop.soc_depart,
                reason="vehicle cannot charge or reset its battery estimate: the rest is "
                       "planned on the measured SoC, without charging",
            ))
            self._lose_charging()
            self._s.replan_why = self._s.replan_why or f"uncharged stop at {node}"

    def _lose_charging(self) -> None:
        """From now on plan as if no pad charged: this vehicle cannot use a charger."""
        if self._charging_lost:
            return
        from maps.network import without_chargers

        self._charging_lost = True
        self.graph = without_chargers(self.graph)  # a new object: planners cache per graph

    async def _wait_until(self, t_end: float, node: str) -> None:
        """Wait on the vehicle clock until mission time ``t_end``."""
        while self.now() < t_end:
            if self._abort:
                raise _Abort
            tel = self._tel()
            self._note(tel)
            await asyncio.sleep(self.options.tick_s)

    async def _deliver(self, node: str) -> MissionResult:
        await self._touch_down(node)
        tel = self._tel()
        self._note(tel)
        self._emit(Delivered(t=self.now(), node=node, soc=tel.soc,
                             offset_m=self._offset(node, tel)))
        if self.options.roof_landing == "hover":
            # The parcel is down; a hovering vehicle would drain to its failsafe: land it.
            with contextlib.suppress(LinkError):
                await self._command(self.vehicle.land)
        await self._safe_disarm()
        return self._result(True, "delivered", "", node)

    # ------------------------------------------------------------------------------ replanning

    def _check_deviation(self, node: str, soc: float) -> None:
        s = self._s
        planned = s.timeline.arrive_soc[s.idx]
        if soc < planned - self.options.soc_margin:
            self._emit(Deviation(t=self.now(), node=node, soc=soc, planned_soc=planned,
                                 reason="SoC below the plan's prediction"))
            if s.replan_why is None:
                s.replan_why = f"SoC {soc:.3f} at {node} below the plan's {planned:.3f}"
            return
        # A deficit under ``soc_margin`` is no deviation, but carried to the next landing it
        # may eat the plan's reserve margin and the landing itself (priced at the drain
        # measured so far): what must hold is the reserve there, so project it.
        if s.idx in s.timeline.stop_at:
            return  # landing here: the stop charges the deficit away (or replans on touchdown)
        j = min((i for i in s.timeline.stop_at if i > s.idx), default=len(s.plan.path) - 1)
        if j <= s.idx:
            return
        landing = self.profile.stop_soc * self.drain_factor()
        ahead = s.timeline.arrive_soc[j] - (planned - soc) - landing
        if ahead < self.profile.reserve and s.replan_why is None:
            target = s.plan.path[j]
            self._emit(Deviation(t=self.now(), node=node, soc=soc, planned_soc=planned,
                                 reason=f"{target} would be reached with SoC {ahead:.3f}, "
                                 "below the reserve"))
            s.replan_why = f"SoC {soc:.3f} at {node}: {target} would be below the reserve"

    def _nominal_drain(self) -> float:
        return drain_rate(self.profile, self._s.request.payload_kg)

    async def _recover(self, node: str, why: str) -> None:
        """Land at ``node``, charge full where possible, and replan from the ground there;
        raises ``_StayLanded`` when no plan exists even then."""
        await self._touch_down(node)
        tel = self._tel()
        self._note(tel)
        arrive_t = self.now()
        self._emit(StopReached(t=arrive_t, node=node, soc=tel.soc, planned_soc=tel.soc,
                               x=tel.x, y=tel.y, z=tel.z, offset_m=self._offset(node, tel)))
        soc_arrive = tel.soc
        pad: Pad = self.graph.nodes[node].get("pad") or Pad()
        if self._can_charge and pad.charger and not self._busy_now(node):
            await self._charge_to(node, min(tel.soc + 0.5, 1.0))
        ok = await self._replan_on_ground(node, why)
        self._finish_stop(node, arrive_t, soc_arrive)
        if not ok:
            raise _StayLanded(node, f"landed at {node}, no feasible plan on: {why}")
        await self._takeoff(node)

    def _busy_now(self, node: str) -> bool:
        pad: Pad = self.graph.nodes[node].get("pad") or Pad()
        t = self.now()
        return any(b0 <= t < b1 for b0, b1 in pad.busy)

    def drain_factor(self) -> float:
        """Measured over planned flight drain so far (>= 1): the replanner's headwind model."""
        s = self._s
        if s.flight_drop_planned <= 1e-6:
            return 1.0
        return max(1.0, s.flight_drop_measured / s.flight_drop_planned)

    def _replan_profile(self) -> DroneProfile:
        k = self.drain_factor()
        if k <= 1.02:
            return planning_profile(self.profile, self.options.reserve_margin,
                                    payload_kg=self._s.request.payload_kg)
        # Every SoC cost scales with the measured drain: hops, each stop's landing and take-off,
        # and the unpriced destination landing that the reserve margin covers.
        k *= 1.05
        base = planning_profile(self.profile, self.options.reserve_margin * k,
                                payload_kg=self._s.request.payload_kg)
        return dataclasses.replace(base, drain_per_s=base.drain_per_s * k,
                                   stop_soc=base.stop_soc * k)

    async def _replan(self, node: str, soc: float, why: str, *, airborne: bool) -> bool:
        """Plan again from ``node`` with the measured SoC; False when no plan exists.

        The solve runs in a worker thread (``asyncio.to_thread``), never on the event loop:
        the vehicle link, the simulators' physics and the TUI keep running meanwhile. An
        airborne vehicle hovers while the planner thinks, so the plan may not assume the SoC
        measured on arrival: it assumes ``replan_hover_soc`` less, and the vehicle lands on
        the roof if it spends that much before the plan is ready (or the solve is slow).
        The plan adopted never assumes more SoC than the vehicle has at its lift-off: when it
        would (a stall, a landing the pad could not charge back), the runner replans again
        from the SoC measured then, on the ground where the battery holds still.
        """
        s = self._s
        profile = self._replan_profile()
        allowance = self.options.replan_hover_soc if airborne else 0.0
        soc = min(max(soc, 0.0), 1.0)
        plan_soc = max(soc - allowance, 0.0)
        req = dataclasses.replace(s.request, source=node, soc=plan_soc, depart_s=self.now(),
                                  deadline_s=None)
        w0 = time.monotonic()
        result, landed = await self._solve(profile, req, node, soc if airborne else None)
        if landed is not None:
            await self._charge_back(node, soc)
        on_ground_plan = False  # whether ``result`` was planned from the ground here
        for _ in range(3):
            tel = self._tel()
            self._note(tel)
            if landed is None and tel.soc >= plan_soc - self.options.charge_tolerance:
                break  # still in the air (or never left the pad) with the plan's SoC
            if landed is not None and on_ground_plan:
                break
            if landed is None and not self._busy_now(node):
                # A stall ate the hover allowance: land, and plan on the ground.
                landed = await self._land_for_replan(node, soc)
                await self._charge_back(node, soc)
            # Plan from the SoC there is now; landed, it holds still while the planner runs
            # and the lift-off is priced like a mission's (the reserve margin).
            ground = landed is not None
            plan_soc = max(self._tel().soc - (0.0 if ground else allowance), 0.0)
            req = dataclasses.replace(req, soc=plan_soc, depart_s=self.now())
            result, again = await self._solve(profile, req, node, None if ground else soc)
            if again is not None:
                landed = again
                await self._charge_back(node, soc)
            on_ground_plan = ground
        solve_wall = time.monotonic() - w0
        self._graph_changed = False
        if landed is not None:
            self._finish_stop(node, landed[0], landed[1])
            if isinstance(result, Plan):
                await self._takeoff(node)
        if isinstance(result, Infeasible):
            self._emit(Deviation(t=self.now(), node=node, soc=req.soc, planned_soc=req.soc,
                                 reason=f"replan failed: {result.reason}"))
            return False
        old_stops = {st.node for st in s.plan.stops[self._next_stop_index():]}
        new_stops = {st.node for st in result.stops}
        divert = bool(new_stops - old_stops) or result.path[1:] != s.plan.path[s.idx + 1:]
        s.plan, s.request, s.idx = result, req, 0
        s.timeline = self._timeline(result, req, profile)
        s.replans += 1
        self._emit(Replanned(t=self.now(), why=why, at=node, soc=req.soc, divert=divert,
                             plan=result.to_json(), solve_wall_s=solve_wall))
        return True

    async def _solve(
        self, profile: DroneProfile, req: Request, node: str, hover_soc: float | None,
    ) -> tuple[Plan | Infeasible, tuple[float, float] | None]:
        """Run the planner in a worker thread; while it thinks, watch a hovering vehicle
        (``hover_soc``: the SoC it arrived with) and land it on ``node``'s roof when the
        hover has cost ``replan_hover_soc`` or lasted ``replan_hover_s``. Returns the result
        and, if it landed, (touchdown time, SoC)."""
        from planners.registry import make_planner

        graph, name = self.graph, self.planner_name

        def solve() -> Plan | Infeasible:
            # One planner object per solve, used by this worker thread alone.
            return make_planner(name, graph, profile).plan(req)

        task = asyncio.ensure_future(asyncio.to_thread(solve))
        landed: tuple[float, float] | None = None
        t0 = self.now()
        while not task.done():
            await asyncio.wait({task}, timeout=self.options.tick_s)
            if hover_soc is None or landed is not None or task.done():
                continue
            tel = self._tel()
            self._note(tel)
            slow = self.now() - t0 > self.options.replan_hover_s
            spent = tel.soc < hover_soc - self.options.replan_hover_soc
            if (slow or spent) and not self._busy_now(node):
                # Hovering burns the battery while the planner thinks: land on the roof.
                landed = await self._land_for_replan(node, hover_soc)
        return task.result(), landed

    async def _charge_back(self, node: str, soc: float) -> None:
        """Landed for a replan: charge back to the SoC the vehicle arrived with, if the pad can."""
        pad: Pad = self.graph.nodes[node].get("pad") or Pad()
        if self._can_charge and pad.charger and not self._busy_now(node):
            await self._charge_to(node, soc)

    async def _land_for_replan(self, node: str, soc: float) -> tuple[float, float]:
        """Land on ``node``'s roof to wait for a plan; returns (touchdown time, SoC)."""
        await self._touch_down(node)
        tel = self._tel()
        self._note(tel)
        self._emit(StopReached(
            t=self.now(), node=node, soc=tel.soc, planned_soc=soc, x=tel.x, y=tel.y, z=tel.z,
            offset_m=self._offset(node, tel),
        ))
        return self.now(), tel.soc

    def _conflicts(self, s: _State, *, shift: float) -> bool:
        """Whether a remaining hop left the network, or a remaining stop (shifted by ``shift``
        seconds) meets a pad's busy window."""
        rest = s.plan.path[s.idx:]
        if any(not self.graph.has_edge(a, b) for a, b in itertools.pairwise(rest)):
            return True
        first = self._next_stop_index()
        for st in s.plan.stops[first:]:
            pad: Pad = self.graph.nodes[st.node].get("pad") or Pad()
            lo, hi = st.arrive_s + shift, st.depart_s + shift
            if any(lo < b1 and b0 < hi for b0, b1 in pad.busy):
                return True
        return False

    def _timeline(self, plan: Plan, req: Request, profile: DroneProfile | None = None) -> _Timeline:
        prof = profile or self.profile
        n = len(plan.path)
        stop_at: dict[int, int] = {}
        k = 0
        for i, node in enumerate(plan.path[1:-1], start=1):
            if k < len(plan.stops) and plan.stops[k].node == node:
                stop_at[i] = k
                k += 1
        arrive_t = [plan.depart_s] * n
        arrive_soc = [req.soc] * n
        depart_t = [plan.depart_s] * n
        depart_soc = [req.soc] * n
        for i in range(1, n):
            length = self._hop_length(plan.path[i - 1], plan.path[i])
            arrive_t[i] = depart_t[i - 1] + flight_time(prof, length)
            arrive_soc[i] = depart_soc[i - 1] - flight_soc(prof, length, req.payload_kg)
            depart_t[i], depart_soc[i] = arrive_t[i], arrive_soc[i]
            if i in stop_at:
                st = plan.stops[stop_at[i]]
                depart_t[i], depart_soc[i] = st.depart_s, st.soc_depart
        return _Timeline(arrive_t, arrive_soc, depart_t, depart_soc, stop_at)

    def _hop_length(self, a: str, b: str) -> float:
        """The edge's length; straight 3D metres for a hop that is no edge (verify rejects it)."""
        if self.graph.has_edge(a, b):
            return float(self.graph[a][b]["length"])
        pa, pb = self.graph.nodes[a], self.graph.nodes[b]
        return math.dist((pa["x"], pa["y"], pa["z"]), (pb["x"], pb["y"], pb["z"]))

    def _verify(self, plan: Plan, request: Request) -> None:
        unknown = [n for n in plan.path if n not in self.graph]
        if unknown:
            msg = f"plan fails verification against the map: unknown node {unknown[0]!r}"
            raise MissionError(msg)
        from planners.verify import verify

        problems = verify(plan, self.graph, self.profile, request)
        if problems:
            msg = f"plan fails verification against the map: {problems[0]}"
            raise MissionError(msg)

    # ---------------------------------------------------------------------------- abort, links

    async def _do_abort(self) -> MissionResult:
        """Land at the nearest rooftop reachable with reserve (the leg's ends, then neighbours)."""
        s = self._s
        tel = self._tel()
        with contextlib.suppress(LinkError):
            await self.vehicle.hold()
        here = s.plan.path[s.idx]
        tel = self._tel()
        if self._at_ground_or_node(tel, here):
            with contextlib.suppress(LinkError):
                await self._touch_down(here)
            return self._finish_aborted("aborted by the user", "user", here)
        candidates = [here]
        if s.idx + 1 < len(s.plan.path):
            candidates.append(s.plan.path[s.idx + 1])
        rate = self._replan_profile()
        best = None
        for node in candidates:
            x, y, z = self._target(node)
            d = math.dist((tel.x, tel.y, tel.z), (x, y, z))
            need = flight_soc(rate, d, s.request.payload_kg)
            if tel.soc - need >= self.profile.reserve and (best is None or d < best[0]):
                best = (d, node)
        node = best[1] if best else min(candidates, key=lambda n: math.dist(
            (tel.x, tel.y), self._target(n)[:2]))
        x, y, z = self._target(node)
        try:
            await self.vehicle.goto(x, y, z, speed_mps=self.profile.speed_mps,
                                    tolerance_m=self.options.arrive_tolerance_m)
            await self._touch_down(node)
        except LinkError as exc:
            return self._finish_aborted(f"aborted by the user; link failed on the way: {exc}",
                                        "link", None)
        if node != here:
            s.flown.append(node)
        reason = "aborted by the user" + ("" if best else " (reserve not assured)")
        return self._finish_aborted(reason, "user", node)

    def _at_ground_or_node(self, tel: Telemetry, node: str) -> bool:
        return tel.landed == LandedState.ON_GROUND or self._offset(node, tel) <= 2.0

    def _link_down(self, tel: Telemetry) -> bool:
        return (not tel.link_ok) or tel.heartbeat_age_s > self.options.link_loss_s

    async def _await_link(self) -> None:
        """Wait up to ``link_timeout_s`` for the link; raise ``_LinkDown`` if it stays silent."""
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
                    raise _LinkDown(msg)
                return
        msg = (f"link to {self.vehicle.url} lost for {self.options.link_timeout_s:.0f} s; "
               "the vehicle's own failsafe (RTL/LAND) is in charge")
        raise _LinkDown(msg)

    async def _command(self, fn: Callable[[], Any]) -> Any:
        """Run a vehicle command; on link loss wait for the link and retry once."""
        try:
            return await fn()
        except LinkLost:
            await self._await_link()
            return await fn()

    async def _upload_fence(self) -> None:
        """MAVLink vehicles: the map's no-fly zones as exclusion polygons (local metres).

        A MAVLink fence polygon has no altitude band, so only zones closed from the ground up
        to any height are uploaded; banded zones (an edge may pass over their ceiling) are
        left to the plan, which the network already keeps out of them.
        """
        upload = getattr(self.vehicle, "upload_fence", None)
        zones = self.graph.graph.get("no_fly", ())
        if upload is None or not zones:
            return
        polygons = []
        for zone in zones:
            if zone.floor > 0.0 or not math.isinf(zone.ceiling):
                continue  # a height band: a 2D fence would also close the sky above it
            geom = zone.polygon
            parts = getattr(geom, "geoms", [geom])
            for part in parts:
                polygons.append([(float(x), float(y)) for x, y in list(part.exterior.coords)[:-1]])
        await self._command(lambda: upload(polygons))

    async def _safe_disarm(self) -> None:
        with contextlib.suppress(LinkError):
            tel = self.vehicle.telemetry
            if tel is not None and tel.armed:
                await self.vehicle.disarm()

    # -------------------------------------------------------------------------------- bookkeeping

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


class _TouchedDown(Exception):
    """Internal: the vehicle came down on its own flying ``frm -> to``."""

    def __init__(self, frm: str, to: str) -> None:
        super().__init__(f"touched down flying {frm} -> {to}")
        self.frm = frm
        self.to = to


class _StayLanded(Exception):
    """Internal: landed at ``node`` with no way on."""

    def __init__(self, node: str, reason: str) -> None:
        super().__init__(reason)
        self.node = node
        self.reason = reason


