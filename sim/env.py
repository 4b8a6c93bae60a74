"""BatchEnv: B same-shaped MAPF episodes stepped together with the rules of sim.rules."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from . import rules as _rules
from .instance import Instance
from .delays import DelayConfig, Stalls
from .metrics import episode_record
from .observe import observe
from .occupancy import conflicts, intervals
from .rules import Event


def max_steps_for(size: int, base: int = 256) -> int:
    """The official step limit: 256, +128 for size >= 80, +128 more for size >= 160."""
    return base + 128 * (size >= 80) + 128 * (size >= 160)


class BatchEnv:
    """Holds grid (B,H,W), pos/goals (B,N,2) and the per-episode counters.

    An episode ends when all its agents stand on their goals at once (success) or at max_steps;
    after that its agents no longer move and its counters are frozen.

    `delays` (sim.delays) makes moves start late, drawn from `delay_rngs` (one Generator per
    episode); `trace` keeps the trajectory, and the records then hold the physical safety metrics
    and each agent's cell occupancy (sim.occupancy).
    """

    def __init__(self, instances: Sequence[Instance], rules: str = "pico", max_steps: int = 256,
                 fov: int = 11, delays: DelayConfig | None = None, delay_rngs=None, trace: bool = False):
        if not instances:
            raise ValueError("BatchEnv needs at least one instance")
        shapes = {(i.shape, i.n_agents) for i in instances}
        if len(shapes) != 1:
            raise ValueError(f"instances in one BatchEnv must share shape and agent count: {shapes}")
        if rules not in _rules.RULES:
            raise ValueError(f"unknown rules {rules!r}; choose from {sorted(_rules.RULES)}")
        self.instances = list(instances)
        self.rules, self.max_steps, self.fov = rules, int(max_steps), int(fov)
        self.delays = delays if delays is not None and delays.on else None
        if self.delays is not None and (delay_rngs is None or len(delay_rngs) != len(instances)):
            raise ValueError("BatchEnv with delays needs one Generator per episode (delay_rngs)")
        self.delay_rngs, self.tracing = delay_rngs, bool(trace)
        self.grid = np.stack([i.grid for i in instances])
        self.goals = np.stack([i.goals for i in instances])
        self.reset()

    @property
    def batch(self) -> int:
        return self.grid.shape[0]

    @property
    def n_agents(self) -> int:
        return self.goals.shape[1]

    def reset(self):
        b, n = self.goals.shape[:2]
        self.pos = np.stack([i.starts for i in self.instances]).astype(np.int64)
        self.t = 0
        self.done = np.zeros(b, dtype=bool)
        self.success = np.zeros(b, dtype=bool)
        self.makespan = np.full(b, self.max_steps, dtype=np.int64)
        self.counts = {k: np.zeros(b, dtype=np.int64) for k in ("CA", "CO", "OOB", "TM", "moves")}
        # Last time each agent stood off its goal (-1: never); its cost is that + 1.
        self.last_off = np.where(self.on_goal, -1, 0).astype(np.int64)
        self.stalls = Stalls(self.delay_rngs, n, self.delays) if self.delays is not None else None
        self.trace = [self.pos.astype(np.int16)] if self.tracing else None
        self._check_success()

    @property
    def on_goal(self) -> np.ndarray:
        return (self.pos == self.goals).all(-1)

    @property
    def busy(self) -> np.ndarray:
        """(B,N) bool: agents in a late move (sim.delays); they stand on their cell and ignore actions."""
        return self.stalls.busy if self.stalls is not None else np.zeros(self.pos.shape[:2], dtype=bool)

    @property
    def dest(self) -> np.ndarray:
        """(B,N,2): the cell a busy agent drives to (its own cell for the others)."""
        return np.where(self.busy[..., None], self.stalls.dest, self.pos) if self.stalls is not None else self.pos

    def observe(self):
        """(obs (B,N,4,f,f), goal_vec (B,N,3)) of the current state (sim.observe)."""
        return observe(self.grid, self.pos, self.goals, self.fov)

    def step(self, actions) -> np.ndarray:
        """Apply (B,N) actions; finished episodes ignore theirs. Returns the (B,N) events."""
        actions = np.asarray(actions, dtype=np.int64).reshape(self.batch, self.n_agents)
        actions = np.where(self.done[:, None] | self.busy, 0, actions)
        live = ~self.done
        new, ev = _rules.step(self.grid, self.pos, actions, self.rules)
        self.pos = self.stalls.apply(self.pos, new, ev, live) if self.stalls is not None else new
        if self.trace is not None:
            self.trace.append(self.pos.astype(np.int16))
        self.t += 1
        self.counts["CA"] += ((ev == Event.AGENT).sum(1)) * live
        self.counts["CO"] += ((ev == Event.OBSTACLE).sum(1)) * live
        self.counts["OOB"] += ((ev == Event.OUT).sum(1)) * live
        self.counts["TM"] += ((actions != 0).sum(1)) * live
        self.counts["moves"] += ((ev == Event.MOVED).sum(1)) * live
        self.last_off = np.where(live[:, None] & ~self.on_goal, self.t, self.last_off)
        self._check_success()
        self.done |= self.t >= self.max_steps
        return ev

    def _check_success(self):
        newly = ~self.done & self.on_goal.all(1)
        self.success |= newly
        self.makespan = np.where(newly, self.t, self.makespan)
        self.done |= newly

    def records(self) -> list[dict]:
        """One metrics dict per episode (see sim.metrics)."""
        out = []
        for b, inst in enumerate(self.instances):
            ms = int(self.makespan[b])
            # Agents off their goal at the end cost the whole makespan.
            soc = int(np.where(self.on_goal[b], self.last_off[b] + 1, ms).sum())
            steps = int(min(self.t, ms))
            safety = {}
            if self.trace is not None:
                traj = np.stack([p[b] for p in self.trace[:steps + 1]]).astype(np.int64)
                safety = {**conflicts(traj), "occupancy": intervals(traj)}
            out.append(episode_record(
                self.counts["CA"][b], self.counts["CO"][b], self.counts["OOB"][b],
                self.success[b], ms, self.counts["TM"][b], self.counts["moves"][b], soc,
                instance=inst.name, steps=steps, **safety,
            ))
        return out
