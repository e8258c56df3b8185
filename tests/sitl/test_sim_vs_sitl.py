"""The same scenarios on ArduCopter SITL and on our loopback simulator, compared: where they
differ on something the runner relies on, the simulator is wrong.

Each scenario (``tests/helpers_autopilot.py``) drives the autopilot through plain pymavlink and
records what it saw in vehicle time: the start-up order, an early arm's refusal, where position
targets in each frame put the copter, the auto-disarm delay, the GCS failsafe.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.mavsim import MavSim
from links.mavsim_autopilot import SITL_BOOT_S, SITL_HOME
from tests.helpers_autopilot import (
    GUIDED,
    Autopilot,
    auto_disarm,
    boot_sequence,
    fly_frames,
    home_requests,
    wait_ready,
)

pytestmark = pytest.mark.sitl
# Both run at the same speedup. The boot and failsafe scenarios measure in windows of wall time
# (the unasked first moments, the GCS heartbeat gaps), so they keep SITL's boot (41 vehicle s)
# at about 5 s of wall time; the others, timed by the autopilot's own clock, go twice as fast.
SPEEDUP = 8.0
FAST_SPEEDUP = 16.0


def _on(url: str, scenario: Callable[[Autopilot], Any]) -> Any:
    ap = Autopilot.connect(url)
    try:
        return scenario(ap)
    finally:
        ap.close()


def _sim(speedup: float) -> MavSim:
    """Our simulator with a boot as long as SITL's; it starts when entered."""
    return MavSim("tcpin:127.0.0.1:0", origin=SITL_HOME, speedup=speedup,
                  ready_after_s=SITL_BOOT_S)


def _run_both(sitl_url: str, scenario: Callable[[Autopilot], Any], *,
              speedup: float = SPEEDUP, together: bool = True) -> tuple[Any, Any]:
    """``scenario`` on SITL and on our simulator, each on its own connection: at the same time
    (in two threads), or one after the other (``together=False``, for the boot scenarios: with
    the simulator's thread beside it, SITL was once seen to send a SYS_STATUS inside the
    unasked window under load)."""
    if not together:
        on_sitl = _on(sitl_url, scenario)
        with _sim(speedup) as sim:
            return on_sitl, _on(sim.url.removeprefix("mavlink:"), scenario)
    with _sim(speedup) as sim, ThreadPoolExecutor(max_workers=1) as pool:
        on_sim = pool.submit(_on, sim.url.removeprefix("mavlink:"), scenario)
        return _on(sitl_url, scenario), on_sim.result()


@pytest.fixture
def sitl_url(sitl_factory: Any) -> Iterator[str]:
    """A fresh SITL at SPEEDUP: its pymavlink connection string."""
    yield sitl_factory(speedup=SPEEDUP).url


@pytest.fixture
def fast_sitl_url(sitl_factory: Any) -> Iterator[str]:
    """A fresh SITL at FAST_SPEEDUP: its pymavlink connection string."""
    yield sitl_factory(speedup=FAST_SPEEDUP).url


def test_boot_sequence_matches_sitl(sitl_url: str) -> None:
    """Heartbeats only until asked; an arm in GUIDED before the position estimate refused
    with the same text; the EKF origin and the pre-arm bit before the position estimate, and
    the EKF flags' last two values; zeros in GLOBAL_POSITION_INT before the GPS fix; home and
    origin at the same AMSL altitude."""
    sitl, sim = _run_both(sitl_url, lambda ap: boot_sequence(ap, timeout_s=60.0),
                          together=False)
    assert sitl.telemetry_before_asking == [], "sitl"
    assert sim.telemetry_before_asking == [], "sim"
    assert sitl.early_arm == sim.early_arm == mavlink.MAV_RESULT_FAILED
    assert sitl.early_arm_texts and sim.early_arm_texts
    assert sitl.origin_arm == sim.origin_arm == mavlink.MAV_RESULT_FAILED
    assert "Arm: Need Position Estimate" in sitl.origin_arm_texts
    assert "Arm: Need Position Estimate" in sim.origin_arm_texts
    assert sim.milestones == sitl.milestones
    assert sim.ekf_flags[-2:] == sitl.ekf_flags[-2:]
    assert not sitl.position_before_gps and not sim.position_before_gps
    assert sim.home_alt_m == pytest.approx(sitl.home_alt_m, abs=0.5)
    assert sim.origin_alt_m == pytest.approx(sitl.origin_alt_m, abs=0.5)


def test_home_and_origin_requests_match_sitl(sitl_url: str) -> None:
    """Before home exists GET_HOME_POSITION fails and REQUEST_MESSAGE(HOME_POSITION) is
    accepted with nothing sent; once set, home and the origin come to the GCS unasked."""
    sitl, sim = _run_both(sitl_url, home_requests, together=False)
    assert sitl.get_home_early == sim.get_home_early == mavlink.MAV_RESULT_FAILED
    assert sitl.request_home_early == sim.request_home_early == mavlink.MAV_RESULT_ACCEPTED
    assert not sitl.home_sent_early and not sim.home_sent_early
    assert sitl.announced == sim.announced == ["GPS_GLOBAL_ORIGIN", "HOME_POSITION"]
    assert sitl.get_home_late == sim.get_home_late == mavlink.MAV_RESULT_ACCEPTED


def test_position_target_frames_match_sitl(fast_sitl_url: str) -> None:
    """Targets in RELATIVE_ALT (above home), GLOBAL_INT (AMSL) and LOCAL_NED (from the EKF
    origin) put both at the same relative altitude and the same NED position."""

    def scenario(ap: Autopilot) -> dict[str, tuple[float, float, float, float]]:
        wait_ready(ap, 60.0)
        return fly_frames(ap)

    sitl, sim = _run_both(fast_sitl_url, scenario, speedup=FAST_SPEEDUP)
    for name in ("takeoff", "relative", "amsl", "local_ned"):
        assert sim[name] == pytest.approx(sitl[name], abs=1.0), name


def test_auto_disarm_matches_sitl(fast_sitl_url: str) -> None:
    """Armed on the ground without a take-off: both disarm after DISARM_DELAY (10 vehicle
    seconds) and say so."""

    def scenario(ap: Autopilot) -> tuple[float, list[str]]:
        wait_ready(ap, 60.0)
        return auto_disarm(ap)

    (sitl_s, sitl_texts), (sim_s, sim_texts) = _run_both(fast_sitl_url, scenario,
                                                         speedup=FAST_SPEEDUP)
    assert sim_s == pytest.approx(sitl_s, abs=2.0)
    assert "Disarming motors" in sitl_texts and "Disarming motors" in sim_texts


def _param_is(ap: Autopilot, name: str, value: float) -> Callable[[], bool]:
    def echoed() -> bool:
        pv = ap.last.get("PARAM_VALUE")
        return pv is not None and pv.param_id == name and pv.param_value == value

    return echoed


def test_gcs_failsafe_matches_sitl(sitl_url: str) -> None:
    """FS_GCS_ENABLE 5 (LAND): flying in GUIDED, GCS heartbeats stop; both say "GCS Failsafe"
    and land within a few vehicle seconds of FS_GCS_TIMEOUT."""

    def scenario(ap: Autopilot) -> tuple[float, int, list[str]]:
        wait_ready(ap, 60.0)
        timeout = 5.0 * SPEEDUP  # vehicle seconds: 5 s of wall, longer than our pumping gaps
        for name, value in (("FS_GCS_ENABLE", 5.0), ("FS_GCS_TIMEOUT", timeout)):
            ap.conn.mav.param_set_send(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
            ap.wait(_param_is(ap, name, value), 5.0, name)
        ap.set_mode(GUIDED)
        assert ap.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert ap.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0) == 0
        ap.wait(lambda: abs(ap.where()[0] - 10.0) < 0.5, 30.0, "take-off to 10 m")
        n = len(ap.texts)
        ap.heartbeats = False
        lost_at = ap.boot_s
        ap.wait(lambda: ap.last["HEARTBEAT"].custom_mode == 9, 30.0, "LAND")
        return ap.boot_s - lost_at - timeout, ap.last["HEARTBEAT"].custom_mode, [
            t for _, t in ap.texts[n:]]

    (sitl_late, sitl_mode, sitl_texts), (sim_late, sim_mode, sim_texts) = _run_both(
        sitl_url, scenario)
    assert sitl_mode == sim_mode == 9
    assert "GCS Failsafe" in sitl_texts and "GCS Failsafe" in sim_texts
    assert abs(sim_late - sitl_late) < 3.0  # vehicle seconds after FS_GCS_TIMEOUT
