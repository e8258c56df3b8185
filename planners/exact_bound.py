"""A reverse search over landings for ``exact``: the time a touchdown still needs, per node.

Telescoping the charging. Take any plan from a touchdown at v with SoC s (the root: lift-off
from the source) to the destination, landing at u_1 .. u_k, leaving each landing i (v is i = 0)
with x_i and flying a hop of SoC cost e_i (its flight, plus ``stop_soc`` when it ends in a
landing). Its charging time is sum_i T_i(x_i) - T_i(y_i), y_i the SoC it lands with there
(y_0 = s), T_i pad i's charging time from empty. With T the curve at the fastest rate any plan
may use, T_i(x) - T_i(y) >= T(x) - T(y), and since y_{i+1} = x_i - e_i the sum telescopes:

    sum_i [T(x_i) - T(x_i - e_i)] + T(y_end) - T(s)  >=  sum_i c(e_i) - (T(s) - T(reserve)),

with c(e) = T(reserve + e) - T(reserve): T is convex (CC then CV) and every landing and the
arrival keep the reserve, so T(x) - T(x - e) >= c(e). The time from the touchdown is then at
least sum_i w_i - (T(s) - T(reserve)), where a hop of length d into a landing costs
w = d / speed + ``stop_s`` + c(d x drain + ``stop_soc``) and the last hop w = d / speed +
c(d x drain); a hop is possible only within a full battery (e + reserve <= 1). Busy windows only
add waiting. So H(v), the least sum of w over hop paths v -> destination, gives the admissible
bound H(v) - (T(s) - T(reserve)); on plans that land at the reserve and charge in CC (the slow
drones' optimum, typically) it is exact up to the hop lengths.

Hop lengths. A hop flies at least the shortest path between its two rooftops over the
network: the hop table (planners.exact_hops) holds it for every pair within a battery's reach,
built once per network. Without the table a hop's length is bounded below without a search:
at least the straight line between the two rooftops and, by the triangle inequality over the
network, at least the difference of their network distances to the destination (and to the
source when given). H is one Dijkstra (scipy) over the rooftops that a plan beating the
search's bound may land on, from the destination backwards, with these lengths; the landings of
every plan before the bound are among them, so H bounds every such plan (the label search
drops the others anyway). A node outside that set has H = infinity: no plan before the bound
lands there, and no hop path at all means that no SoC there reaches the destination.

Which rooftops. Any plan landing at u flies at least ds(u) + dn(u) (network distances from the
source and to the destination); every hop into a landing costs at least ``lam`` seconds per
metre and the last one at least ``lam_last`` (``per_metre``), so the plan arrives no earlier
than depart + lam (ds(u) + dn(u)) - (lam - lam_last) x (the longest last hop) - (T(s0) -
T(reserve)). Rooftops where that is not below the bound are left out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from planners.energy import DroneProfile, time_from_empty
from planners.exact_hops import HopTable

INF = math.inf
_SLACK = 1e-7  # seconds taken off H: float sums over many hops never exceed it


@dataclass(frozen=True, slots=True)
class HopCosts:
    """Per-hop costs of one search: drain per metre, the fastest rate, the hop ranges."""

    profile: DroneProfile
    per_m: float  # SoC per metre with the request's payload
    rate: float  # the fastest charging rate a plan before the bound may use

    @property
    def hop_m(self) -> float:
        """The longest hop into a landing (a full battery, the reserve and ``stop_soc`` kept)."""
        p = self.profile
        return max(1.0 - p.reserve - p.stop_soc, 0.0) / self.per_m

    @property
    def last_m(self) -> float:
        """The longest hop into the destination."""
        return (1.0 - self.profile.reserve) / self.per_m

    def curve(self, soc: np.ndarray | float) -> np.ndarray:
        """T at the fastest rate (seconds from empty), vectorised; SoC clipped to [0, 1].

        T is piecewise linear with breakpoints 0, cv_knee and 1 (planners.energy), so
        interpolating planners.energy's own T there is exact."""
        p = self.profile
        xs = (0.0, p.cv_knee, 1.0)
        ts = [time_from_empty(p, x, self.rate) for x in xs]
        return np.asarray(np.interp(soc, xs, ts), dtype=float)

    def charge(self, e: np.ndarray) -> np.ndarray:
        """c(e) = T(reserve + e) - T(reserve): the least charging a hop of cost e implies."""
        res = self.profile.reserve
        out: np.ndarray = self.curve(res + e) - time_from_empty(self.profile, res, self.rate)
        return out

    def credit(self, soc: np.ndarray | float) -> np.ndarray:
        """T(s) - T(reserve): the charging a touchdown's own SoC stands for."""
        res = self.profile.reserve
        out: np.ndarray = self.curve(soc) - time_from_empty(self.profile, res, self.rate)
        return out

    def hop_weights(self, d: np.ndarray, *, last: bool) -> np.ndarray:
        """``weights`` of hops all into a landing (or all into the destination), infinity beyond
        the longest hop. w is piecewise linear in d and convex (c is: charging above the knee
        is never faster, ``cv_slow`` <= 1), so it is the larger of its two pieces' lines,
        through breakpoints evaluated by ``weights``, taken 1e-11 lower (relative) so that the
        lines' rounding never puts a hop above ``weights``."""
        p = self.profile
        e0 = 0.0 if last else p.stop_soc
        top = (1.0 + 1e-12 - p.reserve - e0) / self.per_m  # ``weights``' own feasibility test
        if not top >= 0:
            return np.full(len(d), INF)
        knee = (p.cv_knee - p.reserve - e0) / self.per_m
        xs = np.array([0.0, knee, top] if 0.0 < knee < top else [0.0, top])
        ws = self.weights(xs, np.full(len(xs), last))
        out: np.ndarray = ws[0] + (ws[1] - ws[0]) / xs[1] * d if xs[1] > 0 \
            else np.full(len(d), float(ws[0]))
        if len(xs) == 3:
            np.maximum(out, ws[1] + (ws[2] - ws[1]) / (xs[2] - xs[1]) * (d - xs[1]), out=out)
        out *= 1.0 - 1e-11
        out[d > top] = INF
        return out

    def weights(self, d: np.ndarray, last: np.ndarray) -> np.ndarray:
        """w of hops of length ``d`` (into the destination where ``last``); inf: too long."""
        p = self.profile
        e = d * self.per_m + np.where(last, 0.0, p.stop_soc)
        w = d / p.speed_mps + np.where(last, 0.0, p.stop_s) + self.charge(e)
        out: np.ndarray = np.where(e + p.reserve <= 1.0 + 1e-12, w, INF)
        return out

    def per_metre(self) -> tuple[float, float]:
        """(lam, lam_last): the least w per metre of a hop into a landing, and of the last hop.

        w(d) / d over hops into a landing is (a + b d) / d on each linear piece of c, so its
        least value is at a piece's end: the hop that arrives with the reserve after charging
        to the knee, or the longest hop. The last hop costs at least 1 / speed + drain / rate.
        """
        p = self.profile
        lam_last = 1.0 / p.speed_mps + self.per_m / self.rate
        ds = [self.hop_m]
        kink = (p.cv_knee - p.reserve - p.stop_soc) / self.per_m
        if 0 < kink < self.hop_m:
            ds.append(kink)
        if self.hop_m <= 0:
            return lam_last, lam_last
        arr = np.array(ds)
        lam = float(np.min(self.weights(arr, np.zeros(len(arr), dtype=bool)) / arr))
        return min(lam, INF), lam_last


def hop_potential(
    xyz: np.ndarray, costs: HopCosts, *, dst: int, to_dst: np.ndarray,
    from_src: np.ndarray | None, stops: np.ndarray, max_pairs: int,
    table: HopTable | None = None, subnetwork: bool = True,
) -> np.ndarray | None:
    """H per node (module docstring): least sum of hop costs to ``dst`` landing only on
    ``stops`` (a bool mask), infinity elsewhere and where no hop path exists.

    ``to_dst`` / ``from_src``: lower bounds on each node's network distance to the destination
    and from the source (``from_src`` may be None). ``table``: every pair of rooftops a hop
    may join with its network distance (planners.exact_hops), the hop lengths, with
    ``to_dst`` and ``from_src`` used only when ``subnetwork`` says they are a subnetwork's
    (the network's own are no tighter than those distances); without it, the pairs within a
    hop's reach in a straight line, and None when they would exceed ``max_pairs`` (too costly
    to be worth it): the caller keeps its other bound.
    """
    if table is not None:
        got = _network_potential(costs, dst=dst, to_dst=to_dst if subnetwork else None,
                                 from_src=from_src if subnetwork else None, stops=stops,
                                 table=table)
        if got is not None:
            return got
    nodes = np.flatnonzero(stops)
    nodes = np.concatenate([nodes[nodes != dst], [dst]])
    n = len(nodes)
    radius = costs.last_m
    if n < 2 or not math.isfinite(radius):
        return None
    pts = xyz[nodes]
    # A cheap estimate of the pairs first: the rooftops per disc of the hop radius.
    span = np.ptp(pts[:, :2], axis=0)
    area = max(float(span[0]) * float(span[1]), 1.0)
    if n * n * min(math.pi * radius * radius / area, 1.0) > 2 * max_pairs:
        return None
    near = cKDTree(pts).query_pairs(radius * (1 + 1e-12), output_type="ndarray")
    if len(near) > max_pairs:
        return None
    # A hop costs the same both ways but for the last one, into the destination (the last
    # index, so always b): one undirected edge per pair, searched from the destination.
    a, b = near[:, 0], near[:, 1]
    d = np.linalg.norm(pts[a] - pts[b], axis=1)
    dn = to_dst[nodes]
    d = np.maximum(d, np.abs(dn[a] - dn[b]))
    if from_src is not None:
        ds = from_src[nodes]
        with np.errstate(invalid="ignore"):
            d = np.maximum(d, np.nan_to_num(np.abs(ds[a] - ds[b]), nan=0.0, posinf=0.0))
    w = costs.weights(d, b == n - 1)
    keep = np.isfinite(w)
    # The tiny offset keeps zero-cost hops as edges (scipy drops explicit zeros); _SLACK
    # undoes it.
    graph = csr_matrix((w[keep] + 1e-12, (a[keep], b[keep])), shape=(n, n))
    h = dijkstra(graph, directed=False, indices=n - 1)
    out = np.full(len(xyz), INF)
    out[nodes] = np.maximum(h - _SLACK, 0.0)
    return out


def _network_potential(
    costs: HopCosts, *, dst: int, to_dst: np.ndarray | None, from_src: np.ndarray | None,
    stops: np.ndarray, table: HopTable,
) -> np.ndarray | None:
    """``hop_potential`` over the hop table's pairs (sorted by a, then b) with their network
    distances: both ways but for the hop into ``dst``, which only ends a path. ``to_dst`` /
    ``from_src`` only where they may exceed those distances' differences (a subnetwork's)."""
    use = stops.copy()
    use[dst] = True
    got = table.among(use, costs.last_m)
    if got is None:
        return None
    a, b, d = got
    for far in (to_dst, from_src):
        if far is not None:
            with np.errstate(invalid="ignore"):
                d = np.maximum(d, np.nan_to_num(np.abs(far[a] - far[b]), nan=0.0, posinf=0.0))
    # Too long a hop weighs infinity: an edge that never relaxes. The tiny offset keeps
    # zero-cost hops as edges (scipy drops explicit zeros).
    w = costs.hop_weights(d, last=False)
    into = np.flatnonzero((a == dst) | (b == dst))
    w[into] = costs.hop_weights(d[into], last=True)
    w += 1e-12
    n = len(use)
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(a, minlength=n), out=indptr[1:])
    graph = csr_matrix((w, b, indptr), shape=(n, n))
    h = dijkstra(graph, directed=False, indices=dst)
    out = np.full(n, INF)
    out[use] = np.maximum(h[use] - _SLACK, 0.0)
    return out


def root_floor(
    xyz: np.ndarray, costs: HopCosts, pot: np.ndarray, *, src: int, dst: int,
    to_dst: np.ndarray, soc0: float, depart: float,
) -> float:
    """A lower bound on the arrival of every plan before the bound, from the source's first
    hop (it lifts off with ``soc0``, no charging) and H; infinity when none is possible."""
    nodes = np.flatnonzero(np.isfinite(pot))
    if not len(nodes):
        return INF
    d = np.maximum(np.linalg.norm(xyz[nodes] - xyz[src], axis=1),
                   np.abs(to_dst[nodes] - to_dst[src]))
    last = nodes == dst
    w = costs.weights(d, last)
    p = costs.profile
    e = d * costs.per_m + np.where(last, 0.0, p.stop_soc)
    w = np.where(soc0 - e >= p.reserve - 1e-12, w, INF)
    total = float(np.min(w + pot[nodes]))
    return depart + total - float(costs.credit(soc0))


def via_floor(
    costs: HopCosts, *, depart: float, soc0: float, to_dst: np.ndarray, from_src: np.ndarray,
) -> np.ndarray:
    """A lower bound on the arrival of any plan that lands at each node (module docstring).

    ``to_dst`` / ``from_src``: lower bounds on the network distances (straight lines will do).
    """
    lam, lam_last = costs.per_metre()
    spare = (lam - lam_last) * costs.last_m
    out: np.ndarray = (depart - float(costs.credit(soc0)) - spare
                       + lam * (from_src + to_dst))
    return out


__all__ = ["HopCosts", "hop_potential", "root_floor", "via_floor"]
