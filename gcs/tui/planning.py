"""The ground station's planners: one per back-end and payload on the network it plans on.

A planner may precompute per network (tables, compiled problems), so each is made once and
kept until the network changes (a pad marked busy or free makes a new one). Plans run in
thread workers, so the cache is locked. ``prepare`` does a back-end's once-per-network work
(``planners.Prepares``) ahead of the first plan: the app runs it in a worker as the map loads.
"""

from __future__ import annotations

import threading
from typing import Any

from gcs.runner import RunnerOptions, planning_profile
from planners import DroneProfile, Planner, Prepares, make_planner


class PlannerCache:
    """Planners of one drone per (back-end, payload), on the network last asked for."""

    def __init__(self, profile: DroneProfile) -> None:
        self.profile = profile
        self._graph: Any = None
        self._made: dict[tuple[str, float], Planner] = {}
        self._lock = threading.Lock()

    def get(self, graph: Any, name: str, payload_kg: float = 0.0) -> Planner:
        """The planner of back-end ``name`` on ``graph`` for ``payload_kg`` (KeyError: no such
        back-end). It plans with the reserve raised by the runner's margin for that payload,
        as ``skyway fly`` does, so that the flown SoC stays above the reserve."""
        with self._lock:
            if graph is not self._graph:  # a new network: the old one's planners are stale
                self._graph, self._made = graph, {}
            key = (name, payload_kg)
            if key not in self._made:
                profile = planning_profile(self.profile, RunnerOptions().reserve_margin,
                                           payload_kg=payload_kg)
                self._made[key] = make_planner(name, graph, profile)
            return self._made[key]

    def prepare(self, graph: Any, name: str) -> None:
        """Do back-end ``name``'s once-per-network work on ``graph`` now, if it has any (off
        the screen's thread: it may take seconds on a large city)."""
        planner = self.get(graph, name)
        if isinstance(planner, Prepares):
            planner.prepare()


__all__ = ["PlannerCache"]
