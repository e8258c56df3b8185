"""An independent checker of fleet plan JSON, written from the fleet rules of docs/fleet.md alone.

It does not import the fleet planner: it takes the plan as printed, the network (for edge
lengths and pads), the drones (start, SoC, ready time, profile) and the order lines, and
replays every leg hop by hop with the energy model's formulas written out here, then checks
the joins, the orders, the landed intervals against the reservations, pad slots, busy
windows and the metrics. ``check`` returns the broken rules as strings; [] means none.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import dataclass
from typing import Any

TOL = 1e-6


@dataclass(frozen=True)
class Prof:
    speed: float
    mass: float
    drain: float
    stop_s: float
    stop_soc: float
    reserve: float
    rate: float
    knee: float
    slow: float


def prof_of(p: Any) -> Prof:
    """A profile object (planners.energy.DroneProfile or a dict of its fields) as numbers."""
    get = (lambda k: p[k]) if isinstance(p, dict) else (lambda k: getattr(p, k))
    return Prof(get("speed_mps"), get("mass_kg"), get("drain_per_s"), get("stop_s"),
                get("stop_soc"), get("reserve"), get("charge_per_s"), get("cv_knee"),
                get("cv_slow"))


def _t_empty(p: Prof, rate: float, soc: float) -> float:
    soc = min(max(soc, 0.0), 1.0)
    if soc <= p.knee:
        return soc / rate
    return p.knee / rate + (soc - p.knee) / (rate * p.slow)


def _charged(p: Prof, rate: float | None, soc: float, seconds: float) -> float:
    """The most SoC reachable from ``soc`` after ``seconds`` on a pad (``rate`` None: none)."""
    if rate is None or seconds <= 0:
        return soc
    t = _t_empty(p, rate, soc) + seconds
    if t <= p.knee / rate:
        return min(t * rate, 1.0)
    return min(p.knee + (t - p.knee / rate) * rate * p.slow, 1.0)


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= TOL * max(1.0, abs(a), abs(b))


@dataclass(frozen=True)
class PadInfo:
    charger: bool
    rate: float | None  # the pad's own rate, None: the drone's
    busy: tuple[tuple[float, float], ...]
    slots: int


def pads_of(graph: Any) -> dict[str, PadInfo]:
    out = {}
    for n, d in graph.nodes(data=True):
        pad = d["pad"]
        out[str(n)] = PadInfo(bool(pad.charger), pad.charge_per_s, tuple(pad.busy),
                              int(getattr(pad, "slots", 1)))
    return out


def check(plan: dict[str, Any], graph: Any, drones: list[dict[str, Any]],
          order_lines: list[str]) -> list[str]:
    """Every broken fleet rule of ``plan``. ``drones``: dicts with id, start, soc, ready_s and
    ``profile`` (a DroneProfile or dict); ``order_lines``: the order stream's lines."""
    bad: list[str] = []
    pads = pads_of(graph)
    for key in ("assignments", "rejected", "reservations", "metrics"):
        if key not in plan:
            return [f"missing key {key!r}"]
    by_id = {d["id"]: d for d in drones}
    profs = {d["id"]: prof_of(d["profile"]) for d in drones}
    orders: dict[str, dict[str, Any]] = {}
    lines = 0
    for no, line in enumerate(order_lines, start=1):
        if not line.strip():
            continue
        lines += 1
        try:
            raw = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(raw, dict) and isinstance(raw.get("id"), str) and raw["id"] not in orders:
            orders[raw["id"]] = {**raw, "_line": no}

    # -- legs and joins, per drone ---------------------------------------------------------
    per_drone: dict[str, list[tuple[str | None, dict[str, Any], int, int]]] = defaultdict(list)
    served: dict[str, str] = {}
    for a in plan["assignments"]:
        did, oid = a["drone"], a["order"]
        if did not in by_id:
            bad.append(f"assignment to unknown drone {did!r}")
            continue
        if not a["legs"]:
            bad.append(f"{did}: assignment {oid!r} has no legs")
        for k, leg in enumerate(a["legs"]):
            per_drone[did].append((oid, leg, k, len(a["legs"])))
        if oid is not None:
            if oid in served:
                bad.append(f"order {oid!r} assigned twice")
            served[oid] = did
            bad += _order_legs(oid, a["legs"], orders.get(oid), profs[did])
    landed: list[tuple[str, str, float, float]] = []  # pad, drone, t0, t1 (from the legs)
    touchdowns: list[float] = []
    makespan = float(plan["metrics"]["makespan_s"])
    for did, d in by_id.items():
        p = profs[did]
        legs = sorted(per_drone.get(did, []), key=lambda x: x[1]["depart_s"])
        node, t_land, soc_land = d["start"], float(d.get("ready_s", 0.0)), float(d.get("soc", 1.0))
        for _oid, leg, _k, _n in legs:
            where = f"{did} leg {leg['source']}->{leg['destination']} at {leg['depart_s']:.1f}"
            if leg["source"] != node:
                bad.append(f"{where}: departs {leg['source']!r}, drone is at {node!r}")
            if leg["depart_s"] < t_land - TOL:
                bad.append(f"{where}: lifts off at {leg['depart_s']} before touchdown {t_land}")
            here = pads.get(node)
            rate = None if here is None or not here.charger else (here.rate or p.rate)
            top = _charged(p, rate, soc_land, leg["depart_s"] - t_land)
            if leg["soc"] > top + TOL:
                bad.append(f"{where}: lifts off with SoC {leg['soc']:.6f}, at most {top:.6f}")
            landed.append((node, did, t_land, float(leg["depart_s"])))
            end = _replay(leg, graph, pads, p, where, bad, landed, did)
            if end is None:
                return bad
            t_hop, soc_hop = end
            t_land, soc_land = t_hop + p.stop_s, soc_hop - p.stop_soc
            if soc_land < p.reserve - TOL:
                bad.append(f"{where}: lands with SoC {soc_land:.6f} below the reserve")
            node = leg["destination"]
            touchdowns.append(t_land)
        landed.append((node, did, t_land, max(t_land, makespan)))

    # -- orders: served or rejected, once ----------------------------------------------------
    rej_ids = [r["order"] for r in plan["rejected"] if r["order"] is not None]
    rej_lines = {r.get("line") for r in plan["rejected"] if r["order"] is None}
    for oid in set(rej_ids):
        if oid in served:
            bad.append(f"order {oid!r} both assigned and rejected")
    for r in plan["rejected"]:
        if not r.get("reason"):
            bad.append(f"rejection {r} has no reason")
        if r["order"] is None and not isinstance(r.get("line"), int):
            bad.append(f"rejection {r} has neither an order id nor a line number")
    for no, line in enumerate(order_lines, start=1):
        if not line.strip():
            continue
        oid = orders.get(_id_of(line) or "", {}).get("id")
        if oid is not None and orders[oid]["_line"] == no:
            if oid not in served and oid not in rej_ids and no not in rej_lines:
                bad.append(f"order {oid!r} (line {no}) neither assigned nor rejected")
        elif no not in rej_lines:
            bad.append(f"line {no} is not an order, and is not rejected with its line")

    # -- reservations cover every landed interval; slots; busy windows -----------------------
    res: dict[tuple[str, str], list[tuple[float, float]]] = defaultdict(list)
    for r in plan["reservations"]:
        res[r["pad"], r["drone"]].append((float(r["t0"]), float(r["t1"])))
        if r["t1"] < r["t0"] - TOL:
            bad.append(f"reservation {r} ends before it starts")
    for pad, did, t0, t1 in landed:
        if not any(a <= t0 + TOL and t1 <= b + TOL for a, b in res[pad, did]):
            bad.append(f"{did} landed on {pad!r} over [{t0:.3f}, {t1:.3f}) without a reservation")
        info = pads.get(pad)
        if info is None:
            bad.append(f"{did} lands on unknown node {pad!r}")
            continue
        for w0, w1 in info.busy:
            if t0 < w1 - TOL and w0 < t1 - TOL:
                bad.append(f"{did} landed on {pad!r} over [{t0:.3f}, {t1:.3f}) meets busy "
                           f"window [{w0}, {w1}]")
    bad += _slots(landed, pads, "landed")
    bad += _slots([(r["pad"], r["drone"], float(r["t0"]), float(r["t1"]))
                   for r in plan["reservations"]], pads, "reserved")

    # -- metrics -----------------------------------------------------------------------------
    m = plan["metrics"]
    if m["orders"] != lines:
        bad.append(f"metrics.orders {m['orders']} != {lines} order lines")
    if m["delivered"] != len(served):
        bad.append(f"metrics.delivered {m['delivered']} != {len(served)} assigned orders")
    times = [_touchdown(a["legs"][-1], profs[a["drone"]])
             - float(orders[a["order"]].get("ready_s", 0))
             for a in plan["assignments"] if a["order"] is not None and a["order"] in orders]
    mean = sum(times) / len(times) if times else 0.0
    if not isinstance(m["mean_delivery_s"], int | float) or not _close(m["mean_delivery_s"], mean):
        bad.append(f"metrics.mean_delivery_s {m['mean_delivery_s']} != {mean}")
    if not _close(makespan, max(touchdowns, default=0.0)):
        last = max(touchdowns, default=0.0)
        bad.append(f"metrics.makespan_s {makespan} != last touchdown {last}")
    return bad


def _id_of(line: str) -> str | None:
    try:
        raw = json.loads(line)
    except json.JSONDecodeError:
        return None
    return raw.get("id") if isinstance(raw, dict) and isinstance(raw.get("id"), str) else None


def _touchdown(leg: dict[str, Any], p: Prof) -> float:
    return float(leg["arrive_s"]) + p.stop_s


def _order_legs(oid: str, legs: list[dict[str, Any]], order: dict[str, Any] | None,
                p: Prof) -> list[str]:
    if order is None:
        return [f"assignment for unknown order {oid!r}"]
    bad = []
    loaded = legs[-1]
    if loaded["source"] != order["source"] or loaded["destination"] != order["destination"]:
        bad.append(f"order {oid}: loaded leg {loaded['source']}->{loaded['destination']}, order "
                   f"{order['source']}->{order['destination']}")
    if not _close(float(loaded["payload_kg"]), float(order.get("payload_kg", 0.0))):
        bad.append(f"order {oid}: loaded leg carries {loaded['payload_kg']} kg")
    for leg in legs[:-1]:
        if leg["payload_kg"] != 0 or leg["destination"] != order["source"]:
            bad.append(f"order {oid}: an empty leg must fly to the source with no payload")
    if len(legs) > 2:
        bad.append(f"order {oid}: {len(legs)} legs")
    ready = float(order.get("ready_s", 0.0))
    if loaded["depart_s"] < ready - TOL:
        bad.append(f"order {oid}: loaded leg lifts off at {loaded['depart_s']} before ready "
                   f"{ready}")
    dl = order.get("deadline_s")
    if dl is not None and _touchdown(loaded, p) > float(dl) + TOL:
        bad.append(f"order {oid}: touchdown {_touchdown(loaded, p)} after deadline {dl}")
    return bad


def _replay(leg: dict[str, Any], graph: Any, pads: dict[str, PadInfo], p: Prof, where: str,
            bad: list[str], landed: list[tuple[str, str, float, float]],
            did: str) -> tuple[float, float] | None:
    """Fly ``leg`` hop by hop; its stops become landed intervals. Returns (hop end, SoC)."""
    path = leg["path"]
    if not path or path[0] != leg["source"] or path[-1] != leg["destination"]:
        bad.append(f"{where}: path does not run source to destination")
        return None
    drain = p.drain * ((p.mass + float(leg["payload_kg"])) / p.mass) ** 1.5
    t, soc = float(leg["depart_s"]), float(leg["soc"])
    if soc < p.reserve - TOL or soc > 1 + TOL:
        bad.append(f"{where}: lift-off SoC {soc} out of [reserve, 1]")
    stops = list(leg["stops"])
    for k in range(1, len(path)):
        u, v = path[k - 1], path[k]
        if not graph.has_edge(u, v):
            bad.append(f"{where}: {u!r}-{v!r} is not an edge")
            return None
        dt = float(graph.edges[u, v]["length"]) / p.speed
        t += dt
        soc -= dt * drain
        if soc < p.reserve - TOL:
            bad.append(f"{where}: SoC {soc:.6f} below the reserve at {v!r}")
        if stops and stops[0]["node"] == v and k < len(path) - 1:
            st = stops.pop(0)
            if not _close(st["arrive_s"], t + p.stop_s):
                bad.append(f"{where}: stop {v} touchdown {st['arrive_s']} != {t + p.stop_s}")
            if not _close(st["soc_arrive"], soc - p.stop_soc):
                bad.append(f"{where}: stop {v} SoC {st['soc_arrive']} != {soc - p.stop_soc}")
            if st["soc_arrive"] < p.reserve - TOL:
                bad.append(f"{where}: stop {v} lands below the reserve")
            info = pads[v]
            rate = None if not info.charger else (info.rate or p.rate)
            top = _charged(p, rate, st["soc_arrive"], st["depart_s"] - st["arrive_s"])
            if st["soc_depart"] > top + TOL:
                bad.append(f"{where}: stop {v} lifts off with {st['soc_depart']}, at most {top}")
            if st["depart_s"] < st["arrive_s"] - TOL:
                bad.append(f"{where}: stop {v} lifts off before it lands")
            landed.append((v, did, float(st["arrive_s"]), float(st["depart_s"])))
            t, soc = float(st["depart_s"]), float(st["soc_depart"])
    if stops:
        bad.append(f"{where}: stops {[s['node'] for s in stops]} not on the path in order")
    if not _close(float(leg["arrive_s"]), t):
        bad.append(f"{where}: arrive_s {leg['arrive_s']} != {t}")
    return t, soc


def _slots(ivs: list[tuple[str, str, float, float]], pads: dict[str, PadInfo],
           what: str) -> list[str]:
    """No pad holds more drones than its slots at any moment: half-open intervals, and a
    zero-length stay counts at its instant."""
    by_pad: dict[str, list[tuple[float, float, str]]] = defaultdict(list)
    for pad, did, t0, t1 in ivs:
        by_pad[pad].append((t0, t1, did))
    bad = []
    for pad, lst in by_pad.items():
        cap = pads[pad].slots if pad in pads else 1
        instants = sorted({t0 for t0, _t1, _d in lst})
        for t in instants:
            here = {d for t0, t1, d in lst if t0 - TOL <= t < t1 - TOL or (_close(t0, t) and
                                                                       _close(t1, t))}
            if len(here) > cap:
                bad.append(f"pad {pad!r} holds {len(here)} > {cap} drones at {t:.3f} ({what}: "
                           f"{sorted(here)})")
                break
    return bad


def finite(x: float) -> bool:
    return math.isfinite(x)


def check_flown(landed: list[dict[str, Any]], graph: Any) -> list[str]:
    """Every moment a pad held more drones than its slots as flown: ``landed`` is a fleet
    run's landed intervals (pad, drone, t0, t1; t1 None: still there at the end)."""
    ivs = [(str(iv["pad"]), str(iv["drone"]), float(iv["t0"]),
            math.inf if iv["t1"] is None else float(iv["t1"])) for iv in landed]
    return _slots(ivs, pads_of(graph), "as flown")
