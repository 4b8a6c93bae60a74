"""`pico bench odrmstar`: ODrM* solved count, time and plan quality on the paper's 20x20 cells.

Cells: 8/16/32/64 agents x densities 0/0.1/0.2/0.3 of ../shared/benchmarks/pico-saved/20x20,
ids 00.. (all 100 per cell unless --per-cell K), eps 2, 12 s, both cores (threads; the core
releases the GIL). Per cell: solved, median and p95 planning time over all attempts (failures
count with the time they used), mean sum of costs / lower bound and mean makespan over the solved.
Then the data-generation case: 8 agents on 40x40 and 70x70, density ~ triangular(0, 0.33, 0.5).
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_SUITE = ROOT.parent / "shared" / "benchmarks" / "pico-saved" / "20x20"


def add_arguments(p):
    p.add_argument("--suite", default=str(DEFAULT_SUITE), help="folder of <N>agents_density<D> cells")
    p.add_argument("--agents", type=int, nargs="+", default=[8, 16, 32, 64])
    p.add_argument("--densities", nargs="+", default=["0", "0.1", "0.2", "0.3"])
    p.add_argument("--per-cell", type=int, default=100, help="instances per cell (ids 00..K-1)")
    p.add_argument("--eps", type=float, default=2.0)
    p.add_argument("--time-limit", type=float, default=12.0)
    p.add_argument("--memory-mb", type=float, default=2048.0, help="cap per plan")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--conflicts", default="primal", choices=["primal", "no_rotation", "id_order"],
                   help="which joint moves are conflicts (sim.odrmstar)")
    p.add_argument("--datagen", type=int, default=50, help="instances per map size in the data-generation case (0: skip)")
    p.add_argument("--seed", type=int, default=0, help="seed of the data-generation instances")
    p.add_argument("--json", default=None, help="write the per-cell figures here")


def summarize(results, times=None) -> dict:
    t = np.array([r.time_s for r in results] if times is None else times)
    ok = [r for r in results if r.solved]
    return {
        "n": len(results), "solved": len(ok),
        "failures": {s: sum(r.status == s for r in results) for s in ("timeout", "out_of_memory", "no_solution")},
        "median_s": float(np.median(t)) if len(t) else float("nan"),
        "p95_s": float(np.percentile(t, 95)) if len(t) else float("nan"),
        "soc_over_lb": float(np.mean([r.sum_of_costs / max(r.lower_bound, 1) for r in ok])) if ok else float("nan"),
        "makespan": float(np.mean([r.makespan for r in ok])) if ok else float("nan"),
    }


def _row(label: str, s: dict) -> str:
    return (f"{label:<22} {s['solved']:>4}/{s['n']:<4} {s['median_s']:>9.4f} {s['p95_s']:>9.4f} "
            f"{s['soc_over_lb']:>8.3f} {s['makespan']:>8.1f}")


HEADER = f"{'cell':<22} {'solved':>9} {'median_s':>9} {'p95_s':>9} {'SoC/LB':>8} {'makespan':>8}"


def run_benchmark(args) -> int:
    from sim.generate import GenConfig, generate
    from sim.movingai import load_instance
    from sim.odrmstar import plan_many

    kw = dict(eps=args.eps, time_limit=args.time_limit, memory_mb=args.memory_mb,
              workers=args.workers, conflicts=args.conflicts)
    suite = Path(args.suite)
    print(f"ODrM* eps={args.eps} time_limit={args.time_limit}s memory={args.memory_mb:.0f}MB "
          f"workers={args.workers} conflicts={args.conflicts} per_cell={args.per_cell}")
    print(HEADER, flush=True)
    out = {"config": {k: getattr(args, k) for k in ("eps", "time_limit", "memory_mb", "workers",
                                                     "conflicts", "per_cell", "seed")},
           "cells": [], "datagen": []}
    t_start = time.perf_counter()
    for n in args.agents:
        for d in args.densities:
            cell = suite / f"{n}agents_density{d}"
            maps = sorted(cell.glob("id*.map"))[: args.per_cell]
            if not maps:
                print(f"{cell}: no instances", file=sys.stderr)
                return 2
            insts = [load_instance(m, m.with_suffix(".scen")) for m in maps]
            s = summarize(plan_many(insts, **kw))
            s.update(agents=n, density=float(d))
            out["cells"].append(s)
            print(_row(f"{n} agents d={d}", s), flush=True)
    for side in (40, 70) if args.datagen > 0 else ():
        rng = np.random.default_rng(args.seed)
        cfg = GenConfig(size=side, density=("triangular", 0.0, 0.33, 0.5), n_agents=8)
        insts = [generate(cfg, rng) for _ in range(args.datagen)]
        s = summarize(plan_many(insts, **kw))
        s.update(side=side, agents=8)
        out["datagen"].append(s)
        print(_row(f"datagen {side}x{side} 8 ag", s), flush=True)
    print(f"total wall time {time.perf_counter() - t_start:.1f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0
