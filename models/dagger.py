"""DAgger: expert labels on the states the learned policy itself visits.

One episode: draw an instance from the training mixture and run the current policy on it (greedy,
unmasked, pico rules, as in the evaluation) for a random number of steps (uniform in
1..`max_policy_steps`). Every state it visits is labelled with the expert's action from that state
(ODrM* replans from there; its first joint move, labelled as in models.dataset: the planned
moves, or their effects with SampleConfig.labels "effect"). Then the expert takes over from the last state and its rollout
finishes the episode. The stored episode is the policy's prefix followed by the expert's
continuation, so training unrolls the LSTM through the policy's own history (stuck agents, bumps,
long episodes) and learns the expert's way out. Episode i uses default_rng([seed, i]) alone.

`fleet_episode` is DAgger in the protocol the product runs (`pico datagen --policy M
--policy-fleet`): the policy runs a whole episode in the fleet setting (local coordination with
the claims round, unstick, yield, make-way, goal bias, LRTA*: a models.policy.PolicyConfig), and
every state it reaches is labelled with the expert's next joint move from there. ODrM* is the
expert where it plans in time; in the crowded states where it does not (most of the 64-agent
ones at density >= 0.2, exactly where the fleet setting fails) the label is centralised PIBT's
joint move (sim.pibt with no learned scores: BFS distances, ages as priorities, kept over the
episode), so those episodes are kept instead of biasing the data toward easy ones.
"""
from __future__ import annotations

import numpy as np

from sim.actions import DELTAS
from sim.env import BatchEnv
from sim.instance import Instance
from sim.lacam import plan as lacam_plan
from sim.odrmstar import odrmstar
from sim.pibt import Shield, ShieldConfig
from sim.rules import Event, step

from .dataset import Episode, SampleConfig, expert_rollout, label_episode, sample_instance

_ACTION_OF = {tuple(d): i for i, d in enumerate(DELTAS.tolist())}


def expert_paths(grid: np.ndarray, pos: np.ndarray, goals: np.ndarray, cfg: SampleConfig,
                 fallback: bool = False) -> tuple[np.ndarray | None, bool]:
    """The expert's plan from `pos`, (N,T,2) paths or None, and whether a fallback made it:
    ODrM*'s plan, or where it fails and `fallback` is set LaCAM's (runs under the pico rules)."""
    plan = odrmstar(Instance(grid, pos, goals), cfg.eps, cfg.time_limit, conflicts=cfg.conflicts)
    if plan.solved or not fallback:
        return (plan.paths if plan.solved else None), False
    plan = lacam_plan(grid, pos, goals, time_limit_s=max(cfg.time_limit, 1.0), seed=0, rules="pico")
    return (plan.paths if plan.solved else None), True


def _moves(pos: np.ndarray, nxt: np.ndarray) -> np.ndarray:
    return np.array([_ACTION_OF[tuple(d)] for d in (nxt - pos).tolist()], dtype=np.int64)


def plan_labels(grid: np.ndarray, pos: np.ndarray, goals: np.ndarray, paths: np.ndarray, labels: str
                ) -> tuple[np.ndarray, np.ndarray]:
    """The action labels of a plan `paths` (N,T,2) from `pos` and its first joint move, both (N,):
    "intent" the planned first moves, "effect" those the pico rules would block set to stay,
    "lookahead" for an agent off its goal its first planned move that is not a wait (an agent on
    its goal keeps its first move: it should not leave early to make way later)."""
    first = _moves(pos, paths[:, min(1, paths.shape[1] - 1)])
    if labels == "intent":
        return first, first
    if labels == "effect":
        _, ev = step(grid[None], pos[None].astype(np.int64), first[None], "pico")
        return np.where(ev[0] == Event.AGENT, 0, first), first
    steps = np.diff(paths, axis=1)  # (N,T-1,2)
    moving = steps.any(-1)
    k = np.where(moving.any(1), moving.argmax(1), 0)
    ahead = np.array([_ACTION_OF[tuple(steps[i, k[i]])] if moving[i].any() else 0 for i in range(len(pos))],
                     dtype=np.int64)
    on_goal = (pos == goals).all(-1)
    return np.where(on_goal, first, ahead), first


def expert_action(grid: np.ndarray, pos: np.ndarray, goals: np.ndarray, cfg: SampleConfig) -> np.ndarray | None:
    """(N,) the expert's next joint action from `pos` (labelled as cfg.labels says), None if ODrM* fails."""
    paths, _ = expert_paths(grid, pos, goals, cfg)
    return None if paths is None else plan_labels(grid, pos, goals, paths, cfg.labels)[0]


def dagger_episode(policy, cfg: SampleConfig, rng: np.random.Generator, max_policy_steps: int = 128,
                   max_tries: int = 20) -> Episode:
    """One DAgger episode (module docstring); `policy` is a models.policy.PicoPolicy."""
    for _ in range(max_tries):
        inst = sample_instance(cfg, rng)
        env = BatchEnv([inst], rules="pico", max_steps=cfg.max_steps)
        policy.reset(env, rng)
        pos, acts = [env.pos[0].copy()], []
        for _ in range(int(rng.integers(1, max_policy_steps + 1))):
            if env.done[0]:
                break
            a = expert_action(inst.grid, env.pos[0], inst.goals, cfg)
            if a is None:
                break
            acts.append(a)
            env.step(policy.act(env, rng))
            pos.append(env.pos[0].copy())
        if not env.success[0]:  # the expert finishes the episode from where the policy left it
            out = expert_rollout(Instance(inst.grid, env.pos[0].copy(), inst.goals), cfg, rng)
            if out is None or not out[2]:
                continue
            pos = pos[:-1] + list(out[0])
            acts = acts + list(out[1])
        if not acts:
            continue
        return label_episode(inst.grid, inst.goals, np.stack(pos), np.stack(acts), True, 0)
    raise RuntimeError(f"no DAgger episode in {max_tries} tries")


def shielded_episode(policy, cfg: SampleConfig, rng: np.random.Generator) -> Episode:
    """Self-distillation data (`pico datagen --policy M --policy-shield BETA`): `policy` (a
    PicoPolicy with PolicyConfig.shield set) runs a whole episode from the training mixture, and
    every state is labelled with the shield's joint action, the one it executed. No expert: the
    greedy network learns what the shield made of its own logits (waiting, making way)."""
    inst = sample_instance(cfg, rng)
    env = BatchEnv([inst], rules="pico", max_steps=cfg.max_steps)
    policy.reset(env, rng)
    pos, acts = [env.pos[0].copy()], []
    while not env.done[0]:
        acts.append(policy.act(env, rng)[0])
        env.step(acts[-1][None])
        pos.append(env.pos[0].copy())
    return label_episode(inst.grid, inst.goals, np.stack(pos), np.stack(acts), bool(env.success[0]), 0)


def fleet_episode(policy, cfg: SampleConfig, rng: np.random.Generator, max_policy_steps: int | None = None
                  ) -> Episode:
    """One fleet-setting DAgger episode (module docstring); `policy` is a models.policy.PicoPolicy
    whose PolicyConfig is the fleet setting. The policy runs to the end (or `max_policy_steps`)."""
    inst = sample_instance(cfg, rng)
    env = BatchEnv([inst], rules=cfg.rules, max_steps=cfg.max_steps)
    policy.reset(env, rng)
    pibt = Shield(ShieldConfig(beta=1.0))
    pibt.reset(env.grid, env.goals)
    none = np.zeros((1, inst.n_agents, len(DELTAS)))
    pos, acts, firsts, fallbacks = [env.pos[0].copy()], [], [], 0
    limit = cfg.max_steps if max_policy_steps is None else min(cfg.max_steps, max_policy_steps)
    lacam = cfg.fallback == "lacam"
    for _ in range(limit):
        if env.done[0]:
            break
        here = env.pos[0]
        pibt_move = None if lacam else pibt.actions(env.pos, none, none[..., 0])[0]  # every tick: ages count
        paths, fell_back = expert_paths(inst.grid, here, inst.goals, cfg, fallback=lacam)
        if paths is None:  # PIBT's move, or with LaCAM (which failed too) unlabelled: masked in training
            a = first = pibt_move if pibt_move is not None else np.full(inst.n_agents, -1, np.int64)
        else:
            a, first = plan_labels(inst.grid, here, inst.goals, paths, cfg.labels)
        fallbacks += fell_back or paths is None
        acts.append(a)
        firsts.append(first)
        env.step(policy.act(env, rng))
        pos.append(env.pos[0].copy())
    return label_episode(inst.grid, inst.goals, np.stack(pos), np.stack(acts), bool(env.success[0]), fallbacks,
                         priority_actions=np.stack(firsts))
