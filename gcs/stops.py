"""The runner's stops: land, charge to the planned SoC (or wait and reset), take off again.

A stop lands on its pad (or hovers at roof height, by policy), charges while the reported SoC
is below the plan's ``soc_depart`` on a vehicle that can charge, and otherwise waits the
planned charge time and resets the battery estimate (ArduPilot SITL). A vehicle that can do
neither has the rest planned without charging; a deficit at touchdown, a busy pad or a turned
back leg replans from the ground there (``_recover``). A pad found taken on arrival is held
over until it frees, or diverted from, as ``gcs.decide.busy_pad_choice`` prices it
(``_hold_over``).
"""

from __future__ import annotations

import contextlib
import functools
from typing import Any

from gcs.decide import BusyPadChoice, busy_pad_choice
from gcs.events import BusyPad, Charging, Deviation, StopReached
from gcs.replan import Replanning
from gcs.runner_base import MissionEnds
from links.vehicle import LandedState, LinkError
from maps.model import Pad


class StopHandling(Replanning):
    """Stops, waits and recoveries on a pad; see the module docstring."""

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
                raise MissionEnds(self._no_way_on(node, why), "battery", node)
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
                raise MissionEnds(self._no_way_on(node, why), "battery", node)
        await self._takeoff(node)

    def _busy_choice(self, node: str) -> BusyPadChoice:
        """``gcs.decide.busy_pad_choice`` over ``node`` now, at the drain measured so far."""
        return busy_pad_choice(
            self.graph, node, t=self.now(), soc=self._tel().soc,
            profile=self._replan_profile(), reserve=self.profile.reserve,
            payload_kg=self._s.request.payload_kg, destination=self._s.request.destination,
            max_hold_s=self.options.max_hold_s)

    async def _hold_over(self, node: str, *, report: bool = True) -> BusyPadChoice:
        """Over ``node``, whose pad is taken: hover until it frees while that stays
        affordable (each tick priced again: the window may move, the battery drain more than
        planned), else divert or land. Every decision is a ``BusyPad`` event (``report``
        False: a divert or landing at once is left to the caller to report); returns the
        last one (``hold``: the pad is free now, land on it)."""
        choice = self._busy_choice(node)
        if report or choice.action == "hold":
            self._emit_choice(choice)
        if choice.action == "hold":
            with contextlib.suppress(LinkError):
                await self._command(self.vehicle.hold)
        while choice.action == "hold" and self._busy_now(node):
            await self._pause(self.options.tick_s)
            tel = self._tel()
            if self._link_down(tel):
                await self._await_link()
            self._note(tel)
            again = self._busy_choice(node)
            if again.action != "hold" or again.until_s > choice.until_s + 1.0:
                self._emit_choice(again)  # the pad stays taken longer, or the SoC ran short
            choice = again
        return choice

    def _emit_choice(self, c: BusyPadChoice) -> None:
        self._emit(BusyPad(t=self.now(), node=c.node, action=c.action, until_s=c.until_s,
                           to=c.to, soc=c.soc, soc_after=c.soc_after, reason=c.reason))

    def _no_way_on(self, node: str, why: str) -> str:
        """Why a vehicle stays landed at ``node``: what a person can do about it."""
        if not self._charging_lost:
            return "no feasible plan from here: " + why
        dest = self._s.request.destination
        return (f"landed at {node} with SoC {self._tel().soc:.0%}: the vehicle cannot charge "
                f"on a pad or reset its battery estimate, and {dest} is out of reach without "
                f"charging; swap the battery and fly on with 'skyway fly --from {node} "
                f"--to {dest}'")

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
                curve = soc_after_charge(self.profile, soc0, self.now() - start,
                                         pad.charge_per_s)
                if not await self._command(functools.partial(self.vehicle.set_battery, curve)):
                    break
                self._note(self._tel())
                await self._pause(max(self.options.tick_s, 0.1))
        await self._wait_until(end, node)
        ok = await self._command(lambda: self.vehicle.set_battery(stop.soc_depart))
        tel = self._tel()
        for _ in range(40 if ok else 0):  # let the new estimate arrive (about 2 s at most)
            if tel.soc >= stop.soc_depart - 0.015:
                break
            await self._pause(self.options.tick_s)
            tel = self._tel()
        if not ok or tel.soc < stop.soc_depart - self.options.soc_margin:
            self._emit(Deviation(
                t=self.now(), node=node, soc=tel.soc, planned_soc=stop.soc_depart,
                reason="vehicle cannot charge or reset its battery estimate: the rest is "
                       "planned on the measured SoC, without charging",
            ))
            self._lose_charging()
            self._s.replan_why = self._s.replan_why or f"uncharged stop at {node}"

    async def _wait_until(self, t_end: float, node: str) -> None:
        """Wait on the vehicle clock until mission time ``t_end``."""
        while self.now() < t_end:
            tel = self._tel()
            self._note(tel)
            await self._pause(self.options.tick_s)

    async def _recover(self, node: str, why: str) -> None:
        """Land at ``node``, charge full where possible, and replan from the ground there;
        the mission ends (``MissionEnds``) when no plan exists even then."""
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
            raise MissionEnds(f"landed at {node}, no feasible plan on: {why}", "battery", node)
        await self._takeoff(node)
