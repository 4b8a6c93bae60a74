"""Single-agent BFS distance maps (4-connected, ignoring other agents).

The compiled core (sim/native, module `pico_native`) computes them when it is installed; this
numpy version is the fallback and the reference the core is tested against.
"""
from __future__ import annotations

import numpy as np

from .actions import DELTAS

UNREACHABLE = 1e6  # next_cell_distance of a cell no path leads from (never chosen over a real one)

try:  # the compiled core is optional at import time (it is built by `make`)
    import pico_native as _native
except ImportError:  # pragma: no cover - exercised only on a machine without the core
    _native = None


def distance_maps_numpy(grid: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """(N, H, W) int32: BFS distance from each cell to goals[i]; -1 where unreachable."""
    grid = np.asarray(grid, dtype=bool)
    goals = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
    n, (h, w) = len(goals), grid.shape
    dist = np.full((n, h, w), -1, dtype=np.int32)
    free = ~grid
    frontier = np.zeros((n, h, w), dtype=bool)
    frontier[np.arange(n), goals[:, 0], goals[:, 1]] = True
    frontier &= free[None]
    d = 0
    while frontier.any():
        dist[frontier] = d
        grown = np.zeros_like(frontier)
        grown[:, 1:, :] |= frontier[:, :-1, :]
        grown[:, :-1, :] |= frontier[:, 1:, :]
        grown[:, :, 1:] |= frontier[:, :, :-1]
        grown[:, :, :-1] |= frontier[:, :, 1:]
        frontier = grown & free[None] & (dist < 0)
        d += 1
    return dist


def distance_maps(grid: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """(N, H, W) int32 BFS distances to each goal, -1 = unreachable (compiled core if present)."""
    if _native is not None and hasattr(_native, "distance_maps"):
        grid = np.ascontiguousarray(grid, dtype=bool)
        goals = np.ascontiguousarray(goals, dtype=np.int64).reshape(-1, 2)
        return np.asarray(_native.distance_maps(grid, goals), dtype=np.int32)
    return distance_maps_numpy(grid, goals)


def next_cell_distance(dist: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """dist (..., N, H, W) BFS maps (-1 unreachable), pos (..., N, 2) -> (..., N, 5): the distance
    from the cell each action leads to (UNREACHABLE off the map, in an obstacle, or with no path)."""
    h, w = dist.shape[-2:]
    flat = dist.reshape(-1, h, w)
    tgt = np.asarray(pos).reshape(-1, 2)[:, None, :] + DELTAS[None]
    inside = (tgt[..., 0] >= 0) & (tgt[..., 0] < h) & (tgt[..., 1] >= 0) & (tgt[..., 1] < w)
    r, c = np.clip(tgt[..., 0], 0, h - 1), np.clip(tgt[..., 1], 0, w - 1)
    d = flat[np.arange(len(flat))[:, None], r, c].astype(np.float64)
    return np.where(inside & (d >= 0), d, UNREACHABLE).reshape(dist.shape[:-2] + (len(DELTAS),))


def learn_distance(dist: np.ndarray, pos: np.ndarray, free: np.ndarray, on_goal: np.ndarray) -> np.ndarray:
    """LRTA*'s update of an agent's own distance map, in place: dist (..., N, H, W), pos (..., N, 2),
    free (..., N, 5) the moves whose target is free now (no obstacle, no agent), on_goal (..., N).
    The distance of the agent's cell is raised to 1 + the least distance among its free
    neighbours, so a cell that agents keep blocking looks farther each time until the agent goes
    round (the classic real-time search fix for loops; distances only rise, the goal stays 0).
    Agents on their goal are left alone. Returns next_cell_distance(dist, pos) after the update
    (what the goal bias ranks by, without a second lookup)."""
    if not dist.flags.c_contiguous:  # (a reshape would copy, and the update would be lost)
        raise ValueError("learn_distance: dist must be C-contiguous (it is updated in place)")
    h, w = dist.shape[-2:]
    flat = dist.reshape(-1, h, w)
    p = np.asarray(pos, dtype=np.int64).reshape(-1, 2)
    nd = next_cell_distance(dist, pos).reshape(-1, len(DELTAS))
    ok = np.asarray(free, dtype=bool).reshape(-1, len(DELTAS)).copy()
    ok[:, 0] = False
    ok &= nd < UNREACHABLE
    best = np.where(ok, nd, np.inf).min(-1)
    k = np.flatnonzero(ok.any(-1) & ~np.asarray(on_goal, dtype=bool).reshape(-1))
    if len(k):
        cur = flat[k, p[k, 0], p[k, 1]]
        flat[k, p[k, 0], p[k, 1]] = np.maximum(cur, (best[k] + 1).astype(flat.dtype))
        nd[k, 0] = flat[k, p[k, 0], p[k, 1]]  # staying leads to the agent's own, raised cell
    return nd.reshape(dist.shape[:-2] + (len(DELTAS),))


class DistanceCache:
    """BFS distance maps to goal cells of one grid, each computed once (many at a time in the
    compiled core); lifelong runs ask for the same errand cells again and again. Holds at most
    `max_bytes` of maps (then it starts afresh)."""

    def __init__(self, grid: np.ndarray, max_bytes: int = 256 << 20):
        self.grid = np.ascontiguousarray(grid, dtype=bool)
        h, w = self.grid.shape
        self.maps: dict[tuple[int, int], np.ndarray] = {}
        self.limit = max(1, max_bytes // (4 * h * w))

    def get(self, cells: np.ndarray) -> np.ndarray:
        """cells (K, 2) (row, col) -> (K, H, W) int32 distances to each (-1 unreachable), a new array."""
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        keys = [(int(r), int(c)) for r, c in cells]
        missing = list(dict.fromkeys(k for k in keys if k not in self.maps))
        if len(self.maps) + len(missing) > self.limit:
            self.maps = {}
            missing = list(dict.fromkeys(keys))
        if missing:
            for k, m in zip(missing, distance_maps(self.grid, np.array(missing, dtype=np.int64))):
                self.maps[k] = m
        h, w = self.grid.shape
        return np.stack([self.maps[k] for k in keys]) if keys else np.zeros((0, h, w), np.int32)
