"""Numbers and lengths as maps write them: JSON numbers, and OSM-style strings with units."""

from __future__ import annotations

import math
import re

FEET_M = 0.3048
_INCH = 0.0254
_NUM = r"[-+]?(?:\d+(?:[.,]\d*)?|[.,]\d+)"
_METRIC = re.compile(rf"^({_NUM})\s*(m|metres?|meters?)?$", re.IGNORECASE)
_FEET_RE = re.compile(rf"^({_NUM})\s*(ft|feet|foot|')$", re.IGNORECASE)
_FEET_INCH = re.compile(r"^(\d+)\s*'\s*(\d+(?:\.\d*)?)\s*(\"|''|in)?$")


def number(value: object) -> float | None:
    """A finite float from a JSON number (bools refused), else None."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    f = float(value)
    return f if math.isfinite(f) else None


def parse_height(value: str) -> float | None:
    """Metres from an OSM height value: "12", "12.5 m", "12,5", "40ft", "40 feet", "12'6\"".

    Returns None when the value is not a length this understands (for example "tall"). A comma
    is read as a decimal point, as OSM mappers in many countries write it.
    """
    text = value.strip()
    m = _METRIC.match(text)
    if m:
        return float(m.group(1).replace(",", "."))
    m = _FEET_RE.match(text)
    if m:
        return float(m.group(1).replace(",", ".")) * FEET_M
    m = _FEET_INCH.match(text)
    if m:
        return float(m.group(1)) * FEET_M + float(m.group(2)) * _INCH
    return None


def height_value(value: object) -> float | None:
    """A height from a JSON number or an OSM-style string such as "12 m" or "40ft"."""
    if isinstance(value, str):
        return parse_height(value)
    return number(value)


def parse_levels(value: str | None) -> float | None:
    """A count of levels (``building:levels``, ``roof:levels``): a number >= 0, else None."""
    if value is None:
        return None
    try:
        n = float(value.strip().replace(",", "."))
    except ValueError:
        return None
    return n if math.isfinite(n) and n >= 0 else None
