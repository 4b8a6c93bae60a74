"""Task streams and task assigners for lifelong runs (sim/lifelong.py).

A task is a sequence of errand cells visited in order; it is finished at its last errand.
A stream reveals tasks in a fixed order (a LoRR .tasks file, or a seeded generator of goals on
the free cells of any map); the lifelong env keeps a pool of revealed, unassigned tasks at the
stream's `pool_size` and asks an assigner, each step, which pool task each free agent takes.

Assigners are pluggable (`ASSIGNERS`, `make_assigner`): `assign(free, pos, pool, dist)` gets the
free agents (ascending ids), all positions (N, 2), the pool {task id: errands (K, 2)} in reveal
order and a DistanceCache, and returns {agent: task id} (each task at most once). The env
applies it; a task stays with its agent until finished (LoRR also forbids reassigning a task once
its first errand is reached; these assigners never reassign at all).
"""
from __future__ import annotations

from typing import Protocol

import numpy as np

from .distance import DistanceCache
from .generate import connected_regions

NO_PATH = 10**9  # the BFS distance of an unreachable errand, for ranking


class TaskStream(Protocol):
    pool_size: int

    def next(self) -> tuple[int, np.ndarray] | None:
        """(task id, errands (K, 2) int64) of the next task to reveal, None when none is left."""


class ListStream:
    """Tasks of a file in order, ids 0, 1, 2, ...; after the last one it starts again from the
    first (as the LoRR start kit does: task id k is file task k mod K), unless `wrap` is False."""

    def __init__(self, tasks, pool_size: int, wrap: bool = True):
        if not len(tasks):
            raise ValueError("a task stream needs at least one task")
        if pool_size < 1:
            raise ValueError(f"pool size must be >= 1, got {pool_size}")
        self.tasks, self.pool_size, self.wrap = tuple(tasks), int(pool_size), wrap
        self.k = 0

    def next(self):
        if not self.wrap and self.k >= len(self.tasks):
            return None
        k, self.k = self.k, self.k + 1
        return k, np.asarray(self.tasks[k % len(self.tasks)], dtype=np.int64).reshape(-1, 2)


class GoalStream:
    """Seeded one-errand tasks: each a free cell drawn uniformly from the map's largest connected
    region (the region every start must lie in), an unbounded stream."""

    def __init__(self, grid: np.ndarray, starts: np.ndarray, pool_size: int, rng: np.random.Generator):
        regions = connected_regions(np.asarray(grid, dtype=bool))
        labels, counts = np.unique(regions[regions >= 0], return_counts=True)
        if not len(labels):
            raise ValueError("the map has no free cell to put a goal on")
        big = labels[np.argmax(counts)]
        starts = np.asarray(starts, dtype=np.int64).reshape(-1, 2)
        outside = np.flatnonzero(regions[starts[:, 0], starts[:, 1]] != big)
        if len(outside):
            a = int(outside[0])
            raise ValueError(f"agent {a} starts at (row {starts[a, 0]}, col {starts[a, 1]}), outside the map's "
                             "largest connected region, where the generated goals lie")
        self.cells = np.argwhere(regions == big).astype(np.int64)
        self.pool_size, self.rng, self.k = int(pool_size), rng, 0

    def next(self):
        k, self.k = self.k, self.k + 1
        return k, self.cells[self.rng.integers(len(self.cells))][None].copy()


class GreedyAssigner:
    """The LoRR 2024 start kit's default scheduler: in agent-index order each free agent takes the
    pool task with the smallest BFS distance from its cell through all the task's errands in
    order (ties: the task revealed first)."""

    name = "greedy"

    def __init__(self):
        self.rest: dict[int, int] = {}  # task id -> length from its first errand through the rest

    def assign(self, free, pos, pool: dict, dist: DistanceCache) -> dict:
        if not len(free) or not pool:
            return {}
        ids = list(pool)
        firsts = np.stack([pool[t][0] for t in ids])
        for t in ids:
            if t not in self.rest:
                self.rest[t] = _through(pool[t], dist)
        rest = np.array([self.rest[t] for t in ids], dtype=np.int64)
        to_first = dist.get(firsts)  # (T, H, W): distance from any cell to the task's first errand
        open_ = np.ones(len(ids), dtype=bool)
        out = {}
        for a in free:
            if not open_.any():
                break
            d = to_first[:, pos[a][0], pos[a][1]].astype(np.int64)
            cost = np.where(d < 0, NO_PATH, d) + rest
            cost = np.where(open_, cost, np.iinfo(np.int64).max)
            k = int(np.argmin(cost))  # (argmin: the first of equal costs, i.e. revealed first)
            out[int(a)] = ids[k]
            open_[k] = False
            del self.rest[ids[k]]
        return out


class FifoAssigner:
    """Each free agent, in agent-index order, takes the pool task revealed first (generated goals:
    every agent gets the next goal of the stream)."""

    name = "fifo"

    def assign(self, free, pos, pool: dict, dist: DistanceCache) -> dict:
        return {int(a): t for a, t in zip(free, pool)}


def _through(errands: np.ndarray, dist: DistanceCache) -> int:
    """BFS length from a task's first errand through the others in order."""
    total = 0
    for a, b in zip(errands[:-1], errands[1:]):
        d = int(dist.get(b[None])[0, a[0], a[1]])
        total += NO_PATH if d < 0 else d
    return total


ASSIGNERS = {"greedy": GreedyAssigner, "fifo": FifoAssigner}


def make_assigner(name: str):
    if name not in ASSIGNERS:
        raise ValueError(f"unknown task assigner {name!r}; choose from {sorted(ASSIGNERS)}")
    return ASSIGNERS[name]()
