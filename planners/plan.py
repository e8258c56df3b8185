"""Requests and plans (docs/plans.md): the plain data every back-end returns."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


class RequestError(ValueError):
    """A request is malformed or names an unknown node; the message names the field."""


@dataclass(frozen=True, slots=True)
class Request:
    """A delivery request: fly ``source`` to ``destination``, earliest arrival first."""

    source: str
    destination: str
    payload_kg: float = 0.0
    soc: float = 1.0
    depart_s: float = 0.0
    deadline_s: float | None = None

    def __post_init__(self) -> None:
        if self.payload_kg < 0:
            msg = f"request field 'payload_kg' must be >= 0, got {self.payload_kg}"
            raise RequestError(msg)
        if not 0.0 <= self.soc <= 1.0:
            msg = f"request field 'soc' must be in [0, 1], got {self.soc}"
            raise RequestError(msg)
        if self.deadline_s is not None and self.deadline_s < self.depart_s:
            msg = f"request field 'deadline_s' ({self.deadline_s}) is before 'depart_s'"
            raise RequestError(msg)

    @classmethod
    def from_json(cls, raw: dict[str, Any], *, where: str = "request") -> Request:
        """Parse a request object, naming the culprit field on error."""
        known = {"source", "destination", "payload_kg", "soc", "depart_s", "deadline_s"}
        if not isinstance(raw, dict):
            msg = f"{where}: a request must be a JSON object"
            raise RequestError(msg)
        extra = sorted(set(raw) - known)
        if extra:
            msg = f"{where}: unknown request field {extra[0]!r}"
            raise RequestError(msg)
        for key in ("source", "destination"):
            if not isinstance(raw.get(key), str) or not raw[key]:
                msg = f"{where}: request field {key!r} must be a node id string"
                raise RequestError(msg)
        nums: dict[str, float | None] = {}
        for key in ("payload_kg", "soc", "depart_s", "deadline_s"):
            v = raw.get(key)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, int | float):
                msg = f"{where}: request field {key!r} must be a number, got {v!r}"
                raise RequestError(msg)
            nums[key] = float(v)
        try:
            return cls(source=raw["source"], destination=raw["destination"], **nums)  # type: ignore[arg-type]
        except RequestError as exc:
            msg = f"{where}: {exc}"
            raise RequestError(msg) from exc


@dataclass(frozen=True, slots=True)
class Stop:
    """An intermediate landing: touchdown, wait, charge, lift-off (docs/plans.md)."""

    node: str
    arrive_s: float
    soc_arrive: float
    wait_s: float
    charge_s: float
    depart_s: float
    soc_depart: float

    def to_json(self) -> dict[str, Any]:
        """The stop object of the plan JSON."""
        return {
            "node": self.node, "arrive_s": self.arrive_s, "soc_arrive": self.soc_arrive,
            "wait_s": self.wait_s, "charge_s": self.charge_s, "depart_s": self.depart_s,
            "soc_depart": self.soc_depart,
        }


@dataclass(frozen=True, slots=True)
class Plan:
    """A feasible plan: every node flown over, and the stops where the drone lands."""

    planner: str
    source: str
    destination: str
    depart_s: float
    arrive_s: float
    flight_s: float
    charge_s: float
    wait_s: float
    path: tuple[str, ...]
    stops: tuple[Stop, ...] = ()
    solve_ms: float = 0.0
    soc_arrive: float | None = None  # SoC when the last hop ends at the destination
    # How a heuristic back-end found this plan when its first stage could not: None (it did),
    # "widened" (more candidate paths) or "exact" (the exact search, as the last resort).
    fallback: str | None = None
    feasible: bool = field(default=True, init=False)

    def to_json(self) -> dict[str, Any]:
        """The plan JSON of docs/plans.md."""
        out: dict[str, Any] = {
            "planner": self.planner, "feasible": True, "source": self.source,
            "destination": self.destination, "depart_s": self.depart_s,
            "arrive_s": self.arrive_s, "flight_s": self.flight_s, "charge_s": self.charge_s,
            "wait_s": self.wait_s, "path": list(self.path),
            "stops": [s.to_json() for s in self.stops], "solve_ms": self.solve_ms,
        }
        if self.soc_arrive is not None:
            out["soc_arrive"] = self.soc_arrive
        if self.fallback is not None:
            out["fallback"] = self.fallback
        return out


@dataclass(frozen=True, slots=True)
class Infeasible:
    """No plan exists; ``reason`` says what a person can change."""

    planner: str
    reason: str
    source: str = ""
    destination: str = ""
    solve_ms: float = 0.0
    feasible: bool = field(default=False, init=False)

    def to_json(self) -> dict[str, Any]:
        """The infeasible object of docs/plans.md."""
        return {
            "planner": self.planner, "feasible": False, "reason": self.reason,
            "source": self.source, "destination": self.destination, "solve_ms": self.solve_ms,
        }


PlanResult = Plan | Infeasible
