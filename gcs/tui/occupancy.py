"""Pad occupancy over time: one strip per busy pad, from the fleet's start to its last booking.

Each cell of a strip is a slice of fleet time: ``█`` a drone was landed there (as flown), ``▒``
a drone is booked to be (ahead of now), ``▓`` the pad is full (as many drones as its slots),
blank free; ``│`` marks now. To the right, the drones that use the pad. The text is a pure
function of the snapshot (``strip``), so it is tested without a terminal.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from rich.text import Text
from textual.widgets import Static

from gcs.fleet_session import Booking, FleetSnapshot

LANDED, BOOKED, FULL, FREE, NOW = "█", "▒", "▓", "·", "│"


def timeline_end(snap: FleetSnapshot) -> float:
    """The strips' right end: the last finite booking or now, whichever is later."""
    ends = [b.t1 if b.t1 is not None else b.t0 for bs in snap.pads.values() for b in bs]
    return max([snap.t, *ends, 1.0])


def strip(bookings: Sequence[Booking], slots: int, t_end: float, width: int,
          now: float) -> str:
    """One pad's strip over [0, ``t_end``) in ``width`` cells (see the module docstring)."""
    width = max(width, 1)
    dt = t_end / width if t_end > 0 else 1.0
    drones: list[set[str]] = [set() for _ in range(width)]
    flown = [False] * width
    for x in bookings:  # the cells each booking meets: [t0, end), or t0's for an instant
        end = _until(x, now)
        k0 = min(max(int(x.t0 / dt), 0), width)
        if end <= x.t0:
            k1 = k0 + 1
        else:
            k1 = width if math.isinf(end) else min(max(math.ceil(end / dt), k0 + 1), width)
        for k in range(k0, min(k1, width)):
            drones[k].add(x.drone)
            flown[k] = flown[k] or x.flown
    now_cell = min(int(now / dt), width - 1)
    cells = []
    for k in range(width):
        if k == now_cell:
            cells.append(NOW)
        elif not drones[k]:
            cells.append(FREE)
        elif slots > 1 and len(drones[k]) >= slots:
            cells.append(FULL)
        else:
            cells.append(LANDED if flown[k] else BOOKED)
    return "".join(cells)


def _until(b: Booking, now: float) -> float:
    """Where a booking ends on the strip: a drone landed as flown and still there, now."""
    if b.t1 is not None:
        return b.t1
    return now if b.flown else float("inf")


def strips_text(snap: FleetSnapshot, columns: int = 72) -> Text:
    """Every busy pad's strip with its name and the drones on it, in ``columns`` cells."""
    out = Text()
    if not snap.pads:
        out.append("no pad used yet", style="dim")
        return out
    t_end = timeline_end(snap)
    name_w = max(len(p) for p in snap.pads)
    tails = {pad: _tail(bs, snap.slots.get(pad, 1)) for pad, bs in snap.pads.items()}
    width = max(columns - name_w - 2 - max(len(t) for t in tails.values()), 10)
    out.append(f"{'':{name_w}} 0 s{'':{max(width - 10, 1)}}{t_end:7.0f} s\n", style="dim")
    for pad, bs in snap.pads.items():
        out.append(f"{pad:>{name_w}} ", style="bold")
        out.append(strip(bs, snap.slots.get(pad, 1), t_end, width, snap.t), style="cyan")
        out.append(f"{tails[pad]}\n", style="dim")
    out.append(f"{LANDED} landed  {BOOKED} booked  {FULL} full  {NOW} now "
               f"({snap.t:.0f} s)", style="dim")
    return out


def _tail(bookings: Sequence[Booking], slots: int) -> str:
    """The drones on a pad (and its slots, when more than one)."""
    names = ",".join(sorted({b.drone for b in bookings}))
    return f" {names}" + (f" ({slots} slots)" if slots > 1 else "")


class OccupancyStrips(Static):
    """The per-pad occupancy strips of the fleet view."""

    _shown = ""
    _snap: FleetSnapshot | None = None

    def show(self, snap: FleetSnapshot) -> None:
        """Show ``snap``'s strips, when they are on screen (else when they come on)."""
        self._snap = snap
        if self.is_on_screen:
            self._draw()

    def on_show(self) -> None:
        self._draw()

    def _draw(self) -> None:
        if self._snap is None:
            return
        text = strips_text(self._snap, self.size.width - 1 if self.size.width else 72)
        if text.plain != self._shown:  # no redraw when they read as before
            self._shown = text.plain
            self.update(text)
