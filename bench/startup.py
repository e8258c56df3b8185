"""Benchmark how fast the command line starts: ``skyway --help``, and ``skyway sim mavlink``
until it prints its vehicle URL (what a script or a test waits for before connecting).

Each is started ``--runs`` times (default 5) as a fresh process of this interpreter on this
checkout; printed: the median and the slowest wall time.

    .venv/bin/python bench/startup.py [--runs 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def _help() -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "gcs", "--help"], capture_output=True, check=True,
                   env=ENV, cwd=ROOT)
    return time.perf_counter() - t0


def _sim() -> float:
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "gcs", "sim", "mavlink", "--listen",
                             "udpout:127.0.0.1:9", "--map", "testbed"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env=ENV, cwd=ROOT)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        took = time.perf_counter() - t0
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    if not line.startswith("mavlink:"):
        msg = f"skyway sim mavlink printed {line!r}, not its vehicle URL"
        raise SystemExit(msg)
    return took


def main() -> None:
    """Parse options and run."""
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    for name, start in (("skyway --help", _help), ("skyway sim mavlink (URL printed)", _sim)):
        times = [start() for _ in range(args.runs)]
        print(f"{name}: median {statistics.median(times):.2f} s, slowest {max(times):.2f} s "
              f"({args.runs} runs)")


if __name__ == "__main__":
    main()
