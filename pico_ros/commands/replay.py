"""`pico replay`: a run's results table from its bag (`--bag DIR`, written by `pico run --bag`),
or a solution (paths JSON) validated and executed under the step rules (sim.commands.replay)."""
from __future__ import annotations

import json
import sys

import sim.commands.replay as paths_replay

HELP = "a run's results table from its bag (--bag DIR), or validate a solution (--map --scen --paths)"


def add_arguments(p):
    p.add_argument("--bag", default=None, help="rosbag2 folder of a run (pico run --bag): print its results table")
    p.add_argument("--json", default="", help="with --bag: also write the results JSON here")
    paths_replay.add_arguments(p, required=False)


def run(args) -> int:
    if args.bag is None:
        missing = [f"--{k}" for k in ("map", "scen", "paths") if getattr(args, k) is None]
        if missing:
            print(f"pico replay: give --bag DIR, or {', '.join(missing)}", file=sys.stderr)
            return 2
        return paths_replay.run(args)
    from pico_ros.bag import BagError, run_results
    from sim.evaluate import format_table

    try:
        res = run_results(args.bag)
    except BagError as e:
        print(f"pico replay: {e}", file=sys.stderr)
        return 1
    print(format_table([res]))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0
