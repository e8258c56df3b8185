"""A connected vehicle as the ground station holds it: one slot per URL, with its link state.

Plain data shared by the links controller (gcs.tui.links), which fills the slots, and the
widgets and mission control that show and use them.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from gcs.simworld import SimWorld
from links import Telemetry, Vehicle


class LinkState(enum.StrEnum):
    """A vehicle slot's connection state, shown as it is."""

    CONNECTING = "connecting"
    CONNECTED = "connected"
    LOST = "link lost"
    FAILED = "failed"
    CLOSED = "closed"


@dataclass(slots=True)
class VehicleSlot:
    """One vehicle the ground station knows; ``detail`` says why it failed or was lost."""

    key: str
    url: str
    state: LinkState = LinkState.CONNECTING
    detail: str = ""
    vehicle: Vehicle | None = None
    telemetry: Telemetry | None = None
    fresh_at: float = 0.0  # monotonic wall time of the latest new telemetry
    history: list[float] = field(default_factory=list)
    world: SimWorld | None = None  # the clock an in-process sim runs on; None: the app's loop

    def hosted(self) -> bool:
        """Whether the vehicle lives on a simulated world's loop (not the app's)."""
        return self.world is not None


__all__ = ["LinkState", "VehicleSlot"]
