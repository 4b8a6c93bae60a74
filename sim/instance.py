"""A MAPF instance: an obstacle grid, the agents' starts and their goals."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class Instance:
    """grid: (H, W) bool, True = obstacle. starts, goals: (N, 2) int64 (row, col), agent order.

    `name` is free text (usually the source path) used in results and error messages.
    """

    grid: np.ndarray
    starts: np.ndarray
    goals: np.ndarray
    name: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "grid", np.ascontiguousarray(self.grid, dtype=bool))
        object.__setattr__(self, "starts", np.ascontiguousarray(self.starts, dtype=np.int64).reshape(-1, 2))
        object.__setattr__(self, "goals", np.ascontiguousarray(self.goals, dtype=np.int64).reshape(-1, 2))
        if self.grid.ndim != 2:
            raise ValueError(f"{self.name}: grid must be 2-D, got shape {self.grid.shape}")
        if self.starts.shape != self.goals.shape:
            raise ValueError(f"{self.name}: {len(self.starts)} starts but {len(self.goals)} goals")

    @property
    def n_agents(self) -> int:
        return len(self.starts)

    @property
    def shape(self) -> tuple[int, int]:
        return self.grid.shape

    @property
    def density(self) -> float:
        return float(self.grid.mean())

    def __eq__(self, other) -> bool:
        return (
            isinstance(other, Instance)
            and np.array_equal(self.grid, other.grid)
            and np.array_equal(self.starts, other.starts)
            and np.array_equal(self.goals, other.goals)
        )
