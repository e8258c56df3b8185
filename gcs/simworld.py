"""A world for in-process simulated vehicles: one paced virtual clock on its own thread.

The ground station plays its ``sim`` vehicles for a watching user (10x real time, say), while
its own event loop draws the screen, takes keys and plans. Were the vehicles and the mission
runners flying them on that loop, every redraw or busy moment would let the vehicle fly on in
vehicle time while the runner waited: its reactions would come late by seconds of flight and
the outcome would follow the machine's load. ``SimWorld`` runs them instead on a
``gcs.simtime.VirtualTimeLoop`` in a thread of its own, paced at the playback speed: vehicle
physics and runner share one clock that only moves from one due timer to the next, so a
flight is stepped the same at any speed and under any load (on a slow machine it plays
slower, never differently). The user interface hands work in with ``run`` / ``submit`` /
``call`` and reads the vehicles' telemetry snapshots; the speed may change at any time.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import threading
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

from gcs.simtime import VirtualTimeLoop

T = TypeVar("T")

CLOSE_TIMEOUT_S = 5.0  # wall seconds ``close`` waits for the world's tasks to unwind


class SimWorld:
    """A paced ``VirtualTimeLoop`` on a daemon thread, started on first use."""

    def __init__(self, speedup: float | None = 10.0, *, name: str = "skyway-simworld") -> None:
        self.loop = VirtualTimeLoop(speedup)
        self._name = name
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._closed = False

    # ------------------------------------------------------------------------------- clock
    @property
    def speedup(self) -> float | None:
        """Playback speed: K times real time, or None (as fast as the CPU goes)."""
        return self.loop.speedup

    def set_speedup(self, speedup: float | None) -> None:
        """Play K times real time from now on (the clock runs on from where it is)."""
        self.loop.set_speedup(speedup)

    def now(self) -> float:
        """The world's clock (vehicle seconds since it started)."""
        return self.loop.time()

    def hold(self) -> None:
        """Stop the world's clock (a paused simulator); work without timers still runs."""
        self.loop.hold()

    def advance(self, seconds: float) -> None:
        """Let a held world run ``seconds`` further, then stop again."""
        self.loop.advance(seconds)

    def release(self) -> None:
        """Let a held world run on."""
        self.loop.release()

    @property
    def behind_s(self) -> float:
        """The largest wall lag behind the pace so far (0 when the machine kept up)."""
        return self.loop.behind_s

    # ------------------------------------------------------------------------------- work
    def submit(self, coro: Coroutine[Any, Any, T]) -> concurrent.futures.Future[T]:
        """Run ``coro`` on the world's loop; from any thread."""
        try:
            self._start()
        except RuntimeError:
            coro.close()  # never to run: say so now, not as a warning at collection
            raise
        return asyncio.run_coroutine_threadsafe(coro, self.loop)

    async def run(self, coro: Coroutine[Any, Any, T]) -> T:
        """Await ``coro`` run on the world's loop, from another loop; cancelling the caller
        cancels it there too."""
        return await asyncio.wrap_future(self.submit(coro))

    def call(self, fn: Callable[..., Any], *args: Any) -> None:
        """Call ``fn(*args)`` soon on the world's loop (for objects that live there)."""
        self._start()
        self.loop.call_soon_threadsafe(fn, *args)

    def _start(self) -> None:
        with self._lock:
            if self._closed:
                msg = "the simulated world is closed"
                raise RuntimeError(msg)
            if self._thread is None:
                self._thread = threading.Thread(target=self._main, name=self._name,
                                                daemon=True)
                self._thread.start()

    def _main(self) -> None:
        asyncio.set_event_loop(self.loop)
        try:
            self.loop.run_forever()
        finally:
            # What is left unwinds at once: no hold, no pacing.
            self.loop.release()
            self.loop.set_speedup(None)
            tasks = asyncio.all_tasks(self.loop)
            for task in tasks:
                task.cancel()
            if tasks:
                with contextlib.suppress(Exception):
                    self.loop.run_until_complete(
                        asyncio.gather(*tasks, return_exceptions=True))
            self.loop.close()

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> None:
        """Stop the world: its tasks are cancelled, its thread joined. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            thread = self._thread
        if thread is None:
            self.loop.close()
            return
        self.loop.call_soon_threadsafe(self.loop.stop)
        thread.join(timeout_s)


__all__ = ["SimWorld"]
