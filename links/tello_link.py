"""Reply sequencing for the Tello backend: the command/response exchange over djitellopy.

The Tello answers a move only when it ends, so each timeout grows with the move's length and
speed (divided by ``speedup`` against a sped-up emulator). djitellopy's own
``send_control_command`` re-sends after a timeout, which can fly a move twice, and it takes the
first datagram queued as the answer, which can be a late reply to an earlier command. So this
module sends with ``send_command_without_return`` and does its own sequencing on djitellopy's
per-drone response queue: it empties the queue before each command, rejects an ``ok`` that comes
implausibly soon for the move's length, and never re-sends a move whose reply did not come. After
such a timeout it waits until the state stream shows the drone still, takes a late reply if one
arrives, and otherwise asks the state (yaw, height, the mission pad in view) whether the move
ran: yes continues, no re-sends once, cannot tell raises ``LinkTimeout``.

Replies and state come on two sockets read by two djitellopy threads, so a state packet is
trusted only from the second one after a reply (the first may have left the drone just before
the move ended).

A move judged on the state, without its reply, still owes that reply; so does one cancelled
while its loss was being resolved. The next command first waits for it (bounded) and discards
it, rather than take it for its own answer and go on while the drone still moves. A Tello that
answers ``error Not Joystick`` is busy with an earlier activity and did not run the command: it
is sent again once the drone is idle (its owed reply came, or the state shows it still), at most
``BUSY_RETRIES`` times.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable
from typing import Any

from links.tello_sdk import Sent, State, check_sdk, stale_kind
from links.vehicle import LinkError, LinkTimeout

BUSY = "error not joystick"  # the Tello's answer to a command sent while another one runs
BUSY_RETRIES = 3

Expect = Callable[[State, State], bool | None]  # did it run, judged on (before, after) state
Check = Callable[[str, str], None]  # (command, reply): raise for an error reply


class TelloLink:
    """One Tello's command/response exchange and state slot on a djitellopy ``Tello``.

    ``check`` judges a reply (raising ``CommandDenied`` for an error); ``on_state`` folds each
    new state packet into the caller's estimate.
    """

    def __init__(
        self, url: str, *, speedup: float, reply_base_s: float, check: Check,
        on_state: Callable[[State], None],
    ) -> None:
        self.url = url
        self.speedup = speedup
        self.reply_base_s = reply_base_s
        self.check = check
        self.on_state = on_state
        self.tello: Any = None
        self.sent: list[Sent] = []
        self.events: list[str] = []
        self.epoch = 0  # hold/emergency bump it: a command of an older epoch is interrupted
        self.outstanding_until = 0.0
        self.in_flight = False
        self.last_cmd_t = 0.0
        self.last_reply_t = 0.0
        self.state: State = {}
        self.state_t = 0.0
        self.state_n = 0  # packets seen: the telemetry cache key
        self.fresh_n = 0  # ``state_n`` when the last reply came

    def require(self, cmd: str) -> Any:
        """The djitellopy ``Tello``, or ``LinkError`` when not connected."""
        if self.tello is None:
            raise LinkError(self.url, cmd, "not connected")
        return self.tello

    def responses(self) -> list[bytes]:
        """djitellopy's response queue for this drone (we pop it ourselves)."""
        tello = self.require("read")
        queue: list[bytes] = tello.get_own_udp_object()["responses"]
        return queue

    async def settle(self) -> None:
        """Wait out a reply still owed to an interrupted or timed-out command; discard it."""
        queue = self.responses()
        while time.monotonic() < self.outstanding_until and not queue:
            await asyncio.sleep(0.01)
        if queue:
            stale = [r.decode("utf-8", "replace").strip() for r in queue]
            queue.clear()
            self.events.append(f"discarded late replies {stale}")
        self.outstanding_until = 0.0

    async def exchange(
        self, cmd: str, timeout_s: float, *, min_s: float = 0.0, settle: bool = True,
    ) -> str | None:
        """Send ``cmd`` once and return its reply, or None after ``timeout_s`` wall seconds.

        ``min_s``: an ``ok`` sooner than this cannot be this move's; it is a stale reply.
        """
        tello = self.require(cmd)
        if settle:
            await self.settle()
        check_sdk(cmd)
        queue = self.responses()
        if queue:
            self.events.append(f"discarded stale replies before {cmd!r}")
            queue.clear()
        t0 = time.monotonic()
        epoch = self.epoch
        self.in_flight = True
        self.last_cmd_t = t0
        try:
            tello.send_command_without_return(cmd)
            while True:
                while queue:
                    text = queue.pop(0).decode("utf-8", "replace").strip()
                    if text == "ok" and time.monotonic() - t0 < min_s:
                        self.events.append(f"ignored an early 'ok' to {cmd!r} (stale)")
                        continue
                    if stale_kind(cmd, text):
                        self.events.append(f"ignored {text!r} to {cmd!r} (a stale reply)")
                        continue
                    self.last_reply_t = time.monotonic()
                    self.sent.append(Sent(cmd, t0, text))
                    return text
                if time.monotonic() - t0 > timeout_s:
                    self.sent.append(Sent(cmd, t0, None))
                    return None
                if self.epoch != epoch:
                    self.outstanding_until = t0 + timeout_s
                    self.sent.append(Sent(cmd, t0, None))
                    raise LinkError(self.url, cmd, "interrupted")
                await asyncio.sleep(0.004)
        except asyncio.CancelledError:
            self.outstanding_until = t0 + timeout_s
            raise
        finally:
            self.in_flight = False
            self.fresh_n = self.state_n

    def send_blind(self, cmd: str, outstanding_s: float) -> None:
        """Send ``cmd`` without waiting for any reply (``emergency``), interrupting the rest."""
        self.epoch += 1
        tello = self.require(cmd)
        tello.send_command_without_return(cmd)
        self.sent.append(Sent(cmd, time.monotonic(), None))
        self.outstanding_until = time.monotonic() + outstanding_s

    async def setting(self, cmd: str, attempts: int = 3) -> None:
        """An idempotent command (``mon``, ``speed x``...): safe to re-send on timeout."""
        for _ in range(attempts):
            reply = await self.exchange(cmd, self.reply_base_s)
            if reply is not None:
                self.check(cmd, reply)
                return
        raise LinkTimeout(self.url, cmd, f"no reply after {attempts} tries")

    async def control(
        self, cmd: str, vehicle_s: float, *, min_s: float = 0.0, expect: Expect | None = None,
    ) -> None:
        """A non-idempotent command: sent once; a lost reply is resolved on the state stream."""
        timeout = vehicle_s / self.speedup + self.reply_base_s
        reply = await self._once(cmd, timeout, min_s, expect)
        for _ in range(BUSY_RETRIES):
            if reply.lower() != BUSY:
                break
            self.events.append(f"{cmd!r}: the Tello is busy ({reply!r}); sent again when idle")
            await self._until_idle(timeout)
            reply = await self._once(cmd, timeout, min_s, expect)
        self.check(cmd, reply)

    async def _once(self, cmd: str, timeout: float, min_s: float, expect: Expect | None) -> str:
        """Send ``cmd`` once; its reply, or the state's verdict after a timeout."""
        before = dict(self.state)
        reply = await self.exchange(cmd, timeout, min_s=min_s / self.speedup)
        if reply is not None:
            return reply
        try:
            return await self._after_timeout(cmd, timeout, before, expect)
        except asyncio.CancelledError:
            # the move may still run and its reply still come: the next command waits for it
            self.outstanding_until = time.monotonic() + timeout
            raise

    async def _until_idle(self, timeout: float) -> None:
        """Wait, up to ``timeout`` wall s, until the activity in progress ends: its reply
        comes (discarded: not ours), or three state packets in a row show the drone still."""
        queue = self.responses()
        end = time.monotonic() + timeout
        still = 0
        while time.monotonic() < end and still < 3 and not queue:
            state = await self.next_state()
            moving = any(abs(int(state.get(k, 0))) > 0 for k in ("vgx", "vgy", "vgz"))
            still = 0 if moving else still + 1
        self.outstanding_until = time.monotonic() + self.reply_base_s / 2
        await self.settle()

    async def _after_timeout(
        self, cmd: str, timeout: float, before: State, expect: Expect | None,
    ) -> str:
        queue = self.responses()
        end = time.monotonic() + timeout  # at most one more timeout for the drone to come still
        still = 0
        while time.monotonic() < end and still < 3 and not queue:
            state = await self.next_state()
            moving = any(abs(int(state.get(k, 0))) > 0 for k in ("vgx", "vgy", "vgz"))
            still = 0 if moving else still + 1
        grace = time.monotonic() + self.reply_base_s / 2
        while not queue and time.monotonic() < grace:
            await asyncio.sleep(0.01)
        if queue:
            text = queue.pop(0).decode("utf-8", "replace").strip()
            self.events.append(f"late reply {text!r} to {cmd!r}")
            return text
        verdict = expect(before, await self.fresh_state()) if expect else None
        if verdict is True:
            self.events.append(f"reply to {cmd!r} lost; the state shows that it ran")
            # it may yet come (late, not lost): the next command waits for it and drops it
            self.outstanding_until = time.monotonic() + self.reply_base_s / 2
            return "ok"
        if verdict is False:
            self.events.append(f"{cmd!r} did not run (lost on the way); sent again")
            reply = await self.exchange(cmd, timeout)
            if reply is not None:
                return reply
        msg = (f"no reply in {timeout:.1f} s and the state cannot tell whether it ran; "
               "not re-sent (it could run twice)")
        raise LinkTimeout(self.url, cmd, msg)

    # ------------------------------------------------------------------------- the state slot

    def settled(self) -> bool:
        """Whether the latest state packet was surely sent after the last reply.

        State and replies come on two sockets read by two threads, so the first packet seen
        after a reply may have left the drone just before it; packets are 100 ms apart, so the
        second one cannot have.
        """
        return self.state_n >= self.fresh_n + 2

    async def fresh_state(self, wait_s: float = 0.5) -> State:
        """A state packet sent after the last reply (or the latest one after ``wait_s``)."""
        end = time.monotonic() + wait_s
        while not self.settled() and time.monotonic() < end:
            await asyncio.sleep(0.005)
        return self.state

    async def next_state(self, wait_s: float = 0.4) -> State:
        """The next state packet to arrive (or the latest one after ``wait_s``)."""
        seen = self.state_n
        end = time.monotonic() + wait_s
        while self.state_n <= seen and time.monotonic() < end:
            await asyncio.sleep(0.005)
        return self.state

    async def watch(self) -> None:
        """Follow djitellopy's state slot: count and time packets, hand each to ``on_state``."""
        last: State | None = None
        while True:
            tello = self.tello
            if tello is None:
                return
            with contextlib.suppress(KeyError):
                s = tello.get_current_state()
                if s and s is not last:
                    last = s
                    self.state = s
                    self.state_n += 1
                    self.state_t = time.monotonic()
                    self.on_state(s)
            await asyncio.sleep(0.01)
