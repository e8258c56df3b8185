"""The mission runner: flies a verified plan on any ``Vehicle`` and reports what happens.

Flight-altitude policy. Skyway edges are straight line-of-sight segments from roof to roof, so the
runner flies each hop ``a -> b`` as a straight line to ``(x_b, y_b, z_b + clearance)``: the LoS
segment lifted by a small clearance (``RunnerOptions.clearance_m``, 2 m by default; a map may
set its own, ``runner_options``: docs/maps.md). Take-off climbs vertically to ``z + clearance``
above the roof it stands on.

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

Plan and flight agreement, and the reserve margin. The energy model (docs/energy.md) prices a
hop at L / speed and each intermediate stop's landing and take-off at the profile's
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

The runner is split by job: the events it reports (``gcs.events``), its decisions as pure
functions (``gcs.decide``), its state, clock and moves (``gcs.runner_base``), the replan
machinery (``gcs.replan``) and the stops (``gcs.stops``); this module tells the flight's story:
take off, fly each leg, stop, deliver, or land on the user's abort (task cancellation).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from dataclasses import dataclass

from gcs.decide import (
    RunnerOptions,
    Timeline,
    TurnBack,
    abort_landing,
    pass_tolerance,
    planning_profile,
    runner_options,
    turn_back,
)
from gcs.events import (
    Aborted,
    Charging,
    Delivered,
    Deviation,
    Event,
    FlownStop,
    LegStarted,
    LinkLostEv,
    LinkLostEvent,
    LinkRestored,
    MissionError,
    MissionResult,
    Progress,
    Replanned,
    StopReached,
    Subscriber,
)
from gcs.runner_base import MissionEnds
from gcs.stops import StopHandling
from links.vehicle import LandedState, LinkError, LinkLost, Telemetry
from planners.energy import flight_soc
from planners.plan import Plan, Request

__all__ = [
    "Aborted", "Charging", "Delivered", "Deviation", "Event", "FlownStop", "LegStarted",
    "LinkLostEv", "LinkLostEvent", "LinkRestored", "MissionError", "MissionResult",
    "MissionRunner", "Progress", "Replanned", "RunnerOptions", "StopReached", "Subscriber",
    "Timeline", "TouchedDown", "planning_profile", "runner_options",
]


@dataclass(frozen=True, slots=True)
class TouchedDown:
    """The vehicle came down on its own flying ``frm -> to`` (a roof in the way, a failsafe)."""

    frm: str
    to: str


class MissionRunner(StopHandling):
    """Executes a plan on a connected vehicle; ``await run()`` returns a ``MissionResult``."""

    def abort(self) -> None:
        """Ask the runner to land at the nearest rooftop reachable with reserve.

        Cancels the task flying the mission (at its next wait); ``run`` then lands it."""
        if self._abort_requested:
            return
        self._abort_requested = True
        if self._task is not None and not self._task.done():
            self._task.cancel()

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
        self._task = task = asyncio.current_task()
        try:
            if self._abort_requested:  # asked before the flight began
                raise asyncio.CancelledError
            await self._upload_fence()
            await self._takeoff(s.plan.path[0])
            s.flown.append(s.plan.path[0])
            return await self._fly()
        except asyncio.CancelledError:
            if not self._abort_requested or task is None or task.uncancel() > 0:
                raise  # cancelled from outside (a caller's timeout, shutdown): not an abort
            return await self._do_abort()
        except MissionEnds as end:
            if end.cause != "link":
                await self._safe_disarm()
            return self._finish_aborted(end.reason, end.cause, end.node)
        except LinkError as exc:
            return self._finish_aborted(f"vehicle error: {exc}", "vehicle", None)
        finally:
            self._task = None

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
            reached = await self._fly_leg(here, nxt)
            if isinstance(reached, TouchedDown):
                await self._touched_down(reached)
                continue
            tel = self._tel()
            # Measured drop against the model's for the hop flown: the ratio carries a headwind
            # and the take-off, landing and acceleration overheads into the replanner's drain.
            s.flight_drop_measured += max(soc_before - tel.soc, 0.0)
            if reached == nxt:
                s.flight_drop_planned += flight_soc(self.profile, length, s.request.payload_kg)
            else:
                s.flight_drop_planned += self._nominal_drain() * max(self.now() - t_before, 0.0)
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
                # Too little charge to plan on from the air: land here, once the pad is free
                # (after the solve a window may have ended), or on a free pad in reach.
                nxt = await self._land_or_divert(nxt, no_plan=tel.soc)
                await self._recover(nxt, why)
                continue
            if nxt == plan.destination and self._busy_now(nxt):
                # Over the destination and it is taken (no node left to replan at): hold over
                # it until it frees, or land on a free pad in reach and plan on from there.
                s.replan_why = None
                to = await self._land_or_divert(nxt)
                if to != nxt:
                    await self._recover(to, f"destination {nxt} taken on arrival")
                continue
            if s.idx in tl.stop_at:
                await self._stop(nxt, plan.stops[tl.stop_at[s.idx]])

    async def _land_or_divert(self, node: str, *, no_plan: float | None = None) -> str:
        """Over ``node``: where to land. A pad free now is landed on; a taken one is held
        over while that is affordable, else diverted from (``StopHandling._hold_over``).
        ``no_plan``: a replan from the air here just failed (the SoC on arrival), and a
        divert or a landing on the taken pad at once is reported as that deviation."""
        if not self._busy_now(node):
            return node
        choice = await self._hold_over(node, report=no_plan is None)
        if no_plan is not None and choice.action == "divert":
            self._emit(Deviation(
                t=self.now(), node=node, soc=self._tel().soc, planned_soc=no_plan,
                reason=f"pad {node} is busy and no plan leaves from the air here: "
                       f"diverting to {choice.to} to land"))
        elif no_plan is not None and choice.action == "land":
            self._emit(Deviation(
                t=self.now(), node=node, soc=self._tel().soc, planned_soc=no_plan,
                reason=f"pad {node} is busy and no free pad is in reach: landing on it"))
        if choice.action != "divert" or choice.to is None:
            return node
        await self._divert(node, choice.to)
        self._s.flown.append(choice.to)
        return choice.to

    async def _fly_leg(self, a: str, b: str) -> str | TouchedDown:
        """Fly to ``b``'s target, emitting progress; returns the node reached: ``b``, or ``a``
        when the battery would not reach ``b`` with reserve and turning back would; or where
        the vehicle came down on its own (``TouchedDown``)."""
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
                seen = await self._watch(task, a if dest == b else b, dest, leg0,
                                         may_turn_back=dest == b, airborne=airborne)
                if not isinstance(seen, TurnBack):
                    return dest if seen is None else seen
                self._emit(Deviation(t=self.now(), node=a, soc=seen.soc,
                                     planned_soc=seen.planned,
                                     reason=f"turning back to {a}: {b} would be reached with "
                                     f"SoC {seen.projected:.3f}, below the reserve"))
                dest = a
            except LinkLost:
                await self._await_link()
            finally:
                if not task.done():
                    task.cancel()
                # Collect the command's outcome (a LinkLost the watch already acted on, say).
                await asyncio.gather(task, return_exceptions=True)

    def pass_tolerance(self, a: str, b: str, c: str) -> float:
        """How close to ``b``'s target the hop ``a -> b`` hands over to ``b -> c`` (metres);
        see ``gcs.decide.pass_tolerance``."""
        return pass_tolerance(self.graph, self.options, self.profile.speed_mps, a, b, c)

    async def _watch(
        self, task: asyncio.Future[None], a: str, b: str, leg0: tuple[float, float], *,
        may_turn_back: bool, airborne: bool,
    ) -> TurnBack | TouchedDown | None:
        """Wait for ``task`` while reporting progress and checking link and SoC; None once it
        is done, else why the leg must end early. ``airborne``: the leg began in the air, so a
        touchdown is not the plan's."""
        s = self._s
        bx, by, bz = self._target(b)
        ax, ay, az = self._target(a)
        total = math.dist((ax, ay, az), (bx, by, bz)) or 1.0
        while True:
            if await self._wait_for(task, self.options.tick_s):
                task.result()  # raises the vehicle's error, LinkLost included
                return None
            tel = self.vehicle.telemetry
            if tel is None or self._link_down(tel):
                raise LinkLost(self.vehicle.url, "goto", "no heartbeat")
            if tel.landed != LandedState.ON_GROUND:
                airborne = True
            elif airborne:
                # Down on its own mid-leg: a roof in the way, or the vehicle's own failsafe.
                return TouchedDown(a, b)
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
                tb = self._maybe_turn_back(tel, leg0, left, total, (ax, ay, az), planned)
                if tb is not None:
                    return tb

    def _maybe_turn_back(
        self, tel: Telemetry, leg0: tuple[float, float], left: float, total: float,
        back: tuple[float, float, float], planned: float,
    ) -> TurnBack | None:
        """``gcs.decide.turn_back`` once the leg has run long enough to measure its drain."""
        soc0, t0 = leg0
        covered = total - left
        if self.now() - t0 < 2.0 or covered < 0.2 * total:
            return None
        return turn_back(self.profile, self._nominal_drain(), soc=tel.soc, planned=planned,
                         leg_soc0=soc0, covered_m=covered, left_m=left,
                         back_m=math.dist((tel.x, tel.y, tel.z), back))

    async def _touched_down(self, td: TouchedDown) -> None:
        """The vehicle came down on its own flying ``td.frm -> td.to``. On a pad of either
        end (a roof it clipped, say: the straight line of a steep descent meets the roof it
        leaves): plan on from there without that segment. Anywhere else: stay down."""
        tel = self._tel()
        self._note(tel)
        node = min((td.frm, td.to), key=lambda n: self._offset(n, tel))
        if self._offset(node, tel) > 2.0:
            msg = (f"the vehicle came down at local ({tel.x:.0f}, {tel.y:.0f}, {tel.z:.0f}) "
                   f"flying {td.frm} -> {td.to}, away from any pad (its own failsafe?)")
            raise MissionEnds(msg, "vehicle")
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
        node, assured = abort_landing(
            [(n, self._target(n)) for n in candidates], (tel.x, tel.y, tel.z), soc=tel.soc,
            profile=self._replan_profile(), reserve=self.profile.reserve,
            payload_kg=s.request.payload_kg)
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
        reason = "aborted by the user" + ("" if assured else " (reserve not assured)")
        return self._finish_aborted(reason, "user", node)

    def _at_ground_or_node(self, tel: Telemetry, node: str) -> bool:
        return tel.landed == LandedState.ON_GROUND or self._offset(node, tel) <= 2.0

    async def _upload_fence(self) -> None:
        """Vehicles with a geofence (MAVLink): the map's no-fly zones as exclusion polygons.

        A MAVLink fence polygon has no altitude band, so only zones closed from the ground up
        to any height are uploaded; banded zones (an edge may pass over their ceiling) are
        left to the plan, which the network already keeps out of them.
        """
        fence = self.vehicle.fence
        zones = self.graph.graph.get("no_fly", ())
        if fence is None or not zones:
            return
        polygons = []
        for zone in zones:
            if zone.floor > 0.0 or not math.isinf(zone.ceiling):
                continue  # a height band: a 2D fence would also close the sky above it
            geom = zone.polygon
            parts = getattr(geom, "geoms", [geom])
            for part in parts:
                polygons.append([(float(x), float(y)) for x, y in list(part.exterior.coords)[:-1]])
        await self._command(lambda: fence.upload_fence(polygons))
