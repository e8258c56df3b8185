"""An ArduCopter-like autopilot over the simulators' physics: modes, arming, RTL, failsafes, fence.

``Copter`` is what both simulators fly (the in-process ``SimVehicle`` and the loopback MAVLink
simulator): it takes ArduPilot's commands, refuses them with ArduPilot's words, and steps
``links.kinematics.Kinematics`` with its supervision on top (touchdown, RTL phases, the battery
failsafe, braking short of the geofence).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from links.frames import FenceZone, PreparedZone
from links.kinematics import PHYSICS_DT, Kinematics, KinState
from links.vehicle import LandedState, PadSpec

if TYPE_CHECKING:
    from planners.energy import DroneProfile

GUIDED_MODES = frozenset({"GUIDED"})
ARMABLE_MODES = frozenset({"STABILIZE", "GUIDED", "LOITER", "ALT_HOLD", "POSHOLD", "AUTO"})


class Copter:
    """An ArduCopter-like autopilot over ``Kinematics``: modes, arming checks, RTL, failsafes.

    Each command returns None when accepted or a short reason (an ArduPilot-style STATUSTEXT)
    when refused. ``texts`` collects the messages the autopilot would announce. ``fence`` holds
    the geofence's ``FenceZone``s (exclusion and inclusion, polygons and circles, each with an
    altitude band): a target that breaches it is refused and flight brakes short of a border.
    """

    def __init__(
        self, profile: DroneProfile, *, pads: Sequence[PadSpec] = (),
        start: tuple[float, float, float] = (0.0, 0.0, 0.0), soc: float = 1.0,
        ready_after_s: float = 0.0,
    ) -> None:
        state = KinState(x=start[0], y=start[1], z=start[2], soc=min(max(soc, 0.0), 1.0))
        self.kin = Kinematics(profile, pads=tuple(pads), state=state)
        self.profile = profile
        self.home = (state.x, state.y, state.z)
        self.failsafe_soc = profile.reserve
        self.rtl_alt_m = 15.0
        self.ready_after_s = ready_after_s
        self.texts: list[tuple[int, str]] = []  # (MAV_SEVERITY, text) not yet sent
        self.fence: list[PreparedZone] = []  # one per zone, in upload order
        self.fence_enabled = True  # FENCE_ENABLE
        self._rtl_phase = ""
        self._battery_fs = False
        self.on_auto: Callable[[], None] | None = None  # MAVLink simulator's AUTO logic

    # --- state ------------------------------------------------------------------------------
    @property
    def state(self) -> KinState:
        """The physics state."""
        return self.kin.state

    @property
    def mode(self) -> str:
        """The flight mode's ArduCopter name."""
        return self.kin.state.mode

    @property
    def ready(self) -> bool:
        """GPS and EKF initialised (after ``ready_after_s`` simulated seconds)."""
        return self.kin.state.time_s >= self.ready_after_s

    def say(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT."""
        self.texts.append((severity, text))
        del self.texts[:-32]

    # --- fence ------------------------------------------------------------------------------
    def set_fence(
        self, polygons: Sequence[Sequence[tuple[float, float]]], *,
        bands: Sequence[tuple[float, float]] | None = None,
    ) -> None:
        """Replace the fence with exclusion polygons (local xy vertex lists), each closed
        between ``bands[i]`` = (floor, ceiling) metres, or at every height without ``bands``."""
        zones = []
        for i, ring in enumerate(polygons):
            pts = [(float(x), float(y)) for x, y in ring]
            if len(pts) > 3 and pts[0] == pts[-1]:
                pts = pts[:-1]
            floor, ceiling = bands[i] if bands is not None else (-math.inf, math.inf)
            zones.append(FenceZone(tuple(pts), floor=floor, ceiling=ceiling))
        self.set_fence_zones(zones)

    def set_fence_zones(self, zones: Sequence[FenceZone]) -> None:
        """Replace the fence with these zones (exclusion and inclusion, polygons and circles)."""
        self.fence = [PreparedZone(z) for z in zones]

    def in_fence(self, x: float, y: float, z: float | None = None) -> bool:
        """Whether (x, y, z) breaches the fence: inside an exclusion zone's band, or outside an
        inclusion zone. ``z`` None judges the plane alone (any height)."""
        if not self.fence or not self.fence_enabled:
            return False
        for p in self.fence:
            inside = p.covers(x, y, z)
            if inside != p.zone.inclusion:
                return True
        return False

    # --- commands ---------------------------------------------------------------------------
    def arm(self) -> str | None:
        """Arm, with ArduPilot's pre-arm checks."""
        s = self.state
        if s.armed:
            return None
        if not self.ready:
            return "PreArm: EKF3 waiting for GPS config data"
        if s.soc < self.profile.reserve:
            return f"PreArm: Battery below minimum arming capacity ({s.soc:.0%})"
        if s.mode not in ARMABLE_MODES:
            return f"Arm: Mode {s.mode} not armable"
        s.armed = True
        self.say(6, "Arming motors")
        return None

    def disarm(self, *, force: bool = False) -> str | None:
        """Disarm; refused in flight unless forced."""
        s = self.state
        if self.kin.airborne and not force:
            return "Disarm: vehicle is flying"
        s.armed = False
        if self.kin.airborne:
            self.kin.start_landing()
        self.say(6, "Disarming motors")
        return None

    def set_mode(self, mode: str) -> str | None:
        """Switch flight mode and start what it does."""
        s = self.state
        mode = mode.upper()
        if mode not in {"STABILIZE", "ALT_HOLD", "GUIDED", "LOITER", "POSHOLD", "BRAKE", "AUTO",
                        "RTL", "LAND"}:
            return f"Mode {mode} not supported"
        if mode == "RTL" and not s.armed:
            return "Mode change to RTL failed: not armed"
        s.mode = mode
        self._rtl_phase = ""
        if mode == "LAND":
            self.kin.start_landing()
        elif mode == "RTL":
            self._rtl_phase = "climb"
            self.kin.set_target(s.x, s.y, max(s.z, self.home[2] + self.rtl_alt_m))
        elif self.kin.airborne:
            self.kin.brake()
        return None

    def takeoff(self, height_m: float) -> str | None:
        """Climb ``height_m`` above where the vehicle stands (GUIDED, armed, on the ground)."""
        s = self.state
        if s.mode != "GUIDED":
            return f"Takeoff: mode {s.mode} is not GUIDED"
        if not s.armed:
            return "Takeoff: not armed"
        if self.kin.airborne:
            return "Takeoff: already flying"
        if not height_m > 0:
            return f"Takeoff: bad height {height_m}"
        self.kin.set_target(s.x, s.y, s.z + height_m)
        return None

    def goto(self, x: float, y: float, z: float, *, speed_mps: float | None = None) -> str | None:
        """A GUIDED position target; refused inside the fence or when not flying in GUIDED."""
        s = self.state
        if s.mode != "GUIDED":
            return f"Target ignored: mode {s.mode} is not GUIDED"
        if not s.armed or not self.kin.airborne:
            return "Target ignored: not flying"
        if self.in_fence(x, y, z):
            return "Target outside the fence (no-fly zone)"
        self.kin.set_target(x, y, z, speed_mps=speed_mps)
        return None

    def set_velocity(self, vx: float, vy: float, vz: float, *, for_s: float) -> str | None:
        """A GUIDED velocity target (ENU m/s) that lapses after ``for_s`` simulated seconds."""
        s = self.state
        if s.mode != "GUIDED":
            return f"Target ignored: mode {s.mode} is not GUIDED"
        if not s.armed or s.landed is not LandedState.IN_AIR:
            return "Target ignored: not flying"
        self.kin.set_velocity(vx, vy, vz, for_s=for_s)
        return None

    def set_speed(self, speed_mps: float) -> str | None:
        """MAV_CMD_DO_CHANGE_SPEED."""
        if not speed_mps > 0:
            return f"Bad speed {speed_mps}"
        self.kin.cruise_mps = speed_mps
        return None

    def set_battery(self, soc: float) -> None:
        """Reset the battery estimate (MAV_CMD_BATTERY_RESET)."""
        self.state.soc = min(max(soc, 0.0), 1.0)

    def failsafe_gcs(self) -> None:
        """The GCS heartbeat was lost: RTL when flying (FS_GCS_ENABLE=1), disarm on the ground."""
        s = self.state
        if not s.armed:
            return
        if not self.kin.airborne:
            s.armed = False
            self.say(2, "GCS Failsafe: disarming")
        elif s.mode not in {"RTL", "LAND"}:
            self.say(2, "GCS Failsafe")
            self.set_mode("RTL")

    # --- time -------------------------------------------------------------------------------
    def advance(self, seconds: float) -> None:
        """Run physics and the autopilot's supervision for ``seconds`` of simulated time."""
        n = max(1, round(seconds / PHYSICS_DT))
        dt = seconds / n
        for _ in range(n):
            self.step(dt)

    def step(self, dt: float) -> None:
        """One physics step, then mode logic: touchdown, RTL phases, failsafe, fence."""
        kin = self.kin
        s = kin.state
        was_airborne = kin.airborne
        v3 = math.sqrt(s.vx * s.vx + s.vy * s.vy + s.vz * s.vz)
        if self.fence and kin.airborne and v3 > 0.2:
            stop = v3**2 / (2.0 * kin.max_accel) + v3 * dt
            ax, ay, az = (s.x + s.vx / v3 * stop, s.y + s.vy / v3 * stop, s.z + s.vz / v3 * stop)
            if self.in_fence(ax, ay, az) and not self.in_fence(s.x, s.y, s.z):
                kin.brake()
                if s.mode != "BRAKE":
                    s.mode = "BRAKE"
                    self.say(2, "Fence breach: braking")
        kin.step(dt)
        if was_airborne and not kin.airborne:
            self._touchdown()
            return
        if not kin.airborne:
            self._battery_fs = False
            if s.mode == "AUTO" and s.armed and self.on_auto is not None:
                self.on_auto()
            return
        if s.soc < self.failsafe_soc and not self._battery_fs:
            self._battery_fs = True
            self.say(2, f"Battery failsafe: {s.soc:.0%} below {self.failsafe_soc:.0%}, landing")
            self.set_mode("LAND")
        if s.mode == "RTL":
            self._rtl()
        elif s.mode == "AUTO" and self.on_auto is not None:
            self.on_auto()

    def _touchdown(self) -> None:
        s = self.state
        self._rtl_phase = ""
        if s.armed and s.mode in {"LAND", "RTL", "AUTO", "GUIDED"}:
            s.armed = False
            self.say(6, "Land complete: disarming")

    def _rtl(self) -> None:
        kin = self.kin
        s = kin.state
        tgt = kin.target
        if self._rtl_phase == "climb" and (tgt is None or abs(s.z - tgt[2]) < 0.5):
            self._rtl_phase = "return"
            kin.set_target(self.home[0], self.home[1], max(s.z, self.home[2] + self.rtl_alt_m))
        elif self._rtl_phase == "return" and math.hypot(s.x - self.home[0], s.y - self.home[1]) < 1:
            self._rtl_phase = "land"
            kin.start_landing()
