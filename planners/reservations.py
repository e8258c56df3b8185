"""The reservation book of a fleet (docs/fleet.md): who is landed on which pad, and when.

Intervals are half-open, [t0, t1): a drone may touch down at the instant another lifts off. A
pad holds at most ``slots`` drones at any moment, and its own ``busy`` windows (open
intervals, as in a single plan) hold none. An interval that ends at ``FOREVER`` is a drone
that stays where it landed (its last touchdown, until the fleet's makespan).

For the single-delivery back-ends the book becomes busy windows: a pad is busy while it is
full (``full_windows``), so a back-end plans around the other drones without knowing them.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field

# Book versions are unique over every book (forks included): a planner view cached for one
# version can never be taken for another book's state.
_VERSIONS = itertools.count(1)

FOREVER = 1e7  # "until the end": finite, so that every back-end's arithmetic stays finite
EPS = 1e-3  # a touchdown and lift-off at the same instant still needs a free slot then


@dataclass(slots=True)
class Entry:
    """One reservation in the book (mutable: a drone's last stay is cut when it flies on)."""

    pad: str
    drone: str
    t0: float
    t1: float


@dataclass
class Book:
    """Reservations per pad, with the pads' slots and busy windows."""

    slots: Mapping[str, int]
    busy: Mapping[str, tuple[tuple[float, float], ...]]
    _by_pad: dict[str, list[Entry]] = field(default_factory=dict)
    version: int = field(default_factory=lambda: next(_VERSIONS))  # new on every change:
    # planner views cache on it

    def touch(self) -> None:
        """Mark the book changed (an entry edited in place)."""
        self.version = next(_VERSIONS)

    def fork(self) -> tuple[Book, dict[int, Entry]]:
        """A copy to try plans on, and ``id(entry) -> its copy`` for every entry."""
        copies: dict[int, Entry] = {}
        by_pad: dict[str, list[Entry]] = {}
        for pad, entries in self._by_pad.items():
            out = by_pad[pad] = []
            for e in entries:
                c = copies[id(e)] = Entry(e.pad, e.drone, e.t0, e.t1)
                out.append(c)
        return Book(slots=self.slots, busy=self.busy, _by_pad=by_pad), copies

    def adopt(self, other: Book) -> None:
        """Take ``other``'s entries (a fork that was kept) as this book's."""
        self._by_pad = other._by_pad
        self.touch()

    def add(self, pad: str, drone: str, t0: float, t1: float) -> Entry:
        """Reserve ``pad`` for ``drone`` over [t0, t1)."""
        e = Entry(pad, drone, t0, t1)
        self._by_pad.setdefault(pad, []).append(e)
        self.touch()
        return e

    def put(self, entry: Entry) -> None:
        """Put back an entry taken out by ``remove``."""
        self._by_pad.setdefault(entry.pad, []).append(entry)
        self.touch()

    def cut(self, entry: Entry, t1: float) -> None:
        """End ``entry`` at ``t1`` (a stay that was open-ended now ends at a lift-off)."""
        entry.t1 = t1
        self.touch()

    def remove(self, entry: Entry) -> None:
        self._by_pad[entry.pad].remove(entry)
        self.touch()

    def entries(self) -> Iterator[Entry]:
        for pad in sorted(self._by_pad):
            yield from self._by_pad[pad]

    def on(self, pad: str) -> list[Entry]:
        return self._by_pad.get(pad, [])

    def fits(self, pad: str, t0: float, t1: float, drone: str | None = None) -> bool:
        """Whether ``drone`` may be landed on ``pad`` over [t0, t1): a free slot at every
        moment (its own reservations aside) and no busy window met."""
        t1 = max(t1, t0 + EPS)
        for b0, b1 in self.busy.get(pad, ()):
            if t0 < b1 and b0 < t1:
                return False
        cap = self.slots.get(pad, 1)
        near = [(e.t0, max(e.t1, e.t0 + EPS)) for e in self._by_pad.get(pad, ())
                if e.drone != drone]
        near = [(a, b) for a, b in near if a < t1 and t0 < b]
        if len(near) < cap:
            return True
        return _peak(near, t0, t1) < cap

    def free_from(self, pad: str, t0: float, drone: str | None = None) -> bool:
        """Whether ``drone`` may stay on ``pad`` from ``t0`` on, for good."""
        return self.fits(pad, t0, FOREVER, drone)

    def full_windows(self, pad: str, drone: str | None = None) -> list[tuple[float, float]]:
        """The windows during which ``pad`` has no free slot for ``drone`` (merged)."""
        cap = self.slots.get(pad, 1)
        ivs = [(e.t0, max(e.t1, e.t0 + EPS)) for e in self._by_pad.get(pad, ())
               if e.drone != drone]
        if len(ivs) < cap:
            return []
        events = sorted([(a, 1) for a, _ in ivs] + [(b, -1) for _, b in ivs],
                        key=lambda ev: (ev[0], ev[1]))
        out: list[tuple[float, float]] = []
        n = 0
        start = 0.0
        for t, d in events:
            n += d
            if d > 0 and n == cap:
                start = t
            elif d < 0 and n == cap - 1 and t > start:
                if out and out[-1][1] >= start:
                    out[-1] = (out[-1][0], t)
                else:
                    out.append((start, t))
        return out


def _peak(ivs: list[tuple[float, float]], t0: float, t1: float) -> int:
    """Most intervals of ``ivs`` open at once within [t0, t1) (ends before starts at a tie)."""
    events = sorted([(max(a, t0), 1) for a, b in ivs] + [(min(b, t1), -1) for a, b in ivs],
                    key=lambda ev: (ev[0], ev[1]))
    n = best = 0
    for _, d in events:
        n += d
        best = max(best, n)
    return best
