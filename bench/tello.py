"""Benchmarks of the Tello link: the real djitellopy through ``TelloVehicle`` against the SDK 2.0
emulator on loopback.

Run: ``.venv/bin/python bench/tello.py`` (about 15 s). Prints one figure per line:
- the round trip of a read command (``battery?``) through djitellopy's sockets, median and p95;
- the emulator's state stream rate (Hz of wall time) as djitellopy receives it;
- a four-pad delivery on the ``testbed`` map pads at speedup 20: wall seconds, commands sent,
  and the overhead per command beyond the emulated flight time.
"""

from __future__ import annotations

import asyncio
import statistics
import sys
import time
from pathlib import Path

# bench/links.py would shadow the ``links`` package: keep this folder off the import path.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from gcs.sim_tello import emulator_pads, mission_pads  # noqa: E402
from links import VehicleOptions  # noqa: E402
from links.tello import TelloVehicle  # noqa: E402
from links.tellosim import TelloEmulator  # noqa: E402
from maps.load import load_map  # noqa: E402
from planners.energy import PROFILES  # noqa: E402

SPEEDUP = 20.0


async def main() -> None:
    city = load_map("testbed")
    pads = emulator_pads(city)
    where = mission_pads(city)
    emu = TelloEmulator(host="127.0.0.250", pads=pads, start_pad=1, speedup=SPEEDUP).start()
    opts = VehicleOptions(start=where[1], speedup=SPEEDUP, profile=PROFILES["tello-edu"])
    v = TelloVehicle(f"{emu.host}:{emu.port}", opts, reply_base_s=0.5)
    v.set_mission_pads(where)
    try:
        await v.connect(timeout_s=3.0)
        rtt = []
        for _ in range(200):
            t0 = time.perf_counter()
            reply = await v.link.exchange("battery?", 1.0)
            rtt.append(time.perf_counter() - t0)
            assert reply is not None
        rtt.sort()
        print(f"read round trip (battery?): median {1e3 * statistics.median(rtt):.2f} ms, "
              f"p95 {1e3 * rtt[int(0.95 * len(rtt))]:.2f} ms")
        n0 = v.link.state_n
        await asyncio.sleep(2.0)
        print(f"state stream: {(v.link.state_n - n0) / 2.0:.1f} Hz")

        sent0, sim0, busy0 = len(v.sent), emu.sim_s, emu.busy_s
        t0 = time.perf_counter()
        for mid in (3, 8, 5):
            tel = v.telemetry
            assert tel is not None
            await v.takeoff(1.4 - tel.z)
            x, y, _ = where[mid]
            await v.goto(x, y, 1.4, tolerance_m=0.05)
            await v.land()
        wall = time.perf_counter() - t0
        n = len(v.sent) - sent0
        manoeuvres = (emu.busy_s - busy0) / SPEEDUP
        print(f"delivery A-C-H-E at {SPEEDUP:g}x: {wall:.2f} s wall, {n} commands, "
              f"{emu.sim_s - sim0:.1f} s of Tello time ({emu.busy_s - busy0:.1f} s manoeuvring)")
        print(f"backend overhead beyond the manoeuvres: {1e3 * (wall - manoeuvres) / n:.0f} ms "
              "per command (reply polling and waits for a state packet after the reply)")
    finally:
        await v.close()
        emu.close()


if __name__ == "__main__":
    asyncio.run(main())
