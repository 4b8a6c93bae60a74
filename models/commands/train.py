"""`pico train il`: behaviour cloning of ODrM* (models.train); `pico train rl`: the RL stage
(models.rl, actor-critic on PRIMAL's rewards, from an imitation checkpoint). Both end with a
TorchScript export + card."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HELP = ("train the PICO network: `pico train il --data DIR --out runs/NAME [--minutes M] [--resume]`, "
        "then `pico train rl --init runs/NAME/checkpoint.pt --out runs/RL [--data DIR]`")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("mode", choices=["il", "rl", "fleet"], help="il: imitation learning from ODrM* data (pico datagen); "
                   "rl: actor-critic on PRIMAL's rewards (models.rl), with imitation batches from --data; "
                   "fleet: PPO on the decision heads in the fleet setting, from --init (models.fleet_rl)")
    p.add_argument("--data", nargs="+", default=[], help="folder(s) of shards (`pico datagen`, with or without "
                   "--policy); required for il, optional for rl")
    p.add_argument("--init", default=None, help="start from this checkpoint's or model file's weights (new optimizer "
                   "and schedule; a model with fewer --channels gets zero weights on the new ones)")
    p.add_argument("--out", required=True, help="run folder: checkpoint.pt, log.jsonl, model.pt + card")
    p.add_argument("--minutes", type=float, default=None, help="wall-clock budget (whole run, resumes included)")
    p.add_argument("--iterations", type=int, default=None, help="optimizer steps budget")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--net", choices=["default", "tiny", "paper"], default="default", help="network sizes")
    p.add_argument("--channels", type=int, choices=[4, 8, 9], default=4,
                   help="observation channels: 4 the paper's, 8 with the per-move heuristic channels of the "
                        "agent's BFS distance map, 9 with the normalised distance too (sim.observe)")
    p.add_argument("--rank-coef", type=float, default=0.0,
                   help="il: weight of the priority's ranking loss on contested cells (models.train.contested_pairs)")
    p.add_argument("--score-bias", type=float, default=0.0, metavar="BETA",
                   help="il: the action loss on logit - BETA * each move's distance to go, the scores the goal "
                        "bias ranks (models.train.TrainConfig.score_bias; 0: on the logits)")
    p.add_argument("--train-only", nargs="+", default=(), metavar="MODULE",
                   help="il: train only these modules of the network (e.g. priority_head), the rest frozen")
    p.add_argument("--lr", type=float, default=None, help="learning rate (default il 1e-3, rl 3e-5)")
    p.add_argument("--chunk", type=int, default=16, help="truncated-BPTT length (steps)")
    p.add_argument("--valid-coef", type=float, default=None,
                   help="weight of PRIMAL's valid-action loss (default il 0, rl 0.5 as in PRIMAL's RL loss)")
    p.add_argument("--stuck-weight", type=float, default=1.0,
                   help="il: weight of the action loss on agent-steps off the goal that have not moved for "
                        "--stuck-after steps (1: plain cloning)")
    p.add_argument("--stuck-after", type=int, default=10, help="il: steps without moving that count as stuck")
    p.add_argument("--agents-per-batch", type=int, default=128)
    p.add_argument("--il-prob", type=float, default=0.5, help="rl: chance of one imitation batch after each RL batch")
    p.add_argument("--rollout", type=int, default=32, help="rl: steps per update (n-step returns)")
    p.add_argument("--sample-all", action="store_true",
                   help="rl: sample from all five actions (bumps cost -2), not only the valid ones")
    p.add_argument("--cells", nargs="+", default=None, metavar="AGENTS:DENSITY",
                   help="fleet: the 20x20 cells to draw training instances from (default the dense ones: "
                        "32:0.3 64:0.1 64:0.2 64:0.3 32:0.2)")
    p.add_argument("--heads", nargs="+", default=None, choices=["priority_head", "received_fc", "policy_head"],
                   help="fleet: the decision heads that train (default all three; priority_head alone keeps "
                        "the moves greedy and learns only the claim order)")
    p.add_argument("--rollouts", type=int, default=8, help="fleet: runs of each instance (the group baseline)")
    p.add_argument("--instances", type=int, default=2, help="fleet: instances per iteration")
    p.add_argument("--tau", type=float, default=0.5, help="fleet: sampling temperature on the move scores")
    p.add_argument("--sigma", type=float, default=0.5, help="fleet: sd of the priority noise")
    p.add_argument("--alpha", type=float, default=0.5, help="fleet: weight of the agent's own cost vs the team's")
    p.add_argument("--epochs", type=int, default=4, help="fleet: PPO passes over each iteration's decisions")
    p.add_argument("--method", choices=["ppo", "best", "branch"], default="ppo",
                   help="fleet: PPO, or best: imitate each instance's best run where it beats the greedy run, "
                        "or branch: counterfactual ranking labels for the priority head (models.fleet_branch; "
                        "needs --heads priority_head)")
    p.add_argument("--branch-agents", type=int, default=8, help="fleet branch: agents raised / lowered per instance")
    p.add_argument("--horizon", type=int, default=32, help="fleet branch: ticks the runs go on after branching")
    p.add_argument("--branch-t0-max", type=int, default=96, help="fleet branch: the branching tick is drawn from 0..this")
    p.add_argument("--branch-margin", type=float, default=1.0,
                   help="fleet branch: least difference of two agents' deltas (team distance) that makes a label")
    p.add_argument("--snapshot-every", type=int, default=0,
                   help="fleet: also export OUT/model_itN.pt every N iterations (for choosing on a validation suite)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2, help="torch threads")
    p.add_argument("--val-every", type=float, default=300.0, help="seconds between validations")
    p.add_argument("--checkpoint-every", type=float, default=300.0, help="seconds between checkpoints")
    p.add_argument("--export", default=None, help="model file to export at the end (default OUT/model.pt)")
    p.add_argument("--quiet", action="store_true")


def run(args) -> int:
    import dataclasses

    from models.train import NETS, TrainConfig, export_checkpoint, train

    if args.minutes is None and args.iterations is None:
        args.minutes = 60.0
    if args.mode == "rl":
        return _run_rl(args, NETS, export_checkpoint)
    if args.mode == "fleet":
        return _run_fleet(args, export_checkpoint)
    if not args.data:
        print("pico train il: --data is required", file=sys.stderr)
        return 2
    args.lr = 1e-3 if args.lr is None else args.lr
    try:
        cfg = TrainConfig(net=dataclasses.replace(NETS[args.net], in_channels=args.channels), lr=args.lr,
                          rank_coef=args.rank_coef, score_bias=args.score_bias, train_only=tuple(args.train_only),
                          chunk=args.chunk, valid_coef=args.valid_coef or 0.0,
                          stuck_weight=args.stuck_weight, stuck_after=args.stuck_after,
                          agents_per_batch=args.agents_per_batch, minutes=args.minutes,
                          iterations=args.iterations, seed=args.seed, threads=args.threads,
                          val_every_s=args.val_every, checkpoint_every_s=args.checkpoint_every)
        card = train(args.data, args.out, cfg, resume=args.resume, progress=not args.quiet, init=args.init)
    except (ValueError, FileNotFoundError) as e:
        print(f"pico train: {e}", file=sys.stderr)
        return 1
    return _export(args, card, export_checkpoint, validation=card["validation"])


def _export(args, card, export_checkpoint, **extra) -> int:
    """Export OUT/checkpoint.pt (TorchScript + card), print a JSON summary line, return the exit code."""
    model = Path(args.export or Path(args.out) / "model.pt")
    cp = export_checkpoint(Path(args.out) / "checkpoint.pt", model)
    print(json.dumps({"model": str(model), "card": str(cp), "steps": card["optimizer_steps"],
                      "wall_s": card["train_wall_time_s"], **extra}))
    return 130 if card.get("interrupted") else 0


def _run_rl(args, nets, export_checkpoint) -> int:
    from models.rl import RLConfig, train_rl

    try:
        cfg = RLConfig(lr=3e-5 if args.lr is None else args.lr, valid_coef=0.5 if args.valid_coef is None else args.valid_coef,
                       agents_per_batch=args.agents_per_batch, rollout=args.rollout, il_prob=args.il_prob,
                       sample_valid_only=not args.sample_all,
                       minutes=args.minutes, iterations=args.iterations, seed=args.seed, threads=args.threads,
                       checkpoint_every_s=args.checkpoint_every)
        card = train_rl(args.out, cfg, init=args.init, data_dirs=args.data, resume=args.resume,
                        progress=not args.quiet, net_cfg=nets[args.net])
    except (ValueError, FileNotFoundError) as e:
        print(f"pico train rl: {e}", file=sys.stderr)
        return 1
    return _export(args, card, export_checkpoint, rl_batches=card["rl_batches"])


def _run_fleet(args, export_checkpoint) -> int:
    import torch

    from models.fleet_rl import FleetRLConfig, train_fleet

    if not args.init:
        print("pico train fleet: --init MODEL is required (it fine-tunes a trained network)", file=sys.stderr)
        return 2
    torch.set_num_threads(args.threads)
    try:
        chosen = {} if args.cells is None else {"cells": tuple(_cell(c) for c in args.cells)}
        if args.heads:
            chosen["heads"] = tuple(args.heads)
        cfg = FleetRLConfig(**chosen, instances=args.instances, rollouts=args.rollouts, tau=args.tau, sigma=args.sigma,
                            alpha=args.alpha, epochs=args.epochs, lr=3e-4 if args.lr is None else args.lr,
                            method=args.method, branch_agents=args.branch_agents, horizon=args.horizon,
                            branch_t0_max=args.branch_t0_max, branch_margin=args.branch_margin,
                            iterations=args.iterations or 10**9, minutes=args.minutes, seed=args.seed)
        train_fleet(args.out, cfg, args.init, resume=args.resume, progress=not args.quiet,
                    snapshot_every=args.snapshot_every)
    except (ValueError, FileNotFoundError) as e:
        print(f"pico train fleet: {e}", file=sys.stderr)
        return 1
    model = Path(args.export or Path(args.out) / "model.pt")
    cp = export_checkpoint(Path(args.out) / "checkpoint.pt", model)
    print(json.dumps({"model": str(model), "card": str(cp)}))
    return 0


def _cell(text: str) -> tuple[int, float]:
    try:
        agents, density = text.split(":")
        return int(agents), float(density)
    except ValueError:
        raise ValueError(f"--cells takes AGENTS:DENSITY, e.g. 64:0.2, got {text!r}") from None
