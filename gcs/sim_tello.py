"""``skyway sim tello``: the Tello SDK 2.0 emulator on loopback, with the map's mission pads.

The first line printed is the vehicle URL (``tello:127.0.0.2:18889``) that ``skyway fly
--vehicle`` takes; it then serves until Ctrl-C. The pads are the map's rooftops that carry a
``mission_pad`` (``--map testbed`` by default), scaled by ``--cm-per-m`` (map metres to test-bed
centimetres, as ``VehicleOptions.tello_cm_per_m``); the drone stands on ``--start-pad``.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from maps.model import CityMap

DEFAULT_MAP = "testbed"


def mission_pads(city: CityMap) -> dict[int, tuple[float, float, float]]:
    """Mission pad id -> its rooftop node (x, y, z) in local metres (``point_on_surface``)."""
    out: dict[int, tuple[float, float, float]] = {}
    for b in city.buildings:
        if b.mission_pad is None:
            continue
        p = b.footprint.point_on_surface()
        out[int(b.mission_pad)] = (float(p.x), float(p.y), float(b.height))
    return out


def emulator_pads(
    city: CityMap, cm_per_m: float = 100.0
) -> list[tuple[int, float, float, float]]:
    """The map's mission pads as the emulator takes them: (id, x, y, z) in centimetres."""
    return [(mid, x * cm_per_m, y * cm_per_m, z * cm_per_m)
            for mid, (x, y, z) in sorted(mission_pads(city).items())]


def register(group: Any, common: argparse.ArgumentParser) -> None:
    """Add ``sim tello``."""
    p = group.add_parser("tello", parents=[common],
                         help="a Tello EDU (SDK 2.0 text protocol) on a loopback address")
    p.add_argument("--host", default="127.0.0.2", metavar="IP",
                   help="loopback address to serve on (default 127.0.0.2)")
    p.add_argument("--port", type=int, default=None, metavar="PORT",
                   help="command port (default 18889: djitellopy itself holds 8889)")
    p.add_argument("--speedup", type=float, default=1.0, metavar="K",
                   help="run K times faster than real time (at most 30: above it a "
                        "delivery no longer matches the 1x flight)")
    p.add_argument("--start-pad", type=int, default=1, metavar="N",
                   help="mission pad the drone stands on at start (default 1)")
    p.add_argument("--cm-per-m", type=float, default=100.0, metavar="S",
                   help="test-bed centimetres per map metre (default 100)")
    p.add_argument("--soc", type=float, default=1.0, metavar="X", help="battery at start")
    p.add_argument("--state-hz", type=float, default=None, metavar="HZ",
                   help="state packets per wall second (default: a Tello's 10 Hz of emulated "
                        "time, at most 50 Hz: at a speedup the link then waits as long in "
                        "vehicle time for its state as with a real Tello)")
    p.set_defaults(func=_cmd_sim_tello, map=DEFAULT_MAP)


def _cmd_sim_tello(args: argparse.Namespace) -> int:
    import sys

    from gcs.cliutil import UsageError
    from links.tellosim import DEFAULT_PORT, MAX_SPEEDUP, TelloEmulator
    from maps.load import load_map
    from planners.energy import load_profile

    if not args.speedup > 0:
        msg = f"--speedup must be > 0, got {args.speedup}"
        raise UsageError(msg)
    if args.speedup > MAX_SPEEDUP:
        msg = (f"--speedup {args.speedup:g}: the Tello emulator matches a 1x flight only up to "
               f"{MAX_SPEEDUP:g}x (its clock runs over UDP, apart from the runner's)")
        raise UsageError(msg)
    if not args.cm_per_m > 0:
        msg = f"--cm-per-m must be > 0, got {args.cm_per_m}"
        raise UsageError(msg)
    state_hz = args.state_hz or min(10.0 * args.speedup, 50.0)
    if not 0.0 < state_hz <= 1000.0:
        msg = f"--state-hz must be in (0, 1000], got {args.state_hz}"
        raise UsageError(msg)
    if not 0.0 < args.soc <= 1.0:
        msg = f"--soc must be in (0, 1], got {args.soc}"
        raise UsageError(msg)
    city = load_map(args.map)
    pads = emulator_pads(city, args.cm_per_m)
    if not pads:
        msg = f"--map {args.map}: no building carries a mission_pad"
        raise UsageError(msg)
    if args.start_pad not in {p[0] for p in pads}:
        have = ", ".join(str(p[0]) for p in pads)
        msg = f"--start-pad {args.start_pad}: the map's mission pads are {have}"
        raise UsageError(msg)
    profile = load_profile(args.drone or "tello-edu")
    emu = TelloEmulator(host=args.host, port=args.port or DEFAULT_PORT, pads=pads,
                        start_pad=args.start_pad, profile=profile, soc=args.soc,
                        speedup=args.speedup, state_hz=state_hz)
    try:
        emu.start()
    except OSError as exc:
        raise UsageError(str(exc)) from exc
    print(emu.url, flush=True)
    if not args.json:
        print(f"Tello EDU emulator: {len(pads)} mission pads from {city.name}, drone on pad "
              f"{args.start_pad}, profile {profile.name}, speedup {args.speedup:g}; Ctrl-C stops",
              file=sys.stderr, flush=True)
    try:
        emu.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        emu.close()
    return 0
