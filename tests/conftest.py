"""Shared test settings: deterministic hypothesis profile, and the fixtures many files use."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
from hypothesis import settings

settings.register_profile("skyway", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("skyway")


@pytest.fixture(scope="session")
def sydney_net() -> tuple[Any, Any]:
    """The bundled Sydney network and its default drone, built once per test session."""
    from tests.helpers_flights import sydney_network

    return sydney_network()


@pytest.fixture
def sim_time() -> Callable[..., Any]:
    """``gcs.simtime.run_virtual``: run a coroutine on simulated time (the loop's clock is
    vehicle time; ``speedup`` None plays it as fast as the CPU goes)."""
    from gcs.simtime import run_virtual

    return run_virtual


@pytest.fixture(autouse=True)
def _data_dir(tmp_path: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    """Flight logs of every test go to its own temporary directory, never the user's."""
    monkeypatch.setenv("SKYWAY_DATA_DIR", str(tmp_path))
