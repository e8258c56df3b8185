"""Back-end ``exact``: the reference optimum, a label-setting A* over (node, time, SoC).

The model is docs/energy.md and docs/plans.md. Between two landings the drone flies the shortest
path over the network (time and SoC are both proportional to length, so it is the fastest and the
cheapest). A *label* is a touchdown at a stop: node v, touchdown time a (= ``arrive_s``), SoC s
(= ``soc_arrive``), and the free gap [G0, G1] of v's pad that holds a (a stop's landed interval
must lie in one gap between busy windows; touching a window's endpoint is allowed). The source is
the root label: it lifts off at ``depart_s`` with the request's SoC and cannot charge or wait.

Dominance. Two touchdowns at v in the same gap, (a1, s1) and (a2, s2) with a1 <= a2, where
the first, staying landed and charging from a1 to a2, has at least s2 by a2 (on a pad without a
charger: s1 >= s2): the first can stay until any time the second can leave (its landed interval
[a1, d] stays inside the gap) and has at least the second's SoC at every such d (SoC after
charging is monotone in the start SoC and in the duration). So it dominates: every completion
of the second is a completion of the first. Labels in different gaps are not compared.

Which departures to try (the gas-station insight, with the CC-CV curve). From a label (v, a, s)
the drone may leave at any d in [a, G1]; f(d) = min(1, S_v(T_v(s) + d - a)) is its SoC then
(f(d) = s on a pad without charger), where T_v is the charging time from empty and S_v its
inverse. Fix the next stop m, reached over the shortest path: flight plus landing time c, SoC
cost E (flight plus ``stop_soc``), and one free gap [g0, g1] of m. Touchdown at m is
(d + c, f(d) - E); it is feasible for d in [d_lo, d_hi] with d_lo = max(a, the first d with
f(d) >= reserve + E, g0 - c) and d_hi = min(G1, g1 - c). What the rest of the plan can do from
m is described by the best SoC it can have when leaving m at each time d': over the feasible d
<= d' - c, maximise S_m(T_m(f(d) - E) + d' - c - d), i.e. maximise
g(d) = T_m(f(d) - E) - d (S_m is increasing). g is piecewise linear: its slope is
f'(d) T_m'(f(d) - E) - 1, which changes only where f changes slope (f(d) = knee, f(d) = 1) or
where T_m does (f(d) - E = knee). A piecewise-linear function on an interval has its maximum at
an end or at a breakpoint, so one of these departures is as good as any other, for every d':

    d_lo;  d_hi (when finite);  f(d) = cv_knee;  f(d) = 1;  f(d) = cv_knee + E.

d_lo covers "charge just enough to land at m with the reserve" (the classic gas-station
choice, and "charge nothing" when the SoC already suffices) and "charge until m stops being
busy" (the busy-window interaction: the waiting that a busy pad ahead forces is spent charging
here, since charging is never worse than waiting while below full). d_hi covers "stay until
this pad becomes busy" and "arrive at m as its gap closes". cv_knee + E is "arrive at m exactly
at the knee" (beyond it m's own charging slows, so buying more here can pay), cv_knee and 1 are
this pad's own slope changes. To the destination the only choice is the earliest d with
f(d) >= reserve + E_dest (nothing happens after arrival). Every label is expanded with these
departures to every node in range; by induction along any optimal plan, each of its touchdowns
is matched or dominated by a generated label (the frontier at m of the generated labels equals
the frontier of all departures from v, for every d'), and the search returns its arrival.

The one exception is the maximiser at the right end d = d' - c, a "touch-and-go" at m (landing
and lifting off at once, no wait, no charge). It is generated when d' - c is itself one of the
candidates above; it is not generated when its timing is set further downstream, i.e. when the
landing at m is used as a hover, burning ``stop_s`` only so that a later pad is free by then.
docs/plans.md has stops "to charge or to wait" and no hovering, so this search is exact over plans
whose stops charge or wait (and over touch-and-goes at candidate times), which is the model's
reading used throughout (see also planners/verify.py, which accepts either).

A* and termination. Labels are popped by a + h, with h an admissible lower bound on the time
left from a touchdown (node, SoC s): the time to the destination at full speed over the
distance left, plus the landings a full battery there cannot avoid on it (k of them, each
``stop_s``), plus the charging of the SoC still missing (that distance's energy, the reserve
and k x ``stop_soc``, minus s) at the fastest pad rate of the network: in CC only up to the
knee (from s here, from the reserve at each of the k later stops), the rest at the CV rate; the
minimum over every number of landings from k up is taken, since more stops can buy more CC
charging: that time is convex in the count, so k, k + 1, k + 2 and the two counts next to its
kink (where the CC room covers the SoC missing) hold the minimum. The distance left is the
shortest path to the destination over the network the search flies on (never less than the
straight line, all the weighted pass uses): every completion flies at least that far. Every
term is at most what any completion spends, so h is admissible. On trips of many landings
(where that bound is loosest: every landing there must sit on a rooftop, within a battery of
the last, and charge above the knee costs more) h is instead the reverse search over landings
of planners.exact_bound, taken no lower than the flight left: H(v), the least sum over hop
paths to the destination (each hop its network length, planners.exact_hops) of flight,
landing and the charging c(e) each hop implies, minus the charging the touchdown's own SoC
stands for (admissible by a telescoping sum over the charge curve; its proof is there). It
drops the rooftops no plan before the bound can land on, gives infinity where no hop path
reaches the destination (energy-infeasible labels are never pushed), and its value at the
source is a floor on the trip. The search stops when the
best arrival found is no later than the smallest a + h left (A* optimality with an admissible
h; labels are never closed, only dominated).

Bounds. A search may be given a bound B and then drops every label whose a + h >= B, and every
rooftop that no plan arriving before B can fly over or land on: a plan flying over x flies at
least the straight lines source -> x -> destination, length L, so it arrives no earlier than
L / speed plus the charging of L's energy, the reserve (and ``stop_soc`` when it lands at x)
less the starting SoC at the fastest rate (plus ``stop_s`` when it lands). The rooftops left,
when they are few, form a subnetwork whose own shortest paths the search then uses (computed
per search, much cheaper than the full tables): every plan arriving before B flies only over
them, so its hops are shortest paths there too, and every distance there is a real path's.
Pruning by B never removes a label of a plan arriving before B. Once the hop table is built
(planners.exact_hops) its rows serve as the reach tables instead, with the whole network's
distances, while h keeps the subnetwork's: a leg shorter than its path in the subnetwork flies
over a rooftop outside it, so every plan using it arrives after B (h may overrate it: such a
label is only pruned sooner), and a label it dominates has no completion before B either.
Hence a search bounded by B that finds an arrival below B has found the optimum, and one that
finds none has proved that no plan beats B.

Which bounds. First trial bounds just above a floor on the trip (h at the source over the
largest trial's subnetwork): 8 % and 20 % above it, both on that one subnetwork
(``trials``); most requests end in the first, on a subnetwork of a few hundred rooftops. On
long trips one reverse search over landings, for the first trial's bound, serves the trials
up to it, and a trial 2 % above its floor (``hop_trial``) goes first. If
none does, the earliest arrival a trial found (a real plan) bounds the last search; if none
found any, incumbents: the ``paper`` heuristic's plan, then the same search with the
straight-line h inflated 1.5-fold (weighted A*: quick, within 1.5 x the optimum and usually
optimal), bounded by the first; the A* run bounded by the better of the two then proves or
improves it. ``max_labels`` caps the work; hitting it returns an ``Infeasible`` that says so,
never a silent answer.

Shared with ``paper`` (planners.search): node arrays, flat free gaps, cached reach tables
(cut to the request's leg range where that is well short of the empty drone's:
planners.exact_reach).
Expansion is vectorised (a column per pad and gap, a row per departure; planners.exact_rules).
"""

from __future__ import annotations

import itertools
import math
from typing import Any

from planners.energy import DroneProfile
from planners.exact_reach import RangeReach
from planners.exact_rules import trip_floor
from planners.exact_search import HopBound, Label, LabelSearch, lower_bound
from planners.paper import PaperPlanner
from planners.plan import Infeasible, Plan, PlanResult, Request, Stop
from planners.registry import register
from planners.search import (
    INF,
    NetworkIndex,
    check_request,
    deadline_reason,
    diagnose,
    network_index,
)
from planners.timeline import assemble, landing, stay, timed


class ExactPlanner:
    """The reference optimum on one network and profile.

    ``max_labels`` caps the labels of one search (then an ``Infeasible`` says so);
    ``upper_bound`` turns the bounds (trials, then paper and weighted A*) on or off; ``trials``
    are the trial bounds' margins over the trip's floor; ``weight`` is the weighted A*'s
    inflation (at most 1: no weighted pass); ``subnetwork`` is the largest share of the
    rooftops a bound may leave for the search to use a subnetwork's tables (0: always the full
    ones); ``hops`` adds the reverse search over landings (planners.exact_bound) to the bound
    on trips that need more than ``hop_landings`` landings (below, it costs more than it saves),
    and a first trial ``hop_trial`` above its floor; ``network_hops`` gives that search the
    hops' network lengths (planners.exact_hops, built once per network) instead of straight
    lines, and its rows to the search as reach tables. None of them changes the answer, only
    how fast it comes.
    """

    name = "exact"

    def __init__(
        self, graph: Any, profile: DroneProfile, *, max_labels: int = 2_000_000,
        upper_bound: bool = True, weight: float = 1.5, subnetwork: float = 0.5,
        trials: tuple[float, ...] = (0.08, 0.2), hops: bool = True, hop_landings: float = 3.0,
        hop_trial: float = 0.02, network_hops: bool = True,
    ) -> None:
        self.idx: NetworkIndex = network_index(graph, profile)
        self.profile = profile
        self.max_labels = max_labels
        self.upper_bound = upper_bound
        self.weight = weight
        self.subnetwork = subnetwork
        self.trials = trials
        self.hop_trial = hop_trial
        self._paper = PaperPlanner(graph, profile)
        self._ranged = RangeReach(self.idx, rows=network_hops)
        self._labels = LabelSearch(self.idx, profile, hops=hops, min_landings=hop_landings,
                                   network_hops=network_hops)
        self.last_labels = 0  # labels the last ``plan`` expanded, over all its searches

    def plan(self, request: Request) -> PlanResult:
        """The earliest-arrival plan for ``request``, or why there is none."""
        return timed(self.name, request, self._plan)

    def prepare(self) -> None:
        """Build the hop table (planners.exact_hops) now, once per network: a long trip's
        first plan would build it otherwise (seconds on a city of thousands of rooftops)."""
        self._labels.prepare()

    # -- the search ---------------------------------------------------------------------------

    def _plan(self, req: Request) -> Plan | Infeasible:
        idx = self.idx
        self.last_labels = 0
        bad = check_request(idx, req, self.name)
        if bad is not None:
            return bad
        src, dst = idx.index[req.source], idx.index[req.destination]
        if src == dst:
            return stay(self.name, req)
        # Trial bounds just above a lower bound on the arrival: a search bounded by B that finds
        # an arrival below B has proved it optimal (everything it pruned could not beat B).
        # A trial that finds only a later arrival leaves it as the incumbent for the last search.
        base = self._trip_floor(req, src, dst)
        incumbent = INF
        steps = self.trials if self.upper_bound and math.isfinite(base) else ()

        def at(step: float) -> float:
            return req.depart_s + (base - req.depart_s) * (1 + step) + 1e-9

        # One subnetwork for every trial, the largest trial's: a search bounded by B may use
        # the tables of any subnetwork that holds every rooftop a plan before B can use (its
        # distances are real paths, no longer than the smaller one's), and the trials then
        # share the reach tables they compute instead of each building its own.
        shared = self._reach_for(req, src, dst, at(max(steps))) if steps else None
        top = at(max(steps)) if steps else INF
        if shared is not None and shared[1] is not None:
            # Every plan either stays in the subnetwork, so flies at least its distance to the
            # destination, or arrives after ``top``: the floor on that distance holds below it.
            on_net = float(shared[1](dst)[src])
            if math.isfinite(on_net) and on_net > idx.straight(src, dst):
                base = min(self._trip_floor(req, src, dst, on_net), top)
        # The reverse search over landings for the first trial serves every trial up to it (its
        # H bounds every plan before that bound), and its floor, a tight one on long trips, puts
        # a trial just above it first.
        bounds = [min(at(step), top) for step in steps]
        hops = self._labels.hop_bound(req, src, dst, bounds[0], shared) if steps else None
        if hops is not None and math.isfinite(hops.floor):
            first = hops.floor + (hops.floor - req.depart_s) * self.hop_trial + 1e-9
            bounds = [b for b in [first] if b < bounds[0]] + bounds
        for trial in bounds:
            if trial >= incumbent:
                break
            tables = shared if shared is not None else self._reach_for(req, src, dst, trial)
            found = self._search(req, src, dst, weight=1.0, bound=trial, tables=tables,
                                 hops=hops)
            if isinstance(found, Infeasible):
                return found
            if found[1] is not None:
                if found[0] < trial:
                    return self._answer(req, found, dst, tables)
                incumbent = min(incumbent, found[0])
            if trial >= top:
                break
        bound = INF
        if math.isfinite(incumbent):
            bound = incumbent * (1 + 1e-9) + 1e-9
        elif self.upper_bound:
            # Incumbents (see the module docstring): the paper heuristic's plan, then weighted
            # A* bounded by it; the better arrival prunes the exact search.
            heur = self._paper.plan(req)
            first = heur.arrive_s * (1 + 1e-9) + 1e-9 if isinstance(heur, Plan) else INF
            bound = first
            if self.weight > 1.0:
                # Only an incumbent: the straight-line heuristic (no network distances) will do.
                got = self._search(req, src, dst, weight=self.weight, bound=first,
                                   tables=(self._reach_for(req, src, dst, first)[0], None))
                if isinstance(got, Infeasible):
                    return got
                if got[1] is None and first == INF:
                    # Nothing pruned that search (no incumbent), so it saw every undominated
                    # label: there is no plan at all.
                    return Infeasible(planner=self.name, reason=diagnose(idx, req))
                bound = min(got[0] * (1 + 1e-9) + 1e-9, first)
        tables = self._reach_for(req, src, dst, bound)
        found = self._search(req, src, dst, weight=1.0, bound=bound, tables=tables)
        if isinstance(found, Infeasible):
            return found
        return self._answer(req, found, dst, tables)

    def _answer(
        self, req: Request,
        found: tuple[float, tuple[int, float, float] | None, list[Label]], dst: int,
        tables: tuple[Any, Any],
    ) -> Plan | Infeasible:
        """The plan of a finished search, or why there is none."""
        idx = self.idx
        best, best_end, labels = found
        if best_end is None:
            return Infeasible(planner=self.name, reason=diagnose(idx, req))
        if req.deadline_s is not None and best > req.deadline_s + 1e-9:
            return Infeasible(planner=self.name, reason=deadline_reason(req, best))
        return self._build(req, labels, best_end, dst, best, tables[0])

    def _trip_floor(self, req: Request, src: int, dst: int, length: float | None = None) -> float:
        """``trip_floor`` of this network: ``length`` defaults to the straight line."""
        idx = self.idx
        if length is None:
            length = idx.straight(src, dst)
        return trip_floor(self.profile, req, length, idx.drain(req.payload_kg), idx.max_rate)

    def _reach_for(self, req: Request, src: int, dst: int, bound: float) -> tuple[Any, Any]:
        """The reach tables for a search bounded by ``bound``: the full cached ones, or those
        of the subnetwork that can still beat ``bound`` when that is small (a few hundred
        rooftops around the straight line, typically)."""
        idx = self.idx
        # No leg between landings flies further than a full battery with this payload.
        per_m = idx.drain(req.payload_kg) / self.profile.speed_mps
        legs = (1.0 - self.profile.reserve) / per_m
        if not math.isfinite(bound) or self.subnetwork <= 0:
            return self._ranged.tables(legs), idx.distances_from
        keep = lower_bound(idx, self.profile, req, src, dst, stop=False) < bound
        keep[src] = keep[dst] = True
        if keep.sum() > self.subnetwork * len(keep):
            return self._ranged.tables(legs), idx.distances_from
        reach, distances = idx.reach_within(keep, legs)
        if self._ranged.table() is not None:
            # The hop table's rows cost no search; their legs may leave the subnetwork, which
            # only plans that cannot beat the bound do (module docstring, "Bounds").
            return self._ranged.tables(legs), distances
        return reach, distances

    def _search(
        self, req: Request, src: int, dst: int, *, weight: float, bound: float,
        tables: tuple[Any, Any] | None = None, hops: HopBound | None = None,
    ) -> tuple[float, tuple[int, float, float] | None, list[Label]] | Infeasible:
        """One label search (planners.exact_search) with this planner's label cap."""
        got = self._labels.run(req, src, dst, weight=weight, bound=bound, tables=tables,
                               max_labels=self.max_labels, name=self.name, hops=hops)
        if not isinstance(got, Infeasible):
            self.last_labels += len(got[2])
        return got

    # -- the answer ---------------------------------------------------------------------------

    def _build(
        self, req: Request, labels: list[Label], end: tuple[int, float, float], dst: int,
        arrival: float, reach: Any,
    ) -> Plan:
        """Walk the labels back into a plan."""
        idx, p = self.idx, self.profile
        lid, dep, dep_soc = end
        chain: list[tuple[Label, float, float]] = []  # (label, its lift-off, its lift-off SoC)
        while lid >= 0:
            lab = labels[lid]
            chain.append((lab, dep, dep_soc))
            dep, dep_soc, lid = lab.dep, lab.dep_soc, lab.parent
        chain.reverse()
        stops: list[Stop] = []
        path: list[int] = [chain[0][0].node]
        for k, (lab, lift, lift_soc) in enumerate(chain):
            nxt = chain[k + 1][0].node if k + 1 < len(chain) else dst
            path += reach(lab.node).path_to(nxt)[1:]
            if k == 0:
                continue
            stops.append(landing(p, idx.ids[lab.node], arrive_s=lab.arrive, soc_arrive=lab.soc,
                                 soc_depart=lift_soc, charge_per_s=float(idx.rate[lab.node]),
                                 depart_s=lift))
        length = sum(float(idx.csr[a, b]) for a, b in itertools.pairwise(path))
        last = chain[-1]
        dd = reach(last[0].node).distance_to(dst)
        soc_end = last[2] - dd * idx.drain(req.payload_kg) / p.speed_mps
        return assemble(self.name, req, [idx.ids[i] for i in path], stops, arrive_s=arrival,
                        flight_s=length / p.speed_mps, soc_arrive=soc_end)


@register("exact", "reference optimum: label-setting A* over (node, time, SoC), exact CC-CV")
def make_exact(graph: Any, profile: DroneProfile) -> ExactPlanner:
    """The ``exact`` back-end for ``graph`` and ``profile``."""
    return ExactPlanner(graph, profile)


__all__ = ["ExactPlanner", "make_exact"]
