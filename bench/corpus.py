"""Record (or check) a corpus of plans from every back-end, to show a refactor changes nothing.

For Sydney, the testbed and a 250-building synthetic city: ``--requests`` seeded requests
(planners.compare's generator, plus a seeded starting SoC in [0.35, 1]), busy windows on 10 %
of the pads, through every registered back-end. Each line of the corpus is one request's
result as plan JSON without ``solve_ms`` (the one field that is wall time). ``--out FILE``
writes it; ``--check FILE`` compares with a saved corpus and prints every differing line.
Prints the number of plans and the corpus's sha256.

    .venv/bin/python bench/corpus.py --out /tmp/corpus-before.jsonl
    .venv/bin/python bench/corpus.py --check /tmp/corpus-before.jsonl
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import random
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from planners.compare import random_requests, typical_trip_s, with_busy_windows
from planners.energy import DroneProfile
from planners.registry import backends, make_planner


def maps() -> Iterator[tuple[str, Any, DroneProfile]]:
    """The three maps, each with its own default drone and range."""
    from gcs.cmd_map import network_from_args
    from maps.network import build_network
    from maps.synth import synth_city
    from planners.energy import DEFAULT_PROFILE, load_profile

    for name in ("sydney-cbd", "testbed"):
        ns = argparse.Namespace(map=name, drone=None, width=None, clearance=None,
                                max_range=None)
        _, graph, profile = network_from_args(ns)
        yield name, graph, profile
    city = synth_city(250, seed=7)
    profile = load_profile(city.drone or DEFAULT_PROFILE)
    yield "synth-250", build_network(city, width_m=profile.width_m,
                                     max_range_m=city.max_range_m), profile


def corpus(requests: int, seed: int) -> Iterator[str]:
    """The corpus lines, in a fixed order."""
    for name, graph, profile in maps():
        rng = random.Random(seed)
        reqs = random_requests(graph, profile, requests, rng)
        reqs = [dataclasses.replace(r, soc=round(rng.uniform(0.35, 1.0), 3)) for r in reqs]
        g, _ = with_busy_windows(graph, profile, 0.1, rng, typical_trip_s(graph, profile, reqs))
        for backend in backends():
            planner = make_planner(backend.name, g, profile)
            if getattr(planner, "refusal", None):
                yield json.dumps({"map": name, "planner": backend.name, "refused": True})
                continue
            for i, r in enumerate(reqs):
                out = planner.plan(r).to_json()
                out.pop("solve_ms", None)
                yield json.dumps({"map": name, "i": i, **out}, sort_keys=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--requests", type=int, default=150)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--check", type=Path)
    args = ap.parse_args()
    lines = list(corpus(args.requests, args.seed))
    digest = hashlib.sha256("\n".join(lines).encode()).hexdigest()
    plans = sum('"feasible": true' in ln for ln in lines)
    print(f"{len(lines)} results ({plans} plans), sha256 {digest}")
    if args.out:
        args.out.write_text("\n".join(lines) + "\n")
    if args.check:
        old = args.check.read_text().splitlines()
        diff = [(i, a, b) for i, (a, b) in enumerate(zip(old, lines, strict=False)) if a != b]
        if len(old) != len(lines):
            print(f"DIFFERENT: {len(old)} lines saved, {len(lines)} now")
        for i, a, b in diff[:20]:
            print(f"line {i}:\n  saved {a}\n  now   {b}")
        print("IDENTICAL" if not diff and len(old) == len(lines) else f"{len(diff)} lines differ")
        sys.exit(0 if not diff and len(old) == len(lines) else 1)


if __name__ == "__main__":
    main()
