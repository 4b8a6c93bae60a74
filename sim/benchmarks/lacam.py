"""`pico bench lacam`: LaCAM* solved count, time and plan quality on the paper's 20x20 cells.

Cells: 64 agents x densities 0/0.1/0.2/0.3 and 32 agents at 0.3 of
../shared/benchmarks/pico-saved/20x20 (all 100 per cell unless --per-cell K), 10 s each, both
cores (threads; the core releases the GIL), plans for the "pico" step rules as `pico eval` makes
them ("no_rotation", sequentialized). Every plan is checked: sim.validate, then replayed step by
step under the "pico" rules. Per cell: solved, median and p95 planning time over all attempts
(failures count with the time they used), the slowest, mean sum of costs / lower bound and mean
and largest makespan over the solved, and how many plans fit `pico eval`'s 256 steps.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from .odrmstar import DEFAULT_SUITE, summarize

CELLS = ["64:0", "64:0.1", "64:0.2", "64:0.3", "32:0.3"]


def add_arguments(p):
    p.add_argument("--suite", default=str(DEFAULT_SUITE), help="folder of <N>agents_density<D> cells")
    p.add_argument("--cells", nargs="+", default=CELLS, metavar="AGENTS:DENSITY")
    p.add_argument("--per-cell", type=int, default=100, help="instances per cell (ids 00..K-1)")
    p.add_argument("--time-limit", type=float, default=10.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--conflicts", default="no_rotation", choices=["primal", "no_rotation", "id_order"],
                   help="joint moves allowed (sim.lacam); primal plans are checked without the pico replay")
    p.add_argument("--max-steps", type=int, default=256, help="count plans whose makespan fits this")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", default=None, help="write the per-cell figures here")


def replays_under_pico(inst, paths: np.ndarray) -> bool:
    """Each step of the joint paths, executed by the id-order "pico" rules, lands as planned."""
    from sim.actions import DELTAS
    from sim.rules import step

    act_of = {tuple(d): a for a, d in enumerate(DELTAS.tolist())}
    pos = inst.starts[None].copy()
    for t in range(paths.shape[1] - 1):
        acts = [[act_of[tuple((paths[a, t + 1] - paths[a, t]).tolist())] for a in range(inst.n_agents)]]
        pos, _ = step(inst.grid[None], pos, np.array(acts), rules="pico")
        if not np.array_equal(pos[0], paths[:, t + 1]):
            return False
    return True


def run_benchmark(args) -> int:
    from sim.lacam import LaCAMConfig, LaCAMPlanner
    from sim.movingai import load_instance
    from sim.validate import PathError, validate_paths

    cfg = LaCAMConfig(time_limit=args.time_limit, seed=args.seed, conflicts=args.conflicts)
    planner = LaCAMPlanner(cfg, sequential=args.conflicts != "primal")
    suite = Path(args.suite)
    print(f"LaCAM* time_limit={args.time_limit}s seed={args.seed} conflicts={args.conflicts} "
          f"workers={args.workers} per_cell={args.per_cell}")
    print(f"{'cell':<16} {'solved':>9} {'median_s':>9} {'p95_s':>9} {'max_s':>7} {'SoC/LB':>7} "
          f"{'makespan':>8} {'max':>5} {'fit':>4} {'invalid':>7}", flush=True)
    out = {"config": {k: getattr(args, k) for k in ("time_limit", "seed", "conflicts", "per_cell", "max_steps")},
           "cells": []}
    t_start = time.perf_counter()
    for spec in args.cells:
        n, d = spec.split(":")
        cell = suite / f"{n}agents_density{d}"
        maps = sorted(cell.glob("id*.map"))[: args.per_cell]
        if not maps:
            print(f"{cell}: no instances", file=sys.stderr)
            return 2
        insts = [load_instance(m, m.with_suffix(".scen")) for m in maps]
        results = planner.plan_many(insts, workers=args.workers)
        invalid = 0
        for inst, r in zip(insts, results):
            if not r.solved:
                continue
            try:
                validate_paths(inst, r.paths)
                ok = args.conflicts == "primal" or replays_under_pico(inst, r.paths)
            except PathError:
                ok = False
            invalid += not ok
        s = summarize(results)
        spans = [r.makespan for r in results if r.solved]
        s.update(agents=int(n), density=float(d), invalid=invalid,
                 max_s=float(max(r.time_s for r in results)),
                 max_makespan=int(max(spans, default=0)),
                 fit=sum(m <= args.max_steps for m in spans))
        out["cells"].append(s)
        print(f"{n + ' agents d=' + d:<16} {s['solved']:>4}/{s['n']:<4} {s['median_s']:>9.4f} {s['p95_s']:>9.4f} "
              f"{s['max_s']:>7.2f} {s['soc_over_lb']:>7.2f} {s['makespan']:>8.1f} {s['max_makespan']:>5} "
              f"{s['fit']:>4} {invalid:>7}", flush=True)
    print(f"total wall time {time.perf_counter() - t_start:.1f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0
