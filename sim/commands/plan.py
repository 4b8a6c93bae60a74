"""`pico plan`: solve one MovingAI instance with the ODrM* expert and print the figures."""
from __future__ import annotations

import json
import sys

HELP = "plan one map+scen with ODrM* or LaCAM* (status, time, makespan, sum of costs, lower bound, paths JSON)"


def add_arguments(p):
    p.add_argument("--map", required=True)
    p.add_argument("--scen", required=True)
    p.add_argument("--agents", type=int, default=None, help="use the first N agents of the scen")
    p.add_argument("--planner", default="odrmstar", choices=["odrmstar", "lacam"],
                   help="odrmstar: bounded-suboptimal expert; lacam: LaCAM*, complete and fast (sim.lacam)")
    p.add_argument("--seed", type=int, default=0, help="lacam: seed of PIBT's tie-breaks")
    p.add_argument("--eps", type=float, default=2.0, help="odrmstar: heuristic inflation (1 = optimal)")
    p.add_argument("--time-limit", type=float, default=12.0, help="seconds")
    p.add_argument("--memory-mb", type=float, default=2048.0, help="search memory cap")
    p.add_argument("--conflicts", default="primal", choices=["primal", "no_rotation", "id_order"],
                   help="primal: vertex+swap (PRIMAL); no_rotation: also 3+ rotations; "
                        "id_order: also following a higher id (each step runs as is under 'pico')")
    p.add_argument("--sequentialize", action="store_true",
                   help="output the plan as it runs under the id-order 'pico' rules (see sim.odrmstar)")
    p.add_argument("--json", default=None, help="write the result with `paths` ([x, y] per step) here")


def result_dict(inst, res) -> dict:
    """The JSON form: figures, plus `paths` in the `pico replay` format when solved."""
    from sim.validate import paths_to_xy

    out = {"map": inst.name, "agents": inst.n_agents, "status": res.status,
           "time_s": round(res.time_s, 6), "makespan": res.makespan,
           "sum_of_costs": res.sum_of_costs, "lower_bound": res.lower_bound,
           "expanded": res.expanded}
    if res.solved:
        out["paths"] = paths_to_xy(res.paths)
    return out


def run(args) -> int:
    from sim.movingai import load_instance
    from sim.odrmstar import odrmstar

    inst = load_instance(args.map, args.scen, args.agents)
    try:
        if args.planner == "lacam":
            from sim.lacam import lacam

            res = lacam(inst, time_limit=args.time_limit, seed=args.seed, conflicts=args.conflicts,
                        memory_mb=args.memory_mb)
        else:
            res = odrmstar(inst, eps=args.eps, time_limit=args.time_limit, memory_mb=args.memory_mb,
                           conflicts=args.conflicts)
    except ValueError as e:
        print(f"pico plan: {e}", file=sys.stderr)
        return 2
    if args.sequentialize and res.solved:
        from sim.odrmstar import set_paths, sequentialize

        seq = sequentialize(inst, res.paths)
        if seq is None:
            print("pico plan: the plan has a rotation, which the 'pico' rules never execute; "
                  "use --conflicts no_rotation", file=sys.stderr)
            return 1
        set_paths(inst, res, seq)
    what = "configurations" if args.planner == "lacam" else "expanded"
    print(f"status {res.status}  time {res.time_s:.3f} s  makespan {res.makespan}  "
          f"sum of costs {res.sum_of_costs}  lower bound {res.lower_bound}  {what} {res.expanded}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result_dict(inst, res), f)
    return 0 if res.solved else 1
