"""The telemetry panel: position, altitude, speed, mode, armed, link health; current leg and ETA."""

from __future__ import annotations

from rich.text import Text
from textual.reactive import reactive
from textual.widgets import Static

from gcs.tui.plantable import clock
from links import Telemetry


def link_text(t: Telemetry | None, state: str) -> Text:
    """Link health: the vehicle slot's state, the heartbeat age, and (a vehicle over a socket)
    how far vehicle time runs ahead of the state shown: the lag in vehicle seconds."""
    if t is None:
        return Text(state or "no vehicle", style="dim")
    lag = f"  lag {t.lag_s:.2f} s" if t.lag_s > 0 else ""
    if not t.link_ok or state == "link lost":
        return Text(f"LOST  hb {t.heartbeat_age_s:.1f} s{lag}", style="bold red")
    return Text(f"ok  hb {t.heartbeat_age_s:.1f} s{lag}", style="green")


def label_rows(rows: list[tuple[str, str | Text]]) -> Text:
    """Rows of a dim label and its value, the values aligned in a column. Plain text, not a
    table: the panel is redrawn with every telemetry sample shown, and a rich Table measures
    every cell each time."""
    width = max(len(label) for label, _ in rows)
    text = Text(end="")
    for i, (label, value) in enumerate(rows):
        if i:
            text.append("\n")
        text.append(label.ljust(width), style="dim")
        text.append(" ")
        text.append(value)
    return text


class TelemetryPanel(Static):
    """The selected vehicle's latest telemetry and the mission's current leg."""

    # A row too long for the panel ends in an ellipsis rather than pushing the others down.
    DEFAULT_CSS = """
    TelemetryPanel {
        text-wrap: nowrap;
        text-overflow: ellipsis;
    }
    """

    telemetry: reactive[Telemetry | None] = reactive(None)
    link_state: reactive[str] = reactive("")
    vehicle: reactive[str] = reactive("")
    leg: reactive[str] = reactive("")
    eta_s: reactive[float | None] = reactive(None)
    speedup: reactive[float] = reactive(1.0)

    def render(self) -> Text:
        t = self.telemetry
        rows: list[tuple[str, str | Text]] = [
            ("vehicle", self.vehicle or "-"),
            ("link", link_text(t, self.link_state)),
            ("speed", f"{self.speedup:g}x  ([ ] to change)"),
        ]
        if t is None:
            rows.append(("state", self.link_state or "-"))
        else:
            rows += [
                ("pos", f"E {t.x:7.1f}  N {t.y:7.1f} m"),
                ("alt", f"{t.z:5.1f} m  ({t.alt:.1f} AMSL)"),
                ("speed", f"{t.speed_mps:4.1f} m/s  hdg {t.heading_deg:03.0f}°"),
                ("mode", Text(f"{t.mode}  {'ARMED' if t.armed else 'disarmed'}  "
                              f"{t.landed.value}", style="bold yellow" if t.armed else "")),
            ]
        rows += [("leg", self.leg or "-"),
                 ("ETA", "-" if self.eta_s is None else clock(self.eta_s))]
        return label_rows(rows)
