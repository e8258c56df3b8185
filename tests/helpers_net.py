"""Loopback ports for tests that must name one before anything binds it (a simulator that
sends to a ground station's port, a child process told where to listen).

A port the kernel handed out to ``bind(0)`` and that was then closed can be handed to someone
else before the test binds it again; under a parallel suite that happens. These ports come
from below the kernel's ephemeral range (``/proc/sys/net/ipv4/ip_local_port_range``), which it
never hands out by itself, from a block of its own for each pytest-xdist worker, in turn, and
only once a bind of the kind asked for has succeeded on them.
"""

from __future__ import annotations

import itertools
import os
import socket
from pathlib import Path

BLOCK = 600  # ports per xdist worker
WORKERS = 12  # blocks below the ephemeral range (workers beyond share blocks)


def _lowest_ephemeral() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768  # Linux's default


def _worker_index() -> int:
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")  # "gw3"; absent without xdist
    digits = worker.removeprefix("gw")
    return int(digits) % WORKERS if digits.isdigit() else 0


_BASE = _lowest_ephemeral() - BLOCK * (WORKERS - _worker_index())
_next = itertools.cycle(range(_BASE, _BASE + BLOCK))


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A loopback port of ``kind`` (UDP by default) that no other test worker is given and
    that the kernel does not hand out to ``bind(0)``; bound once and closed to check it."""
    for _ in range(BLOCK):
        port = next(_next)
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    msg = f"no free loopback port in {_BASE}..{_BASE + BLOCK - 1}"
    raise RuntimeError(msg)
