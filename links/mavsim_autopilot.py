"""What makes the loopback simulator's copter behave like ArduCopter SITL rather than like our
assumptions: the start-up sequence, the EKF origin and home, altitude frames, arming checks,
auto-disarm and the GCS failsafe.

The behaviour was copied from ArduCopter V4.7.0-dev SITL (its default CMAC home at 584 m
AMSL), watched with pymavlink; ``tests/sitl/test_sim_vs_sitl.py`` runs the same scenarios on
both. Times are vehicle (simulated) seconds, as on SITL, where FS_GCS_TIMEOUT, DISARM_DELAY and
the boot all run ``--speedup`` times faster than the wall clock.
"""

from __future__ import annotations

from enum import IntEnum

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.copter import Copter
from links.frames import LocalFrame
from links.vehicle import LandedState, Origin

SITL_HOME = Origin(-35.363261, 149.165230, 584.0)  # ArduPilot's CMAC test field, SITL's default
SITL_BOOT_S = 41.0  # SITL: "EKF3 IMU0 is using GPS" this long after power-on


class Boot(IntEnum):
    """Start-up stages, in the order SITL passes them."""

    STARTING = 0  # heartbeat status BOOT; stream requests are acknowledged and lost
    READY = 1  # "ArduPilot Ready": heartbeat STANDBY
    EKF = 2  # "EKF3 IMU0 initialised": attitude and velocity, constant-position mode
    ALIGNED = 3  # tilt and yaw alignment
    GPS = 4  # "GPS 1: detected u-blox": a fix
    ORIGIN = 5  # "EKF3 IMU0 origin set": EKF origin and home exist; GPS and AHRS health bits
    PREARM = 6  # the pre-arm bit, in modes that do not need a position
    POSITION = 7  # "EKF3 IMU0 is using GPS": a position estimate


# When each stage starts, as a share of the boot (SITL's vehicle seconds / SITL_BOOT_S).
BOOT_AT: dict[Boot, float] = {
    Boot.STARTING: 0.0,
    Boot.READY: 2.0 / SITL_BOOT_S,
    Boot.EKF: 4.0 / SITL_BOOT_S,
    Boot.ALIGNED: 5.3 / SITL_BOOT_S,
    Boot.GPS: 9.3 / SITL_BOOT_S,
    Boot.ORIGIN: 19.5 / SITL_BOOT_S,
    Boot.PREARM: 23.0 / SITL_BOOT_S,
    Boot.POSITION: 1.0,
}
BOOT_TEXTS: dict[Boot, tuple[str, ...]] = {
    Boot.READY: ("ArduPilot Ready",),
    Boot.EKF: ("EKF3 IMU0 initialised", "AHRS: EKF3 active"),
    Boot.ALIGNED: ("EKF3 IMU0 tilt alignment complete",
                   "EKF3 IMU0 MAG0 initial yaw alignment complete"),
    Boot.GPS: ("GPS 1: detected u-blox",),
    Boot.ORIGIN: ("EKF3 IMU0 origin set", "Field Elevation Set: {home:.0f}m"),
    Boot.POSITION: ("EKF3 IMU0 is using GPS",),
}
EKF_ATTITUDE_ONLY = (  # SITL's EKF_STATUS_REPORT flags before the position estimate: 0xa7
    mavlink.EKF_ATTITUDE | mavlink.EKF_VELOCITY_HORIZ | mavlink.EKF_VELOCITY_VERT
    | mavlink.EKF_POS_VERT_ABS | mavlink.EKF_CONST_POS_MODE
)
EKF_POSITION = (  # and with it: 0x33f
    mavlink.EKF_ATTITUDE | mavlink.EKF_VELOCITY_HORIZ | mavlink.EKF_VELOCITY_VERT
    | mavlink.EKF_POS_HORIZ_REL | mavlink.EKF_POS_HORIZ_ABS | mavlink.EKF_POS_VERT_ABS
    | mavlink.EKF_PRED_POS_HORIZ_REL | mavlink.EKF_PRED_POS_HORIZ_ABS
)
POSITION_MODES = frozenset({"GUIDED", "AUTO", "LOITER", "RTL", "POSHOLD", "BRAKE"})
PREARM_DISPLAY_S = 30.0  # ArduPilot repeats failing pre-arm checks this often while disarmed
RELATIVE_FRAMES = frozenset({
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
})
TERRAIN_FRAMES = frozenset({
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
})
GCS_FS_ACTIONS = {1: "RTL", 2: "RTL", 3: "RTL", 4: "LAND", 5: "LAND"}  # no SmartRTL here
# Pilot modes take their climb rate from the RC throttle; SITL has no RC, its throttle is low,
# and the copter sinks and lands in them (BRAKE holds position without a pilot).
THROTTLE_MODES = frozenset({"ALT_HOLD", "LOITER", "POSHOLD"})


class SimCopter(Copter):
    """``Copter`` with ArduCopter's touchdown: LAND and RTL (and AUTO's landing) disarm at once,
    a GUIDED touchdown stays armed until the auto-disarm (DISARM_DELAY) takes it."""

    def _touchdown(self) -> None:
        if self.state.mode == "GUIDED":
            self._rtl_phase = ""
            return
        super()._touchdown()


class Autopilot:
    """ArduPilot's supervision around a ``SimCopter``: boot, origin and home, frames, arming,
    auto-disarm and the GCS failsafe. ``params`` is the simulator's parameter table (read live,
    so a PARAM_SET takes effect at once)."""

    def __init__(
        self, copter: SimCopter, frame: LocalFrame, params: dict[str, float], *, boot_s: float,
    ) -> None:
        self.copter = copter
        self.frame = frame
        self.params = params
        self.boot_s = max(boot_s, 0.0)
        copter.ready_after_s = self.boot_s
        self.stage = Boot.STARTING
        self.ekf_origin: tuple[float, float, float] | None = None  # local xyz of the EKF origin
        self.home_set = False
        self.home_locked = False  # DO_SET_HOME sets it; arming then keeps it
        self.gcs_seen_s: float | None = None  # vehicle time of the last GCS heartbeat
        self.gcs_failsafe = False
        self._ground_since: float | None = None
        self._prearm_shown = 0.0
        # messages to send every GCS now (ArduPilot tells them when home or the origin is set)
        self.to_announce: list[int] = []
        self.advance_boot()

    # --- start-up ---------------------------------------------------------------------------
    def stage_time(self, stage: Boot) -> float:
        """Vehicle seconds after power-on at which ``stage`` begins."""
        return BOOT_AT[stage] * self.boot_s

    def advance_boot(self) -> None:
        """Pass every stage whose time has come, announcing it as SITL does."""
        t = self.copter.state.time_s
        while self.stage < Boot.POSITION and t >= self.stage_time(Boot(self.stage + 1)):
            self.stage = Boot(self.stage + 1)
            if self.stage is Boot.ORIGIN:
                self._set_origin()
            for text in BOOT_TEXTS.get(self.stage, ()):
                self.copter.say(mavlink.MAV_SEVERITY_INFO, text.format(home=self.frame.origin.alt))

    def _set_origin(self) -> None:
        s = self.copter.state
        if self.ekf_origin is None:
            self.ekf_origin = (s.x, s.y, s.z)
            self.to_announce.append(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        if not self.home_set:
            self.set_home(s.x, s.y)

    @property
    def position_ok(self) -> bool:
        """Whether the EKF has a position estimate (SITL: "is using GPS")."""
        return self.stage >= Boot.POSITION

    @property
    def booting(self) -> bool:
        """Heartbeat status BOOT: stream requests are lost (SITL before "ArduPilot Ready")."""
        return self.stage < Boot.READY

    def ekf_flags(self) -> int:
        """EKF_STATUS_REPORT flags now."""
        if self.stage >= Boot.POSITION:
            return EKF_POSITION
        return EKF_ATTITUDE_ONLY if self.stage >= Boot.EKF else 0

    def prearm_ok(self) -> bool:
        """The SYS_STATUS pre-arm bit: boot far enough, and a position if the mode needs one."""
        if self.stage < Boot.PREARM or self.gcs_failsafe:
            return False
        return self.position_ok or self.copter.mode not in POSITION_MODES

    # --- origin, home, frames ---------------------------------------------------------------
    def set_home(self, x: float, y: float) -> None:
        """Home at (x, y) on the ground (local z 0: the ground's AMSL is the frame's origin)."""
        self.copter.home = (x, y, 0.0)
        self.home_set = True
        self.to_announce.append(mavlink.MAVLINK_MSG_ID_HOME_POSITION)

    def set_origin(self, x: float, y: float, z: float) -> bool:
        """SET_GPS_GLOBAL_ORIGIN: taken only while the EKF has none (SITL ignores it after)."""
        if self.ekf_origin is not None:
            return False
        self.ekf_origin = (x, y, z)
        self.to_announce.append(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        return True

    def home_amsl(self) -> float:
        """Home's altitude AMSL."""
        return self.frame.origin.alt + self.copter.home[2]

    def to_local(
        self, lat: float, lon: float, alt: float, frame: int,
    ) -> tuple[float, float, float]:
        """A global position in a MAVLink frame -> local xyz. GLOBAL(_INT): AMSL; RELATIVE_ALT:
        above home; TERRAIN_ALT: as SITL without a terrain database treats it, metres above a
        terrain at 0 m AMSL, so a height above the ground lands far below it."""
        x, y, z_amsl = self.frame.to_local(lat, lon, alt)
        if frame in RELATIVE_FRAMES:
            return x, y, self.copter.home[2] + alt
        return x, y, z_amsl

    def local_ned(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """Local ENU xyz -> NED metres from the EKF origin."""
        ox, oy, oz = self.ekf_origin or (0.0, 0.0, 0.0)
        return y - oy, x - ox, -(z - oz)

    def from_ned(self, n: float, e: float, d: float) -> tuple[float, float, float]:
        """NED metres from the EKF origin -> local ENU xyz."""
        ox, oy, oz = self.ekf_origin or (0.0, 0.0, 0.0)
        return e + ox, n + oy, -d + oz

    # --- arming -----------------------------------------------------------------------------
    def arm(self) -> list[str]:
        """Arm with ArduPilot's checks: [] when armed, else the STATUSTEXTs of the refusal."""
        c = self.copter
        if c.state.armed:
            return []
        reasons = []
        if self.stage < Boot.ORIGIN:  # as SITL answers in its first 20 s
            reasons += ["Arm: Accels inconsistent", "Arm: GPS 1: Bad fix"]
        elif self.stage < Boot.PREARM:
            reasons.append("Arm: Gyros inconsistent")
        if self.stage >= Boot.ORIGIN and c.mode in POSITION_MODES and not self.position_ok:
            reasons.append("Arm: Need Position Estimate")
        if self.gcs_failsafe:
            reasons.append("PreArm: GCS failsafe on")
        if reasons:
            return reasons
        saved = c.ready_after_s  # Copter's own check is "ready"; ArduPilot's is the above
        c.ready_after_s = min(saved, self.stage_time(Boot.PREARM))
        try:
            refused = c.arm()
        finally:
            c.ready_after_s = saved
        if refused is not None:
            return [refused]
        if not self.home_locked:
            self.set_home(c.state.x, c.state.y)  # ArduPilot resets home to where it arms
        self._ground_since = c.state.time_s
        return []

    # --- supervision, every physics step ----------------------------------------------------
    def supervise(self) -> None:
        """Boot stages, auto-disarm, the GCS failsafe and the periodic pre-arm report."""
        self.advance_boot()
        self._no_pilot()
        self._auto_disarm()
        self._gcs_failsafe()
        self._prearm_report()

    def _no_pilot(self) -> None:
        c = self.copter
        s = c.state
        if s.mode in THROTTLE_MODES and s.armed and s.landed is LandedState.IN_AIR:
            c.kin.start_landing()

    def _auto_disarm(self) -> None:
        c = self.copter
        s = c.state
        if not s.armed or s.landed is not LandedState.ON_GROUND:
            self._ground_since = None
            return
        if self._ground_since is None:
            self._ground_since = s.time_s
        delay = self.params.get("DISARM_DELAY", 10.0)
        if delay > 0 and s.time_s - self._ground_since >= delay:
            s.armed = False
            self._ground_since = None
            c.say(mavlink.MAV_SEVERITY_INFO, "Disarming motors")

    def gcs_heartbeat(self) -> None:
        """A GCS heartbeat arrived (MAV_TYPE_GCS)."""
        self.gcs_seen_s = self.copter.state.time_s

    def _gcs_failsafe(self) -> None:
        enable = int(self.params.get("FS_GCS_ENABLE", 0.0))
        seen = self.gcs_seen_s
        c = self.copter
        lost = (enable > 0 and seen is not None
                and c.state.time_s - seen > self.params.get("FS_GCS_TIMEOUT", 5.0))
        if lost and not self.gcs_failsafe:
            self.gcs_failsafe = True
            c.say(mavlink.MAV_SEVERITY_WARNING, "GCS Failsafe")
            self._gcs_failsafe_action(enable)
        elif not lost and self.gcs_failsafe:
            self.gcs_failsafe = False
            c.say(mavlink.MAV_SEVERITY_WARNING, "GCS Failsafe Cleared")

    def _gcs_failsafe_action(self, enable: int) -> None:
        c = self.copter
        s = c.state
        if not s.armed:
            return
        if not c.kin.airborne:
            s.armed = False
            c.say(mavlink.MAV_SEVERITY_INFO, "Disarming motors")
            return
        if enable == 2 and s.mode == "AUTO":
            return  # "continue the mission in AUTO"
        action = GCS_FS_ACTIONS.get(enable, "RTL")
        if s.mode in ("LAND", action):
            return
        if c.set_mode(action) is not None:
            c.set_mode("LAND")

    def _prearm_report(self) -> None:
        c = self.copter
        t = c.state.time_s
        if c.state.armed or t - self._prearm_shown < PREARM_DISPLAY_S:
            return
        self._prearm_shown = t
        if self.gcs_failsafe:
            c.say(mavlink.MAV_SEVERITY_CRITICAL, "PreArm: GCS failsafe on")
        elif c.mode in POSITION_MODES and not self.position_ok:
            c.say(mavlink.MAV_SEVERITY_CRITICAL, "PreArm: Need Position Estimate")

