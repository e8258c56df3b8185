"""Draw a map and its skyway network as a standalone SVG, for a person to look at.

Buildings are shaded by height (light low, dark tall; dashed outline: an estimated height, an
obstacle but no pad), no-fly zones are hatched red (dashed edge
when the zone has a ceiling), network edges are thin lines and an optional path is drawn bold.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any
from xml.sax.saxutils import escape, quoteattr

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from maps.model import CityMap


def _shade(height: float, top: float) -> str:
    """A blue-grey from light (0 m) to dark (the map's tallest) on a square-root scale."""
    t = math.sqrt(max(height, 0.0) / top) if top > 0 else 0.0
    lo, hi = np.array([222, 228, 236]), np.array([38, 56, 92])
    r, g, b = (lo + (hi - lo) * t).round().astype(int)
    return f"#{r:02x}{g:02x}{b:02x}"


def _path_d(geom: BaseGeometry, fx: Any) -> str:
    parts: list[str] = []
    for poly in shapely.get_parts(geom):
        if poly.geom_type != "Polygon":
            continue
        for ring in [poly.exterior, *poly.interiors]:
            pts = fx(np.asarray(ring.coords))
            parts.append("M" + " L".join(f"{x:.2f},{y:.2f}" for x, y in pts) + " Z")
    return " ".join(parts)


def render_svg(
    city: CityMap,
    graph: Any = None,
    *,
    path_nodes: Sequence[str] | None = None,
    width_px: int = 1000,
) -> str:
    """The SVG text of ``city`` (and of ``graph``'s edges and ``path_nodes`` when given)."""
    geoms = [b.footprint for b in city.buildings] + [z.polygon for z in city.no_fly]
    x0, y0, x1, y1 = shapely.total_bounds(np.asarray(geoms, dtype=object))
    span = max(x1 - x0, y1 - y0, 1e-9)
    pad = 0.03 * span
    x0, y0, x1, y1 = x0 - pad, y0 - pad, x1 + pad, y1 + pad
    scale = width_px / (x1 - x0)
    height_px = max(round((y1 - y0) * scale), 1)

    def fx(points: Any) -> np.ndarray:
        xy = np.atleast_2d(np.asarray(points, dtype=float))
        return np.column_stack([(xy[:, 0] - x0) * scale, (y1 - xy[:, 1]) * scale])

    top = max((b.height for b in city.buildings), default=1.0)
    stroke = max(0.4, width_px / 2500)
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width_px}" height="{height_px}" '
        f'viewBox="0 0 {width_px} {height_px}">',
        f"<title>{escape(city.name)}: {len(city.buildings)} buildings, "
        f"{len(city.no_fly)} no-fly zones</title>",
        '<defs><pattern id="nofly-hatch" width="8" height="8" patternUnits="userSpaceOnUse" '
        'patternTransform="rotate(45)"><line x1="0" y1="0" x2="0" y2="8" stroke="#d62728" '
        'stroke-width="3"/></pattern></defs>',
        f'<rect width="{width_px}" height="{height_px}" fill="#fbfbf8"/>',
        '<g id="no-fly">',
    ]
    for z in city.no_fly:
        dash = ' stroke-dasharray="6,3"' if math.isfinite(z.ceiling) else ""
        label = z.name or z.id
        band = f"{z.floor:g}-{z.ceiling:g} m" if math.isfinite(z.ceiling) else f"from {z.floor:g} m"
        out.append(
            f'<path d="{_path_d(z.polygon, fx)}" fill="url(#nofly-hatch)" fill-opacity="0.55" '
            f'stroke="#d62728" stroke-width="{stroke * 2:.2f}"{dash}>'
            f"<title>{escape(label)} (no-fly {band})</title></path>"
        )
    out.append("</g>")
    out.append('<g id="buildings">')
    for b in city.buildings:
        label = f"{b.name or b.id}: {b.height:g} m"
        dash = ""
        if b.obstacle_only:  # an estimated roof: an obstacle, no pad (dashed outline)
            label += f" ({b.height_source or 'estimated'}, no pad)"
            dash = ' stroke-dasharray="3,2"'
        out.append(
            f'<path d="{_path_d(b.footprint, fx)}" fill="{_shade(b.height, top)}" '
            f'stroke="#555" stroke-width="{stroke:.2f}"{dash} data-id={quoteattr(b.id)}>'
            f"<title>{escape(label)}</title></path>"
        )
    out.append("</g>")
    if graph is not None:
        out.append(f'<g id="edges" stroke="#2ca02c" stroke-opacity="0.55" '
                   f'stroke-width="{stroke * 1.5:.2f}">')
        for a, b in graph.edges():
            pa = fx([graph.nodes[a]["x"], graph.nodes[a]["y"]])[0]
            pb = fx([graph.nodes[b]["x"], graph.nodes[b]["y"]])[0]
            out.append(f'<line x1="{pa[0]:.2f}" y1="{pa[1]:.2f}" x2="{pb[0]:.2f}" '
                       f'y2="{pb[1]:.2f}"/>')
        out.append("</g>")
        if path_nodes:
            pts = fx([[graph.nodes[n]["x"], graph.nodes[n]["y"]] for n in path_nodes])
            out.append('<polyline id="path" fill="none" stroke="#ff7f0e" '
                       f'stroke-width="{stroke * 6:.2f}" points="'
                       + " ".join(f"{x:.2f},{y:.2f}" for x, y in pts) + '"/>')
    out.append("</svg>")
    return "\n".join(out) + "\n"
