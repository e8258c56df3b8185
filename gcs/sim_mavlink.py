"""``skyway sim mavlink``: the loopback MAVLink vehicle simulator, for a person or a test.

Loads the map's rooftop pads (and, with ``--fence``, its no-fly zones), starts
``links.mavsim.MavSim`` and prints first the vehicle URL that reaches it, then serves until
interrupted.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add ``skyway sim mavlink``."""
    p = sub.add_parser(
        "mavlink", parents=[common], help="a loopback ArduCopter-like MAVLink 2 vehicle",
        description="Run a MAVLink 2 vehicle simulator on 127.0.0.1 until interrupted; the "
        "first line printed is the vehicle URL.",
    )
    p.add_argument("--listen", default="udpout:127.0.0.1:14550", metavar="CONN",
                   help="udpout:HOST:PORT (send to a GCS), udpin:HOST:PORT or tcpin:HOST:PORT")
    p.add_argument("--speedup", type=float, default=1.0, metavar="K",
                   help="run K times faster than real time (at most the simulator's measured "
                   "limit, links.mavsim.MAX_SPEEDUP)")
    p.add_argument("--home", default=None, metavar="LAT,LON[,ALT]",
                   help="launch point, ALT metres AMSL of the ground there (default: the map's "
                   "origin, at 584 m AMSL as ArduPilot SITL's home)")
    p.add_argument("--soc", type=float, default=1.0, help="starting state of charge (0..1)")
    p.add_argument("--drain-factor", type=float, default=1.0,
                   help="multiply the energy model's drain (headwind); PARAM SIM_DRAIN_FACTOR")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing key file (64 hex digits or a passphrase)")
    p.add_argument("--fence", action="store_true",
                   help="preload the map's no-fly zones (with their floor/ceiling bands) as the "
                   "exclusion fence")
    p.add_argument("--battery", choices=("charges", "resets", "drains"), default="resets",
                   help="the battery only drains and accepts MAV_CMD_BATTERY_RESET (default, as "
                   "ArduPilot SITL); or charger pads recharge it; or it only drains and "
                   "refuses the reset. PARAMs SIM_PAD_CHARGE, SIM_BATT_RESET")
    p.add_argument("--ready-after", type=float, default=3.0, metavar="S",
                   help="simulated seconds of start-up until the EKF's position estimate, "
                   "passing SITL's stages on the way (0: ready at once)")
    p.set_defaults(func=run)


def _home(text: str) -> tuple[float, float, float]:
    from gcs.cliutil import UsageError
    from links.mavsim_autopilot import SITL_HOME

    parts = text.split(",")
    try:
        values = [float(v) for v in parts]
    except ValueError:
        values = []
    if len(values) not in (2, 3):
        msg = f"--home {text!r}: expected LAT,LON[,ALT] in degrees and metres"
        raise UsageError(msg)
    lat, lon = values[0], values[1]
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        msg = f"--home {text!r}: latitude/longitude out of range"
        raise UsageError(msg)
    return lat, lon, values[2] if len(values) == 3 else SITL_HOME.alt


def run(args: argparse.Namespace) -> int:
    """Start the simulator and serve until Ctrl-C."""
    from pathlib import Path

    from gcs.cliutil import UsageError
    from links import Origin, PadSpec
    from links.frames import LocalFrame
    from links.mavproto import parse_endpoint, signing_key_from
    from links.mavsim import MavSim, check_speedup
    from links.mavsim_autopilot import SITL_HOME
    from maps.load import load_map
    from planners.energy import DEFAULT_PROFILE, load_profile

    try:
        check_speedup(args.speedup)
    except ValueError as exc:
        raise UsageError(f"--speedup: {exc}") from exc
    if not args.ready_after >= 0:
        msg = f"--ready-after {args.ready_after}: must be >= 0"
        raise UsageError(msg)
    if not 0.0 <= args.soc <= 1.0:
        msg = f"--soc {args.soc}: must be in [0, 1]"
        raise UsageError(msg)
    try:
        kind, _, _ = parse_endpoint(args.listen)
    except ValueError as exc:
        raise UsageError(f"--listen: {exc}") from exc
    if kind == "tcp":
        msg = f"--listen {args.listen!r}: the simulator serves TCP with tcpin:HOST:PORT"
        raise UsageError(msg)
    key = None
    if args.signing_key:
        try:
            key = signing_key_from(Path(args.signing_key).read_bytes())
        except OSError as exc:
            msg = f"--signing-key {args.signing_key}: cannot read ({exc.strerror})"
            raise UsageError(msg) from exc
    profile = load_profile(args.drone or DEFAULT_PROFILE)
    city = load_map(args.map)
    lon0, lat0 = city.origin
    home = _home(args.home) if args.home else (lat0, lon0, SITL_HOME.alt)
    origin = Origin(lat0, lon0, home[2])
    frame = LocalFrame(origin)
    sx, sy, _ = frame.to_local(*home)
    pads = []
    for b in city.buildings:
        pt = b.footprint.point_on_surface()
        radius = city.pad_radius_m or max(1.0, min(5.0, (b.footprint.area**0.5) / 4))
        pads.append(PadSpec(
            x=float(pt.x), y=float(pt.y), z=float(b.height), radius_m=radius,
            charge_per_s=b.pad.charge_per_s, charger=b.pad.charger, name=b.id,
        ))
    sim = MavSim(
        args.listen, profile=profile, pads=pads, origin=origin, home_amsl=home[2],
        start=(sx, sy, 0.0), soc=args.soc, speedup=args.speedup, signing_key=key,
        ready_after_s=args.ready_after, battery=args.battery,
    )
    sim.params["SIM_DRAIN_FACTOR"] = args.drain_factor
    if args.fence:
        from links.frames import FenceZone

        sim.set_fence_zones([
            FenceZone(tuple((float(x), float(y)) for x, y in list(part.exterior.coords)[:-1]),
                      floor=z.floor, ceiling=z.ceiling)
            for z in city.no_fly for part in getattr(z.polygon, "geoms", [z.polygon])
        ])
    try:
        sim.start()
    except OSError as exc:
        msg = f"--listen {args.listen!r}: cannot open ({exc.strerror})"
        raise UsageError(msg) from exc
    print(sim.url, flush=True)
    if not args.json:
        s = sim.copter.state
        print(f"{profile.name} at ({s.x:.1f}, {s.y:.1f}, {s.z:.1f}) on {city.name}, ground "
              f"{home[2]:g} m AMSL, {len(pads)} pads, speedup {args.speedup:g}; Ctrl-C to stop",
              file=sys.stderr, flush=True)
    try:
        sim.run_forever()
    except KeyboardInterrupt:
        sim.stop()
    return 0
