"""Per-step training labels of an expert episode: priority, blocking, on-goal.

All three use true single-agent shortest paths (BFS distance maps on the static grid, other agents
ignored), as the paper says, not the official code's Manhattan-greedy cells.

- priority (paper section IV-A): a stay is labelled 1 iff the agent stands on its goal (its set of
  optimal moves is empty); a move is labelled 1 iff it takes the agent one step closer to its goal
  along a shortest path (distance to the goal drops by one).
- blocking (PRIMAL's definition, FACTS section 2): the agent stands on its goal and, for some other
  agent in its view, removing it would make that agent's single-agent path exist, or shorten it by
  more than `sim.rewards.BLOCKING_MARGIN` steps. Simplification: paths are computed on the static grid only
  (PRIMAL also treats the other agents as obstacles), and "removing the agent" means unblocking the
  agent's goal cell, which is where it stands whenever the label can be 1. So one BFS per agent and
  episode (its goal cell blocked) serves every step.
- on-goal: the agent stands on its goal.
"""
from __future__ import annotations

import numpy as np

from sim.actions import DELTAS
from sim.rewards import Blocking

def priority_labels(dist: np.ndarray, pos: np.ndarray, actions: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """dist (N,H,W) distance maps to each agent's goal, pos (T,N,2) positions before each action,
    actions (T,N), goals (N,2) -> (T,N) uint8 priority labels (rules in the module docstring)."""
    t, n = actions.shape
    h, w = dist.shape[1:]
    ids = np.broadcast_to(np.arange(n), (t, n))
    here = dist[ids, pos[..., 0], pos[..., 1]]
    nxt = pos + DELTAS[np.maximum(actions, 0)]
    inside = (nxt[..., 0] >= 0) & (nxt[..., 0] < h) & (nxt[..., 1] >= 0) & (nxt[..., 1] < w)
    there = dist[ids, np.clip(nxt[..., 0], 0, h - 1), np.clip(nxt[..., 1], 0, w - 1)]
    closer = inside & (there >= 0) & (there == here - 1)
    on_goal = (pos == goals[None]).all(-1)
    # (an unlabelled step, action < 0, gets the label of staying: the training masks it out)
    return np.where(actions <= 0, on_goal, closer).astype(np.uint8)


def blocking_labels(grid: np.ndarray, pos: np.ndarray, goals: np.ndarray, fov: int = 11,
                    dist: np.ndarray | None = None) -> np.ndarray:
    """grid (H,W), pos (T,N,2), goals (N,2) -> (T,N) uint8: 1 where the agent blocks someone
    (sim.rewards.Blocking, the same rule as the RL stage's blocking penalty)."""
    return Blocking(grid, goals, fov, dist).matrix(pos).any(-1).astype(np.uint8)


def on_goal_labels(pos: np.ndarray, goals: np.ndarray) -> np.ndarray:
    return (pos == goals[None]).all(-1).astype(np.uint8)
