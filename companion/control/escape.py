"""Deadlock detection and escape for the position level (issue 16; docs/deadlock.md).

A CLF-CBF-QP can stall on the boundary of the safe set when the goal lies behind an obstacle: the nominal
force points into the obstacle, the CBF row cancels its normal component, and what is left does not move the
vehicle (Reis, Aguiar & Tabuada, IEEE L-CSS 2021; Tan & Dimarogonas, Automatica 2024: such boundary
equilibria exist where the nominal direction is anti-parallel to the barrier's gradient, and can be
asymptotically stable). This module changes only the *nominal* objective, the reference handed to the
position level; the orientation QP, its CBF rows and their verification are untouched, so every safety
guarantee and check of the controller holds whatever the escape asks for.

Detection (every step): a *stall* is declared when, over the last ``window_s`` seconds, the distance to the
reference shrank by less than ``min_progress_m``, the vehicle is farther than ``min_distance_m`` from it, the
reference moved no faster than ``max_reference_speed_m_s`` throughout, and a CBF row was binding (worst row
margin ≤ ``BIND_TOL``) on at least half of the window's steps. (A fast reference that runs behind an obstacle
comes out by itself, as in the paper's scenarios (b) and (c); the undesired equilibria of the papers are those
of a fixed or slow goal.)

Resolution (``enabled``): boundary following round the union of inflated disks, in one sense chosen at the
stall. Disk j is inflated to ``R_j = sqrt(β_j b_j² + k1σ_j) + clearance_m`` (the set the barrier excludes,
{ĝ < 0}, lies inside the disk of radius sqrt(β b² + k1σ), since |σ| ≤ k1σ). The reference becomes a
*carrot*: the point ``lead_m`` ahead of the vehicle along that union's boundary (velocity and acceleration
those of the disk it lies on, zero jerk). The sense is the one with the shorter way round to a point that sees
the goal (searched along the whole boundary at most), where a way that passes below ``ground_y_m +
clearance_m`` is not allowed; other disks met on the way (a pocket) are followed in the same sense, like a bug
algorithm. The escape ends as soon as the straight
segment from the vehicle to the *true* reference clears every disk of radius ``sqrt(β b² + k1σ) +
clearance_m / 2`` (so also when a moving reference comes out from behind the obstacle), but not before
``window_s`` has passed, or after ``max_duration_s`` (then the stall detector starts afresh).

Pure: no clocks (time comes in as ``t_s``), no YAML.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Sequence

from companion.control.barrier import ObstacleState
from companion.control.reference import RefSample
from companion.control.settings import EscapeSettings

# A CBF row "binds" when its margin A_F F + A_M M − rhs on the input returned is at most this (units of ĥ̇;
# an active row of the QP sits at 0 up to round-off, ~1e-14 here).
BIND_TOL = 1e-6

# March step along the boundary (m) and the longest way round considered when choosing the sense (m).
_MARCH_STEP_M = 0.05
_MAX_WAY_M = 200.0


def escape_settings_problems(s: EscapeSettings) -> list[tuple[str, object, str, str]]:
    """(key, value, problem, allowed) for every value out of its range."""
    out = []
    for key, lo, lo_open in (("window_s", 0.0, True), ("min_progress_m", 0.0, False), ("min_distance_m", 0.0, False),
                             ("clearance_m", 0.0, True), ("lead_m", 0.0, True), ("max_duration_s", 0.0, True),
                             ("max_reference_speed_m_s", 0.0, False)):
        v = getattr(s, key)
        ok = isinstance(v, (int, float)) and math.isfinite(v) and (v > lo if lo_open else v >= lo)
        if not ok:
            out.append((f"escape.{key}", v, "out of range", f"{'(' if lo_open else '['}{lo:g}, inf)"))
    if not isinstance(s.enabled, bool):
        out.append(("escape.enabled", s.enabled, "must be a boolean", "true, false"))
    return out


def segment_blocked(px: float, py: float, gx: float, gy: float, cx: float, cy: float, radius_m: float) -> bool:
    """Whether the segment from p to g passes closer than ``radius_m`` to c *between* its ends, and closer than
    either end: a disk that contains an end (the vehicle pressed to it, or a goal near it) blocks only if the
    segment dips towards its centre."""
    dx = gx - px
    dy = gy - py
    L2 = dx * dx + dy * dy
    if L2 <= 0.0:
        return False
    u = ((cx - px) * dx + (cy - py) * dy) / L2
    if u <= 0.0 or u >= 1.0:
        return False  # the nearest point is an end: the segment moves away from c from there
    qx = px + u * dx - cx
    qy = py + u * dy - cy
    r = min(radius_m, math.hypot(px - cx, py - cy), math.hypot(gx - cx, gy - cy))
    return qx * qx + qy * qy < r * r


class _Disk:
    __slots__ = ("cx", "cy", "vx", "vy", "ax", "ay", "R", "R_leave", "core")

    def __init__(self, ob: ObstacleState, extra_m2: float, beta: float, clearance_m: float) -> None:
        b = ob.radius_m
        self.core = math.sqrt(max(beta * b * b + extra_m2, 0.0))
        self.cx, self.cy = ob.center_m
        self.vx, self.vy = ob.velocity_m_s
        self.ax, self.ay = ob.accel_m_s2
        self.R = self.core + clearance_m
        self.R_leave = self.core + 0.5 * clearance_m


class Escape:
    """Stall detector and escape reference. ``barrier_params``: (β, k1σ) per obstacle, in the controller's
    order (k1σ = 0 for σ ≡ 0); ``ground_y_m``: the ground plane, or None."""

    def __init__(self, settings: EscapeSettings, barrier_params: Sequence[tuple[float, float]],
                 ground_y_m: float | None = None) -> None:
        problems = escape_settings_problems(settings)
        if problems:
            key, value, problem, allowed = problems[0]
            raise ValueError(f"controller config {key} = {value!r}: {problem} (allowed: {allowed})")
        self.settings = settings
        # the detector's settings as plain attributes: reference() and observe() run every control step
        self._window_s = settings.window_s
        self._min_progress_m = settings.min_progress_m
        self._min_distance_m = settings.min_distance_m
        self._max_reference_speed_m_s = settings.max_reference_speed_m_s
        self._params = [(float(b), max(float(k), 0.0)) for b, k in barrier_params]
        self.ground_y_m = None if ground_y_m is None else float(ground_y_m)
        self.reset()

    def reset(self) -> None:
        self._hist: deque[tuple[float, float, bool, bool]] = deque()  # (t, distance, binding, reference fast)
        self._n_binding = 0  # entries of _hist with a binding row
        self._n_fast = 0  # entries of _hist with the reference faster than max_reference_speed_m_s
        self._pending: tuple[float, float, float] | None = None
        self.stalled = False  # a stall is being handled (escape on) or was detected (escape off)
        self.escaping = False  # the reference handed out is the carrot
        self._t_start = 0.0
        self._sense = 1
        self._disk = 0
        self.stall_events = 0
        self.stall_steps = 0

    # -- per step --------------------------------------------------------------------------------
    def reference(self, t_s: float, px: float, py: float, ref: RefSample,
                  obstacles: Sequence[ObstacleState]) -> RefSample:
        """The reference for the position level at ``t_s``: ``ref`` itself, or the escape's carrot."""
        s = self.settings
        gx, gy = ref.position_m
        d = math.hypot(px - gx, py - gy)
        if not math.isfinite(d):
            self._pending = None
            return ref  # the controller rejects this step
        vr = ref.velocity_m_s
        self._pending = (t_s, d, math.hypot(vr[0], vr[1]))
        if not obstacles:
            return ref
        if self.stalled:
            if not self._finite(obstacles):
                return ref  # a bad obstacle state: the controller rejects the step
            disks = self._disks(obstacles)
            elapsed = t_s - self._t_start
            clear = not any(segment_blocked(px, py, gx, gy, k.cx, k.cy, k.R_leave) for k in disks)
            if (clear and elapsed >= s.window_s) or elapsed > s.max_duration_s or (
                    not s.enabled and self._progress_resumed()):
                self._end()
            else:
                self.stall_steps += 1
                if not s.enabled:
                    return ref
                return self._carrot(px, py, disks)
        elif (len(self._hist) >= 2 and t_s - self._hist[0][0] >= self._window_s  # (the window is not yet full)
              and self._stall_now(t_s) and self._finite(obstacles)):
            self.stalled = True
            self.stall_events += 1
            self.stall_steps += 1
            self._t_start = t_s
            if not s.enabled:
                return ref
            disks = self._disks(obstacles)
            self._disk = min(range(len(disks)), key=lambda j: math.hypot(px - disks[j].cx, py - disks[j].cy) - disks[j].core)
            self._sense = self._choose_sense(px, py, gx, gy, disks)
            self.escaping = True
            return self._carrot(px, py, disks)
        return ref

    def observe(self, binding: bool) -> None:
        """After the step: whether a CBF row was binding on the input returned."""
        p = self._pending
        if p is None:
            return
        self._pending = None
        t = p[0]
        binding = bool(binding)
        fast = p[2] > self._max_reference_speed_m_s
        h = self._hist
        h.append((t, p[1], binding, fast))
        if binding:
            self._n_binding += 1
        if fast:
            self._n_fast += 1
        cutoff = t - self._window_s
        while len(h) > 2 and h[1][0] <= cutoff:
            old = h.popleft()
            if old[2]:
                self._n_binding -= 1
            if old[3]:
                self._n_fast -= 1

    # -- detection -------------------------------------------------------------------------------
    def _stall_now(self, t_s: float) -> bool:
        h = self._hist
        p = self._pending
        if len(h) < 2 or p is None:
            return False
        t0, d0 = h[0][0], h[0][1]
        if t_s - t0 < self._window_s:
            return False
        d = p[1]
        if d <= self._min_distance_m or d0 - d >= self._min_progress_m:
            return False
        if p[2] > self._max_reference_speed_m_s or self._n_fast:
            return False
        return 2 * self._n_binding >= len(h)

    def _progress_resumed(self) -> bool:
        h = self._hist
        if len(h) < 2 or self._pending is None:
            return False
        return (h[0][1] - self._pending[1] >= self.settings.min_progress_m
                or self._pending[1] <= self.settings.min_distance_m)

    def _end(self) -> None:
        self.stalled = False
        self.escaping = False
        self._hist.clear()  # the detector starts afresh: a new window must fill
        self._n_binding = self._n_fast = 0

    # -- geometry --------------------------------------------------------------------------------
    def _disks(self, obstacles: Sequence[ObstacleState]) -> list[_Disk]:
        c = self.settings.clearance_m
        return [_Disk(o, k1, beta, c) for o, (beta, k1) in zip(obstacles, self._params)]

    @staticmethod
    def _finite(obstacles: Sequence[ObstacleState]) -> bool:
        return all(math.isfinite(o.center_m[0] + o.center_m[1] + o.velocity_m_s[0] + o.velocity_m_s[1]
                                 + o.accel_m_s2[0] + o.accel_m_s2[1] + o.radius_m) for o in obstacles)

    def _march(self, px: float, py: float, disks: list[_Disk], j: int, sense: int, length_m: float,
               goal: tuple[float, float] | None = None) -> tuple[float, float, int, float, bool]:
        """Walk ``length_m`` along the boundary of the union of disks (radius R), from the vehicle's projection
        on disk j, in ``sense`` (+1 counter-clockwise). Returns (x, y, disk, way walked, ground hit); with
        ``goal``, stops at the first point that sees it."""
        dk = disks[j]
        phi = math.atan2(py - dk.cy, px - dk.cx)
        x = dk.cx + dk.R * math.cos(phi)
        y = dk.cy + dk.R * math.sin(phi)
        # a start inside another disk: start on that one (at most once per disk)
        for _ in range(len(disks)):
            k = self._inside(x, y, disks, j)
            if k < 0:
                break
            j = k
            dk = disks[j]
            phi = math.atan2(y - dk.cy, x - dk.cx)
            x = dk.cx + dk.R * math.cos(phi)
            y = dk.cy + dk.R * math.sin(phi)
        ground = self.ground_y_m
        floor = None if ground is None else ground + self.settings.clearance_m
        way = 0.0
        while way < length_m:
            if goal is not None and not any(segment_blocked(x, y, goal[0], goal[1], k.cx, k.cy, k.R_leave)
                                            for k in disks):
                return x, y, j, way, False
            step = min(_MARCH_STEP_M, length_m - way)
            phi += sense * step / dk.R
            x = dk.cx + dk.R * math.cos(phi)
            y = dk.cy + dk.R * math.sin(phi)
            k = self._inside(x, y, disks, j)
            if k >= 0:
                j = k
                dk = disks[j]
                phi = math.atan2(y - dk.cy, x - dk.cx)
                x = dk.cx + dk.R * math.cos(phi)
                y = dk.cy + dk.R * math.sin(phi)
            way += step
            if floor is not None and y < floor:
                return x, y, j, way, True
        return x, y, j, way, False

    @staticmethod
    def _inside(x: float, y: float, disks: list[_Disk], j: int) -> int:
        for k, dk in enumerate(disks):
            if k != j and (x - dk.cx) ** 2 + (y - dk.cy) ** 2 < dk.R * dk.R * (1.0 - 1e-9):
                return k
        return -1

    def _choose_sense(self, px: float, py: float, gx: float, gy: float, disks: list[_Disk]) -> int:
        """The sense with the shorter way round to a point that sees the goal, plus the straight rest; a way that
        goes below the ground (plus clearance) or never sees the goal within _MAX_WAY_M is not taken."""
        best = (math.inf, 1)
        # the union's boundary is no longer than the sum of the circles: beyond that the way only repeats
        longest = min(_MAX_WAY_M, 1.05 * sum(2.0 * math.pi * k.R for k in disks))
        for sense in (1, -1):
            x, y, _, way, hit = self._march(px, py, disks, self._disk, sense, longest, (gx, gy))
            cost = math.inf if hit or way >= longest else way + math.hypot(gx - x, gy - y)
            if cost < best[0]:
                best = (cost, sense)
        return best[1]

    def _carrot(self, px: float, py: float, disks: list[_Disk]) -> RefSample:
        # the disk being followed: the one whose inflated boundary is nearest (hysteresis-free: the march itself
        # moves on to the next disk of the union when the way enters it)
        j = min(range(len(disks)), key=lambda k: math.hypot(px - disks[k].cx, py - disks[k].cy) - disks[k].R)
        x, y, k, _, _ = self._march(px, py, disks, j, self._sense, self.settings.lead_m)
        self._disk = k
        dk = disks[k]
        return RefSample((x, y), (dk.vx, dk.vy), (dk.ax, dk.ay))
