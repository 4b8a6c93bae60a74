"""`pico eval`: run a planner over every instance of a suite and print the paper's table."""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

HELP = "evaluate a planner on a MovingAI suite (paper table, JSON per cell and episode)"


def add_arguments(p):
    from sim import settings
    from sim.registry import planner_names
    from sim.rules import RULES

    p.add_argument("--planner", action="append", required=True, choices=planner_names(),
                   help="planner to run (repeat for several rows)")
    p.add_argument("--suite", nargs="+",
                   help="folder(s) of .map/.scen pairs (any depth) or .map files (one-shot episodes)")
    p.add_argument("--rules", default="pico", choices=list(RULES))
    p.add_argument("--max-steps", type=int, default=256)
    p.add_argument("--per-cell", type=int, default=None, help="only the first K instances per cell")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch", type=int, default=100, help="episodes stepped together")
    p.add_argument("--model", default=None, help="model file for --planner pico (default: shipped)")
    settings.add_arguments(p)  # --preset NAME and the single settings (learned planners)
    p.add_argument("--delay-prob", type=float, default=0.0, metavar="P",
                   help="a move starts late with probability P per agent and tick (sim/delays.py; the League of "
                        "Robot Runners 2026 uses 0.02; 0: off, lock-step)")
    p.add_argument("--delay-max", type=int, default=5, metavar="K", help="a late move waits 1..K ticks (default 5)")
    p.add_argument("--safe", action=argparse.BooleanOptionalAction, default=None,
                   help="agents enter only cells they hold: won the claim and the previous occupant has left "
                        "(sim/safety.py; default: on with --delay-prob, off without)")
    p.add_argument("--async", dest="async_exec", action="store_true",
                   help="no global tick: each AGV moves on its own clock (jitter, stalls) and enters a cell only "
                        "when its agent holds it, over reports that may be late or lost (sim/async_exec.py, "
                        "sim/holding.py; docs/delays.md); the --async-* flags set the world; with --lifelong, --steps counts "
                        "move durations and tasks come as on arrival at each errand")
    settings.add_async_arguments(p)
    p.add_argument("--eps", type=float, default=2.0, help="ODrM* inflation")
    p.add_argument("--time-limit", type=float, default=12.0, help="ODrM* / LaCAM* time limit per instance (s)")
    p.add_argument("--json", default=None, help="write results here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_lifelong_arguments(p)


def add_lifelong_arguments(p):
    from sim.lifelong import add_task_rule_args

    g = p.add_argument_group("lifelong operation (sim/lifelong.py): agents get their next errand on arrival")
    g.add_argument("--lifelong", action="store_true", help="run a task stream for --steps steps instead of a suite")
    g.add_argument("--steps", type=int, default=1000, help="steps of a lifelong run")
    g.add_argument("--lorr", nargs="+", metavar="INSTANCE.json",
                   help="LoRR 2024 instance(s): map, starts and task file (one result cell each)")
    g.add_argument("--map", dest="lifelong_map", metavar="M.map", help="a MovingAI map, goals generated (seeded)")
    g.add_argument("--scen", metavar="S.scen", help="with --map: the agents' starts (its first --agents lines)")
    g.add_argument("--agents", type=int, nargs="+", metavar="N",
                   help="agent counts (one result cell each); with --suite: each scenario's first N agents "
                        "(MovingAI maps with their <map>-*.scen files); with --lorr: the first N starts, pool "
                        "numTasksReveal x N (default: the instance's teamSize)")
    g.add_argument("--assigner", choices=["greedy", "fifo"], default=None,
                   help="task assigner (sim/tasks.py; default: greedy, the LoRR start kit's, for --lorr; "
                        "fifo, the next generated goal, for --map)")
    g.add_argument("--reveal", choices=["ongoing", "unassigned"], default=None,
                   help="what the pool size (numTasksReveal x teamSize; --map: N) counts: the revealed tasks "
                        "not finished yet (ongoing, the LoRR 2024 start kit's rule, default for --lorr) or only "
                        "the unassigned ones (default for --map)")
    add_task_rule_args(g)


def run(args) -> int:
    from sim import settings
    from sim.delays import DelayConfig
    from sim.evaluate import EvalConfig, evaluate, format_table, load_suite
    from sim.lifelong import task_rules_from_args

    if not args.lifelong and not args.suite:
        print("pico eval: give --suite (one-shot episodes) or --lifelong with --lorr or --map/--scen/--agents",
              file=sys.stderr)
        return 1
    try:  # a bad setting, a missing model or suite, a malformed map: one clear line, no traceback
        _, preset, overrides = settings.from_args(args)
        print(settings.describe(preset, overrides) + " (learned planners)")
        opts = {"model": args.model, "preset": preset, **overrides,
                "eps": args.eps, "time_limit": args.time_limit, "rules": args.rules}
        if not args.lifelong and task_rules_from_args(args).any():
            raise ValueError("--max-working, --swap-tasks and --redispatch are options of --lifelong runs")
        if args.lifelong:
            return run_lifelong(args, opts, preset, overrides)
        if args.async_exec:
            return run_async(args, opts, preset, overrides)
        suite = load_suite(args.suite, args.per_cell, args.agents)
        cfg = EvalConfig(rules=args.rules, max_steps=args.max_steps, seed=args.seed, batch=args.batch,
                         options=opts, delay=DelayConfig(args.delay_prob, args.delay_max), safe=args.safe)
        results = [{**evaluate(name, suite, cfg, progress=not args.quiet), **settings.record(preset, overrides)}
                   for name in args.planner]
    except (FileNotFoundError, ValueError) as e:
        print(f"pico eval: {e}", file=sys.stderr)
        return 1
    print(format_table(results))
    _write_json(args, results)
    return 0


def _write_json(args, results) -> None:
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        out = results[0] if len(results) == 1 else {"results": results}
        Path(args.json).write_text(json.dumps(out, indent=1))
        print(f"results written to {args.json}")


def run_async(args, opts: dict, preset: str, overrides: dict) -> int:
    """`pico eval --async`: the suite in the asynchronous world; its table has the makespan in
    move durations (MS) and in seconds (secs)."""
    from sim import settings
    from sim.evaluate import ASYNC_METRICS, EvalConfig, evaluate_async, format_table, load_suite

    world = _async_world(args)
    suite = load_suite(args.suite, args.per_cell, args.agents)
    cfg = EvalConfig(max_steps=args.max_steps, seed=args.seed, options=opts)
    results = [{**evaluate_async(name, suite, cfg, world, progress=not args.quiet),
                **settings.record(preset, overrides)} for name in args.planner]
    print(format_table(results, ASYNC_METRICS))
    _write_json(args, results)
    return 0


def _async_world(args):
    """The AsyncSettings of the --async-* flags, printed; ValueError for flags of lock-step runs."""
    from sim import settings

    if args.delay_prob or args.safe is not None or args.rules != "pico":
        raise ValueError("--async has its own delays and rule (--async-stall-prob, --async-stall-max; the holding "
                         "rule always); leave out --delay-prob, --safe and --rules")
    world = settings.async_from_args(args)
    print(f"asynchronous execution: {', '.join(f'{k} {v}' for k, v in dataclasses.asdict(world).items())}")
    return world


def run_lifelong(args, opts: dict, preset: str, overrides: dict) -> int:
    """`pico eval --lifelong`: one result cell per (instance, agent count), one block per planner."""
    from sim import settings
    from sim.lifelong import format_lifelong_table, run_lifelong_cells, task_rules_from_args

    if bool(args.lorr) == bool(args.lifelong_map):
        print("pico eval: --lifelong needs either --lorr INSTANCE.json or --map M.map --scen S.scen --agents N",
              file=sys.stderr)
        return 1
    if args.lifelong_map and not (args.scen and args.agents):
        print("pico eval: --lifelong --map needs --scen S.scen and --agents N", file=sys.stderr)
        return 1
    if args.steps < 1:
        print(f"pico eval: --steps must be >= 1, got {args.steps}", file=sys.stderr)
        return 1
    tasks = task_rules_from_args(args)
    world = _async_world(args) if args.async_exec else None
    note = tasks.note()
    if note:
        print(f"pico eval: note: {note}", file=sys.stderr)
    # (called inside run's try: a bad file or setting is reported there, as one line)
    results = [{**run_lifelong_cells(name, opts, steps=args.steps, seed=args.seed, rules=args.rules,
                                     lorr=args.lorr, map_path=args.lifelong_map, scen=args.scen,
                                     agents=args.agents, assigner=args.assigner, reveal=args.reveal,
                                     tasks=tasks, progress=not args.quiet, world=world),
                **settings.record(preset, overrides)}
               for name in args.planner]
    print(format_lifelong_table(results))
    _write_json(args, results)
    return 0
