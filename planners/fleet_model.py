"""Fleet data (docs/fleet.md): drones, orders, legs, assignments, reservations, the fleet plan.

Also the two readers: a fleet file (JSON or TOML; a bad file is a ``FleetError`` naming the
drone and field) and an order stream (JSON Lines; a bad line is not an error but a
``Rejection`` with its line number, so that one typo does not stop the stream).
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Callable, Container, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from planners.energy import DroneProfile, ProfileError, load_profile, profile_from_dict
from planners.plan import Plan


class FleetError(ValueError):
    """A fleet file is invalid; the message names the file, the drone and the field."""


@dataclass(frozen=True, slots=True)
class Drone:
    """One drone of the fleet: its profile, vehicle URL, start pad, SoC and ready time."""

    id: str
    profile: DroneProfile
    start: str
    vehicle: str = "sim"
    soc: float = 1.0
    ready_s: float = 0.0


@dataclass(frozen=True, slots=True)
class Order:
    """A parcel to carry from ``source`` to ``destination``, lifted off no earlier than
    ``ready_s`` and touched down no later than ``deadline_s``."""

    id: str
    source: str
    destination: str
    payload_kg: float = 0.0
    ready_s: float = 0.0
    deadline_s: float | None = None
    line: int = 0  # line number in the order stream (1-based)


@dataclass(frozen=True, slots=True)
class Rejection:
    """An order (or an order line) that is not planned, and why."""

    order: str | None
    reason: str
    line: int | None = None

    def to_json(self) -> dict[str, Any]:
        """``{"order", "reason"}``, with ``line`` for a line that has no usable id."""
        out: dict[str, Any] = {"order": self.order, "reason": self.reason}
        if self.order is None and self.line is not None:
            out["line"] = self.line
        return out


@dataclass(frozen=True, slots=True)
class Leg:
    """One flight of a drone: a single-delivery plan with the request fields it was made for."""

    plan: Plan
    soc: float
    payload_kg: float
    stop_s: float  # the landing cost at the leg's end (the drone's profile)
    stop_soc: float

    @property
    def source(self) -> str:
        return self.plan.source

    @property
    def destination(self) -> str:
        return self.plan.destination

    @property
    def depart_s(self) -> float:
        return self.plan.depart_s

    @property
    def touchdown_s(self) -> float:
        """Touchdown at the leg's end: the last hop's end plus the landing."""
        return self.plan.arrive_s + self.stop_s

    @property
    def soc_landed(self) -> float:
        """SoC at that touchdown: the last hop's end SoC less the landing."""
        assert self.plan.soc_arrive is not None  # every plan built here carries it
        return self.plan.soc_arrive - self.stop_soc

    def to_json(self) -> dict[str, Any]:
        """The plan JSON (docs/plans.md) with ``soc`` and ``payload_kg`` of its request."""
        out = self.plan.to_json()
        out["soc"] = self.soc
        out["payload_kg"] = self.payload_kg
        return out


@dataclass(frozen=True, slots=True)
class Assignment:
    """An order given to a drone with the legs that serve it (``order`` None: a move)."""

    order: str | None
    drone: str
    legs: tuple[Leg, ...]

    def to_json(self) -> dict[str, Any]:
        return {"order": self.order, "drone": self.drone, "legs": [g.to_json() for g in self.legs]}


@dataclass(frozen=True, slots=True)
class Reservation:
    """A drone landed on a pad during the half-open interval [t0, t1)."""

    pad: str
    drone: str
    t0: float
    t1: float

    def to_json(self) -> dict[str, Any]:
        return {"pad": self.pad, "drone": self.drone, "t0": self.t0, "t1": self.t1}


@dataclass(frozen=True, slots=True)
class FleetPlan:
    """What a fleet strategy returns: assignments, rejections, reservations and metrics."""

    strategy: str
    assignments: tuple[Assignment, ...]
    rejected: tuple[Rejection, ...]
    reservations: tuple[Reservation, ...]
    orders: int  # every order line, planned or not
    delivery_s: dict[str, float] = field(default_factory=dict)  # order id -> touchdown - ready
    makespan_s: float = 0.0
    plan_ms: float = 0.0  # wall time of the strategy, not part of the JSON

    @property
    def delivered(self) -> int:
        return len(self.delivery_s)

    @property
    def mean_delivery_s(self) -> float | None:
        vals = list(self.delivery_s.values())
        return sum(vals) / len(vals) if vals else None

    def to_json(self) -> dict[str, Any]:
        """The fleet plan JSON of docs/fleet.md."""
        return {
            "assignments": [a.to_json() for a in self.assignments],
            "rejected": [r.to_json() for r in self.rejected],
            "reservations": [r.to_json() for r in self.reservations],
            "metrics": {"orders": self.orders, "delivered": self.delivered,
                        "mean_delivery_s": self.mean_delivery_s or 0.0,  # 0 when none is
                        "makespan_s": self.makespan_s},
        }


# -- fleet file ------------------------------------------------------------------------------
_DRONE_KEYS = {"id", "drone", "vehicle", "start", "soc", "ready_s"}


def _number(v: object) -> float | None:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        return None
    return float(v)


def read_fleet(path: str | Path, nodes: Container[str], default: DroneProfile) -> list[Drone]:
    """The drones of the fleet file at ``path`` (JSON, or TOML by its suffix)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        msg = f"--fleet {p}: cannot read ({exc.strerror})"
        raise FleetError(msg) from exc
    try:
        raw = tomllib.loads(text) if p.suffix.lower() == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        kind = "TOML" if p.suffix.lower() == ".toml" else "JSON"
        msg = f"{p}: not a valid {kind} fleet file ({exc})"
        raise FleetError(msg) from exc
    return parse_fleet(raw, nodes, default, source=str(p))


def parse_fleet(
    raw: object, nodes: Container[str], default: DroneProfile, *, source: str = "fleet",
    profile_dir: Path | None = None,
) -> list[Drone]:
    """Validate a fleet object ``{"drones": [...]}``; errors name ``source``, drone and field."""
    if not isinstance(raw, dict) or not isinstance(raw.get("drones"), list):
        msg = f"{source}: a fleet file needs a 'drones' list"
        raise FleetError(msg)
    extra = sorted(set(raw) - {"drones"})
    if extra:
        msg = f"{source}: unknown fleet field {extra[0]!r}"
        raise FleetError(msg)
    if not raw["drones"]:
        msg = f"{source}: 'drones' is empty"
        raise FleetError(msg)
    out: list[Drone] = []
    seen: set[str] = set()
    base = profile_dir or Path(source).parent
    for k, d in enumerate(raw["drones"]):
        where = f"{source}: drones[{k}]"
        if not isinstance(d, dict):
            msg = f"{where}: a drone must be an object"
            raise FleetError(msg)
        unknown = sorted(set(d) - _DRONE_KEYS)
        if unknown:
            msg = f"{where}: unknown field {unknown[0]!r}"
            raise FleetError(msg)
        did = d.get("id")
        if not isinstance(did, str) or not did:
            msg = f"{where}: field 'id' must be a non-empty string"
            raise FleetError(msg)
        where = f"{source}: drone {did!r}"
        if did in seen:
            msg = f"{where}: duplicate drone id"
            raise FleetError(msg)
        seen.add(did)
        start = d.get("start")
        if not isinstance(start, str) or start not in nodes:
            msg = f"{where}: field 'start' must be a node of the map, got {start!r}"
            raise FleetError(msg)
        vehicle = d.get("vehicle", "sim")
        if not isinstance(vehicle, str) or not vehicle:
            msg = f"{where}: field 'vehicle' must be a vehicle URL string"
            raise FleetError(msg)
        soc = _number(d.get("soc", 1.0))
        if soc is None or not 0.0 <= soc <= 1.0:
            msg = f"{where}: field 'soc' must be a number in [0, 1], got {d.get('soc')!r}"
            raise FleetError(msg)
        ready = _number(d.get("ready_s", 0.0))
        if ready is None or ready < 0:
            msg = f"{where}: field 'ready_s' must be a number >= 0, got {d.get('ready_s')!r}"
            raise FleetError(msg)
        out.append(Drone(id=did, profile=_profile(d.get("drone"), default, where, base),
                         start=start, vehicle=vehicle, soc=soc, ready_s=ready))
    return out


def _profile(spec: object, default: DroneProfile, where: str, base: Path) -> DroneProfile:
    try:
        if spec is None:
            return default
        if isinstance(spec, str):
            path = Path(spec)
            if path.suffix and not path.is_absolute() and not path.exists():
                path = base / path
            return load_profile(spec if not path.suffix else path)
        if isinstance(spec, dict):
            return profile_from_dict(spec, source=f"{where} field 'drone'")
    except ProfileError as exc:
        msg = f"{where}: field 'drone': {exc}"
        raise FleetError(msg) from exc
    msg = f"{where}: field 'drone' must be a profile name, a file or an object of fields"
    raise FleetError(msg)


# -- order stream ----------------------------------------------------------------------------
_ORDER_KEYS = {"id", "source", "destination", "payload_kg", "ready_s", "deadline_s"}


def parse_orders(
    lines: Iterable[str], nodes: Container[str],
) -> tuple[list[Order], list[Rejection], int]:
    """The orders of a JSON Lines stream, the lines rejected, and the number of order lines.

    A blank line is not an order line. Each rejection carries its line number; the order id
    when the line has a usable one.
    """
    orders: list[Order] = []
    rejected: list[Rejection] = []
    seen: set[str] = set()
    count = 0
    for no, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        count += 1
        got = _order(line, no, nodes, seen)
        if isinstance(got, Rejection):
            rejected.append(got)
        else:
            seen.add(got.id)
            orders.append(got)
    return orders, rejected, count


def _order(line: str, no: int, nodes: Container[str], seen: set[str]) -> Order | Rejection:
    def bad(reason: str, oid: str | None = None) -> Rejection:
        return Rejection(order=oid, reason=f"line {no}: {reason}", line=no)

    try:
        raw = json.loads(line)
    except json.JSONDecodeError as exc:
        return bad(f"not a JSON object ({exc.msg})")
    if not isinstance(raw, dict):
        return bad("not a JSON object")
    oid = raw.get("id")
    if not isinstance(oid, str) or not oid:
        return bad("the order has no 'id' string")
    if oid in seen:
        return bad(f"duplicate order id {oid!r}")
    unknown = sorted(set(raw) - _ORDER_KEYS)
    if unknown:
        return bad(f"unknown order field {unknown[0]!r}", oid)
    ends: list[str] = []
    for key in ("source", "destination"):
        v = raw.get(key)
        if not isinstance(v, str) or not v:
            return bad(f"field {key!r} must be a node id string", oid)
        if v not in nodes:
            return bad(f"unknown node {v!r} ({key})", oid)
        ends.append(v)
    if ends[0] == ends[1]:
        return bad(f"source and destination are the same node {ends[0]!r}", oid)
    nums: dict[str, float] = {}
    for key, default in (("payload_kg", 0.0), ("ready_s", 0.0), ("deadline_s", None)):
        v = raw.get(key, default)
        if v is None:
            continue
        x = _number(v)
        if x is None:
            return bad(f"field {key!r} must be a number, got {v!r}", oid)
        nums[key] = x
    if nums.get("payload_kg", 0.0) < 0:
        return bad(f"field 'payload_kg' must be >= 0, got {nums['payload_kg']:g}", oid)
    if nums.get("ready_s", 0.0) < 0:
        return bad(f"field 'ready_s' must be >= 0, got {nums['ready_s']:g}", oid)
    if "deadline_s" in nums and nums["deadline_s"] < nums.get("ready_s", 0.0):
        return bad(f"deadline_s {nums['deadline_s']:g} is before ready_s "
                   f"{nums.get('ready_s', 0.0):g}", oid)
    return Order(id=oid, source=ends[0], destination=ends[1], line=no,
                 payload_kg=nums.get("payload_kg", 0.0), ready_s=nums.get("ready_s", 0.0),
                 deadline_s=nums.get("deadline_s"))


def read_lines(path: str, stdin: Callable[[], str]) -> list[str]:
    """The lines of ``path``, or of standard input for ``-`` (``stdin`` reads it)."""
    if path == "-":
        return stdin().splitlines()
    try:
        return Path(path).read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        msg = f"--orders {path}: cannot read ({exc.strerror})"
        raise FleetError(msg) from exc
