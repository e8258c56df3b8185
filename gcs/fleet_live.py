"""A fleet's reservations while it flies (docs/fleet.md, "Flying a fleet").

``LiveBook`` starts from the fleet plan: every landed interval of every drone (its start, each
stop, each pickup and drop-off until its next lift-off, its last stay for good) is an entry of
a ``planners.reservations.Book``. As the drones fly, the entries follow what is flown: a drone
that lifts off late stretches its stay and moves the legs ahead; a touchdown or a lift-off
that is later than booked moves that entry. Every change is written to the fleet log, and the
drones whose bookings now meet a full pad are named, so that they replan (wait their turn, or
plan around the pad in the air).

``Flown`` records the landed intervals as flown (from the runner's events) and checks them:
no pad ever held more drones than its slots (``conflicts``), and how far each flown touchdown
lies from the plan's.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from planners.fleet_model import FleetPlan, Leg
from planners.reservations import EPS, FOREVER, Book, Entry

TOUCH_TOL_S = 1e-6  # a lift-off and a touchdown at the same instant do not overlap


@dataclass(slots=True)
class DroneBookings:
    """One drone's entries in the live book: ``stays[k]`` is where it stands before leg
    ``k`` (``stays[0]`` its start), ``stops[k]`` the stops of leg ``k``."""

    drone: str
    stays: list[Entry]
    stops: list[list[Entry]]


@dataclass(slots=True)
class Suspended:
    """A drone's bookings from leg ``k`` on, taken out of the book (``LiveBook.suspend``)."""

    drone: str
    k: int
    stay_t1: float
    stays: list[Entry]
    stops: list[list[Entry]]
    entries: list[Entry]


class LiveBook:
    """The reservation book of a flying fleet; ``log`` receives every change as a record."""

    def __init__(self, fp: FleetPlan, slots: Mapping[str, int],
                 busy: Mapping[str, tuple[tuple[float, float], ...]],
                 starts: Mapping[str, tuple[str, float]],
                 log: Callable[[dict[str, Any]], None] | None = None) -> None:
        self.book = Book(slots=slots, busy=busy)
        self.log = log or (lambda _r: None)
        self.drones: dict[str, DroneBookings] = {}
        legs = schedules(fp)
        for did, (start, ready) in starts.items():
            mine = legs.get(did, [])
            first_off = mine[0][1].depart_s if mine else FOREVER
            stays = [self.book.add(start, did, ready, first_off)]
            stops: list[list[Entry]] = []
            for k, (_oid, leg) in enumerate(mine):
                stops.append([self.book.add(s.node, did, s.arrive_s, s.depart_s)
                              for s in leg.plan.stops])
                nxt = mine[k + 1][1].depart_s if k + 1 < len(mine) else FOREVER
                stays.append(self.book.add(leg.destination, did, leg.touchdown_s, nxt))
            self.drones[did] = DroneBookings(did, stays, stops)

    # -- moving a drone's bookings ------------------------------------------------------------
    def lift_off(self, did: str, k: int, t: float, leg: Leg, why: str) -> list[str]:
        """Drone ``did`` lifts off for leg ``k`` (already shifted to fly from ``t``): its stay
        ends at ``t`` and the leg's stops and touchdown follow ``leg``. The drones whose
        bookings now overlap a full pad are returned."""
        b = self.drones[did]
        stay = b.stays[k]
        moved = abs(stay.t1 - t) > 1e-6
        self.book.cut(stay, max(t, stay.t0))
        for e, s in zip(b.stops[k], leg.plan.stops, strict=False):
            e.t0, e.t1 = s.arrive_s, s.depart_s
        arrive = b.stays[k + 1]
        shift = leg.touchdown_s - arrive.t0
        if abs(shift) > 1e-6:
            moved = True
            arrive.t0 = leg.touchdown_s
            arrive.t1 = max(arrive.t1, arrive.t0)
        self.book.touch()
        if moved:
            self._record("moved", did, why, [stay, *b.stops[k], arrive])
        return self.clashes([stay, *b.stops[k], arrive], did)

    def replanned(self, did: str, k: int, stops: Sequence[tuple[str, float, float]],
                  touchdown: float, why: str) -> list[str]:
        """Leg ``k`` of ``did`` was replanned in flight: its remaining stops and touchdown."""
        b = self.drones[did]
        for e in list(b.stops[k]):
            if e in self.book.on(e.pad):
                self.book.remove(e)
        b.stops[k] = [self.book.add(n, did, a, d) for n, a, d in stops]
        arrive = b.stays[k + 1]
        arrive.t0 = touchdown
        arrive.t1 = max(arrive.t1, touchdown)
        self.book.touch()
        self._record("replanned", did, why, [*b.stops[k], arrive])
        return self.clashes([*b.stops[k], arrive], did)

    def touched_down(self, did: str, k: int, t: float) -> list[str]:
        """Drone ``did`` touched down at the end of leg ``k`` at ``t``."""
        arrive = self.drones[did].stays[k + 1]
        if abs(arrive.t0 - t) <= 1e-6:
            return []
        late = t - arrive.t0
        arrive.t0 = t
        arrive.t1 = max(arrive.t1, t)
        self.book.touch()
        self._record("moved", did, f"touched down {late:+.1f} s against the booking", [arrive])
        return self.clashes([arrive], did)

    def stop_reached(self, did: str, k: int, node: str, t: float) -> list[str]:
        """Drone ``did`` touched down at a stop of leg ``k`` at ``t``: that booking moves by as
        much as the touchdown is late (a stop it was not booked for is booked from ``t``)."""
        b = self.drones[did]
        e = next((x for x in b.stops[k] if x.pad == node and x in self.book.on(node)), None)
        if e is None:  # booked until it lifts off again (``lifted``): how long is not known
            e = self.book.add(node, did, t, FOREVER)
            b.stops[k].append(e)
            self._record("booked", did, f"landed on {node} off the plan", [e])
            return self.clashes([e], did)
        late = t - e.t0
        if late <= 1e-6:
            return []
        e.t0, e.t1 = t, e.t1 + late
        self.book.touch()
        self._record("moved", did, f"touched down on stop {node} {late:+.1f} s late", [e])
        return self.clashes([e], did)

    def lifted(self, did: str, k: int, node: str, t: float) -> None:
        """Drone ``did`` left ``node``, where it had landed off the plan of leg ``k``: that
        open booking ends at ``t``."""
        for e in self.drones[did].stops[k]:
            if e.pad == node and e.t1 >= FOREVER and e in self.book.on(node):
                self.book.cut(e, max(t, e.t0))
                self._record("moved", did, f"lifted off {node}", [e])

    def stays_until(self, did: str, k: int, t1: float, why: str) -> list[str]:
        """Drone ``did`` stays where it stands (before leg ``k``) at least until ``t1``."""
        stay = self.drones[did].stays[k]
        if stay.t1 >= t1 - 1e-6:
            return []
        stay.t1 = t1
        self.book.touch()
        self._record("moved", did, why, [stay])
        return self.clashes([stay], did)

    def ended(self, did: str, k: int, node: str | None, t: float, why: str) -> None:
        """Drone ``did`` ended its flying during leg ``k`` (aborted): its later bookings are
        cancelled, and it stays where it came down."""
        b = self.drones[did]
        gone = [e for e in [*(s for st in b.stops[k:] for s in st), *b.stays[k + 1:]]
                if e in self.book.on(e.pad)]
        for e in gone:
            self.book.remove(e)
        if gone:
            self._record("cancelled", did, why, gone)
        if node is not None:
            e = self.book.add(node, did, t, FOREVER)
            b.stays[k + 1:] = [e]
            self._record("booked", did, why, [e])

    def holds(self, did: str, k: int, node: str, until: float, why: str) -> list[str]:
        """Drone ``did``, in the air on leg ``k``, holds over ``node`` (a stop or its
        destination, taken now) until ``until``: that landing is booked from then."""
        b = self.drones[did]
        e = next((x for x in b.stops[k] if x.pad == node and x in self.book.on(node)), None)
        if e is None and b.stays[k + 1].pad == node:
            e = b.stays[k + 1]
        if e is None or e.t0 >= until - 1e-6:
            return []
        late = until - e.t0
        e.t0 = until
        e.t1 = max(e.t1 + (late if e is not b.stays[k + 1] else 0.0), until)
        self.book.touch()
        self._record("moved", did, why, [e])
        return self.clashes([e], did)

    def replace_leg(self, did: str, k: int, leg: Leg, why: str) -> list[str]:
        """Leg ``k`` of ``did``, not flown yet, is planned anew (``leg``): its stops and its
        touchdown follow the new plan (and the stay before it ends at its lift-off)."""
        b = self.drones[did]
        for e in list(b.stops[k]):
            if e in self.book.on(e.pad):
                self.book.remove(e)
        b.stops[k] = [self.book.add(s.node, did, s.arrive_s, s.depart_s)
                      for s in leg.plan.stops]
        b.stays[k].t1 = max(b.stays[k].t1, leg.depart_s)
        arrive = b.stays[k + 1]
        arrive.t0 = leg.touchdown_s
        arrive.t1 = max(arrive.t1, arrive.t0)
        self.book.touch()
        self._record("replanned", did, why, [b.stays[k], *b.stops[k], arrive])
        return self.clashes([*b.stops[k], arrive], did)

    def suspend(self, did: str, k: int) -> Suspended:
        """Take ``did``'s bookings from leg ``k`` on out of the book, as if it stayed where it
        stands for good (to price giving its order to another drone); ``resume`` puts them
        back, ``drop`` makes it so."""
        b = self.drones[did]
        gone = [e for e in [*(x for st in b.stops[k:] for x in st), *b.stays[k + 1:]]
                if e in self.book.on(e.pad)]
        for e in gone:
            self.book.remove(e)
        keep = Suspended(did, k, b.stays[k].t1, list(b.stays), [list(x) for x in b.stops], gone)
        self.book.cut(b.stays[k], FOREVER)
        return keep

    def resume(self, s: Suspended) -> None:
        """Undo ``suspend``: the bookings are back as they were."""
        b = self.drones[s.drone]
        for e in s.entries:
            self.book.put(e)
        b.stays, b.stops = s.stays, s.stops
        self.book.cut(b.stays[s.k], s.stay_t1)

    def drop(self, s: Suspended, why: str) -> None:
        """Make ``suspend`` final: the drone's legs from ``s.k`` on are gone (given away)."""
        b = self.drones[s.drone]
        b.stays = b.stays[:s.k + 1]
        b.stops = b.stops[:s.k]
        if s.entries:
            self._record("cancelled", s.drone, why, s.entries)
        self._record("moved", s.drone, why, [b.stays[s.k]])

    def extend(self, did: str, legs: Sequence[Leg], why: str) -> list[str]:
        """Drone ``did``, standing after its last leg, is given ``legs`` to fly next (an order
        given while the fleet flies): its last stay ends at the first lift-off, and each
        leg's stops and touchdown are booked (the last stay for good). The drones whose
        bookings now clash are returned."""
        b = self.drones[did]
        self.book.cut(b.stays[-1], max(legs[0].depart_s, b.stays[-1].t0))
        new: list[Entry] = [b.stays[-1]]
        for j, leg in enumerate(legs):
            stops = [self.book.add(s.node, did, s.arrive_s, s.depart_s)
                     for s in leg.plan.stops]
            nxt = legs[j + 1].depart_s if j + 1 < len(legs) else FOREVER
            b.stops.append(stops)
            b.stays.append(self.book.add(leg.destination, did, leg.touchdown_s, nxt))
            new += [*stops, b.stays[-1]]
        self._record("booked", did, why, new)
        return self.clashes(new, did)

    # -- questions -------------------------------------------------------------------------
    def fits(self, did: str, landings: Sequence[tuple[str, float, float]]) -> bool:
        """Whether ``did`` may land as ``landings`` say, given the others' bookings."""
        return all(self.book.fits(p, t0, t1, did) for p, t0, t1 in landings)

    def next_free(self, did: str, landings: Sequence[tuple[str, float, float]],
                  horizon: float = 24 * 3600.0) -> float | None:
        """The least delay (s) after which every landing of ``landings`` fits (a drone that
        waits its turn), or None within ``horizon``."""
        if self.fits(did, landings):
            return 0.0
        cands = sorted({max(e.t1, e.t0) - t0 for p, t0, _t1 in landings
                        for e in self.book.on(p) if e.drone != did and e.t1 > t0
                        and e.t1 < FOREVER}
                       | {w1 - t0 for p, t0, _t1 in landings
                          for _w0, w1 in self.book.busy.get(p, ()) if w1 > t0})
        for d in cands:
            if 0 < d <= horizon and self.fits(
                    did, [(p, a + d, b + d if b < FOREVER else b) for p, a, b in landings]):
                return d
        return None

    def clashes(self, entries: Sequence[Entry], did: str) -> list[str]:
        """The other drones with a booking on a pad of ``entries`` that no longer fits."""
        out: list[str] = []
        for e in entries:
            for o in self.book.on(e.pad):
                if o.drone == did or o.drone in out:
                    continue
                if not (o.t0 < max(e.t1, e.t0 + EPS) and e.t0 < max(o.t1, o.t0 + EPS)):
                    continue
                if not self.book.fits(o.pad, o.t0, o.t1, o.drone):
                    out.append(o.drone)
        return out

    def _record(self, change: str, did: str, why: str, entries: Sequence[Entry]) -> None:
        self.log({"kind": "reservation", "change": change, "drone": did, "why": why,
                  "entries": [{"pad": e.pad, "t0": round(e.t0, 3),
                               "t1": None if e.t1 >= FOREVER else round(e.t1, 3)}
                              for e in entries]})


def schedules(fp: FleetPlan) -> dict[str, list[tuple[str | None, Leg]]]:
    """Each drone's legs in flying order, with the order each serves (None: a move)."""
    out: dict[str, list[tuple[str | None, Leg]]] = {}
    for a in fp.assignments:
        for leg in a.legs:
            out.setdefault(a.drone, []).append((a.order, leg))
    for legs in out.values():
        legs.sort(key=lambda ol: ol[1].depart_s)
    return out


# ------------------------------------------------------------------------------ as flown


@dataclass(frozen=True, slots=True)
class Landed:
    """A drone landed on a pad over [t0, t1) as flown (t1 None: still there at the end)."""

    pad: str
    drone: str
    t0: float
    t1: float | None

    def to_json(self) -> dict[str, Any]:
        return {"pad": self.pad, "drone": self.drone, "t0": round(self.t0, 3),
                "t1": None if self.t1 is None else round(self.t1, 3)}


@dataclass
class Flown:
    """Landed intervals as flown, per drone: opened at a touchdown, closed at a lift-off."""

    intervals: list[Landed] = field(default_factory=list)
    _open: dict[str, tuple[str, float]] = field(default_factory=dict)

    def land(self, drone: str, pad: str, t: float) -> None:
        if drone in self._open:
            self.lift(drone, t)
        self._open[drone] = (pad, t)

    def lift(self, drone: str, t: float) -> None:
        got = self._open.pop(drone, None)
        if got is not None:
            self.intervals.append(Landed(got[0], drone, got[1], t))

    def landed_now(self) -> list[Landed]:
        """The drones landed now, each from its touchdown (t1 None), by drone."""
        return [Landed(pad, drone, t, None) for drone, (pad, t) in sorted(self._open.items())]

    def close(self) -> None:
        """End of the run: every drone still landed stays (an open interval)."""
        for drone, (pad, t) in sorted(self._open.items()):
            self.intervals.append(Landed(pad, drone, t, None))
        self._open.clear()

    def conflicts(self, slots: Mapping[str, int]) -> list[dict[str, Any]]:
        """Every moment a pad held more drones than its slots, as flown: pad, time, drones."""
        by_pad: dict[str, list[Landed]] = {}
        for iv in self.intervals:
            by_pad.setdefault(iv.pad, []).append(iv)
        out: list[dict[str, Any]] = []
        for pad, ivs in sorted(by_pad.items()):
            cap = slots.get(pad, 1)
            evs: list[tuple[float, int, Landed]] = []
            for iv in ivs:
                t1 = FOREVER if iv.t1 is None else max(iv.t1, iv.t0 + EPS)
                evs.append((iv.t0, 1, iv))
                evs.append((t1 - TOUCH_TOL_S, -1, iv))
            evs.sort(key=lambda ev: (ev[0], ev[1]))
            here: list[Landed] = []
            for t, d, iv in evs:
                if d < 0:
                    here.remove(iv)
                    continue
                here.append(iv)
                if len(here) > cap:
                    out.append({"pad": pad, "t": round(t, 3), "slots": cap,
                                "drones": sorted(x.drone for x in here)})
        return out
