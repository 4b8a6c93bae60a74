"""`pico datagen`: ODrM* imitation data as compressed shards (models.dataset)."""
from __future__ import annotations

import argparse
import json
import sys

HELP = "generate imitation-learning data from ODrM* (resumable shards)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output folder (e.g. runs/data/mix); reruns resume")
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--preset", default="mix", choices=["mix", "warehouse", "primal", "pico"],
                   help="instance distribution: mix (sides 10-30, 8-64 agents, density 0-0.35), warehouse "
                        "(sim.generate's shelf-and-aisle floors: --sides the height, the width 1-2x it), "
                        "or sim.generate's PRIMAL / PICO training presets (8 agents)")
    p.add_argument("--min-free-per-agent", type=int, default=4, metavar="K",
                   help="mix and warehouse: agents capped at the free cells / K (default 4)")
    p.add_argument("--rules", choices=["pico", "simultaneous"], default="pico",
                   help="with --policy-fleet: the step rules the policy's episodes run under (default pico)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--shard-size", type=int, default=50, help="episodes per shard")
    p.add_argument("--workers", type=int, default=2, help="worker processes")
    p.add_argument("--time-limit", type=float, default=0.5, help="ODrM* seconds per plan")
    p.add_argument("--sides", default=None, help="mix and warehouse: side:p,... e.g. 10:0.5,20:0.5")
    p.add_argument("--agents", default=None, help="mix and warehouse: n:p,... e.g. 8:0.5,16:0.5")
    p.add_argument("--policy", default=None, metavar="MODEL",
                   help="DAgger: expert-label the states this model's policy visits (models.dagger)")
    p.add_argument("--max-policy-steps", type=int, default=128, help="DAgger: policy steps before the expert takes over")
    p.add_argument("--policy-unstick", type=int, default=0, metavar="K",
                   help="DAgger: run the policy with --unstick K (models.policy.PolicyConfig.unstick)")
    p.add_argument("--policy-shield", type=float, default=None, metavar="BETA",
                   help="with --policy: no expert; the policy runs whole episodes with the collision shield "
                        "(--shield BETA) and each state is labelled with the shield's action (self-distillation)")
    p.add_argument("--policy-fleet", action="store_true",
                   help="with --policy: DAgger in the fleet setting (coordinate, unstick 10, yield 5, make-way, "
                        "goal bias, learn-distance; models.dagger.fleet_episode), the expert labelling every state")
    p.add_argument("--fleet-goal-bias", type=float, nargs="+", default=[3.0], metavar="BETA",
                   help="with --policy-fleet: goal biases, one drawn per episode (0: no bias, no learn-distance)")
    p.add_argument("--fleet-set", action="append", default=[], metavar="NAME=VALUE",
                   help="with --policy-fleet: a setting of the policy over the preset fleet's, e.g. push=true "
                        "(any field of sim.settings.Settings; repeatable)")
    p.add_argument("--labels", choices=["effect", "intent", "lookahead"], default="effect",
                   help="effect: a move the pico rules block this step is labelled stay (what it did); "
                        "intent: the expert's planned move; lookahead (with --policy-fleet): its next planned "
                        "move that is not a wait (models.dataset.SampleConfig)")
    p.add_argument("--fallback", choices=["pibt", "lacam"], default="pibt",
                   help="with --policy-fleet: the labeller where ODrM* does not plan in time")
    p.add_argument("--conflicts", choices=["primal", "no_rotation", "id_order"], default="primal",
                   help="ODrM*'s conflict rules for the expert (sim.odrmstar)")
    p.add_argument("--quiet", action="store_true")


def _table(text: str | None, what: str):
    if text is None:
        return None
    try:
        return tuple((int(k), float(v)) for k, v in (item.split(":") for item in text.split(",")))
    except ValueError:
        raise ValueError(f"--{what} must look like 10:0.5,20:0.5, got {text!r}") from None


def run(args) -> int:
    from models.datagen import DataGenConfig, generate_dataset
    from models.dataset import SampleConfig
    from sim.settings import parse_assignment

    try:
        extra = {k: v for k, v in (("sides", _table(args.sides, "sides")),
                                   ("agents", _table(args.agents, "agents"))) if v is not None}
        sample = SampleConfig(preset=args.preset, time_limit=args.time_limit, labels=args.labels,
                              conflicts=args.conflicts, fallback=args.fallback, rules=args.rules,
                              min_free_per_agent=args.min_free_per_agent, **extra)
        cfg = DataGenConfig(episodes=args.episodes, seed=args.seed, shard_size=args.shard_size,
                            workers=args.workers, sample=sample, policy=args.policy,
                            max_policy_steps=args.max_policy_steps, policy_unstick=args.policy_unstick,
                            policy_shield=args.policy_shield, policy_fleet=args.policy_fleet,
                            fleet_goal_bias=tuple(args.fleet_goal_bias),
                            fleet_overrides=dict(parse_assignment(a) for a in args.fleet_set))
        if cfg.episodes < 1 or cfg.shard_size < 1:
            raise ValueError("--episodes and --shard-size must be >= 1")
        if cfg.policy_fleet and (not cfg.policy or cfg.policy_shield is not None):
            raise ValueError("--policy-fleet needs --policy MODEL and no --policy-shield")
        if (args.labels == "lookahead" or args.fallback != "pibt" or args.fleet_set or args.rules != "pico") \
                and not cfg.policy_fleet:
            raise ValueError("--labels lookahead, --fallback lacam, --fleet-set and --rules are for --policy-fleet")
        if cfg.fleet_overrides:
            from models.datagen import fleet_config
            fleet_config(None, cfg.fleet_overrides)  # a setting that cannot be used fails here
        if cfg.policy_shield is not None and not cfg.policy:
            raise ValueError("--policy-shield needs --policy MODEL")
        meta = generate_dataset(args.out, cfg, progress=not args.quiet)
    except ValueError as e:  # SettingsError too
        print(f"pico datagen: {e}", file=sys.stderr)
        return 1
    print(json.dumps({k: meta[k] for k in ("episodes", "new_samples", "wall_s")}))
    return 0
