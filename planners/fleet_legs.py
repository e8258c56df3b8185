"""One drone, one more order: the legs that serve it against the reservation book (docs/fleet.md).

A drone stands on a pad from its last touchdown, charging there when the pad has a charger.
Serving an order appends up to three legs to its schedule: empty to the source (omitted when
it stands there), loaded to the destination, and, when the destination is wanted by another
drone later, a repositioning move to the nearest pad that stays free. ``Insertion`` is what a
strategy compares; ``commit`` writes it into the book.

A leg that a drone flies on the shortest path without landing is built here directly: no
back-end can arrive earlier, and only its two ends touch pads. A leg that needs a stop goes to
the chosen back-end on a view of the network on which every full pad is busy
(``Book.full_windows``); the view's profile keeps ``stop_soc`` over the reserve, so that the
landing at the leg's end keeps the drone at or above the reserve.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planners.energy import DroneProfile, charge_time, drain_rate, soc_after_charge
from planners.fleet_model import Drone, Leg, Order
from planners.fleet_net import FleetNetwork
from planners.plan import Plan, Request, Stop
from planners.reservations import FOREVER, Book, Entry
from planners.timeline import assemble

TOL = 1e-9


@dataclass
class DroneState:
    """Where a drone stands now (the end of its schedule so far) and what it has flown."""

    drone: Drone
    node: str
    t: float  # touchdown (or ready) time on ``node``
    soc: float  # SoC at ``t``
    tail: Entry  # its open-ended stay on ``node``
    assignments: list[tuple[str | None, tuple[Leg, ...]]] = field(default_factory=list)

    def soc_at(self, net: FleetNetwork, t: float) -> float:
        """The most SoC it can lift off with at ``t``: charging on its pad since ``self.t``."""
        rate = net.rate(self.node, self.drone.profile)
        if rate is None or t <= self.t:
            return self.soc
        return soc_after_charge(self.drone.profile, self.soc, t - self.t, rate)


@dataclass(frozen=True, slots=True)
class Landing:
    """A stay that a new schedule piece adds to the book."""

    pad: str
    t0: float
    t1: float


@dataclass(frozen=True, slots=True)
class Insertion:
    """The legs that serve ``order`` with drone ``drone`` and the stays they add."""

    drone: str
    order: Order | None
    legs: tuple[Leg, ...]  # the order's legs (to the source, loaded)
    move: Leg | None  # a repositioning move after the drop-off, or None
    lift_off: float  # when the drone leaves the pad it stands on now
    landings: tuple[Landing, ...]
    end: Landing  # its new open-ended stay
    end_soc: float

    @property
    def touchdown_s(self) -> float:
        """Touchdown at the order's destination."""
        return self.legs[-1].touchdown_s

    @property
    def delivery_s(self) -> float:
        assert self.order is not None
        return self.touchdown_s - self.order.ready_s


def direct_leg(net: FleetNetwork, profile: DroneProfile, src: str, dst: str, depart: float,
               soc: float, payload: float, floor: float | None = None) -> Leg | None:
    """The shortest path flown without a stop, when the SoC allows it (the landing at its end
    included, after which at least ``floor`` is left: default the reserve), else None."""
    length = net.dist(src, dst)
    if not np.isfinite(length):
        return None
    t = length / profile.speed_mps
    end = soc - t * drain_rate(profile, payload)
    if end - profile.stop_soc < (profile.reserve if floor is None else floor) - TOL:
        return None
    req = Request(source=src, destination=dst, payload_kg=payload, soc=soc, depart_s=depart)
    plan = assemble("direct", req, net.path(src, dst), (), arrive_s=depart + t, flight_s=t,
                    soc_arrive=end)
    return Leg(plan=plan, soc=soc, payload_kg=payload, stop_s=profile.stop_s,
               stop_soc=profile.stop_soc)


def direct_need(net: FleetNetwork, profile: DroneProfile, src: str, dst: str,
                payload: float, floor: float | None = None) -> float:
    """The lift-off SoC that the direct leg needs (above 1: none can)."""
    t = net.dist(src, dst) / profile.speed_mps
    base = profile.reserve if floor is None else floor
    return base + profile.stop_soc + t * drain_rate(profile, payload)


def one_stop_leg(net: FleetNetwork, book: Book | None, profile: DroneProfile, src: str,
                 dst: str, depart: float, soc: float, payload: float, floor: float | None,
                 drone: str | None) -> Leg | None:
    """The fastest leg with one charging stop on a free charger, shortest paths either side.

    For a given stop the shortest paths are fastest and cheapest, and charging just what the
    second part needs lands earliest; so this is the best one-stop leg (the stops tried in
    order of arrival, the first whose pad is free for the stay). None when none is."""
    rates = net.rates(profile)
    d_src, d_dst = net.tree(src)[0], net.tree(dst)[0]
    drain = drain_rate(profile, payload)
    v = profile.speed_mps
    low = profile.reserve if floor is None else floor
    soc_in = soc - d_src / v * drain - profile.stop_soc
    need = low + profile.stop_soc + d_dst / v * drain
    ok = (rates > 0) & np.isfinite(d_src) & np.isfinite(d_dst) & (need <= 1.0)
    ok &= soc_in >= profile.reserve - TOL
    ok[net.index[src]] = ok[net.index[dst]] = False
    cand = np.flatnonzero(ok)
    if not len(cand):
        return None
    r = rates[cand]
    knee, slow = profile.cv_knee, profile.cv_slow

    def t_empty(x: np.ndarray) -> np.ndarray:
        x = np.clip(x, 0.0, 1.0)
        return np.where(x <= knee, x / r, knee / r + (x - knee) / (r * slow))

    charge = np.maximum(t_empty(need[cand]) - t_empty(soc_in[cand]), 0.0)
    total = (d_src[cand] + d_dst[cand]) / v + profile.stop_s + charge
    for k in np.argsort(total, kind="stable")[:24]:
        m = net.ids[int(cand[k])]
        arrive = depart + float(d_src[cand[k]]) / v + profile.stop_s
        leave = arrive + float(charge[k])
        if book is not None and not book.fits(m, arrive, leave, drone):
            continue
        if book is None and any(arrive < b1 and b0 < leave for b0, b1 in net.pads[m].busy):
            continue
        a_soc = float(soc_in[cand[k]])
        up = max(float(need[cand[k]]), a_soc)
        stop = Stop(node=m, arrive_s=arrive, soc_arrive=a_soc, wait_s=0.0,
                    charge_s=float(charge[k]), depart_s=leave, soc_depart=up)
        t2 = float(d_dst[cand[k]]) / v
        req = Request(source=src, destination=dst, payload_kg=payload, soc=soc, depart_s=depart)
        path = net.path(src, m) + net.path(m, dst)[1:]
        plan = assemble("one-stop", req, path, (stop,), arrive_s=leave + t2,
                        flight_s=float(d_src[cand[k]] + d_dst[cand[k]]) / v,
                        soc_arrive=up - t2 * drain)
        return Leg(plan=plan, soc=soc, payload_kg=payload, stop_s=profile.stop_s,
                   stop_soc=profile.stop_soc)
    return None


def backend_leg(net: FleetNetwork, book: Book | None, profile: DroneProfile, src: str, dst: str,
                depart: float, soc: float, payload: float,
                deadline: float | None, floor: float | None = None) -> Leg | str:
    """The chosen back-end's leg on the view of the book, or its reason."""
    if floor is not None and floor > profile.reserve:
        # The view's reserve keeps ``floor`` after the last landing (rounded up, so that
        # few profiles, each with its own view, are made).
        profile = dataclasses.replace(profile, reserve=min(float(np.ceil(floor * 50) / 50), 1.0))
    safe_reserve = profile.reserve + profile.stop_soc
    if soc < safe_reserve - TOL:
        return f"SoC {soc:.3f} at {src!r} is too low to fly on and land"
    dl = None if deadline is None else max(deadline - profile.stop_s, depart)
    req = Request(source=src, destination=dst, payload_kg=payload,
                  soc=min(max(soc, safe_reserve), 1.0),
                  depart_s=depart, deadline_s=dl)
    got = net.planner(profile, book).plan(req)
    if not isinstance(got, Plan):
        return got.reason
    if got.soc_arrive is None:
        return f"back-end {net.backend!r} gave no arrival SoC"
    for st in got.stops:
        if book is not None and not book.fits(st.node, st.arrive_s, st.depart_s):
            return f"back-end {net.backend!r} stops on full pad {st.node!r}"
    return Leg(plan=got, soc=req.soc, payload_kg=payload, stop_s=profile.stop_s,
               stop_soc=profile.stop_soc)


def best_leg(net: FleetNetwork, book: Book, profile: DroneProfile, *, src: str, t_land: float,
             soc_land: float, earliest: float, dst: str, payload: float,
             deadline: float | None, can_hold: Callable[[float], bool],
             use_book: bool = True, floor: float | None = None,
             drone: str | None = None, backend: bool = True) -> Leg | str:
    """The earliest-landing leg from ``src`` (landed there at ``t_land`` with ``soc_land``),
    lifting off no earlier than ``earliest``: direct now, direct after charging on ``src``
    (when ``can_hold`` the pad until then), or the back-end's with stops (not when
    ``backend`` is False: a quick price, which misses the legs only a back-end finds)."""
    rate = net.rate(src, profile)

    def soc_at(t: float) -> float:
        if rate is None or t <= t_land:
            return soc_land
        return soc_after_charge(profile, soc_land, t - t_land, rate)

    soc0 = soc_at(earliest)
    leg = direct_leg(net, profile, src, dst, earliest, soc0, payload, floor)
    if leg is not None:
        return leg
    options: list[Leg] = []
    need = direct_need(net, profile, src, dst, payload, floor)
    why = f"no route from {src!r} to {dst!r}"
    if np.isfinite(need) and need <= 1.0 and rate is not None:
        t_c = max(earliest, t_land + charge_time(profile, soc_land, need + 1e-9, rate))
        if can_hold(t_c):
            leg = direct_leg(net, profile, src, dst, t_c, min(soc_at(t_c), 1.0), payload, floor)
            if leg is not None:
                options.append(leg)
        else:
            why = f"pad {src!r} is wanted before charging there ends"
    # One charging stop on the way, lifting off now or after charging to full here.
    starts = [(earliest, soc0)]
    if rate is not None and soc0 < 1.0 - 1e-9:
        t_full = max(earliest, t_land + charge_time(profile, soc_land, 1.0, rate))
        if can_hold(t_full):
            starts.append((t_full, soc_at(t_full)))
    for t_off, soc_off in starts:
        got1 = one_stop_leg(net, book if use_book else None, profile, src, dst, t_off, soc_off,
                            payload, floor, drone)
        if got1 is not None:
            options.append(got1)
    if not options and not backend:
        return f"no leg without the back-end from {src!r} to {dst!r}"
    if not options:
        view = book if use_book else None
        # Lift off at once, or after charging on ``src`` to the knee or to full.
        tries = [(earliest, soc0)]
        if rate is not None:
            for level in (profile.cv_knee, 1.0):
                if level > soc0 + 1e-6:
                    t_c = max(earliest, t_land + charge_time(profile, soc_land, level, rate))
                    if can_hold(t_c):
                        tries.append((t_c, min(soc_at(t_c), 1.0)))
        for t_off, soc_off in tries:
            got = backend_leg(net, view, profile, src, dst, t_off, soc_off, payload, deadline,
                              floor)
            if isinstance(got, Leg):
                options.append(got)
                break
            why = got
    if not options:
        return why
    return min(options, key=lambda g: g.touchdown_s)


def shifted(leg: Leg, delta: float) -> Leg:
    """``leg`` flown ``delta`` seconds later, with the same SoC."""
    if delta == 0:
        return leg
    p = leg.plan
    stops = tuple(Stop(node=s.node, arrive_s=s.arrive_s + delta, soc_arrive=s.soc_arrive,
                       wait_s=s.wait_s, charge_s=s.charge_s, depart_s=s.depart_s + delta,
                       soc_depart=s.soc_depart) for s in p.stops)
    plan = dataclasses.replace(p, depart_s=p.depart_s + delta, arrive_s=p.arrive_s + delta,
                               stops=stops)
    return dataclasses.replace(leg, plan=plan)


def stop_landings(leg: Leg) -> list[Landing]:
    return [Landing(s.node, s.arrive_s, s.depart_s) for s in leg.plan.stops]


def park(net: FleetNetwork, book: Book, state: DroneState, at: str, t_land: float,
         soc_land: float, exclude: str | None) -> tuple[Leg | None, Landing] | str:
    """Where the drone stays after landing on ``at``: there, when it is free for good and has
    a charger, else a move to the nearest pad that is free for good (flown direct)."""
    did = state.drone.id
    prof = state.drone.profile
    charger = net.rate(at, prof) is not None
    stay = book.free_from(at, t_land, did) and at != exclude
    if stay and charger:
        return None, Landing(at, t_land, FOREVER)
    if not book.fits(at, t_land, t_land, did):
        return f"pad {at!r} is full at {t_land:.1f} s"
    # Move on: to a free charger (a pad without one could strand it);
    # at once, or after charging to full here while the pad is free that long.
    offs = [(t_land, soc_land)]
    rate = net.rate(at, prof)
    if rate is not None and soc_land < 1.0:
        t_full = t_land + charge_time(prof, soc_land, 1.0, rate)
        if book.fits(at, t_land, t_full, did):
            offs.append((t_full, 1.0))
    for t_off, soc in offs:
        for k, node in enumerate(net.nearest(at)):
            if k >= 40:
                break
            if net.rate(node, prof) is None:
                continue
            leg = direct_leg(net, prof, at, node, t_off, soc, 0.0)
            if leg is not None and book.free_from(node, leg.touchdown_s, did):
                return leg, Landing(node, leg.touchdown_s, FOREVER)
    if stay:
        return None, Landing(at, t_land, FOREVER)
    return f"no free pad to move to from {at!r}"


def insertion(net: FleetNetwork, book: Book, state: DroneState, order: Order, *,
              seed: bool = False, backend: bool = True) -> Insertion | str:
    """How ``state``'s drone would serve ``order`` next, or why it cannot.

    Each leg is planned around the other drones (full pads are busy for the back-end); a
    pad still taken when it lands there makes it wait its turn on the pad it stands on.
    ``seed``: the seed's rule; each leg is planned alone on the map (the other drones
    unknown), and only waiting resolves a clash.
    When no insertion is found, one more try charges to full before the first lift-off (the
    source may have no charger, or no slot free for long enough to charge there).
    """
    got = _insertion(net, book, state, order, seed=seed, full=False, backend=backend)
    if (isinstance(got, str) and state.node != order.source and state.soc < 1.0
            and net.rate(state.node, state.drone.profile) is not None):
        again = _insertion(net, book, state, order, seed=seed, full=True, backend=backend)
        if isinstance(again, Insertion):
            return again
    return got


def _insertion(net: FleetNetwork, book: Book, state: DroneState, order: Order, *,
               seed: bool, full: bool, backend: bool = True) -> Insertion | str:
    prof = state.drone.profile
    did = state.drone.id
    p_node, s_node, d_node = state.node, order.source, order.destination
    landings: list[Landing] = []
    legs: list[Leg] = []
    if p_node != s_node:
        lead = net.dist(p_node, s_node) / prof.speed_mps + prof.stop_s
        earliest = max(state.t, order.ready_s - lead)
        if full:
            rate = net.rate(p_node, prof)
            earliest = max(earliest, state.t + charge_time(prof, state.soc, 1.0, rate))
        floor = None
        if net.rate(s_node, prof) is None:  # no charging at the source: arrive with enough
            need = direct_need(net, prof, s_node, d_node, order.payload_kg)
            floor = min(need, 1.0 - prof.stop_soc) if np.isfinite(need) else None
        got = best_leg(net, book, prof, src=p_node, t_land=state.t, soc_land=state.soc,
                       earliest=earliest, dst=s_node, payload=0.0, deadline=None,
                       can_hold=lambda _t: True, use_book=not seed, floor=floor, drone=did,
                       backend=backend)
        if isinstance(got, str) and floor is not None:
            got = best_leg(net, book, prof, src=p_node, t_land=state.t, soc_land=state.soc,
                           earliest=earliest, dst=s_node, payload=0.0, deadline=None,
                           can_hold=lambda _t: True, use_book=not seed, drone=did,
                           backend=backend)
        if isinstance(got, str):
            return f"to the source: {got}"
        # A pad taken (or busy) when it lands: it waits its turn on the pad it stands on.
        got = _wait_turn(book, did, got, lambda g: [(s_node, g.touchdown_s, g.touchdown_s)])
        if isinstance(got, str):
            return got
        legs.append(got)
        landings += stop_landings(got)
        lift_off = got.depart_s
        t1, soc1 = got.touchdown_s, got.soc_landed
        if not book.fits(s_node, t1, t1, did):
            return f"pad {s_node!r} (source) is full at {t1:.1f} s"
    else:
        t1, soc1 = state.t, state.soc
        lift_off = -1.0  # set below: it lifts off with the parcel
    own = p_node == s_node
    hold = (lambda _t: True) if own else (lambda t: book.fits(s_node, t1, t, did))
    dl = order.deadline_s
    floor2 = None
    if net.rate(d_node, prof) is None:  # no charger there: keep enough to reach one after
        # (never strand a drone: an order that cannot keep it is better refused)
        floor2 = min(net.charger_need(d_node, prof), 1.0 - prof.stop_soc)
    got2 = best_leg(net, book, prof, src=s_node, t_land=t1, soc_land=soc1,
                    earliest=max(t1, order.ready_s), dst=d_node, payload=order.payload_kg,
                    deadline=dl, can_hold=hold, use_book=not seed, drone=did, floor=floor2,
                    backend=backend)
    if isinstance(got2, str):
        return f"to the destination: {got2}"
    def needs(g: Leg) -> list[tuple[str, float, float]]:
        out = [] if own else [(s_node, t1, g.depart_s)]
        return [*out, (d_node, g.touchdown_s, g.touchdown_s)]

    got2 = _wait_turn(book, did, got2, needs)
    if isinstance(got2, str):
        return got2
    if not own and not hold(got2.depart_s):
        return f"pad {s_node!r} (source) is wanted while loading there"
    if own:
        lift_off = got2.depart_s
    else:
        landings.append(Landing(s_node, t1, got2.depart_s))
    legs.append(got2)
    landings += stop_landings(got2)
    td = got2.touchdown_s
    if dl is not None and td > dl + 1e-6:
        return f"deadline {dl:g} s missed (touchdown {td:.1f} s)"
    parked = park(net, book, state, d_node, td, got2.soc_landed, None)
    if isinstance(parked, str):
        return parked
    move, end = parked
    end_soc = got2.soc_landed
    if move is not None:
        landings.append(Landing(d_node, td, move.depart_s))
        landings += stop_landings(move)
        end_soc = move.soc_landed
    for ln in landings:
        if not book.fits(ln.pad, ln.t0, ln.t1, did):
            return f"pad {ln.pad!r} is full over [{ln.t0:.1f}, {ln.t1:.1f})"
    return Insertion(drone=did, order=order, legs=tuple(legs), move=move, lift_off=lift_off,
                     landings=tuple(landings), end=end, end_soc=end_soc)


def _wait_turn(book: Book, did: str, leg: Leg,
               needs: Callable[[Leg], list[tuple[str, float, float]]]) -> Leg | str:
    """``leg`` delayed until every stay it needs fits: each clash waits for the lift-off of
    the drone in the way (at most 50 times)."""
    delta = 0.0
    for _ in range(50):
        g = shifted(leg, delta)
        stays = [(ln.pad, ln.t0, ln.t1) for ln in stop_landings(g)] + needs(g)
        clash = next(((p, a, b) for p, a, b in stays if not book.fits(p, a, b, did)), None)
        if clash is None:
            return g
        pad, a, _b = clash
        ends = [e.t1 for e in book.on(pad) if e.drone != did and e.t1 > a]
        ends += [w1 for _w0, w1 in book.busy.get(pad, ()) if w1 > a]
        step = min(ends, default=FOREVER) - a
        if step >= FOREVER / 2 or step <= 0:
            return f"pad {pad!r} stays taken (waiting its turn)"
        delta += step
    return "waited its turn 50 times"


def move_away(net: FleetNetwork, book: Book, state: DroneState,
              avoid: set[str]) -> Insertion | None:
    """A move of an idle drone off the pad it stands on, to the nearest charger where it may
    stay (none of ``avoid``): at once, or after charging to full there; failing those, later,
    once a charger near is free for good (a drone on a pad without a charger, say, whose
    nearest chargers were taken when it landed). None when it cannot."""
    prof = state.drone.profile
    rate = net.rate(state.node, prof)
    offs = [(state.t, state.soc)]
    if rate is not None and state.soc < 1.0:
        offs.append((state.t + charge_time(prof, state.soc, 1.0, rate), 1.0))
    targets = [node for node in net.nearest(state.node)[:40]
               if node not in avoid and net.rate(node, prof) is not None]  # not to be stranded
    for t_off, soc in offs:
        for node in targets:
            got = _move(net, book, state, node, t_off, soc)
            if got is not None:
                return got
    for node in targets:
        flight = net.dist(state.node, node) / prof.speed_mps
        ends = sorted({e.t1 for e in book.on(node) if e.drone != state.drone.id})
        if not ends or ends[-1] >= FOREVER:
            continue  # someone stays there for good
        for t1 in ends[-3:]:
            t_off = max(t1 - flight, state.t)
            got = _move(net, book, state, node, t_off, min(state.soc_at(net, t_off), 1.0))
            if got is not None:
                return got
    return None


def _move(net: FleetNetwork, book: Book, state: DroneState, node: str, t_off: float,
          soc: float) -> Insertion | None:
    """The direct move of ``state``'s drone to ``node`` lifting off at ``t_off`` with ``soc``,
    when it gets there and ``node`` is free for good from its touchdown."""
    leg = direct_leg(net, state.drone.profile, state.node, node, t_off, soc, 0.0)
    if leg is None or not book.free_from(node, leg.touchdown_s, state.drone.id):
        return None
    return Insertion(drone=state.drone.id, order=None, legs=(), move=leg, lift_off=t_off,
                     landings=(), end=Landing(node, leg.touchdown_s, FOREVER),
                     end_soc=leg.soc_landed)


def commit(book: Book, state: DroneState, ins: Insertion) -> None:
    """Write ``ins`` into the book and move ``state`` to its end."""
    did = state.drone.id
    if state.tail.t0 > ins.lift_off:
        msg = f"drone {did!r}: lift-off {ins.lift_off} before its touchdown {state.tail.t0}"
        raise ValueError(msg)
    book.cut(state.tail, ins.lift_off)
    for ln in ins.landings:
        book.add(ln.pad, did, ln.t0, ln.t1)
    state.tail = book.add(ins.end.pad, did, ins.end.t0, FOREVER)
    oid = None if ins.order is None else ins.order.id
    if ins.legs:
        state.assignments.append((oid, ins.legs))
    if ins.move is not None:
        state.assignments.append((None, (ins.move,)))
    state.node, state.t, state.soc = ins.end.pad, ins.end.t0, ins.end_soc


def lower_bound(net: FleetNetwork, state: DroneState, order: Order) -> float:
    """No insertion of ``order`` for ``state`` touches down earlier than this.

    Flying and charging cannot overlap: from its touchdown the drone flies both legs and
    charges whatever SoC they need beyond what it has, at no more than the fastest rate."""
    prof = state.drone.profile
    t1 = e1 = 0.0
    landings = 1
    if state.node != order.source:
        t1 = net.dist(state.node, order.source) / prof.speed_mps + prof.stop_s
        e1 = (t1 - prof.stop_s) * drain_rate(prof, 0.0)
        landings = 2
    t2 = net.dist(order.source, order.destination) / prof.speed_mps + prof.stop_s
    e2 = (t2 - prof.stop_s) * drain_rate(prof, order.payload_kg)
    deficit = e1 + e2 + landings * prof.stop_soc + prof.reserve - state.soc
    rate = max(net.max_rate, prof.charge_per_s)
    charge = max(deficit, 0.0) / rate if rate > 0 else (0.0 if deficit <= 0 else np.inf)
    return max(max(state.t + t1, order.ready_s) + t2, state.t + t1 + t2 + charge)


__all__: list[Any] = ["DroneState", "FleetNetwork", "Insertion", "commit", "insertion",
                      "lower_bound"]
