"""Scripted robot motions: analytic, continuous-time trajectories built from segments.

A :class:`Trajectory` is a sequence of segments, each a closed-form function of time, so the
pose and velocity can be evaluated at any times (vectorised) and a recording can sample odometry
and camera at their own rates and clocks. Segment kinds:

- ``straight``, ``arc_left``, ``arc_right``: driving at cruise speed with curvature 0, > 0, < 0;
- ``accelerate`` / ``brake``: straight, speed ramping 0 -> cruise / cruise -> 0 (inserted
  before and after driving, so the speed is continuous everywhere);
- ``stop``: standing still; ``turn_in_place``: yaw changes, position fixed;
- ``reverse``: a short backwards move (forward speed < 0), from rest to rest;
- ``gap``: driving straight while nothing is recorded (:meth:`Trajectory.recorded` is False), so
  extraction sees a time gap and cuts the trajectory there.

Speed and yaw-rate profiles are raised-cosine ramps and bumps: speed is continuous across every
segment boundary and pose is continuous everywhere. The world is the x/y ground plane, yaw CCW
from +x (docs/DESIGN.md conventions). A planner draws segments from a seeded generator, keeping
the robot inside a disc (the landmark field) and, given a clearance function (e.g.
:meth:`gemnav_data.synthetic.world.World.clearance_m`), away from obstacles.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

from gemnav_data.errors import GemNavDataError
from gemnav_data.geometry import wrap_angle

F64 = NDArray[np.float64]
ClearanceFn = Callable[[F64], F64]
SegmentKind = Literal["straight", "arc_left", "arc_right", "accelerate", "brake", "stop",
                      "turn_in_place", "reverse", "gap"]
# Kinds a trajectory of at least MIN_FULL_DURATION_S always contains.
REQUIRED_KINDS: tuple[SegmentKind, ...] = ("straight", "arc_left", "arc_right", "stop",
                                           "turn_in_place", "reverse", "gap")
_DRIVING = ("straight", "arc_left", "arc_right", "gap")
_FROM_REST = ("stop", "turn_in_place", "reverse")
MIN_FULL_DURATION_S = 60.0
# Driving runs are shortened on successive retries before the planner gives up and turns.
_RETRY_SCALE = (1.0, 0.8, 0.6, 0.45, 0.35, 0.25)


@dataclass(frozen=True)
class MotionConfig:
    """Planner settings (ranges are drawn uniformly per segment or per trajectory)."""

    cruise_speed_mps: tuple[float, float] = (0.8, 1.4)
    # The robot stays inside this disc around the origin (m).
    arena_radius_m: float = 25.0
    # ... and at least this far from any obstacle surface (m), when a clearance is given.
    min_clearance_m: float = 0.7
    straight_s: tuple[float, float] = (3.0, 8.0)
    arc_s: tuple[float, float] = (3.0, 6.0)
    arc_radius_m: tuple[float, float] = (3.0, 12.0)
    stop_s: tuple[float, float] = (2.0, 4.0)
    turn_rad: tuple[float, float] = (0.8, 2.6)
    turn_rate_radps: float = 0.7
    reverse_m: tuple[float, float] = (0.5, 1.2)
    reverse_peak_mps: float = 0.4
    ramp_s: float = 1.5
    # A gap must outlast every profile's max_time_gap_s (1.0 s SCAND, 1.5 s TokenWalker).
    gap_s: tuple[float, float] = (2.5, 4.0)

    def validate(self) -> None:
        problems = []
        for name in ("cruise_speed_mps", "straight_s", "arc_s", "arc_radius_m", "stop_s",
                     "turn_rad", "reverse_m", "gap_s"):
            lo, hi = getattr(self, name)
            if not 0.0 < lo <= hi:
                problems.append(f"{name} must satisfy 0 < low <= high, got {(lo, hi)!r}")
        for name in ("arena_radius_m", "turn_rate_radps", "reverse_peak_mps", "ramp_s"):
            if not getattr(self, name) > 0.0:
                problems.append(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.min_clearance_m < 0.0:
            problems.append(f"min_clearance_m must be >= 0, got {self.min_clearance_m!r}")
        if problems:
            raise GemNavDataError("MotionConfig: " + "; ".join(problems))


@dataclass(frozen=True)
class Segment:
    """One closed-form piece: speed ``v0 + (v1 - v0) ramp(u) + peak bump(u)``, u = tau / T.

    Driving kinds follow curvature ``curvature_per_m`` (heading = yaw0 + curvature * s); a
    turn in place rotates by ``dyaw_rad`` with position fixed.
    """

    kind: SegmentKind
    t0_s: float
    duration_s: float
    x0_m: float
    y0_m: float
    yaw0_rad: float  # unwrapped
    curvature_per_m: float = 0.0
    v0_mps: float = 0.0
    v1_mps: float = 0.0
    peak_mps: float = 0.0
    dyaw_rad: float = 0.0
    recorded: bool = True


class MotionState(NamedTuple):
    """Pose and velocity at given times; arrays of the times' shape. Yaw wrapped to [-pi, pi)."""

    x_m: F64
    y_m: F64
    yaw_rad: F64
    speed_mps: F64  # signed forward speed (< 0 reversing)
    vx_mps: F64  # world-frame velocity
    vy_mps: F64
    yaw_rate_radps: F64


def _evaluate(seg: dict[str, F64], is_turn: NDArray[np.bool_], tau: F64) -> tuple[F64, ...]:
    """Closed-form state of segments (arrays gathered per sample) at local times tau."""
    big_t = seg["T"]
    u = np.clip(tau / big_t, 0.0, 1.0)
    v0, v1, peak, kappa = seg["v0"], seg["v1"], seg["peak"], seg["kappa"]
    ramp = 0.5 * (1.0 - np.cos(np.pi * u))
    bump = 0.5 * (1.0 - np.cos(2.0 * np.pi * u))
    speed = v0 + (v1 - v0) * ramp + peak * bump
    s = (v0 * tau + (v1 - v0) * (0.5 * tau - big_t * np.sin(np.pi * u) / (2.0 * np.pi))
         + peak * (0.5 * tau - big_t * np.sin(2.0 * np.pi * u) / (4.0 * np.pi)))
    yaw0 = seg["yaw0"]
    heading = yaw0 + kappa * s
    curved = np.abs(kappa) > 1e-9
    k_safe = np.where(curved, kappa, 1.0)
    x = seg["x0"] + np.where(curved, (np.sin(heading) - np.sin(yaw0)) / k_safe, s * np.cos(yaw0))
    y = seg["y0"] + np.where(curved, (np.cos(yaw0) - np.cos(heading)) / k_safe, s * np.sin(yaw0))
    turn_yaw = yaw0 + seg["dyaw"] * (u - np.sin(2.0 * np.pi * u) / (2.0 * np.pi))
    turn_rate = seg["dyaw"] / big_t * (1.0 - np.cos(2.0 * np.pi * u))
    yaw = np.where(is_turn, turn_yaw, heading)
    x = np.where(is_turn, seg["x0"], x)
    y = np.where(is_turn, seg["y0"], y)
    speed = np.where(is_turn, 0.0, speed)
    rate = np.where(is_turn, turn_rate, kappa * speed)
    return x, y, yaw, speed, speed * np.cos(yaw), speed * np.sin(yaw), rate


_FIELDS = {"T": "duration_s", "x0": "x0_m", "y0": "y0_m", "yaw0": "yaw0_rad",
           "kappa": "curvature_per_m", "v0": "v0_mps", "v1": "v1_mps", "peak": "peak_mps",
           "dyaw": "dyaw_rad"}


@dataclass(frozen=True)
class Trajectory:
    """A scripted motion on [0, duration_s]; evaluate with :meth:`state`."""

    segments: tuple[Segment, ...]
    duration_s: float

    def _arrays(self) -> dict[str, F64]:
        return {k: np.array([getattr(s, f) for s in self.segments]) for k, f in _FIELDS.items()}

    def segment_index(self, t_s: NDArray[np.floating] | float) -> NDArray[np.int64]:
        """Index of the segment active at each time (a boundary belongs to the later one)."""
        t = np.asarray(t_s, np.float64)
        if np.any(t < -1e-9) or np.any(t > self.duration_s + 1e-9):
            raise GemNavDataError(
                f"Trajectory: times must lie in [0, {self.duration_s}] s, got "
                f"[{t.min()}, {t.max()}]; sample inside the trajectory's duration"
            )
        t0 = np.array([s.t0_s for s in self.segments])
        return np.clip(np.searchsorted(t0, t, side="right") - 1, 0, len(t0) - 1)

    def state(self, t_s: NDArray[np.floating] | float) -> MotionState:
        """Pose and velocity at times ``t_s`` (s from the start), any shape, vectorised."""
        t = np.asarray(t_s, np.float64)
        i = self.segment_index(t)
        arr = self._arrays()
        seg = {k: v[i] for k, v in arr.items()}
        is_turn = np.array([s.kind == "turn_in_place" for s in self.segments])[i]
        tau = t - np.array([s.t0_s for s in self.segments])[i]
        x, y, yaw, speed, vx, vy, rate = _evaluate(seg, is_turn, tau)
        return MotionState(x, y, wrap_angle(yaw), speed, vx, vy, rate)

    def recorded(self, t_s: NDArray[np.floating] | float) -> NDArray[np.bool_]:
        """Whether a recorder is on at each time (False inside ``gap`` segments)."""
        rec = np.array([s.recorded for s in self.segments])
        return rec[self.segment_index(t_s)]

    def gaps_s(self) -> tuple[tuple[float, float], ...]:
        """Half-open [start, end) intervals (s) in which nothing is recorded."""
        out: list[tuple[float, float]] = []
        for s in self.segments:
            if s.recorded or s.t0_s >= self.duration_s:
                continue
            end = min(s.t0_s + s.duration_s, self.duration_s)
            if out and abs(out[-1][1] - s.t0_s) < 1e-9:
                out[-1] = (out[-1][0], end)
            else:
                out.append((s.t0_s, end))
        return tuple(out)

    def kinds(self) -> tuple[SegmentKind, ...]:
        """Kinds of the segments that start before the end of the trajectory, in order."""
        return tuple(s.kind for s in self.segments if s.t0_s < self.duration_s)


class _Planner:
    """Draws segments one at a time, rejecting those that leave the arena or hit obstacles."""

    def __init__(self, rng: np.random.Generator, cfg: MotionConfig,
                 clearance: ClearanceFn | None) -> None:
        self.rng, self.cfg, self.clearance = rng, cfg, clearance
        self.cruise = float(rng.uniform(*cfg.cruise_speed_mps))
        self.segments: list[Segment] = []
        self.t, self.speed = 0.0, 0.0
        self.x = self.y = self.yaw = 0.0

    def free(self, xy: F64) -> bool:
        inside = np.hypot(xy[:, 0], xy[:, 1]) <= self.cfg.arena_radius_m
        if not inside.all():
            return False
        return self.clearance is None or bool(
            np.all(self.clearance(xy) >= self.cfg.min_clearance_m))

    def start(self) -> None:
        r = self.cfg.arena_radius_m
        for _ in range(200):
            xy = self.rng.uniform(-0.6 * r, 0.6 * r, (1, 2))
            if self.free(xy):
                self.x, self.y = float(xy[0, 0]), float(xy[0, 1])
                self.yaw = float(self.rng.uniform(-np.pi, np.pi))
                return
        raise GemNavDataError(
            f"motion: no free start pose within arena_radius_m={r} at min_clearance_m="
            f"{self.cfg.min_clearance_m}; use a sparser world or a smaller clearance"
        )

    def make(self, kind: SegmentKind, duration: float, **kw: float) -> Segment:
        return Segment(kind, self.t, duration, self.x, self.y, self.yaw,
                       recorded=kind != "gap", **kw)

    def path_ok(self, seg: Segment, extra_brake: bool) -> bool:
        """Whether the segment (plus a braking run after it, when it ends moving) is free."""
        probe = Trajectory((seg,), seg.t0_s + seg.duration_s)
        ts = np.linspace(seg.t0_s, seg.t0_s + seg.duration_s, max(4, int(seg.duration_s * 10)))
        st = probe.state(ts)
        pts = [np.stack([st.x_m, st.y_m], axis=-1)]
        if extra_brake:
            d = np.linspace(0.0, self.cruise * self.cfg.ramp_s / 2 + 0.5, 6)
            pts.append(np.stack([st.x_m[-1] + d * np.cos(st.yaw_rad[-1]),
                                 st.y_m[-1] + d * np.sin(st.yaw_rad[-1])], axis=-1))
        return self.free(np.concatenate(pts))

    def commit(self, seg: Segment) -> None:
        end = seg.t0_s + seg.duration_s
        st = Trajectory((seg,), end).state(np.array([end]))
        # Yaw stays unwrapped from segment to segment, so every closed form is continuous.
        if seg.kind == "turn_in_place":
            turned = seg.dyaw_rad
        else:
            turned = seg.curvature_per_m * _arc_length(seg)
        self.segments.append(seg)
        self.t, self.speed = end, float(st.speed_mps[0])
        self.x, self.y, self.yaw = float(st.x_m[0]), float(st.y_m[0]), self.yaw + turned

    def candidate(self, kind: SegmentKind, scale: float = 1.0) -> Segment:
        """A random segment of ``kind``; ``scale`` < 1 shortens driving runs (retries)."""
        cfg, rng, v = self.cfg, self.rng, self.cruise
        if kind == "straight":
            return self.make(kind, scale * float(rng.uniform(*cfg.straight_s)), v0_mps=v, v1_mps=v)
        if kind == "gap":  # not shortened: it must outlast the extractor's gap threshold
            return self.make(kind, float(rng.uniform(*cfg.gap_s)), v0_mps=v, v1_mps=v)
        if kind in ("arc_left", "arc_right"):
            k = 1.0 / float(rng.uniform(*cfg.arc_radius_m)) * (1.0 if kind == "arc_left" else -1.0)
            return self.make(kind, scale * float(rng.uniform(*cfg.arc_s)), curvature_per_m=k,
                             v0_mps=v, v1_mps=v)
        if kind == "stop":
            return self.make(kind, float(rng.uniform(*cfg.stop_s)))
        if kind == "turn_in_place":
            dyaw = float(rng.uniform(*cfg.turn_rad)) * float(rng.choice([-1.0, 1.0]))
            return self.make(kind, abs(dyaw) / cfg.turn_rate_radps, dyaw_rad=dyaw)
        if kind == "reverse":
            dist = float(rng.uniform(*cfg.reverse_m))
            # A bump profile covers peak * T / 2 metres.
            peak = cfg.reverse_peak_mps
            return self.make(kind, 2.0 * dist / peak, peak_mps=-peak)
        raise AssertionError(kind)

    def turn_to_free(self, backwards: bool) -> None:
        """Turn in place towards the heading with the most free room (backwards: facing away)."""
        headings = self.yaw + np.linspace(-np.pi, np.pi, 24, endpoint=False)
        d = np.linspace(0.5, 6.0, 12)
        sign = -1.0 if backwards else 1.0
        pts = np.stack([self.x + sign * d[None, :] * np.cos(headings)[:, None],
                        self.y + sign * d[None, :] * np.sin(headings)[:, None]], axis=-1)
        ok = np.hypot(pts[..., 0], pts[..., 1]) <= self.cfg.arena_radius_m
        if self.clearance is not None:
            ok &= self.clearance(pts.reshape(-1, 2)).reshape(ok.shape) >= self.cfg.min_clearance_m
        room = np.cumprod(ok, axis=1).sum(axis=1)  # free steps before the first blocked one
        # Toward the arena centre breaks ties, so the robot drifts back into the field.
        to_centre = np.cos(np.arctan2(-self.y, -self.x) - headings)
        best = int(np.argmax(room + 0.1 * to_centre))
        dyaw = float(wrap_angle(headings[best] - self.yaw))
        if abs(dyaw) > 1e-3:
            self.commit(self.make("turn_in_place", max(abs(dyaw) / self.cfg.turn_rate_radps, 0.5),
                                  dyaw_rad=dyaw))

    def add(self, kind: SegmentKind) -> None:
        """Append ``kind`` (with any ramp it needs), or a safe substitute if it cannot fit."""
        cfg = self.cfg
        if kind in _FROM_REST and self.speed > 0:
            self.commit(self.make("brake", cfg.ramp_s, v0_mps=self.cruise, v1_mps=0.0))
        for attempt in range(12):
            scale = _RETRY_SCALE[attempt % 6]
            if attempt == 6:  # the way ahead is blocked: face open ground and retry
                if self.speed > 0:
                    self.commit(self.make("brake", cfg.ramp_s, v0_mps=self.cruise, v1_mps=0.0))
                self.turn_to_free(backwards=kind == "reverse")
            if kind in _DRIVING and self.speed == 0.0:
                acc = self.make("accelerate", cfg.ramp_s, v0_mps=0.0, v1_mps=self.cruise)
                if not self.path_ok(acc, extra_brake=True):
                    continue
                saved = (self.t, self.speed, self.x, self.y, self.yaw, len(self.segments))
                self.commit(acc)
                seg = self.candidate(kind, scale)
                if self.path_ok(seg, extra_brake=True):
                    self.commit(seg)
                    return
                self.t, self.speed, self.x, self.y, self.yaw, n = saved
                del self.segments[n:]
                continue
            seg = self.candidate(kind, scale)
            if self.path_ok(seg, extra_brake=kind in _DRIVING):
                self.commit(seg)
                return
        if self.speed > 0:
            self.commit(self.make("brake", cfg.ramp_s, v0_mps=self.cruise, v1_mps=0.0))
        self.commit(self.make("stop", float(self.rng.uniform(*cfg.stop_s))))


def _arc_length(seg: Segment) -> float:
    """Signed distance covered by a driving segment over its whole duration (m)."""
    return seg.duration_s * (0.5 * (seg.v0_mps + seg.v1_mps) + 0.5 * seg.peak_mps)


def scripted_motion(seed: int, duration_s: float, config: MotionConfig | None = None,
                    clearance_fn: ClearanceFn | None = None) -> Trajectory:
    """A seeded scripted motion of ``duration_s`` seconds.

    The kinds in ``REQUIRED_KINDS`` are scheduled first, in a seeded order with the gap fourth
    (so recorded data lie on both sides of it); ``MIN_FULL_DURATION_S`` is enough for all of
    them. A manoeuvre that cannot fit (blocked after shortening and turning towards open
    ground) is replaced by a stop. After them, kinds are drawn at random. ``clearance_fn`` maps
    points (n, 2) to the distance (m) to the nearest obstacle; segments closer than
    ``config.min_clearance_m`` are redrawn.
    """
    cfg = config or MotionConfig()
    cfg.validate()
    if not duration_s > 0.0:
        raise GemNavDataError(f"scripted_motion: duration_s must be > 0, got {duration_s!r}")
    rng = np.random.default_rng(seed)
    plan = _Planner(rng, cfg, clearance_fn)
    plan.start()
    required = [k for k in REQUIRED_KINDS if k != "gap"]
    order: list[SegmentKind] = [required[i] for i in rng.permutation(len(required))]
    order.insert(3, "gap")
    fill: tuple[SegmentKind, ...] = ("straight", "arc_left", "arc_right", "stop",
                                     "turn_in_place", "reverse")
    weights = np.array([0.35, 0.18, 0.18, 0.12, 0.12, 0.05])
    while plan.t < duration_s:
        kind = order.pop(0) if order else fill[int(rng.choice(len(fill), p=weights))]
        plan.add(kind)
    return Trajectory(tuple(plan.segments), float(duration_s))
