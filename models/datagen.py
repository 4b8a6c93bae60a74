"""`pico datagen`: the imitation data set, written as shards of labelled episodes (models.dataset):
plain expert episodes, or with a policy (`policy`) DAgger episodes (models.dagger), or shielded
self-play episodes. The shards' layout and seeding: models.dataset.
"""
from __future__ import annotations

import json
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .dagger import dagger_episode, fleet_episode, shielded_episode
from .dataset import SampleConfig, expert_episode, save_shard


@dataclass(frozen=True)
class DataGenConfig:
    episodes: int = 1000
    seed: int = 0
    shard_size: int = 50
    workers: int = 2
    sample: SampleConfig = field(default_factory=SampleConfig)
    policy: str | None = None  # a model file: DAgger episodes (models.dagger) instead of plain ones
    max_policy_steps: int = 128
    policy_unstick: int = 0  # DAgger: the policy runs with PolicyConfig.unstick = this
    policy_shield: float | None = None  # with `policy`: shielded self-play episodes (models.dagger.shielded_episode)
    # with `policy`: fleet-setting DAgger (models.dagger.fleet_episode): the policy runs in the
    # preset `fleet` with goal_bias drawn per episode from `fleet_goal_bias` (0: no bias, no LRTA*)
    policy_fleet: bool = False
    fleet_goal_bias: tuple = (3.0,)
    fleet_overrides: dict = field(default_factory=dict)  # with policy_fleet: Settings fields over the preset


# DataGenConfig fields and their defaults (as JSON)
OPTIONAL_META = {"policy_unstick": 0, "policy_shield": None, "policy_fleet": False, "fleet_goal_bias": [3.0],
                 "fleet_overrides": {}}


def fleet_config(goal_bias: float | None = None, overrides: dict | None = None, rules: str = "pico"):
    """The setting fleet-setting DAgger runs the policy in: the preset `fleet` (coordinate, unstick,
    yield, make-way, learn_distance) with `overrides` (Settings fields, e.g. push) and this goal
    bias (None: the preset's; learn_distance only with a bias), settling moves for `rules`."""
    import dataclasses

    from sim.settings import preset

    from .policy import PolicyConfig

    fleet = dataclasses.replace(preset("fleet"), **(overrides or {}))
    goal_bias = fleet.goal_bias if goal_bias is None else goal_bias
    return PolicyConfig(settings=dataclasses.replace(fleet, goal_bias=float(goal_bias),
                                                     learn_distance=fleet.learn_distance and bool(goal_bias)),
                        rules=rules)


def _make_shard(args) -> tuple[int, int, float]:
    path, first, count, seed, sample, policy, max_policy_steps, unstick, shield, fleet, overrides = args
    t0 = time.perf_counter()
    if policy is None:
        eps = [expert_episode(sample, np.random.default_rng([seed, i])) for i in range(first, first + count)]
    else:
        import torch

        from sim.settings import Settings

        from .policy import PicoPolicy, PolicyConfig

        torch.set_num_threads(1)  # one per worker process
        if fleet is not None:
            pols = {b: PicoPolicy(policy, fleet_config(b, overrides, sample.rules)) for b in fleet}
            eps = []
            for i in range(first, first + count):
                rng = np.random.default_rng([seed, i])
                beta = fleet[int(rng.integers(len(fleet)))]
                eps.append(fleet_episode(pols[beta], sample, rng, max_policy_steps))
        elif shield is None:
            pol = PicoPolicy(policy, PolicyConfig(settings=Settings(unstick=unstick)))
            eps = [dagger_episode(pol, sample, np.random.default_rng([seed, i]), max_policy_steps)
                   for i in range(first, first + count)]
        else:
            pol = PicoPolicy(policy, PolicyConfig(settings=Settings(unstick=unstick, shield=True,
                                                                 shield_beta=shield)))
            eps = [shielded_episode(pol, sample, np.random.default_rng([seed, i])) for i in range(first, first + count)]
    save_shard(path, eps)
    return count, sum(e.length * e.n_agents for e in eps), time.perf_counter() - t0


def generate_dataset(out, cfg: DataGenConfig, progress: bool = True) -> dict:
    """Write the shards of `cfg` under `out` (skipping existing ones); returns a summary dict
    (also written to out/datagen.json)."""
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    meta_path = out / "datagen.json"
    meta = {"seed": cfg.seed, "shard_size": cfg.shard_size, "sample": asdict(cfg.sample),
            "policy": cfg.policy, "max_policy_steps": cfg.max_policy_steps}
    # written only when set, so that folders from before these options existed still resume
    meta |= {k: getattr(cfg, k) for k, default in OPTIONAL_META.items()
             if json.loads(json.dumps(getattr(cfg, k))) != default}
    if meta_path.is_file():
        old, new = json.loads(meta_path.read_text()), json.loads(json.dumps(meta))
        # sample fields added since a folder was written read as their defaults
        old["sample"] = json.loads(json.dumps(asdict(SampleConfig()))) | old.get("sample", {})
        if any(old.get(k, OPTIONAL_META.get(k)) != new.get(k, OPTIONAL_META.get(k)) for k in set(new) | set(OPTIONAL_META)):
            raise ValueError(f"{out} holds data of another config ({meta_path}); use a new --out")
    jobs = []
    for k, first in enumerate(range(0, cfg.episodes, cfg.shard_size)):
        path = out / f"shard_{k:05d}.npz"
        if not path.is_file():
            jobs.append((path, first, min(cfg.shard_size, cfg.episodes - first), cfg.seed, cfg.sample,
                         cfg.policy, cfg.max_policy_steps, cfg.policy_unstick, cfg.policy_shield,
                         tuple(cfg.fleet_goal_bias) if cfg.policy_fleet else None, dict(cfg.fleet_overrides)))
    done_eps = cfg.episodes - sum(j[2] for j in jobs)
    bar = tqdm(total=cfg.episodes, initial=done_eps, unit="ep", desc="datagen", disable=not progress)
    samples, t0 = 0, time.perf_counter()
    if cfg.workers <= 1 or len(jobs) <= 1:
        results = map(_make_shard, jobs)
    else:
        pool = ProcessPoolExecutor(max_workers=cfg.workers)
        results = pool.map(_make_shard, jobs)
    try:
        for count, s, _ in results:
            samples += s
            bar.update(count)
            bar.set_postfix(samples=samples)
    finally:
        if cfg.workers > 1 and len(jobs) > 1:
            pool.shutdown(cancel_futures=True)
        bar.close()
    meta.update(episodes=cfg.episodes, new_samples=samples, wall_s=round(time.perf_counter() - t0, 1))
    meta_path.write_text(json.dumps(meta, indent=1) + "\n")
    return meta
