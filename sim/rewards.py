"""PRIMAL's per-agent rewards (FACTS section 2), used by the RL stage (models.rl).

Per agent and step, from the step's event (sim.rules.Event) and the state after it:
  moved: `move` (-0.3); stayed on its goal: `on_goal` (0); stayed off its goal: `stay` (-0.5);
  a failed move (into an agent, an obstacle or the border): `collision` (-2);
  standing on its goal after the step: `blocking` (-1) per agent in view that it blocks.
PRIMAL also defines a +20 finish reward that its code never uses; so does `finish` here (0).

Blocking (PRIMAL's definition): agent i on its goal blocks agent j in its view when, without i,
j's single-agent path exists or is more than `BLOCKING_MARGIN` steps shorter. As in
models.labels, paths are taken on the static grid (PRIMAL also treats the other agents as
obstacles), and "without i" means i's goal cell unblocked, which is where i stands whenever it
counts. `Blocking` computes one set of distance maps per agent that ever stands on its goal (with
that goal cell blocked), lazily, and serves every step of the episode from them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .distance import distance_maps
from .rules import Event

BLOCKING_MARGIN = 10  # PRIMAL: "> 10 steps shorter"


@dataclass(frozen=True)
class RewardConfig:
    move: float = -0.3
    stay: float = -0.5  # staying off the goal
    on_goal: float = 0.0  # staying on the goal
    collision: float = -2.0
    blocking: float = -1.0  # per blocked neighbour, while on the goal
    finish: float = 0.0  # to every agent of an episode on the step it succeeds (PRIMAL: unused)


class Blocking:
    """Who blocks whom in one episode (grid and goals fixed). `counts(pos)` -> (N,) the number
    of agents in view each agent blocks (0 for agents off their goals)."""

    def __init__(self, grid: np.ndarray, goals: np.ndarray, fov: int = 11, dist: np.ndarray | None = None):
        """dist: distance_maps(grid, goals) if the caller already has them."""
        self.grid = np.asarray(grid, dtype=bool)
        self.goals = np.asarray(goals, dtype=np.int64)
        self.r = fov // 2
        self.free = distance_maps(self.grid, self.goals) if dist is None else dist  # (N, H, W), unblocked
        self._without: dict[int, np.ndarray] = {}

    def _maps_without(self, i: int) -> np.ndarray:
        """(N, H, W) distances with agent i's goal cell blocked (computed once per agent)."""
        if i not in self._without:
            g = self.grid.copy()
            g[self.goals[i, 0], self.goals[i, 1]] = True
            self._without[i] = distance_maps(g, self.goals)
        return self._without[i]

    def matrix(self, pos: np.ndarray) -> np.ndarray:
        """pos (..., N, 2) -> (..., N, N) bool: [i, j] when i stands on its goal and blocks j
        (j in i's view, j != i). Leading axes (e.g. time) are batched."""
        pos = np.asarray(pos, dtype=np.int64)
        n = pos.shape[-2]
        out = np.zeros(pos.shape[:-1] + (n,), dtype=bool)
        on_goal = (pos == self.goals).all(-1)  # (..., N)
        if n < 2 or not on_goal.any():
            return out
        ids = np.arange(n)
        free = self.free[ids, pos[..., 0], pos[..., 1]]  # (..., N)
        view = (np.abs(pos[..., :, None, :] - pos[..., None, :, :]) <= self.r).all(-1) & ~np.eye(n, dtype=bool)
        for i in np.flatnonzero(on_goal.reshape(-1, n).any(0)):
            with_i = self._maps_without(int(i))[ids, pos[..., 0], pos[..., 1]]
            hurt = (free >= 0) & ((with_i < 0) | (with_i > free + BLOCKING_MARGIN))
            out[..., i, :] = on_goal[..., i, None] & view[..., i, :] & hurt
        return out

    def counts(self, pos: np.ndarray) -> np.ndarray:
        """pos (..., N, 2) -> (..., N) how many agents each agent blocks."""
        return self.matrix(pos).sum(-1)


def rewards(events: np.ndarray, on_goal: np.ndarray, blocked: np.ndarray, cfg: RewardConfig = RewardConfig(),
            finished: np.ndarray | None = None) -> np.ndarray:
    """events (..., N) of one step, on_goal (..., N) after it, blocked (..., N) neighbours each
    agent blocks after it (Blocking.counts), finished (...) episodes that succeeded on this step
    -> (..., N) float32 rewards (module docstring)."""
    ev = np.asarray(events)
    r = np.where(ev == Event.MOVED, cfg.move, 0.0)
    r = np.where(ev == Event.STAY, np.where(on_goal, cfg.on_goal, cfg.stay), r)
    r = np.where((ev == Event.AGENT) | (ev == Event.OBSTACLE) | (ev == Event.OUT), cfg.collision, r)
    r = r + cfg.blocking * np.asarray(blocked) * np.asarray(on_goal)
    if finished is not None and cfg.finish:
        r = r + cfg.finish * np.asarray(finished)[..., None]
    return r.astype(np.float32)
