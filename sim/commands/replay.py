"""`pico replay`: validate a joint solution and execute it under the step rules."""
from __future__ import annotations

import json
import sys

HELP = "validate a solution (paths JSON) against a map+scen and print its metrics as JSON"


def add_arguments(p, required: bool = True):
    from sim.rules import RULES

    p.add_argument("--map", required=required)
    p.add_argument("--scen", required=required)
    p.add_argument("--paths", required=required, help="JSON with `paths`: per agent a list of [x, y]")
    p.add_argument("--agents", type=int, default=None, help="use the first N agents of the scen")
    p.add_argument("--rules", default="pico", choices=list(RULES))
    p.add_argument("--max-steps", type=int, default=256)


def replay(instance, paths, rules="pico", max_steps=256) -> dict:
    """Validate (raises PathError) then execute with PathFollower; returns the metrics dict."""
    import numpy as np

    from sim.evaluate import EvalConfig, run_batch
    from sim.planners import PathFollower
    from sim.validate import plan_costs, validate_paths

    joint = validate_paths(instance, paths)
    costs = plan_costs(instance, joint)
    rec = run_batch(PathFollower([joint]), [instance], EvalConfig(rules=rules, max_steps=max_steps),
                    np.random.default_rng(0))[0]
    return {"valid": True, "plan": costs, "executed": rec, "rules": rules}


def run(args) -> int:
    from sim.movingai import load_instance
    from sim.validate import PathError

    inst = load_instance(args.map, args.scen, args.agents)
    with open(args.paths) as f:
        data = json.load(f)
    paths = data.get("paths") if isinstance(data, dict) else None
    if paths is None:
        print(f"{args.paths}: no `paths` list in the JSON", file=sys.stderr)
        return 2
    if args.agents is None and len(paths) < inst.n_agents:  # a plan for the first K agents
        inst = load_instance(args.map, args.scen, len(paths))
    try:
        out = replay(inst, paths, args.rules, args.max_steps)
    except PathError as e:
        print(json.dumps({"valid": False, "error": type(e).__name__, "agent": e.agent,
                          "time": e.time, "message": str(e)}, indent=1))
        return 1
    print(json.dumps(out, indent=1))
    return 0
