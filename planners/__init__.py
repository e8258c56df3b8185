"""Delivery planning over a skyway network: energy model, back-ends and an independent checker."""

from planners.energy import (
    DEFAULT_PROFILE,
    PROFILES,
    DroneProfile,
    ProfileError,
    charge_time,
    flight_soc,
    flight_time,
    load_profile,
)
from planners.plan import Infeasible, Plan, PlanResult, Request, RequestError, Stop
from planners.registry import Backend, Planner, Prepares, backends, default_planner, make_planner
from planners.verify import Violation, verify

__all__ = [
    "DEFAULT_PROFILE",
    "PROFILES",
    "Backend",
    "DroneProfile",
    "Infeasible",
    "Plan",
    "PlanResult",
    "Planner",
    "Prepares",
    "ProfileError",
    "Request",
    "RequestError",
    "Stop",
    "Violation",
    "backends",
    "charge_time",
    "default_planner",
    "flight_soc",
    "flight_time",
    "load_profile",
    "make_planner",
    "verify",
]
