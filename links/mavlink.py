"""The MAVLink backend: fly an ArduCopter (SITL, a real one, or ``skyway sim mavlink``).

``MavlinkVehicle`` is the ``Vehicle``: connect and readiness, arming, GUIDED flight, land, RTL,
battery reset, parameters; the transport (``links.mavlink_link``), what the vehicle has said
(``links.mavlink_reader``: heartbeat, state, telemetry), the typed state
(``links.mavlink_state``), the requests (``links.mavlink_commands``) and the mission and fence
transfer (``links.mavlink_missions``) are its parts.

Frames (docs/links.md): positions are the map's local east-north-up metres, ``z`` above the
ground under the map, which is the vehicle's home altitude unless ``VehicleOptions.ground_amsl``
says otherwise. Targets go as SET_POSITION_TARGET_GLOBAL_INT in MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
(metres above the vehicle's current home), so neither the EKF origin nor the map's origin
altitude matters to them.

Readiness as ArduPilot means it: connect waits for home, the EKF origin, a 3D fix and an EKF
position estimate, asks for the first two with MAV_CMD_REQUEST_MESSAGE, and names what is
still missing when it gives up. An arm refused for a start-up reason is retried. The GCS
failsafe (FS_GCS_ENABLE = land) is set at connect, so that a ground station that dies
mid-delivery leaves the copter landing rather than hovering in GUIDED.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import re
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.capabilities import MissionItem
from links.frames import LocalFrame
from links.mavlink_commands import (
    ACK_TIMEOUT_S,
    RETRIES,
    Commander,
    SimParams,
    check_connected,
)
from links.mavlink_link import MavTransport
from links.mavlink_missions import MissionTransfer
from links.mavlink_reader import VehicleView
from links.mavlink_state import GroundFrame, MavState
from links.mavproto import MODE_NUMBERS, Msg, signing_key_from
from links.vehicle import (
    CommandDenied,
    LandedState,
    LinkError,
    LinkTimeout,
    Origin,
    StatusText,
    Telemetry,
    Vehicle,
)

if TYPE_CHECKING:
    from links.options import VehicleOptions

__all__ = ["MavlinkVehicle", "MissionItem", "signing_key_from"]

POS_ONLY = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
MIN_WAIT_WALL_S = 2.5  # state confirmed by a 1 Hz heartbeat needs this long at least
CONNECT_TIMEOUT_S = 90.0  # a SITL cold boot (EKF origin, GPS, position) at speedup 1..5
EKF_REPORT_GRACE_S = 3.0  # wait this long for EKF_STATUS_REPORT once all else is ready
ARM_TIMEOUT_S = 60.0  # retry a start-up arm refusal this long (wall seconds)
# Arm refusals that go away by themselves while the autopilot starts up.
STARTUP_REFUSAL = re.compile(
    r"position estimate|waiting for|ekf|gps|bad fix|ahrs|gyros|accels|inconsistent|"
    r"not healthy|initiali|home",
    re.IGNORECASE,
)
# The GCS failsafe set at connect: land (FS_GCS_ENABLE 5) after this long without our heartbeat.
GCS_FAILSAFE_LAND = 5.0
GCS_FAILSAFE_TIMEOUT_S = 5.0


class MavlinkVehicle(Vehicle):
    """A vehicle over MAVLink 2 (pymavlink codec), ArduPilot-style GUIDED offboard control.

    Capabilities: ``missions`` and ``fence`` (one ``MissionTransfer`` over the mission
    protocol) and ``sim`` (the loopback simulator's SIM_* knobs, ``SimParams``).
    """

    def __init__(self, conn_str: str, opts: VehicleOptions) -> None:
        self.url = f"mavlink:{conn_str}"
        self.conn_str = conn_str
        self.opts = opts
        self.tx = MavTransport(self.url, conn_str, signing_key=opts.signing_key,
                               require_signing=opts.require_signing)
        self.state = MavState(lat=opts.origin.lat, lon=opts.origin.lon)
        self.frames = GroundFrame(
            LocalFrame(Origin(opts.origin.lat, opts.origin.lon, 0.0)), self.state,
            opts.ground_amsl,
        )
        self.view = VehicleView(self.state, self.frames,
                                heartbeat_timeout_s=opts.heartbeat_timeout_s,
                                on_return=lambda: self.cmd.configure_nowait())
        self.tx.handler = self.view.handle
        self.tx.tick = self.view.tick
        self.gcs_failsafe: bool = False  # FS_GCS_ENABLE confirmed by the vehicle
        self.cmd = Commander(self.tx, self.state, self._target, self._check_link,
                             lambda: self.link_ok)
        self.missions: MissionTransfer = MissionTransfer(
            self.tx, self._target, self._check_link, self.frames.to_global,
            self.frames.to_local, self.frames.home_amsl)
        self.fence: MissionTransfer = self.missions
        self.sim: SimParams = SimParams(self.tx, self.cmd)
        self._speed_mps: float | None = None

    @property
    def ground_amsl(self) -> float | None:
        """The ground under the map, metres AMSL (home's altitude unless given)."""
        return self.frames.ground_amsl

    # --- parts ------------------------------------------------------------------------------
    @property
    def stats(self) -> dict[str, int]:
        """Frames received, rejected and sent."""
        return self.tx.stats

    @property
    def mav(self) -> mavlink.MAVLink:
        """The pymavlink codec (signing state included)."""
        return self.tx.mav

    def feed(self, data: bytes, *, datagram: bool = False) -> int:
        """Parse received bytes (public for the fuzz tests and the throughput benchmark)."""
        return self.tx.feed(data, datagram=datagram)

    def _start_thread(self) -> None:
        self.tx.start(self.opts.tlog)

    def _target(self) -> tuple[int, int]:
        return self.view.target_system, self.view.target_component

    def _send(self, msg: Msg) -> None:
        self.tx.send(msg)

    @property
    def autopilot(self) -> int | None:
        """MAV_AUTOPILOT_* of the vehicle's heartbeat (None before the first)."""
        return self.view.autopilot

    @property
    def vehicle_type(self) -> int | None:
        """MAV_TYPE_* of the vehicle's heartbeat (None before the first)."""
        return self.view.vehicle_type

    def subscribe_status(self, callback: Callable[[StatusText], None]) -> None:
        """Call ``callback`` on the running loop with every STATUSTEXT from now on."""
        self.view.subscribe_status(callback)

    @property
    def status_texts(self) -> list[StatusText]:
        """The autopilot's recent STATUSTEXTs, oldest first."""
        return list(self.state.texts)

    # --- link health ------------------------------------------------------------------------
    @property
    def heartbeat_age_s(self) -> float:
        """Seconds since the vehicle's last heartbeat (inf before the first)."""
        return self.view.heartbeat_age_s

    @property
    def link_ok(self) -> bool:
        """A heartbeat within ``opts.heartbeat_timeout_s``."""
        return self.view.link_ok

    @property
    def telemetry(self) -> Telemetry | None:
        """The latest position snapshot with the link's health now."""
        return self.view.telemetry

    def _check_link(self, command: str) -> None:
        check_connected(self.url, self.tx.thread is not None, self.link_ok,
                        self.heartbeat_age_s, command)

    async def command(
        self, command: int, *params: float, name: str = "", retries: int = RETRIES,
        timeout_s: float = ACK_TIMEOUT_S, effect: Callable[[], bool] | None = None,
    ) -> int:
        """COMMAND_LONG, acknowledged (see ``Commander.command``)."""
        return await self.cmd.command(command, *params, name=name, retries=retries,
                                      timeout_s=timeout_s,
                                      effect=None if effect is None else self.view.seen(effect))

    async def _wait_until(
        self, command: str, done: Callable[[], bool], budget_s: float, *,
        abort_modes: frozenset[str] = frozenset(), wall_s: float | None = None,
    ) -> None:
        """Poll telemetry until ``done()``; budget in vehicle seconds (the simulator's clock)."""
        st = self.state
        t0 = st.time_s
        w0 = time.monotonic()
        done = self.view.seen(done)
        while not done():
            self._check_link(command)
            if st.mode in abort_modes:
                raise LinkError(self.url, command, f"interrupted: mode changed to {st.mode}")
            elapsed = st.time_s - t0
            wall = time.monotonic() - w0
            # Vehicle seconds (a simulator runs fast), but never less than the heartbeat period.
            if (elapsed > budget_s and wall > MIN_WAIT_WALL_S) or (
                wall_s is not None and wall > wall_s
            ):
                raise LinkTimeout(self.url, command, f"not done after {budget_s:.0f} s")
            await asyncio.sleep(0.02)

    # --- Vehicle ----------------------------------------------------------------------------
    async def connect(self, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
        """Open the link, meet the autopilot, ask for rates, home and the EKF origin, set the
        GCS failsafe, and wait until it can arm (see ``wait_ready``)."""
        if self.tx.thread is None:
            self._start_thread()
        deadline = time.monotonic() + timeout_s
        while self.view.last_hb == 0.0:
            if time.monotonic() > deadline:
                raise LinkTimeout(self.url, "connect", f"no heartbeat within {timeout_s:g} s")
            await asyncio.sleep(0.02)
        await self.cmd.set_rates()
        self.cmd.request_frames()
        await self.wait_ready(max(deadline - time.monotonic(), 0.0), command="connect")
        await self._set_gcs_failsafe()

    async def _set_gcs_failsafe(self) -> None:
        """FS_GCS_ENABLE = land, FS_GCS_TIMEOUT in vehicle seconds: three of our 1 Hz
        heartbeats at the vehicle's clock rate (SITL's speedup), at least 5 s. The timeout goes
        first: enabled first, the vehicle's old timeout (5 s, a quarter of a wall second at
        20x) held until the second PARAM_SET landed, and the time since our last heartbeat
        counted as a lost ground station."""
        ref = self.state.clock_ref
        if ref is not None:  # the clock rate needs a second of samples
            await asyncio.sleep(max(0.0, ref[1] + 1.2 - time.monotonic()))
        timeout = min(max(GCS_FAILSAFE_TIMEOUT_S, 3.0 * self.state.clock_rate()), 120.0)
        ok = True
        for name, value in (("FS_GCS_TIMEOUT", timeout), ("FS_GCS_ENABLE", GCS_FAILSAFE_LAND)):
            try:
                await self.cmd.set_param(name, round(value, 1))
            except LinkError:
                ok = False
        self.gcs_failsafe = ok

    async def wait_ready(self, timeout_s: float = 60.0, *, command: str = "wait_ready") -> None:
        """Wait until the vehicle has home, an EKF origin, a 3D fix and a position estimate
        (after connect or a reconnect, when a rebooted autopilot starts up again); raise
        naming what is still missing and the autopilot's last words."""
        deadline = time.monotonic() + timeout_s
        next_ask = time.monotonic() + 2.0
        ardupilot = self.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        # An ArduPilot's position estimate is in EKF_STATUS_REPORT; one that never sends it
        # (an old firmware) is taken at its SYS_STATUS AHRS bit after a grace period.
        grace_until: float | None = None
        while missing := self.state.missing(
            ardupilot=ardupilot and (grace_until is None or time.monotonic() < grace_until)
        ):
            now = time.monotonic()
            if missing == ["EKF_STATUS_REPORT"] and grace_until is None:
                grace_until = now + EKF_REPORT_GRACE_S
            if now > deadline:
                said = self.state.texts[-1].text if self.state.texts else None
                why = f"; last autopilot message: {said!r}" if said else ""
                raise LinkTimeout(self.url, command, f"vehicle not ready after {timeout_s:.0f} s:"
                                  f" waiting for {', '.join(missing)}{why}")
            if now > next_ask:  # ask again: a booting autopilot may have ignored us
                next_ask = now + 2.0
                self.cmd.configure_nowait()
            await asyncio.sleep(0.05)
        if not self.view.has_snapshot:
            self.view.snapshot()

    async def close(self) -> None:
        """Stop the reader thread, close the socket and the tlog."""
        await self.tx.close()

    async def set_mode(self, mode: str) -> None:
        """Switch to an ArduCopter mode by name (DO_SET_MODE, acknowledged)."""
        if self.state.mode == mode:
            return
        self._speed_mps = None  # a new mode flies at its default speed
        await self.command(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            MODE_NUMBERS[mode], name=f"set_mode {mode}",
            effect=lambda: self.state.mode == mode,
        )

    async def arm(self, timeout_s: float = ARM_TIMEOUT_S) -> None:
        """GUIDED, then arm. A refusal for a start-up reason (ArduPilot: "Need Position
        Estimate", EKF or GPS pre-arm checks) is retried each second until ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                await self.set_mode("GUIDED")
                await self.command(
                    mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, name="arm",
                    effect=lambda: self.state.armed,
                )
                break
            except CommandDenied as exc:
                if not STARTUP_REFUSAL.search(exc.detail) or time.monotonic() > deadline:
                    if time.monotonic() > deadline:
                        raise CommandDenied(self.url, "arm", f"still refused after "
                                            f"{timeout_s:.0f} s: {exc.detail}",
                                            exc.result) from exc
                    raise
                await asyncio.sleep(1.0)
        await self._wait_until("arm", lambda: self.state.armed, 30.0)

    async def disarm(self) -> None:
        """Disarm on the ground."""
        await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, name="disarm")

    async def takeoff(self, height_m: float) -> None:
        """NAV_TAKEOFF in GUIDED to ``height_m`` above where the vehicle stands."""
        await self.set_mode("GUIDED")
        self._speed_mps = None  # position control after the take-off starts at WPNAV_SPEED
        t = self.telemetry
        z0 = t.z if t is not None else 0.0
        st = self.state
        rel0 = st.rel_alt

        def climbing() -> bool:
            return st.armed and (
                st.landed in (LandedState.TAKEOFF, LandedState.IN_AIR) or st.rel_alt > rel0 + 0.5
            )

        await self.command(
            mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, rel0 + height_m, name="takeoff",
            effect=climbing,
        )
        target = z0 + height_m
        await self._wait_until(
            "takeoff", lambda: (t2 := self.telemetry) is not None and t2.z >= target - 0.3,
            60.0 + 5.0 * height_m, abort_modes=frozenset({"LAND", "RTL", "BRAKE"}),
        )

    async def set_speed(self, speed_mps: float) -> None:
        """MAV_CMD_DO_CHANGE_SPEED (ground speed)."""
        await self.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, speed_mps, -1, name="change_speed")
        self._speed_mps = speed_mps

    def _send_target(self, x: float, y: float, z: float) -> None:
        lat, lon, rel = self.frames.to_global(x, y, z)
        self._send(self.tx.mav.set_position_target_global_int_encode(
            int(self.state.time_s * 1000) & 0xFFFFFFFF, *self._target(),
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS_ONLY,
            round(lat * 1e7), round(lon * 1e7), rel, 0, 0, 0, 0, 0, 0, 0, 0,
        ))

    async def goto(
        self, x: float, y: float, z: float, *, speed_mps: float | None = None,
        tolerance_m: float = 1.0,
    ) -> None:
        """Fly to local ENU (x, y, z) with GUIDED position targets; returns within tolerance."""
        self._check_link("goto")
        await self.set_mode("GUIDED")
        t = self.telemetry
        dist = math.dist((t.x, t.y, t.z), (x, y, z)) if t is not None else 0.0
        speed = speed_mps or self._speed_mps or 2.0
        budget = 60.0 + 3.0 * dist / max(min(speed, 2.0), 0.5)
        self._send_target(x, y, z)
        # After the first position target: ArduCopter's GUIDED resets its speed to WPNAV_SPEED
        # when it enters position control (after a take-off or a mode change).
        if speed_mps is not None and speed_mps != self._speed_mps:
            await self.set_speed(speed_mps)
        last_sent = [time.monotonic()]

        def arrived() -> bool:
            if time.monotonic() - last_sent[0] > 1.0:
                last_sent[0] = time.monotonic()
                self._send_target(x, y, z)
            t2 = self.telemetry
            return t2 is not None and math.dist((t2.x, t2.y, t2.z), (x, y, z)) <= tolerance_m

        await self._wait_until(
            "goto", arrived, budget, abort_modes=frozenset({"LAND", "RTL", "BRAKE", "LOITER"})
        )

    async def land(self) -> None:
        """NAV_LAND here; returns on the ground (and disarmed, as ArduCopter auto-disarms)."""
        st = self.state
        await self.command(mavlink.MAV_CMD_NAV_LAND, name="land", effect=lambda: st.mode == "LAND")
        t = self.telemetry
        budget = 120.0 + 3.0 * (t.z if t is not None else 0.0)
        await self._wait_until("land", lambda: st.landed is LandedState.ON_GROUND, budget)
        with contextlib.suppress(LinkTimeout):
            await self._wait_until("land", lambda: not st.armed, 1e9, wall_s=3.0)
        self.view.snapshot()

    async def return_home(self) -> None:
        """RTL; returns once accepted."""
        await self.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, name="return_home",
                           effect=lambda: self.state.mode == "RTL")

    async def hold(self) -> None:
        """BRAKE: stop and hold position. (LOITER takes its climb rate from the pilot's
        throttle: with no RC input ArduCopter descends in it, and SITL lands.)"""
        await self.set_mode("BRAKE")

    async def set_battery(self, soc: float) -> bool:
        """MAV_CMD_BATTERY_RESET to ``soc``; True when the vehicle accepted it. Returns once
        telemetry shows the new estimate (or after a second), so that a fast-draining battery
        is not read at its old value."""
        pct = round(soc * 100)

        def shows(m: Msg) -> bool:
            return bool(m.get_type() in ("SYS_STATUS", "BATTERY_STATUS")
                        and abs(m.battery_remaining - pct) <= 2)

        try:
            fut = self.tx.expect(shows)
            await self.command(mavlink.MAV_CMD_BATTERY_RESET, 0xFF, pct, name="battery_reset")
        except CommandDenied:
            self.tx.forget(fut)
            return False
        await self.tx.wait(fut, 1.0)
        return True

    async def set_param(self, name: str, value: float, *, timeout_s: float = 1.0) -> float:
        """PARAM_SET, confirmed by the vehicle's PARAM_VALUE echo; returns the value it took."""
        return await self.cmd.set_param(name, value, timeout_s=timeout_s)
