"""Simulated time for in-process flights: an event loop whose clock is the vehicle's clock.

A simulated flight is the ``sim`` vehicle's physics task, the ``MissionRunner`` and whatever
else shares the loop (a sampler, a fleet of such pairs). On ``VirtualTimeLoop`` the loop's
``time()`` *is* vehicle time in seconds: every ``asyncio.sleep`` and timeout, the vehicle's
physics ticks and the runner's checks are ordered on that one clock, and the clock only jumps
from one due timer to the next. So a flight is the same sequence of steps however fast it is
played, and two runs of the same request and seed give the same stops, SoC and events.

Playback speed (``speedup``) only decides how long the loop *waits* before a jump: ``None``
("max") never waits, as fast as the CPU goes; ``K`` waits until the wall clock has run
``1/K`` of the virtual interval since the last anchor (so K times real time when the CPU
keeps up; when it does not, the flight runs slower, still stepped identically). The speed may
change at any time, from any thread (``set_speedup``), for a ground station's speed control.

Work handed to a thread (``asyncio.to_thread`` / ``run_in_executor``: the runner's replans)
is waited for deterministically: *time stands still while the thread works, and the answer
arrives a fixed* ``thread_cost_s`` *later*. The loop blocks on the worker (no callback runs
and the clock does not move meanwhile), then delivers its result ``thread_cost_s`` vehicle
seconds after the call. We chose this over charging the measured solve time, which would
make the flight depend on the machine's speed and load, and over a free (zero-time) answer,
which would hide that a vehicle keeps hovering and draining while its planner thinks. The
price: a worker must not wait on the loop itself (no ``run_coroutine_threadsafe`` back into
it), or it deadlocks; the planners are plain computations.

The clock can also be *held* (``hold``): it then stands still, whatever the speed, until
``advance(seconds)`` lets it run that much further (or ``release`` lets it go): a paused
simulator that a test or a user steps. Work that needs no timer still runs while held.

``run_virtual(coro, speedup=None)`` runs a coroutine on a fresh loop; the ``sim`` vehicle
then runs at ``speedup`` 1 of the loop (``links.simclock.LoopClock``).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextvars
import math
import selectors
import threading
import time
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

T = TypeVar("T")

THREAD_COST_S = 0.1  # vehicle seconds a worker thread's answer takes (a replan's solve)
MAX_BEHIND_S = 0.25  # wall seconds a paced loop may fall behind before it re-anchors


def parse_speedup(text: str) -> float | None:
    """``--speedup``: a finite number > 0, or ``max`` (None: as fast as the CPU goes)."""
    t = text.strip().lower()
    if t == "max":
        return None
    msg = f"must be a number > 0 or 'max', got {text!r}"
    try:
        value = float(t)
    except ValueError:
        raise ValueError(msg) from None
    if not (value > 0 and math.isfinite(value)):
        raise ValueError(msg)
    return value


def speedup_label(speedup: float | None) -> str:
    """``max`` or ``20x``."""
    return "max" if speedup is None else f"{speedup:g}x"


class _VirtualSelector(selectors.BaseSelector):
    """Instead of blocking for ``timeout``, advance the virtual clock by it (after a paced wait).

    Real I/O (the loop's self-pipe, through which other threads call in) is still polled, so a
    call from another thread wakes a paced wait early; the clock then moves only as far as the
    wall clock has run at the current speed.
    """

    def __init__(self, speedup: float | None) -> None:
        self._real = selectors.DefaultSelector()
        self._lock = threading.Lock()
        self.now = 0.0
        self.speedup = speedup
        self._v0 = 0.0
        self._w0 = time.monotonic()
        self.behind_s = 0.0  # the largest wall lag seen behind the pace (a slow machine)
        self.limit: float | None = None  # held: the clock does not pass this

    def anchor(self, speedup: float | None) -> None:
        with self._lock:
            self.speedup = speedup
            self._v0 = self.now
            self._w0 = time.monotonic()

    def hold_at(self, limit: float | None) -> None:
        with self._lock:
            self.limit = limit
            self._v0 = self.now
            self._w0 = time.monotonic()

    def register(self, fileobj: Any, events: int, data: Any = None) -> selectors.SelectorKey:
        return self._real.register(fileobj, events, data)

    def unregister(self, fileobj: Any) -> selectors.SelectorKey:
        return self._real.unregister(fileobj)

    def modify(self, fileobj: Any, events: int, data: Any = None) -> selectors.SelectorKey:
        return self._real.modify(fileobj, events, data)

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        ready = self._real.select(0)
        if ready or timeout == 0:
            return ready
        if timeout is None:  # nothing scheduled: only a call from another thread can wake us
            return self._real.select(None)
        target = self.now + timeout
        with self._lock:
            speedup, v0, w0, limit = self.speedup, self._v0, self._w0, self.limit
        if limit is not None and target > limit:
            if self.now >= limit:  # held: only a call from another thread moves us on
                return self._real.select(None)
            target = limit
        if speedup is not None:
            wait = w0 + (target - v0) / speedup - time.monotonic()
            if wait > 0:
                ready = self._real.select(wait)
                if ready:  # woken early: move as far as the wall clock has run
                    ran = v0 + (time.monotonic() - w0) * speedup
                    self.now = min(max(ran, self.now), target)
                    return ready
            elif -wait > MAX_BEHIND_S:  # the CPU cannot keep up: slip instead of bursting
                self.behind_s = max(self.behind_s, -wait)
                self.now = target
                self.anchor(speedup)
                return []
        self.now = target
        return []

    def close(self) -> None:
        self._real.close()

    def get_map(self) -> Any:
        return self._real.get_map()


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """An event loop whose ``time()`` is vehicle time; see the module docstring."""

    def __init__(self, speedup: float | None = None, *,
                 thread_cost_s: float = THREAD_COST_S) -> None:
        if speedup is not None and not (speedup > 0 and math.isfinite(speedup)):
            msg = f"speedup must be a number > 0 or None (max), got {speedup}"
            raise ValueError(msg)
        self._vsel = _VirtualSelector(speedup)
        self.thread_cost_s = thread_cost_s
        self._workers: concurrent.futures.ThreadPoolExecutor | None = None
        super().__init__(self._vsel)

    def time(self) -> float:
        return self._vsel.now

    @property
    def speedup(self) -> float | None:
        """Playback speed: K times real time, or None (as fast as the CPU goes)."""
        return self._vsel.speedup

    def set_speedup(self, speedup: float | None) -> None:
        """Change the playback speed from now on; safe from any thread."""
        if speedup is not None and not (speedup > 0 and math.isfinite(speedup)):
            msg = f"speedup must be a number > 0 or None (max), got {speedup}"
            raise ValueError(msg)
        self._vsel.anchor(speedup)
        if not self.is_closed():
            self.call_soon_threadsafe(lambda: None)  # wake a paced wait

    @property
    def behind_s(self) -> float:
        """The largest wall lag behind the pace so far (0 when the machine kept up)."""
        return self._vsel.behind_s

    @property
    def held(self) -> bool:
        """Whether the clock is held (it stops at ``advance``'s limit)."""
        return self._vsel.limit is not None

    def hold(self) -> None:
        """Stop the clock where it is; safe from any thread."""
        self._set_limit(self._vsel.now)

    def advance(self, seconds: float) -> None:
        """Let a held clock run ``seconds`` further (at the playback speed), then stop again."""
        if not (seconds >= 0 and math.isfinite(seconds)):
            msg = f"advance: seconds must be a finite number >= 0, got {seconds}"
            raise ValueError(msg)
        limit = self._vsel.limit
        self._set_limit((self._vsel.now if limit is None else limit) + seconds)

    def release(self) -> None:
        """Let a held clock run on at the playback speed."""
        self._set_limit(None)

    def _set_limit(self, limit: float | None) -> None:
        self._vsel.hold_at(limit)
        if not self.is_closed():
            self.call_soon_threadsafe(lambda: None)  # wake a held or paced wait

    def run_in_executor(  # type: ignore[override]
        self, executor: Any, func: Callable[..., T], *args: Any,
    ) -> asyncio.Future[T]:
        """Run ``func`` in a worker while the loop (and its clock) stands still; the result
        arrives ``thread_cost_s`` later."""
        if self.is_closed():
            msg = "Event loop is closed"
            raise RuntimeError(msg)
        if executor is None:
            if self._workers is None:
                self._workers = concurrent.futures.ThreadPoolExecutor(
                    max_workers=1, thread_name_prefix="skyway-virtual")
            executor = self._workers
        ctx = contextvars.copy_context()
        work = executor.submit(ctx.run, func, *args)
        concurrent.futures.wait([work])  # time stands still while the thread works
        out: asyncio.Future[T] = self.create_future()

        def deliver() -> None:
            if out.cancelled():
                return
            exc = work.exception()
            if exc is not None:
                out.set_exception(exc)
            else:
                out.set_result(work.result())

        self.call_at(self.time() + self.thread_cost_s, deliver)
        return out

    def close(self) -> None:
        if self._workers is not None:
            self._workers.shutdown(wait=False)
            self._workers = None
        super().close()


def new_loop(speedup: float | None = None) -> VirtualTimeLoop:
    """A fresh ``VirtualTimeLoop`` at ``speedup`` (None: max)."""
    return VirtualTimeLoop(speedup)


def run_virtual(coro: Coroutine[Any, Any, T], speedup: float | None = None) -> T:
    """Run ``coro`` to completion on a fresh ``VirtualTimeLoop`` at ``speedup`` (None: max)."""
    with asyncio.Runner(loop_factory=lambda: VirtualTimeLoop(speedup)) as runner:
        return runner.run(coro)


class LinkLag:
    """How far vehicle time runs ahead of what a link has seen, in vehicle seconds.

    A simulator over sockets (our MAVLink simulator, SITL, the Tello emulator) runs its own
    clock, faster than the wall clock when sped up; the link learns of it from state packets.
    A snapshot whose state is ``age`` wall seconds old shows the vehicle as it was ``age``
    times the vehicle's clock rate ago: the link reports that as ``Telemetry.lag_s``, sampled
    here at every runner event."""

    def __init__(self, speedup: float) -> None:
        self.speedup = speedup
        self.samples: list[float] = []

    def sample(self, lag_s: float) -> None:
        """Record one lag sample (vehicle seconds)."""
        if math.isfinite(lag_s):
            self.samples.append(lag_s)

    def to_json(self) -> dict[str, Any]:
        """The flight-log record ``link_lag``: mean, 95th percentile and largest lag."""
        v = sorted(self.samples)
        if not v:
            return {"kind": "link_lag", "speedup": self.speedup, "samples": 0}
        return {"kind": "link_lag", "speedup": self.speedup, "samples": len(v),
                "mean_s": round(sum(v) / len(v), 3),
                "p95_s": round(v[min(int(0.95 * len(v)), len(v) - 1)], 3),
                "max_s": round(v[-1], 3)}
