"""The map canvas: buildings shaded by height, hatched no-fly zones, dim skyway edges, the bright
planned path with its stops, pads marked busy, and the drone as an arrow showing its heading
(a fleet: every drone's arrow with its label).

Drawn in braille (2 x 4 dots per cell) over cell backgrounds. Static layers come from
:mod:`gcs.tui.scene` and are cached per view; a frame only adds the path, the marks and the
drone, and the drone moving redraws the one or two rows it left and entered. Keys and the mouse
zoom and pan; a click picks the nearest node.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from rich.segment import Segment
from rich.style import Style
from textual import events
from textual.binding import Binding, BindingType
from textual.geometry import Region
from textual.message import Message
from textual.reactive import reactive
from textual.strip import Strip
from textual.widget import Widget

from gcs.tui.scene import (
    Scene,
    StaticLayer,
    View,
    heading_arrow,
    iter_runs,
    path_segments,
    segment_bits,
    shade_index,
)

SHADES = ("#26303c", "#2e3a48", "#374555", "#415063", "#4c5d71", "#586a80", "#66798f", "#768aa1")
BASE_BG = "#0d141c"
NOFLY_BG = "#3b1016"
# Foreground kinds: index into FG.
(FG_NONE, FG_EDGE, FG_PATH, FG_HATCH, FG_STOP, FG_SOURCE, FG_DEST, FG_DRONE, FG_PICK,
 FG_BUSY) = range(10)
FG = ("#c0c8d0", "#2f4a5c", "#ffd23f", "#c8404c", "#ff9f1c", "#4cd964", "#ff4fd8", "#00e5ff",
      "#ffffff", "#ff3b30", "#9fb8ff")
FG_FLEET = 10  # the other drones of a fleet
HATCH = ord("╱")
STOP_GLYPH, SOURCE_GLYPH, DEST_GLYPH, PICK_GLYPH, BUSY_GLYPH = "●", "◉", "◎", "◌", "⊘"


@dataclass(frozen=True, slots=True)
class Drone:
    """Where the drone is drawn: local metres and compass heading."""

    x: float
    y: float
    heading_deg: float


@dataclass(frozen=True, slots=True)
class FleetMark:
    """A drone of a fleet: drawn as its heading's arrow with its label to the right."""

    label: str
    x: float
    y: float
    heading_deg: float


def scale_label(m_per_dot: float) -> str:
    """The map's scale: metres, or centimetres below one metre a dot (the testbed)."""
    if m_per_dot >= 0.995:
        return f"1 dot ≈ {m_per_dot:.1f} m"
    cm = m_per_dot * 100
    return f"1 dot ≈ {cm:.1f} cm" if cm < 9.95 else f"1 dot ≈ {cm:.0f} cm"


class _Styles:
    """Rich styles by (fg kind, bg index), built once."""

    def __init__(self) -> None:
        self._cache: dict[int, Style] = {}

    def get(self, key: int) -> Style:
        style = self._cache.get(key)
        if style is None:
            fg, bg = divmod(key, 16)
            bgc = BASE_BG if bg == 0 else NOFLY_BG if bg == 15 else SHADES[bg - 1]
            style = Style(color=FG[fg], bgcolor=bgc,
                          bold=fg in (FG_PATH, FG_DRONE, FG_STOP, FG_BUSY, FG_FLEET))
            self._cache[key] = style
        return style


def compose_frame(
    scene: Scene,
    static: StaticLayer,
    path_bits: np.ndarray,
    overlays: dict[tuple[int, int], tuple[str, int]],
) -> tuple[np.ndarray, np.ndarray]:
    """One frame's cells: the static layers, the path's dots and the glyph overlays, as code
    points and style keys (fg kind * 16 + bg index), row by column."""
    view = static.view
    rows, cols = view.rows, view.cols
    bits = np.where(path_bits > 0, path_bits, static.edge_bits)
    codes = np.where(bits > 0, 0x2800 + bits.astype(np.uint32), 0x20).astype(np.uint32)
    fg = np.where(path_bits > 0, FG_PATH, np.where(static.edge_bits > 0, FG_EDGE, FG_NONE))
    rr, cc = np.indices((rows, cols))
    hatch = static.nofly & (bits == 0) & ((rr + cc) % 3 == 0)
    codes = np.where(hatch, HATCH, codes).astype(np.uint32)
    fg = np.where(hatch, FG_HATCH, fg)
    bg = shade_index(static.height, scene.max_height, len(SHADES))
    bg = np.where((bg == 0) & static.nofly, 15, bg)
    for (c, r), (glyph, kind) in overlays.items():
        if 0 <= c < cols and 0 <= r < rows:
            codes[r, c] = ord(glyph)
            fg[r, c] = kind
    return codes, (fg * 16 + bg).astype(np.int64)


def row_strip(codes: np.ndarray, keys: np.ndarray, styles: _Styles) -> Strip:
    """One row of a frame as a strip: a segment per run of one style."""
    text = codes.astype("<u4").tobytes().decode("utf-32-le")
    segs = [Segment(text[a:b], styles.get(int(keys[a]))) for a, b in iter_runs(keys)]
    return Strip(segs, len(codes))


@dataclass(slots=True)
class _Frame:
    """A drawn frame: everything but the drone (cells and strips), and the drone's cell."""

    codes: np.ndarray
    keys: np.ndarray
    base: list[Strip]
    strips: list[Strip]
    drone: tuple[int, int, str] | None = None  # column, row, arrow


class MapView(Widget, can_focus=True):
    """The map canvas. Zoom with +/- or the wheel, pan with arrows or a drag, click to pick."""

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("plus,equals_sign", "zoom(1.5)", "Zoom in", key_display="+"),
        Binding("minus", "zoom(0.6667)", "Zoom out", key_display="-"),
        Binding("left", "pan(-8, 0)", "Pan", show=False),
        Binding("right", "pan(8, 0)", "Pan", show=False),
        Binding("up", "pan(0, -4)", "Pan", show=False),
        Binding("down", "pan(0, 4)", "Pan", show=False),
        Binding("0", "fit", "Fit map"),
    ]

    path: reactive[tuple[str, ...]] = reactive((), layout=False)
    stops: reactive[tuple[str, ...]] = reactive(())
    busy: reactive[tuple[str, ...]] = reactive(())  # pads busy now: no landing there
    source: reactive[str | None] = reactive(None)
    destination: reactive[str | None] = reactive(None)
    # Not repainted by itself: ``watch_drone`` redraws the rows the drone left and entered.
    drone: reactive[Drone | None] = reactive(None, repaint=False)
    fleet: reactive[tuple[FleetMark, ...]] = reactive(())

    class Picked(Message):
        """A node was clicked on the map."""

        def __init__(self, node: str) -> None:
            self.node = node
            super().__init__()

    def __init__(self, scene: Scene, *, id: str | None = None, classes: str | None = None) -> None:
        super().__init__(id=id, classes=classes)
        self.scene = scene
        self._view: View | None = None
        self._fitted = True
        self._static: StaticLayer | None = None
        self._path_bits: tuple[View, tuple[str, ...], np.ndarray] | None = None
        self._frame: _Frame | None = None
        self._styles = _Styles()
        self._drag: tuple[int, int, View] | None = None
        self._dragged = False

    # -- view ------------------------------------------------------------------------------------
    @property
    def view(self) -> View:
        """The current view, fitted to the widget's size on first use."""
        cols, rows = max(self.size.width, 1), max(self.size.height, 1)
        v = self._view
        if v is None or (self._fitted and (v.cols, v.rows) != (cols, rows)):
            v = self.scene.fit(cols, rows)
        elif (v.cols, v.rows) != (cols, rows):
            v = View(v.cx, v.cy, v.m_per_dot, cols, rows)
        if v != self._view:
            self._view = v
            self._static = None
            self._frame = None
        return v

    def set_view(self, view: View) -> None:
        """Show ``view`` (user zoom or pan): static layers are re-sampled."""
        self._view = view
        self._fitted = False
        self._static = None
        self._frame = None
        self._update_title()
        self.refresh()

    def _update_title(self) -> None:
        if self._view is not None:
            self.border_subtitle = scale_label(self._view.m_per_dot)

    def action_zoom(self, factor: float, col: int | None = None, row: int | None = None) -> None:
        """Zoom by ``factor`` keeping the given cell (default: the centre) fixed."""
        v = self.view
        scale = min(max(v.m_per_dot / factor, 1e-3), 1e5)
        if col is None or row is None:
            self.set_view(View(v.cx, v.cy, scale, v.cols, v.rows))
            return
        ax, ay = v.to_metres(col, row)
        cx = ax - (ax - v.cx) * scale / v.m_per_dot
        cy = ay - (ay - v.cy) * scale / v.m_per_dot
        self.set_view(View(cx, cy, scale, v.cols, v.rows))

    def action_pan(self, dcols: float, drows: float) -> None:
        """Move the view by a number of cells."""
        v = self.view
        self.set_view(View(v.cx + dcols * 2 * v.m_per_dot, v.cy - drows * 4 * v.m_per_dot,
                           v.m_per_dot, v.cols, v.rows))

    def action_fit(self) -> None:
        """Show the whole map."""
        self._fitted = True
        self._view = None
        self._static = None
        self._frame = None
        self.refresh()

    # -- reactive redraws ------------------------------------------------------------------------
    def _invalidate(self) -> None:
        self._frame = None
        self.refresh()

    def watch_path(self) -> None:
        self._path_bits = None
        self._invalidate()

    def watch_stops(self) -> None:
        self._invalidate()

    def watch_busy(self) -> None:
        self._invalidate()

    def watch_source(self) -> None:
        self._invalidate()

    def watch_destination(self) -> None:
        self._invalidate()

    def watch_drone(self) -> None:
        """Only the drone moved: redraw the rows it left and entered, if it changed cell or
        heading arrow (a map row is a few hundred segments; the drone is one cell)."""
        view = self.view  # first: a new view drops the frame
        f = self._frame
        if f is None or len(f.strips) != view.rows:
            self._invalidate()
            return
        before, after = f.drone, self._drone_cell()
        if after == before:
            return
        self._place_drone(f, after)
        rows = {at[1] for at in (before, after) if at is not None}
        self.refresh(*(Region(0, r, view.cols, 1) for r in rows))

    def watch_fleet(self) -> None:
        self._invalidate()

    # -- drawing ---------------------------------------------------------------------------------
    def redraw(self) -> list[Strip]:
        """Rebuild the frame now (static layers stay cached): what one telemetry update costs."""
        self._frame = None
        return self.frame()

    def frame(self) -> list[Strip]:
        """The current frame, rebuilding only the layers that changed."""
        view = self.view
        if self._frame is not None and len(self._frame.strips) == view.rows:
            return self._frame.strips
        if self._static is None or self._static.view != view:
            self._static = self.scene.static_layer(view)
            self._update_title()
        cached = self._path_bits
        if cached is None or cached[0] != view or cached[1] != self.path:
            bits = segment_bits(view, path_segments(self.scene, self.path))
            self._path_bits = cached = (view, self.path, bits)
        overlays: dict[tuple[int, int], tuple[str, int]] = {}
        self._mark(overlays, self.stops, STOP_GLYPH, FG_STOP)
        self._mark(overlays, self.busy, BUSY_GLYPH, FG_BUSY)  # over a stop: the conflict shows
        self._mark(overlays, [self.source] if self.source else [], SOURCE_GLYPH, FG_SOURCE)
        self._mark(overlays, [self.destination] if self.destination else [], DEST_GLYPH, FG_DEST)
        cells = [(view.cell_of(m.x, m.y), m) for m in self.fleet]
        for at, mark in cells:  # labels over the pads' marks, arrows over the labels
            if at is not None:
                for k, ch in enumerate(mark.label[:8], start=1):
                    overlays[(at[0] + k, at[1])] = (ch, FG_FLEET)
        for at, mark in cells:
            if at is not None:
                overlays[at] = (heading_arrow(mark.heading_deg), FG_FLEET)
        codes, keys = compose_frame(self.scene, self._static, cached[2], overlays)
        base = [row_strip(codes[r], keys[r], self._styles) for r in range(view.rows)]
        self._frame = _Frame(codes, keys, base, list(base))
        self._place_drone(self._frame, self._drone_cell())
        return self._frame.strips

    def _drone_cell(self) -> tuple[int, int, str] | None:
        """Where the drone is drawn in the current view, with its arrow; None out of view."""
        if self.drone is None:
            return None
        cell = self.view.cell_of(self.drone.x, self.drone.y)
        return None if cell is None else (cell[0], cell[1], heading_arrow(self.drone.heading_deg))

    def _place_drone(self, f: _Frame, at: tuple[int, int, str] | None) -> None:
        """Draw the drone at ``at`` over the frame ``f``, restoring the row it was on."""
        if f.drone is not None:
            r = f.drone[1]
            f.strips[r] = f.base[r]
        f.drone = at
        if at is not None:
            c, r, arrow = at
            codes, keys = f.codes[r].copy(), f.keys[r].copy()
            codes[c] = ord(arrow)
            keys[c] = FG_DRONE * 16 + keys[c] % 16
            f.strips[r] = row_strip(codes, keys, self._styles)

    def _mark(self, overlays: dict[tuple[int, int], tuple[str, int]], nodes: Sequence[str],
              glyph: str, kind: int) -> None:
        for n in nodes:
            if n in self.scene:
                cell = self.view.cell_of(*self.scene.position(n))
                if cell is not None:
                    overlays[cell] = (glyph, kind)

    def render_line(self, y: int) -> Strip:
        """Line API: one row of the cached frame."""
        frame = self.frame()
        if 0 <= y < len(frame):
            return frame[y]
        return Strip.blank(self.size.width)

    def on_resize(self, event: events.Resize) -> None:
        self._invalidate()

    # -- mouse -----------------------------------------------------------------------------------
    def on_mouse_scroll_up(self, event: events.MouseScrollUp) -> None:
        event.stop()
        self.action_zoom(1.25, event.x, event.y)

    def on_mouse_scroll_down(self, event: events.MouseScrollDown) -> None:
        event.stop()
        self.action_zoom(0.8, event.x, event.y)

    def on_mouse_down(self, event: events.MouseDown) -> None:
        self._drag = (event.screen_x, event.screen_y, self.view)
        self._dragged = False
        self.capture_mouse()

    def on_mouse_move(self, event: events.MouseMove) -> None:
        if self._drag is None:
            return
        x0, y0, v = self._drag
        dc, dr = event.screen_x - x0, event.screen_y - y0
        if dc or dr:
            self._dragged = True
            self.set_view(View(v.cx - dc * 2 * v.m_per_dot, v.cy + dr * 4 * v.m_per_dot,
                               v.m_per_dot, v.cols, v.rows))

    def on_mouse_up(self, event: events.MouseUp) -> None:
        self.release_mouse()
        dragged, self._drag = self._dragged, None
        if dragged:
            return
        x, y = self.view.to_metres(event.x, event.y)
        node = self.scene.nearest(x, y)
        if node is not None:
            self.post_message(self.Picked(node))
