"""What the loopback simulator's components (commands, telemetry, GUIDED targets, the mission
server) see of the vehicle that assembles them: a small typed interface below all of them, so
that none imports ``links.mavsim.MavSim`` and the assembly stays the only module above them."""

from __future__ import annotations

from typing import Protocol

from links.frames import LocalFrame
from links.mavsim_autopilot import Autopilot, SimCopter
from links.mavsim_link import Peer, Transport


class MissionCursor(Protocol):
    """The part of the mission server that commands and telemetry use."""

    @property
    def seq(self) -> int:
        """The AUTO mission's current item."""
        ...

    def can_start(self) -> bool:
        """Whether AUTO may start (a mission beyond home), resetting to the first item."""
        ...


class SimHost(Protocol):
    """The simulated vehicle as its components reach it: the copter, the autopilot, the local
    frame, the parameters, the stream rates and the link, plus two replies it schedules."""

    @property
    def copter(self) -> SimCopter: ...

    @property
    def autopilot(self) -> Autopilot: ...

    @property
    def frame(self) -> LocalFrame: ...

    @property
    def params(self) -> dict[str, float]: ...

    @property
    def rates(self) -> dict[int, float]:
        """Message id -> stream rate in Hz (0: off)."""
        ...

    @property
    def speedup(self) -> float: ...

    @property
    def legacy_streams(self) -> bool:
        """Old firmware: no SET_MESSAGE_INTERVAL."""
        ...

    @property
    def link(self) -> Transport: ...

    @property
    def mission(self) -> MissionCursor: ...

    def streams_reset(self, mid: int) -> None:
        """Send ``mid`` at its new rate from now on."""
        ...

    def reply_after_ack(self, peer: Peer, mid: int) -> None:
        """Send message ``mid`` to ``peer`` after the COMMAND_ACK now being made."""
        ...
