"""Imitation data: ODrM* solutions of random instances, unrolled into labelled episodes.

An episode is stored compactly, as the positions the agents went through; observations are
recomputed with sim.observe when training (cheap, and by construction what the agent sees):
  grid (H,W) bool, goals (N,2), pos (T+1,N,2) int16, action (T,N) int8, priority / blocking (T,N) uint8
  (on-goal is pos[:-1] == goals). Step t pairs the observation at pos[t] with the labels at t.

How an expert episode is made (`expert_episode`):
  1. draw an instance from the sampling mixture (`SampleConfig`), plan it with ODrM*;
  2. execute the plan in a BatchEnv under the *evaluation* rules (`pico`: sequential in id order,
     so following a higher-id agent fails) with sim.planners.PathFollower, so the states are the
     ones an agent meets at test time;
  3. a move that the rules blocked is labelled "stay" (its effect), and the expert replans from the
     current positions, so the rest of the episode is again a collision-free expert plan.
Labels: models.labels.

Shards (written by models.datagen): `shard_{k:05d}.npz` holds episodes [k*E, (k+1)*E); episode i is drawn from
default_rng([seed, i]) alone, so the data does not depend on the number of workers or on where a
run was resumed. Existing shards are skipped (written to a temp file, then renamed).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.env import BatchEnv
from sim.distance import distance_maps
from sim.generate import PRESETS, draw_warehouse, generate, place_agents
from sim.instance import Instance
from sim.odrmstar import odrmstar
from sim.planners import PathFollower
from sim.rules import RULES, Event

from .labels import blocking_labels, priority_labels


@dataclass(frozen=True)
class SampleConfig:
    """The training-instance mixture. `preset` "mix" (default): square sides, uniform density in
    [0, max_density] and agent counts drawn from the tables below, agents capped at
    free cells / `min_free_per_agent`; "warehouse": sim.generate's warehouse floors (a drawn
    layout of shelf blocks and aisles), `sides` the height, the width 1-2x it, agents as in mix;
    "primal" / "pico": sim.generate's presets (8 agents).
    The mix covers the 20x20, 8-64 agent test family without using any test instance."""

    preset: str = "mix"
    sides: tuple = ((10, 0.1), (15, 0.15), (20, 0.6), (25, 0.1), (30, 0.05))
    agents: tuple = ((8, 0.3), (16, 0.3), (32, 0.25), (64, 0.15))
    max_density: float = 0.35
    min_free_per_agent: int = 4
    eps: float = 2.0  # ODrM* inflation (paper)
    time_limit: float = 0.5  # s per plan; unsolved instances are redrawn
    max_steps: int = 256
    max_replans: int = 100  # a rollout that needs more is given up (and the instance redrawn)
    # "effect": a move the pico rules block this step (a follow of a higher-id agent) is labelled
    # stay, what it did; "intent": the expert's planned move. Agents cannot see ids, so either label
    # is noisy for follows: "effect" makes crowds wait, "intent" makes agents push into occupied
    # cells (tried in this session: worse, see docs/training.md), so "effect" is the default.
    # "lookahead" (fleet DAgger): the expert's next planned move that is not a wait; the priority
    # label stays that of its first planned step (who goes now). In the fleet setting the claim
    # rule, not the network, turns a move that cannot go through into a stay.
    labels: str = "effect"
    conflicts: str = "primal"  # ODrM* conflict rules (sim.odrmstar) for the expert
    # Fleet DAgger's labeller where ODrM* does not plan in time: "pibt" (centralised PIBT's joint
    # move) or "lacam" (sim.lacam's plan from that state, complete and fast in crowds).
    fallback: str = "pibt"
    rules: str = "pico"  # fleet DAgger: the step rules the policy's episodes run under (sim.rules)

    def __post_init__(self):
        if self.preset not in ("mix", "warehouse", *PRESETS):
            raise ValueError(f"SampleConfig.preset must be 'mix', 'warehouse' or one of {sorted(PRESETS)}, "
                             f"got {self.preset!r}")
        if self.rules not in RULES:
            raise ValueError(f"SampleConfig.rules must be one of {', '.join(RULES)}, got {self.rules!r}")
        if self.min_free_per_agent < 1:
            raise ValueError(f"SampleConfig.min_free_per_agent must be >= 1, got {self.min_free_per_agent}")
        for name, table in (("sides", self.sides), ("agents", self.agents)):
            p = np.array([q for _, q in table], float)
            if len(p) == 0 or (p < 0).any() or abs(p.sum() - 1) > 1e-6:
                raise ValueError(f"SampleConfig.{name}: probabilities must be >= 0 and sum to 1, got {table}")
        if self.labels not in ("intent", "effect", "lookahead"):
            raise ValueError(f"SampleConfig.labels must be 'intent', 'effect' or 'lookahead', got {self.labels!r}")
        if self.fallback not in ("pibt", "lacam"):
            raise ValueError(f"SampleConfig.fallback must be 'pibt' or 'lacam', got {self.fallback!r}")
        if not 0 <= self.max_density < 1:
            raise ValueError(f"SampleConfig.max_density must be in [0, 1), got {self.max_density}")


def _pick(table, rng):
    p = np.array([q for _, q in table], float)
    return table[int(rng.choice(len(p), p=p / p.sum()))][0]


def sample_instance(cfg: SampleConfig, rng: np.random.Generator) -> Instance:
    if cfg.preset == "warehouse":
        height = int(_pick(cfg.sides, rng))
        return draw_warehouse(height, int(_pick(cfg.agents, rng)), rng, cfg.min_free_per_agent)
    if cfg.preset != "mix":
        return generate(PRESETS[cfg.preset], rng)
    side = int(_pick(cfg.sides, rng))
    density = float(rng.uniform(0, cfg.max_density))
    grid = rng.random((side, side)) < density
    n = int(_pick(cfg.agents, rng))
    n = max(1, min(n, int((~grid).sum()) // cfg.min_free_per_agent))
    inst = place_agents(grid, n, rng, name=f"mix-{side}x{side}-d{density:.3f}-{n}a")
    inst.meta.update(size=side, density=density)
    return inst


@dataclass
class Episode:
    grid: np.ndarray
    goals: np.ndarray
    pos: np.ndarray  # (T+1, N, 2)
    action: np.ndarray  # (T, N)
    priority: np.ndarray  # (T, N)
    blocking: np.ndarray  # (T, N)
    success: bool = True
    replans: int = 0

    @property
    def length(self) -> int:
        return len(self.action)

    @property
    def n_agents(self) -> int:
        return self.goals.shape[0]

    @property
    def on_goal(self) -> np.ndarray:
        return (self.pos[:-1] == self.goals[None]).all(-1).astype(np.uint8)


def label_episode(grid, goals, pos, actions, success=True, replans=0, priority_actions=None) -> Episode:
    """Attach the labels of models.labels to a trajectory pos (T+1,N,2) / actions (T,N); the
    priority labels come from `priority_actions` (T,N) where given (lookahead labels), else `actions`."""
    grid = np.asarray(grid, bool)
    goals = np.asarray(goals, np.int64)
    pos = np.asarray(pos, np.int64)
    actions = np.asarray(actions, np.int64)
    dist = distance_maps(grid, goals)
    prio = priority_labels(dist, pos[:-1], actions if priority_actions is None else
                           np.asarray(priority_actions, np.int64), goals)
    block = blocking_labels(grid, pos[:-1], goals, dist=dist)
    return Episode(grid, goals.astype(np.int16), pos.astype(np.int16), actions.astype(np.int8),
                   prio, block, bool(success), int(replans))


def expert_rollout(inst: Instance, cfg: SampleConfig, rng: np.random.Generator, plan=None):
    """Execute ODrM*'s plan of `inst` under the pico rules, replanning after a blocked move; the
    labels are the planned moves or their effects (cfg.labels).
    Returns (pos (T+1,N,2), actions (T,N), success, replans), or None when ODrM* fails at t=0."""
    plan = plan if plan is not None else odrmstar(inst, cfg.eps, cfg.time_limit, conflicts=cfg.conflicts)
    if not plan.solved:
        return None
    env = BatchEnv([inst], rules="pico", max_steps=cfg.max_steps)
    follower = PathFollower([plan.paths])
    follower.reset(env, rng)
    pos, acts, replans = [env.pos[0].copy()], [], 0
    while not env.done[0] and replans <= cfg.max_replans:
        a = follower.act(env, rng)
        ev = env.step(a)
        blocked = ev[0] == Event.AGENT
        acts.append(np.where(blocked, 0, a[0]) if cfg.labels == "effect" else a[0].copy())
        pos.append(env.pos[0].copy())
        if blocked.any() and not env.done[0]:
            # Nobody moved (e.g. a rotation, which the pico rules never allow): the same plan would
            # come back, so replan with the agents in a random order, which changes ODrM*'s ties.
            stuck = (pos[-1] == pos[-2]).all()
            order = rng.permutation(inst.n_agents) if stuck else np.arange(inst.n_agents)
            re = odrmstar(Instance(inst.grid, env.pos[0][order], inst.goals[order]), cfg.eps, cfg.time_limit,
                          conflicts=cfg.conflicts)
            if re.solved:  # else keep following the old plan (PathFollower waits it out)
                replans += 1
                follower = PathFollower([re.paths[np.argsort(order)]])
                follower.reset(env, rng)
    return np.stack(pos), np.stack(acts) if acts else np.zeros((0, inst.n_agents), np.int64), \
        bool(env.success[0]), replans


def expert_episode(cfg: SampleConfig, rng: np.random.Generator, max_tries: int = 20) -> Episode:
    """Draw instances until ODrM* solves one whose rollout under the pico rules succeeds (and needs
    at least one step); label that rollout. Dropping the rest biases the data a little toward
    easier instances: the expert has nothing reliable to teach there anyway."""
    for _ in range(max_tries):
        inst = sample_instance(cfg, rng)
        out = expert_rollout(inst, cfg, rng)
        if out is None or len(out[1]) == 0 or not out[2]:
            continue
        pos, acts, ok, replans = out
        return label_episode(inst.grid, inst.goals, pos, acts, ok, replans)
    raise RuntimeError(f"ODrM* solved none of {max_tries} instances drawn from {cfg}")


# ---- shards ------------------------------------------------------------------------------------

_FIELDS = ("grid", "goals", "pos", "action", "priority", "blocking")


def save_shard(path, episodes: list[Episode]) -> None:
    arrays = {}
    for i, e in enumerate(episodes):
        for f in _FIELDS:
            arrays[f"{i}/{f}"] = getattr(e, f)
        arrays[f"{i}/meta"] = np.array([e.success, e.replans], np.int64)
    path = Path(path)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def load_shard(path) -> list[Episode]:
    with np.load(path) as z:
        n = len({k.split("/")[0] for k in z.files})
        out = []
        for i in range(n):
            meta = z[f"{i}/meta"]
            out.append(Episode(*(z[f"{i}/{f}"] for f in _FIELDS), success=bool(meta[0]), replans=int(meta[1])))
    return out


def load_dir(root) -> list[Episode]:
    files = sorted(Path(root).glob("shard_*.npz"))
    files = [f for f in files if not f.name.endswith(".tmp.npz")]
    if not files:
        raise FileNotFoundError(f"no shard_*.npz under {root}: run `pico datagen --out {root}` first")
    return [e for f in files for e in load_shard(f)]
