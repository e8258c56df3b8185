"""Shared test settings: deterministic hypothesis profile, and the fixtures many files use."""

from __future__ import annotations

import socket
import subprocess
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from hypothesis import settings

settings.register_profile("skyway", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("skyway")

# What the running test did that puts it on the wall clock: an internet socket (a loopback
# link to a simulator, SITL, djitellopy), a child process. Such a test must be marked ``slow``,
# so that ``-m "not slow"`` is the suite without them (checked by _wall_clock_marked).
_wall_clock: list[str] = []
_socket_init = socket.socket.__init__
_popen_init = subprocess.Popen.__init__


def _noting_socket_init(self: socket.socket, family: Any = -1, *args: Any, **kw: Any) -> None:
    _socket_init(self, family, *args, **kw)
    if self.family in (socket.AF_INET, socket.AF_INET6):
        _wall_clock.append("opened an internet socket")


def _noting_popen_init(self: subprocess.Popen[Any], *args: Any, **kw: Any) -> None:
    _wall_clock.append("started a child process")
    _popen_init(self, *args, **kw)


socket.socket.__init__ = _noting_socket_init  # type: ignore[method-assign]
subprocess.Popen.__init__ = _noting_popen_init  # type: ignore[method-assign]


@pytest.fixture(autouse=True)
def _wall_clock_marked(request: pytest.FixtureRequest) -> Iterator[None]:
    """A test that talks over a real socket or to a child process runs on the wall clock: it
    fails unless it is marked ``slow``."""
    _wall_clock.clear()
    yield
    if _wall_clock and request.node.get_closest_marker("slow") is None:
        pytest.fail(f"{request.node.nodeid} {_wall_clock[0]} (wall clock) but is not marked "
                    "slow: add @pytest.mark.slow (or a module-level pytestmark)", pytrace=False)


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
