"""The simulators' point-mass physics: bounded-acceleration flight, touchdown on pads, energy.

Both the in-process ``SimVehicle`` and the loopback MAVLink simulator step the same
``Kinematics`` (under ``links.copter.Copter``, the autopilot's modes and commands) so that a
flight behaves alike through either link. Drain and charging come from ``planners.energy`` (the
one energy model; docs/energy.md); nothing is copied here. It is imported when a ``Kinematics``
is built, so that the backends stay free of ``planners`` (docs/links.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from links.vehicle import LandedState, PadSpec

if TYPE_CHECKING:
    from planners.energy import DroneProfile

PHYSICS_DT = 0.02  # seconds of simulated time per step: 50 Hz
TOUCHDOWN_M = 0.05  # height above the ground that counts as touched down
VERTICAL_MOVE_UZ = 0.9  # a move steeper than this (vertical share of its direction) is a climb


@dataclass(slots=True)
class KinState:
    """The simulated vehicle's state, local ENU metres around the origin, simulated seconds."""

    time_s: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0
    soc: float = 1.0
    armed: bool = False
    landed: LandedState = LandedState.ON_GROUND
    heading_deg: float = 0.0
    mode: str = "STABILIZE"

    @property
    def speed_mps(self) -> float:
        """Ground speed (horizontal)."""
        return math.hypot(self.vx, self.vy)


@dataclass(slots=True)
class Kinematics:
    """Bounded-acceleration point-mass flight towards a target, with the energy model.

    ``drain_factor`` scales the drain at run time (headwind injection); ``payload_kg`` feeds
    ``drain_rate``. Pads are where touching down puts the vehicle on a roof; a pad with a
    charger charges it while it stands there disarmed, on the CC-CV curve.
    """

    profile: DroneProfile
    pads: tuple[PadSpec, ...] = ()
    state: KinState = field(default_factory=KinState)
    payload_kg: float = 0.0
    drain_factor: float = 1.0
    pad_charging: bool = True  # False: the battery only drains, as in ArduPilot SITL
    max_accel: float = 0.0  # m/s^2; 0 means speed_mps / 2 (cruise reached in two seconds)
    climb_mps: float = 3.0
    descent_mps: float = 2.0
    cruise_mps: float = 0.0  # 0 means the profile's speed
    target: tuple[float, float, float] | None = None
    velocity: tuple[float, float, float] | None = None  # ENU m/s, instead of a target
    velocity_until: float = 0.0  # simulated time when an un-renewed velocity command lapses
    # The target the current move was classified for, and whether it is a near-vertical one:
    # decided once per target, from where the move began, so that a sloped hop that drifts a
    # little steeper on the way does not drop to the climb rate for the rest of it.
    _aimed: tuple[float, float, float] | None = field(default=None, init=False, repr=False)
    _aim_vertical: bool = field(default=False, init=False, repr=False)
    _drain: Callable[[DroneProfile, float], float] = field(init=False, repr=False)
    _charge: Callable[[DroneProfile, float, float | None], float] = field(init=False, repr=False)
    _grid: dict[tuple[int, int], list[int]] = field(default_factory=dict, init=False, repr=False)
    _grid_of: tuple[PadSpec, ...] | None = field(default=None, init=False, repr=False)
    _cell: float = field(default=1.0, init=False, repr=False)

    def __post_init__(self) -> None:
        import planners.energy as energy

        self._drain = energy.drain_rate
        self._charge = energy.charge_rate_at
        if self.max_accel <= 0:
            self.max_accel = max(self.profile.speed_mps / 2.0, 1.0)
        if self.cruise_mps <= 0:
            self.cruise_mps = self.profile.speed_mps
        self.state.z = max(self.state.z, self.ground_z(self.state.x, self.state.y))

    # --- queries --------------------------------------------------------------------------
    def pad_at(self, x: float, y: float) -> PadSpec | None:
        """The pad whose disc covers (x, y), the highest first; None outside every pad.

        Looked up in a grid of cells at least a pad's diameter wide (built once per ``pads``),
        so a physics step costs the same on a map of ten pads or of thousands."""
        if self._grid_of is not self.pads:
            self._index_pads()
        cell = self._cell
        cx, cy = math.floor(x / cell), math.floor(y / cell)
        near: list[int] = []
        for i in (cx - 1, cx, cx + 1):
            for j in (cy - 1, cy, cy + 1):
                near.extend(self._grid.get((i, j), ()))
        best: PadSpec | None = None
        for k in sorted(near):  # the pads' own order breaks ties, as a scan of all of them
            p = self.pads[k]
            if (x - p.x) ** 2 + (y - p.y) ** 2 <= p.radius_m**2 and (best is None or p.z > best.z):
                best = p
        return best

    def _index_pads(self) -> None:
        self._cell = max(2.0 * max((p.radius_m for p in self.pads), default=1.0), 1.0)
        grid: dict[tuple[int, int], list[int]] = {}
        for k, p in enumerate(self.pads):
            key = (math.floor(p.x / self._cell), math.floor(p.y / self._cell))
            grid.setdefault(key, []).append(k)
        self._grid = grid
        self._grid_of = self.pads

    def ground_z(self, x: float, y: float) -> float:
        """Height of what the vehicle would land on at (x, y): a pad's roof, else the ground."""
        pad = self.pad_at(x, y)
        return pad.z if pad is not None else 0.0

    def distance_to(self, x: float, y: float, z: float) -> float:
        """3D distance from the vehicle to a point."""
        s = self.state
        return math.dist((s.x, s.y, s.z), (x, y, z))

    @property
    def airborne(self) -> bool:
        """Whether the vehicle is off the ground (draining)."""
        return self.state.landed is not LandedState.ON_GROUND

    # --- commands -------------------------------------------------------------------------
    def set_target(self, x: float, y: float, z: float, *, speed_mps: float | None = None) -> None:
        """Fly straight to (x, y, z); lifts off when armed on the ground and z is above it."""
        self.target = (x, y, z)
        self.velocity = None
        if speed_mps is not None and speed_mps > 0:
            self.cruise_mps = speed_mps
        s = self.state
        if s.armed and s.landed is LandedState.ON_GROUND and z > s.z + TOUCHDOWN_M:
            s.landed = LandedState.TAKEOFF

    def set_velocity(self, vx: float, vy: float, vz: float, *, for_s: float) -> None:
        """Fly at this ENU velocity (clamped to cruise, climb and descent rates) for ``for_s``
        simulated seconds, then stop and hold, as ArduCopter's GUIDED velocity control does
        when the commands stop coming (GUID_TIMEOUT)."""
        h = math.hypot(vx, vy)
        k = min(1.0, self.cruise_mps / h) if h > 0 else 1.0
        vz = min(max(vz, -self.descent_mps), self.climb_mps)
        self.velocity = (vx * k, vy * k, vz)
        self.velocity_until = self.state.time_s + for_s
        self.target = None

    def start_landing(self) -> None:
        """Descend where the vehicle is onto the pad (or ground) under it."""
        s = self.state
        self.velocity = None
        if s.landed is LandedState.ON_GROUND:
            self.target = None
            return
        s.landed = LandedState.LANDING
        self.target = (s.x, s.y, self.ground_z(s.x, s.y))

    def brake(self) -> None:
        """Stop as soon as the acceleration bound allows and hold there (ArduCopter's
        stopping point: ahead by v**2 / 2a, so it does not overshoot and come back)."""
        s = self.state
        self.velocity = None
        if not self.airborne:
            self.target = None
        else:
            k = math.sqrt(s.vx * s.vx + s.vy * s.vy + s.vz * s.vz) / (2.0 * self.max_accel)
            ground = self.ground_z(s.x, s.y)
            self.target = (s.x + s.vx * k, s.y + s.vy * k, max(s.z + s.vz * k, ground))
        if s.landed is LandedState.LANDING:
            s.landed = LandedState.IN_AIR

    # --- physics --------------------------------------------------------------------------
    def advance(self, seconds: float) -> None:
        """Run the physics for ``seconds`` of simulated time in ``PHYSICS_DT`` steps."""
        n = int(seconds / PHYSICS_DT)
        rest = seconds - n * PHYSICS_DT
        for _ in range(n):
            self.step(PHYSICS_DT)
        if rest > 1e-9:
            self.step(rest)

    def step(self, dt: float) -> None:
        """One physics step of ``dt`` simulated seconds: motion, touchdown, drain or charge."""
        s = self.state
        s.time_s += dt
        if s.landed is LandedState.ON_GROUND:
            s.vx = s.vy = s.vz = 0.0
            pad = self.pad_at(s.x, s.y)
            if (
                self.pad_charging and pad is not None and pad.charger and not s.armed
                and s.soc < 1.0
            ):
                rate = self._charge(self.profile, s.soc, pad.charge_per_s)
                s.soc = min(1.0, s.soc + rate * dt)
            return
        if not s.armed:
            # Motors stopped in the air: fall (clamped), a fault the tests should never see.
            self.velocity = None
            self.target = (s.x, s.y, self.ground_z(s.x, s.y))
        self._move(dt)
        drain = self._drain(self.profile, self.payload_kg) * self.drain_factor
        s.soc = max(0.0, s.soc - drain * dt)
        ground = self.ground_z(s.x, s.y)
        descending = (
            s.landed is LandedState.LANDING
            or (self.target is not None and self.target[2] <= ground + TOUCHDOWN_M)
            or (self.velocity is not None and self.velocity[2] < 0.0)
        )
        if s.z <= ground + TOUCHDOWN_M and descending and s.vz <= 0.0:
            s.z = ground
            s.vx = s.vy = s.vz = 0.0
            s.landed = LandedState.ON_GROUND
            self.target = self.velocity = None
        elif (
            s.landed is LandedState.TAKEOFF and self.target is not None
            and (abs(s.z - self.target[2]) < 0.5 or s.z > self.target[2])
        ):
            s.landed = LandedState.IN_AIR

    def _move(self, dt: float) -> None:
        s = self.state
        if self.velocity is not None and s.time_s > self.velocity_until:
            self.brake()  # the velocity command lapsed: stop and hold here
        if self.velocity is not None:
            vx, vy, vz = self.velocity
            self._accelerate(vx - s.vx, vy - s.vy, vz - s.vz, dt)
            self._integrate(dt)
            return
        if self.target is None:
            tx, ty, tz = s.x, s.y, s.z
        else:
            tx, ty, tz = self.target
        ex, ey, ez = tx - s.x, ty - s.y, tz - s.z
        dist = math.sqrt(ex * ex + ey * ey + ez * ez)
        if dist < 1e-6:
            self._accelerate(-s.vx, -s.vy, -s.vz, dt)
        else:
            a = self.max_accel
            vmag = min(self.cruise_mps, math.sqrt(2.0 * a * dist) * 0.9, dist / dt)
            ux, uy, uz = ex / dist, ey / dist, ez / dist
            if self.target != self._aimed:
                self._aimed, self._aim_vertical = self.target, abs(uz) > VERTICAL_MOVE_UZ
            # Climb and descent rates bound take-offs, landings and near-vertical moves only: a
            # sloped roof-to-roof segment is flown along the line at cruise speed, as the energy
            # model prices it (length / speed_mps), so that a plan and a flight agree.
            vertical = self._aim_vertical or s.landed in (
                LandedState.LANDING, LandedState.TAKEOFF,
            )
            if vertical:
                vz_lim = self.climb_mps if uz > 0 else self.descent_mps
                if s.landed is LandedState.LANDING:
                    vz_lim = self.descent_mps if s.z - tz > 3.0 else min(self.descent_mps, 0.7)
                if abs(uz) * vmag > vz_lim:
                    vmag = vz_lim / abs(uz)
            self._accelerate(ux * vmag - s.vx, uy * vmag - s.vy, uz * vmag - s.vz, dt)
        self._integrate(dt)

    def _integrate(self, dt: float) -> None:
        s = self.state
        s.x += s.vx * dt
        s.y += s.vy * dt
        s.z += s.vz * dt
        if math.hypot(s.vx, s.vy) > 0.3:
            s.heading_deg = math.degrees(math.atan2(s.vx, s.vy)) % 360.0

    def _accelerate(self, dvx: float, dvy: float, dvz: float, dt: float) -> None:
        s = self.state
        dv = math.sqrt(dvx * dvx + dvy * dvy + dvz * dvz)
        lim = self.max_accel * dt
        k = 1.0 if dv <= lim else lim / dv
        s.vx += dvx * k
        s.vy += dvy * k
        s.vz += dvz * k


def battery_voltage(soc: float, *, cells: int = 4) -> float:
    """A LiPo pack's resting voltage for ``soc``: 3.3 V per cell empty to 4.2 V full."""
    return cells * (3.3 + 0.9 * min(max(soc, 0.0), 1.0))
