"""Rasterise a city map into terminal cells with numpy: the map canvas's static and dynamic layers.

A cell is 2 x 4 braille dots; one dot is ``m_per_dot`` metres square (a terminal cell is about
twice as tall as it is wide, so dots come out square). Buildings and no-fly zones are burnt once
into fine global grids; a view only samples them, so zoom and pan cost a few numpy gathers.
Skyway edges are clipped to the view and sampled into dots, cached per view; only the planned path
and the drone are drawn per frame.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import shapely

from maps import CityMap

# Braille dot bits by (row in cell 0..3, column in cell 0..1), U+2800 + bits.
BRAILLE_BITS = np.array([[0x01, 0x08], [0x02, 0x10], [0x04, 0x20], [0x40, 0x80]], dtype=np.uint16)
GRID_CELLS = 1024  # resolution of the pre-burnt building and no-fly grids (longest side)


@dataclass(frozen=True, slots=True)
class View:
    """What the canvas shows: centre (local metres), scale and size in cells."""

    cx: float
    cy: float
    m_per_dot: float
    cols: int
    rows: int

    def to_dots(self, x: npt.ArrayLike, y: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Local metres to fractional dot coordinates (u right, v down)."""
        u = (np.asarray(x, dtype=float) - self.cx) / self.m_per_dot + self.cols
        v = (self.cy - np.asarray(y, dtype=float)) / self.m_per_dot + self.rows * 2
        return u, v

    def to_metres(self, col: float, row: float) -> tuple[float, float]:
        """The local position at the centre of cell (col, row)."""
        u = col * 2 + 1.0
        v = row * 4 + 2.0
        m = self.m_per_dot
        return self.cx + (u - self.cols) * m, self.cy - (v - self.rows * 2) * m

    def cell_of(self, x: float, y: float) -> tuple[int, int] | None:
        """The (col, row) cell holding local (x, y), or None when off screen."""
        u, v = self.to_dots(x, y)
        col, row = math.floor(float(u) / 2), math.floor(float(v) / 4)
        if 0 <= col < self.cols and 0 <= row < self.rows:
            return col, row
        return None


@dataclass(frozen=True, slots=True)
class StaticLayer:
    """The per-view static layers: building heights, no-fly cells, edge and node dots."""

    view: View
    height: np.ndarray  # (rows, cols) float: tallest building sampled in the cell, 0 if none
    nofly: np.ndarray  # (rows, cols) bool
    edge_bits: np.ndarray  # (rows, cols) uint16 braille bits of the skyway edges


class _Grid:
    """A value grid over the map's bounds, filled polygon by polygon on each one's bbox."""

    def __init__(self, bounds: tuple[float, float, float, float]) -> None:
        x0, y0, x1, y1 = bounds
        span = max(x1 - x0, y1 - y0, 1.0)
        self.res = span / GRID_CELLS
        self.x0, self.y0 = x0, y0
        self.nx = math.ceil((x1 - x0) / self.res) + 1
        self.ny = math.ceil((y1 - y0) / self.res) + 1
        self.values = np.zeros((self.ny, self.nx), dtype=np.float32)

    def burn(self, geom: Any, value: float) -> None:
        """Set cells whose centre lies in ``geom`` to at least ``value``."""
        bx0, by0, bx1, by1 = geom.bounds
        i0 = max(int((bx0 - self.x0) / self.res), 0)
        i1 = min(int((bx1 - self.x0) / self.res) + 1, self.nx - 1)
        j0 = max(int((by0 - self.y0) / self.res), 0)
        j1 = min(int((by1 - self.y0) / self.res) + 1, self.ny - 1)
        if i1 < i0 or j1 < j0:
            return
        xs = self.x0 + (np.arange(i0, i1 + 1) + 0.5) * self.res
        ys = self.y0 + (np.arange(j0, j1 + 1) + 0.5) * self.res
        gx, gy = np.meshgrid(xs, ys)
        inside = shapely.contains_xy(geom, gx, gy)
        if not inside.any():  # a sliver thinner than a grid cell still shows
            cx, cy = geom.representative_point().coords[0]
            ci = min(max(int((cx - self.x0) / self.res), 0), self.nx - 1)
            cj = min(max(int((cy - self.y0) / self.res), 0), self.ny - 1)
            self.values[cj, ci] = max(self.values[cj, ci], value)
            return
        block = self.values[j0 : j1 + 1, i0 : i1 + 1]
        np.maximum(block, np.where(inside, value, 0.0), out=block)

    def sample(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Grid values at local points (0 outside the grid)."""
        i = np.floor((x - self.x0) / self.res).astype(np.int64)
        j = np.floor((y - self.y0) / self.res).astype(np.int64)
        ok = (i >= 0) & (i < self.nx) & (j >= 0) & (j < self.ny)
        out = np.zeros(x.shape, dtype=np.float32)
        out[ok] = self.values[j[ok], i[ok]]
        return out


class Scene:
    """A city map and its skyway network, prepared for fast rasterising at any zoom."""

    def __init__(self, city: CityMap, graph: Any) -> None:
        self.city = city
        self.node_ids: list[str] = [str(n) for n in graph.nodes]
        self.node_xy = np.array(
            [(float(d["x"]), float(d["y"])) for _, d in graph.nodes(data=True)], dtype=float
        ).reshape(-1, 2)
        self._index = {n: i for i, n in enumerate(self.node_ids)}
        edges = [
            (*self.node_xy[self._index[str(a)]], *self.node_xy[self._index[str(b)]])
            for a, b in graph.edges()
        ]
        self.edges = np.array(edges, dtype=float).reshape(-1, 4)
        geoms = [b.footprint for b in city.buildings] + [z.polygon for z in city.no_fly]
        if geoms:
            bx0, by0, bx1, by1 = shapely.total_bounds(np.array(geoms, dtype=object))
        else:
            bx0, by0, bx1, by1 = -100.0, -100.0, 100.0, 100.0
        if len(self.node_xy):
            bx0, by0 = min(bx0, self.node_xy[:, 0].min()), min(by0, self.node_xy[:, 1].min())
            bx1, by1 = max(bx1, self.node_xy[:, 0].max()), max(by1, self.node_xy[:, 1].max())
        self.bounds = (float(bx0), float(by0), float(bx1), float(by1))
        self.max_height = max((b.height for b in city.buildings), default=1.0) or 1.0
        self._heights = _Grid(self.bounds)
        for b in city.buildings:
            self._heights.burn(b.footprint, float(b.height))
        self._nofly = _Grid(self.bounds)
        for z in city.no_fly:
            self._nofly.burn(z.polygon, 1.0)

    def __contains__(self, node: object) -> bool:
        return node in self._index

    def position(self, node: str) -> tuple[float, float]:
        """A node's local (x, y)."""
        x, y = self.node_xy[self._index[node]]
        return float(x), float(y)

    def fit(self, cols: int, rows: int, *, margin: float = 1.05) -> View:
        """The view showing the whole map in ``cols`` x ``rows`` cells."""
        x0, y0, x1, y1 = self.bounds
        cols, rows = max(cols, 1), max(rows, 1)
        scale = max((x1 - x0) / (cols * 2), (y1 - y0) / (rows * 4), 1e-3) * margin
        return View((x0 + x1) / 2, (y0 + y1) / 2, scale, cols, rows)

    def nearest(self, x: float, y: float) -> str | None:
        """The node nearest to local (x, y)."""
        if not len(self.node_xy):
            return None
        d = np.hypot(self.node_xy[:, 0] - x, self.node_xy[:, 1] - y)
        return self.node_ids[int(np.argmin(d))]

    def static_layer(self, view: View) -> StaticLayer:
        """Sample the pre-burnt grids at 2 x 2 points per cell and draw the edges."""
        offs = np.array([0.25, 0.75])
        cols = np.arange(view.cols)[None, :, None, None] + offs[None, None, None, :]
        rows = np.arange(view.rows)[:, None, None, None] + offs[None, None, :, None]
        x = view.cx + (cols * 2 - view.cols) * view.m_per_dot
        y = view.cy - (rows * 4 - view.rows * 2) * view.m_per_dot
        x, y = np.broadcast_arrays(x, y)
        height = self._heights.sample(x, y).max(axis=(2, 3))
        nofly = self._nofly.sample(x, y).max(axis=(2, 3)) > 0
        return StaticLayer(view, height, nofly, segment_bits(view, self.edges))


def clip_segments(segs: np.ndarray, w: float, h: float) -> np.ndarray:
    """Liang-Barsky clip of (K, 4) dot-space segments to [0, w) x [0, h); drops the outside."""
    if not len(segs):
        return segs
    u0, v0, u1, v1 = segs.T
    du, dv = u1 - u0, v1 - v0
    t0 = np.zeros(len(segs))
    t1 = np.ones(len(segs))
    keep = np.ones(len(segs), dtype=bool)
    for p, q in ((-du, u0), (du, w - 1e-9 - u0), (-dv, v0), (dv, h - 1e-9 - v0)):
        parallel = p == 0
        keep &= ~(parallel & (q < 0))
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(parallel, 0.0, q / np.where(parallel, 1.0, p))
        t0 = np.where(~parallel & (p < 0), np.maximum(t0, r), t0)
        t1 = np.where(~parallel & (p > 0), np.minimum(t1, r), t1)
    keep &= t0 <= t1
    out = np.stack([u0 + t0 * du, v0 + t0 * dv, u0 + t1 * du, v0 + t1 * dv], axis=1)
    return out[keep]


def segment_bits(view: View, segs_xy: np.ndarray) -> np.ndarray:
    """Braille bits (rows, cols) of (K, 4) local-metre segments drawn one dot wide."""
    w, h = view.cols * 2, view.rows * 4
    mask = np.zeros((h, w), dtype=bool)
    if len(segs_xy):
        u0, v0 = view.to_dots(segs_xy[:, 0], segs_xy[:, 1])
        u1, v1 = view.to_dots(segs_xy[:, 2], segs_xy[:, 3])
        segs = clip_segments(np.stack([u0, v0, u1, v1], axis=1), w, h)
        if len(segs):
            n = np.ceil(np.maximum(np.abs(segs[:, 2] - segs[:, 0]),
                                   np.abs(segs[:, 3] - segs[:, 1]))).astype(np.int64) + 1
            starts = np.cumsum(n) - n
            seg = np.repeat(np.arange(len(segs)), n)
            k = np.arange(int(n.sum())) - np.repeat(starts, n)
            t = k / np.maximum(np.repeat(n, n) - 1, 1)
            s = segs[seg]
            u = np.floor(s[:, 0] + t * (s[:, 2] - s[:, 0])).astype(np.int64)
            v = np.floor(s[:, 1] + t * (s[:, 3] - s[:, 1])).astype(np.int64)
            ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            mask[v[ok], u[ok]] = True
    return pack_bits(mask, view.rows, view.cols)


def pack_bits(mask: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """A (rows*4, cols*2) dot mask as (rows, cols) braille bits."""
    cells = mask.reshape(rows, 4, cols, 2).astype(np.uint16)
    return (cells * BRAILLE_BITS[None, :, None, :]).sum(axis=(1, 3)).astype(np.uint16)


def path_segments(scene: Scene, path: Sequence[str]) -> np.ndarray:
    """(K, 4) local segments joining consecutive path nodes."""
    pts = [scene.position(n) for n in path]
    return np.array(
        [(*a, *b) for a, b in itertools.pairwise(pts)], dtype=float
    ).reshape(-1, 4)


ARROWS = "↑↗→↘↓↙←↖"


def heading_arrow(heading_deg: float) -> str:
    """The arrow glyph nearest a compass heading (0 north, 90 east)."""
    return ARROWS[int(((heading_deg % 360.0) + 22.5) // 45.0) % 8]


def shade_index(height: np.ndarray, max_height: float, shades: int) -> np.ndarray:
    """Buildings' height as a shade 1..shades (0: no building)."""
    idx = np.ceil(np.clip(height / max_height, 0.0, 1.0) * shades).astype(np.int64)
    return np.where(height > 0, np.maximum(idx, 1), 0)


def iter_runs(keys: np.ndarray) -> Iterable[tuple[int, int]]:
    """(start, end) of runs of equal values along a 1-D array."""
    if not len(keys):
        return
    cuts = np.flatnonzero(keys[1:] != keys[:-1]) + 1
    bounds = np.concatenate(([0], cuts, [len(keys)]))
    yield from zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True)
