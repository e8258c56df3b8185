"""Benchmarks of the MAVLink link: simulator real-time factor, command round trip, backend
telemetry throughput against pymavlink's raw parse rate, and a 1M-byte fuzz run.

Run: ``.venv/bin/python bench/links.py`` (about 30 s). Prints one figure per line.
"""

from __future__ import annotations

import asyncio
import random
import socket
import statistics
import sys
import time
from pathlib import Path

# This script is called links.py: keep its own folder from shadowing the ``links`` package.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from links import VehicleOptions  # noqa: E402
from links.mavlink import MavlinkVehicle  # noqa: E402
from links.mavsim import DEFAULT_RATES_HZ, MAX_SPEEDUP, MavSim  # noqa: E402
from planners.energy import PROFILES  # noqa: E402

PROFILE = PROFILES["cbd-demo"]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def command(conn: mavutil.mavfile, cmd: int, *params: float) -> float:
    """Send one COMMAND_LONG; seconds until its COMMAND_ACK."""
    p = list(params) + [0.0] * (7 - len(params))
    t0 = time.perf_counter()
    conn.mav.command_long_send(1, 1, cmd, 0, *p)
    while True:
        m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=2.0)
        if m is None:
            msg = f"no ack for {cmd}"
            raise RuntimeError(msg)
        if m.command == cmd:
            return time.perf_counter() - t0


def real_time_factor(speedup: float = MAX_SPEEDUP, hz: float = 50.0, seconds: float = 6.0) -> float:
    """Simulated seconds per wall second while streaming every message at ``hz`` (wall) and
    flying, at the simulator's highest speedup."""
    port = free_port()
    sim = MavSim(f"udpout:127.0.0.1:{port}", profile=PROFILE, speedup=speedup, ready_after_s=1.0,
                 wall_rates=True)
    with sim:
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
        conn.wait_heartbeat(timeout=5)
        for mid in DEFAULT_RATES_HZ:
            command(conn, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz)
        command(conn, mavlink.MAV_CMD_DO_SET_MODE, 1, 4)
        time.sleep(0.1)
        command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        command(conn, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 30)
        received = 0
        worst_lag = 0.0
        t_sim0, t0 = sim.copter.state.time_s, time.monotonic()
        while time.monotonic() - t0 < seconds:
            if conn.recv_match(blocking=True, timeout=0.1) is not None:
                received += 1
            worst_lag = max(worst_lag, sim.clock.now() - sim.copter.state.time_s)
        rtf = (sim.copter.state.time_s - t_sim0) / (time.monotonic() - t0)
        print(f"simulator: {received / seconds:.0f} msgs/s received by the client "
              f"({len(DEFAULT_RATES_HZ)} messages at {hz:g} Hz); physics at most "
              f"{worst_lag:.2f} simulated s behind its clock")
        conn.close()
    return rtf


def command_latency(n: int = 500) -> tuple[float, float]:
    """Median and p95 COMMAND_LONG -> COMMAND_ACK round trip in ms (pymavlink client)."""
    port = free_port()
    with MavSim(f"udpout:127.0.0.1:{port}", profile=PROFILE, speedup=1.0):
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
        conn.wait_heartbeat(timeout=5)
        t0 = time.perf_counter()
        rtts = [command(conn, mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 5, -1) for _ in range(n)]
        took = time.perf_counter() - t0
        print(f"COMMAND_LONG: {n} in {took:.2f} s, mean round trip {took / n * 1e3:.2f} ms")
        conn.close()
    rtts.sort()
    return statistics.median(rtts) * 1e3, rtts[int(0.95 * len(rtts))] * 1e3


def backend_command_latency(n: int = 200) -> tuple[float, float]:
    """Median and p95 of ``MavlinkVehicle.command`` (asyncio, reader thread) in ms."""
    port = free_port()

    async def go() -> list[float]:
        v = MavlinkVehicle(f"udpin:127.0.0.1:{port}", VehicleOptions(profile=PROFILE))
        await v.connect(timeout_s=10.0)
        out = []
        for _ in range(n):
            t0 = time.perf_counter()
            await v.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 5, -1)
            out.append(time.perf_counter() - t0)
        await v.close()
        return out

    with MavSim(f"udpout:127.0.0.1:{port}", profile=PROFILE, speedup=10.0, ready_after_s=0.1):
        rtts = sorted(asyncio.run(go()))
    return statistics.median(rtts) * 1e3, rtts[int(0.95 * len(rtts))] * 1e3


def telemetry_bytes(n: int = 60000) -> list[bytes]:
    """A realistic telemetry mix as ArduPilot streams it, one datagram per message."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    makers = [
        lambda i: mav.global_position_int_encode(i, -338688000, 1512093000, 30000, 30000, 100,
                                                 50, 0, 9000),
        lambda i: mav.attitude_encode(i, 0.01, 0.02, 1.5, 0, 0, 0),
        lambda i: mav.local_position_ned_encode(i, 10.0, 20.0, -30.0, 1.0, 0.5, 0.0),
        lambda i: mav.vfr_hud_encode(15.0, 15.0, 90, 50, 30.0, 0.0),
        lambda i: mav.sys_status_encode(0, 0, 0, 200, 16000, 2000, 80, 0, 0, 0, 0, 0, 0),
        lambda i: mav.heartbeat_encode(2, 3, 217, 4, 4),
    ]
    out = []
    for i in range(n):
        msg = makers[i % len(makers)](i)
        out.append(bytes(msg.pack(mav)))
        mav.seq = (mav.seq + 1) % 256
    return out


def throughput() -> tuple[float, float]:
    """(backend msgs/s, pymavlink raw parse msgs/s) on the same datagrams."""
    frames = telemetry_bytes()
    raw = mavlink.MAVLink(None)
    raw.robust_parsing = True
    t0 = time.perf_counter()
    n_raw = sum(len(raw.parse_buffer(f) or []) for f in frames)
    raw_rate = n_raw / (time.perf_counter() - t0)
    v = MavlinkVehicle("udpin:127.0.0.1:0", VehicleOptions(profile=PROFILE))
    t0 = time.perf_counter()
    n = sum(v.feed(f, datagram=True) for f in frames)
    backend_rate = n / (time.perf_counter() - t0)
    return backend_rate, raw_rate


def socket_throughput(seconds: float = 2.0) -> float:
    """Messages/s the backend's reader thread keeps up with from a UDP blaster (no loss)."""
    port = free_port()
    frames = telemetry_bytes(20000)
    best = 0.0
    for rate in (2000, 5000, 10000, 20000, 40000):
        v = MavlinkVehicle(f"udpin:127.0.0.1:{port}", VehicleOptions(profile=PROFILE))
        v._start_thread()
        time.sleep(0.1)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            sent = 0
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < seconds:
                target = int((time.perf_counter() - t0) * rate)
                while sent < target:
                    s.sendto(frames[sent % len(frames)], ("127.0.0.1", port))
                    sent += 1
                time.sleep(0.0005)
        time.sleep(0.3)
        got = v.stats["rx"]
        asyncio.run(v.close())
        if got >= 0.99 * sent:
            best = rate
        else:
            break
    return best


def fuzz(total: int = 1_000_000, seed: int = 1) -> tuple[int, int]:
    """1M random and corrupted bytes into the backend's reader and into the simulator."""
    rng = random.Random(seed)
    codec = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    good = bytes(codec.global_position_int_encode(1, 0, 0, 0, 0, 0, 0, 0, 0).pack(codec))
    chunks = []
    size = 0
    while size < total:
        c = bytearray(rng.randbytes(rng.randint(1, 512)))
        if rng.random() < 0.3:
            g = bytearray(good)
            g[rng.randrange(len(g))] ^= 1 << rng.randrange(8)
            c += g
        chunks.append(bytes(c))
        size += len(c)
    v = MavlinkVehicle("udpin:127.0.0.1:0", VehicleOptions(profile=PROFILE))
    for chunk in chunks:
        v.feed(chunk)
    port = free_port()
    with MavSim(f"udpout:127.0.0.1:{port}", profile=PROFILE) as sim:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for i, chunk in enumerate(chunks):
                s.sendto(chunk, sim.address)
                if i % 200 == 0:
                    time.sleep(0.002)
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
        conn.wait_heartbeat(timeout=5)
        command(conn, mavlink.MAV_CMD_DO_SET_MODE, 1, 4)
        alive = sim._thread is not None and sim._thread.is_alive()
        conn.close()
        assert alive
        return v.stats["bad"], sim.stats["bad"]


def main() -> None:
    rtf = real_time_factor()
    floor = 0.9 * MAX_SPEEDUP
    print(f"simulator real-time factor at --speedup {MAX_SPEEDUP:g}, 50 Hz telemetry: {rtf:.1f}x "
          f"({'ok' if rtf >= floor else 'BELOW'} the {floor:g}x floor)")
    med, p95 = command_latency()
    print(f"COMMAND_LONG round trip (pymavlink client, loopback UDP): median {med:.2f} ms, "
          f"p95 {p95:.2f} ms")
    med, p95 = backend_command_latency()
    print(f"COMMAND_LONG round trip (MavlinkVehicle.command): median {med:.2f} ms, "
          f"p95 {p95:.2f} ms")
    backend, raw = throughput()
    print(f"telemetry parse: backend {backend:,.0f} msgs/s, pymavlink raw parse {raw:,.0f} msgs/s "
          f"({backend / raw:.0%} of the ceiling)")
    print(f"telemetry over UDP: reader thread keeps up with {socket_throughput():,.0f} msgs/s "
          "(no loss)")
    t0 = time.perf_counter()
    bad_backend, bad_sim = fuzz()
    print(f"fuzz 1M bytes: backend and simulator survived ({bad_backend} / {bad_sim} bad frames "
          f"rejected) in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
