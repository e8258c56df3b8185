"""The ``sim`` backend: an in-process simulated copter, no sockets, for fast tests and demos.

It steps the same ``links.copter.Copter`` as the MAVLink simulator in an asyncio task, on a
``links.simclock.LoopClock``: ``opts.speedup`` times the event loop's clock. On an ordinary loop
that is a sped-up real-time flight; on ``gcs.simtime.VirtualTimeLoop`` (speedup 1) the loop's
time is vehicle time, shared with the mission runner, so the flight is deterministic. Landing
on a pad with a charger recharges it; ``drain_factor`` and ``payload_kg`` may be changed at run
time (headwind injection, parcels); below ``failsafe_soc`` (the profile's reserve) it lands
where it is. Its one optional capability is ``sim``, itself (``links.capabilities.SimControls``:
those knobs and its ``clock``); it has no geofence, stored mission or mission pads.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from links.copter import Copter
from links.frames import LocalFrame
from links.kinematics import PHYSICS_DT, battery_voltage
from links.simclock import LoopClock
from links.vehicle import (
    CommandDenied,
    LandedState,
    LinkError,
    LinkTimeout,
    Telemetry,
    Vehicle,
)
from planners.energy import DEFAULT_PROFILE, PROFILES

if TYPE_CHECKING:
    from links.options import VehicleOptions

MAV_RESULT_DENIED = 2
MAV_RESULT_FAILED = 4
TICK_S = 0.1  # vehicle seconds between physics catch-ups (and telemetry snapshots)
MAX_CATCHUP_S = 30.0  # simulated seconds stepped at most per tick; beyond that the clock slips


class SimVehicle(Vehicle):
    """An in-process vehicle flying ``Copter`` kinematics with the planners' energy model."""

    def __init__(self, opts: VehicleOptions) -> None:
        self.url = "sim" if opts.battery == "charges" else f"sim:{opts.battery}"
        self.opts = opts
        self.profile = opts.profile or PROFILES[DEFAULT_PROFILE]
        self.copter = Copter(self.profile, pads=opts.pads, start=opts.start, soc=opts.soc)
        self.copter.kin.pad_charging = opts.battery == "charges"
        self.copter.set_mode("GUIDED")
        self.frame = LocalFrame(opts.origin)
        self.clock = LoopClock(opts.speedup)
        self.sim: SimVehicle = self  # its own knobs and clock are the simulator controls
        self._task: asyncio.Task[None] | None = None
        self._telemetry: Telemetry | None = None
        self._changed: asyncio.Event | None = None

    # --- run-time knobs ---------------------------------------------------------------------
    @property
    def drain_factor(self) -> float:
        """Multiplier on the energy model's drain (1 = as planned; 1.5 = a headwind)."""
        return self.copter.kin.drain_factor

    @drain_factor.setter
    def drain_factor(self, value: float) -> None:
        self.copter.kin.drain_factor = value

    @property
    def payload_kg(self) -> float:
        """The parcel carried, which raises drain by the mass**1.5 law."""
        return self.copter.kin.payload_kg

    @payload_kg.setter
    def payload_kg(self, value: float) -> None:
        self.copter.kin.payload_kg = value

    @property
    def failsafe_soc(self) -> float:
        """Below this SoC in flight the vehicle lands where it is."""
        return self.copter.failsafe_soc

    @failsafe_soc.setter
    def failsafe_soc(self, value: float) -> None:
        self.copter.failsafe_soc = value

    @property
    def can_charge(self) -> bool:
        """Landing on a pad with a charger recharges the simulated battery (``battery``
        "charges", the default; "resets" and "drains" play SITL and a real Tello)."""
        return self.opts.battery == "charges"

    @property
    def telemetry(self) -> Telemetry | None:
        """The latest snapshot (refreshed every tick)."""
        return self._telemetry

    # --- lifecycle --------------------------------------------------------------------------
    async def connect(self, timeout_s: float = 10.0) -> None:
        """Start the physics task; the simulated vehicle is ready at once."""
        if self._task is None:
            self._changed = asyncio.Event()
            self.clock.rebase(self.copter.state.time_s)
            self._snapshot()
            self._task = asyncio.create_task(self._run(), name="skyway-sim-physics")

    async def close(self) -> None:
        """Stop the physics task."""
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    async def _run(self) -> None:
        while True:
            target = self.clock.now()
            lag = target - self.copter.state.time_s
            if lag > MAX_CATCHUP_S:
                lag = MAX_CATCHUP_S
                self.clock.rebase(self.copter.state.time_s + lag)
            steps = int(lag / PHYSICS_DT + 1e-6)  # whole steps; 0.1 / 0.02 is 5, not 4
            for _ in range(steps):
                self.copter.step(PHYSICS_DT)
            self._snapshot()
            await asyncio.sleep(TICK_S / self.clock.speedup)

    def _snapshot(self) -> None:
        s = self.copter.state
        lat, lon, alt = self.frame.to_geodetic(s.x, s.y, s.z)
        self._telemetry = Telemetry(
            time_s=s.time_s, x=s.x, y=s.y, z=s.z, lat=lat, lon=lon, alt=alt,
            heading_deg=s.heading_deg, speed_mps=s.speed_mps, soc=s.soc,
            voltage=battery_voltage(s.soc), armed=s.armed, mode=s.mode, landed=s.landed,
            gps_ok=True, ekf_ok=True, heartbeat_age_s=0.0, link_ok=True,
        )
        if self._changed is not None:
            self._changed.set()
            self._changed = asyncio.Event()

    def _require_running(self, command: str) -> None:
        if self._task is None:
            raise LinkError(self.url, command, "not connected")

    async def _tick(self) -> None:
        """Wait for the next physics tick."""
        ev = self._changed
        if ev is not None:
            await ev.wait()

    async def _wait(
        self, command: str, done: Callable[[], bool], timeout_sim_s: float
    ) -> None:
        """Wait (in simulated time) until ``done()`` is true; fail on a failsafe or timeout."""
        start = self.copter.state.time_s
        mode = self.copter.mode
        while not done():
            if self.copter.mode != mode:
                raise LinkError(
                    self.url, command, f"interrupted: mode changed to {self.copter.mode}"
                )
            if self.copter.state.time_s - start > timeout_sim_s:
                raise LinkTimeout(self.url, command, f"not done after {timeout_sim_s:.0f} s")
            await self._tick()

    def _check(self, command: str, reason: str | None, result: int = MAV_RESULT_FAILED) -> None:
        if reason is not None:
            raise CommandDenied(self.url, command, reason, result)

    # --- commands ---------------------------------------------------------------------------
    async def arm(self) -> None:
        """Arm (refused below the reserve)."""
        self._require_running("arm")
        if self.copter.mode not in {"GUIDED", "STABILIZE", "LOITER"}:
            self._check("set_mode", self.copter.set_mode("GUIDED"))
        self._check("arm", self.copter.arm())
        self._snapshot()

    async def disarm(self) -> None:
        """Disarm on the ground."""
        self._require_running("disarm")
        self._check("disarm", self.copter.disarm())
        self._snapshot()

    async def takeoff(self, height_m: float) -> None:
        """Take off in GUIDED and return at height."""
        self._require_running("takeoff")
        if self.copter.mode != "GUIDED":
            self._check("set_mode", self.copter.set_mode("GUIDED"))
        self._check("takeoff", self.copter.takeoff(height_m))
        tz = self.copter.state.z + height_m
        budget = 30.0 + 3.0 * height_m / self.copter.kin.climb_mps
        await self._wait("takeoff", lambda: self.copter.state.z >= tz - 0.3, budget)

    async def goto(
        self, x: float, y: float, z: float, *, speed_mps: float | None = None,
        tolerance_m: float = 1.0,
    ) -> None:
        """Fly straight to local (x, y, z) in GUIDED; returns within ``tolerance_m``."""
        self._require_running("goto")
        if self.copter.mode != "GUIDED":
            self._check("set_mode", self.copter.set_mode("GUIDED"))
        self._check("goto", self.copter.goto(x, y, z, speed_mps=speed_mps), MAV_RESULT_DENIED)
        dist = self.copter.kin.distance_to(x, y, z)
        speed = min(speed_mps or self.copter.kin.cruise_mps, self.copter.kin.cruise_mps)
        budget = 30.0 + 3.0 * dist / max(min(speed, self.copter.kin.descent_mps), 0.1)
        await self._wait(
            "goto", lambda: self.copter.kin.distance_to(x, y, z) <= tolerance_m, budget
        )

    async def land(self) -> None:
        """Land where the vehicle is; returns on the ground, disarmed."""
        self._require_running("land")
        self._check("land", self.copter.set_mode("LAND"))
        budget = 60.0 + 3.0 * self.copter.state.z / self.copter.kin.descent_mps
        await self._wait(
            "land", lambda: self.copter.state.landed is LandedState.ON_GROUND, budget
        )
        self._snapshot()

    async def return_home(self) -> None:
        """RTL: climb, fly home, land; returns once accepted."""
        self._require_running("return_home")
        self._check("return_home", self.copter.set_mode("RTL"))
        self._snapshot()

    async def hold(self) -> None:
        """Brake and hover in place (LOITER)."""
        self._require_running("hold")
        self._check("hold", self.copter.set_mode("LOITER"))
        self._snapshot()

    async def set_battery(self, soc: float) -> bool:
        """Set the simulated SoC (a battery swap or an explicit reset); False under
        ``battery`` "drains", which plays a vehicle that cannot reset its estimate."""
        if not 0.0 <= soc <= 1.0 or math.isnan(soc):
            msg = f"soc must be in [0, 1], got {soc}"
            raise ValueError(msg)
        if self.opts.battery == "drains":
            return False
        self.copter.set_battery(soc)
        self._snapshot()
        return True
