"""The Tello SDK 2.0 emulator on its own, spoken to over a raw UDP socket as the SDK describes.

A plain socket on 127.0.0.1 (an ephemeral port) plays the client; the emulator sends its state
stream to a second socket whose port the test gives as ``state_port``.
"""

from __future__ import annotations

import itertools
import re
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

from links.tellosim import TelloEmulator
from maps.load import load_map
from tests.helpers_tello import IDLE_LAND_S

# djitellopy binds UDP 8889/8890 process-wide, and the emulator a fixed loopback port: under
# pytest-xdist every Tello test runs in the one worker of this group.
pytestmark = [pytest.mark.xdist_group("tello"), pytest.mark.slow]

_hosts = itertools.count(40)

STATE = re.compile(
    r"^mid:(-?\d+);x:(-?\d+);y:(-?\d+);z:(-?\d+);mpry:-?\d+,-?\d+,-?\d+;pitch:-?\d+;roll:-?\d+;"
    r"yaw:(-?\d+);vgx:-?\d+;vgy:-?\d+;vgz:-?\d+;templ:\d+;temph:\d+;tof:(\d+);h:(-?\d+);"
    r"bat:(\d+);baro:-?\d+\.\d\d;time:(\d+);agx:-?\d+\.\d\d;agy:-?\d+\.\d\d;agz:-?\d+\.\d\d;\r\n$"
)


class Client:
    """A bare SDK client: one command socket, one state socket."""

    def __init__(self, emu: TelloEmulator, state: socket.socket) -> None:
        self.emu = emu
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.state = state

    def send(self, text: str, timeout: float = 2.0) -> tuple[str | None, float]:
        """Send ``text``; (reply or None, seconds it took)."""
        self.sock.settimeout(timeout)
        t0 = time.monotonic()
        self.sock.sendto(text.encode(), (self.emu.host, self.emu.port))
        try:
            data, addr = self.sock.recvfrom(1024)
        except TimeoutError:
            return None, time.monotonic() - t0
        assert addr == (self.emu.host, self.emu.port)  # replies come from the emulator's port
        return data.decode(), time.monotonic() - t0

    def ok(self, text: str) -> float:
        reply, took = self.send(text)
        assert reply == "ok", (text, reply)
        return took

    def state_line(self) -> str:
        """The next state datagram after this call."""
        self.state.settimeout(1.0)
        deadline = time.monotonic() + 0.15  # skip any packet already queued
        while True:
            data, addr = self.state.recvfrom(2048)
            assert addr[0] == self.emu.host
            if time.monotonic() >= deadline:
                return data.decode("ascii")


@contextmanager
def emulator(**kw: object) -> Iterator[Client]:
    state = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    state.bind(("127.0.0.1", 0))
    kw.setdefault("pads", [(1, 0.0, 0.0, 20.0), (2, 200.0, 0.0, 40.0)])
    kw.setdefault("start_pad", 1)
    emu = TelloEmulator(host=f"127.0.0.{next(_hosts)}", state_port=state.getsockname()[1],
                        **kw)  # type: ignore[arg-type]
    with emu:
        client = Client(emu, state)
        try:
            yield client
        finally:
            client.sock.close()
            state.close()


def fields(line: str) -> dict[str, str]:
    return dict(f.split(":", 1) for f in line.strip().rstrip(";").split(";"))


def test_sdk_mode_first_then_the_state_stream_in_the_exact_format() -> None:
    with emulator(speedup=10.0) as c:
        assert c.send("battery?", timeout=0.3)[0] is None  # outside SDK mode: silence
        c.ok("command")
        line = c.state_line()
        assert STATE.match(line), line
        f = fields(line)
        assert (f["mid"], f["x"], f["y"], f["z"]) == ("-1", "-100", "-100", "-100")  # moff
        assert f["bat"] == "100" and f["h"] == "0" and f["tof"] == "10"
        c.state.settimeout(1.0)
        t0 = time.monotonic()
        n = 0
        while time.monotonic() - t0 < 1.0:
            c.state.recvfrom(2048)
            n += 1
        assert 8 <= n <= 12  # 10 Hz of wall time


def test_read_commands_answer_as_a_tello_edu() -> None:
    with emulator() as c:
        c.ok("command")
        replies = {q: c.send(q)[0] for q in ("battery?", "speed?", "time?", "height?", "sdk?",
                                             "sn?", "wifi?", "tof?")}
        assert replies == {"battery?": "100", "speed?": "100.0", "time?": "0s",
                           "height?": "0dm", "sdk?": "20", "sn?": c.emu.serial, "wifi?": "90",
                           "tof?": "100mm"}
        assert c.send("flyaway")[0] == "unknown command: flyaway"


def test_out_of_range_and_moves_before_takeoff_are_refused() -> None:
    with emulator() as c:
        c.ok("command")
        cases = {
            "forward 50": "error Motor Stop", "cw 90": "error Motor Stop",
            "land": "error Motor Stop", "forward 19": "out of range",
            "back 501": "out of range", "cw 0": "out of range", "ccw 361": "out of range",
            "go 10 -10 20 50": "out of range", "go 501 0 0 50": "out of range",
            "go 100 0 0 9": "out of range", "speed 101": "out of range",
            "mdirection 3": "out of range", "forward 2.5": "error",
        }
        assert {cmd: c.send(cmd)[0] for cmd in cases} == cases
        assert c.emu.executed_moves() == []
        assert [r.in_range for r in c.emu.log if r.text in cases] == [
            r == "error Motor Stop" for r in cases.values()]


def test_moves_reply_when_done_at_the_commanded_speed() -> None:
    with emulator(speedup=10.0) as c:
        c.ok("command")
        took = c.ok("takeoff")
        assert took >= 1.6 / 10 * 0.9  # 80 cm at 50 cm/s
        assert fields(c.state_line())["h"] == "80"
        c.ok("speed 50")
        slow = c.ok("forward 100")  # 2 s of emulator time
        c.ok("speed 100")
        fast = c.ok("back 100")  # 1 s
        assert 0.19 <= slow <= 0.4 and 0.09 <= fast <= 0.25 and slow > 1.5 * fast
        c.ok("cw 90")
        assert fields(c.state_line())["yaw"] == "90"
        # busy: a second move during a move is refused at once; reads still answer
        c.sock.sendto(b"forward 300", (c.emu.host, c.emu.port))
        time.sleep(0.05)
        assert c.send("forward 20")[0] == "error Not Joystick"
        assert c.send("battery?")[0] is not None
        c.sock.settimeout(2.0)
        assert c.sock.recvfrom(64)[0] == b"ok"  # the forward 300, when it ends
        assert c.emu.position[0] == pytest.approx(300.0, abs=0.5)


def test_mission_pads_go_mid_and_jump() -> None:
    with emulator(speedup=20.0) as c:
        c.ok("command")
        c.ok("mon")
        f = fields(c.state_line())
        assert (f["mid"], f["x"], f["y"], f["z"]) == ("1", "0", "0", "0")  # on pad 1
        c.ok("takeoff")
        assert c.send("go 30 0 100 50 m2")[0] == "error No valid marker"  # pad 2 not in view
        c.ok("go 30 10 100 50 m1")
        f = fields(c.state_line())
        assert (f["mid"], f["x"], f["y"], f["z"]) == ("1", "30", "10", "100")
        c.ok("jump 200 0 60 50 90 m1 m2")
        f = fields(c.state_line())
        assert (f["mid"], f["x"], f["y"], f["z"], f["yaw"]) == ("2", "0", "0", "40", "90")
        c.ok("moff")
        assert fields(c.state_line())["mid"] == "-1"
        c.ok("land")
        assert c.emu.position == pytest.approx((200.0, 0.0, 40.0), abs=0.5)  # on pad 2's roof


def test_battery_drains_per_profile_and_emergency_stops_the_motors() -> None:
    with emulator(speedup=10.0, profile="tello-demo") as c:
        c.ok("command")
        c.ok("takeoff")  # 1.6 s at 20 %/s
        bat = int(c.send("battery?")[0] or -1)
        assert 60 <= bat <= 68
        c.ok("emergency")
        assert c.emu.events == ["emergency"] and not c.emu.flying
        assert c.send("forward 50")[0] == "error Motor Stop"
        assert int(c.send("battery?")[0] or -1) == round(c.emu.soc * 100)


def test_fault_hooks_drop_delay_and_replace_replies() -> None:
    with emulator(speedup=20.0) as c:
        c.ok("command")
        c.emu.drop_next_reply("takeoff")
        assert c.send("takeoff", timeout=0.5)[0] is None
        assert c.emu.flying  # it ran; only the reply was lost
        c.emu.delay_next_reply("up", 0.4)
        reply, took = c.send("up 20")
        assert reply == "ok" and took >= 0.4
        c.emu.reply_next("down", "error")
        assert c.send("down 20")[0] == "error"
        c.emu.ignore_next("cw")
        assert c.send("cw 90", timeout=0.3)[0] is None
        assert c.emu.executed_moves() == ["takeoff", "up 20"]


def test_idle_auto_land_after_15_s_without_a_command() -> None:
    # Waits go by the emulator's own clock, so that a loaded machine cannot stretch them.
    with emulator(speedup=10.0) as c:
        emu = c.emu

        def until_sim(t: float) -> None:
            end = time.monotonic() + 30.0
            while emu.sim_s < t:
                assert time.monotonic() < end
                time.sleep(0.002)

        c.ok("command")
        c.ok("takeoff")
        until_sim(emu.sim_s + 8.0)
        assert emu.flying
        c.ok("keepalive")  # resets the timer
        kept = next(r.sim_s for r in reversed(emu.log) if r.text == "keepalive")
        until_sim(kept + 12.0)
        assert emu.flying and emu.events == []
        end = time.monotonic() + 30.0
        while emu.flying:
            assert time.monotonic() < end
            time.sleep(0.002)
        landed = emu.sim_s
        assert emu.events == ["auto-land (idle)"]
        # 15 s after the last command it starts down from 80 cm at 50 cm/s
        assert 15.0 + 1.6 - 0.2 <= landed - kept <= 15.0 + 1.6 + 0.5


def test_cli_refuses_a_speedup_above_the_limit_in_one_line() -> None:
    from links.tellosim import MAX_SPEEDUP

    # timeout: a hang guard only (a loaded machine took over 30 s to start Python and exit)
    proc = subprocess.run(
        [sys.executable, "-m", "gcs", "sim", "tello", "--host", "127.0.0.39", "--speedup",
         f"{MAX_SPEEDUP + 1:g}"], capture_output=True, text=True, timeout=100,
    )
    assert proc.returncode == 2 and proc.stdout == ""
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and f"{MAX_SPEEDUP:g}x" in err[0] and "--speedup" in err[0]


def test_cli_prints_the_url_first_and_serves() -> None:
    host = f"127.0.0.{next(_hosts)}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs", "sim", "tello", "--host", host, "--port", "18999",
         "--speedup", "10"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == f"tello:{host}:18999"
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.settimeout(2.0)
        sock.sendto(b"command", (host, 18999))
        assert sock.recvfrom(64)[0] == b"ok"
        sock.sendto(b"mon", (host, 18999))
        assert sock.recvfrom(64)[0] == b"ok"
        sock.close()
    finally:
        proc.terminate()
        proc.wait(timeout=5)


def test_skyway_fly_delivers_against_the_emulator_by_its_mission_pads(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``skyway fly --vehicle <URL> --map testbed`` with nothing else set up (issue 5)."""
    import json

    from gcs.cli import main as cli_main
    from gcs.sim_tello import emulator_pads

    pads = emulator_pads(load_map("testbed"))
    emu = TelloEmulator(host=f"127.0.0.{next(_hosts)}", pads=pads, start_pad=1, speedup=20.0,
                        idle_land_s=IDLE_LAND_S)
    # In this process, not a subprocess: djitellopy binds 0.0.0.0:8889 once per process, and
    # the other Tello tests in this run may hold it already.
    with emu:
        code = cli_main(["fly", "--vehicle", emu.url, "--map", "testbed", "--from", "A",
                         "--to", "H", "--speedup", "20", "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    out = json.loads(captured.out.strip().splitlines()[-1])
    assert out["delivered"] is True and out["path"][0] == "A" and out["path"][-1] == "H"
    got = [r.text for r in emu.log if not r.text.endswith("?")]
    assert got[:3] == ["command", "mon", "mdirection 0"] and got[-1] == "land"
    assert got[-2].startswith("go 0 0 ") and got[-2].endswith(" m8")  # re-centred over H
    h = next(p for p in pads if p[0] == 8)
    assert emu.position == pytest.approx(h[1:], abs=2.0) and not emu.flying
    assert all(r.in_range for r in emu.log)


def test_cli_bad_start_pad_exits_2_with_one_line() -> None:
    proc = subprocess.run([sys.executable, "-m", "gcs", "sim", "tello", "--start-pad", "9"],
                          capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "skyway: error: --start-pad 9: the map's mission pads are 1, 2, 3, 4, 5, 6, 7, 8"]
