"""The replan machinery: when the plan no longer holds, plan again from where the vehicle is.

A replan is asked for by a reason in ``FlightState.replan_why``: the measured SoC falls short
of the plan (``_check_deviation``), a pad turns busy (``mark_busy``) or the network changes
(``update_graph``). The runner acts on it at the next node, in the air or on the ground
(``_replan``): the planner solves in a worker thread while the vehicle hovers (and lands on the
roof if the hover costs too much), on a profile scaled by the drain measured so far, and the
new plan replaces the old from that node. On simulated time (gcs.simtime) the solve costs a
fixed time, so replans are as deterministic as the rest of the flight.
"""

from __future__ import annotations

import asyncio
import dataclasses
import time
from typing import Any

from gcs.decide import conflicts, free_pad_near, reserve_ahead, timeline
from gcs.events import Deviation, Replanned, StopReached
from gcs.runner_base import FlightState, RunnerBase
from maps.model import Pad
from planners.energy import DroneProfile
from planners.plan import Infeasible, Plan, Request


class Replanning(RunnerBase):
    """Replan triggers and the replan itself; see the module docstring."""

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

    def _conflicts(self, s: FlightState, *, shift: float) -> bool:
        """Whether a remaining hop left the network, or a remaining stop (shifted by ``shift``
        seconds) meets a pad's busy window."""
        return conflicts(self.graph, s.plan, s.idx, self._next_stop_index(), shift=shift)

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
        projected = reserve_ahead(s.timeline, s.idx, planned=planned, soc=soc,
                                  stop_soc=self.profile.stop_soc,
                                  drain_factor=self.drain_factor())
        if projected is None:
            return
        j, ahead = projected
        if ahead < self.profile.reserve and s.replan_why is None:
            target = s.plan.path[j]
            self._emit(Deviation(t=self.now(), node=node, soc=soc, planned_soc=planned,
                                 reason=f"{target} would be reached with SoC {ahead:.3f}, "
                                 "below the reserve"))
            s.replan_why = f"SoC {soc:.3f} at {node}: {target} would be below the reserve"

    def _free_pad_near(self, node: str) -> str | None:
        """The free pad joined to ``node`` that is best to land on now: reachable above the
        reserve at the drain measured so far, a charger first, then the nearest to the
        destination; None when there is none."""
        return free_pad_near(
            self.graph, node, soc=self._tel().soc, profile=self._replan_profile(),
            reserve=self.profile.reserve, payload_kg=self._s.request.payload_kg,
            destination=self._s.request.destination, t=self.now())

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
        s.timeline = timeline(self.graph, result, req, profile)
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
            await self._wait_for(task, self.options.tick_s)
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
