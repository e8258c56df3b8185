"""Line-of-sight geometry: obstacles, candidate segments and their corridor pieces as arrays.

The exact rule of ``maps.network`` (a building or zone blocks a segment when its band
[min_height - c, height + c] holds the flight line's height somewhere its footprint meets the
corridor) evaluated over arrays of (corridor piece, obstacle) pairs with shapely 2, numpy and
STRtrees, never pair by pair in Python. Each obstacle has its own floor (``lo``): a building part
or a raised structure above the flight line does not block it. ``maps.network`` explains the
passes and how they stay exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely
from shapely import STRtree

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
GeomArray = npt.NDArray[np.object_]

# Roof points closer than this in xy are treated as one point (a vertical segment).
DEGENERATE_XY_M = 1e-9
# How many tiers of height-pruned STRtrees the buildings are split into.
_HEIGHT_TIERS = 8


@dataclass(frozen=True, slots=True)
class Obstacles:
    """Obstacles of one kind as arrays: geometry, a bounding disc and the band they occupy."""

    geoms: GeomArray  # prepared
    cx: FloatArray  # bounding disc: every vertex is within r of (cx, cy)
    cy: FloatArray
    r: FloatArray
    lo: FloatArray  # band floor (may be -inf)
    hi: FloatArray  # band ceiling (may be +inf)
    strict: BoolArray  # True: open band (buildings), False: closed band (no-fly zones)
    edges: FloatArray  # (E, 4): x0, y0, x1, y1 of every boundary edge, obstacle by obstacle
    edge_start: IntArray  # (n + 1,): obstacle k's edges are edges[edge_start[k]:edge_start[k+1]]

    @classmethod
    def of(cls, geoms: GeomArray, lo: FloatArray, hi: FloatArray, *, strict: bool) -> Obstacles:
        """Obstacles from their geometry and band, with bounding discs from their bounds."""
        shapely.prepare(geoms)
        b = shapely.bounds(geoms).reshape(-1, 4)
        cx, cy = (b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2
        r = np.hypot(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]) / 2
        # Boundary edges: consecutive vertices of each ring (rings are closed).
        lines, owner = shapely.get_parts(shapely.boundary(geoms), return_index=True)
        coords, line = shapely.get_coordinates(lines, return_index=True)
        same = line[1:] == line[:-1]
        edges = np.column_stack([coords[:-1][same], coords[1:][same]]).reshape(-1, 4)
        count = np.bincount(owner[line[1:][same]], minlength=len(geoms)) if len(owner) else (
            np.zeros(len(geoms), dtype=np.int64))
        edge_start = np.concatenate([[0], np.cumsum(count)]).astype(np.int64)
        return cls(geoms=geoms, cx=cx, cy=cy, r=r, lo=lo, hi=hi,
                   strict=np.full(len(geoms), strict, dtype=bool), edges=edges,
                   edge_start=edge_start)

    def __add__(self, other: Obstacles) -> Obstacles:
        """Both kinds in one set of arrays: ``other``'s indices follow ours."""
        fields = ("geoms", "cx", "cy", "r", "lo", "hi", "strict", "edges")
        joined = {f: np.concatenate([getattr(self, f), getattr(other, f)]) for f in fields}
        return Obstacles(**joined, edge_start=np.concatenate(
            [self.edge_start[:-1], other.edge_start + len(self.edges)]))


@dataclass(frozen=True, slots=True)
class Segments:
    """A chunk of candidate segments as arrays (indices into the building arrays)."""

    a: IntArray
    b: IntArray
    ax: FloatArray
    ay: FloatArray
    dx: FloatArray
    dy: FloatArray
    length: FloatArray  # xy length
    za: FloatArray
    zb: FloatArray
    width_m: float


@dataclass(frozen=True, slots=True)
class Pieces:
    """Pieces [s0, s1] of some segments, with their corridor pieces and height ranges."""

    seg: IntArray  # position of each piece's segment in ``Segments``
    s0: FloatArray
    s1: FloatArray
    zlo: FloatArray
    zhi: FloatArray
    geoms: GeomArray


def witnessed(
    seg: Segments,
    wx: float,
    wy: float,
    wr: float,
    lo: float,
    hi: float,
    *,
    strict: bool,
) -> BoolArray:
    """Per segment: does it surely meet the obstacle holding the disc (wx, wy, wr)?

    The disc lies inside the obstacle. When its centre projects at s in [0, 1] and lies within
    w/2 + wr of the centre line, the point of the disc straight across from the line is inside
    both the corridor and the obstacle, at flight height z(s); if z(s) is inside the band
    [lo, hi], that point is a witness that the segment is blocked. Margins make the test err
    towards "not sure" (the exact test then decides). One disc against every segment at once:
    whole-array arithmetic, no gathers.
    """
    length = seg.length
    ok = length > DEGENERATE_XY_M
    safe = np.where(ok, length, 1.0)
    rx, ry = wx - seg.ax, wy - seg.ay
    s = (rx * seg.dx + ry * seg.dy) / (safe * safe)
    across = np.abs(rx * seg.dy - ry * seg.dx) / safe
    z = seg.za + (seg.zb - seg.za) * s
    eps = 1e-7
    ok &= (s >= 0.0) & (s <= 1.0) & (across <= seg.width_m / 2 + wr * (1 - 1e-9) - eps)
    if strict:
        ok &= (z > lo + eps) & (z < hi - eps)
    else:
        ok &= (z >= lo + eps) & (z <= hi - eps)
    return np.asarray(ok)


def segments_of(a: IntArray, b: IntArray, xy: FloatArray, z: FloatArray,
                width_m: float) -> Segments:
    """Arrays describing the segments a-b."""
    ax, ay = xy[a, 0], xy[a, 1]
    dx, dy = xy[b, 0] - ax, xy[b, 1] - ay
    return Segments(a=a, b=b, ax=ax, ay=ay, dx=dx, dy=dy, length=np.hypot(dx, dy), za=z[a],
                    zb=z[b], width_m=width_m)


def pieces_of(seg: Segments, idx: IntArray, u0: FloatArray, u1: FloatArray) -> Pieces:
    """The corridor pieces of segments ``idx`` between fractions u0 and u1 from the LOWER end.

    A piece of the corridor (the xy segment buffered by w/2 with flat caps) is the w-wide
    rectangle over [s0, s1]; the pieces of a segment tile its corridor exactly, sharing corners.
    """
    za, zb = seg.za[idx], seg.zb[idx]
    up = za <= zb
    s0 = np.where(up, u0, 1.0 - u1)
    s1 = np.where(up, u1, 1.0 - u0)
    ax, ay, dx, dy = seg.ax[idx], seg.ay[idx], seg.dx[idx], seg.dy[idx]
    x0, y0, x1, y1 = ax + dx * s0, ay + dy * s0, ax + dx * s1, ay + dy * s1
    length = seg.length[idx]
    degenerate = length <= DEGENERATE_XY_M
    half = seg.width_m / 2
    if half > 0:
        safe = np.where(degenerate, 1.0, length)
        ux, uy = -dy / safe * half, dx / safe * half
        k = len(idx)
        ring = np.empty((k, 5, 2))
        ring[:, 0, 0], ring[:, 0, 1] = x0 + ux, y0 + uy
        ring[:, 1, 0], ring[:, 1, 1] = x1 + ux, y1 + uy
        ring[:, 2, 0], ring[:, 2, 1] = x1 - ux, y1 - uy
        ring[:, 3, 0], ring[:, 3, 1] = x0 - ux, y0 - uy
        ring[:, 4] = ring[:, 0]
        step = np.arange(k + 1, dtype=np.int64)
        geoms = shapely.from_ragged_array(shapely.GeometryType.POLYGON, ring.reshape(-1, 2),
                                          (step * 5, step))
        if degenerate.any():
            # Roofs at the same xy: the drone climbs straight up; its corridor is its disc.
            geoms[degenerate] = shapely.buffer(shapely.points(ax[degenerate], ay[degenerate]),
                                               half)
    else:
        geoms = shapely.linestrings(np.stack([np.stack([x0, y0], axis=1),
                                              np.stack([x1, y1], axis=1)], axis=1))
        if degenerate.any():
            geoms[degenerate] = shapely.points(ax[degenerate], ay[degenerate])
    z0, z1 = za + (zb - za) * s0, za + (zb - za) * s1
    return Pieces(seg=idx, s0=s0, s1=s1, zlo=np.minimum(z0, z1), zhi=np.maximum(z0, z1),
                   geoms=geoms)


def take_pieces(p: Pieces, sel: IntArray) -> Pieces:
    """The pieces at positions ``sel``."""
    return Pieces(seg=p.seg[sel], s0=p.s0[sel], s1=p.s1[sel], zlo=p.zlo[sel], zhi=p.zhi[sel],
                   geoms=p.geoms[sel])


class HeightTiers:
    """STRtrees over the buildings tall enough to block pieces whose lower end is high.

    Tier k holds the buildings whose top (height + c) exceeds threshold t_k; a piece whose lowest
    point is at zlo >= t_k queries tier k, since no building with top <= zlo can block it.
    """

    def __init__(self, houses: Obstacles) -> None:
        tops = houses.hi
        qs: FloatArray = np.quantile(tops, np.linspace(0.0, 1.0, _HEIGHT_TIERS + 1)[1:-1])
        self.thresholds = np.concatenate([[-np.inf], np.unique(qs)])
        self.houses = houses
        self._trees: dict[int, tuple[IntArray, STRtree]] = {}

    def _tier(self, k: int) -> tuple[IntArray, STRtree]:
        if k not in self._trees:
            members = np.flatnonzero(self.houses.hi > self.thresholds[k]).astype(np.int64)
            self._trees[k] = (members, STRtree(self.houses.geoms[members]))
        return self._trees[k]

    def split(self, zlo: FloatArray) -> list[tuple[IntArray, STRtree, IntArray]]:
        """Per tier used: (member building indices, its tree, positions in ``zlo`` that use it)."""
        tier = np.searchsorted(self.thresholds, zlo, side="right") - 1
        out = []
        for k in np.unique(tier).tolist():
            members, tree = self._tier(k)
            if len(members):
                out.append((members, tree, np.flatnonzero(tier == k)))
        return out


def overlaps(zl: FloatArray, zh: FloatArray, lo: FloatArray, hi: FloatArray,
              strict: BoolArray) -> BoolArray:
    """Does the height range [zl, zh] meet the band (lo, hi) (strict) or [lo, hi] (not)?"""
    return np.where(strict, (zl < hi) & (zh > lo), (zl <= hi) & (zh >= lo))


def piece_hits(
    seg: Segments,
    pcs: Pieces,
    queries: list[tuple[IntArray, STRtree, IntArray]],
    obs: Obstacles,
) -> BoolArray:
    """Which corridor pieces an obstacle blocks (the LoS rule, exactly).

    ``queries`` are (obstacle indices of the tree's items, tree, pieces to query it with).
    Candidates come from the trees' bounding boxes; cheap conservative bounds (the obstacle's
    bounding disc projected onto the segment gives a superset of the s it can cover) drop most
    of them. An obstacle whose band holds the flight line over that whole superset blocks as
    soon as it meets the piece (one prepared ``intersects``); the rest get the exact
    intersection and projection. Each step runs once over all candidates.
    """
    out = np.zeros(len(pcs.seg), dtype=bool)
    found = []
    for members, tree, sel in queries:
        q_loc, q_ob = tree.query(pcs.geoms[sel])
        found.append((sel[q_loc], members[q_ob]))
    if not found:
        return out
    q_pc = np.concatenate([f[0] for f in found])
    ob = np.concatenate([f[1] for f in found])
    si = pcs.seg[q_pc]
    # Most bounding-box hits of a long diagonal piece are far from its centre line: drop them
    # first, on the fewest gathers (the obstacle's bounding disc against the corridor).
    length = seg.length[si]
    degenerate = length <= DEGENERATE_XY_M
    safe = np.where(degenerate, 1.0, length)
    rx, ry = obs.cx[ob] - seg.ax[si], obs.cy[ob] - seg.ay[si]
    dx, dy = seg.dx[si], seg.dy[si]
    across = np.abs(rx * dy - ry * dx) / safe
    if degenerate.any():
        across[degenerate] = np.hypot(rx[degenerate], ry[degenerate])
    reach = obs.r[ob] * (1 + 1e-9) + 1e-9  # bounding disc radius, rounded outwards
    idx = np.flatnonzero(across <= reach + seg.width_m / 2)
    q_pc, ob, si = q_pc[idx], ob[idx], si[idx]
    length, degenerate, safe = length[idx], degenerate[idx], safe[idx]
    rx, ry, dx, dy, reach = rx[idx], ry[idx], dx[idx], dy[idx], reach[idx]
    strict = obs.strict[ob]
    ok = overlaps(pcs.zlo[q_pc], pcs.zhi[q_pc], obs.lo[ob], obs.hi[ob], strict)
    ok &= (ob != seg.a[si]) & (ob != seg.b[si])  # a roof's own building never blocks it
    idx = np.flatnonzero(ok)
    q_pc, ob, si, strict = q_pc[idx], ob[idx], si[idx], strict[idx]
    length, degenerate, safe = length[idx], degenerate[idx], safe[idx]
    rx, ry, dx, dy, reach = rx[idx], ry[idx], dx[idx], dy[idx], reach[idx]

    along = (rx * dx + ry * dy) / safe
    s_lo = np.where(degenerate, 0.0, np.maximum(pcs.s0[q_pc], (along - reach) / safe))
    s_hi = np.where(degenerate, 1.0, np.minimum(pcs.s1[q_pc], (along + reach) / safe))
    za, dz = seg.za[si], seg.zb[si] - seg.za[si]
    z1, z2 = za + dz * s_lo, za + dz * s_hi
    zl, zh = np.minimum(z1, z2), np.maximum(z1, z2)
    lo, hi = obs.lo[ob], obs.hi[ob]
    keep = (s_lo <= s_hi) & overlaps(zl, zh, lo, hi, strict)
    holds = np.where(strict, (lo < zl) & (hi > zh), (lo <= zl) & (hi >= zh))
    sure = np.flatnonzero(keep & holds)
    if len(sure):
        out[q_pc[sure[meets_piece(seg, pcs, q_pc[sure], ob[sure], obs, band=False)[0]]]] = True
    rest = np.flatnonzero(keep & ~holds)
    rest = rest[~out[q_pc[rest]]]
    if len(rest):
        met, inside = meets_piece(seg, pcs, q_pc[rest], ob[rest], obs)
        out[q_pc[rest[inside]]] = True
        rest = rest[met & ~inside]
        rest = rest[~out[q_pc[rest]]]
        # Tighter bounds: the obstacle's vertices project onto the segment over a range that
        # holds every s where it meets the piece.
        v_lo, v_hi = _vertex_range(seg, si[rest], obs.geoms[ob[rest]])
        v_lo = np.maximum(v_lo, pcs.s0[q_pc[rest]])
        v_hi = np.minimum(v_hi, pcs.s1[q_pc[rest]])
        z1, z2 = za[rest] + dz[rest] * v_lo, za[rest] + dz[rest] * v_hi
        zl, zh = np.minimum(z1, z2), np.maximum(z1, z2)
        lo_r, hi_r, st_r = lo[rest], hi[rest], strict[rest]
        flat = degenerate[rest]
        holds = ~flat & np.where(st_r, (lo_r < zl) & (hi_r > zh), (lo_r <= zl) & (hi_r >= zh))
        out[q_pc[rest[holds]]] = True
        rest = rest[~holds & (flat | overlaps(zl, zh, lo_r, hi_r, st_r))]
        rest = rest[~out[q_pc[rest]]]
        hit = _exact_hits(seg, take_pieces(pcs, q_pc[rest]), obs.geoms[ob[rest]], lo[rest],
                          hi[rest], strict[rest])
        out[q_pc[rest[hit]]] = True
    return out


def meets_piece(seg: Segments, pcs: Pieces, q_pc: IntArray, ob: IntArray, obs: Obstacles, *,
           band: bool = True) -> tuple[BoolArray, BoolArray]:
    """Per (piece ``q_pc``, obstacle ``ob``): do they meet, and does the line surely enter the band?

    Most meetings have a cheap witness: the piece's centre line (inside the piece) properly
    crosses one of the obstacle's boundary edges, which takes a few orientation tests per edge
    in numpy. Most misses have one too: every vertex lies beyond one side of the piece. Each
    certificate counts only when it clears a margin, so it is never a rounding artefact; the
    pairs with neither go to a prepared ``intersects``, which decides them exactly.

    The second array marks pairs where a crossing point (in both the obstacle and the piece)
    has its flight height inside the obstacle's band by a margin: such a pair blocks under the
    exact rule, whatever the rest of the intersection looks like (all False unless ``band``).
    """
    out = np.zeros(len(q_pc), dtype=bool)
    inside = np.zeros(len(q_pc), dtype=bool)
    if not len(q_pc):
        return out, inside
    si = pcs.seg[q_pc]
    s0, s1 = pcs.s0[q_pc], pcs.s1[q_pc]
    ax, ay, dx, dy = seg.ax[si], seg.ay[si], seg.dx[si], seg.dy[si]
    start = obs.edge_start[ob]
    cnt = obs.edge_start[ob + 1] - start
    cnt[seg.length[si] <= DEGENERATE_XY_M] = 0  # a vertical segment has no centre line
    row = np.repeat(np.arange(len(q_pc)), cnt)
    e = obs.edges[np.repeat(start - np.cumsum(cnt) + cnt, cnt) + np.arange(int(cnt.sum()))]
    px, py = (ax + dx * s0)[row], (ay + dy * s0)[row]
    ux, uy = (dx * (s1 - s0))[row], (dy * (s1 - s0))[row]  # centre line: p + t u, t in [0, 1]
    vx, vy = e[:, 2] - e[:, 0], e[:, 3] - e[:, 1]  # edge: q + t v
    qx, qy = e[:, 0] - px, e[:, 1] - py  # q relative to p
    o1 = ux * qy - uy * qx  # side of q0 from the centre line
    o2 = ux * (qy + vy) - uy * (qx + vx)  # side of q1
    o3 = vx * qy - vy * qx  # side of p from the edge (sign flipped: p - q = -q)
    o4 = vx * (qy - uy) - vy * (qx - ux)  # side of p + u from the edge (flipped)
    ulen2 = ux * ux + uy * uy
    tol2 = 1e-14 * ulen2 * (vx * vx + vy * vy)  # |o| > 1e-7 |u| |v|, squared
    cross = ((o1 * o2 < 0) & (o3 * o4 < 0) & (o1 * o1 > tol2) & (o2 * o2 > tol2)
             & (o3 * o3 > tol2) & (o4 * o4 > tol2))
    out[row[cross]] = True
    if band and cross.any():
        r = row[cross]
        t_c = o3[cross] / (o3[cross] - o4[cross])  # where the centre line crosses the edge
        sc = s0[r] + (s1[r] - s0[r]) * t_c
        z_c = seg.za[si[r]] + (seg.zb[si[r]] - seg.za[si[r]]) * sc
        m_z = 1e-6 * (1.0 + np.abs(z_c))
        inside[r[(obs.lo[ob[r]] < z_c - m_z) & (obs.hi[ob[r]] > z_c + m_z)]] = True
    # And most non-meetings have one too: all the obstacle's vertices (the edges' starts) lie
    # strictly beyond one side of the piece, a convex rectangle, so the obstacle misses it.
    missed = np.zeros(len(q_pc), dtype=bool)
    if len(row):
        t = (qx * ux + qy * uy) / ulen2  # fraction along the piece
        c = o1 / np.sqrt(ulen2)  # metres across it
        first = np.flatnonzero(np.r_[True, row[1:] != row[:-1]])
        grp = row[first]
        t_lo, t_hi = np.minimum.reduceat(t, first), np.maximum.reduceat(t, first)
        c_lo, c_hi = np.minimum.reduceat(c, first), np.maximum.reduceat(c, first)
        m_t, m_c = 1e-9, seg.width_m / 2 + 1e-7 * (1.0 + seg.width_m)
        missed[grp] = (t_hi < -m_t) | (t_lo > 1 + m_t) | (c_hi < -m_c) | (c_lo > m_c)
    rest = np.flatnonzero(~out & ~missed)
    if len(rest):
        out[rest] = shapely.intersects(obs.geoms[ob[rest]], pcs.geoms[q_pc[rest]])
    return out, inside


def _vertex_range(seg: Segments, si: IntArray, geoms: GeomArray) -> tuple[FloatArray, FloatArray]:
    """Per row: the range of s over which the vertices of ``geoms[row]`` project on its segment."""
    coords, row = shapely.get_coordinates(geoms, return_index=True)
    lo = np.full(len(si), np.inf)
    hi = np.full(len(si), -np.inf)
    if not len(coords):
        return lo, hi
    sr = si[row]
    length = seg.length[sr]
    l2 = np.where(length > DEGENERATE_XY_M, length * length, 1.0)
    s = ((coords[:, 0] - seg.ax[sr]) * seg.dx[sr] + (coords[:, 1] - seg.ay[sr]) * seg.dy[sr]) / l2
    starts = np.flatnonzero(np.r_[True, row[1:] != row[:-1]])
    grp = row[starts]
    lo[grp] = np.minimum.reduceat(s, starts)
    hi[grp] = np.maximum.reduceat(s, starts)
    return lo, hi


def _exact_hits(
    seg: Segments,
    pcs: Pieces,
    geoms: GeomArray,
    lo: FloatArray,
    hi: FloatArray,
    strict: BoolArray,
) -> BoolArray:
    """Per (piece, obstacle) pair: does the flight line enter the band where they meet?

    Intersects each piece with its obstacle, splits the intersection into connected parts,
    projects each part's vertices onto the segment to get [s_min, s_max] (clamped to the piece)
    and compares the heights z(s_min), z(s_max) with the band.

    When only the band's top matters (its floor is below the whole piece), the intersection is
    done in the piece's own frame, where the piece is the square [0, 1] x [-1, 1], by the fast
    rectangle clip; there a vertex's x is directly its fraction along the piece.
    """
    result = np.zeros(len(pcs.seg), dtype=bool)
    rest = np.arange(len(pcs.seg))
    if seg.width_m > 0:
        floor_below = np.where(strict, lo < pcs.zlo, lo <= pcs.zlo)
        quick = np.flatnonzero(floor_below & (seg.length[pcs.seg] > DEGENERATE_XY_M))
        done = _clipped_hits(seg, take_pieces(pcs, quick), geoms[quick], hi[quick], strict[quick])
        result[quick] = done == 1
        rest = np.flatnonzero(np.isin(rest, quick[done >= 0], invert=True))
    if not len(rest):
        return result
    sub = take_pieces(pcs, rest)
    inter = shapely.intersection(sub.geoms, geoms[rest])
    parts, part_hit = shapely.get_parts(inter, return_index=True)
    coords, coord_part = shapely.get_coordinates(parts, return_index=True)
    if not len(coords):
        return result
    hit = part_hit[coord_part]
    si = sub.seg[hit]
    length = seg.length[si]
    vertical = length <= DEGENERATE_XY_M
    l2 = np.where(vertical, 1.0, length * length)
    proj = ((coords[:, 0] - seg.ax[si]) * seg.dx[si] + (coords[:, 1] - seg.ay[si]) * seg.dy[si])
    s = np.clip(proj / l2, sub.s0[hit], sub.s1[hit])
    starts = np.flatnonzero(np.r_[True, coord_part[1:] != coord_part[:-1]])
    s_min = np.minimum.reduceat(s, starts)
    s_max = np.maximum.reduceat(s, starts)
    grp = hit[starts]
    # A vertical segment covers all of its heights at its one xy point.
    s_min = np.where(vertical[starts], 0.0, s_min)
    s_max = np.where(vertical[starts], 1.0, s_max)
    gs = sub.seg[grp]
    za, dz = seg.za[gs], seg.zb[gs] - seg.za[gs]
    z1, z2 = za + dz * s_min, za + dz * s_max
    r = rest[grp]
    meets = overlaps(np.minimum(z1, z2), np.maximum(z1, z2), lo[r], hi[r], strict[r])
    result[r[meets]] = True
    return result


def _clipped_hits(
    seg: Segments, pcs: Pieces, geoms: GeomArray, hi: FloatArray, strict: BoolArray
) -> IntArray:
    """Per pair: 1 blocked, 0 clear, -1 undecided (the clip came out empty: a mere touch).

    Moves each obstacle into its piece's frame (x along the piece scaled to [0, 1], y across
    it scaled to [-1, 1]) and clips it to that square; the lowest flight height over the clip
    is at its smallest or largest x, compared with the band's top.
    """
    out = np.full(len(pcs.seg), -1, dtype=np.int64)
    if not len(pcs.seg):
        return out
    _, row = shapely.get_coordinates(geoms, return_index=True)
    si = pcs.seg
    length = seg.length[si]
    ux, uy = seg.dx[si] / length, seg.dy[si] / length
    ox, oy = seg.ax[si] + seg.dx[si] * pcs.s0, seg.ay[si] + seg.dy[si] * pcs.s0
    sx = 1.0 / (length * (pcs.s1 - pcs.s0))
    sy = 2.0 / seg.width_m

    def to_piece(xy: FloatArray) -> FloatArray:
        rx, ry = xy[:, 0] - ox[row], xy[:, 1] - oy[row]
        return np.column_stack([(rx * ux[row] + ry * uy[row]) * sx[row],
                                (ry * ux[row] - rx * uy[row]) * sy])

    local = shapely.transform(geoms, to_piece)
    clipped = shapely.clip_by_rect(local, 0.0, -1.0, 1.0, 1.0)
    coords, crow = shapely.get_coordinates(clipped, return_index=True)
    if not len(coords):
        return out
    starts = np.flatnonzero(np.r_[True, crow[1:] != crow[:-1]])
    grp = crow[starts]
    x = np.clip(coords[:, 0], 0.0, 1.0)
    f_min, f_max = np.minimum.reduceat(x, starts), np.maximum.reduceat(x, starts)
    s0, s1 = pcs.s0[grp], pcs.s1[grp]
    gs = si[grp]
    za, dz = seg.za[gs], seg.zb[gs] - seg.za[gs]
    z1 = za + dz * (s0 + (s1 - s0) * f_min)
    z2 = za + dz * (s0 + (s1 - s0) * f_max)
    zl = np.minimum(z1, z2)
    out[grp] = np.where(np.where(strict[grp], hi[grp] > zl, hi[grp] >= zl), 1, 0)
    return out
