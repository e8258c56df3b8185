"""The command bar: MAVProxy's words (``mode guided``, ``arm throttle``, ``takeoff 10``, ``land``,
``rtl``) parsed into vehicle commands that the app sends through the Vehicle interface, the
ground station's own map words (``pad busy NODE [SECONDS]``, ``pad free NODE``) parsed into pad
commands that change the network the plans and the flying mission use, and ``speed K`` (the
simulated vehicles' playback speed, also mid-flight)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from textual.suggester import Suggester
from textual.widgets import Input

from gcs.tui.form import FormError, resolve_node

DEFAULT_BUSY_S = 600.0  # "pad busy NODE" without a duration: ten minutes from now


class CommandError(ValueError):
    """A command-bar line that is not a known command; the message says what was wrong."""


@dataclass(frozen=True, slots=True)
class VehicleCommand:
    """A parsed command: the Vehicle method to call and its arguments."""

    method: str  # arm, disarm, takeoff, land, return_home, hold, goto
    args: tuple[float, ...] = ()
    text: str = ""


@dataclass(frozen=True, slots=True)
class PadCommand:
    """A parsed map command: a pad turns busy for ``seconds`` from now, or free again.

    Not a vehicle command: it changes the skyway network (the pad's busy windows) that the next
    plan, or the mission in flight, uses."""

    action: str  # "busy" or "free"
    node: str  # the node id when parse_command had the names, else the text typed
    seconds: float = 0.0  # busy only: how long from now
    text: str = ""


@dataclass(frozen=True, slots=True)
class SpeedCommand:
    """Play the simulated vehicles at ``speedup`` times real time from now on."""

    speedup: float
    text: str = ""


SPEED_USAGE = "expected 'speed K' with K a number > 0 (times real time), e.g. 'speed 50'"


# MAVProxy mode names and what the Vehicle interface does for them. GUIDED, LOITER and BRAKE all
# hold position under ground-station control; LAND and RTL are their own commands.
MODES = {"guided": "hold", "loiter": "hold", "brake": "hold", "poshold": "hold", "land": "land",
         "rtl": "return_home"}
WORDS = ["mode guided", "mode loiter", "mode brake", "mode land", "mode rtl", "arm throttle",
         "disarm", "takeoff 10", "land", "rtl", "goto ", "hold", "pad busy ", "pad free ", "speed "]
PAD_USAGE = "expected 'pad busy NODE [SECONDS]' or 'pad free NODE'"


def _number(word: str, what: str) -> float:
    try:
        return float(word)
    except ValueError:
        msg = f"{what}: {word!r} is not a number"
        raise CommandError(msg) from None


def _resolve(text: str, names: Mapping[str, str] | None, what: str) -> str:
    if names is None:
        return text
    try:
        return resolve_node(text, names, field=what)
    except FormError as exc:
        raise CommandError(str(exc)) from None


def _known(text: str, names: Mapping[str, str]) -> bool:
    try:
        resolve_node(text, names, field="node")
    except FormError:
        return False
    return True


def _parse_pad(words: list[str], names: Mapping[str, str] | None) -> PadCommand:
    """``pad busy NODE [SECONDS]`` or ``pad free NODE``; NODE may be a name with spaces."""
    if not words or words[0].lower() not in ("busy", "free"):
        msg = f"pad: {PAD_USAGE}"
        raise CommandError(msg)
    action, args = words[0].lower(), words[1:]
    what = f"pad {action}"
    text = " ".join(["pad", action, *args])
    if not args:
        msg = f"{what}: name a node (id or building name), e.g. '{what} syd-042'"
        raise CommandError(msg)
    whole = " ".join(args)
    if action == "free":
        return PadCommand("free", _resolve(whole, names, what), 0.0, text)
    if len(args) == 1 or (names is not None and _known(whole, names)):
        return PadCommand("busy", _resolve(whole, names, what), DEFAULT_BUSY_S, text)
    head, last = " ".join(args[:-1]), args[-1]
    try:
        seconds = float(last)
    except ValueError:
        if names is None or _known(head, names):
            msg = f"{what}: seconds {last!r} is not a number"
            raise CommandError(msg) from None
        msg = f"{what}: no node or building named {whole!r}"
        raise CommandError(msg) from None
    if not math.isfinite(seconds) or seconds <= 0:
        msg = f"{what}: seconds must be a positive number, got {last!r}"
        raise CommandError(msg)
    return PadCommand("busy", _resolve(head, names, what), seconds, text)


def parse_command(
    line: str, *, names: Mapping[str, str] | None = None,
) -> VehicleCommand | PadCommand | SpeedCommand:
    """Parse one command-bar line; raises CommandError with a one-line reason.

    ``names`` maps every typed form of a node (id, building name) to its id, as the form's
    autocompletion does; with it, pad commands come back with the node id resolved."""
    raw = line.strip().split()
    words = [w.lower() for w in raw]
    if not words:
        msg = "empty command"
        raise CommandError(msg)
    verb, rest = words[0], words[1:]
    text = " ".join(words)
    if verb == "pad":
        return _parse_pad(raw[1:], names)
    if verb == "speed":
        if len(rest) != 1:
            msg = f"speed: {SPEED_USAGE}"
            raise CommandError(msg)
        if rest[0] == "max":
            msg = ("speed max: the ground station plays in real time for you to watch; give "
                   "a number (skyway fly --vehicle sim flies as fast as the CPU goes)")
            raise CommandError(msg)
        k = _number(rest[0], "speed")
        if not (k > 0 and math.isfinite(k)):
            msg = f"speed: {SPEED_USAGE}"
            raise CommandError(msg)
        return SpeedCommand(k, text)
    if verb == "mode":
        if len(rest) != 1 or rest[0] not in MODES:
            msg = f"mode: expected one of {', '.join(MODES)}"
            raise CommandError(msg)
        return VehicleCommand(MODES[rest[0]], (), text)
    if verb == "arm":
        if rest not in ([], ["throttle"]):
            msg = "arm: expected 'arm throttle'"
            raise CommandError(msg)
        return VehicleCommand("arm", (), text)
    if verb == "disarm" and not rest:
        return VehicleCommand("disarm", (), text)
    if verb == "takeoff":
        if len(rest) != 1:
            msg = "takeoff: expected a height in metres, e.g. 'takeoff 10'"
            raise CommandError(msg)
        height = _number(rest[0], "takeoff")
        if height <= 0:
            msg = f"takeoff: height must be > 0, got {height:g}"
            raise CommandError(msg)
        return VehicleCommand("takeoff", (height,), text)
    if verb in ("land", "rtl", "hold") and not rest:
        return VehicleCommand({"rtl": "return_home"}.get(verb, verb), (), text)
    if verb == "goto":
        if len(rest) != 3:
            msg = "goto: expected local east north up metres, e.g. 'goto 10 20 30'"
            raise CommandError(msg)
        return VehicleCommand("goto", tuple(_number(w, "goto") for w in rest), text)
    msg = (f"unknown command {text!r}; try: mode, arm throttle, disarm, takeoff N, land, rtl, "
           "goto, pad busy NODE, pad free NODE, speed K")
    raise CommandError(msg)


class CommandSuggester(Suggester):
    """Completes the command words, and after ``pad busy `` / ``pad free `` a node id or name."""

    def __init__(self, words: list[str], names: Mapping[str, str]) -> None:
        super().__init__(case_sensitive=False)
        self._words = list(words)
        self._names = sorted(names, key=str.casefold)

    async def get_suggestion(self, value: str) -> str | None:
        """The first word, or node after a pad verb, that extends ``value`` (casefolded)."""
        for prefix in ("pad busy ", "pad free "):
            if value.startswith(prefix) and len(value) > len(prefix):
                typed = value[len(prefix):]
                for name in self._names:
                    if name.casefold().startswith(typed):
                        return prefix + name
                return None
        for word in self._words:
            if word.startswith(value):
                return word
        return None


class CommandBar(Input):
    """An Input that suggests MAVProxy words (and node names after ``pad busy``/``pad free``);
    the app handles its Submitted message."""

    def __init__(self, *, names: Mapping[str, str] | None = None, id: str | None = None) -> None:
        super().__init__(placeholder="MAVProxy command: mode guided | arm throttle | takeoff 10 "
                         "| land | rtl", suggester=CommandSuggester(WORDS, names or {}), id=id)
