"""Navigation for the Tello backend: the drone's estimate in the map's local frame and the legs
that take it to a target.

The test-bed frame is map metres times ``scale`` (``opts.tello_cm_per_m``). In the ``rotate``
mode (the seed paper's) a leg is a turn to face the next node (``cw``/``ccw`` 1..180) and a
straight ``forward`` in steps of at most 500 cm, a climb before the straight and a descent after
it, so the drone stays at or above the line-of-sight segment. The ``go`` mode flies ``go x y z
speed`` instead, relative to the mission pad in view (``go x y z speed mN``) when there is one.
Over a mission pad the drone re-centres with ``go 0 0 z speed mN``.

Position is dead-reckoned from the commands and corrected from the mission pad in view; height
comes from the state's ``h`` over the roof it took off from, heading from ``yaw``.
"""

from __future__ import annotations

import math
import time

from links.tello_link import TelloLink
from links.tello_sdk import (
    ASSUMED_YAW_DPS,
    MAX_STEP_CM,
    MIN_STEP_CM,
    Pads,
    Point,
    State,
    changed,
    move_time,
    pad_fix,
    predict,
    split_go,
    split_steps,
    turned,
    wrap180,
)
from links.vehicle import LinkError


class TelloNav:
    """Where the drone is (local metres, heading) and how it flies a leg over ``link``."""

    def __init__(
        self, link: TelloLink, start: Point, *, scale: float, speedup: float,
        heading_deg: float, recentre_cm: float,
    ) -> None:
        self.link = link
        self.scale = scale
        self.speedup = speedup
        self.heading_deg0 = heading_deg
        self.recentre_cm = recentre_cm
        self.pads: Pads = {}
        self.pos = list(start)
        self.ground_z = start[2]
        self.below = start[2]  # the surface under the drone, from the ToF when flying
        self.z_ref = start[2]
        self.heading = heading_deg % 360.0
        self.yaw0: int | None = None
        self.leg: tuple[list[float], Point, float, float] | None = None
        self.speed_set: int | None = None

    # ------------------------------------------------------------------------ the estimate

    def fix(self, s: State) -> tuple[int, float, float, float] | None:
        """The known mission pad in view in ``s`` and the drone's cm over it."""
        return pad_fix(s, self.pads)

    def pad_at(self, x: float, y: float) -> int | None:
        """The mission pad under local (x, y), within 30 test-bed cm."""
        for mid, (px, py, _) in self.pads.items():
            if math.hypot(x - px, y - py) * self.scale <= 30.0:
                return mid
        return None

    def pad_seen(self) -> int | None:
        """The known mission pad in the latest state packet."""
        fix = self.fix(self.link.state)
        return fix[0] if fix else None

    def localise(self) -> None:
        """On the ground before the first flight: stand where the mission pad in view says."""
        fix = self.fix(self.link.state)
        if fix is None:
            return
        mid, x, y, _ = fix
        px, py, pz = self.pads[mid]
        self.pos = [px + x / self.scale, py + y / self.scale, pz]
        self.ground_z = self.z_ref = pz

    def track_below(self, s: State) -> None:
        """In the air: the surface below is the height minus the ToF (it clamps near ground)."""
        if float(s.get("tof", 0)) > 20:
            self.below = self.z_ref + (float(s.get("h", 0)) - float(s.get("tof", 0))) / self.scale

    def follow(self, s: State, *, on_ground: bool, aloft: bool) -> None:
        """Heading from yaw, position from the mission pad in view, height from ``h``."""
        if self.yaw0 is not None and "yaw" in s:
            self.heading = (self.heading_deg0 + float(s["yaw"]) - self.yaw0) % 360.0
        fix = self.fix(s)
        if fix is not None:
            mid, x, y, _ = fix
            px, py, pz = self.pads[mid]
            self.pos[0], self.pos[1] = px + x / self.scale, py + y / self.scale
            if on_ground:
                self.ground_z = pz
                self.pos[2] = pz
        if aloft:
            self.pos[2] = self.z_ref + float(s.get("h", 0)) / self.scale

    def touched_down(self, ground: float) -> None:
        """On the ground at height ``ground``; the next flight sets its speed again."""
        self.ground_z = ground
        self.pos[2] = ground
        self.speed_set = None

    def position_now(self) -> Point:
        """The estimate, moved along a leg in progress by the time elapsed."""
        leg = self.leg
        if leg is None or leg[3] <= 0:
            return (self.pos[0], self.pos[1], self.pos[2])
        start, end, t0, dur = leg
        f = min(max((time.monotonic() - t0) / dur, 0.0), 1.0)
        return (start[0] + (end[0] - start[0]) * f, start[1] + (end[1] - start[1]) * f,
                start[2] + (end[2] - start[2]) * f)

    def _advance(self, fwd: float, right: float, up: float) -> None:
        h = math.radians(self.heading)
        self.pos[0] += (fwd * math.sin(h) + right * math.cos(h)) / self.scale
        self.pos[1] += (fwd * math.cos(h) - right * math.sin(h)) / self.scale
        self.pos[2] += up / self.scale

    def _predict(self, cmd: str, pos: Point) -> Point:
        return predict(cmd, pos, self.heading, self.pads, self.scale)

    def _moved(self, a: State, cmd: str, start: Point) -> bool | None:
        """Did ``cmd`` run? Judged on the mission pad in view after it; None: unknown."""
        after = self.fix(a)
        if after is None:
            return None
        mid, x, y, _ = after
        px, py, _ = self.pads[mid]
        here = (px + x / self.scale, py + y / self.scale)
        goal = self._predict(cmd, start)
        if math.dist(here, goal[:2]) * self.scale <= 25.0:
            return True
        if math.dist(here, start[:2]) * self.scale <= 5.0:
            return False
        return None

    # ------------------------------------------------------------------------------- legs

    async def fly_rotate(self, target: Point, speed: int, tol_cm: float) -> None:
        """Climb, face the target, ``forward`` in steps of at most 500 cm, then descend."""
        dx = (target[0] - self.pos[0]) * self.scale
        dy = (target[1] - self.pos[1]) * self.scale
        dz = (target[2] - self.pos[2]) * self.scale
        horiz = math.hypot(dx, dy)
        if dz > 0:
            await self.vertical(dz, tolerance_cm=min(tol_cm, 5.0))
        if horiz >= min(tol_cm, MIN_STEP_CM):
            await self._face(math.degrees(math.atan2(dx, dy)))
            await self._set_speed(speed)
            for step in split_steps(horiz, first=-1):
                word = "forward" if step > 0 else "back"
                await self._move(f"{word} {abs(step)}", abs(step), speed)
                self._advance(step, 0, 0)
        if dz < 0:
            await self.vertical(dz, tolerance_cm=min(tol_cm, 5.0))

    async def fly_go(self, target: Point, speed: int, tol_cm: float) -> None:
        """``go`` relative to the mission pad in view if it can reach, else body-frame steps."""
        pad = self.pad_seen()
        if pad is not None:
            px, py, pz = self.pads[pad]
            rel = tuple(round((t - p) * self.scale) for t, p in zip(target, (px, py, pz),
                                                                     strict=True))
            if (all(abs(c) <= MAX_STEP_CM for c in rel)
                    and not all(abs(c) <= MIN_STEP_CM for c in rel)):
                cmd = f"go {rel[0]} {rel[1]} {rel[2]} {speed} m{pad}"
                dist = math.dist(self.pos, target) * self.scale
                await self._move(cmd, dist, speed)
                self.pos = [px + rel[0] / self.scale, py + rel[1] / self.scale,
                            pz + rel[2] / self.scale]
                return
        dx = (target[0] - self.pos[0]) * self.scale
        dy = (target[1] - self.pos[1]) * self.scale
        dz = (target[2] - self.pos[2]) * self.scale
        if math.sqrt(dx * dx + dy * dy + dz * dz) < min(tol_cm, MIN_STEP_CM):
            return
        h = math.radians(self.heading)
        fwd = dx * math.sin(h) + dy * math.cos(h)
        left = -(dx * math.cos(h) - dy * math.sin(h))
        for sx, sy, sz in split_go((fwd, left, dz)):
            await self._move(f"go {sx} {sy} {sz} {speed}", math.sqrt(sx * sx + sy * sy + sz * sz),
                             speed)
            self._advance(sx, -sy, sz)

    async def recentre(self, mid: int, speed: int, *, always: bool) -> None:
        """``go 0 0 z speed mN`` over pad ``mid`` when it is in view and the drone is off-centre."""
        state = await self.link.fresh_state()
        if int(state.get("mid", -1)) != mid:
            return
        off = math.hypot(float(state.get("x", 0)), float(state.get("y", 0)))
        height = round(float(state.get("z", 0)))
        if (not always and off <= self.recentre_cm) or height <= MIN_STEP_CM:
            return
        height = min(height, MAX_STEP_CM)
        await self._move(f"go 0 0 {height} {speed} m{mid}", max(off, 1.0), speed)
        px, py, pz = self.pads[mid]
        self.pos = [px, py, pz + height / self.scale]

    async def vertical(self, dz_cm: float, *, tolerance_cm: float) -> None:
        """``up``/``down`` by ``dz_cm`` in legal steps, each checked on ``h`` if lost."""
        if abs(dz_cm) < tolerance_cm:
            return
        for step in split_steps(dz_cm):
            word = "up" if step > 0 else "down"

            def expect(b: State, a: State, s: int = step) -> bool | None:
                return changed(b, a, "h", s, 10.0)

            await self.link.control(f"{word} {abs(step)}", move_time(abs(step), 50.0),
                                    min_s=0.3 * abs(step) / 100.0, expect=expect)
            self.pos[2] += step / self.scale

    async def _face(self, bearing: float) -> None:
        delta = round(wrap180(bearing - self.heading))
        if delta == 0:
            return
        word = "cw" if delta > 0 else "ccw"
        await self.link.control(
            f"{word} {abs(delta)}", move_time(abs(delta), ASSUMED_YAW_DPS / 3.0),
            min_s=0.3 * abs(delta) / 360.0,
            expect=lambda b, a: turned(b, a, delta),
        )
        self.heading = (self.heading + delta) % 360.0

    async def _set_speed(self, speed: int) -> None:
        if self.speed_set != speed:
            await self.link.setting(f"speed {speed}")
            self.speed_set = speed

    async def _move(self, cmd: str, dist_cm: float, speed: int) -> None:
        """A horizontal move: timeout by length and speed; checked on the pad in view if lost."""
        before = (self.pos[0], self.pos[1], self.pos[2])
        self.leg = (list(before), self._predict(cmd, before), time.monotonic(),
                    dist_cm / speed / self.speedup)
        try:
            await self.link.control(cmd, move_time(dist_cm, speed),
                                    min_s=0.3 * dist_cm / speed,
                                    expect=lambda b, a: self._moved(a, cmd, before))
        except LinkError:
            # cut short (hold, auto-land) or refused at once: where the elapsed time puts it
            self.pos = list(self.position_now())
            raise
        finally:
            self.leg = None
