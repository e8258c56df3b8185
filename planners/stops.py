"""Where ``mixed`` lands on a fixed path: the stop DP and the detour ("ladder") DP.

Both assume the "just enough" policy (charge at each stop exactly what the next leg needs),
which is optimal for one charging rate without busy windows, and keep Pareto labels (time, SoC
on arrival) per position. ``choose_stops`` picks stops among a path's own chargers;
``detour_path`` also offers chargers next to both ends of a hop and splices the detours the best
stop set uses into the path. Busy windows are the LP's and the candidate stage's business
(planners.levels, planners.mixed).
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Sequence

import networkx as nx

from planners.energy import DroneProfile, flight_soc, time_from_empty
from planners.timeline import PathData


def choose_stops(
    graph: nx.Graph,
    profile: DroneProfile,
    data: PathData,
    soc0: float,
    *,
    banned: frozenset[int] = frozenset(),
) -> tuple[tuple[int, ...], tuple[float, ...]] | None:
    """The DP over path nodes: stops and lift-off SoCs under the "just enough" policy.

    Labels per node are (overhead seconds, SoC on arrival, back pointer), kept Pareto-optimal.
    Returns None when no stop set makes every leg fit the battery.
    """
    n = len(data.nodes) - 1
    E = data.cum_soc
    res, sc, stop_s = profile.reserve, profile.stop_soc, profile.stop_s
    rates: list[float | None] = []
    allowed: list[bool] = []
    for k, node in enumerate(data.nodes):
        pad = graph.nodes[node]["pad"]
        allowed.append(0 < k < n and pad.charger and k not in banned)
        rates.append(pad.charge_per_s)
    # label: (cost, arr, node, parent label index, soc_depart at parent)
    labels: list[tuple[float, float, int, int, float]] = []
    per_node: dict[int, list[int]] = {}
    best_final: tuple[float, int, float] | None = None
    if soc0 - E[n] >= res - 1e-12:
        return (), ()
    for j in range(1, n):
        if soc0 - E[j] - sc < res - 1e-12:
            break
        if allowed[j]:
            labels.append((stop_s, soc0 - E[j] - sc, j, -1, soc0))
            per_node.setdefault(j, []).append(len(labels) - 1)
    for i in range(1, n):
        for li in per_node.get(i, []):
            cost, arr, _, _, _ = labels[li]
            for j in range(i + 1, n + 1):
                leg = E[j] - E[i]
                need = leg + res + (sc if j < n else 0.0)
                if need > 1.0 + 1e-12:
                    break
                dep = max(arr, need)
                ch = (time_from_empty(profile, dep, rates[i])
                      - time_from_empty(profile, arr, rates[i]))
                if j == n:
                    total = cost + ch
                    if best_final is None or total < best_final[0]:
                        best_final = (total, li, dep)
                    continue
                if not allowed[j]:
                    continue
                new = (cost + ch + stop_s, dep - leg - sc, j, li, dep)
                keep = per_node.setdefault(j, [])
                if any(labels[o][0] <= new[0] + 1e-12 and labels[o][1] >= new[1] - 1e-12
                       for o in keep):
                    continue
                keep[:] = [o for o in keep
                           if not (new[0] <= labels[o][0] and new[1] >= labels[o][1])]
                labels.append(new)
                keep.append(len(labels) - 1)
    if best_final is None:
        return None
    _, li, dep = best_final
    stops: list[int] = []
    deps: list[float] = []
    while li >= 0:
        at, parent = labels[li][2], labels[li][3]
        stops.append(at)
        deps.append(dep)
        dep = labels[li][4]
        li = parent
    return tuple(reversed(stops)), tuple(reversed(deps))


def detour_path(
    graph: nx.Graph,
    profile: DroneProfile,
    path: Sequence[str],
    soc0: float,
    payload: float,
    *,
    per_hop: int = 3,
    spans: int = 1,
    adj: dict[str, set[str]] | None = None,
) -> list[str]:
    """``path`` with the detours that give the stop DP better places to land.

    A fixed path offers few rooftops to stop at, and the best split of a long trip often lands a
    little off it. For every hop u -> v (and every ``spans``-hop stretch), the ``per_hop``
    chargers w next to both ends (common neighbours) with the shortest detour u -> w -> v are
    offered as side stops ("ladder" DP: the same "just enough"
    labels over main and side positions, flight time counted); the detours that the best stop
    set uses are spliced into the path.
    """
    G = graph
    n = len(path) - 1
    if n < 2:
        return list(path)
    per_m = flight_soc(profile, 1.0, payload)
    speed = profile.speed_mps
    res, sc, stop_s = profile.reserve, profile.stop_soc, profile.stop_s
    cum = [0.0]
    for u, v in itertools.pairwise(path):
        cum.append(cum[-1] + float(G.edges[u, v]["length"]))
    on_path = set(path)
    # position: (entry index, exit index, length in, length out, node)
    pos: list[tuple[int, int, float, float, str]] = []
    for i in range(1, n):
        if G.nodes[path[i]]["pad"].charger:
            pos.append((i, i, 0.0, 0.0, path[i]))
    for span in range(1, spans + 1):
        for i in range(n - span + 1):
            u, v = path[i], path[i + span]
            direct = cum[i + span] - cum[i]
            gu, gv = G[u], G[v]
            side = []
            common = (adj[u] & adj[v]) if adj is not None else (set(gu) & set(gv))
            for w in common:
                pad = G.nodes[w]["pad"]
                if w in on_path or not pad.charger or pad.busy:
                    continue  # side offers are free chargers only: busy ones need the LP
                lin, lout = float(gu[w]["length"]), float(gv[w]["length"])
                side.append((lin + lout - direct, lin, lout, w))
            # Spread the offers along the hop: the shortest detour in each of ``per_hop`` bins
            # of where w lies between u and v, so that stops can fall anywhere along it.
            bins: dict[int, tuple[float, float, float, str]] = {}
            for item in side:
                f = item[1] / (item[1] + item[2]) if item[1] + item[2] > 0 else 0.5
                key = min(int(f * per_hop), per_hop - 1)
                if key not in bins or item < bins[key]:
                    bins[key] = item
            for _, lin, lout, w in bins.values():
                pos.append((i, i + span, lin, lout, w))
    if not pos:
        return list(path)
    pos.sort(key=lambda p: (p[0], p[1]))
    entries = [p[0] for p in pos]
    max_len = (1.0 - res) / per_m if per_m > 0 else math.inf
    rate = [G.nodes[p[4]]["pad"].charge_per_s for p in pos]
    # label: (cost s, soc on arrival, position, parent label)
    labels: list[tuple[float, float, int, int]] = []
    at: list[list[int]] = [[] for _ in pos]
    best: tuple[float, int] | None = None

    def add(q: int, cost: float, arr: float, parent: int) -> None:
        keep = at[q]
        for o in keep:
            if labels[o][0] <= cost + 1e-12 and labels[o][1] >= arr - 1e-12:
                return
        keep[:] = [o for o in keep if not (cost <= labels[o][0] and arr >= labels[o][1])]
        labels.append((cost, arr, q, parent))
        keep.append(len(labels) - 1)

    direct_len = cum[n]
    if direct_len * per_m <= soc0 - res + 1e-12:
        return list(path)
    for q, (ent, _, lin, _, _) in enumerate(pos):
        leg = cum[ent] + lin
        if leg * per_m + sc > soc0 - res + 1e-12:
            if cum[ent] * per_m > soc0:
                break
            continue
        add(q, leg / speed + stop_s, soc0 - leg * per_m - sc, -1)
    for p, (_, ex, _, lout, _) in enumerate(pos):
        if not at[p]:
            continue
        start = bisect.bisect_left(entries, ex)
        targets: list[tuple[int, float, bool]] = []
        for q in range(start, len(pos)):
            ent, _, lin, _, _ = pos[q]
            if ent == ex and pos[q][1] == ent and pos[p][0] == ex:
                continue  # same main node
            leg = cum[ent] - cum[ex] + lout + lin
            if cum[ent] - cum[ex] > max_len:
                break
            targets.append((q, leg, False))
        final = cum[n] - cum[ex] + lout
        if final <= max_len:
            targets.append((-1, final, True))
        for li in list(at[p]):
            cost, arr, _, _ = labels[li]
            for q, leg, last in targets:
                need = leg * per_m + res + (0.0 if last else sc)
                if need > 1.0 + 1e-12:
                    continue
                dep = max(arr, need)
                ch = (time_from_empty(profile, dep, rate[p])
                      - time_from_empty(profile, arr, rate[p]))
                total = cost + ch + leg / speed
                if last:
                    if best is None or total < best[0]:
                        best = (total, li)
                else:
                    add(q, total + stop_s, dep - leg * per_m - sc, li)
    if best is None:
        return list(path)
    chosen: dict[int, tuple[str, int]] = {}
    li = best[1]
    while li >= 0:
        ent, ex, _, _, w = pos[labels[li][2]]
        if ex != ent:
            chosen[ent] = (w, ex)
        li = labels[li][3]
    out = [path[0]]
    i = 0
    while i < n:
        if i in chosen:
            w, ex = chosen[i]
            out.append(w)
            i = ex
        else:
            i += 1
        out.append(path[i])
    return out


__all__ = ["choose_stops", "detour_path"]
