"""Planners for `pico eval`: the two kinds, the two built-in baselines and the path executor
(the registry of names -> factories is sim.registry).

Two kinds of planner:
- a **policy**: `reset(env, rng)` then `act(env, rng) -> (B, N) actions` once per step, from the
  BatchEnv state (decentralized planners observe through `env.observe()`);
- a **plan-then-execute** planner: `plan(instance) -> PlanResult`; the evaluator executes the
  joint paths with `PathFollower` under the step rules (no plan = failed episode).
Factories take the evaluator's options dict (keys such as `model`, `eps`, `time_limit`, and the
agents' settings: sim.settings).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .actions import DELTAS
from .distance import UNREACHABLE, distance_maps, next_cell_distance


@dataclass
class PlanResult:
    status: str  # "solved", "timeout", "out_of_memory", "no_solution"
    paths: np.ndarray | None  # (N, T+1, 2) int64 (row, col) or None
    time_s: float = 0.0
    makespan: int = 0
    sum_of_costs: int = 0
    lower_bound: int = 0
    expanded: int = 0

    @property
    def solved(self) -> bool:
        return self.status == "solved" and self.paths is not None


def is_policy(planner) -> bool:
    return hasattr(planner, "act")


class RandomPolicy:
    """Uniform random actions (stay included): the floor every planner must beat."""

    def __init__(self, options: dict | None = None):
        pass

    def reset(self, env, rng):
        pass

    def act(self, env, rng):
        return rng.integers(0, len(DELTAS), size=(env.batch, env.n_agents))


class GreedyPolicy:
    """Each agent takes a shortest-path step toward its goal among the moves valid in its own view.

    Valid = inside the map, not an obstacle, not a cell another agent stands on now. Among the
    valid moves (stay included) it takes the one with the smallest BFS distance to its goal, ties
    broken at random; with no improving move it stays.
    """

    def __init__(self, options: dict | None = None):
        self.dist = None

    def reset(self, env, rng):
        self.dist = np.stack([distance_maps(g, gl) for g, gl in zip(env.grid, env.goals)])
        self.goals = np.array(env.goals, dtype=np.int64)

    def act(self, env, rng):
        changed = (env.goals != self.goals).any(-1)  # lifelong runs (sim.lifelong): new goals
        for bb, a in zip(*np.nonzero(changed)):
            self.dist[bb, a] = distance_maps(env.grid[bb], env.goals[bb, a][None])[0]
        self.goals[changed] = env.goals[changed]
        b = env.batch
        h, w = env.grid.shape[1:]
        tgt = env.pos[:, :, None, :] + DELTAS[None, None]  # (B, N, 5, 2)
        r, c = np.clip(tgt[..., 0], 0, h - 1), np.clip(tgt[..., 1], 0, w - 1)
        occ = np.zeros((b, h, w), dtype=bool)
        occ[np.arange(b)[:, None], env.pos[..., 0], env.pos[..., 1]] = True
        free = ~occ[np.arange(b)[:, None, None], r, c]  # (off the map / obstacles: UNREACHABLE below)
        free[..., 0] = True
        d = next_cell_distance(self.dist, env.pos)
        d = np.where(free & (d < UNREACHABLE), d, np.inf)
        d += rng.random(d.shape) * 0.5  # random tie-break; distances differ by whole steps
        return np.argmin(d, axis=-1)


class PathFollower:
    """Executes joint paths under the step rules: each agent heads for the next cell of its own
    path and advances along it only when it got there, so a move that the rules block (e.g. a
    follow in the wrong id order under `pico`) delays that agent instead of derailing it."""

    def __init__(self, joint_paths: list[np.ndarray | None]):
        self.paths = joint_paths  # per env: (N, T+1, 2) or None (no plan: everyone stays)

    def reset(self, env, rng):
        self.k = np.zeros((env.batch, env.n_agents), dtype=np.int64)  # index of the cell reached
        self.issued = np.zeros((env.batch, env.n_agents), dtype=bool)  # asked for k -> k+1

    def act(self, env, rng):
        actions = np.zeros((env.batch, env.n_agents), dtype=np.int64)
        ids = np.arange(env.n_agents)
        for b, p in enumerate(self.paths):
            if p is None:
                continue
            last = p.shape[1] - 1
            nxt = p[ids, np.minimum(self.k[b] + 1, last)]
            self.k[b] += self.issued[b] & (env.pos[b] == nxt).all(-1)
            self.k[b] = np.minimum(self.k[b], last)
            nxt = p[ids, np.minimum(self.k[b] + 1, last)]
            self.issued[b] = self.k[b] < last
            for a, d in enumerate((nxt - env.pos[b]).tolist()):
                actions[b, a] = _ACTION_OF.get(tuple(d), 0)
        return actions


_ACTION_OF = {tuple(d): i for i, d in enumerate(DELTAS.tolist())}
