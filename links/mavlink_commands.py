"""The MAVLink client's requests: COMMAND_LONG with its COMMAND_ACK and retries, PARAM_SET
confirmed by its PARAM_VALUE echo, message rates and one-off message requests.

A refused command's error carries the autopilot's own words when a STATUSTEXT came with the
refusal (ArduPilot: "Arm: Need Position Estimate").
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.mavlink_link import MavTransport
from links.mavlink_state import MavState
from links.mavproto import Msg
from links.vehicle import CommandDenied, LinkError, LinkLost, LinkTimeout

ACK_TIMEOUT_S = 1.0
RETRIES = 3
TEXT_WITH_ACK_S = 0.5  # a STATUSTEXT this recent explains a refusal

# Messages we ask for and their rates (Hz).
WANTED_HZ: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 5.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 4.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 2.0,
    mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 2.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
}
STREAM_FALLBACK = (
    (mavlink.MAV_DATA_STREAM_POSITION, 10),
    (mavlink.MAV_DATA_STREAM_EXTRA1, 10),
    (mavlink.MAV_DATA_STREAM_EXTRA2, 4),
    (mavlink.MAV_DATA_STREAM_EXTRA3, 4),
    (mavlink.MAV_DATA_STREAM_EXTENDED_STATUS, 2),
)


class Commander:
    """Requests to one vehicle over ``tx``; ``check`` raises when the link cannot carry them."""

    def __init__(
        self, tx: MavTransport, state: MavState, target: Callable[[], tuple[int, int]],
        check: Callable[[str], None], link_ok: Callable[[], bool],
    ) -> None:
        self.tx = tx
        self.state = state
        self.target = target
        self.check = check
        self.link_ok = link_ok

    async def command(
        self,
        command: int,
        *params: float,
        name: str = "",
        retries: int = RETRIES,
        timeout_s: float = ACK_TIMEOUT_S,
        effect: Callable[[], bool] | None = None,
    ) -> int:
        """Send COMMAND_LONG and wait for its COMMAND_ACK; raise CommandDenied unless accepted.

        ``effect`` says whether the command has visibly taken effect (armed, in the mode,
        climbing). When an ack is lost the command may have run: a retry of a take-off would
        then be refused ("already flying"), so before each retry, and when a retry is refused,
        the effect seen in telemetry counts as the acceptance.
        """
        url = self.tx.url
        label = name or mavlink.enums["MAV_CMD"][command].name
        self.check(label)
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        sysid, comp = self.target()

        def is_ack(m: Msg) -> bool:
            return bool(m.get_type() == "COMMAND_ACK" and m.command == command)

        for confirmation in range(retries + 1):
            if confirmation and effect is not None and effect():
                return int(mavlink.MAV_RESULT_ACCEPTED)  # the ack was lost, the command ran
            fut = self.tx.expect(is_ack)
            self.tx.send(self.tx.mav.command_long_encode(sysid, comp, command, confirmation, *p))
            ack = await self.tx.wait(fut, timeout_s)
            while ack is not None and ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                ack = await self.tx.wait(self.tx.expect(is_ack), timeout_s * 5)
            if ack is None:
                if not self.link_ok():
                    raise LinkLost(url, label, "link lost waiting for COMMAND_ACK")
                continue
            if ack.result != mavlink.MAV_RESULT_ACCEPTED:
                if confirmation and effect is not None and effect():
                    return int(mavlink.MAV_RESULT_ACCEPTED)  # refused as done already
                rname = (
                    mavlink.enums["MAV_RESULT"][ack.result].name
                    if ack.result in mavlink.enums["MAV_RESULT"]
                    else str(ack.result)
                )
                said = self.state.last_text(TEXT_WITH_ACK_S)
                if said is None:  # the autopilot's reason may follow its ack
                    await self.tx.wait(self.tx.expect(lambda m: m.get_type() == "STATUSTEXT"),
                                       TEXT_WITH_ACK_S)
                    said = self.state.last_text(TEXT_WITH_ACK_S)
                text = f"{rname}: {said}" if said else rname
                raise CommandDenied(url, label, f"refused: {text}", int(ack.result))
            return int(ack.result)
        raise LinkTimeout(url, label, f"no COMMAND_ACK after {retries + 1} tries")

    def send_param_set(self, name: str, value: float) -> None:
        sysid, comp = self.target()
        self.tx.send(self.tx.mav.param_set_encode(
            sysid, comp, name.encode(), float(value), mavlink.MAV_PARAM_TYPE_REAL32,
        ))

    async def set_param(self, name: str, value: float, *, timeout_s: float = 1.0) -> float:
        """PARAM_SET, confirmed by the vehicle's PARAM_VALUE echo; returns the value it took."""
        label = f"set_param {name}"
        self.check(label)
        for _ in range(RETRIES + 1):
            fut = self.tx.expect(
                lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name
            )
            self.send_param_set(name, value)
            echo = await self.tx.wait(fut, timeout_s)
            if echo is not None:
                if not math.isclose(echo.param_value, value, rel_tol=1e-6, abs_tol=1e-6):
                    raise CommandDenied(self.tx.url, label, f"vehicle kept {echo.param_value}",
                                        -1)
                return float(echo.param_value)
        raise LinkTimeout(self.tx.url, label, "no PARAM_VALUE echo")

    async def set_rates(self) -> None:
        """SET_MESSAGE_INTERVAL for each message; REQUEST_DATA_STREAM if that is refused."""
        fallback = False
        for mid, hz in WANTED_HZ.items():
            try:
                await self.command(
                    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz,
                    name="set_message_interval", retries=1, timeout_s=0.5,
                )
            except CommandDenied:
                fallback = True  # this message refused; the others may still be accepted
            except LinkTimeout:
                fallback = True  # ignored outright: no point waiting out every message
                break
        if fallback:
            self.request_streams()

    def request_streams(self) -> None:
        sysid, comp = self.target()
        for stream, hz in STREAM_FALLBACK:
            self.tx.send(self.tx.mav.request_data_stream_encode(sysid, comp, stream, hz, 1))

    def send_nowait(self, command: int, *params: float) -> None:
        """COMMAND_LONG without waiting for its ack (the reader thread may call it)."""
        sysid, comp = self.target()
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.tx.send(self.tx.mav.command_long_encode(sysid, comp, command, 0, *p))

    def configure_nowait(self) -> None:
        """Ask for the streams, home and the EKF origin (after the vehicle comes back)."""
        for mid, hz in WANTED_HZ.items():
            self.send_nowait(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz)
        self.request_frames()

    def request_frames(self) -> None:
        """MAV_CMD_REQUEST_MESSAGE for HOME_POSITION and GPS_GLOBAL_ORIGIN (and the old
        GET_HOME_POSITION for autopilots without it); the replies come as the messages."""
        st = self.state
        if st.home is None:
            self.send_nowait(mavlink.MAV_CMD_REQUEST_MESSAGE,
                             mavlink.MAVLINK_MSG_ID_HOME_POSITION)
            self.send_nowait(mavlink.MAV_CMD_GET_HOME_POSITION)
        if st.ekf_origin is None:
            self.send_nowait(mavlink.MAV_CMD_REQUEST_MESSAGE,
                             mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)


class SimParams:
    """The loopback simulator's run-time knobs (``MavlinkVehicle.sim``): SIM_DRAIN_FACTOR and
    SIM_PAYLOAD_KG as PARAM_SETs that do not wait (``MavlinkVehicle.set_param`` waits). Set
    before the link runs, a value is kept and not sent. A real autopilot has no such
    parameters and ignores them; the simulator's clock is its own (``clock`` None)."""

    clock: None = None

    def __init__(self, tx: MavTransport, cmd: Commander) -> None:
        self.tx = tx
        self.cmd = cmd
        self.values: dict[str, float] = {}

    def _param_nowait(self, name: str, value: float) -> None:
        self.values[name] = float(value)
        if self.tx.thread is not None:
            self.cmd.send_param_set(name, value)

    @property
    def drain_factor(self) -> float:
        """SIM_DRAIN_FACTOR (headwind injection), as last set here."""
        return self.values.get("SIM_DRAIN_FACTOR", 1.0)

    @drain_factor.setter
    def drain_factor(self, value: float) -> None:
        self._param_nowait("SIM_DRAIN_FACTOR", value)

    @property
    def payload_kg(self) -> float:
        """SIM_PAYLOAD_KG (drain grows with mass**1.5), as last set here."""
        return self.values.get("SIM_PAYLOAD_KG", 0.0)

    @payload_kg.setter
    def payload_kg(self, value: float) -> None:
        self._param_nowait("SIM_PAYLOAD_KG", value)


def check_connected(url: str, started: bool, link_ok: bool, age_s: float, command: str) -> None:
    """Raise unless the link can carry ``command``."""
    if not started:
        raise LinkError(url, command, "not connected")
    if not link_ok:
        raise LinkLost(url, command, f"no heartbeat for {age_s:.1f} s")
