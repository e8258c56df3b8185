"""What a MAVLink vehicle has said: who it is, its heartbeat, its state and the telemetry.

The reader thread of ``links.mavlink_link`` hands every message to ``VehicleView.handle``,
which applies it to the typed state (``links.mavlink_state``) and, when it changes what the
user sees, takes a new ``Telemetry`` snapshot. Both happen under one lock, and ``seen`` checks a
condition under it: whoever sees a state change also sees it in ``telemetry``.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
import threading
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.mavlink_link import SocketLink
from links.mavlink_state import GroundFrame, MavState, apply
from links.mavproto import Msg
from links.vehicle import StatusText, Telemetry

__all__ = ["SNAPSHOT_ON", "VehicleView"]

# Messages that change what ``telemetry`` shows.
SNAPSHOT_ON = frozenset({"GLOBAL_POSITION_INT", "EXTENDED_SYS_STATE", "HOME_POSITION",
                         "SYS_STATUS", "BATTERY_STATUS", "EKF_STATUS_REPORT", "GPS_RAW_INT"})


class VehicleView:
    """One vehicle's side of the link, kept by the reader thread.

    ``on_return`` is called (on the reader thread) when the vehicle's heartbeat comes back
    after a silence, so that the client can ask for its streams again.
    """

    def __init__(self, state: MavState, frames: GroundFrame, *, heartbeat_timeout_s: float,
                 on_return: Callable[[], None]) -> None:
        self.state = state
        self.frames = frames
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.on_return = on_return
        self.target_system = 0
        self.target_component = 0
        self.autopilot: int | None = None
        self.vehicle_type: int | None = None
        self.last_hb = 0.0  # monotonic seconds of the vehicle's last heartbeat, 0 before one
        self._was_ok = False
        self._snap: Telemetry | None = None
        self._snap_at = 0.0  # monotonic seconds when the snapshot was made
        self._listeners: list[tuple[Callable[[StatusText], None], asyncio.AbstractEventLoop]] = []
        self._lock = threading.RLock()

    # --- the reader thread ------------------------------------------------------------------
    def tick(self, link: SocketLink) -> None:
        """Once per reader loop: a heartbeat that stopped drops the link and the readiness."""
        with self._lock:
            ok = self.link_ok
            if self._was_ok and not ok:
                link.drop()  # TCP: reconnect; UDP: keep listening
                self.state.forget_readiness()
                if self._snap is not None:
                    self.snapshot()
            self._was_ok = ok

    def handle(self, m: Msg) -> bool:
        """Apply one message; whether it came from our vehicle."""
        with self._lock:
            return self._handle(m)

    def _handle(self, m: Msg) -> bool:
        t = m.get_type()
        src = m.get_srcSystem()
        if t == "HEARTBEAT":
            if m.type == mavlink.MAV_TYPE_GCS or m.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                return False
            if self.target_system == 0:
                self.target_system, self.target_component = src, m.get_srcComponent()
            if src != self.target_system or m.get_srcComponent() != self.target_component:
                return False
            returning = not self.link_ok and self.last_hb > 0
            self.last_hb = time.monotonic()
            self.autopilot, self.vehicle_type = m.autopilot, m.type
            apply(self.state, m)
            if returning:
                self.on_return()
            self.snapshot()
            return True
        if self.target_system and src != self.target_system:
            return False
        apply(self.state, m)
        if t == "HOME_POSITION":
            self.frames.learn_ground()
        if t in SNAPSHOT_ON:
            self.snapshot()
        elif t == "STATUSTEXT":
            text = self.state.texts[-1]
            for cb, loop in list(self._listeners):
                with contextlib.suppress(RuntimeError):  # that loop has closed
                    loop.call_soon_threadsafe(cb, text)
        return True

    def snapshot(self) -> None:
        """A new ``Telemetry`` from the state as it is now."""
        with self._lock:
            st = self.state
            x, y, z = self.frames.vehicle_local()
            self._snap = Telemetry(
                time_s=st.time_s, x=x, y=y, z=z, lat=st.lat, lon=st.lon, alt=st.alt,
                heading_deg=st.heading, speed_mps=st.speed, soc=st.soc, voltage=st.voltage,
                armed=st.armed, mode=st.mode, landed=st.landed, gps_ok=st.gps_ok,
                ekf_ok=st.ekf_ok, heartbeat_age_s=0.0, link_ok=True,
            )
            self._snap_at = time.monotonic()

    # --- the user's side --------------------------------------------------------------------
    def seen(self, done: Callable[[], bool]) -> Callable[[], bool]:
        """``done`` evaluated between two messages, never halfway through applying one."""
        def check() -> bool:
            with self._lock:
                return done()
        return check

    def subscribe_status(self, callback: Callable[[StatusText], None]) -> None:
        """Call ``callback`` on the running loop with every STATUSTEXT from now on."""
        self._listeners.append((callback, asyncio.get_running_loop()))

    @property
    def has_snapshot(self) -> bool:
        """Whether any telemetry was taken yet."""
        return self._snap is not None

    @property
    def heartbeat_age_s(self) -> float:
        """Seconds since the vehicle's last heartbeat (inf before the first)."""
        return time.monotonic() - self.last_hb if self.last_hb else math.inf

    @property
    def link_ok(self) -> bool:
        """A heartbeat within ``heartbeat_timeout_s``."""
        return self.heartbeat_age_s <= self.heartbeat_timeout_s

    @property
    def telemetry(self) -> Telemetry | None:
        """The latest snapshot with the link's health now."""
        snap = self._snap
        if snap is None:
            return None
        age = self.heartbeat_age_s
        lag = (time.monotonic() - self._snap_at) * self.state.clock_rate()
        if age <= self.heartbeat_timeout_s:
            return dataclasses.replace(snap, heartbeat_age_s=age, link_ok=True, lag_s=lag)
        # silent vehicle: its readiness is unknown until it speaks again (it may have rebooted)
        return dataclasses.replace(
            snap, heartbeat_age_s=age, link_ok=False, gps_ok=False, ekf_ok=False, lag_s=lag
        )
