"""The test suite's wall time: the README's pytest command, run as CI runs it.

Runs ``python -m pytest -q -n WORKERS --dist loadgroup --durations=0`` in this checkout
(``--select "not slow"``: without the tests over real sockets or child processes)
``--runs`` times, with ``--load`` CPU-bound processes beside it (CI's "another build running
beside it"), and prints per run the wall time, the result line and the summed test time; then
the files whose tests took longest in total, summed over the runs. The SITL tests run when
``../shared/sitl`` (or ``$SKYWAY_SITL_DIR``) holds ArduCopter SITL.

Run: ``.venv/bin/python bench/suite.py [--runs N] [--load K] [--workers N] [--select EXPR]``
(each run takes a few minutes).
"""

from __future__ import annotations

import argparse
import collections
import multiprocessing
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DURATION = re.compile(r"^(\d+\.\d+)s (call|setup|teardown)\s+(\S+?)::")
RESULT = re.compile(r"^=*\s*(\d+ (passed|failed).*) in [\d.]+s")


def _burn() -> None:
    while True:
        pass


def run_once(workers: int, select: str | None) -> tuple[float, str, dict[str, float]]:
    """One run: (wall seconds, pytest's result line, summed seconds per test file)."""
    cmd = [sys.executable, "-m", "pytest", "-q", "-n", str(workers), "--dist", "loadgroup",
           "--durations=0", "-p", "no:cacheprovider", *(["-m", select] if select else [])]
    t0 = time.monotonic()
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False).stdout
    wall = time.monotonic() - t0
    per_file: dict[str, float] = collections.defaultdict(float)
    result = "no result line"
    for line in out.splitlines():
        if m := DURATION.match(line):
            per_file[m.group(3)] += float(m.group(1))
        elif m := RESULT.match(line):
            result = m.group(1)
    return wall, result, dict(per_file)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--load", type=int, default=0, help="CPU-bound processes beside the suite")
    ap.add_argument("--workers", type=int, default=5, help="pytest-xdist workers (README's: 5)")
    ap.add_argument("--select", help='a pytest -m expression, e.g. "not slow"')
    ap.add_argument("--top", type=int, default=12, help="files to list")
    args = ap.parse_args()
    burners = [multiprocessing.Process(target=_burn, daemon=True) for _ in range(args.load)]
    for b in burners:
        b.start()
    totals: dict[str, float] = collections.defaultdict(float)
    try:
        for i in range(args.runs):
            wall, result, per_file = run_once(args.workers, args.select)
            for k, v in per_file.items():
                totals[k] += v
            print(f"run {i + 1}: {wall:6.1f} s wall, {result}, summed test time "
                  f"{sum(per_file.values()):.0f} s ({args.workers} workers, load {args.load})",
                  flush=True)
    finally:
        for b in burners:
            b.terminate()
    print(f"\nlongest files (summed test seconds per run, mean of {args.runs}):")
    for name, total in sorted(totals.items(), key=lambda kv: -kv[1])[:args.top]:
        print(f"  {total / args.runs:6.1f}  {name}")


if __name__ == "__main__":
    main()
