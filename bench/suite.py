"""The test suite's wall time: the README's pytest command, run as CI runs it.

Runs ``python -m pytest -q -n WORKERS --dist loadgroup --durations=0`` in this checkout
(``--select "not slow"``: without the tests over real sockets or child processes)
``--runs`` times, with ``--load`` CPU-bound processes beside it (CI's "another build running
beside it"), and prints per run the wall time, the CPU time it used (every process it
started; on a machine with few cores the suite is bound by it), the result line and the
summed test time; then the files whose tests took longest in total, summed over the runs. The
SITL tests run when ``../shared/sitl`` (or ``$SKYWAY_SITL_DIR``) holds ArduCopter SITL.

Before and after, on one machine in one hour: ``--at REV`` runs the suite of commit ``REV``
instead (from a git worktree, on this interpreter and its packages), and ``--tests-of REV``
runs only this checkout's tests that ``REV`` also had (same file and name): the same tests,
as they are now.

Run: ``.venv/bin/python bench/suite.py [--runs N] [--load K] [--workers N] [--select EXPR]
[--at REV | --tests-of REV]`` (each run takes a few minutes).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import multiprocessing
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DURATION = re.compile(r"^(\d+\.\d+)s (call|setup|teardown)\s+(\S+?)::")
RESULT = re.compile(r"^=*\s*(\d+ (passed|failed).*) in [\d.]+s")


def _burn() -> None:
    while True:
        pass


class NoCommit(Exception):
    """``git worktree add`` refused the commit (git has said why)."""


@contextlib.contextmanager
def checkout(rev: str) -> Iterator[Path]:
    """Commit ``rev`` in a temporary git worktree, removed afterwards."""
    top = Path(tempfile.mkdtemp(prefix="skyway-suite-"))
    where = top / "tree"
    added = subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach",
                            str(where), rev], check=False)
    if added.returncode != 0:
        shutil.rmtree(top, ignore_errors=True)
        msg = f"no commit {rev!r} to check out in {ROOT}"
        raise NoCommit(msg)
    try:
        yield where
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(where)],
                       check=False)
        shutil.rmtree(top, ignore_errors=True)


def _env(tree: Path) -> dict[str, str]:
    """Import the packages of ``tree`` (in the tests and in the processes they start); a
    worktree elsewhere finds this checkout's SITL as the checkout does."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    sitl = ROOT.parent / "shared" / "sitl"
    if "SKYWAY_SITL_DIR" not in env and sitl.is_dir():
        env["SKYWAY_SITL_DIR"] = str(sitl)
    return env


def node_ids(tree: Path) -> list[str]:
    """The node ids of the tests in ``tree``."""
    out = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q",
                          "-p", "no:cacheprovider"], cwd=tree, env=_env(tree),
                         capture_output=True, text=True, check=False).stdout
    return [line for line in out.splitlines() if "::" in line]


def run_once(workers: int, select: str | None, *, tree: Path = ROOT,
             ids: list[str] | None = None) -> tuple[float, float, str, dict[str, float]]:
    """One run: (wall seconds, CPU seconds, pytest's result line, summed seconds per file)."""
    cmd = [sys.executable, "-m", "pytest", "-q", "-n", str(workers), "--dist", "loadgroup",
           "--durations=0", "-p", "no:cacheprovider", *(["-m", select] if select else []),
           *(ids or [])]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    out = subprocess.run(cmd, cwd=tree, env=_env(tree), capture_output=True, text=True,
                         check=False).stdout
    wall = time.monotonic() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    per_file: dict[str, float] = collections.defaultdict(float)
    result = "no result line"
    for line in out.splitlines():
        if m := DURATION.match(line):
            per_file[m.group(3)] += float(m.group(1))
        elif m := RESULT.match(line):
            result = m.group(1)
    return wall, cpu, result, dict(per_file)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--load", type=int, default=0, help="CPU-bound processes beside the suite")
    ap.add_argument("--workers", type=int, default=5, help="pytest-xdist workers (README's: 5)")
    ap.add_argument("--select", help='a pytest -m expression, e.g. "not slow"')
    ap.add_argument("--top", type=int, default=12, help="files to list")
    which = ap.add_mutually_exclusive_group()
    which.add_argument("--at", metavar="REV", help="run the suite of commit REV instead")
    which.add_argument("--tests-of", metavar="REV",
                       help="run only the tests that commit REV also had, as they are now")
    args = ap.parse_args()
    with contextlib.ExitStack() as stack:
        tree, ids = ROOT, None
        try:
            if args.at:
                tree = stack.enter_context(checkout(args.at))
            elif args.tests_of:
                old = node_ids(stack.enter_context(checkout(args.tests_of)))
        except NoCommit as exc:
            ap.error(str(exc))
        if args.tests_of:
            now = set(node_ids(ROOT))
            ids = [i for i in old if i in now]
            if not ids:
                ap.error(f"no test of {args.tests_of} is here by that name")
            print(f"{len(ids)} of the {len(old)} tests of {args.tests_of} are here by name",
                  flush=True)
        burners = [multiprocessing.Process(target=_burn, daemon=True) for _ in range(args.load)]
        for b in burners:
            b.start()
        totals: dict[str, float] = collections.defaultdict(float)
        try:
            for i in range(args.runs):
                wall, cpu, result, per_file = run_once(args.workers, args.select, tree=tree,
                                                       ids=ids)
                for k, v in per_file.items():
                    totals[k] += v
                print(f"run {i + 1}: {wall:6.1f} s wall, {cpu:6.1f} s CPU, {result}, summed "
                      f"test time {sum(per_file.values()):.0f} s ({args.workers} workers, "
                      f"load {args.load})", flush=True)
        finally:
            for b in burners:
                b.terminate()
    print(f"\nlongest files (summed test seconds per run, mean of {args.runs}):")
    for name, total in sorted(totals.items(), key=lambda kv: -kv[1])[:args.top]:
        print(f"  {total / args.runs:6.1f}  {name}")


if __name__ == "__main__":
    main()
