"""The telemetry panel: position, altitude, speed, mode, armed, link health; current leg and ETA."""

from __future__ import annotations

from rich.table import Table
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


class TelemetryPanel(Static):
    """The selected vehicle's latest telemetry and the mission's current leg."""

    telemetry: reactive[Telemetry | None] = reactive(None)
    link_state: reactive[str] = reactive("")
    vehicle: reactive[str] = reactive("")
    leg: reactive[str] = reactive("")
    eta_s: reactive[float | None] = reactive(None)
    speedup: reactive[float] = reactive(1.0)

    def render(self) -> Table:
        t = self.telemetry
        grid = Table.grid(padding=(0, 1))
        grid.add_column(style="dim", no_wrap=True)
        grid.add_column(no_wrap=True)
        grid.add_row("vehicle", self.vehicle or "-")
        grid.add_row("link", link_text(t, self.link_state))
        grid.add_row("speed", f"{self.speedup:g}x  ([ ] to change)")
        if t is None:
            grid.add_row("state", self.link_state or "-")
        else:
            grid.add_row("pos", f"E {t.x:7.1f}  N {t.y:7.1f} m")
            grid.add_row("alt", f"{t.z:5.1f} m  ({t.alt:.1f} AMSL)")
            grid.add_row("speed", f"{t.speed_mps:4.1f} m/s  hdg {t.heading_deg:03.0f}°")
            grid.add_row("mode", Text(f"{t.mode}  {'ARMED' if t.armed else 'disarmed'}  "
                                      f"{t.landed.value}",
                                      style="bold yellow" if t.armed else ""))
        grid.add_row("leg", self.leg or "-")
        grid.add_row("ETA", "-" if self.eta_s is None else clock(self.eta_s))
        return grid
