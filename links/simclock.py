"""The simulators' clocks: vehicle seconds on the event loop's clock, or on the wall clock.

``LoopClock`` reads ``asyncio.get_running_loop().time()`` and runs ``speedup`` times its rate.
On an ordinary loop that is the wall clock (a sped-up real-time simulation, as the ground
station plays it); on ``gcs.simtime.VirtualTimeLoop`` the loop's time is vehicle time itself,
so the vehicle runs at ``speedup`` 1 and shares one clock with the mission runner: the flight
is then stepped identically at any playback speed. ``SimClock`` runs ``speedup`` times the
wall clock (``time.monotonic``): the loopback MAVLink simulator's, which steps in its own thread.
"""

from __future__ import annotations

import asyncio
import math
import time


class LoopClock:
    """Vehicle seconds: ``start_s`` plus ``speedup`` times the loop seconds since ``rebase``."""

    def __init__(self, speedup: float = 1.0, start_s: float = 0.0) -> None:
        _check(speedup)
        self.speedup = speedup
        self._sim0 = start_s
        self._loop0: float | None = None  # anchored at the first rebase on a running loop

    def now(self) -> float:
        """The vehicle time now (``start_s`` until anchored on a running loop)."""
        if self._loop0 is None:
            return self._sim0
        return self._sim0 + (asyncio.get_running_loop().time() - self._loop0) * self.speedup

    def rebase(self, sim_s: float) -> None:
        """Say that the vehicle time now is ``sim_s`` (at start, and after falling behind)."""
        self._sim0 = sim_s
        self._loop0 = asyncio.get_running_loop().time()

    def set_speedup(self, speedup: float) -> None:
        """Run ``speedup`` times the loop's rate from now on (a playback speed control)."""
        _check(speedup)
        if self._loop0 is not None:
            self.rebase(self.now())
        self.speedup = speedup

    def wall(self, sim_seconds: float) -> float:
        """Loop seconds that ``sim_seconds`` of vehicle time take."""
        return sim_seconds / self.speedup


class SimClock:
    """Simulated seconds that run ``speedup`` times faster than the wall clock."""

    def __init__(self, speedup: float = 1.0, start_s: float = 0.0) -> None:
        if not speedup > 0:
            msg = f"speedup must be > 0, got {speedup}"
            raise ValueError(msg)
        self.speedup = speedup
        self._sim0 = start_s
        self._wall0 = time.monotonic()

    def now(self) -> float:
        """The simulated time now."""
        return self._sim0 + (time.monotonic() - self._wall0) * self.speedup

    def rebase(self, sim_s: float) -> None:
        """Say that the simulated time now is ``sim_s`` (after falling behind)."""
        self._sim0 = sim_s
        self._wall0 = time.monotonic()

    def wall(self, sim_seconds: float) -> float:
        """Wall seconds that ``sim_seconds`` of simulated time take."""
        return sim_seconds / self.speedup


def _check(speedup: float) -> None:
    if not (speedup > 0 and math.isfinite(speedup)):
        msg = f"speedup must be a finite number > 0, got {speedup}"
        raise ValueError(msg)
