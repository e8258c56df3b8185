"""Connected vehicles as the ground station sees them: one slot per URL, with state, not errors.

A slot is plain state (URL, vehicle, connection state, latest telemetry); the app's workers fill
it. ``vehicle_options`` gives a simulator the network's origin and pads, as ``skyway fly`` does.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from links import Telemetry, Vehicle, VehicleOptions
from planners import DroneProfile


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


def vehicle_options(graph: Any, profile: DroneProfile, *, start: str | None = None,
                    speedup: float = 1.0, tlog: Path | None = None) -> VehicleOptions:
    """Options for ``open_vehicle``, as ``skyway fly`` makes them; the start roof defaults to the
    first node when ``start`` is not a node."""
    from gcs.cmd_fly import vehicle_options as fly_options

    node = start if start is not None and start in graph else next(iter(graph.nodes))
    opts: VehicleOptions = fly_options(graph, profile, node, speedup=speedup, tlog=tlog)
    return opts
