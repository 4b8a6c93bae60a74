"""`pico eval`: run a planner over every instance of a suite and print the paper's table."""
from __future__ import annotations

import json
import sys
from pathlib import Path

HELP = "evaluate a planner on a MovingAI suite (paper table, JSON per cell and episode)"


def add_arguments(p):
    from sim import settings
    from sim.registry import planner_names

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
    settings.add_arguments(p)  # --preset NAME and the single settings (learned planners)
    p.add_argument("--eps", type=float, default=2.0, help="ODrM* inflation")
    p.add_argument("--time-limit", type=float, default=12.0, help="ODrM* / LaCAM* time limit per instance (s)")
    p.add_argument("--json", default=None, help="write results here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from sim import settings
    from sim.evaluate import EvalConfig, evaluate, format_table, load_suite

    try:  # a bad setting, a missing model or suite, a malformed map: one clear line, no traceback
        _, preset, overrides = settings.from_args(args)
        print(settings.describe(preset, overrides) + " (learned planners)")
        opts = {"model": args.model, "preset": preset, **overrides,
                "eps": args.eps, "time_limit": args.time_limit, "rules": args.rules}
        suite = load_suite(args.suite, args.per_cell)
        cfg = EvalConfig(rules=args.rules, max_steps=args.max_steps, seed=args.seed, batch=args.batch,
                         options=opts)
        results = [{**evaluate(name, suite, cfg, progress=not args.quiet), "preset": preset, "overrides": overrides}
                   for name in args.planner]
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
