"""Link loss for real: ``skyway sim mavlink`` as a subprocess, killed with SIGKILL mid-flight.

The backend must report the loss within its 3 s heartbeat timeout (``link_ok`` False, commands
raise ``LinkLost``) and, when a new simulator process comes up on the same endpoint, reconnect by
itself (UDP: the new process sends from a new port; TCP: the backend dials again) and fly it.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from links import LinkLost, VehicleOptions, open_vehicle
from links.mavlink import MavlinkVehicle
from maps.load import load_map
from planners.energy import PROFILES
from tests.helpers_net import free_port

pytestmark = pytest.mark.slow  # real sockets on the wall clock

PROFILE = PROFILES["cbd-demo"]
START_TIMEOUT_S = 30.0  # a cold Python start on a loaded 2-core CI machine can take seconds


def spawn(listen: str) -> tuple[subprocess.Popen[str], str]:
    """Start ``skyway sim mavlink``; returns the process and the URL it printed first."""
    proc = subprocess.Popen(
        # The test bed's no-fly zones for the fence, flown by the client's own drone: the map's
        # tello-demo drains 20 %/s, which at 20x is 4 SoC per wall second, and its battery
        # failsafe (LAND) would end a take-off that a loaded machine watches a little late.
        [sys.executable, "-m", "gcs", "sim", "mavlink", "--listen", listen, "--map", "testbed",
         "--drone", PROFILE.name, "--speedup", "20", "--ready-after", "0.5", "--fence", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert proc.stdout is not None
    url = proc.stdout.readline().strip()
    assert url.startswith("mavlink:"), f"first line {url!r}"
    return proc, url


def kill(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)


async def until(pred: object, timeout_s: float, what: str) -> float:
    """Wait for ``pred()``; returns the seconds it took."""
    assert callable(pred)
    t0 = time.monotonic()
    while not pred():
        assert time.monotonic() - t0 < timeout_s, f"timed out waiting for {what}"
        await asyncio.sleep(0.02)
    return time.monotonic() - t0


async def sigkill_and_restart(transport: str) -> None:
    """One transport's scenario; the two run side by side so that their waits overlap."""
    if transport == "udp":
        port = free_port(socket.SOCK_DGRAM)
        listen, want = f"udpout:127.0.0.1:{port}", f"mavlink:udpin:127.0.0.1:{port}"
    else:
        port = free_port(socket.SOCK_STREAM)
        listen, want = f"tcpin:127.0.0.1:{port}", f"mavlink:tcp:127.0.0.1:{port}"
    proc, url = await asyncio.to_thread(spawn, listen)
    v = open_vehicle(url, VehicleOptions(profile=PROFILE))
    assert isinstance(v, MavlinkVehicle)
    try:
        assert url == want
        await v.connect(timeout_s=START_TIMEOUT_S)
        # --fence preloaded the map's no-fly zones, floor/ceiling bands and all
        zones = await v.fence.download_fence_zones()
        want_bands = [(z.floor, z.ceiling) for z in load_map("testbed").no_fly]
        got = [(z.floor, z.ceiling) for z in zones]
        assert len(got) == len(want_bands) == 3 and any(math.isfinite(c) for _, c in want_bands)
        for (f1, c1), (f2, c2) in zip(got, want_bands, strict=True):  # float32 on the wire
            assert f1 == pytest.approx(f2, abs=1e-6) and c1 == pytest.approx(c2, rel=1e-6)
        await v.arm()
        await v.takeoff(10.0)
        t = v.telemetry
        assert t is not None and t.link_ok and t.armed
        kill(proc)  # mid-flight, no goodbye
        killed = time.monotonic()
        noticed = await until(lambda: not v.link_ok, 10.0, f"{transport}: link loss")
        # The verdict falls due 3 s after the last heartbeat, which came before the kill;
        # ``noticed`` adds only this loop's polling (generous under CI load).
        assert noticed <= 3.0 + 0.5, transport
        t = v.telemetry
        assert t is not None and not t.link_ok and t.heartbeat_age_s > 3.0
        assert not t.gps_ok and not t.ekf_ok  # unknown until the vehicle says so again
        with pytest.raises(LinkLost, match="goto"):
            await v.goto(20.0, 0.0, 10.0)
        assert time.monotonic() - killed < 10.0
        proc, url2 = await asyncio.to_thread(spawn, listen)  # a new process, same endpoint
        assert url2 == url
        await until(lambda: v.link_ok, START_TIMEOUT_S, f"{transport}: reconnect")
        # the backend asked the new vehicle for its streams, home and origin again by itself
        await until(lambda: v.state.home is not None and v.state.ekf_origin is not None, 10.0,
                    f"{transport}: home and EKF origin learned again")
        await v.wait_ready(START_TIMEOUT_S)
        await until(lambda: (t := v.telemetry) is not None and not t.armed, 10.0,
                    f"{transport}: the restarted vehicle's telemetry")
        await v.arm()
        await v.takeoff(8.0)
        t = v.telemetry
        assert t is not None and t.link_ok and t.armed and t.heartbeat_age_s < 3.0
    finally:
        await v.close()
        kill(proc)


def test_sigkill_mid_flight_is_link_loss_and_a_restart_reconnects_udp_and_tcp() -> None:
    async def both() -> None:
        results = await asyncio.gather(
            sigkill_and_restart("udp"), sigkill_and_restart("tcp"), return_exceptions=True
        )
        for r in results:
            if isinstance(r, BaseException):
                raise r

    asyncio.run(both())
