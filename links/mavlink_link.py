"""The MAVLink client's transport: the socket, the codec and signing, the reader thread.

``SocketLink`` is the socket side (UDP in/out, TCP client with reconnect, TCP server).
``MavTransport`` owns the pymavlink MAVLink 2 codec (with optional signing), runs the reader
thread that sends the GCS heartbeat at 1 Hz, parses what arrives, writes the optional tlog and
hands each message to a handler; coroutines wait for replies through futures that the thread
resolves (``expect`` / ``wait``), so the event loop never blocks.
"""

from __future__ import annotations

import asyncio
import select
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.mavproto import Msg, parse_endpoint, reset_parser, signing_key_from, signing_timestamp
from links.vehicle import LinkError


@dataclass
class _Waiter:
    pred: Callable[[Msg], bool]
    fut: asyncio.Future[Msg]
    loop: asyncio.AbstractEventLoop


class SocketLink:
    """The socket side, run by the reader thread: UDP in/out, TCP client with reconnect."""

    def __init__(self, conn: str) -> None:
        self.kind, self.host, self.port = parse_endpoint(conn)
        self.sock: socket.socket | None = None
        self.listener: socket.socket | None = None
        self.peer: tuple[str, int] | None = None
        self.next_try = 0.0
        if self.kind in ("udpin", "udpout"):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            if self.kind == "udpin":
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind((self.host, self.port))
            else:
                self.peer = (self.host, self.port)
            s.setblocking(False)
            self.sock = s
        elif self.kind == "tcpin":
            ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            ls.bind((self.host, self.port))
            ls.listen(1)
            ls.setblocking(False)
            self.listener = ls

    @property
    def stream(self) -> bool:
        return self.kind in ("tcp", "tcpin")

    def ensure(self) -> bool:
        """Have a usable socket (connecting or accepting a TCP one); False when none yet."""
        if self.sock is not None:
            return True
        now = time.monotonic()
        if self.kind == "tcpin" and self.listener is not None:
            try:
                conn, _ = self.listener.accept()
            except (BlockingIOError, OSError):
                return False
            conn.setblocking(False)
            self.sock = conn
            return True
        if now < self.next_try:
            return False
        self.next_try = now + 0.25
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.settimeout(0.2)
        try:
            s.connect((self.host, self.port))
        except OSError:
            s.close()
            return False
        s.setblocking(False)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock = s
        return True

    def drop(self) -> None:
        """Forget a dead TCP socket; the next ``ensure`` reconnects."""
        if self.stream and self.sock is not None:
            self.sock.close()
            self.sock = None

    def recv(self) -> bytes:
        """Whatever arrived (b"" for nothing); drops a TCP socket that closed."""
        if self.sock is None:
            return b""
        try:
            if self.stream:
                data = self.sock.recv(65536)
                if not data:
                    self.drop()
                return data
            data, addr = self.sock.recvfrom(65535)
            if self.kind == "udpin":
                self.peer = addr
            return data
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            self.drop()
            return b""

    def send(self, buf: bytes) -> None:
        """Send, dropping the packet when there is no peer or socket yet."""
        if self.sock is None:
            return
        try:
            if self.stream:
                self.sock.sendall(buf)
            elif self.peer is not None:
                self.sock.sendto(buf, self.peer)
        except (BlockingIOError, ConnectionRefusedError):
            pass
        except OSError:
            self.drop()

    def fileno(self) -> socket.socket | None:
        return self.sock if self.sock is not None else self.listener

    def close(self) -> None:
        for s in (self.sock, self.listener):
            if s is not None:
                s.close()
        self.sock = self.listener = None


class MavTransport:
    """Codec, signing, reader thread, heartbeat, tlog and reply futures for one connection.

    ``handler`` runs on the reader thread for every parsed message and says whether it is from
    our vehicle (only those resolve reply futures); ``tick`` runs there about every 50 ms
    (link-health bookkeeping of the owner).
    """

    def __init__(
        self, url: str, conn_str: str, *, signing_key: Path | None = None,
        require_signing: bool = False,
    ) -> None:
        self.url = url
        self.conn_str = conn_str
        parse_endpoint(conn_str)  # fail early, naming the URL
        self.mav = mavlink.MAVLink(
            None, srcSystem=255, srcComponent=mavlink.MAV_COMP_ID_MISSIONPLANNER
        )
        self.mav.robust_parsing = True
        if signing_key is not None:
            try:
                key = signing_key_from(Path(signing_key).read_bytes())
            except OSError as exc:
                raise LinkError(url, "signing", f"cannot read key {signing_key}: {exc}") from exc
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = signing_timestamp()
            self.mav.signing.allow_unsigned_callback = lambda _m, _i: not require_signing
        self.stats = {"rx": 0, "bad": 0, "tx": 0}
        self.handler: Callable[[Msg], bool] = lambda _m: True
        self.tick: Callable[[SocketLink], None] = lambda _l: None
        self.link: SocketLink | None = None
        self.thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._waiters: list[_Waiter] = []
        self._tlog: IO[bytes] | None = None

    # --- the reader thread ------------------------------------------------------------------
    def start(self, tlog: Path | None = None) -> None:
        """Open the socket and the tlog and start the reader thread."""
        self.link = SocketLink(self.conn_str)
        if tlog is not None:
            self._tlog = Path(tlog).open("ab")  # noqa: SIM115 - closed in close()
        self._stop.clear()
        self.thread = threading.Thread(target=self._run, name=f"skyway-{self.url}", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        link = self.link
        assert link is not None
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 1.0
                self.send(self.mav.heartbeat_encode(
                    mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                    mavlink.MAV_STATE_ACTIVE,
                ))
            self.tick(link)
            if not link.ensure():
                self._stop.wait(0.05)
                continue
            fd = link.fileno()
            if fd is None:
                self._stop.wait(0.05)
                continue
            try:
                readable, _, _ = select.select([fd], [], [], 0.05)
            except (OSError, ValueError):
                link.drop()
                continue
            if readable:
                self.feed(link.recv(), datagram=not link.stream)

    def feed(self, data: bytes, *, datagram: bool = False) -> int:
        """Parse received bytes and hand each message on; returns how many parsed. A UDP
        ``datagram`` holds whole frames, so a partial frame left by earlier garbage is dropped
        first."""
        if not data:
            return 0
        if datagram:
            reset_parser(self.mav)
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:
            self.stats["bad"] += 1
            return 0
        n = 0
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.stats["bad"] += 1
                continue
            n += 1
            self.stats["rx"] += 1
            if self._tlog is not None:
                self._write_tlog(m.get_msgbuf())
            try:
                ours = self.handler(m)
            except (AttributeError, TypeError, ValueError, KeyError, OverflowError):
                self.stats["bad"] += 1
                continue
            if ours:
                self._resolve(m)
        return n

    def _write_tlog(self, buf: bytes | bytearray) -> None:
        if self._tlog is not None:
            self._tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + bytes(buf))

    def send(self, msg: Msg) -> None:
        """Pack and send one message (any thread)."""
        with self._lock:
            buf = msg.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
            self.stats["tx"] += 1
            if self.link is not None:
                self.link.send(buf)
            if self._tlog is not None:
                self._write_tlog(buf)

    # --- replies ----------------------------------------------------------------------------
    def _resolve(self, m: Msg) -> None:
        if not self._waiters:
            return
        with self._lock:
            hits = [w for w in self._waiters if _safe(w.pred, m)]
            for w in hits:
                self._waiters.remove(w)
        for w in hits:
            w.loop.call_soon_threadsafe(_set_result, w.fut, m)

    def expect(self, pred: Callable[[Msg], bool]) -> asyncio.Future[Msg]:
        """A future for the next message matching ``pred`` (register before sending)."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[Msg] = loop.create_future()
        with self._lock:
            self._waiters.append(_Waiter(pred, fut, loop))
        return fut

    def forget(self, fut: asyncio.Future[Msg]) -> None:
        with self._lock:
            self._waiters = [w for w in self._waiters if w.fut is not fut]

    async def wait(self, fut: asyncio.Future[Msg], timeout: float) -> Msg | None:
        """The message, or None after ``timeout`` seconds."""
        try:
            return await asyncio.wait_for(fut, timeout)
        except TimeoutError:
            self.forget(fut)
            return None

    async def close(self) -> None:
        """Stop the reader thread, close the socket and the tlog."""
        self._stop.set()
        if self.thread is not None:
            await asyncio.to_thread(self.thread.join, 2.0)
            self.thread = None
        if self.link is not None:
            self.link.close()
            self.link = None
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None


def _safe(pred: Callable[[Msg], bool], m: Msg) -> bool:
    try:
        return bool(pred(m))
    except (AttributeError, TypeError, ValueError):
        return False


def _set_result(fut: asyncio.Future[Msg], m: Msg) -> None:
    if not fut.done():
        fut.set_result(m)
