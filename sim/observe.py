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
"""
from __future__ import annotations

import numpy as np

AGENTS, OWN_GOAL, AGENT_GOALS, OBSTACLES = range(4)
N_CHANNELS = 4
GOAL_DIST_CAP = 75.0


def _crop(padded: np.ndarray, pos: np.ndarray, fov: int) -> np.ndarray:
    """padded (B, H+2r, W+2r); pos (B, N, 2) -> (B, N, fov, fov) windows centred on pos."""
    ar = np.arange(fov)
    rows = pos[..., 0, None] + ar  # (B, N, fov): padded index = row - r + r + k
    cols = pos[..., 1, None] + ar
    b = np.arange(pos.shape[0])[:, None, None, None]
    return padded[b, rows[..., :, None], cols[..., None, :]]


def goal_vector(pos: np.ndarray, goals: np.ndarray, cap: float = GOAL_DIST_CAP) -> np.ndarray:
    d = (goals - pos).astype(np.float32)  # (..., 2) = (dy, dx)
    mag = np.sqrt((d**2).sum(-1))
    safe = np.where(mag > 0, mag, 1.0)
    return np.stack([d[..., 1] / safe, d[..., 0] / safe, np.minimum(mag, cap)], -1).astype(np.float32)


def observe(grid, pos, goals, fov: int = 11, cap: float = GOAL_DIST_CAP):
    """grid (B,H,W) bool, pos/goals (B,N,2) -> obs (B,N,4,fov,fov) float32, goal_vec (B,N,3)."""
    if fov % 2 != 1 or fov < 1:
        raise ValueError(f"fov must be odd and positive, got {fov}")
    grid = np.asarray(grid, dtype=bool)
    pos = np.asarray(pos, dtype=np.int64)
    goals = np.asarray(goals, dtype=np.int64)
    bsz, n, _ = pos.shape
    h, w = grid.shape[1:]
    r = fov // 2
    obs = np.zeros((bsz, n, N_CHANNELS, fov, fov), dtype=np.float32)

    walls = np.pad(grid, ((0, 0), (r, r), (r, r)), constant_values=True)
    obs[:, :, OBSTACLES] = _crop(walls, pos, fov)

    occ = np.zeros((bsz, h + 2 * r, w + 2 * r), dtype=bool)
    occ[np.arange(bsz)[:, None], pos[..., 0] + r, pos[..., 1] + r] = True
    obs[:, :, AGENTS] = _crop(occ, pos, fov)

    rel = goals - pos  # own goal
    inside = (np.abs(rel) <= r).all(-1)
    bi, ai = np.nonzero(inside)
    obs[bi, ai, OWN_GOAL, rel[bi, ai, 0] + r, rel[bi, ai, 1] + r] = 1.0

    # Other agents' goals: pairs (i sees j) with j inside i's window, goal clamped to the border.
    seen = (np.abs(pos[:, None, :, :] - pos[:, :, None, :]) <= r).all(-1)  # (B, i, j)
    seen &= ~np.eye(n, dtype=bool)[None]
    bi, ii, jj = np.nonzero(seen)
    g = np.clip(goals[bi, jj] - pos[bi, ii], -r, r) + r
    obs[bi, ii, AGENT_GOALS, g[:, 0], g[:, 1]] = 1.0

    return obs, goal_vector(pos, goals, cap)
