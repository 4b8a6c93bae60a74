"""What the claim round drops in a lifelong run (docs/lifelong.md, "What the claims drop"): a LoRR
instance, the warehouse preset with any single settings, per window of 50 steps: the errands
reached, the moves claimed, those the claim round turned into stays, and how many of those a
coordinator hearing every claim would have let go (sim.coordinate.resolve with depth None: the
chains of followers longer than the agents' 3 links), and the agents that have not moved for 20
and 100 steps.

What-if (no agent can run it): with `"settle_depth": D` in the options the env steps with the
claims settled by chains of up to D links (null: any length) instead of the agents' 3, what a
coordinator hearing every claim (or D - 3 relay rounds of settled moves) would let go.

    L=../shared/benchmarks/lorr2024/warehouse.domain
    .venv/bin/python docs/lifelong_drops.py $L/warehouse_small_r2_600.json 300 '{"push": true}'
    .venv/bin/python docs/lifelong_drops.py $L/warehouse_small_r2_600.json 300 '{"push": true, "settle_depth": null}'
    .venv/bin/python docs/lifelong_drops.py $L/warehouse_small_r2_600.json 300 '{"planner": "pibt"}'  # no claims
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from models.planners import register  # noqa: E402
from sim import coordinate  # noqa: E402
from sim.lifelong import lorr_env  # noqa: E402
from sim.registry import make_planner  # noqa: E402

WINDOW = 50


def main(instance: str, steps: int, options: dict) -> None:
    torch.set_num_threads(1)
    register()
    options = {"preset": "warehouse", "rules": "simultaneous", **options}
    what_if = "settle_depth" in options
    depth = options.pop("settle_depth", 3)
    name = options.pop("planner", "pico")
    env = lorr_env(instance, steps, rules=options["rules"])
    planner = make_planner("pico", options) if name == "pico" else make_planner(name, {"rules": options["rules"]})
    rng = np.random.default_rng([0, env.n_agents])
    planner.reset(env, rng)
    print(f"{Path(instance).name}, {env.n_agents} agents, {steps} steps, planner {name}, "
          + (json.dumps(options) if name == "pico" else f"rules {options['rules']}")
          + (f", claims settled with chains of {depth or 'any number of'} links" if what_if else ""))
    print(f"{'steps':>9} {'errands':>8} {'claimed':>8} {'dropped':>8} {'deeper':>8} {'still20':>8} {'still100':>8}")
    moved = np.zeros(env.n_agents, dtype=np.int64)  # the last step each agent moved
    count = {"claimed": 0, "dropped": 0, "deeper": 0}
    errands, start = 0, 0
    while not env.done.all():
        pos = env.pos.copy()
        act = planner.act(env, rng)
        if name == "pico":
            claims, p = planner.last["claims"], planner.last["priority"]
            anyone = coordinate.resolve(env.grid, pos, claims, p, depth=None, rules=options["rules"])
            if what_if:
                act = coordinate.resolve(env.grid, pos, claims, p, depth=depth, rules=options["rules"])
            moving = claims != 0
            count["claimed"] += int(moving.sum())
            count["dropped"] += int((moving & (act == 0)).sum())
            count["deeper"] += int((moving & (act == 0) & (anyone != 0)).sum())
        env.step(act)
        moved[(env.pos != pos).any(-1)[0]] = env.t
        if env.t % WINDOW == 0 or env.done.all():
            print(f"{start:>4}-{env.t:<4} {len(env.board.log) - errands:>8} {count['claimed']:>8} "
                  f"{count['dropped']:>8} {count['deeper']:>8} {int((env.t - moved >= 20).sum()):>8} "
                  f"{int((env.t - moved >= 100).sum()):>8}", flush=True)
            errands, start = len(env.board.log), env.t
            count = dict.fromkeys(count, 0)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), json.loads(sys.argv[3]) if len(sys.argv) > 3 else {})
