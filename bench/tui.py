"""Benchmark the ground station's map canvas: redraw time with a 1,000-building synthetic city.

Mounts the canvas in a headless Textual app of the given size and prints: the one-off preparation
(burning footprints and no-fly zones into grids), the static-layer sampling that a zoom or pan
costs, the full redraw of a frame (static layers cached; the path, stops and the drone drawn,
every row rendered to strips: a new path, stop or busy pad), which must stay under 30 ms for
10 Hz telemetry, and a drone move (what a telemetry sample costs: the rows it left and entered).

    .venv/bin/python bench/tui.py [--buildings 1000] [--cols 160] [--rows 48] [--frames 50]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import networkx as nx
from textual.app import App, ComposeResult


class _Bench(App[None]):
    CSS = "MapView { width: 1fr; height: 1fr; }"

    def __init__(self, scene: Any) -> None:
        super().__init__()
        self.scene = scene

    def compose(self) -> ComposeResult:
        from gcs.tui.mapview import MapView

        yield MapView(self.scene)


def _ms(samples: list[float]) -> str:
    ordered = sorted(samples)
    p95 = ordered[int(0.95 * (len(ordered) - 1))]
    med = statistics.median(samples)
    return f"median {med:.2f} ms, p95 {p95:.2f} ms, max {max(samples):.2f} ms"


async def _run(args: argparse.Namespace) -> None:
    from gcs.tui.mapview import Drone, MapView
    from gcs.tui.scene import Scene, View
    from maps.network import build_network
    from maps.synth import synth_city

    city = synth_city(args.buildings, seed=7)
    graph = build_network(city, width_m=3.0, max_range_m=args.max_range)
    t0 = time.perf_counter()
    scene = Scene(city, graph)
    prep_ms = (time.perf_counter() - t0) * 1e3

    components: list[set[str]] = list(nx.connected_components(graph))
    biggest = max(len(c) for c in components)
    comp = sorted(next(c for c in components if len(c) == biggest))
    path = tuple(nx.shortest_path(graph, comp[0], comp[-1], weight="length"))
    app = _Bench(scene)
    async with app.run_test(size=(args.cols, args.rows)) as pilot:
        canvas = app.query_one(MapView)
        await pilot.pause()
        view = canvas.view
        statics = []
        for k in range(6):  # zoom levels: what a zoom or pan costs
            v = View(view.cx, view.cy, view.m_per_dot / (1.4**k), view.cols, view.rows)
            t0 = time.perf_counter()
            scene.static_layer(v)
            statics.append((time.perf_counter() - t0) * 1e3)
        canvas.path, canvas.stops = path, path[1:-1:3]
        canvas.source, canvas.destination = path[0], path[-1]
        canvas.frame()  # static layers and path cached, as after the first paint
        moves = []
        for i in range(args.frames):
            x, y = scene.position(path[i % len(path)])
            t0 = time.perf_counter()
            canvas.drone = Drone(x, y, (i * 37.0) % 360.0)
            moves.append((time.perf_counter() - t0) * 1e3)
        frames = []
        for i in range(args.frames):
            x, y = scene.position(path[i % len(path)])
            canvas.drone = Drone(x, y, (i * 37.0) % 360.0)
            t0 = time.perf_counter()
            strips = canvas.redraw()
            frames.append((time.perf_counter() - t0) * 1e3)
        assert len(strips) == view.rows and strips[0].cell_length == view.cols

    print(f"city: {len(city.buildings)} buildings, {graph.number_of_nodes()} nodes, "
          f"{graph.number_of_edges()} edges; canvas {view.cols}x{view.rows} cells; "
          f"path {len(path)} nodes")
    print(f"prepare (once per map): {prep_ms:.1f} ms")
    print(f"static layers (per zoom/pan): {_ms(statics)}")
    print(f"full redraw (new path, stops or pads): {_ms(frames)}")
    print(f"drone move (a telemetry sample): {_ms(moves)}")


def main() -> None:
    """Parse options and run."""
    # Run as a script, this folder comes first on sys.path, where bench/planners.py and
    # bench/links.py would shadow the packages of the same names.
    here = Path(__file__).resolve().parent
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != here]
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--buildings", type=int, default=1000)
    ap.add_argument("--cols", type=int, default=160)
    ap.add_argument("--rows", type=int, default=48)
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--max-range", type=float, default=400.0)
    asyncio.run(_run(ap.parse_args()))


if __name__ == "__main__":
    main()
