"""DAgger: expert labels on the states the learned policy itself visits.

For each episode: draw an instance from the training mixture, run the current policy (greedy,
unmasked, as in the evaluation) under the pico rules for a random number of steps (uniform in
1..`max_policy_steps`, stopping early when it succeeds), and take the state it reached (collisions,
detours, deadlocks included) as the start of a new expert episode: ODrM* plans from there and the
rollout is labelled as in models.dataset. The LSTM restarts from zero at that state, as it does at
the start of every training episode. Episode i uses default_rng([seed, i]) alone.
"""
from __future__ import annotations

import numpy as np

from sim.env import BatchEnv
from sim.instance import Instance

from .dataset import Episode, SampleConfig, expert_rollout, label_episode, sample_instance


def dagger_episode(policy, cfg: SampleConfig, rng: np.random.Generator, max_policy_steps: int = 128,
                   max_tries: int = 20) -> Episode:
    """One DAgger episode (module docstring); `policy` is a models.policy.PicoPolicy."""
    for _ in range(max_tries):
        inst = sample_instance(cfg, rng)
        env = BatchEnv([inst], rules="pico", max_steps=cfg.max_steps)
        policy.reset(env, rng)
        for _ in range(int(rng.integers(1, max_policy_steps + 1))):
            if env.done[0]:
                break
            env.step(policy.act(env, rng))
        if env.done[0] and env.success[0]:
            continue  # the policy already solves it: nothing to correct
        start = Instance(inst.grid, env.pos[0].copy(), inst.goals, name=inst.name + f"-dagger-t{env.t}")
        out = expert_rollout(start, cfg, rng)
        if out is None or len(out[1]) == 0 or not out[2]:
            continue
        pos, acts, ok, replans = out
        return label_episode(inst.grid, inst.goals, pos, acts, ok, replans)
    raise RuntimeError(f"no DAgger episode in {max_tries} tries")
