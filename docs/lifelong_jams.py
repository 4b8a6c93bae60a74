"""Where agents jam in a lifelong run (docs/lifelong.md, "Congestion"): a LoRR instance, the fleet
preset with any single settings, every 25 steps from step 100: the agents holding a task that
have not moved for 20 steps or more, where they stand (a 1-wide corridor cell, or the number of
free neighbours) and what holds them (the next cell of their shortest BFS path: free, held by an
agent on its goal, by an agent whose own next cell is theirs (a head-on pair), or by another
waiting agent (a chain behind a jam)).

    L=../shared/benchmarks/lorr2024/warehouse.domain
    .venv/bin/python docs/lifelong_jams.py $L/warehouse_small_r2_200.json 300 '{"highways": 30}'
"""
from __future__ import annotations

import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from models.planners import register  # noqa: E402
from sim.actions import DELTAS  # noqa: E402
from sim.distance import distance_maps  # noqa: E402
from sim.lifelong import lorr_env  # noqa: E402
from sim.registry import make_planner  # noqa: E402


def main(instance: str, steps: int, options: dict) -> None:
    torch.set_num_threads(1)
    register()
    env = lorr_env(instance, steps, rules=options.get("rules", "pico"))
    n = env.n_agents
    planner = make_planner("pico", {"preset": "fleet", **options})
    rng = np.random.default_rng([0, n])
    planner.reset(env, rng)
    grid = env.grid[0]
    h, w = grid.shape
    walled = np.pad(grid, 1, constant_values=True)
    corridor = ~grid & ((walled[:-2, 1:-1] & walled[2:, 1:-1]) | (walled[1:-1, :-2] & walled[1:-1, 2:]))
    free_nb = sum(~walled[1 + dr:1 + dr + h, 1 + dc:1 + dc + w] for dr, dc in DELTAS[1:]) * ~grid
    still = np.zeros(n, dtype=np.int64)
    tally, samples = Counter(), 0
    while not env.done.all():
        before = env.pos[0].copy()
        env.step(planner.act(env, rng))
        pos, goals = env.pos[0], env.goals[0]
        still = np.where((pos != before).any(-1), 0, still + 1)
        if env.t % 25 or env.t < 100:
            continue
        samples += 1
        dist = distance_maps(grid, goals)
        occ = np.full((h, w), -1)
        occ[pos[:, 0], pos[:, 1]] = np.arange(n)

        def next_cell(a):
            r, c = pos[a]
            for dr, dc in DELTAS[1:]:
                rr, cc = r + dr, c + dc
                if 0 <= rr < h and 0 <= cc < w and 0 <= dist[a, rr, cc] < dist[a, r, c]:
                    return rr, cc
            return None

        waiting = [a for a in range(n) if still[a] >= 20 and (pos[a] != goals[a]).any()]
        tally["waiting 20+ steps"] += len(waiting)
        for a in waiting:
            r, c = pos[a]
            tally["in a 1-wide corridor" if corridor[r, c] else f"on a cell with {free_nb[r, c]} free neighbours"] += 1
            nxt = next_cell(a)
            j = -1 if nxt is None else occ[nxt]
            if j < 0:
                tally["next cell free"] += 1
            elif (pos[j] == goals[j]).all():
                tally["held by an agent on its goal"] += 1
            elif next_cell(j) == (r, c):
                tally["head-on pair"] += 1
            else:
                tally["held by a waiting agent (chain)" if still[j] >= 20 else "held by a moving agent"] += 1
    print(f"per sample ({samples} samples, steps 100..{steps} every 25):")
    for k, v in sorted(tally.items()):
        print(f"  {k}: {v / samples:.1f}")
    print({k: v for k, v in env.record().items() if k in ("tasks_finished", "longest_wait", "CA")})


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), json.loads(sys.argv[3]) if len(sys.argv) > 3 else {})
