"""``skyway fly``: a delivery end to end (``logs`` and ``export`` are gcs.cmd_logs, gcs.cmd_export).

``fly`` plans a delivery, connects to the vehicle, flies it with the mission runner
(gcs/runner.py) under a live progress display on stderr, and writes a flight log
(gcs/flightlog.py). Exit codes: 0 delivered, 4 not delivered (aborted, diverted and landed,
link lost), 2 bad input, 3 infeasible. Ctrl-C during a flight asks the runner to abort (land
at the nearest rooftop reachable with reserve); a second Ctrl-C stops the program.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gcs.cliutil import EXIT_ABORTED, EXIT_OK, positive_number, speedup_value
from gcs.delivery_cli import (
    add_delivery_options,
    delivery_network,
    plan_delivery,
    report_infeasible,
)
from gcs.vehicle_setup import (
    AT_SOURCE_M,
    choose_roof_landing,
    ground_start_request,
    source_offset,
)
from planners.registry import default_planner  # noqa: F401  (bench scripts import it from here)

if TYPE_CHECKING:
    from gcs.flightlog import FlightLog
    from gcs.runner import Event, MissionResult, MissionRunner
    from links.vehicle import StatusText
    from planners.energy import DroneProfile
    from planners.plan import Plan, Request

STATUSTEXT_SHOWN = 4  # print autopilot messages up to MAV_SEVERITY_WARNING (all are logged)

SIM_PAD_RADIUS_M = 2.0  # the simulators' pad disc where the map sets none (docs/maps.md)


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add ``fly``."""
    p = sub.add_parser("fly", parents=[common], help="plan a delivery and fly it, with a log")
    add_delivery_options(p)
    p.add_argument("--vehicle", default="sim", metavar="URL",
                   help="sim (default; sim:resets and sim:drains have the battery of "
                        "ArduPilot SITL and of a real Tello), mavlink:<connection string> or "
                        "tello:<ip>")
    p.add_argument("--speedup", type=speedup_value, default=None, metavar="K|max",
                   help="sim vehicle: play the flight at K times real time, or max (the "
                        "default: as fast as the CPU goes); the flight is the same at any "
                        "speed, on one simulated clock. Simulators over sockets (mavlink:, "
                        "tello:): K times real time (default 1)")
    p.add_argument("--roof-landing", choices=("land", "hover"), default=None,
                   help="land on the roof or hover at roof height (stops then wait the planned "
                        "charge time, the battery estimate reset along the charging curve; it "
                        "lands after delivery). Default: hover when the vehicle stands on the "
                        "ground below the source roof (ArduPilot SITL), else land")
    p.add_argument("--ground-amsl", type=float, default=None, metavar="M",
                   help="MAVLink: the ground under the map, metres AMSL (default: the "
                        "vehicle's home altitude)")
    p.add_argument("--link-timeout", type=positive_number, default=10.0, metavar="S",
                   help="seconds to wait for a lost link before leaving it to the vehicle")
    p.add_argument("--connect-timeout", type=positive_number, default=90.0, metavar="S",
                   help="seconds to wait for the vehicle to connect and be ready to arm "
                        "(default 90: an ArduPilot cold boot waits for its GPS and EKF)")
    p.add_argument("--headwind", type=positive_number, default=1.0, metavar="K",
                   help="sim vehicle only: drain K times the energy model (a headwind)")
    p.set_defaults(func=_cmd_fly)



def vehicle_options(
    graph: Any, profile: DroneProfile, source: str, *, soc: float = 1.0, speedup: float = 1.0,
    tlog: Path | None = None, heartbeat_timeout_s: float = 3.0, ground_amsl: float | None = None,
) -> Any:
    """``VehicleOptions`` for ``graph``: every rooftop a pad, origin, start on the source roof."""
    from links import Origin, PadSpec, VehicleOptions
    from maps.model import Pad

    pads = []
    radius = float(graph.graph.get("pad_radius_m", SIM_PAD_RADIUS_M))  # the map's, docs/maps.md
    for node, a in graph.nodes(data=True):
        pad: Pad = a.get("pad") or Pad()
        pads.append(PadSpec(x=float(a["x"]), y=float(a["y"]), z=float(a["z"]), radius_m=radius,
                            charge_per_s=pad.charge_per_s, charger=pad.charger, name=str(node)))
    lon, lat = graph.graph.get("origin", (151.2093, -33.8688))
    s = graph.nodes[source]
    return VehicleOptions(
        origin=Origin(float(lat), float(lon), 0.0), profile=profile, pads=tuple(pads),
        start=(float(s["x"]), float(s["y"]), float(s["z"])), soc=soc, speedup=speedup,
        tlog=tlog, heartbeat_timeout_s=heartbeat_timeout_s, ground_amsl=ground_amsl,
    )


# ------------------------------------------------------------------------------------- fly


def _cmd_fly(args: argparse.Namespace) -> int:
    import asyncio

    from gcs.flightlog import FlightLog
    from planners.plan import Plan

    _city, graph, profile = delivery_network(args)
    name, request, result = plan_delivery(args, graph, profile)
    if not isinstance(result, Plan):
        return report_infeasible(args, result)
    from gcs.flightlog import flights_dir, new_flight_id
    from links import open_vehicle

    simulated = _in_process(args.vehicle)
    if args.speedup is None:
        args.speedup = math.inf if simulated else 1.0
    elif math.isinf(args.speedup) and not simulated:
        from gcs.cliutil import UsageError

        msg = (f"--speedup max needs the in-process vehicle (--vehicle sim); {args.vehicle} "
               "runs in real time: give a number")
        raise UsageError(msg)
    if args.vehicle.startswith("tello:"):
        from links.tellosim import MAX_SPEEDUP

        if args.speedup > MAX_SPEEDUP:
            from gcs.cliutil import UsageError

            msg = (f"--speedup {args.speedup:g}: a flight on the Tello emulator matches the 1x "
                   f"flight only up to {MAX_SPEEDUP:g}x")
            raise UsageError(msg)
    log_path = flights_dir() / f"{new_flight_id(request.source, request.destination)}.jsonl"
    tlog = log_path.with_suffix(".tlog") if args.vehicle.startswith("mavlink:") else None
    # The in-process vehicle runs on the loop's clock, which is vehicle time (gcs.simtime):
    # speedup 1 of the loop, the loop paced at --speedup.
    opts = vehicle_options(graph, profile, request.source, soc=request.soc,
                           speedup=1.0 if simulated else args.speedup, tlog=tlog,
                           ground_amsl=args.ground_amsl)
    vehicle = open_vehicle(args.vehicle, opts)  # a bad URL fails here, before any log exists
    log = FlightLog(log_path)
    coro = _fly_async(args, vehicle, graph, profile, name, request, result, log, opts)
    try:
        if simulated:
            from gcs.simtime import run_virtual

            res = run_virtual(coro, None if math.isinf(args.speedup) else args.speedup)
        else:
            res = asyncio.run(coro)
    except _Infeasible as exc:
        log.write({"kind": "aborted", "reason": str(exc), "cause": "plan"})
        return report_infeasible(args, exc.result)
    finally:
        log.close()
    if args.json:
        import json

        print(json.dumps(summary_json(res, log.path)))
    if res.delivered:
        if not args.json:
            print(f"delivered at {res.node}: {len(res.stops)} stop(s), SoC {res.soc:.0%}, "
                  f"flight log {log.path}")
        return EXIT_OK
    print(f"skyway: not delivered ({res.outcome}): {res.reason}; flight log {log.path}",
          file=sys.stderr)
    return EXIT_ABORTED


def _in_process(url: str) -> bool:
    """``sim``, ``sim:resets``, ``sim:drains``: the in-process vehicle, on simulated time."""
    return url == "sim" or url.startswith("sim:")


def summary_json(res: MissionResult, log_path: Path) -> dict[str, Any]:
    """The ``skyway fly --json`` summary object (docs/flightlog.md), plus the outcome."""
    return {
        "delivered": res.delivered, "path": list(res.path),
        "stops": [s.to_json() for s in res.stops], "flight_log": str(log_path),
        "events": res.events, "outcome": res.outcome, "reason": res.reason,
        "replans": res.replans, "soc": round(res.soc, 4), "min_soc": round(res.min_soc, 4),
        "planner": res.plan.planner,
    }


async def _fly_async(
    args: argparse.Namespace, vehicle: Any, graph: Any, profile: DroneProfile, planner: str,
    request: Request, plan: Plan, log: FlightLog, opts: Any,
) -> MissionResult:
    import asyncio
    import contextlib
    import signal

    from gcs.runner import MissionError, MissionRunner, runner_options
    from planners.plan import Plan

    if vehicle.mission_pads is not None:  # Tello EDU: re-centre by the map's mission pads
        vehicle.mission_pads.set_mission_pads({
            int(a["mission_pad"]): (float(a["x"]), float(a["y"]), float(a["z"]))
            for _, a in graph.nodes(data=True) if a.get("mission_pad")
        })
    log.write({"kind": "start", "source": request.source, "destination": request.destination,
               "vehicle": args.vehicle, "map": args.map, "drone": profile.name,
               "planner": planner, "request": _request_json(request), "plan": plan.to_json(),
               "speedup": "max" if math.isinf(args.speedup) else args.speedup,
               "tlog": str(opts.tlog) if opts.tlog else None})
    display = _Display(plan, quiet=args.json)

    def said(text: StatusText) -> None:
        log.write({"kind": "statustext", "t": text.time_s, "severity": text.severity,
                   "text": text.text})
        if text.severity <= STATUSTEXT_SHOWN:
            display.autopilot(text.text)

    vehicle.subscribe_status(said)
    options = runner_options(graph, clearance_m=args.fly_clearance,
                             link_timeout_s=args.link_timeout, reserve_margin=args.reserve_margin)
    await vehicle.connect(timeout_s=args.connect_timeout)
    try:
        src = graph.nodes[request.source]
        if args.vehicle.startswith("mavlink:"):
            away = source_offset(vehicle.telemetry, (float(src["x"]), float(src["y"])))
            if away > AT_SOURCE_M:
                from gcs.cliutil import UsageError

                msg = (f"--vehicle: {args.vehicle} stands {away:.0f} m from the source "
                       f"{request.source}; fly from where it stands or move it there")
                raise UsageError(msg)
        roof = choose_roof_landing(args.roof_landing, vehicle.telemetry, float(src["z"]))
        if roof.reason is not None:
            display.note(f"roof policy {roof.policy}: {roof.reason}")
            log.write({"kind": "roof_policy", "policy": roof.policy, "reason": roof.reason})
            # it climbs from the ground first: plan with what the climb leaves
            request = ground_start_request(request, profile, float(src["z"]), options.clearance_m)
            again = _replan(args, graph, profile, planner, request)
            if not isinstance(again, Plan):
                raise _Infeasible(again)
            plan = again
            log.write({"kind": "replanned_for_ground_start", "soc": request.soc,
                       "plan": plan.to_json()})
        if vehicle.sim is not None:
            vehicle.sim.payload_kg = request.payload_kg
        if args.headwind != 1.0 and vehicle.sim is not None:
            vehicle.sim.drain_factor = args.headwind
        runner = MissionRunner(
            vehicle, graph, profile, plan, request, planner=planner,
            options=dataclasses.replace(options, roof_landing=roof.policy),
        )
        runner.subscribe(log_writer(log))
        lag = None
        if not _in_process(args.vehicle):  # over a socket: how far behind the vehicle
            from gcs.simtime import LinkLag

            lag = LinkLag(args.speedup)
            runner.subscribe(lambda _ev: lag.sample(
                vehicle.telemetry.lag_s if vehicle.telemetry else math.inf))
        runner.subscribe(display.on_event)
        loop = asyncio.get_running_loop()
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(signal.SIGINT, _on_sigint(runner, loop))
        try:
            with display:
                res = await runner.run()
        except MissionError as exc:
            from gcs.cliutil import UsageError

            log.write({"kind": "aborted", "reason": str(exc), "cause": "plan"})
            raise UsageError(str(exc)) from None
        finally:
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.remove_signal_handler(signal.SIGINT)
        if lag is not None:
            log.write(lag.to_json())
        log.write({"kind": "summary", **summary_json(res, log.path)})
        return res
    finally:
        await vehicle.close()


class _Infeasible(Exception):
    """No plan once the vehicle's set-up is known (the climb from the ground costs too much)."""

    def __init__(self, result: Any) -> None:
        self.result = result
        super().__init__(str(getattr(result, "reason", result)))


def _replan(args: argparse.Namespace, graph: Any, profile: DroneProfile, name: str,
            request: Request) -> Any:
    from gcs.runner import planning_profile
    from planners.registry import make_planner

    return make_planner(name, graph, planning_profile(
        profile, args.reserve_margin, payload_kg=request.payload_kg)).plan(request)


def _on_sigint(runner: MissionRunner, loop: Any) -> Any:
    hits = {"n": 0}

    def handler() -> None:
        hits["n"] += 1
        if hits["n"] == 1:
            print("skyway: abort requested: landing at the nearest rooftop "
                  "(Ctrl-C again to quit)", file=sys.stderr)
            runner.abort()
        else:
            raise KeyboardInterrupt

    return handler


def _request_json(r: Request) -> dict[str, Any]:
    return {"source": r.source, "destination": r.destination, "payload_kg": r.payload_kg,
            "soc": r.soc, "depart_s": r.depart_s, "deadline_s": r.deadline_s}


def log_writer(log: FlightLog, *, progress_every_s: float = 1.0) -> Any:
    """A runner subscriber writing every event to ``log``; progress at most every second of
    mission time (so that the log is the same at any speedup)."""
    from gcs.runner import Charging, Progress

    last: dict[str, float] = {}

    def write(ev: Event) -> None:
        if isinstance(ev, Progress | Charging):
            if ev.t - last.get(ev.kind, -1e9) < progress_every_s:
                return
            last[ev.kind] = ev.t
        log.write(ev.to_json())

    return write


class _Display:
    """The live progress display on stderr: leg, distance left, SoC, stops ahead, ETA."""

    def __init__(self, plan: Plan, *, quiet: bool) -> None:
        from rich.console import Console

        self.console = Console(stderr=True)
        self.quiet = quiet
        self.live: Any = None
        self.plan = plan
        self.line = "taking off"
        self.legs = len(plan.path) - 1

    def __enter__(self) -> _Display:
        if not self.quiet and self.console.is_terminal:
            from rich.live import Live

            self.live = Live(self.line, console=self.console, refresh_per_second=8,
                             transient=False)
            self.live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.live is not None:
            self.live.__exit__(None, None, None)

    def _say(self, text: str) -> None:
        if self.quiet:
            return
        if self.live is not None:
            self.live.console.print(text, highlight=False)
        else:
            self.console.print(text, highlight=False)

    def autopilot(self, text: str) -> None:
        """An autopilot's STATUSTEXT (with --json only in the flight log)."""
        if self.quiet:
            return
        con = self.live.console if self.live is not None else self.console
        con.print(f"autopilot: {text}", highlight=False, markup=False)

    def note(self, text: str) -> None:
        """A line about the flight's set-up."""
        self._say(f"skyway: {text}")

    def on_event(self, ev: Event) -> None:
        from gcs import runner as r

        if isinstance(ev, r.Progress):
            ahead = ", ".join(ev.stops_ahead) or "none"
            self.line = (f"{ev.frm} -> {ev.to}  {ev.distance_left_m:7.0f} m left  "
                         f"SoC {ev.soc:5.1%} (plan {ev.planned_soc:5.1%})  stops ahead: {ahead}  "
                         f"ETA {ev.eta_s:7.0f} s")
            if self.live is not None:
                self.live.update(self.line)
            return
        if isinstance(ev, r.Charging):
            what = ("waiting out the planned charge (this vehicle cannot charge)"
                    if ev.simulated else "charging")
            self.line = (f"{what} at {ev.node}: SoC {ev.soc:5.1%} -> {ev.target:5.1%}, "
                         f"done at {ev.eta_s:.0f} s")
            if self.live is not None:
                self.live.update(self.line)
            return
        if isinstance(ev, r.LegStarted):
            self._say(f"[{ev.t:7.0f} s] leg {ev.leg + 1}/{ev.legs}: {ev.frm} -> {ev.to} "
                      f"({ev.length_m:.0f} m), SoC {ev.soc:.1%}")
        elif isinstance(ev, r.StopReached):
            self._say(f"[{ev.t:7.0f} s] landed at {ev.node}: SoC {ev.soc:.1%} "
                      f"(plan {ev.planned_soc:.1%}), {ev.offset_m:.1f} m off the pad point")
        elif isinstance(ev, r.Replanned):
            self._say(f"[{ev.t:7.0f} s] replanned at {ev.at} ({ev.why}): "
                      f"{' -> '.join(ev.plan['path'])}" + ("  [divert]" if ev.divert else ""))
        elif isinstance(ev, r.Deviation):
            self._say(f"[{ev.t:7.0f} s] deviation at {ev.node}: {ev.reason}")
        elif isinstance(ev, r.LinkLostEvent):
            self._say(f"[{ev.t:7.0f} s] LINK LOST (heartbeat {ev.heartbeat_age_s:.1f} s old)")
        elif isinstance(ev, r.LinkRestored):
            self._say(f"[{ev.t:7.0f} s] link restored after {ev.outage_s:.1f} s")
        elif isinstance(ev, r.Delivered):
            self._say(f"[{ev.t:7.0f} s] DELIVERED at {ev.node}, SoC {ev.soc:.1%}")
        elif isinstance(ev, r.Aborted):
            self._say(f"[{ev.t:7.0f} s] ABORTED ({ev.cause}): {ev.reason}")
