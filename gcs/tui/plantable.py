"""Tables of a plan (legs and stops, with SoC, wait and charge) and of a back-end comparison."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Vertical
from textual.widgets import DataTable, Static

from planners import Plan, PlanResult


def clock(seconds: float) -> str:
    """Seconds after the epoch as m:ss (or h:mm:ss)."""
    s = max(seconds, 0.0)
    h, rem = divmod(round(s), 3600)
    m, sec = divmod(rem, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


@dataclass(frozen=True, slots=True)
class PlanRow:
    """One row of the plan table: a take-off, a stop or the arrival, and the leg flown into it."""

    kind: str  # "depart", "stop" or "arrive"
    node: str
    hops: int
    leg_m: float
    arrive_s: float | None
    soc_in: float | None
    wait_s: float
    charge_s: float
    depart_s: float | None
    soc_out: float | None


def plan_rows(plan: Plan, soc0: float, leg_length: Callable[[str, str], float]) -> list[PlanRow]:
    """The table's rows: the source, each stop, the destination, and the leg into each."""
    rows = [PlanRow("depart", plan.source, 0, 0.0, None, None, 0.0, 0.0, plan.depart_s, soc0)]
    path = list(plan.path)
    pos = 0
    for stop in plan.stops:
        nxt = path.index(stop.node, pos + 1)
        hops = path[pos : nxt + 1]
        length = sum(leg_length(a, b) for a, b in itertools.pairwise(hops))
        rows.append(PlanRow("stop", stop.node, nxt - pos, length, stop.arrive_s, stop.soc_arrive,
                            stop.wait_s, stop.charge_s, stop.depart_s, stop.soc_depart))
        pos = nxt
    hops = path[pos:]
    length = sum(leg_length(a, b) for a, b in itertools.pairwise(hops))
    rows.append(PlanRow("arrive", plan.destination, len(hops) - 1, length, plan.arrive_s,
                        plan.soc_arrive, 0.0, 0.0, None, None))
    return rows


def _pct(soc: float | None) -> str:
    return "" if soc is None else f"{soc * 100:.0f}%"


def _t(seconds: float | None) -> str:
    return "" if seconds is None else clock(seconds)


HEADERS = ("", "node", "hops", "leg m", "arrive", "SoC", "wait", "charge", "leave", "SoC")


class PlanTable(Vertical):
    """The legs and stops of the current plan, and a one-line summary."""

    def compose(self) -> ComposeResult:
        yield Static("No plan yet: enter a delivery and press p.", id="plan-summary")
        table: DataTable[str] = DataTable(id="plan-rows", zebra_stripes=True, cursor_type="row")
        table.add_columns(*HEADERS)
        yield table

    def show(self, plan: Plan | None, soc0: float = 1.0,
             leg_length: Callable[[str, str], float] | None = None, *,
             show_timings: bool = True) -> None:
        """Show ``plan`` (None clears the table)."""
        table = self.query_one("#plan-rows", DataTable)
        summary = self.query_one("#plan-summary", Static)
        if plan is None:
            table.clear()
            summary.update("No plan.")
            return
        cells = [(
            "▲" if row.kind == "depart" else "●" if row.kind == "stop" else "◎",
            row.node, str(row.hops) if row.hops else "",
            f"{row.leg_m:.0f}" if row.hops else "", _t(row.arrive_s), _pct(row.soc_in),
            clock(row.wait_s) if row.wait_s else "",
            clock(row.charge_s) if row.charge_s else "",
            _t(row.depart_s), _pct(row.soc_out),
        ) for row in plan_rows(plan, soc0, leg_length or (lambda a, b: 0.0))]
        # Widths from the content, set here: DataTable's own auto widths wait for an idle
        # moment, which a busy screen (a flight's telemetry) may not give before it draws.
        table.clear(columns=True)
        for k, head in enumerate(HEADERS):
            table.add_column(head, width=max(len(head), *(len(c[k]) for c in cells)))
        for i, row_cells in enumerate(cells):
            table.add_row(*row_cells, key=f"{i}")
        summary.update(Text.assemble(
            (f"{plan.planner}  ", "bold"), f"{plan.source} → {plan.destination}   arrive ",
            (f"{clock(plan.arrive_s)} ", "bold"),
            f"({plan.arrive_s:.1f} s)   {len(plan.stops)} stop(s)\n",
            f"flight {clock(plan.flight_s)}   charge {clock(plan.charge_s)}   "
            f"wait {clock(plan.wait_s)}",
            f"   solve {plan.solve_ms:.1f} ms" if show_timings else "",
        ))

    @property
    def row_count(self) -> int:
        """Rows shown (source, stops, destination)."""
        return self.query_one("#plan-rows", DataTable).row_count


class CompareTable(Vertical):
    """Every back-end's answer to the same request, side by side."""

    def compose(self) -> ComposeResult:
        yield Static("Press c to run the request through every back-end.", id="compare-summary")
        table: DataTable[str] = DataTable(id="compare-rows", zebra_stripes=True)
        table.add_columns("planner", "arrive", "arrive s", "gap", "stops", "solve ms", "note")
        yield table

    def show(self, results: Sequence[PlanResult]) -> None:
        """Show one row per back-end, the fastest arrival first."""
        table = self.query_one("#compare-rows", DataTable)
        table.clear()
        feasible = [r for r in results if isinstance(r, Plan)]
        best = min((r.arrive_s for r in feasible), default=None)
        for r in sorted(results, key=lambda r: (not isinstance(r, Plan),
                                                r.arrive_s if isinstance(r, Plan) else 0.0)):
            if isinstance(r, Plan):
                gap = r.arrive_s - best if best is not None else 0.0
                table.add_row(r.planner, clock(r.arrive_s), f"{r.arrive_s:.1f}",
                              f"+{gap:.1f} s" if gap > 1e-6 else "best", str(len(r.stops)),
                              f"{r.solve_ms:.1f}", "")
            else:
                table.add_row(r.planner, "", "", "", "", f"{r.solve_ms:.1f}", r.reason)
        self.query_one("#compare-summary", Static).update(
            f"{len(feasible)} of {len(results)} back-ends found a plan."
        )

    @property
    def row_count(self) -> int:
        """Back-ends shown."""
        return self.query_one("#compare-rows", DataTable).row_count
