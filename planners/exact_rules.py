"""The dominance rules, charging-curve helpers and trip floor of ``exact`` (planners.exact).

A touchdown (a1, s1) at a pad dominates (a2, s2) in the same free gap when a1 <= a2 and the
first, charging while it waits until a2, has at least s2 by then (planners.exact's module
docstring has the argument). ``undominated`` applies that rule to a whole expansion's
candidates at once; ``covers`` to one pair. The charging time T is piecewise linear with
breakpoints 0, cv_knee and 1, taken from planners.energy, so interpolating it is exact.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from planners.energy import DroneProfile, soc_after_charge, time_from_empty
from planners.plan import Request

_DOM = 1e-9  # dominance slack


def breakpoints(p: DroneProfile, rate: float) -> tuple[list[float], list[float]]:
    """T's breakpoints on a pad of ``rate``: SoC 0, cv_knee and 1, and planners.energy's T there."""
    xs = [0.0, p.cv_knee, 1.0]
    return xs, [time_from_empty(p, x, rate) for x in xs]


def charge_times(p: DroneProfile, rate: float, soc_from: float, soc_to: np.ndarray) -> np.ndarray:
    """Vectorised T(soc_to) - T(soc_from) on a pad of ``rate``.

    T is piecewise linear with breakpoints 0, cv_knee and 1, so interpolating planners.energy's
    own T at those breakpoints is exact and keeps the one energy model the only source.
    """
    xs, ts = breakpoints(p, rate)
    return np.maximum(np.interp(soc_to, xs, ts) - time_from_empty(p, soc_from, rate), 0.0)


def undominated(
    p: DroneProfile, good: np.ndarray, arr: np.ndarray, soc: np.ndarray, charger: np.ndarray,
    rate: np.ndarray,
) -> np.ndarray:
    """``good`` without the candidates that another candidate to the same pad dominates.

    Rows are departure kinds, columns pads; the rule is the one of ``covers``, vectorised.
    Of two equal candidates the lower row is kept.
    """
    xs, ts = breakpoints(p, 1.0)
    t_soc = np.interp(np.clip(soc, 0.0, 1.0), xs, ts) / rate  # T_m(soc) on each pad
    n = len(arr)
    arr = np.where(good, arr, np.inf)  # a candidate that is not good dominates nothing
    # All pairs at once: axis 0 the dominating row i, axis 1 the dominated row j, then pads.
    a_i, a_j = arr[:, None, :], arr[None, :, :]
    s_i, s_j = soc[:, None, :], soc[None, :, :]
    with np.errstate(invalid="ignore"):
        earlier = a_i <= a_j + _DOM
        more = (s_i >= s_j - _DOM) | (charger & (t_soc[:, None, :] + (a_j - a_i)
                                                 >= t_soc[None, :, :] - _DOM))
        tie = (a_i >= a_j - _DOM) & (s_i <= s_j + _DOM)
    later, other = _masks(n)
    beaten = good[:, None, :] & earlier & more & other & ~(later & tie)
    out: np.ndarray = good & ~beaten.any(axis=0)
    return out


@functools.cache
def _masks(n: int) -> tuple[np.ndarray, np.ndarray]:
    """For ``n`` rows: i > j (ties keep the lower row j) and i != j, as (n, n, 1) masks."""
    later = np.tril(np.ones((n, n), dtype=bool), -1)[:, :, None]
    return later, ~np.eye(n, dtype=bool)[:, :, None]


def covers(p: DroneProfile, charges: bool, rate: float, a1: float, s1: float, a2: float,
            s2: float) -> bool:
    """Whether touchdown (a1, s1) dominates (a2, s2) at one pad, in one gap, with a1 <= a2.

    The first can stay landed from a1 to a2, charging, and then has at least s2.
    """
    if s1 >= s2 - _DOM:
        return True
    if not charges:
        return False
    return soc_after_charge(p, s1, a2 - a1, rate) >= s2 - _DOM


def trip_floor(p: DroneProfile, req: Request, length: float, drain: float,
               max_rate: float) -> float:
    """A lower bound on the arrival of ``req`` over a trip of at least ``length`` metres.

    The flight at full speed (``drain`` SoC per second), the landings a battery of the
    request's SoC cannot avoid on it (or one or two more), and the charging at the fastest
    rate ``max_rate``, in CC only up to the knee (from the request's SoC and from the reserve
    at each landing), the rest at the CV rate: the exact search's h at the source, so a trial
    bound just above it is just above the optimum more often.
    """
    fly = length * drain / p.speed_mps
    usable = 1.0 - p.reserve - p.stop_soc
    short = max(fly + p.reserve - req.soc, 0.0)
    if short > 0 and (usable <= 0 or max_rate <= 0):
        return math.inf
    k0 = math.ceil(short / usable - 1e-12) if short > 0 else 0
    inv_cc = 1.0 / max_rate if max_rate > 0 else math.inf
    cc_here, cc_stop = max(p.cv_knee - req.soc, 0.0), max(p.cv_knee - p.reserve, 0.0)
    best = math.inf
    ks = [k0, k0 + 1, k0 + 2] if short > 0 else [0]
    gain = cc_stop - p.stop_soc  # the cost is convex in k: also try both sides of its kink
    if short > 0 and gain > 0:
        kink = (fly + p.reserve - req.soc - cc_here) / gain
        ks += [max(math.floor(kink), k0), max(math.ceil(kink), k0)]
    for k in ks:
        deficit = max(fly + p.reserve + k * p.stop_soc - req.soc, 0.0)
        cc = min(deficit, cc_here + k * cc_stop)
        charge = cc * inv_cc + (deficit - cc) * inv_cc / p.cv_slow if deficit > 0 else 0.0
        best = min(best, k * p.stop_s + charge)
    return req.depart_s + length / p.speed_mps + best


__all__ = ["breakpoints", "charge_times", "covers", "trip_floor", "undominated"]
