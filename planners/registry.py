"""The planner back-ends, registered by name so the CLI, ``compare`` and the TUI can list them.

A back-end is a factory ``(graph, profile) -> Planner``: it may precompute per network and
profile (heuristics, compiled optimisation problems) and then answer many requests.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from planners.energy import DroneProfile
from planners.plan import PlanResult, Request


class Planner(Protocol):
    """Plans requests on the network and profile it was made for."""

    name: str

    def plan(self, request: Request) -> PlanResult:
        """The fastest plan it finds for ``request``, or an ``Infeasible`` with a reason."""
        ...


@runtime_checkable
class Prepares(Protocol):
    """A back-end with work of its own to do once per network before its first plan (a
    ground station does it when it loads the map, off its screen's thread)."""

    def prepare(self) -> None:
        """Do it now (a plan would do it on first need)."""


Factory = Callable[[Any, DroneProfile], Planner]


@dataclass(frozen=True, slots=True)
class Backend:
    """A registered back-end: its name, a one-line description and its factory."""

    name: str
    summary: str
    factory: Factory


_BACKENDS: dict[str, Backend] = {}
# Modules that register back-ends when imported; imported on first lookup, not at start-up.
_MODULES = ("planners.paper", "planners.exact", "planners.mixed", "planners.milp")
_loaded = False


def register(name: str, summary: str) -> Callable[[Factory], Factory]:
    """Decorator: register ``factory`` under ``name``."""

    def deco(factory: Factory) -> Factory:
        _BACKENDS[name] = Backend(name=name, summary=summary, factory=factory)
        return factory

    return deco


def _load() -> None:
    global _loaded
    if not _loaded:
        for mod in _MODULES:
            importlib.import_module(mod)
        _loaded = True


def backends() -> list[Backend]:
    """Every registered back-end, in registration order."""
    _load()
    return list(_BACKENDS.values())


def default_planner() -> str:
    """The back-end used when none is named: ``mixed`` when registered, else ``exact``."""
    _load()
    return "mixed" if "mixed" in _BACKENDS else "exact"


def make_planner(name: str, graph: Any, profile: DroneProfile) -> Planner:
    """A planner of back-end ``name`` for ``graph`` and ``profile``."""
    _load()
    if name not in _BACKENDS:
        msg = f"unknown planner {name!r}; available: {', '.join(_BACKENDS)}"
        raise KeyError(msg)
    return _BACKENDS[name].factory(graph, profile)
