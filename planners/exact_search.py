"""The label search of back-end ``exact`` (planners.exact has the model and the proofs).

``LabelSearch.run`` is one best-first search over touchdowns (labels) from the source,
bounded by an arrival it must beat; the candidate departures of a label come from its pad's
CC-CV breakpoints. ``ExactPlanner`` decides which searches to run (trial bounds, incumbents)
and turns the best label into a plan.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from planners.energy import DroneProfile, charge_time
from planners.exact_bound import HopCosts, hop_potential, root_floor, via_floor
from planners.exact_hops import hop_table
from planners.exact_rules import breakpoints, charge_times, covers, undominated
from planners.plan import Infeasible, Request
from planners.search import INF, NetworkIndex

_EPS = 1e-12  # float slack in feasibility tests (verify allows 1e-6)
_DOM = 1e-9  # dominance slack


@dataclass(frozen=True, slots=True)
class HopBound:
    """H per node (planners.exact_bound) for searches bounded by at most ``bound``, its costs,
    and the floor it puts under every arrival before ``bound``."""

    pot: np.ndarray
    costs: HopCosts
    bound: float
    floor: float


@dataclass(slots=True)
class Label:
    """A touchdown at a stop (or the root at the source) and how it was reached."""

    node: int
    gap: int
    arrive: float
    soc: float
    parent: int  # label id, -1 for the root
    dep: float  # lift-off time chosen at the parent
    dep_soc: float  # SoC at lift-off from the parent


def lower_bound(idx: NetworkIndex, p: DroneProfile, req: Request, src: int, dst: int,
                stop: bool) -> np.ndarray:
    """A lower bound on the arrival of any plan that flies over each node (lands there).

    Its flight is at least the straight lines source -> node -> destination (length L), and
    the SoC it uses (L x drain per metre, plus ``stop_soc`` for the landing, plus the
    reserve, less the starting SoC) must be charged at no more than the fastest pad rate.
    """
    length = (np.linalg.norm(idx.xyz - idx.xyz[src], axis=1)
              + np.linalg.norm(idx.xyz - idx.xyz[dst], axis=1))
    per_m = idx.drain(req.payload_kg) / p.speed_mps
    deficit = np.maximum(length * per_m + p.reserve - req.soc
                         + (p.stop_soc if stop else 0.0), 0.0)
    rate = idx.max_rate
    charge = deficit / rate if rate > 0 else np.where(deficit > 0, INF, 0.0)
    out: np.ndarray = req.depart_s + length / p.speed_mps + charge
    return out + p.stop_s if stop else out


class LabelSearch:
    """The searches on one network index and profile; keeps the charge curves per pad rate."""

    def __init__(self, idx: NetworkIndex, profile: DroneProfile, *, hops: bool = True,
                 max_pairs: int = 350_000, min_landings: float = 3.0,
                 network_hops: bool = True) -> None:
        self.idx = idx
        self.profile = profile
        self.hops = hops  # use the reverse search over landings (planners.exact_bound)
        self.network_hops = network_hops  # ... with network hop lengths (planners.exact_hops)
        self.max_pairs = max_pairs  # ... unless its hop pairs would exceed this
        self.min_landings = min_landings  # ... or the trip needs no more landings than this
        self._curves: dict[float, tuple[list[float], list[float]]] = {}

    def prepare(self) -> None:
        """Build the hop table the reverse search over landings will use."""
        if self.hops and self.network_hops:
            hop_table(self.idx).pairs()

    def _left(self, dst: int, distances: Any) -> np.ndarray:
        """Distance left to the destination: over the network (every completion flies at least
        that), never less than the straight line."""
        idx = self.idx
        dxyz: np.ndarray = np.linalg.norm(idx.xyz - idx.xyz[dst], axis=1)
        if distances is not None:
            dxyz = np.maximum(dxyz, distances(dst))
        return dxyz

    def _stops(self, req: Request, src: int, dst: int, bound: float) -> tuple[np.ndarray, float]:
        """The rooftops where a stop can still beat the bound (the destination is no stop), and
        the fastest charger among them: every plan that can beat the bound charges only there."""
        idx, p = self.idx, self.profile
        stop_ok = lower_bound(idx, p, req, src, dst, stop=True) < bound if math.isfinite(bound) \
            else np.ones(len(idx.ids), dtype=bool)
        stop_ok[dst] = False
        rates = idx.rate[stop_ok & idx.charger]
        return stop_ok, float(rates.max()) if len(rates) else 0.0

    def hop_bound(
        self, req: Request, src: int, dst: int, bound: float, tables: tuple[Any, Any] | None,
    ) -> HopBound | None:
        """The reverse search over landings for searches bounded by at most ``bound`` (one may
        serve several trials), or None where it is not worth it (see ``_hops``)."""
        distances = self.idx.distances_from if tables is None else tables[1]
        stop_ok, max_rate = self._stops(req, src, dst, bound)
        if max_rate <= 0:
            return None
        costs = HopCosts(self.profile, self.idx.drain(req.payload_kg) / self.profile.speed_mps,
                         max_rate)
        return self._hops(req, src, dst, bound, self._left(dst, distances), stop_ok, costs,
                          subnetwork=distances != self.idx.distances_from)

    def _hops(
        self, req: Request, src: int, dst: int, bound: float, dxyz: np.ndarray,
        stop_ok: np.ndarray, costs: HopCosts, *, subnetwork: bool,
    ) -> HopBound | None:
        """H on the rooftops a plan before ``bound`` may land on, and the floor it puts under
        the arrival; only on trips of many landings (there the distance bound is loosest and
        the search longest, while the hop pairs cost about a microsecond each)."""
        idx, p = self.idx, self.profile
        usable = 1.0 - p.reserve - p.stop_soc
        short = float(dxyz[src]) * costs.per_m + p.reserve - req.soc
        landings = short / usable if usable > 0 else INF
        if not (self.hops and math.isfinite(bound) and landings > self.min_landings):
            return None
        near = via_floor(costs, depart=req.depart_s, soc0=req.soc, to_dst=dxyz,
                         from_src=np.linalg.norm(idx.xyz - idx.xyz[src], axis=1))
        pot = hop_potential(idx.xyz, costs, dst=dst, to_dst=dxyz, from_src=None,
                            stops=stop_ok & (near < bound), max_pairs=self.max_pairs,
                            table=hop_table(idx) if self.network_hops else None,
                            subnetwork=subnetwork)
        if pot is None:
            return None
        floor = root_floor(idx.xyz, costs, pot, src=src, dst=dst, to_dst=dxyz, soc0=req.soc,
                           depart=req.depart_s)
        return HopBound(pot=pot, costs=costs, bound=bound, floor=floor)

    def run(
        self, req: Request, src: int, dst: int, *, weight: float, bound: float,
        tables: tuple[Any, Any] | None = None, max_labels: int, name: str,
        hops: HopBound | None = None,
    ) -> tuple[float, tuple[int, float, float] | None, list[Label]] | Infeasible:
        """Best-first search with priority a + weight x h; exact (A*) when weight is 1.

        ``max_labels`` caps the labels pushed (then an ``Infeasible`` from ``name`` says so);
        ``hops`` is a ``hop_bound`` for a bound at least this one (computed here otherwise)."""
        idx, p = self.idx, self.profile
        reach, distances = (idx.reach, idx.distances_from) if tables is None else tables
        speed, reserve = p.speed_mps, p.reserve
        per_m = idx.drain(req.payload_kg) / speed
        allow_wait = bool(idx.busy.any())  # landing only to wait pays only if some pad is busy
        has_busy = allow_wait
        gcount, gptr, glo, ghi = idx.gcount, idx.gptr, idx.glo, idx.ghi
        dxyz = self._left(dst, distances)
        stop_ok, max_rate = self._stops(req, src, dst, bound)
        # The reverse search over landings (planners.exact_bound): a second admissible bound,
        # exact up to hop lengths on plans that land at the reserve, and fewer stops to try.
        costs = HopCosts(p, per_m, max_rate) if max_rate > 0 else None
        pot: np.ndarray | None = None
        if (hops is None or hops.bound < bound) and costs is not None:
            hops = self._hops(req, src, dst, bound, dxyz, stop_ok, costs,
                              subnetwork=distances != idx.distances_from)
        if hops is not None and hops.bound >= bound and hops.costs.rate >= max_rate:
            pot, costs = hops.pot, hops.costs
            stop_ok &= np.isfinite(pot)
            if hops.floor >= bound:
                return INF, None, []  # no plan beats the bound: nothing to search

        inv_rate = 1.0 / max_rate if max_rate > 0 else INF
        inv_cv = inv_rate / p.cv_slow
        usable = 1.0 - reserve - p.stop_soc  # the most one more stop can add
        knee = p.cv_knee
        # Lower bound on the time left from a touchdown at each node with SoC s (admissible):
        # straight-line flight; the landings k that a full battery there cannot avoid (and any
        # k + 1, k + 2 that might charge faster), each stop_s; and charging the SoC still
        # missing at the fastest pad rate, in CC only up to the knee (from s here, from the
        # reserve at each later stop), the rest at the CV rate.
        fly = dxyz * per_m
        more = np.ceil(np.maximum(fly + reserve - 1.0, 0.0) / usable - 1e-12) if usable > 0 \
            else np.where(fly + reserve > 1.0, np.inf, 0.0)
        flight_left = dxyz / speed

        cc_stop = max(knee - reserve, 0.0)
        # The charging time is convex in the landings k (module docstring): the candidates are
        # more, more + 1, more + 2 and floor/ceil of the kink k* (never below more).
        gain = cc_stop - p.stop_soc

        def hv(nodes: np.ndarray, soc: np.ndarray) -> np.ndarray:
            soc = np.asarray(soc)
            if pot is not None and costs is not None:
                # On the long trips it is computed for, the hop bound is the tighter of the two
                # (the flight left covers the SoC it over-credits near the destination).
                out_h: np.ndarray = np.maximum(flight_left[nodes], pot[nodes] - costs.credit(soc))
                return out_h
            f_n, m_n = fly[nodes], more[nodes]
            cc_here = np.maximum(knee - soc, 0.0)
            with np.errstate(invalid="ignore", divide="ignore"):
                kink = (f_n + reserve - soc - cc_here) / gain if gain > 0 else m_n + 0 * soc
                ks = np.empty((5, *np.broadcast_shapes(m_n.shape, soc.shape)))
                ks[0], ks[1], ks[2] = m_n, m_n + 1.0, m_n + 2.0
                ks[3], ks[4] = np.maximum(np.floor(kink), m_n), np.maximum(np.ceil(kink), m_n)
                need = np.maximum(f_n + reserve + ks * p.stop_soc - soc, 0.0)
                cc = np.minimum(need, cc_here + ks * cc_stop)
                t = ks * p.stop_s + cc * inv_rate + (need - cc) * inv_cv
                out = flight_left[nodes] + np.where(need > 0, t, ks * p.stop_s).min(axis=0)
            return np.where(np.isnan(out), INF, out)  # 0 x inf: no charger anywhere

        def alive(arr: np.ndarray, hval: np.ndarray) -> np.ndarray:
            """Which of these labels may still beat the best found and the bound."""
            return (arr + weight * hval < best) & (arr + hval < bound)

        fly_l, more_l, left_l = fly.tolist(), more.tolist(), flight_left.tolist()

        def h(node: int, soc: float) -> float:
            """``hv`` for one label, in plain floats (the busy-pad path calls it per label)."""
            cc_here = max(knee - soc, 0.0)
            best_t = INF
            m = more_l[node]
            ks = [m, m + 1.0, m + 2.0]
            if gain > 0 and math.isfinite(fly_l[node]):
                kink = (fly_l[node] + reserve - soc - cc_here) / gain
                ks += [max(math.floor(kink), m), max(math.ceil(kink), m)]
            for k in ks:
                need = max(fly_l[node] + reserve + k * p.stop_soc - soc, 0.0)
                if need <= 0:
                    t = k * p.stop_s
                else:
                    cc = min(need, cc_here + k * cc_stop)
                    t = k * p.stop_s + cc * inv_rate + (need - cc) * inv_cv
                best_t = min(best_t, t)
            out = left_l[node] + best_t
            return INF if math.isnan(out) else out

        best = INF
        best_end: tuple[int, float, float] | None = None  # (label, lift-off, SoC) into dest

        # Labels are made when popped: a push is a heap entry, checked for dominance at the pop
        # against the labels expanded at that pad and gap (most entries are never popped).
        labels: list[Label] = []
        front: dict[tuple[int, int], list[int]] = {}
        Entry = tuple[float, float, float, int, int, int, float, float, int, float, float]
        heap: list[Entry] = [(req.depart_s + weight * h(src, req.soc), -req.depart_s, -req.soc,
                              0, src, 0, req.depart_s, req.soc, -1, 0.0, 0.0)]
        pushed = 0

        def push(node: int, gap: int, arrive: float, soc: float, parent: int, dep: float,
                 dep_soc: float, f: float) -> None:
            nonlocal pushed
            key_f = arrive + weight * (f - arrive)  # the priority
            if key_f >= best or f >= bound:
                return
            pushed += 1
            heapq.heappush(heap, (key_f, -arrive, -soc, pushed, node, gap, arrive, soc, parent,
                                  dep, dep_soc))

        def admit(node: int, gap: int, arrive: float, soc: float) -> bool:
            """Whether no expanded label at this pad and gap dominates this touchdown."""
            charges = bool(idx.charger[node])
            rate = float(idx.rate[node])
            for k in front.get((node, gap), ()):
                other = labels[k]
                if other.arrive <= arrive + _DOM and covers(p, charges, rate, other.arrive,
                                                            other.soc, arrive, soc):
                    return False
            return True

        while heap:
            f, _, _, _, v, gap, a, s, parent, dep0, dep_soc0 = heapq.heappop(heap)
            if f >= best:
                break
            if parent >= 0 and not admit(v, gap, a, s):
                continue
            if pushed > max_labels:
                msg = (f"exact search gave up after {max_labels} labels; raise max_labels "
                       f"or use another planner")
                return Infeasible(planner=name, reason=msg)
            lid = len(labels)
            lab = Label(v, gap, a, s, parent, dep0, dep_soc0)
            labels.append(lab)
            if parent >= 0:  # the root cannot wait or charge: it dominates no landing there
                front.setdefault((v, gap), []).append(lid)
            root = parent < 0
            table = reach(v)
            charger = bool(idx.charger[v]) and not root
            rate = float(idx.rate[v])
            g1 = INF if root else idx.gaps[v][gap][1]

            # Straight to the destination, charging just enough.
            dd = table.distance_to(dst)
            if math.isfinite(dd):
                need = reserve + dd * per_m
                dep: float | None = None
                if s >= need - _EPS:
                    dep = a
                elif charger and need <= 1.0 + _EPS:
                    dep = a + charge_time(p, s, need, rate)
                if dep is not None and dep <= g1 + _EPS:
                    arr = dep + dd / speed
                    if arr < best:
                        best, best_end = arr, (lid, dep, max(s, min(need, 1.0)))

            nodes, dist = table.nodes, table.dist
            sel = stop_ok[nodes]
            if not allow_wait:
                sel &= idx.charger[nodes]
            nodes, dist = nodes[sel], dist[sel]
            cost_e = dist * per_m + p.stop_soc
            cost_t = dist / speed + p.stop_s
            top = 1.0 if charger else s
            ok = top - cost_e >= reserve - _EPS
            # A lower bound on every candidate towards each pad: the charging to reach it with
            # the reserve is unavoidable, and no candidate lands with more than top - E.
            ok &= alive(a + cost_t, flight_left[nodes])  # cheap first cut
            nodes, cost_e, cost_t = nodes[ok], cost_e[ok], cost_t[ok]
            must = np.maximum(reserve + cost_e - s, 0.0) / rate if charger else 0.0
            ok = alive(a + must + cost_t, hv(nodes, top - cost_e))
            nodes, cost_e, cost_t = nodes[ok], cost_e[ok], cost_t[ok]
            if not len(nodes):
                continue
            # One column per (pad, free gap) pair: a never-busy pad has the one gap (-inf, inf).
            cnt = gcount[nodes]
            if has_busy and int(cnt.sum()) != len(nodes):
                pos = np.repeat(np.arange(len(nodes)), cnt)
                first_col = np.cumsum(cnt) - cnt
                gi = np.arange(len(pos)) - first_col[pos]
                nodes, cost_e, cost_t = nodes[pos], cost_e[pos], cost_t[pos]
                flat = gptr[nodes] + gi
            else:
                gi = np.zeros(len(nodes), dtype=np.int64)
                flat = gptr[nodes]
            deps, socs = self._candidates(lab, root, charger, rate, g1, cost_e, cost_t,
                                          glo[flat], ghi[flat])
            arr_m = deps + cost_t
            soc_m = socs - cost_e
            with np.errstate(invalid="ignore"):
                good = np.isfinite(deps) & (soc_m >= reserve - _EPS)
                h_m = hv(nodes, soc_m)  # broadcast over the candidate kinds
                f_m = arr_m + h_m
                good &= alive(arr_m, h_m)
            cols = np.flatnonzero(good.any(axis=0))
            if not len(cols):
                continue
            good, arr_m, soc_m = good[:, cols], arr_m[:, cols], soc_m[:, cols]
            deps, socs, f_m = deps[:, cols], socs[:, cols], f_m[:, cols]
            pn_c, gi = nodes[cols], gi[cols]
            if len(deps) > 1:
                good = undominated(p, good, arr_m, soc_m, idx.charger[pn_c], idx.rate[pn_c])
            rk, ck = np.nonzero(good)
            for m, g, ar, so, de, sg, fv in zip(
                    pn_c[ck].tolist(), gi[ck].tolist(), arr_m[rk, ck].tolist(),
                    soc_m[rk, ck].tolist(), deps[rk, ck].tolist(), socs[rk, ck].tolist(),
                    f_m[rk, ck].tolist(), strict=True):
                push(m, g, ar, so, lid, de, sg, fv)

        return best, best_end, labels

    def _candidates(
        self, lab: Label, root: bool, charger: bool, rate: float, g1: float,
        cost_e: np.ndarray, cost_t: np.ndarray, lo: np.ndarray, hi: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Candidate (lift-off time, SoC) rows towards each (pad, free gap [lo, hi]) column.

        The departures of the module docstring, vectorised: d_lo, d_hi, and the times at which
        this pad's SoC reaches cv_knee + E, cv_knee and 1 strictly between them; a row holds
        infinity where its candidate does not exist. The root lifts off at once or not at all.
        """
        p = self.profile
        a, s = lab.arrive, lab.soc
        need = p.reserve + cost_e
        if root:
            arr = a + cost_t
            ok = (lo - _EPS <= arr) & (arr <= hi + _EPS) & (s - cost_e >= p.reserve - _EPS)
            return np.where(ok, a, np.inf)[None, :], np.full((1, len(cost_e)), s)
        enough = s >= need - _EPS
        if charger:
            first = np.where(enough, a, np.where(need <= 1.0 + _EPS,
                                                 a + charge_times(p, rate, s, need), np.inf))
        else:
            first = np.where(enough, a, np.inf)
        d_lo = np.maximum(first, lo - cost_t)
        d_hi = np.minimum(g1, hi - cost_t)
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(d_lo) & (d_lo <= d_hi + _EPS)
            row_lo = np.where(ok, d_lo, np.inf)
            row_hi = np.where(ok & np.isfinite(d_hi) & (d_hi > d_lo + _EPS), d_hi, np.inf)
        if not charger:
            n = len(cost_e)
            return np.stack([row_lo, row_hi]), np.full((2, n), s)
        xs, ts = self._curve(rate)
        t_s = float(np.interp(s, xs, ts))

        def soc_at(dep: np.ndarray) -> np.ndarray:
            with np.errstate(invalid="ignore"):
                return np.interp(t_s + (dep - a), ts, xs)

        soc_lo = np.where(d_lo > first, soc_at(row_lo), np.minimum(np.maximum(s, need), 1.0))
        deps = [row_lo, row_hi]
        socs = [soc_lo, soc_at(row_hi)]
        n = len(cost_e)
        for lev in (p.cv_knee + cost_e, np.full(n, p.cv_knee), np.ones(n)):
            t = a + (np.interp(lev, xs, ts) - t_s)
            with np.errstate(invalid="ignore"):
                use = ok & (s < lev) & (lev <= 1.0) & (d_lo + _EPS < t) & (t < d_hi - _EPS)
            deps.append(np.where(use, t, np.inf))
            socs.append(lev)
        return np.stack(deps), np.stack(socs)

    def _curve(self, rate: float) -> tuple[list[float], list[float]]:
        """T's breakpoints (SoC, seconds from empty) on a pad of ``rate``, from planners.energy."""
        got = self._curves.get(rate)
        if got is None:
            got = self._curves[rate] = breakpoints(self.profile, rate)
        return got
