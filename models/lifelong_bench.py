"""`pico bench lifelong`: agent-steps per second of `pico eval --lifelong` at 100 to 1000 agents.

The LoRR 2024 warehouse_small instance (33x57, its r2_1000 starts: the first N, its task file and
the start kit's greedy assigner), one thread, for each planner: the learned one with the fleet
preset and lifelong PIBT, and for the learned one a split of the wall time over the
pipeline's parts with --parts (cProfile's cumulative times: observation, the policy step (the
network, CBRP and coordination inside it), CBRP, coordination, the step rules, task assignment). The issue's target: 400 agents for 1000 steps in <= 10 minutes.
"""
from __future__ import annotations

import cProfile
import pstats
import time

import numpy as np

PARTS = {  # label -> (file suffix, function) whose cumulative time is reported
    "observe": ("sim/observe.py", "observe"),
    "policy step": ("models/policy.py", "step"),
    "cbrp elect": ("models/cbrp.py", "elect"),
    "cbrp route": ("models/cbrp.py", "route"),
    "coordinate": ("sim/coordinate.py", "resolve"),
    "rules": ("sim/rules.py", "step"),
    "tasks": ("sim/lifelong.py", "_refill_and_assign"),
}


def add_arguments(p):
    p.add_argument("--agents", type=int, nargs="+", default=[100, 400, 1000])
    p.add_argument("--steps", type=int, default=50, help="steps per run (after the reset)")
    p.add_argument("--planner", nargs="+", default=["pico", "pibt"], help="pico (fleet settings) and/or pibt")
    p.add_argument("--model", default=None)
    p.add_argument("--instance", default=None, help="LoRR .json (default: warehouse_small_r2_1000)")
    p.add_argument("--parts", action="store_true",
                   help="pico: run again under cProfile and print where the time goes (cumulative s)")


def _parts(prof: cProfile.Profile) -> dict[str, float]:
    stats = pstats.Stats(prof).stats
    out = {}
    for label, (suffix, fn) in PARTS.items():
        t = [v[3] for (f, _, name), v in stats.items() if f.endswith(suffix) and (fn is None or name == fn)]
        out[label] = sum(t)
    return out


def run_benchmark(args) -> int:
    import torch

    from sim.lifelong import lorr_env
    from sim.paths import shared_dir
    from sim.registry import make_planner

    torch.set_num_threads(1)
    inst = args.instance or str(shared_dir() / "benchmarks" / "lorr2024" / "warehouse.domain" /
                                "warehouse_small_r2_1000.json")
    print(f"lifelong, {inst}, {args.steps} steps, 1 thread")
    print(f"{'planner':<8}{'agents':>7}{'ms/step':>10}{'agent-steps/s':>15}  parts (s)")
    for name in args.planner:
        opts = {"preset": "fleet", "model": args.model} if name == "pico" else {}
        planner = make_planner(name, opts)
        for n in args.agents:
            env = lorr_env(inst, args.steps, n)
            rng = np.random.default_rng(0)
            planner.reset(env, rng)
            t0 = time.perf_counter()
            while not env.done.all():
                env.step(planner.act(env, rng))
            wall = time.perf_counter() - t0
            parts = ""
            if args.parts and name == "pico":
                env = lorr_env(inst, args.steps, n)
                planner.reset(env, rng)
                prof = cProfile.Profile()
                prof.enable()
                while not env.done.all():
                    env.step(planner.act(env, rng))
                prof.disable()
                parts = "  ".join(f"{k} {v:.3f}" for k, v in _parts(prof).items())
            print(f"{name:<8}{n:>7}{1000 * wall / env.t:>10.1f}{n * env.t / wall:>15.0f}  {parts}", flush=True)
    return 0
