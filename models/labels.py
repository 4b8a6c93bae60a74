"""Per-step training labels of an expert episode: priority, blocking, on-goal.

All three use true single-agent shortest paths (BFS distance maps on the static grid, other agents
ignored), as the paper says, not the official code's Manhattan-greedy cells.

- priority (paper section IV-A): a stay is labelled 1 iff the agent stands on its goal (its set of
  optimal moves is empty); a move is labelled 1 iff it takes the agent one step closer to its goal
  along a shortest path (distance to the goal drops by one).
- blocking (PRIMAL's definition, FACTS section 2): the agent stands on its goal and, for some other
  agent in its view, removing it would make that agent's single-agent path exist, or shorten it by
  more than `BLOCKING_MARGIN` steps. Simplification: paths are computed on the static grid only
  (PRIMAL also treats the other agents as obstacles), and "removing the agent" means unblocking the
  agent's goal cell, which is where it stands whenever the label can be 1. So one BFS per agent and
  episode (its goal cell blocked) serves every step.
- on-goal: the agent stands on its goal.
"""
from __future__ import annotations

import numpy as np

from sim.actions import DELTAS
from sim.distance import distance_maps

BLOCKING_MARGIN = 10  # PRIMAL: "> 10 steps shorter"


def priority_labels(dist: np.ndarray, pos: np.ndarray, actions: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """dist (N,H,W) distance maps to each agent's goal, pos (T,N,2) positions before each action,
    actions (T,N), goals (N,2) -> (T,N) uint8 priority labels (rules in the module docstring)."""
    t, n = actions.shape
    h, w = dist.shape[1:]
    ids = np.broadcast_to(np.arange(n), (t, n))
    here = dist[ids, pos[..., 0], pos[..., 1]]
    nxt = pos + DELTAS[actions]
    inside = (nxt[..., 0] >= 0) & (nxt[..., 0] < h) & (nxt[..., 1] >= 0) & (nxt[..., 1] < w)
    there = dist[ids, np.clip(nxt[..., 0], 0, h - 1), np.clip(nxt[..., 1], 0, w - 1)]
    closer = inside & (there >= 0) & (there == here - 1)
    on_goal = (pos == goals[None]).all(-1)
    return np.where(actions == 0, on_goal, closer).astype(np.uint8)


def blocking_labels(grid: np.ndarray, pos: np.ndarray, goals: np.ndarray, fov: int = 11,
                    dist: np.ndarray | None = None) -> np.ndarray:
    """grid (H,W), pos (T,N,2), goals (N,2) -> (T,N) uint8 blocking labels (module docstring)."""
    t, n = pos.shape[:2]
    on_goal = (pos == goals[None]).all(-1)
    out = np.zeros((t, n), dtype=np.uint8)
    if not on_goal.any() or n < 2:
        return out
    d0 = distance_maps(grid, goals) if dist is None else dist
    ids = np.arange(n)
    free = d0[ids[None], pos[..., 0], pos[..., 1]]  # (T, N) each agent's own distance, unblocked
    r = fov // 2
    view = (np.abs(pos[:, :, None, :] - pos[:, None, :, :]) <= r).all(-1)  # (T, i, j)
    view &= ~np.eye(n, dtype=bool)[None]
    for i in np.flatnonzero(on_goal.any(0)):
        g = np.array(grid, dtype=bool, copy=True)
        g[goals[i, 0], goals[i, 1]] = True
        di = distance_maps(g, goals)  # (N, H, W)
        with_i = di[ids[None], pos[..., 0], pos[..., 1]]  # (T, N) distance of j with i's cell blocked
        hurt = (free >= 0) & ((with_i < 0) | (with_i > free + BLOCKING_MARGIN))
        out[:, i] = on_goal[:, i] & (view[:, i] & hurt).any(-1)
    return out


def on_goal_labels(pos: np.ndarray, goals: np.ndarray) -> np.ndarray:
    return (pos == goals[None]).all(-1).astype(np.uint8)
