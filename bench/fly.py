"""The same flight at any speedup, and planned against flown SoC per leg and stop, on ``sim``.

Speedups (the default): the seeded Sydney deliveries of bench/margin.py (``select_deliveries``,
seed 7, ``--per-bucket`` of each stop count 0, 1, 2, 3+) flown by the mission runner on the
in-process vehicle at 20x, 200x and max (``--speedups``) on gcs.simtime's virtual-time loop,
the vehicle and the runner on one clock. Per delivery and speed: delivered, stops flown,
replans, SoC at each stop and at the end, the number of events and a digest of their records
(without wall-clock fields), and the wall seconds; then whether every speed gave the identical
flight. ``--headwind K`` flies them against a headwind (replans).

Tello (``--tello``, under ``flock /tmp/skyway-tello.lock``): the honest limit of the Tello
emulator, which runs over real UDP on its own clock and cannot share the runner's. Test-bed
deliveries (``TELLO_DELIVERIES``) flown by ``skyway fly`` against the emulator at 1x and at
each of ``--tello-speedups`` (``--tello-reps`` times each); a flight matches when it delivers
on the same path with the same stops and its SoC is within 0.01 of the 1x flight. Prints, per
speed, the matches and the link lag (vehicle seconds the emulator runs ahead of the last state
packet the link saw, from the flight log's ``link_lag`` record), then the highest speed at
which every flight matched (``links.tellosim.MAX_SPEEDUP`` is set from it).

Phases (``--phases``): each delivery is planned as ``skyway fly`` plans it (the default
planner, the reserve raised by the runner's margin) and flown by the mission runner on the
in-process simulator. A sampler reads the vehicle's telemetry at every physics tick to split
each stop into its phases: the landing (descent from the fly clearance) and the take-off
(climb back to it).

Flights run on gcs.simtime's virtual-time event loop (deterministic, and as fast as the CPU
allows); ``--wall-clock`` flies on the ordinary loop at ``--speedup`` instead. bench/margin.py
sweeps the reserve margin over a seeded set of deliveries.

Run: ``.venv/bin/python bench/fly.py [--speedups 20,200,max] [--per-bucket 2] [--headwind K]``
(about two minutes: 20x is real time paced); ``flock /tmp/skyway-tello.lock .venv/bin/python
bench/fly.py --tello [--tello-speedups 10,20,30,40,50] [--tello-reps 3]`` (about two minutes);
or ``bench/fly.py --phases [--margin X] [--pass-tolerance M] [--wall-clock]`` (a few seconds):
one row per leg and stop, then the worst gaps.
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(1, str(Path(__file__).resolve().parent))

from margin import select_deliveries  # bench/margin.py

from gcs.cmd_fly import default_planner, vehicle_options
from gcs.runner import MissionResult, MissionRunner, RunnerOptions, planning_profile
from gcs.simflight import SimFlight, simulate
from gcs.simtime import parse_speedup, run_virtual, speedup_label
from links.open import open_vehicle
from links.vehicle import LandedState
from maps.load import load_map
from maps.network import build_network
from planners.energy import DEFAULT_PROFILE, DroneProfile, load_profile
from planners.plan import Plan, Request
from planners.registry import make_planner


@dataclass(slots=True)
class Phases:
    """SoC at each landed-state change, sampled from telemetry as the vehicle flies."""

    rows: list[tuple[float, str, float]] = field(default_factory=list)  # (t, landed, soc)

    def costs(self, kind_from: str, kind_to: str) -> list[float]:
        """SoC spent from entering ``kind_from`` to entering ``kind_to`` (each occurrence)."""
        out, start = [], None
        for _t, kind, soc in self.rows:
            if kind == kind_from:
                start = soc
            elif kind == kind_to and start is not None:
                out.append(start - soc)
                start = None
        return out


async def _sample(vehicle: Any, phases: Phases) -> None:
    last = None
    while True:
        tel = vehicle.telemetry
        if tel is not None and tel.landed != last:
            last = tel.landed
            phases.rows.append((tel.time_s, str(tel.landed), tel.soc))
        await asyncio.sleep(0.05)  # half a sim tick (0.1 s)


async def fly_one(
    graph: Any, profile: DroneProfile, req: Request, plan: Plan, *, speedup: float,
    options: RunnerOptions, virtual: bool = True,
) -> tuple[MissionResult, Phases]:
    """Fly ``plan`` on a fresh ``sim`` vehicle; the result and the phase samples.

    ``virtual``: the loop's clock is vehicle time (run it under ``run_virtual``)."""
    vehicle = open_vehicle("sim", vehicle_options(graph, profile, req.source, soc=req.soc,
                                                  speedup=1.0 if virtual else speedup))
    await vehicle.connect()
    vehicle.payload_kg = req.payload_kg  # type: ignore[attr-defined]
    runner = MissionRunner(vehicle, graph, profile, plan, req, planner=default_planner(),
                           options=options)
    phases = Phases()
    sampler = asyncio.create_task(_sample(vehicle, phases))
    try:
        res = await runner.run()
    finally:
        sampler.cancel()
        await vehicle.close()
    return res, phases


def requests(graph: Any, planner: Any, n: int) -> list[tuple[Request, Plan]]:
    """South-to-north deliveries with one or two stops, the first ``n`` found (deterministic)."""
    nodes = sorted(graph.nodes, key=lambda k: (graph.nodes[k]["y"], k))
    out: list[tuple[Request, Plan]] = []
    for src, dst in zip(nodes[:12], reversed(nodes[-12:]), strict=True):
        for payload in (0.0, 4.0):
            req = Request(src, dst, payload_kg=payload)
            plan = planner.plan(req)
            if isinstance(plan, Plan) and 1 <= len(plan.stops) <= 3:
                out.append((req, plan))
                break
        if len(out) >= n:
            break
    return out


def digest(flight: SimFlight) -> str:
    """A short hash of the flight's event records (wall-clock fields left out)."""
    import hashlib
    import json

    text = json.dumps(flight.records(), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def speedups_table(graph: Any, profile: DroneProfile, args: argparse.Namespace) -> bool:
    """Fly each seeded delivery at each speed; print the table; True if all speeds agreed."""
    speeds = [parse_speedup(t) for t in args.speedups.split(",")]
    reqs = select_deliveries(graph, profile, seed=args.seed, per_bucket=args.per_bucket)
    print(f"drone {profile.name}, planner {default_planner()}, margin {args.margin}, headwind "
          f"{args.headwind}; {len(reqs)} deliveries (bench/margin.py seed {args.seed}); "
          f"speeds {', '.join(speedup_label(k) for k in speeds)}")
    print(f"{'delivery':<34} {'speed':>6} {'ok':>3} {'stops':>5} {'repl':>4} "
          f"{'SoC at stops (arrive/depart)':<44} {'SoC end':>7} {'events':>6} "
          f"{'digest':<12} {'wall s':>7}")
    all_same, walls = True, {k: 0.0 for k in speeds}
    for req in reqs:
        planner = make_planner(default_planner(), graph, planning_profile(
            profile, args.margin, payload_kg=req.payload_kg))
        plan = planner.plan(req)
        if not isinstance(plan, Plan):
            print(f"{req.source}->{req.destination}: infeasible at margin {args.margin}")
            continue
        name = (f"{req.source}->{req.destination} {req.payload_kg:g}kg "
                f"{req.soc:g} ({len(plan.stops)})")[:34]
        seen: list[tuple[Any, str]] = []
        for k in speeds:
            f = simulate(graph, profile, req, plan, speedup=k, drain_factor=args.headwind,
                         options=RunnerOptions(reserve_margin=args.margin))
            walls[k] += f.wall_s
            r = f.result
            socs = " ".join(f"{s.soc_arrive:.3f}/{s.soc_depart:.3f}" for s in r.stops)
            if len(socs) > 44:
                socs = socs[:41] + "..."
            d = digest(f)
            seen.append((f.outcome(), d))
            print(f"{name:<34} {speedup_label(k):>6} {'yes' if r.delivered else 'NO':>3} "
                  f"{len(r.stops):>5} {r.replans:>4} {socs:<44} {r.soc:7.3f} "
                  f"{len(f.events):>6} {d:<12} {f.wall_s:7.2f}")
        same = all(x == seen[0] for x in seen)
        all_same &= same
        if not same:
            print(f"{name:<34} DIFFERENT FLIGHTS at different speeds")
    print("wall seconds in total: " + ", ".join(f"{speedup_label(k)} {w:.1f}"
                                                 for k, w in walls.items()))
    print("identical stops, SoC and events at every speed: " + ("yes" if all_same else "NO"))
    return all_same


TELLO_DELIVERIES = (("A", "H"), ("H", "A"), ("C", "G"))


def tello_flight(src: str, dst: str, speedup: float, host: str) -> dict[str, Any]:
    """``skyway fly`` (in-process) against a fresh Tello emulator on ``host``: the ``--json``
    summary plus the log's ``link_lag`` record."""
    import contextlib
    import io
    import json
    import os
    import tempfile

    from gcs.cli import main as skyway
    from gcs.flightlog import read_log
    from gcs.sim_tello import emulator_pads
    from links.tellosim import TelloEmulator

    city = load_map("testbed")
    mid = next(b.mission_pad for b in city.buildings if b.id == src)
    emu = TelloEmulator(host=host, pads=emulator_pads(city), start_pad=mid, profile="tello-edu",
                        speedup=speedup, state_hz=min(10.0 * speedup, 50.0))
    out = io.StringIO()
    with tempfile.TemporaryDirectory() as data:
        os.environ["SKYWAY_DATA_DIR"] = data
        with emu, contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
            skyway(["fly", "--map", "testbed", "--drone", "tello-edu", "--from", src, "--to", dst,
                    "--vehicle", emu.url, "--speedup", f"{speedup:g}", "--json"])
        summary: dict[str, Any] = json.loads(out.getvalue())
        lag = next((r for r in read_log(Path(summary["flight_log"]))
                    if r["kind"] == "link_lag"), {})
    summary["link_lag"] = lag
    return summary


def tello_limit(args: argparse.Namespace) -> float:
    """The Tello sweep (see the module docstring); returns the highest matching speed."""
    hosts = itertools.count(100)
    speeds = [float(t) for t in args.tello_speedups.split(",")]
    base = {d: tello_flight(*d, 1.0, f"127.0.0.{next(hosts)}") for d in TELLO_DELIVERIES}
    for d, b in base.items():
        print(f"1x {d[0]}->{d[1]}: delivered {b['delivered']}, path {'-'.join(b['path'])}, "
              f"SoC {b['soc']:.2f}, lag max {b['link_lag'].get('max_s', 0):.2f} s")
    print(f"{'speed':>6} {'matched':>8} {'lag mean':>9} {'lag p95':>8} {'lag max':>8}  misses")
    best = 1.0
    for k in speeds:
        matched, total, lags, misses = 0, 0, [], []
        for _ in range(args.tello_reps):
            for d, b in base.items():
                f = tello_flight(*d, k, f"127.0.0.{next(hosts)}")
                total += 1
                same = (f["delivered"] == b["delivered"] and f["path"] == b["path"]
                        and [s["node"] for s in f["stops"]] == [s["node"] for s in b["stops"]]
                        and abs(f["soc"] - b["soc"]) <= 0.01 + 1e-9)
                matched += same
                lags.append(f["link_lag"])
                if not same:
                    misses.append(f"{d[0]}->{d[1]}: {f['outcome']} {'-'.join(f['path'])} "
                                  f"SoC {f['soc']:.2f}")
        mean = sum(x.get("mean_s", 0.0) for x in lags) / max(len(lags), 1)
        p95 = max(x.get("p95_s", 0.0) for x in lags)
        mx = max(x.get("max_s", 0.0) for x in lags)
        print(f"{k:>5g}x {matched:>4}/{total:<3} {mean:8.2f}s {p95:7.2f}s {mx:7.2f}s  "
              f"{'; '.join(misses)}")
        if matched < total:
            break  # speeds are asked in increasing order: the limit is the last full match
        best = k
    print(f"highest speedup at which every Tello flight matched 1x: {best:g}")
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speedups", default="20,200,max",
                    help="comma-separated speeds to compare (numbers or max)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--per-bucket", type=int, default=2)
    ap.add_argument("--headwind", type=float, default=1.0)
    ap.add_argument("--tello", action="store_true",
                    help="measure the Tello emulator's speedup limit instead")
    ap.add_argument("--tello-speedups", default="10,20,30,40,50")
    ap.add_argument("--tello-reps", type=int, default=3)
    ap.add_argument("--phases", action="store_true",
                    help="planned against flown SoC per leg and stop instead")
    ap.add_argument("--speedup", type=float, default=25.0,
                    help="--phases --wall-clock: real time at this speedup")
    ap.add_argument("--margin", type=float, default=RunnerOptions().reserve_margin)
    ap.add_argument("--pass-tolerance", type=float, default=None,
                    help="metres (default: the runner's)")
    ap.add_argument("--deliveries", type=int, default=3)
    ap.add_argument("--wall-clock", action="store_true",
                    help="fly on the ordinary event loop (real time at --speedup)")
    args = ap.parse_args()
    if args.tello:
        tello_limit(args)
        return
    city = load_map("sydney-cbd")
    profile = load_profile(city.drone or DEFAULT_PROFILE)
    graph = build_network(city, width_m=profile.width_m, max_range_m=city.max_range_m)
    if not args.phases:
        sys.exit(0 if speedups_table(graph, profile, args) else 1)
    opts = RunnerOptions(reserve_margin=args.margin)
    if args.pass_tolerance is not None:
        import dataclasses

        opts = dataclasses.replace(opts, pass_tolerance_m=args.pass_tolerance)
    planner = make_planner(default_planner(), graph, planning_profile(profile, args.margin))
    print(f"drone {profile.name}: stop_soc {profile.stop_soc}, reserve {profile.reserve}, "
          f"margin {args.margin}, "
          f"{'speedup ' + str(args.speedup) if args.wall_clock else 'virtual time'}")
    print(f"{'delivery':<24} {'item':<34} {'planned':>8} {'flown':>8} {'flown-plan':>10}")
    worst_stop, worst_leg = 0.0, 0.0
    land: list[float] = []
    lift: list[float] = []
    w0 = time.monotonic()
    for req, plan in requests(graph, planner, args.deliveries):
        flight = fly_one(graph, profile, req, plan, speedup=args.speedup, options=opts,
                         virtual=not args.wall_clock)
        res, phases = asyncio.run(flight) if args.wall_clock else run_virtual(flight)
        name = f"{req.source}->{req.destination}"[:24]
        if not res.delivered or [s.node for s in res.stops] != [s.node for s in plan.stops]:
            print(f"{name:<24} NOT AS PLANNED: {res.outcome} {res.reason} "
                  f"stops {[s.node for s in res.stops]} (plan {[s.node for s in plan.stops]})")
            continue
        land += phases.costs(str(LandedState.LANDING), str(LandedState.ON_GROUND))
        lift += phases.costs(str(LandedState.TAKEOFF), str(LandedState.IN_AIR))
        p_dep, f_dep = req.soc, req.soc
        for k, (ps, fs) in enumerate(zip(plan.stops, res.stops, strict=True)):
            pd, fd = p_dep - ps.soc_arrive, f_dep - fs.soc_arrive
            worst_leg = max(worst_leg, abs(fd - pd))
            print(f"{name:<24} {'leg to ' + ps.node + ' (SoC used)':<34} {pd:8.3f} {fd:8.3f} "
                  f"{fd - pd:+10.3f}")
            for label, pv, fv in (("arrive", ps.soc_arrive, fs.soc_arrive),
                                  ("depart", ps.soc_depart, fs.soc_depart)):
                worst_stop = max(worst_stop, abs(fv - pv))
                print(f"{name:<24} {f'stop {k + 1} {ps.node} soc_{label}':<34} {pv:8.3f} "
                      f"{fv:8.3f} {fv - pv:+10.3f}")
            p_dep, f_dep = ps.soc_depart, fs.soc_depart
        # The last leg: the plan's SoC at the end of the last hop (no landing in the model).
        from planners.energy import flight_soc

        hops = plan.path[plan.path.index(plan.stops[-1].node) if plan.stops else 0:]
        length = sum(float(graph[a][b]["length"]) for a, b in itertools.pairwise(hops))
        pd = flight_soc(profile, length, req.payload_kg)
        fd = f_dep - res.soc
        print(f"{name:<24} {'leg to destination (+ landing)':<34} {pd:8.3f} {fd:8.3f} "
              f"{fd - pd:+10.3f}")
        print(f"{name:<24} {'min SoC flown / reserve':<34} {profile.reserve:8.3f} "
              f"{res.min_soc:8.3f}")

    def mean(v: list[float]) -> float:
        return sum(v) / len(v) if v else float("nan")

    print(f"landing (clearance -> touchdown) SoC: mean {mean(land):.4f} over {len(land)}")
    print(f"take-off (lift-off -> clearance) SoC: mean {mean(lift):.4f} over {len(lift)}")
    print(f"worst |flown - planned| SoC: stops {worst_stop:.3f}, stop-to-stop legs {worst_leg:.3f}")
    print(f"wall seconds: {time.monotonic() - w0:.1f}")


if __name__ == "__main__":
    main()
