"""Simulated time: the same delivery flown at any speedup is the same flight.

The in-process vehicle and the mission runner share the virtual-time loop's clock
(gcs.simtime): playback speed only decides how long the loop waits between steps. Seeded Sydney
deliveries (with and without a headwind that makes the runner replan) flown at two speedups an
order of magnitude apart and at max must give identical stops, SoC and event sequences.
"""

from __future__ import annotations

import asyncio
import threading
import time
from typing import Any

import pytest

from gcs.runner import Replanned, planning_profile
from gcs.simflight import SimFlight, simulate
from gcs.simtime import THREAD_COST_S, VirtualTimeLoop, parse_speedup, run_virtual
from planners.plan import Plan, Request
from planners.registry import default_planner, make_planner
from tests.helpers_flights import MARGIN, sydney_network, two_stop_request

# (source, destination, payload kg, headwind): seeded picks (random.Random(15) over the
# sorted Sydney nodes) of 0 to 2 planned stops; with the 1.4 headwind the first two replan.
DELIVERIES = [
    ("syd-218", "syd-199", 20.0, 1.4),
    ("syd-185", "syd-119", 10.0, 1.4),
    ("syd-246", "syd-200", 5.0, 1.0),
    ("syd-025", "syd-221", 10.0, 1.0),
]


def _plan(graph: Any, profile: Any, req: Request) -> Plan:
    plan = make_planner(default_planner(), graph,
                        planning_profile(profile, MARGIN, payload_kg=req.payload_kg)).plan(req)
    assert isinstance(plan, Plan), plan
    return plan


def _same(a: SimFlight, b: SimFlight) -> None:
    assert a.outcome() == b.outcome()
    ra, rb = a.records(), b.records()
    assert len(ra) == len(rb)
    for i, (x, y) in enumerate(zip(ra, rb, strict=True)):
        assert x == y, (i, x, y)


@pytest.mark.slow  # the paced flights wait on the wall clock
@pytest.mark.parametrize(("src", "dst", "kg", "headwind"), DELIVERIES)
def test_a_delivery_is_the_same_at_100x_and_max(src: str, dst: str, kg: float,
                                                headwind: float) -> None:
    graph, profile = sydney_network()
    req = Request(src, dst, payload_kg=kg)
    plan = _plan(graph, profile, req)
    fast = simulate(graph, profile, req, plan, speedup=None, drain_factor=headwind)
    paced = simulate(graph, profile, req, plan, speedup=100.0, drain_factor=headwind)
    assert fast.result.delivered, fast.result.reason
    if headwind > 1.0:
        assert any(isinstance(e, Replanned) for e in fast.events)  # the replan is exercised
    _same(fast, paced)


@pytest.mark.slow  # the paced flights wait on the wall clock
def test_a_short_delivery_is_the_same_at_10x_100x_and_max() -> None:
    graph, profile = sydney_network()
    req = Request("syd-065", "syd-107")  # 25 s of flight: 2.5 s of wall time at 10x
    plan = _plan(graph, profile, req)
    flights = [simulate(graph, profile, req, plan, speedup=k) for k in (10.0, 100.0, None)]
    assert flights[0].result.delivered
    _same(flights[0], flights[1])
    _same(flights[0], flights[2])


def test_a_headwind_two_stop_delivery_is_the_same_twice_at_max() -> None:
    graph, profile = sydney_network()
    req, plan = two_stop_request(graph, profile)
    a = simulate(graph, profile, req, plan, drain_factor=1.4)
    b = simulate(graph, profile, req, plan, drain_factor=1.4)
    assert a.result.replans >= 1
    _same(a, b)


def test_time_stands_still_while_a_thread_works_and_the_answer_costs_a_fixed_time(
    sim_time: Any,
) -> None:
    def work() -> float:
        time.sleep(0.05)  # real time: the loop must not move meanwhile
        return 42.0

    async def go() -> tuple[float, float, float, float]:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        ticks: list[float] = []

        async def ticker() -> None:
            while True:
                ticks.append(loop.time())
                await asyncio.sleep(0.01)

        task = asyncio.create_task(ticker())
        await asyncio.sleep(0)
        value = await asyncio.to_thread(work)
        t1 = loop.time()
        task.cancel()
        return t0, t1, value, len(ticks)

    t0, t1, value, ticks = sim_time(go())
    assert value == 42.0
    assert t1 - t0 == pytest.approx(THREAD_COST_S, abs=1e-9)
    # the ticker ran on the virtual clock alone: one tick per 10 ms of loop time, not of wall
    assert abs(ticks - THREAD_COST_S / 0.01) <= 1


def test_a_worker_exception_reaches_the_awaiting_coroutine() -> None:
    def bad() -> None:
        msg = "boom"
        raise ValueError(msg)

    async def go() -> None:
        await asyncio.to_thread(bad)

    with pytest.raises(ValueError, match="boom"):
        run_virtual(go())


def test_max_takes_no_wall_time_for_idle_waits_and_the_speed_changes_mid_run() -> None:
    async def go() -> float:
        loop = asyncio.get_running_loop()
        assert isinstance(loop, VirtualTimeLoop) and loop.speedup == 1000.0
        await asyncio.sleep(1.0)
        # another thread (a ground station) turns the speed to max
        threading.Thread(target=loop.set_speedup, args=(None,)).start()
        while loop.speedup is not None:
            await asyncio.sleep(0.01)
        await asyncio.sleep(3600.0)  # an hour of vehicle time
        return loop.time()

    assert run_virtual(go(), 1000.0) == pytest.approx(3601.0, abs=0.1)


@pytest.mark.parametrize(("text", "value"), [("max", None), ("MAX", None), ("20", 20.0),
                                             ("0.5", 0.5)])
def test_parse_speedup(text: str, value: float | None) -> None:
    assert parse_speedup(text) == value


@pytest.mark.parametrize("text", ["0", "-3", "inf", "nan", "fast", ""])
def test_parse_speedup_refuses(text: str) -> None:
    with pytest.raises(ValueError, match="number > 0 or 'max'"):
        parse_speedup(text)
