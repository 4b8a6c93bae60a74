"""The PICO agents of the asynchronous world (sim.async_exec, `pico eval --async`): one
models.policy.AgentPolicy per agent (the per-agent pipeline the ROS agents run), fed from the
newest reports it has heard instead of one exchange per tick.

When its AGV is idle at a cell an agent runs the pipeline once, from what it has heard of the
agents in its view (their cells; the goal, priority, role, message, broadcast and waiting count of
their own last decision):

  observe (sim.observe.observe_one) -> encode -> CBRP rounds on the neighbours' last beacons ->
  broadcast, if head, the mean of their last messages -> receive the last broadcasts of the heads
  in view -> act -> choose -> the claim (sim.holding then decides whether it may go).

With make_way, an agent whose move did not go while a higher-ranked neighbour claimed its cell
steps aside at its next decision (sim.coordinate.asked_one on the claims heard).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim import coordinate
from sim.async_exec import ACTIONS, Decider
from sim.observe import observe_one
from sim.settings import from_mapping

from .cbrp import Beacon
from .policy import AgentPolicy, PolicyConfig


@dataclass(frozen=True)
class Said:
    """What an agent's reports carry from its last decision."""

    goal: tuple
    priority: float
    role: int
    message: np.ndarray
    cast: np.ndarray | None  # its broadcast, when it is a head
    waiting: int


PUSH_NEEDS_A_TICK = ("push (PIBT over one tick's moves) needs a global tick, and asynchronous execution has none; "
                     "on warehouse floors use the warehouse preset's guidance without it: --preset fleet "
                     "--highways 30 --lanes 3 --unstick 3")


def _action(cell, target) -> int:
    """The action from `cell` to the neighbouring `target` (None: stay)."""
    return 0 if target is None else ACTIONS[(target[0] - cell[0], target[1] - cell[1])]


class PicoAgents(Decider):
    """Decider for sim.async_exec: model (LoadedModel or path, None: shipped), PolicyConfig."""

    def __init__(self, model=None, cfg: PolicyConfig = PolicyConfig()):
        if cfg.settings.shield:
            raise ValueError("the collision shield chooses a joint action at one tick; asynchronous execution "
                             "has no such tick (use the decentralised settings)")
        if cfg.settings.push:
            raise ValueError(PUSH_NEEDS_A_TICK)
        self.cfg = cfg
        self.model = AgentPolicy(model, 0, cfg).model
        self.view_radius = self.model.config.fov // 2  # the agents in its window

    def reset(self, grid, starts, goals, rng):
        self.set_map(grid)
        for i, (s, g, gen) in enumerate(zip(starts.tolist(), goals.tolist(), rng.spawn(len(starts)))):
            self.join(i, s, g, gen)

    def set_map(self, grid) -> None:
        """A new episode's map; the agents join it with `join` (reset does both)."""
        self.grid = np.asarray(grid, dtype=bool)
        self.fov = 2 * self.view_radius + 1
        self.agents, self.claimed = {}, {}

    def join(self, agent: int, start, goal, rng: np.random.Generator) -> None:
        """Agent `agent` starts on `start` for `goal` (a ROS process hosts some of the agents only)."""
        a = AgentPolicy(self.model, agent, self.cfg)
        a.reset(list(start), list(goal), 0.0, rng)
        a.set_map(self.grid)
        self.agents[agent], self.claimed[agent] = a, 0

    def decide(self, agent, cell, goal, view):
        a = self.agents[agent]
        if tuple(int(v) for v in goal) != a.goal:  # lifelong: its next errand (the LSTM memory carries on)
            a.set_goal(goal, cell)
        said = [(j, r, p) for j, r, p in view if p is not None]
        fov, vec = observe_one(self.grid, cell, goal, [(r.cell, p.goal if p else r.cell) for _, r, p in view],
                               self.fov)
        priority, message = a.encode(fov, vec, cell, goal)
        beacons = [Beacon(j, p.priority, r.cell, p.role) for j, r, p in said]
        for _ in range(self.cfg.cbrp.rounds_per_step):
            a.elect(beacons)
        casts = [(j, r.cell, p.cast) for j, r, p in said if p.cast is not None]
        cast = None
        if a.is_head:
            cast = a.broadcast([(j, r.cell, p.message) for j, r, p in said])
            casts = sorted(casts + [(agent, cell, cast)], key=lambda c: c[0])
        a.decide(casts, [(r.cell[0], r.cell[1], p.waiting) for _, r, p in said])
        claim = a.claim()[3]
        self.claimed[agent] = claim
        return claim, priority, Said(tuple(goal), priority, int(a.state.role), message, cast, a.waiting)

    def settled(self, agent, action, view):
        if not self.cfg.settings.make_way:
            return
        a = self.agents[agent]
        claims = [(agent, *a.pos, self.claimed[agent], a.claim()[4])]
        claims += [(j, *r.cell, _action(r.cell, r.claim), r.precedence) for j, r, _ in view]
        a.asked = coordinate.asked_one(agent, claims, action)


def make_agents(options: dict | None = None) -> PicoAgents:
    """`pico eval --async --planner pico`: options hold `model`, `preset` and Settings fields."""
    o = dict(options or {})
    return PicoAgents(o.get("model"), PolicyConfig(priority="learned", settings=from_mapping(o)[0]))
