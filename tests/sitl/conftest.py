"""ArduCopter SITL for the ``sitl`` tests: where it is, and fixtures that start and stop it.

SITL comes from ``$SKYWAY_SITL_DIR``, else ``../shared/sitl`` beside the repository (where CI
keeps it); without either every test here is skipped, saying so. ``sitl_factory`` starts
instances on free instance numbers (3 and up: 0..2 stay free for people), one at a time across
pytest-xdist workers (a lock file), and kills them at teardown. Each start wipes the EEPROM.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SPEEDUP = 10.0  # short flights; one instance still takes well under a core at this rate
FIRST_INSTANCE = 3
LAST_INSTANCE = 14
# ArduPilot's CMAC test field, where SITL starts by default.
CMAC = (-35.363261, 149.165230, 584.0)


def sitl_dir() -> Path | None:
    """The directory holding ``start.sh`` and ``arducopter``, or None."""
    env = os.environ.get("SKYWAY_SITL_DIR")
    for d in ([Path(env)] if env else []) + [ROOT.parent / "shared" / "sitl"]:
        if (d / "start.sh").is_file() and (d / "arducopter").is_file():
            return d
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark every test here ``sitl`` and ``slow`` (SITL runs on the wall clock); skip them all
    when there is no SITL."""
    here = Path(__file__).parent
    have = sitl_dir()
    skip = pytest.mark.skip(reason="no ArduCopter SITL: set $SKYWAY_SITL_DIR or put it in "
                            f"{ROOT.parent / 'shared' / 'sitl'}")
    for item in items:
        if here in Path(str(item.fspath)).parents:
            item.add_marker(pytest.mark.sitl)
            item.add_marker(pytest.mark.slow)
            if have is None:
                item.add_marker(skip)


def _port_taken(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


@dataclass
class Sitl:
    """One running SITL instance."""

    pid: int
    instance: int
    home: tuple[float, float, float]
    speedup: float
    run_dir: Path

    @property
    def port(self) -> int:
        """The main MAVLink port (SITL boots when a client connects here)."""
        return 5760 + 10 * self.instance

    @property
    def url(self) -> str:
        """pymavlink connection string of the main port."""
        return f"tcp:127.0.0.1:{self.port}"

    @property
    def watch_url(self) -> str:
        """A second MAVLink port (a watcher beside the ground station)."""
        return f"tcp:127.0.0.1:{self.port + 2}"

    def stop(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.pid, signal.SIGTERM)
        for _ in range(50):
            try:
                os.kill(self.pid, 0)
            except ProcessLookupError:
                return
            time.sleep(0.1)
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.pid, signal.SIGKILL)


@dataclass
class SitlFactory:
    """Start SITL instances; every one is stopped at teardown."""

    root: Path
    started: list[Sitl] = field(default_factory=list)

    def __call__(
        self, *, speedup: float = SPEEDUP, home: tuple[float, float, float] | None = None,
        heading: float = 0.0, params: dict[str, float] | None = None,
    ) -> Sitl:
        """A fresh SITL at ``home`` (lat, lon, AMSL; default CMAC) with extra ``params``."""
        home = home or CMAC
        run_dir = Path(tempfile.mkdtemp(prefix="skyway-sitl-"))
        cmd = [str(self.root / "start.sh"), "--home",
               f"{home[0]:.9f},{home[1]:.9f},{home[2]:g},{heading:g}", "--speedup",
               f"{speedup:g}", "--run-dir", str(run_dir)]
        if params:
            pfile = run_dir / "extra.parm"
            pfile.write_text("".join(f"{k} {v:g}\n" for k, v in params.items()))
            cmd += ["--params", str(pfile)]
        lock = Path(tempfile.gettempdir()) / "skyway-sitl-instances.lock"
        with lock.open("w") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)  # pick and start one at a time across workers
            for inst in range(FIRST_INSTANCE, LAST_INSTANCE + 1):
                if any(s.instance == inst for s in self.started) or _port_taken(
                        5760 + 10 * inst):
                    continue
                out = subprocess.run([*cmd, "-I", str(inst)], capture_output=True, text=True,
                                     timeout=60, check=False)
                if out.returncode == 0 and out.stdout.strip().isdigit():
                    sitl = Sitl(int(out.stdout.strip()), inst, home, speedup, run_dir)
                    self.started.append(sitl)
                    return sitl
                if "is taken" not in out.stderr:
                    pytest.fail(f"start.sh -I {inst} failed: {out.stderr.strip()}")
        pytest.fail(f"no free SITL instance in {FIRST_INSTANCE}..{LAST_INSTANCE}")

    def stop_all(self) -> None:
        for s in self.started:
            s.stop()
        self.started.clear()


def _factory() -> Iterator[SitlFactory]:
    root = sitl_dir()
    if root is None:
        pytest.skip("no ArduCopter SITL")
    factory = SitlFactory(root)
    try:
        yield factory
    finally:
        factory.stop_all()


@pytest.fixture
def sitl_factory() -> Iterator[SitlFactory]:
    """Start SITL instances for one test (stopped after it)."""
    yield from _factory()


@pytest.fixture(scope="module")
def sitl_module_factory() -> Iterator[SitlFactory]:
    """Start SITL instances shared by the tests of one module (stopped after it)."""
    yield from _factory()


@pytest.fixture(autouse=True)
def _data_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Flight logs of these tests go to the test's directory."""
    monkeypatch.setenv("SKYWAY_DATA_DIR", str(tmp_path))
