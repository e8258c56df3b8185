"""A fleet flying beside a user interface: its own thread, its own simulated clock, snapshots.

``FleetSession`` flies a fleet plan of ``sim`` drones with ``gcs.fleet_run.fly_fleet`` on a
``gcs.simtime.VirtualTimeLoop`` in a thread of its own, paced at the interface's speedup. The
flight is then the same step by step however loaded the machine is, and the interface's own
loop is never held up by it (nor it by the interface). The interface talks to it only
through thread-safe calls: ``request`` asks the fleet's loop for a fresh ``FleetSnapshot``
(plain frozen data, handed over under a lock; ``snapshot`` returns the latest), ``add_order``
hands an order in (planned in there by ``gcs.fleet_orders.LiveOrders``), ``set_speedup``
changes the pace and ``stop`` ends the run.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.fleet_orders import Line, LiveOrders
from links.vehicle import LandedState, Telemetry
from planners.fleet_model import Drone, FleetPlan, Order
from planners.reservations import FOREVER


@dataclass(frozen=True, slots=True)
class FleetSetup:
    """A fleet to fly in the ground station: its drones (as flown and as planned, with the
    runner's margin), the plan of its first orders, and the orders themselves."""

    drones: tuple[Drone, ...]
    planning: tuple[Drone, ...]
    plan: FleetPlan
    orders: tuple[Order, ...] = ()
    planner: str = "mixed"
    name: str = "fleet"


@dataclass(frozen=True, slots=True)
class DroneRow:
    """One drone in a snapshot."""

    id: str
    state: str  # standing, charging, flying, stop, idle, aborted
    order: str  # the order it flies (or flies next); "" for none
    soc: float | None
    eta_s: float | None  # touchdown of the leg it flies, or of its next one
    where: str  # "A → H" in the air, "at A" on a pad
    telemetry: Telemetry | None
    path: tuple[str, ...] = ()  # the leg it flies (or flies next)
    stops: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class OrderRow:
    """One order in a snapshot."""

    id: str
    source: str
    destination: str
    drone: str
    state: str  # assigned, to pickup, loaded, delivered, rejected, failed
    eta_s: float | None  # booked touchdown at the destination, or the flown one
    reason: str = ""
    typed: bool = False


@dataclass(frozen=True, slots=True)
class Booking:
    """A drone on a pad over [t0, t1): as flown (``flown``) or as booked ahead."""

    drone: str
    t0: float
    t1: float | None  # None: for good
    flown: bool


@dataclass(frozen=True)
class FleetSnapshot:
    """The fleet at fleet time ``t``."""

    t: float
    drones: tuple[DroneRow, ...]
    orders: tuple[OrderRow, ...]
    pads: dict[str, tuple[Booking, ...]]  # pads any drone lands on besides standing at start
    slots: dict[str, int]
    events: dict[str, tuple[Line, ...]]
    fleet_lines: tuple[Line, ...]
    conflicts: int
    speedup: float | None
    error: str = ""
    ended: bool = False
    flown: tuple[tuple[str, str, float, float | None], ...] = field(default=())
    """Every landed interval as flown so far: (pad, drone, t0, t1 or None)."""


class FleetSession:
    """Fly ``setup`` on its own thread and loop (see the module docstring)."""

    def __init__(self, graph: Any, setup: FleetSetup, *, speedup: float | None,
                 flights: Path | None = None, fleet_log: Path | None = None) -> None:
        self.graph = graph
        self.setup = setup
        self.speedup = speedup
        self.flights = flights
        self.fleet_log = fleet_log
        self.live = LiveOrders(graph, setup.planning, setup.plan, setup.orders, setup.planner)
        self._lock = threading.Lock()
        self._snap: FleetSnapshot | None = None
        self._loop: Any = None
        self._task: asyncio.Task[Any] | None = None
        self._thread: threading.Thread | None = None
        self._started = threading.Event()
        self._error = ""
        self._ended = False
        self.slots = {str(v): d["pad"].slots for v, d in graph.nodes(data=True) if d.get("pad")}

    # -- from the interface's thread ------------------------------------------------------
    def start(self) -> None:
        """Start flying on a thread of its own."""
        self._thread = threading.Thread(target=self._main, name="skyway-fleet", daemon=True)
        self._thread.start()
        self._started.wait(10.0)

    def snapshot(self) -> FleetSnapshot | None:
        """The latest snapshot (None before the first)."""
        with self._lock:
            return self._snap

    def request(self) -> None:
        """Ask for a fresh snapshot (made on the fleet's loop, between its steps)."""
        self._call(self._capture)

    def add_order(self, order: Order) -> None:
        """Hand ``order`` to the fleet: planned in there; the outcome shows in the snapshot."""
        def add() -> None:
            self.live.add(order)
            self._capture()

        self._call(add)

    def set_speedup(self, speedup: float | None) -> None:
        """Pace the fleet at ``speedup`` times real time (None: as fast as the CPU goes)."""
        self.speedup = speedup
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.set_speedup(speedup)

    def stop(self, timeout_s: float = 5.0) -> None:
        """End the run (its vehicles closed, the fleet log written) and wait for the thread."""
        task = self._task
        if task is not None:
            self._call(task.cancel)
        if self._thread is not None:
            self._thread.join(timeout_s)

    def _call(self, fn: Any) -> None:
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):  # closed meanwhile
            loop.call_soon_threadsafe(fn)

    # -- on the fleet's thread -------------------------------------------------------------
    def _main(self) -> None:
        from gcs.fleet_run import fly_fleet, open_vehicles
        from gcs.flightlog import FlightLog
        from gcs.simtime import VirtualTimeLoop

        loop = VirtualTimeLoop(self.speedup)
        asyncio.set_event_loop(loop)
        log = FlightLog(self.fleet_log) if self.fleet_log is not None else None
        try:
            vehicles = open_vehicles(self.graph, list(self.setup.drones))
            coro = fly_fleet(self.graph, list(self.setup.drones), self.setup.plan, vehicles,
                             planner=self.setup.planner, flights=self.flights,
                             fleet_log=log, live=self.live)
            self._task = loop.create_task(coro)
            self._loop = loop
            self._started.set()
            with contextlib.suppress(asyncio.CancelledError):
                loop.run_until_complete(self._task)
            if log is not None and self._task.cancelled():
                log.write(self._summary())
        except Exception as exc:  # shown in the interface, not lost in a thread
            self._error = f"{type(exc).__name__}: {exc}"
        finally:
            self._started.set()
            self._ended = True
            with contextlib.suppress(Exception):
                self._capture()
            with contextlib.suppress(Exception):
                rest = asyncio.all_tasks(loop)
                for t in rest:
                    t.cancel()
                loop.run_until_complete(asyncio.gather(*rest, return_exceptions=True))
            if log is not None:
                log.close()
            loop.close()

    def _summary(self) -> dict[str, Any]:
        """The fleet log's last record when the ground station ends the run: every order's
        state and the reservation conflicts as flown (``fly_fleet`` writes its own summary
        only when every drone has ended)."""
        ctx = self.live.ctx
        states = {oid: o.state for oid, o in self.live.orders.items()}
        conflicts = ctx.flown.conflicts(self.slots) if ctx is not None else []
        return {"kind": "summary", "ended": "the ground station closed",
                "t": round(ctx.now(), 3) if ctx is not None else 0.0,
                "orders": len(states),
                "delivered": sum(v == "delivered" for v in states.values()),
                "undelivered": sorted(k for k, v in states.items()
                                      if v not in ("delivered", "rejected")),
                "rejected": sorted(k for k, v in states.items() if v == "rejected"),
                "conflicts": len(conflicts), "conflict_list": conflicts[:20]}

    def _capture(self) -> None:
        """Build a snapshot of the fleet now (on its loop) and hand it over."""
        live = self.live
        ctx = live.ctx
        if ctx is None:
            return
        now = ctx.now()
        drones = tuple(self._drone_row(did, now) for did in live.drones)
        orders = tuple(self._order_row(o) for o in live.orders.values())
        flown = tuple((iv.pad, iv.drone, iv.t0, iv.t1) for iv in ctx.flown.intervals)
        opened = tuple((iv.pad, iv.drone, iv.t0, None) for iv in ctx.flown.landed_now())
        snap = FleetSnapshot(
            t=now, drones=drones, orders=orders, pads=self._pads(flown + opened),
            slots=self.slots, events={d: tuple(v) for d, v in live.events.items()},
            fleet_lines=tuple(live.fleet_lines), conflicts=len(ctx.flown.conflicts(self.slots)),
            speedup=self.speedup, error=self._error, ended=self._ended, flown=flown + opened)
        with self._lock:
            self._snap = snap

    def _drone_row(self, did: str, now: float) -> DroneRow:
        live, ctx = self.live, self.live.ctx
        tel = getattr(live.vehicles.get(did), "telemetry", None)
        legs = live.legs[did]
        done = live.done[did]
        flying = did in ctx.runners
        k = ctx.leg_of.get(did, done) if flying else done
        oid, leg = legs[k] if k < len(legs) else (None, None)
        b = ctx.book.drones.get(did)
        eta = b.stays[k + 1].t0 if b is not None and leg is not None else None
        on_ground = tel is not None and tel.landed == LandedState.ON_GROUND
        pad = b.stays[min(k, len(b.stays) - 1)].pad if b is not None else ""
        if did in live.ended:
            state, where = "aborted", f"at {pad}"
        elif flying:
            state = "stop" if on_ground else "flying"
            where = f"{leg.source} → {leg.destination}" if leg is not None else ""
        elif leg is not None:
            charging = tel is not None and tel.soc < 0.999 and self._charger(pad)
            state, where = ("charging" if charging else "standing"), f"at {pad}"
        else:
            state, where = "idle", f"at {pad}"
        path = tuple(leg.plan.path) if leg is not None else ()
        stops = tuple(s.node for s in leg.plan.stops) if leg is not None else ()
        return DroneRow(id=did, state=state, order=oid or "", soc=tel.soc if tel else None,
                        eta_s=eta, where=where, telemetry=tel, path=path, stops=stops)

    def _charger(self, pad: str) -> bool:
        p = self.graph.nodes[pad].get("pad") if pad in self.graph else None
        return bool(p is not None and p.charger)

    def _order_row(self, o: Any) -> OrderRow:
        eta = o.touchdown_s
        if eta is None and o.drone and o.state not in ("rejected", "failed"):
            eta = self._booked_touchdown(o.drone, o.order)
        return OrderRow(id=o.order.id, source=o.order.source, destination=o.order.destination,
                        drone=o.drone, state=o.state, eta_s=eta, reason=o.reason,
                        typed=o.typed)

    def _booked_touchdown(self, did: str, order: Order) -> float | None:
        legs = self.live.legs.get(did, [])
        b = self.live.ctx.book.drones.get(did)
        ks = [k for k, (oid, g) in enumerate(legs)
              if oid == order.id and g.destination == order.destination]
        if not ks or b is None or ks[-1] + 1 >= len(b.stays):
            return None
        return float(b.stays[ks[-1] + 1].t0)

    def _pads(self, flown: Sequence[tuple[str, str, float, float | None]]
              ) -> dict[str, tuple[Booking, ...]]:
        """Per pad: the landed intervals as flown, then the bookings still ahead. A pad only a
        drone's start stay touches is left out (no strip for it)."""
        ctx = self.live.ctx
        now = ctx.now()
        out: dict[str, list[Booking]] = {}
        for pad, did, t0, t1 in flown:
            out.setdefault(pad, []).append(Booking(did, t0, t1, True))
        for e in ctx.book.book.entries():
            if e.t1 > now:  # ahead of now: from now on
                out.setdefault(e.pad, []).append(
                    Booking(e.drone, max(e.t0, now), None if e.t1 >= FOREVER else e.t1, False))
        starts = {(d.start, d.id): d.ready_s for d in self.setup.drones}

        def start_stay(pad: str, b: Booking) -> bool:
            t = starts.get((pad, b.drone))
            return t is not None and abs(b.t0 - t) < 1e-6

        busy = {}
        for pad, bs in out.items():
            if not all(start_stay(pad, b) for b in bs):
                busy[pad] = tuple(sorted(bs, key=lambda b: (b.t0, b.drone)))
        return dict(sorted(busy.items()))
