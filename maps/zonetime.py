"""When a zone is active: the ED-269 ``applicability`` time windows a zone keeps.

An applicability item is ``{"permanent": "YES"}`` (always), or ``{"permanent": "NO",
"startDateTime": ISO 8601, "endDateTime": ISO 8601, "schedule": [{"day": ["MON", ...] or
["ANY"], "startTime": "HH:MM", "endTime": "HH:MM"}, ...]}`` in UTC. A zone without items is
always active; so is one with an item this cannot read: every answer errs towards "active".

``may_be_active`` asks whether a zone can be active at any instant of a span (the flights
planned over a network), and ``active_zones`` keeps just those zones of a map.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime, time, timedelta
from typing import Any

from maps.model import CityMap

_DAYS = ("MON", "TUE", "WED", "THU", "FRI", "SAT", "SUN")


def parse_instant(text: str) -> datetime | None:
    """An ISO 8601 date-time (``Z`` or an offset; naive means UTC) in UTC, or None."""
    try:
        dt = datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
    except (ValueError, AttributeError):
        return None
    return dt.replace(tzinfo=UTC) if dt.tzinfo is None else dt.astimezone(UTC)


def _clock(text: object) -> time | None:
    try:
        return time.fromisoformat(str(text))
    except ValueError:
        return None


def may_be_active(applicability: Sequence[Mapping[str, Any]], start: datetime,
                  end: datetime) -> bool:
    """Can a zone with these windows be active at some instant of [start, end] (UTC)?"""
    if not applicability:
        return True
    return any(_item_active(a, start, end) for a in applicability)


def _item_active(item: Mapping[str, Any], start: datetime, end: datetime) -> bool:
    if str(item.get("permanent", "NO")).upper() == "YES":
        return True
    lo, hi = start, end
    for key, pick in (("startDateTime", max), ("endDateTime", min)):
        if item.get(key) is not None:
            t = parse_instant(str(item[key]))
            if t is None:
                return True  # unreadable: assume active
            lo, hi = (pick(lo, t), hi) if key == "startDateTime" else (lo, pick(hi, t))
    if lo > hi:
        return False
    schedule = item.get("schedule")
    if not schedule:
        return True
    if not isinstance(schedule, list):
        return True
    return any(_slot_active(s, lo, hi) for s in schedule)


def _slot_active(slot: object, lo: datetime, hi: datetime) -> bool:
    if not isinstance(slot, Mapping):
        return True
    days = slot.get("day") or ["ANY"]
    t0, t1 = _clock(slot.get("startTime", "00:00")), _clock(slot.get("endTime", "23:59"))
    if t0 is None or t1 is None or not isinstance(days, list):
        return True
    wanted = {d.upper() for d in days if isinstance(d, str)}
    if hi - lo > timedelta(days=8):
        return bool(wanted)  # every weekday comes round
    day = lo.date() - timedelta(days=1)  # a slot crossing midnight from the day before
    while day <= hi.date():
        if "ANY" in wanted or _DAYS[day.weekday()] in wanted:
            a = datetime.combine(day, t0, tzinfo=UTC)
            b = datetime.combine(day, t1, tzinfo=UTC)
            if b <= a:
                b += timedelta(days=1)
            if a <= hi and b >= lo:
                return True
        day += timedelta(days=1)
    return False


def active_zones(city: CityMap, start: datetime, end: datetime) -> CityMap:
    """``city`` with only the zones that may be active at some instant of [start, end]."""
    keep = tuple(z for z in city.no_fly if may_be_active(z.applicability, start, end))
    return dataclasses.replace(city, no_fly=keep)
