"""The loopback MAVLink simulator's transport: its UDP or TCP endpoint, the ground stations it
talks to (each with its own codec, sequence numbers and signing state), receiving and sending.

It knows frames, not flight: ``poll`` returns the decoded messages and their peer, and the
simulator (``links.mavsim``) decides what they mean.
"""

from __future__ import annotations

import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.mavproto import parse_endpoint, reset_parser, signing_timestamp

Msg = Any  # a pymavlink MAVLink_message (untyped library)


@dataclass
class Peer:
    """A ground station we talk to: its address or socket and its own codec state."""

    key: Any
    mav: mavlink.MAVLink
    sock: socket.socket | None = None
    last_rx: float = field(default_factory=time.monotonic)


def _radio_status_only(mav: Any, msg_id: int) -> bool:
    return msg_id == mavlink.MAVLINK_MSG_ID_RADIO_STATUS


class Transport:
    """One endpoint: ``udpout:H:P`` (send to a GCS listening there), ``udpin:H:P`` (wait for a
    GCS to send first) or ``tcpin:H:P`` (a TCP server; port 0 picks a free one)."""

    def __init__(
        self, listen: str, *, sysid: int, compid: int, signing_key: bytes | None = None,
    ) -> None:
        self.listen = listen
        self.kind, self.host, self.port = parse_endpoint(listen)
        if self.kind == "tcp":
            msg = f"simulator endpoint {listen!r}: use tcpin:HOST:PORT to serve TCP"
            raise ValueError(msg)
        self.sysid = sysid
        self.compid = compid
        self.signing_key = signing_key
        self.peers: dict[Any, Peer] = {}
        self.stats = {"rx": 0, "bad": 0, "unsigned_rejected": 0, "tx": 0, "commands": 0}
        self.sock: socket.socket | None = None

    @property
    def url(self) -> str:
        """The vehicle URL that reaches this endpoint (after ``open()`` for port 0)."""
        if self.kind == "udpout":
            return f"mavlink:udpin:{self.host}:{self.port}"
        if self.kind == "udpin":
            return f"mavlink:udpout:{self.host}:{self.port}"
        return f"mavlink:tcp:{self.host}:{self.port}"

    @property
    def address(self) -> tuple[str, int]:
        """The endpoint's own socket address (for udpout, an ephemeral port)."""
        if self.sock is None:
            msg = "simulator not started"
            raise RuntimeError(msg)
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)

    def open(self) -> None:
        """Bind (and for TCP, listen)."""
        if self.kind == "tcpin":
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((self.host, self.port))
            s.listen(4)
        else:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            if self.kind == "udpin":
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind((self.host, self.port))
            else:
                s.bind((self.host, 0))
                key = (self.host, self.port)
                self.peers[key] = Peer(key, self.codec())
        s.setblocking(False)
        self.port = s.getsockname()[1] if self.kind != "udpout" else self.port
        self.sock = s

    def close(self) -> None:
        """Close every socket (peers are forgotten)."""
        for peer in self.peers.values():
            if peer.sock is not None:
                peer.sock.close()
        self.peers.clear()
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def codec(self) -> mavlink.MAVLink:
        """A MAVLink 2 codec for one peer, signing as ArduPilot does when a key is set."""
        mav = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
        mav.robust_parsing = True
        if self.signing_key is not None:
            mav.signing.secret_key = self.signing_key
            mav.signing.sign_outgoing = True
            mav.signing.link_id = 0
            mav.signing.timestamp = signing_timestamp()
            # ArduPilot lets RADIO_STATUS through unsigned; everything else must be signed.
            mav.signing.allow_unsigned_callback = _radio_status_only
        return mav

    # --- receiving --------------------------------------------------------------------------
    def poll(self, timeout: float) -> list[tuple[Peer, Msg]]:
        """Wait up to ``timeout`` for input; the good messages received, with their peer."""
        sock = self.sock
        if sock is None:
            return []
        out: list[tuple[Peer, Msg]] = []
        socks = [sock] + [p.sock for p in self.peers.values() if p.sock is not None]
        readable, _, _ = select.select(socks, [], [], timeout)
        for r in readable:
            if r is sock and self.kind == "tcpin":
                conn, addr = sock.accept()
                conn.setblocking(False)
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self.peers[addr] = Peer(addr, self.codec(), sock=conn)
            elif r is sock:
                self._recv_datagrams(sock, out)
            else:
                self._recv_stream(r, out)
        return out

    def _recv_datagrams(self, sock: socket.socket, out: list[tuple[Peer, Msg]]) -> None:
        for _ in range(64):
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, ConnectionRefusedError):
                break
            peer = self.peers.get(addr)
            if peer is None:
                if self.kind == "udpout":
                    peer = self.peers[(self.host, self.port)]
                else:
                    peer = self.peers[addr] = Peer(addr, self.codec())
            self._feed(peer, data, out)

    def _recv_stream(self, r: socket.socket, out: list[tuple[Peer, Msg]]) -> None:
        peer = next(p for p in self.peers.values() if p.sock is r)
        try:
            data = r.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            r.close()
            self.peers.pop(peer.key, None)
            return
        self._feed(peer, data, out)

    def _feed(self, peer: Peer, data: bytes, out: list[tuple[Peer, Msg]]) -> None:
        peer.last_rx = time.monotonic()
        if peer.sock is None:  # a UDP datagram holds whole frames
            reset_parser(peer.mav)
        try:
            msgs = peer.mav.parse_buffer(data) or []
        except Exception:
            self.stats["bad"] += 1
            return
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.stats["bad"] += 1
                if "signature" in str(getattr(m, "reason", "")).lower():
                    self.stats["unsigned_rejected"] += 1
                continue
            self.stats["rx"] += 1
            out.append((peer, m))

    # --- sending ----------------------------------------------------------------------------
    def send(self, peer: Peer, msg: Msg) -> None:
        """Send one message to one peer (a closed TCP peer is dropped)."""
        buf = msg.pack(peer.mav)
        peer.mav.seq = (peer.mav.seq + 1) % 256
        try:
            if peer.sock is not None:
                peer.sock.sendall(buf)
            elif self.sock is not None:
                self.sock.sendto(buf, peer.key)
            self.stats["tx"] += 1
        except (BlockingIOError, ConnectionRefusedError):
            pass
        except OSError:
            if peer.sock is not None:
                peer.sock.close()
                self.peers.pop(peer.key, None)

    def broadcast(self, make: Callable[[mavlink.MAVLink], Msg | None]) -> None:
        """Send ``make(codec)`` to every peer (None: nothing to send)."""
        for peer in list(self.peers.values()):
            msg = make(peer.mav)
            if msg is not None:
                self.send(peer, msg)
