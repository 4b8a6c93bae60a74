"""`pico eval`: run a planner over every instance of a suite and print the paper's table."""
from __future__ import annotations

import json
import sys
from pathlib import Path

HELP = "evaluate a planner on a MovingAI suite (paper table, JSON per cell and episode)"


def add_arguments(p):
    from sim.pibt import ShieldConfig
    from sim.planners import planner_names

    p.add_argument("--planner", action="append", required=True, choices=planner_names(),
                   help="planner to run (repeat for several rows)")
    p.add_argument("--suite", required=True, nargs="+",
                   help="folder(s) of .map/.scen pairs (any depth) or .map files")
    p.add_argument("--rules", default="pico", choices=["pico", "simultaneous"])
    p.add_argument("--max-steps", type=int, default=256)
    p.add_argument("--per-cell", type=int, default=None, help="only the first K instances per cell")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch", type=int, default=100, help="episodes stepped together")
    p.add_argument("--model", default=None, help="model file for --planner pico (default: shipped)")
    p.add_argument("--mask", action="store_true", help="valid-action masking for learned planners")
    p.add_argument("--unstick", type=int, default=0, metavar="K",
                   help="learned planners: an agent off its goal that has not moved for K ticks takes its best "
                        "valid move (0: off, the paper's harness)")
    p.add_argument("--shield", type=float, nargs="?", const=ShieldConfig().beta, default=None, metavar="BETA",
                   help="learned planners: choose the joint action with the PIBT collision shield (sim/pibt.py), "
                        f"moves ranked by logit - BETA * distance to go (BETA default {ShieldConfig().beta:g}; "
                        "off: the paper's harness)")
    p.add_argument("--coordinate", action="store_true",
                   help="learned planners: one more exchange among the agents in view; a move that would not "
                        "surely go under the pico rules becomes stay (sim/coordinate.py; decentralised, off: "
                        "the paper's harness)")
    p.add_argument("--yield", dest="yield_after", type=int, default=0, metavar="K",
                   help="learned planners: an agent on its goal steps aside when a neighbour has waited K ticks "
                        "off its goal (0: off)")
    p.add_argument("--goal-bias", type=float, default=0.0, metavar="BETA",
                   help="learned planners: rank moves by logit - BETA * the distance to go from the agent's own "
                        "distance map of the known map (0: off, the paper's observation)")
    p.add_argument("--make-way", action="store_true",
                   help="learned planners, with --coordinate: an agent that stayed while a higher-priority agent "
                        "claimed its cell steps aside at the next tick")
    p.add_argument("--learn-distance", action="store_true",
                   help="learned planners, with --goal-bias: each agent raises the distance of its cell to 1 + "
                        "the least distance among its free neighbours (LRTA*), so loops around blocked cells unwind")
    p.add_argument("--ablation", default="full", metavar="MODE",
                   help="learned planners: what decides (models/ablation.py): full, no_messages, random_priority, "
                        "no_network, distance_moves (`pico ablate` runs them all)")
    p.add_argument("--eps", type=float, default=2.0, help="ODrM* inflation")
    p.add_argument("--time-limit", type=float, default=12.0, help="ODrM* time limit per instance (s)")
    p.add_argument("--json", default=None, help="write results here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from sim.evaluate import EvalConfig, evaluate, format_table, load_suite

    opts = {"model": args.model, "mask": args.mask, "unstick": args.unstick, "shield": args.shield,
            "coordinate": args.coordinate, "yield_after": args.yield_after, "goal_bias": args.goal_bias, "make_way": args.make_way,
            "learn_distance": args.learn_distance, "ablation": args.ablation,
            "eps": args.eps, "time_limit": args.time_limit, "rules": args.rules}
    try:  # a missing model or suite, a malformed map: one clear line, no traceback
        suite = load_suite(args.suite, args.per_cell)
        cfg = EvalConfig(rules=args.rules, max_steps=args.max_steps, seed=args.seed, batch=args.batch,
                         options=opts)
        results = [evaluate(name, suite, cfg, progress=not args.quiet) for name in args.planner]
    except (FileNotFoundError, ValueError) as e:
        print(f"pico eval: {e}", file=sys.stderr)
        return 1
    print(format_table(results))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        out = results[0] if len(results) == 1 else {"results": results}
        Path(args.json).write_text(json.dumps(out, indent=1))
        print(f"results written to {args.json}")
    return 0
