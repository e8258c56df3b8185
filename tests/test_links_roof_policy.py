"""The roof policy chosen from what the vehicle reports, and the climb from the ground priced
(gcs.vehicle_setup: pure functions that ``skyway fly`` and the ground station call)."""

from __future__ import annotations

import dataclasses

import pytest

from gcs.vehicle_setup import choose_roof_landing, climb_soc, ground_start_request, source_offset
from links.vehicle import LandedState, Telemetry
from planners.energy import PROFILES, drain_rate
from planners.plan import Request

GROUND = Telemetry(time_s=0.0, x=0.0, y=0.0, z=0.02, lat=0.0, lon=0.0, alt=584.0,
                   heading_deg=0.0, speed_mps=0.0, soc=1.0, voltage=12.6, armed=False,
                   mode="STABILIZE", landed=LandedState.ON_GROUND, gps_ok=True, ekf_ok=True,
                   heartbeat_age_s=0.1)


def test_a_vehicle_on_the_ground_below_the_roof_hovers() -> None:
    choice = choose_roof_landing(None, GROUND, 20.0)
    assert choice.policy == "hover" and choice.reason is not None
    assert "--roof-landing land" in choice.reason  # names the option that says otherwise


def test_a_vehicle_on_its_roof_lands_and_a_flag_wins() -> None:
    on_roof = dataclasses.replace(GROUND, z=20.0, alt=604.0)
    assert choose_roof_landing(None, on_roof, 20.0).policy == "land"
    assert choose_roof_landing("land", GROUND, 20.0).policy == "land"
    assert choose_roof_landing("hover", on_roof, 20.0).policy == "hover"
    # a ground-level source (no roof to climb to) and no telemetry: the default
    assert choose_roof_landing(None, GROUND, 0.5).policy == "land"
    assert choose_roof_landing(None, None, 20.0).policy == "land"
    # airborne above the ground (armed, in the air): not standing below the roof
    flying = dataclasses.replace(GROUND, armed=True, landed=LandedState.IN_AIR, z=0.5)
    assert choose_roof_landing(None, flying, 20.0).policy == "land"


def test_the_climb_from_the_ground_comes_off_the_request() -> None:
    p = PROFILES["sitl-quad"]
    req = Request(source="a", destination="b", soc=0.9, payload_kg=1.0)
    got = ground_start_request(req, p, 18.0, 2.0)
    spent = climb_soc(p, 20.0, 1.0)
    assert spent == pytest.approx((20.0 / 2.5 + 3.5) * drain_rate(p, 1.0))
    assert got.soc == pytest.approx(0.9 - spent) and got.source == "a"
    assert ground_start_request(dataclasses.replace(req, soc=0.01), p, 80.0, 2.0).soc == 0.0
    assert source_offset(GROUND, (3.0, 4.0)) == pytest.approx(5.0)
    assert source_offset(None, (3.0, 4.0)) == 0.0
