"""The planner matrix: every back-end over city sizes, drone families, busy shares and low SoC.

Cities: seeded synthetic cities (maps.synth, seed 1) of 250, 1,000 and 5,000 buildings, their
network built once at the widest drone's width and the cities' 500 m range. Drones (below):
``fast-charge`` (2 %/s CC), ``slow-charge`` (issue 13's quadcopter: drains 1 %/s, charges
0.4 %/s CC-CV, 25 s per stop, payload up to 2.5 kg) and ``heavy-lift`` (a 25 kg airframe
carrying up to 10 kg). Busy windows on 0, 10 % and 30 % of the pads; starting SoC uniform in
[0.35, 1]. Per cell and back-end (planners.matrix): median, p95 and max solve ms, share solved,
misses against ``exact``, checker violations, mean and max gap to ``exact``; ``milp`` (the
corridor MILP, up to ~1 s a request) runs on the 250 and 1,000-building cities only
(``--milp-sizes``); one run prints the whole table (``--json``: the rows as JSON). ``--quick``
runs a smaller sample.

``--repro`` runs the issue's single cell instead: a 200-building city, the slow-charging drone,
30 % busy, 1,000 requests.

    .venv/bin/python bench/planners.py [--quick] [--requests 60] [--json] [--repro]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from _cities import MORE_DRONES, city

from planners.matrix import DRONES, HEADER, Cell, CellStats, row_cells, run_cell


def print_table(rows: list[CellStats]) -> None:
    """The matrix as an aligned text table."""
    cells = [HEADER, *[row_cells(s) for s in rows]]
    widths = [max(len(c[i]) for c in cells) for i in range(len(HEADER))]
    for k, c in enumerate(cells):
        print("  ".join(x.ljust(w) if i < 5 else x.rjust(w)
                        for i, (x, w) in enumerate(zip(c, widths, strict=True))))
        if k == 0:
            print("  ".join("-" * w for w in widths))


def condensed(rows: list[CellStats]) -> str:
    """One Markdown row per cell: each back-end's median/p95/max ms, misses and mean gap."""
    by: dict[tuple[str, str, float], dict[str, CellStats]] = {}
    for r in rows:
        by.setdefault((r.city, r.drone, r.busy_fraction), {})[r.planner] = r
    names = list(dict.fromkeys(r.planner for r in rows))
    head = ["city", "drone", "busy"] + [f"{n} ms (med / p95 / max)" for n in names] + [
        f"{n} missed, gap" for n in names if n != "exact"] + ["exact set-up ms"] * (
        "exact" in names)
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (c, d, b), cell in by.items():
        # A back-end that did not run on this cell (milp beyond --milp-sizes) shows a dash.
        ms = [f"{cell[n].median_ms:.1f} / {cell[n].p95_ms:.1f} / {cell[n].max_ms:.1f}"
              if n in cell else "-" for n in names]
        gaps = [f"{cell[n].misses}, {round(100 * (cell[n].mean_gap or 0.0), 2) + 0.0:.2f}%"
                if n in cell else "-" for n in names if n != "exact"]
        setup = [f"{cell['exact'].setup_ms:.0f}"] if "exact" in names else []
        out.append("| " + " | ".join([c, d, f"{100 * b:.0f}%", *ms, *gaps, *setup]) + " |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a smaller sample (20 per cell)")
    ap.add_argument("--requests", type=int, default=None, help="requests per cell (60)")
    ap.add_argument("--sizes", default="250,1000,5000")
    ap.add_argument("--drones", default=",".join(DRONES),
                    help=f"the matrix's {', '.join(DRONES)}, or {', '.join(MORE_DRONES)}")
    ap.add_argument("--busy", default="0,0.1,0.3")
    ap.add_argument("--planners", default="exact,mixed,paper,milp")
    ap.add_argument("--milp-sizes", default="250,1000",
                    help="city sizes milp runs on (it takes up to ~1 s a request)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--markdown", action="store_true", help="also print one row per cell")
    ap.add_argument("--repro", action="store_true", help="the issue's 200-building cell")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/skyway-bench"),
                    help="where built networks are pickled ('' for none)")
    args = ap.parse_args()
    cache = args.cache if str(args.cache) else None
    planners = args.planners.split(",")
    n_req = args.requests or (20 if args.quick else 60)
    if args.repro:
        plan = [(200, "slow-charge", 0.3)]
        n_req = args.requests or 1000
    else:
        plan = [(int(n), d, float(b)) for n in args.sizes.split(",")
                for d in args.drones.split(",") for b in args.busy.split(",")]
    families = {**DRONES, **MORE_DRONES}
    unknown = sorted({d for _, d, _ in plan} - families.keys())
    if unknown:
        ap.error(f"--drones: unknown drone {unknown[0]!r}; known: {', '.join(families)}")
    t0 = time.perf_counter()
    rows: list[CellStats] = []
    graphs: dict[int, Any] = {}
    for n, drone, busy in plan:
        if n not in graphs:
            graphs[n] = city(n, cache)
        profile, payload = families[drone]
        cell = Cell(city=f"synth-{n}", graph=graphs[n], profile=profile, busy_fraction=busy,
                    max_payload_kg=payload, requests=n_req, seed=args.seed)
        milp_sizes = {int(x) for x in args.milp_sizes.split(",") if x}
        got = run_cell(cell, [p for p in planners if p != "milp" or n in milp_sizes])
        rows += got
        worst = max(got, key=lambda s: s.max_ms)
        print(f"[{time.perf_counter() - t0:5.0f} s] synth-{n} {drone} busy {busy:g}: slowest "
              f"{worst.planner} max {worst.max_ms:.0f} ms", file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps([r.to_json() for r in rows], indent=1))
    else:
        print(f"\n{len(plan)} cells x {n_req} requests, {time.perf_counter() - t0:.0f} s\n")
        print_table(rows)
        if args.markdown:
            print()
            print(condensed(rows))


if __name__ == "__main__":
    main()
