"""Privileged path planning in the synthetic world: a collision-free path from start to goal.

The oracle baseline drives these paths and the episode generator uses them twice: a goal is
reachable when a path exists, and its length is the shortest-path length that SPL divides by.

A* on an 8-connected grid (``cell_m``) over the box around start and goal; a cell is free when
the world's clearance (distance to the nearest landmark surface) is at least ``clearance_m``,
so a disc robot of a smaller radius drives it without touching anything. The grid path is then
shortened by string pulling (a point is skipped when the straight line past it stays free,
checked every 5 cm, scanning forward to the first blocked point), which brings its length close
to the true shortest path.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]
ClearanceFn = Callable[[F64], F64]
_MOVES = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


@dataclass(frozen=True)
class PlannerConfig:
    cell_m: float = 0.2
    # Free space: at least this far from any landmark surface (robot radius + a margin).
    clearance_m: float = 0.55
    # The search box extends this far beyond the start/goal bounding box (m).
    margin_m: float = 5.0


def segment_free(a: F64, b: F64, clearance: ClearanceFn, min_clearance_m: float,
                 step_m: float = 0.05) -> bool:
    """Whether every point of the segment a-b (checked each ``step_m``) is clear enough."""
    n = max(2, int(np.ceil(np.hypot(*(b - a)) / step_m)) + 1)
    pts = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    return bool(np.all(clearance(pts) >= min_clearance_m))


def plan_path(start_xy: F64, goal_xy: F64, clearance: ClearanceFn,
              config: PlannerConfig | None = None) -> F64 | None:
    """A collision-free polyline (n, 2) from start to goal (both included), or None."""
    cfg = config or PlannerConfig()
    start, goal = np.asarray(start_xy, np.float64), np.asarray(goal_xy, np.float64)
    lo = np.minimum(start, goal) - cfg.margin_m
    n = np.ceil((np.maximum(start, goal) + cfg.margin_m - lo) / cfg.cell_m).astype(int) + 1
    gx, gy = np.meshgrid(lo[0] + cfg.cell_m * np.arange(n[0]), lo[1] + cfg.cell_m * np.arange(n[1]),
                         indexing="ij")
    centres = np.stack([gx, gy], axis=-1)
    free = clearance(centres.reshape(-1, 2)).reshape(gx.shape) >= cfg.clearance_m
    if clearance(np.stack([start, goal]))[0] < cfg.clearance_m or not free.any():
        return None

    def cell_of(p: F64) -> tuple[int, int]:
        return (int(np.clip(round((p[0] - lo[0]) / cfg.cell_m), 0, n[0] - 1)),
                int(np.clip(round((p[1] - lo[1]) / cfg.cell_m), 0, n[1] - 1)))

    s, g = cell_of(start), cell_of(goal)
    if not (free[s] and free[g]):
        return None
    cells = _astar(free, s, g)
    if cells is None:
        return None
    pts = np.array([start, *(centres[c] for c in cells[1:-1]), goal])
    return _string_pull(pts, clearance, cfg.clearance_m)


def _astar(free: NDArray[np.bool_], s: tuple[int, int],
           g: tuple[int, int]) -> list[tuple[int, int]] | None:
    def h(c: tuple[int, int]) -> float:
        dx, dy = abs(c[0] - g[0]), abs(c[1] - g[1])
        return float(max(dx, dy) + (np.sqrt(2.0) - 1.0) * min(dx, dy))

    best = {s: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    heap = [(h(s), 0.0, s)]
    while heap:
        _, cost, c = heapq.heappop(heap)
        if c == g:
            path = [c]
            while c in parent:
                c = parent[c]
                path.append(c)
            return path[::-1]
        if cost > best[c]:
            continue
        for dx, dy in _MOVES:
            nb = (c[0] + dx, c[1] + dy)
            if not (0 <= nb[0] < free.shape[0] and 0 <= nb[1] < free.shape[1]) or not free[nb]:
                continue
            # No corner cutting: both cells beside a diagonal move must be free.
            if dx and dy and not (free[c[0] + dx, c[1]] and free[c[0], c[1] + dy]):
                continue
            nc = cost + (1.4142135623730951 if dx and dy else 1.0)
            if nc < best.get(nb, np.inf):
                best[nb], parent[nb] = nc, c
                heapq.heappush(heap, (nc + h(nb), nc, nb))
    return None


def _string_pull(pts: F64, clearance: ClearanceFn, min_clearance_m: float) -> F64:
    out = [pts[0]]
    i = 0
    while i < len(pts) - 1:
        # The farthest point reachable in a straight line, scanning forward to the first block.
        j = i + 1
        while j + 1 < len(pts) and segment_free(pts[i], pts[j + 1], clearance, min_clearance_m):
            j += 1
        out.append(pts[j])
        i = j
    return np.array(out)


def path_length_m(path: F64) -> float:
    return float(np.hypot(*np.diff(path, axis=0).T).sum()) if len(path) > 1 else 0.0


def resample(path: F64, spacing_m: float) -> F64:
    """Points every ``spacing_m`` along a polyline, its end point included."""
    seg = np.hypot(*np.diff(path, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.append(np.arange(0.0, cum[-1], spacing_m), cum[-1])
    return np.stack([np.interp(s, cum, path[:, 0]), np.interp(s, cum, path[:, 1])], axis=-1)
