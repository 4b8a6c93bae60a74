"""The delay model of the batched world: moves that start late, as real AGVs do.

Each tick every agent draws from its episode's Generator, whatever it does:

    stalled = rng.random(N) < prob;   extra = rng.integers(1, max_extra + 1, N)

(one call each per tick, all N agents, in this order), so the stall schedule is a function of the
seed, the tick and the agent alone, and a planner cannot change it. A move that the step rules let
go at tick t is, if `stalled[t, i]`, late by `extra[t, i]` ticks: the agent stands on its cell
through ticks t .. t + extra - 1, busy (the world ignores its actions), drives during tick
t + extra and stands on the target at t + extra + 1. Moves take one tick; a stall is standing, so at
every tick each agent stands on exactly one cell (sim/occupancy.py reads the trajectory that way).

A late move has already started: it ends on its target whatever happened meanwhile (an AGV that is
late does not ask again), so two agents can come to stand on one cell or swap; the agents' own
rule (sim/safety.py) is what keeps them apart. The League of Robot Runners 2026 uses prob = 0.02,
max_extra = 5.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rules import Event


@dataclass(frozen=True)
class DelayConfig:
    prob: float = 0.0  # per agent per tick: the chance that a move starting then is late
    max_extra: int = 5  # a late move waits 1..max_extra ticks, uniformly

    def __post_init__(self):
        if not (isinstance(self.prob, (int, float)) and np.isfinite(self.prob) and 0.0 <= self.prob <= 1.0):
            raise ValueError(f"delay probability must be in [0, 1], got {self.prob!r}")
        if not isinstance(self.max_extra, (int, np.integer)) or isinstance(self.max_extra, bool) \
                or self.max_extra < 1:
            raise ValueError(f"delay max must be an int >= 1, got {self.max_extra!r}")

    @property
    def on(self) -> bool:
        return self.prob > 0


def draw(rngs, n: int, cfg: DelayConfig) -> tuple[np.ndarray, np.ndarray]:
    """One tick's draws for B episodes: (stalled (B, N) bool, extra (B, N) int64)."""
    stalled = np.stack([g.random(n) < cfg.prob for g in rngs])
    extra = np.stack([g.integers(1, cfg.max_extra + 1, n) for g in rngs]).astype(np.int64)
    return stalled, extra


class Stalls:
    """The busy agents of B episodes: `left` (B, N) ticks still to stand before driving (0: idle),
    `dest` (B, N, 2) the cell a busy agent drives to."""

    def __init__(self, rngs, n: int, cfg: DelayConfig):
        self.rngs, self.cfg = list(rngs), cfg
        b = len(self.rngs)
        self.left = np.zeros((b, n), dtype=np.int64)
        self.dest = np.zeros((b, n, 2), dtype=np.int64)

    @property
    def busy(self) -> np.ndarray:
        return self.left > 0

    def apply(self, pos: np.ndarray, new: np.ndarray, ev: np.ndarray, live: np.ndarray) -> np.ndarray:
        """One tick: pos (B,N,2) before it, new (B,N,2) what the step rules gave for the idle
        agents' actions (busy ones asked to stay), ev their events, live (B,) episodes still
        running -> the positions after the tick."""
        stalled, extra = draw(self.rngs, pos.shape[1], self.cfg)
        drive = live[:, None] & (self.left == 1)  # late moves that go now
        self.left = np.where(live[:, None] & (self.left > 0), self.left - 1, self.left)
        late = live[:, None] & (ev == Event.MOVED) & stalled
        self.dest = np.where(late[..., None], new, self.dest)
        self.left = np.where(late, extra, self.left)
        out = np.where(late[..., None], pos, new)
        return np.where(drive[..., None], self.dest, out)
