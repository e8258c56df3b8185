"""Pad dispatch for the ground station: a dispatcher marks pads busy, or free again.

``pad busy NODE [SECONDS]`` and ``pad free NODE`` (the command bar) change the skyway network:
with a mission flying, the runner's (``mark_busy``, ``update_graph``; it replans at the next
node if a stop ahead conflicts); otherwise the app's, and the plan shown is planned again.
Never an edit in place: planners cache tables per graph. Pads marked busy in flight stay busy
on the app's network after the mission, for what is left of their window.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from typing import Any

from textual.widgets import Input

from gcs.tui.base import GroundStation
from gcs.tui.commandbar import PadCommand
from gcs.tui.mapview import MapView
from gcs.tui.plantable import clock
from maps import Pad
from planners import Plan


def with_busy(graph: Any, node: str, window: tuple[float, float]) -> Any:
    """A copy of ``graph`` on which ``node``'s pad is also busy during ``window``.

    Always a new graph object, never an edit in place: planners cache tables per graph."""
    out = graph.copy()
    pad: Pad = out.nodes[node].get("pad") or Pad()
    out.nodes[node]["pad"] = dataclasses.replace(pad, busy=(*pad.busy, window))
    return out


def without_busy(graph: Any, node: str) -> Any:
    """A copy of ``graph`` on which ``node``'s pad has no busy window (a new graph object)."""
    out = graph.copy()
    pad: Pad = out.nodes[node].get("pad") or Pad()
    out.nodes[node]["pad"] = dataclasses.replace(pad, busy=())
    return out


def busy_windows(graph: Any, node: str) -> tuple[tuple[float, float], ...]:
    """``node``'s busy windows on ``graph``."""
    pad: Pad = graph.nodes[node].get("pad") or Pad()
    return tuple(pad.busy)


def busy_at(graph: Any, nodes: Iterable[str], t: float) -> tuple[str, ...]:
    """The ``nodes`` whose pad is busy at time ``t`` (sorted)."""
    return tuple(sorted(n for n in nodes if n in graph
                        and any(b0 <= t < b1 for b0, b1 in busy_windows(graph, n))))


def stops_meeting(plan: Plan, node: str, window: tuple[float, float], *, after: float) -> bool:
    """Whether ``plan`` lands on ``node`` during ``window``, at a stop not left before ``after``."""
    t0, t1 = window
    return any(st.node == node and st.depart_s >= after and st.arrive_s < t1
               and t0 < st.depart_s for st in plan.stops)


class PadDispatch:
    """The dispatcher's pad marks for ``app``: what is busy, and until when."""

    def __init__(self, app: GroundStation) -> None:
        self.app = app
        self.marked: set[str] = set()  # pads the dispatcher marked busy (shown on the map)
        self.flight_marks: dict[str, float] = {}  # marked mid-flight: node -> end, mission time

    def idle_now(self) -> float:
        """Plan time "now" with no mission flying: the form's departure (0 if unreadable)."""
        try:
            value = float(self.app.query_one("#depart", Input).value)
        except ValueError:
            return 0.0
        return value if value >= 0.0 else 0.0

    def run(self, command: PadCommand) -> None:
        """Mark a pad busy for a while, or free it again.

        With a mission flying the runner gets the change (``mark_busy`` with mission time
        now..now+S, or ``update_graph`` with a copy whose pad has no busy window) and replans
        at the next node if a stop ahead conflicts. Otherwise the app's network changes, its
        planners are dropped, and the plan shown is planned again. Never an edit in place."""
        node = command.node
        if node not in self.app.graph:
            self.app.log_event(f"{command.text}: no node {node!r} on this map", level="error")
            return
        if command.action == "busy":
            self.busy(node, command.seconds)
        else:
            self.free(node)
        self.sync()

    def busy(self, node: str, seconds: float) -> None:
        runner = self.app.runner
        self.marked.add(node)
        if runner is not None:
            t0 = runner.now()
            window = (t0, t0 + seconds)
            hit = stops_meeting(runner.plan, node, window, after=t0)
            self.app.in_flight(runner.mark_busy, node, window, done=self.sync)
            self.flight_marks[node] = max(window[1], self.flight_marks.get(node, window[1]))
            what = ("replanning at the next node" if hit
                    else "the mission's plan does not land there")
            self.app.log_event(f"pad {node} busy for {seconds:g} s: {what}", time_s=t0,
                           level="warn" if hit else "info")
            return
        t0 = self.idle_now()
        window = (t0, t0 + seconds)
        self.app.set_graph(with_busy(self.app.graph, node, window))
        plan = self.app.plan
        if plan is not None and stops_meeting(plan, node, window, after=plan.depart_s):
            self.app.log_event(f"pad {node} busy for {seconds:g} s: the plan shown lands there; "
                           "planning again", time_s=t0, level="warn")
            self.app.replan_shown()
        else:
            self.app.log_event(f"pad {node} busy for {seconds:g} s "
                           f"({clock(window[0])}–{clock(window[1])}): the next plan avoids it",
                           time_s=t0)

    def free(self, node: str) -> None:
        runner = self.app.runner
        self.marked.discard(node)
        self.flight_marks.pop(node, None)
        was_busy = bool(busy_windows(self.app.graph, node))
        if was_busy:
            self.app.set_graph(without_busy(self.app.graph, node))
        if runner is not None:
            if busy_windows(runner.graph, node):
                self.app.in_flight(lambda: runner.update_graph(without_busy(runner.graph, node),
                                                               why=f"pad {node} freed"),
                                   done=self.sync)
                self.app.log_event(f"pad {node} free: the mission may land there when it replans",
                               time_s=runner.now(), level="good")
            else:
                self.app.log_event(f"pad {node} was not busy", time_s=runner.now())
            return
        if not was_busy:
            self.app.log_event(f"pad {node} was not busy")
            return
        if self.app.plan is not None:
            self.app.log_event(f"pad {node} free: planning the delivery shown again", level="good")
            self.app.replan_shown()
        else:
            self.app.log_event(f"pad {node} free: the next plan may land there", level="good")

    def carry_marks(self, end_t: float) -> None:
        """After a mission: pads marked busy in flight stay busy, on the app's network, for
        what is left of their window (mission time ``end_t`` becomes the form's departure)."""
        marks, self.flight_marks = self.flight_marks, {}
        t0 = self.idle_now()
        for node, t1 in sorted(marks.items()):
            left = t1 - end_t
            if left > 0 and node in self.app.graph:
                self.app.set_graph(with_busy(self.app.graph, node, (t0, t0 + left)))
                self.app.log_event(f"pad {node} stays busy for {left:.0f} s for the next plan",
                               time_s=end_t)
        self.sync()

    def sync(self) -> None:
        """Show the dispatcher's busy pads that are busy now (mission time when flying)."""
        views = self.app.query(MapView)  # none while the app starts or shuts down
        if not views:
            return
        view = views.first()
        if not self.marked:
            view.busy = ()
            return
        runner = self.app.runner
        graph, t = (runner.graph, runner.now()) if runner is not None else (
            self.app.graph, self.idle_now())
        view.busy = busy_at(graph, self.marked, t)
