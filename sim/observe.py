"""PICO's observation (FACTS section 2), batched: 4 binary FOV channels plus the goal vector.

Channels of the (fov x fov) window centred on the agent:
  0 AGENTS      positions of the agent itself and of every other agent
  1 OWN_GOAL    the agent's own goal, if inside the window
  2 AGENT_GOALS goals of the other agents *visible* in the window, clamped onto the window border
                when outside it (PRIMAL's projection)
  3 OBSTACLES   obstacles; cells outside the map count as obstacles
Goal vector: [dx/|d|, dy/|d|, min(|d|, cap)] with dx the column offset and dy the row offset to
the goal ([0, 0, 0] on the goal). The crops are slices of a padded global map, so the observation
is by construction a crop of the global state.

The compiled core (sim/native, `pico_native.observe_into`) fills the channels when it is
installed (~4x faster at 100 x 64 agents); `observe_numpy` is the fallback and the reference the
core is tested against (tests/test_observe.py).
"""
from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

try:  # the compiled core is optional at import time (it is built by `make`)
    import pico_native as _native
except ImportError:  # pragma: no cover - exercised only on a machine without the core
    _native = None

AGENTS, OWN_GOAL, AGENT_GOALS, OBSTACLES = range(4)
N_CHANNELS = 4
GOAL_DIST_CAP = 75.0


def _crop(padded: np.ndarray, pos: np.ndarray, fov: int) -> np.ndarray:
    """padded (B, H+2r, W+2r, C); pos (B, N, 2) -> (B, N, C, fov, fov) windows centred on pos."""
    windows = sliding_window_view(padded, (fov, fov), axis=(1, 2))  # (B, H, W, C, fov, fov) view
    return windows[np.arange(pos.shape[0])[:, None], pos[..., 0], pos[..., 1]]


def goal_vector(pos: np.ndarray, goals: np.ndarray, cap: float = GOAL_DIST_CAP) -> np.ndarray:
    d = (goals - pos).astype(np.float32)  # (..., 2) = (dy, dx)
    mag = np.sqrt((d**2).sum(-1))
    safe = np.where(mag > 0, mag, 1.0)
    return np.stack([d[..., 1] / safe, d[..., 0] / safe, np.minimum(mag, cap)], -1).astype(np.float32)


def observe(grid, pos, goals, fov: int = 11, cap: float = GOAL_DIST_CAP):
    """grid (B,H,W) bool, pos/goals (B,N,2) -> obs (B,N,4,fov,fov) float32, goal_vec (B,N,3)."""
    if fov % 2 != 1 or fov < 1:
        raise ValueError(f"fov must be odd and positive, got {fov}")
    if _native is None or not hasattr(_native, "observe_into"):
        return observe_numpy(grid, pos, goals, fov, cap)
    grid = np.ascontiguousarray(grid, dtype=bool)
    pos = np.ascontiguousarray(pos, dtype=np.int64)
    goals = np.ascontiguousarray(goals, dtype=np.int64)
    obs = np.zeros(pos.shape[:2] + (N_CHANNELS, fov, fov), dtype=np.float32)
    _native.observe_into(grid, pos, goals, fov, obs)
    return obs, goal_vector(pos, goals, cap)


def observe_numpy(grid, pos, goals, fov: int = 11, cap: float = GOAL_DIST_CAP):
    """observe() in numpy: the reference of the compiled core, and its fallback."""
    if fov % 2 != 1 or fov < 1:
        raise ValueError(f"fov must be odd and positive, got {fov}")
    grid = np.asarray(grid, dtype=bool)
    pos = np.asarray(pos, dtype=np.int64)
    goals = np.asarray(goals, dtype=np.int64)
    bsz, n, _ = pos.shape
    h, w = grid.shape[1:]
    r, cells = fov // 2, fov * fov
    bi = np.arange(bsz)[:, None]

    # Agents and obstacles: one padded (B, H+2r, W+2r, 2) map, cropped once for both channels.
    world = np.zeros((bsz, h + 2 * r, w + 2 * r, 2), dtype=bool)
    world[..., 1] = True
    world[:, r:r + h, r:r + w, 1] = grid
    world[bi, pos[..., 0] + r, pos[..., 1] + r, 0] = True
    size = bsz * n * N_CHANNELS * cells
    buf = np.zeros(size + 1, dtype=np.float32)  # + a spare element for writes that must not land
    obs = buf[:-1].reshape(bsz, n, N_CHANNELS, fov, fov)
    obs[:, :, AGENTS::OBSTACLES - AGENTS] = _crop(world, pos, fov)

    base = (np.arange(bsz * n).reshape(bsz, n) * N_CHANNELS) * cells  # start of each agent's obs
    rel = goals - pos  # own goal; invisible ones write into the spare last element
    inside = (np.abs(rel[..., 0]) <= r) & (np.abs(rel[..., 1]) <= r)
    own = base + OWN_GOAL * cells + (rel[..., 0] + r) * fov + rel[..., 1] + r
    buf[np.where(inside, own, size)] = 1.0
    buf[size] = 0.0

    # Other agents' goals: pairs (i sees j) with j inside i's window, goal clamped to the border.
    # Flat int32 (B*N,) coordinates: broadcasting over a trailing axis of 2 is slow.
    pr, pc, qr, qc = (np.ascontiguousarray(a, dtype=np.int32).reshape(-1) for a in
                      (pos[..., 0], pos[..., 1], goals[..., 0], goals[..., 1]))
    r2, c2 = pr.reshape(bsz, n), pc.reshape(bsz, n)
    seen = (np.abs(r2[:, None, :] - r2[:, :, None]) <= r) & (np.abs(c2[:, None, :] - c2[:, :, None]) <= r)
    seen[:, np.arange(n), np.arange(n)] = False  # (B, i, j): i sees j
    me, j = np.divmod(np.flatnonzero(seen), n)  # me = b * n + i
    other = me - me % n + j
    gr = np.clip(qr[other] - pr[me], -r, r) + r
    gc = np.clip(qc[other] - pc[me], -r, r) + r
    buf[me * (N_CHANNELS * cells) + (AGENT_GOALS * cells) + gr * fov + gc] = 1.0

    return obs, goal_vector(pos, goals, cap)


def observe_one(grid, pos, goal, neighbours=(), fov: int = 11, cap: float = GOAL_DIST_CAP):
    """One agent's observation from what it knows itself: the static map (H,W), its own cell and
    goal, and the (cell, goal) of the neighbours it heard -> (obs (4,fov,fov), goal_vec (3,)).
    Equal to its row of `observe` on the whole fleet when `neighbours` holds every other agent
    inside its window (agents outside it leave no trace; tests/test_observe.py checks it)."""
    cells = [tuple(pos)] + [tuple(c) for c, _ in neighbours]
    goals = [tuple(goal)] + [tuple(g) for _, g in neighbours]
    obs, vec = observe(np.asarray(grid, dtype=bool)[None], np.array(cells, np.int64).reshape(1, -1, 2),
                       np.array(goals, np.int64).reshape(1, -1, 2), fov, cap)
    return obs[0, 0], vec[0, 0]
