"""Import a synthetic OSM extract of many buildings and build its skyway network, timed.

The extract is written with pyosmium's writer (seeded): a street grid of rectangular
buildings near Helsinki, with a real tag mix (``height`` on 10 %, ``building:levels`` on 25 %,
the rest untagged with a ``building=*`` type, so their heights are estimated and they are
obstacles only). Prints the seconds of each step: writing the extract, ``read_osm`` (tags,
heights, parts), ``parse_collection`` (validation and projection) and ``build_network``.

    python bench/osm.py [--buildings 100000] [--seed 1] [--range 250] [--real]

``--real`` first prints, for the two real extracts in tests/data (Kotka, Helsinki), the
buildings kept and estimated and the network (1 m wide corridor, no range limit) by default and
with ``--pads-on-estimated``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import osmium

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from maps.geojson import parse_collection
from maps.network import build_network
from maps.osm import read_osm

TYPES = ("yes", "residential", "house", "apartments", "garage", "retail", "office")


def write_extract(path: Path, n: int, seed: int) -> None:
    """``n`` rectangular buildings on a grid (lots 30 x 25 m, 4-12 m gaps) as an .osm.pbf."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    lat0, lon0 = 60.17, 24.94
    m_lat = 1 / 111_320.0
    m_lon = m_lat / np.cos(np.radians(lat0))
    w = rng.uniform(10, 24, n)
    d = rng.uniform(8, 20, n)
    k = np.arange(n)
    x0 = (k % side) * 30.0 + rng.uniform(0, 4, n)
    y0 = (k // side) * 25.0 + rng.uniform(0, 4, n)
    kind = rng.random(n)
    height = np.round(rng.lognormal(np.log(14), 0.5, n), 1)
    levels = rng.integers(1, 9, n)
    types = rng.integers(0, len(TYPES), n)
    with osmium.SimpleWriter(str(path)) as out:
        nid = 1
        for i in range(n):
            xs = (x0[i], x0[i] + w[i], x0[i] + w[i], x0[i])
            ys = (y0[i], y0[i], y0[i] + d[i], y0[i] + d[i])
            for x, y in zip(xs, ys, strict=True):
                out.add_node(osmium.osm.mutable.Node(
                    id=nid, location=(lon0 + x * m_lon, lat0 + y * m_lat)))
                nid += 1
        for i in range(n):
            first = 4 * i + 1
            tags = {"building": TYPES[types[i]]}
            if kind[i] < 0.10:
                tags["height"] = f"{height[i]:g}"
            elif kind[i] < 0.35:
                tags["building:levels"] = str(int(levels[i]))
            out.add_way(osmium.osm.mutable.Way(
                id=i + 1, nodes=[first, first + 1, first + 2, first + 3, first], tags=tags))


DATA = Path(__file__).resolve().parent.parent / "tests" / "data"


def real_extracts() -> None:
    """Kept and estimated buildings, nodes and edges of the two shipped extracts."""
    for name in ("kotka.osm.pbf", "helsinki.osm.pbf"):
        for pads in (False, True):
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                collection = read_osm(DATA / name, pads_on_estimated=pads)
                city = parse_collection(collection, source=name)
            G = build_network(city, width_m=1.0)
            s = collection["skyway"]["import"]
            print(f"{name}{' --pads-on-estimated' if pads else ''}: {s['kept']} buildings kept "
                  f"({s['estimated']} estimated, {s.get('clipped', 0)} cut by the extract's "
                  f"edge), {G.number_of_nodes()} nodes, {G.number_of_edges()} edges, "
                  f"{time.perf_counter() - t0:.1f} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--buildings", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--range", type=float, default=250.0, help="network max range, metres")
    ap.add_argument("--real", action="store_true", help="also the two real extracts")
    args = ap.parse_args()
    if args.real:
        real_extracts()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "synth.osm.pbf"
        t0 = time.perf_counter()
        write_extract(path, args.buildings, args.seed)
        t1 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            collection = read_osm(path)
            t2 = time.perf_counter()
            city = parse_collection(collection, source=str(path))
        t3 = time.perf_counter()
        G = build_network(city, width_m=1.0, max_range_m=args.range)
        t4 = time.perf_counter()
    s = collection["skyway"]["import"]
    print(f"extract: {args.buildings} buildings (seed {args.seed}), written in {t1 - t0:.1f} s")
    print(f"read_osm: {t2 - t1:.1f} s ({s['kept']} kept, {s['estimated']} estimated)")
    print(f"parse_collection: {t3 - t2:.1f} s")
    print(f"build_network (range {args.range:g} m): {t4 - t3:.1f} s, "
          f"{G.number_of_nodes()} nodes, {G.number_of_edges()} edges, "
          f"{G.graph['candidate_pairs']} candidate pairs")
    print(f"import + network: {t4 - t1:.1f} s")


if __name__ == "__main__":
    main()
