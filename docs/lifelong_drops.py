"""What the claim round drops in a lifelong run (docs/lifelong.md, "What the claims drop"): a LoRR
instance, the warehouse preset with any single settings, per window of 50 steps: the errands
reached, the moves claimed, those the claim round turned into stays, and how many of those a
coordinator hearing every claim would have let go (sim.coordinate.resolve with depth None: the
chains of followers longer than the agents' 3 links).

    L=../shared/benchmarks/lorr2024/warehouse.domain
    .venv/bin/python docs/lifelong_drops.py $L/warehouse_small_r2_600.json 300 '{"push": true}'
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
    env = lorr_env(instance, steps, rules=options["rules"])
    planner = make_planner("pico", options)
    rng = np.random.default_rng([0, env.n_agents])
    planner.reset(env, rng)
    print(f"{Path(instance).name}, {env.n_agents} agents, {steps} steps, {json.dumps(options)}")
    print(f"{'steps':>9} {'errands':>8} {'claimed':>8} {'dropped':>8} {'deeper':>8}")
    count = {"claimed": 0, "dropped": 0, "deeper": 0}
    errands, start = 0, 0
    while not env.done.all():
        pos = env.pos.copy()
        act = planner.act(env, rng)
        claims, p = planner.last["claims"], planner.last["priority"]
        anyone = coordinate.resolve(env.grid, pos, claims, p, depth=None, rules=options["rules"])
        moving = claims != 0
        count["claimed"] += int(moving.sum())
        count["dropped"] += int((moving & (act == 0)).sum())
        count["deeper"] += int((moving & (act == 0) & (anyone != 0)).sum())
        env.step(act)
        if env.t % WINDOW == 0 or env.done.all():
            print(f"{start:>4}-{env.t:<4} {len(env.log) - errands:>8} {count['claimed']:>8} "
                  f"{count['dropped']:>8} {count['deeper']:>8}", flush=True)
            errands, start = len(env.log), env.t
            count = dict.fromkeys(count, 0)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), json.loads(sys.argv[3]) if len(sys.argv) > 3 else {})
