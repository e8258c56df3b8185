"""GUIDED velocity control on the loopback simulator, as a GCS joystick or a companion computer
drives ArduCopter: velocity-only SET_POSITION_TARGET_LOCAL_NED, renewed by the sender, and a stop
and hold once they stop coming for GUID_TIMEOUT (wall) seconds."""

from __future__ import annotations

import math
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links import LandedState
from links.mavsim import MavSim
from planners.energy import PROFILES
from tests.helpers_net import free_port

pytestmark = pytest.mark.slow  # real sockets on the wall clock

PROFILE = PROFILES["flycart-30"]
VEL_ONLY = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)


def wait_for(pred: object, timeout: float, what: str) -> None:
    assert callable(pred)
    end = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.005)


def ack(conn: mavutil.mavfile, cmd: int, *params: float) -> int:
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, cmd, 0, *p)
    m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=3.0,
                        condition=f"COMMAND_ACK.command=={cmd}")
    assert m is not None, f"no ack for {cmd}"
    return int(m.result)


def test_velocity_targets_fly_and_lapse_into_a_hold() -> None:
    port = free_port()
    with MavSim(f"udpout:127.0.0.1:{port}", profile=PROFILE, speedup=20.0,
                ready_after_s=0.2) as sim:
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
        try:
            assert conn.wait_heartbeat(timeout=5) is not None
            conn.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 0.5, mavlink.MAV_PARAM_TYPE_REAL32)
            wait_for(lambda: sim.params["GUID_TIMEOUT"] == 0.5, 3.0, "GUID_TIMEOUT")
            wait_for(lambda: sim.copter.ready, 5.0, "EKF ready")
            assert ack(conn, mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == 0
            assert ack(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            assert ack(conn, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == 0
            st = sim.copter.state
            wait_for(lambda: st.landed is LandedState.IN_AIR, 5.0, "airborne")
            x0, z0 = st.x, st.z
            top = 0.0
            end = time.monotonic() + 0.6  # 12 simulated seconds of "east at 5, up at 1"
            while time.monotonic() < end:
                conn.mav.set_position_target_local_ned_send(
                    0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, VEL_ONLY, 0, 0, 0,
                    0.0, 5.0, -1.0, 0, 0, 0, 0, 0)
                top = max(top, st.vx)
                time.sleep(0.05)
            assert 4.5 < top <= 5.0 + 1e-6 and abs(st.vy) < 0.05 and st.vz > 0.5
            assert st.x - x0 > 30.0 and st.z - z0 > 5.0
            assert 85.0 < st.heading_deg < 95.0  # flying east
            # no more commands: after GUID_TIMEOUT it brakes and holds, still in GUIDED
            stopped = time.monotonic()
            wait_for(lambda: st.speed_mps < 0.05 and abs(st.vz) < 0.05, 5.0, "the hold")
            assert time.monotonic() - stopped >= 0.3
            assert sim.copter.mode == "GUIDED" and st.landed is LandedState.IN_AIR
            x1 = st.x
            time.sleep(0.2)
            assert abs(st.x - x1) < 0.05  # holding position
            # body frame: "forward" while facing east is east too; then a descent lands it
            conn.mav.set_position_target_local_ned_send(
                0, 1, 1, mavlink.MAV_FRAME_BODY_OFFSET_NED, VEL_ONLY, 0, 0, 0,
                3.0, 0.0, 0.0, 0, 0, 0, 0, 0)
            wait_for(lambda: st.vx > 2.0, 3.0, "forward in the body frame")
            assert abs(st.vy) < 0.1
            end = time.monotonic() + 10.0
            while st.landed is not LandedState.ON_GROUND:
                assert time.monotonic() < end, "did not descend to the ground"
                conn.mav.set_position_target_local_ned_send(
                    0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, VEL_ONLY, 0, 0, 0,
                    0.0, 0.0, 2.0, 0, 0, 0, 0, 0)
                time.sleep(0.05)
            assert st.z == 0.0 and math.isclose(st.vz, 0.0)
        finally:
            conn.close()
