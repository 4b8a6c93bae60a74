"""`pico bench lifelong`: agent-steps per second of `pico eval --lifelong` at 100 to 1000 agents.

The LoRR 2024 warehouse_small instance (33x57, its r2_1000 starts: the first N, its task file and
the start kit's greedy assigner), one thread, for each planner: the learned one with the fleet
preset and lifelong PIBT, and for the learned one a split of the wall time over the
pipeline's parts with --parts (cProfile's cumulative times: observation, the policy step (the
network, CBRP and coordination inside it), CBRP, coordination, the step rules, task assignment). The issue's target: 400 agents for 1000 steps in <= 10 minutes. The headline is CPU time of this
process (time.process_time), which a machine shared with other jobs inflates far less than wall
time (not at all only on a machine to itself: on this 2-vCPU VM a 1000-agent --async run took a
third more CPU time beside two other jobs); wall beside it.

With --async the learned planner runs in the asynchronous world instead (sim.async_exec, its
default settings, `--steps` move durations; `pico eval --async --lifelong`): CPU ms per move
duration and agent decisions per CPU second, and with --parts the cumulative seconds of the
holding rule, the transport (sim.async_exec's send) and the task board; the rest is mostly the
agents' decisions (the network's pass, one agent at a time), which cProfile cannot time itself.
"""
from __future__ import annotations

import cProfile
import pstats
import time

import numpy as np

PARTS = {  # label -> (file suffix, functions) whose cumulative time is reported
    "observe": ("sim/observe.py", ("observe",)),
    "cbrp elect": ("models/cbrp.py", ("elect",)),
    "cbrp route": ("models/cbrp.py", ("route",)),
    "coordinate": ("sim/coordinate.py", ("resolve",)),
    "rules": ("sim/rules.py", ("step",)),
    "tasks": ("sim/lifelong.py", ("_refill_and_assign",)),
}
ASYNC_PARTS = {  # the same, for --async (none of them calls another)
    "holding rule": ("sim/holding.py", ("blocker", "could_be_on_many")),
    "transport": ("sim/async_exec.py", ("send",)),
    "task board": ("sim/lifelong.py", ("arrived", "stood")),
}


def add_arguments(p):
    p.add_argument("--agents", type=int, nargs="+", default=[100, 400, 1000])
    p.add_argument("--steps", type=int, default=50, help="steps per run (after the reset)")
    p.add_argument("--planner", nargs="+", default=["pico", "pibt"], help="pico (fleet settings) and/or pibt")
    p.add_argument("--model", default=None)
    p.add_argument("--instance", default=None, help="LoRR .json (default: warehouse_small_r2_1000)")
    p.add_argument("--parts", action="store_true",
                   help="pico: run again under cProfile and print where the time goes (cumulative s)")
    p.add_argument("--async", dest="async_exec", action="store_true",
                   help="the learned planner only (--planner is not read), in the asynchronous world "
                        "(pico eval --async --lifelong), --steps move durations")


def _parts(prof: cProfile.Profile, total: float, parts: dict = PARTS, rest: str = "rest (network, glue)") -> dict:
    """Cumulative seconds of each part, and the rest (lock-step: the network and the numpy glue;
    cProfile's cumulative times of callers of torch's inference_mode are unreliable, so it is not asked)."""
    stats = pstats.Stats(prof).stats
    out = {label: sum(v[3] for (f, _, name), v in stats.items() if f.endswith(suffix) and name in fns)
           for label, (suffix, fns) in parts.items()}
    out[rest] = total - sum(out.values())
    return out


def run_async(args, inst: str) -> int:
    """--async: the learned planner (fleet preset) in the asynchronous world, its default settings."""
    from sim.lifelong import lifelong_rng, make_lifelong_env, run_async_lifelong
    from sim.registry import make_decider
    from sim.settings import AsyncSettings

    world = AsyncSettings()
    print(f"asynchronous lifelong, {inst}, {args.steps} move durations, 1 thread, world defaults")
    print(f"{'planner':<8}{'agents':>7}{'cpu ms/move':>12}{'decisions/cpu-s':>17}{'wall ms/move':>14}  parts (s)")
    decider = make_decider("pico", {"preset": "fleet", "model": args.model})
    for n in args.agents:
        def run():
            env = make_lifelong_env(inst, None, None, n, 0, args.steps)
            return run_async_lifelong(decider, env, world, args.steps, lifelong_rng(0, env.n_agents))
        rec = run()
        parts = ""
        if args.parts:
            prof = cProfile.Profile(time.process_time)
            prof.enable()
            again = run()
            prof.disable()
            split = _parts(prof, again["cpu_s"], ASYNC_PARTS, "rest (decisions: the network; events)")
            parts = "  ".join(f"{k} {v:.2f}" for k, v in split.items())
        cpu = rec["cpu_s"]
        print(f"{'pico':<8}{n:>7}{1000 * cpu / args.steps:>12.1f}{rec['counts']['decisions'] / max(cpu, 1e-9):>17.0f}"
              f"{1000 * rec['wall_s'] / args.steps:>14.1f}  {parts}", flush=True)
    return 0


def run_benchmark(args) -> int:
    import torch

    from sim.lifelong import lorr_env
    from sim.paths import shared_dir
    from sim.registry import make_planner

    torch.set_num_threads(1)
    inst = args.instance or str(shared_dir() / "benchmarks" / "lorr2024" / "warehouse.domain" /
                                "warehouse_small_r2_1000.json")
    if args.async_exec:
        return run_async(args, inst)
    print(f"lifelong, {inst}, {args.steps} steps, 1 thread")
    print(f"{'planner':<8}{'agents':>7}{'cpu ms/step':>12}{'agent-steps/cpu-s':>19}{'wall ms/step':>14}  parts (s)")
    for name in args.planner:
        opts = {"preset": "fleet", "model": args.model} if name == "pico" else {}
        planner = make_planner(name, opts)
        for n in args.agents:
            env = lorr_env(inst, args.steps, n)
            rng = np.random.default_rng(0)
            planner.reset(env, rng)
            t0, c0 = time.perf_counter(), time.process_time()
            while not env.done.all():
                env.step(planner.act(env, rng))
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            parts = ""
            if args.parts and name == "pico":
                env = lorr_env(inst, args.steps, n)
                planner.reset(env, rng)
                prof = cProfile.Profile(time.process_time)  # (CPU seconds, as the headline)
                p0 = time.process_time()
                prof.enable()
                while not env.done.all():
                    env.step(planner.act(env, rng))
                prof.disable()
                parts = "  ".join(f"{k} {v:.2f}" for k, v in _parts(prof, time.process_time() - p0).items())
            print(f"{name:<8}{n:>7}{1000 * cpu / env.t:>12.1f}{n * env.t / cpu:>19.0f}{1000 * wall / env.t:>14.1f}  "
                  f"{parts}", flush=True)
    return 0
