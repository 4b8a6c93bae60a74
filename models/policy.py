"""The one PICO policy pipeline, batched (`pico eval`) and per agent (the ROS agent nodes).

Each tick, for every agent:
  1. observe (sim.observe: 4 FOV channels + goal vector);
  2. encode -> features, priority, message (the LSTM state carries over between ticks);
  3. CBRP election on the priorities (models.cbrp; the role state carries over);
  4. CBRP routing: heads broadcast the mean message of their view, every agent averages what it
     received (its own message if nothing came);
  5. act(features, received) -> 5 logits -> greedy argmax, optionally masked to the valid actions
     (not into an obstacle, out of the map or onto another agent, read from the observation).

`PicoPolicy` runs this for a whole BatchEnv; `AgentPolicy` is the same steps for one agent, split
where a decentralised agent has to talk (beacons, broadcasts). A test shows both give the same
actions. Priorities: "learned" uses the network's priority logit (the same order as its sigmoid,
with fewer float ties); "heuristic" is the paper's PICO-heuristic ablation, p = -mh_t / mh_0 with
mh the Manhattan distance to the goal (mh_0 taken as >= 1), exact ties broken by a random key drawn
per agent at reset (the paper picks one of the tied agents at random).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import torch

from sim.actions import DELTAS
from sim.observe import AGENTS, OBSTACLES, observe

from . import cbrp
from .cbrp import Beacon, CBRPConfig
from .export import LoadedModel, load_model

DEFAULT_MODEL = Path(__file__).resolve().parent / "pico_default.pt"
PRIORITIES = ("learned", "heuristic")
_TIE_EPS = 1e-9  # far below the smallest gap between distinct -mh_t/mh_0 values on maps < 1000 cells a side


@dataclass(frozen=True)
class PolicyConfig:
    cbrp: CBRPConfig = field(default_factory=CBRPConfig)
    mask: bool = False  # valid-action masking (off in the paper's test harness)
    priority: str = "learned"  # or "heuristic"

    def __post_init__(self):
        if self.priority not in PRIORITIES:
            raise ValueError(f"PolicyConfig.priority must be one of {PRIORITIES}, got {self.priority!r}")


def valid_actions(obs: np.ndarray) -> np.ndarray:
    """obs (..., 4, f, f) -> (..., 5) bool: the move's target cell holds no obstacle (out of the
    map counts as one) and no agent; staying is always valid."""
    r = obs.shape[-1] // 2
    cells = [(r + dr, r + dc) for dr, dc in DELTAS.tolist()]
    blocked = np.stack([(obs[..., OBSTACLES, i, j] > 0) | (obs[..., AGENTS, i, j] > 0) for i, j in cells], -1)
    blocked[..., 0] = False
    return ~blocked


def manhattan(pos: np.ndarray, goals: np.ndarray) -> np.ndarray:
    return np.abs(np.asarray(pos, np.int64) - np.asarray(goals, np.int64)).sum(-1)


def heuristic_priority(mh_t, mh_0, tie_key) -> np.ndarray:
    """-mh_t / max(mh_0, 1) plus a tiny random tie key in [0, 1): for equal mh_t the agent that
    started farther leads, exact ties go to the larger key."""
    return -np.asarray(mh_t, np.float64) / np.maximum(mh_0, 1) + _TIE_EPS * np.asarray(tie_key, np.float64)


def _greedy(logits: torch.Tensor, obs: np.ndarray, mask: bool) -> np.ndarray:
    if mask:
        valid = torch.from_numpy(valid_actions(obs).reshape(logits.shape))
        logits = logits.masked_fill(~valid, float("-inf"))
    return logits.argmax(-1).numpy().astype(np.int64)


def _resolve(model) -> LoadedModel:
    if isinstance(model, LoadedModel):
        return model
    path = Path(model) if model else DEFAULT_MODEL
    if not path.is_file():
        raise FileNotFoundError(f"PICO model {path} not found: pass --model FILE, or write one with "
                                "`pico export --checkpoint CKPT` (or --random-init for an untrained one)")
    return load_model(path)


class PicoPolicy:
    """The pipeline for a BatchEnv: `reset(env, rng)`, then `act(env, rng) -> (B, N)` per tick.

    `model` is a LoadedModel or a path (None: models/pico_default.pt). After each act, `state`
    holds the CBRP state and `last` the tick's priorities, messages, received messages and logits
    (of the episodes in `last["rows"]`, None: all)."""

    def __init__(self, model=None, cfg: PolicyConfig = PolicyConfig()):
        self.model = _resolve(model)
        self.cfg = cfg
        self.state: cbrp.CBRPState | None = None
        self.last: dict = {}

    def reset(self, env, rng: np.random.Generator):
        b, n = env.batch, env.n_agents
        hs = self.model.hidden_size
        self.h = torch.zeros(b * n, hs)
        self.c = torch.zeros(b * n, hs)
        self.state = cbrp.initial_state(b, n, self.cfg.cbrp)
        self.mh0 = manhattan(env.pos, env.goals)
        self.tie_key = rng.random((b, n)) if self.cfg.priority == "heuristic" else np.zeros((b, n))

    def act(self, env, rng: np.random.Generator) -> np.ndarray:
        """(B, N) actions for the env's state. Finished episodes are not computed (the env
        ignores their actions; they get 0); every episode's own pipeline is independent of the others."""
        live = np.flatnonzero(~env.done)
        if len(live) == env.batch:
            obs, goal_vec = env.observe()
            return self.step(obs, goal_vec, env.pos, env.goals)
        actions = np.zeros((env.batch, env.n_agents), dtype=np.int64)
        if len(live):
            obs, goal_vec = observe(env.grid[live], env.pos[live], env.goals[live], env.fov)
            actions[live] = self.step(obs, goal_vec, env.pos[live], env.goals[live], rows=live)
        return actions

    def step(self, obs: np.ndarray, goal_vec: np.ndarray, pos: np.ndarray, goals: np.ndarray,
             rows: np.ndarray | None = None) -> np.ndarray:
        """The tick from observations: obs (B,N,4,f,f), goal_vec (B,N,3), pos/goals (B,N,2).
        rows: which episodes of the batch these are (None: all of them, in order)."""
        if self.state is None:
            raise RuntimeError("PicoPolicy.step before reset")
        b, n = pos.shape[:2]
        full = rows is None
        hs = self.model.hidden_size
        h = self.h if full else self.h.view(-1, n, hs)[rows].reshape(b * n, hs)
        c = self.c if full else self.c.view(-1, n, hs)[rows].reshape(b * n, hs)
        state = self.state if full else cbrp.CBRPState(self.state.role[rows], self.state.wait[rows],
                                                       self.state.head[rows])
        m = self.model.module
        with torch.inference_mode():
            feats, prio, msg, h, c = m.encode(
                torch.from_numpy(obs.reshape((b * n,) + obs.shape[2:])),
                torch.from_numpy(goal_vec.reshape(b * n, 3)), h, c)
            if self.cfg.priority == "learned":
                p = prio.numpy().astype(np.float64).reshape(b, n)
            else:
                mh0, key = (self.mh0, self.tie_key) if full else (self.mh0[rows], self.tie_key[rows])
                p = heuristic_priority(manhattan(pos, goals), mh0, key)
            state = cbrp.elect(state, p, pos, self.cfg.cbrp)
            messages = msg.numpy().reshape(b, n, -1)
            received = cbrp.route(state, messages, pos, self.cfg.cbrp)
            logits = m.act(feats, torch.from_numpy(received.reshape(b * n, -1)))
            if full:
                self.h, self.c, self.state = h, c, state
            else:  # (inside inference mode: self.h may be an inference tensor)
                self.h.view(-1, n, hs)[rows] = h.view(b, n, hs)
                self.c.view(-1, n, hs)[rows] = c.view(b, n, hs)
                for k in ("role", "wait", "head"):
                    getattr(self.state, k)[rows] = getattr(state, k)
        self.last = {"rows": rows, "priority": p, "message": messages, "received": received,
                     "logits": logits.numpy().reshape(b, n, -1)}
        return _greedy(logits, obs, self.cfg.mask).reshape(b, n)


class AgentPolicy:
    """The same pipeline for one agent, in the order a decentralised agent runs it each tick:

        prio, msg = agent.encode(obs, goal_vec, pos, goal)   # then announce agent.beacon(), msg
        agent.elect(beacons)                                 # once per CBRP round
        if agent.is_head: send agent.broadcast(inbox)        # inbox: (id, pos, message) heard
        action = agent.decide(broadcasts)                    # broadcasts: (head id, pos, vector)

    `beacon()` must be announced at the start of each round (it carries the role before it)."""

    def __init__(self, model, agent_id: int, cfg: PolicyConfig = PolicyConfig()):
        self.model = _resolve(model)
        self.cfg = cfg
        self.agent_id = int(agent_id)

    def reset(self, start, goal, tie_key: float = 0.0):
        """start/goal (row, col); tie_key: the agent's random key for heuristic-priority ties."""
        hs = self.model.hidden_size
        self.h, self.c = torch.zeros(1, hs), torch.zeros(1, hs)
        self.state = cbrp.AgentState(self.agent_id, role=self.cfg.cbrp.initial_role)
        self.mh0 = int(manhattan(start, goal))
        self.tie_key = float(tie_key)
        self.pos = tuple(int(v) for v in start)
        self._tick = None

    def memory(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The LSTM state (h, c) the next encode starts from."""
        return self.h, self.c

    def encode(self, obs: np.ndarray, goal_vec: np.ndarray, pos, goal, encoded=None) -> tuple[float, np.ndarray]:
        """obs (4,f,f), goal_vec (3,) of this agent at `pos` -> (priority, message (M,)).
        encoded: the module's encode outputs for exactly these inputs and memory(), computed in a
        batch with other agents (pico_ros.agent_node.BatchingModule); None computes them here."""
        if encoded is None:
            with torch.inference_mode():
                encoded = self.model.module.encode(torch.from_numpy(np.array(obs, np.float32)[None]),
                                                   torch.from_numpy(np.array(goal_vec, np.float32)[None]),
                                                   self.h, self.c)
        feats, prio, msg, self.h, self.c = encoded
        self.pos = tuple(int(v) for v in pos)
        if self.cfg.priority == "learned":
            p = float(prio[0])
        else:
            p = float(heuristic_priority(manhattan(pos, goal), self.mh0, self.tie_key))
        self._tick = {"obs": obs, "features": feats, "priority": p, "message": msg[0].numpy()}
        return p, self._tick["message"]

    @property
    def is_head(self) -> bool:
        return self.state.role == cbrp.HEAD

    def beacon(self) -> Beacon:
        return Beacon(self.agent_id, self._tick["priority"], self.pos, self.state.role)

    def elect(self, beacons: Iterable[Beacon]) -> cbrp.AgentState:
        """One CBRP round on the beacons heard (call cfg.cbrp.rounds_per_step times per tick)."""
        self.state = cbrp.elect_one(self.state, self._tick["priority"], self.pos, beacons, self.cfg.cbrp)
        return self.state

    def broadcast(self, inbox: Iterable[tuple[int, Sequence[int], np.ndarray]]) -> np.ndarray:
        """What this head sends: the mean of its own message and those of the agents in view."""
        if not self.is_head:
            raise RuntimeError(f"agent {self.agent_id} is not a head; only heads broadcast")
        return cbrp.broadcast_one(self.agent_id, self.pos, self._tick["message"], inbox, self.cfg.cbrp)

    def receive(self, broadcasts: Iterable[tuple[int, Sequence[int], np.ndarray]]) -> np.ndarray:
        """The message the policy head gets from the broadcasts heard (a head includes its own)."""
        self._tick["received"] = cbrp.receive_one(self.agent_id, self.pos, self._tick["message"], broadcasts,
                                                  self.cfg.cbrp)
        return self._tick["received"]

    def act_inputs(self) -> tuple[torch.Tensor, np.ndarray]:
        """(features (1, H), received (M,)) of this tick, for a host that batches act()."""
        return self._tick["features"], self._tick["received"]

    def choose(self, logits: torch.Tensor) -> int:
        """The action from this tick's act() logits (1, A): greedy, masked if configured."""
        self._tick["logits"] = logits[0].numpy()
        return int(_greedy(logits, self._tick["obs"][None], self.cfg.mask)[0])

    def decide(self, broadcasts: Iterable[tuple[int, Sequence[int], np.ndarray]]) -> int:
        """receive + act + choose: the action from the broadcasts heard (a head includes its own).
        A host running many agents can instead batch act() over them (pico_ros.agent_node)."""
        received = self.receive(broadcasts)
        with torch.inference_mode():
            logits = self.model.module.act(self._tick["features"], torch.from_numpy(received[None]))
        return self.choose(logits)


# ---- planner registry (sim.planners) --------------------------------------------------------


def make_planner(options: dict | None = None) -> PicoPolicy:
    """`pico eval --planner pico [--model FILE] [--mask]`."""
    o = dict(options or {})
    return PicoPolicy(o.get("model"), PolicyConfig(mask=bool(o.get("mask", False))))


def make_heuristic_planner(options: dict | None = None) -> PicoPolicy:
    """`pico eval --planner pico-heuristic`: the paper's ablation, p = -mh_t / mh_0."""
    o = dict(options or {})
    return PicoPolicy(o.get("model"), PolicyConfig(mask=bool(o.get("mask", False)), priority="heuristic"))


def register() -> None:
    """Register both planners in sim's registry (sim.planners already names them lazily)."""
    from sim.planners import register_planner

    register_planner("pico", make_planner)
    register_planner("pico-heuristic", make_heuristic_planner)
