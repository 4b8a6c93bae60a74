"""`pico bench sim`: agent-steps per second of step + observe, ours against pogema 1.4.

64 agents on the 20x20 benchmark maps, a batch of 100 environments, the same seeded random
actions for both. pogema (numpy <= 1.26.4) runs in its own virtual environment
(`make pogema-venv` makes .venv-pogema); both are measured in one run, and the final positions
are compared as an independent check that our `pico` rules equal pogema's `priority` rules.
"""
from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import numpy as np

from ..env import BatchEnv
from ..evaluate import load_suite
from ..paths import benchmarks_dir

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_SUITE = benchmarks_dir() / "20x20" / "64agents_density0.1"


def add_arguments(p):
    p.add_argument("--suite", default=str(DEFAULT_SUITE))
    p.add_argument("--batch", type=int, default=100)
    p.add_argument("--steps", type=int, default=64)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--pogema-python", default=str(ROOT / ".venv-pogema" / "bin" / "python"),
                   help="python of the pogema venv ('' to skip pogema)")


def _ours(instances, actions, fov=11):
    env = BatchEnv(instances, rules="pico", max_steps=10**6, fov=fov)
    env.observe()  # warm-up
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
        env.observe()
    return time.perf_counter() - t0, env.pos


def _pogema(python, instances, actions, fov=11):
    job = {
        "maps": ["\n".join("".join("#" if c else "." for c in row) for row in i.grid) for i in instances],
        "starts": [i.starts.tolist() for i in instances],
        "goals": [i.goals.tolist() for i in instances],
        "actions": actions.tolist(),
        "obs_radius": fov // 2,
    }
    out = subprocess.run([python, str(Path(__file__).with_name("pogema_worker.py"))],
                         input=json.dumps(job), capture_output=True, text=True, check=True)
    res = json.loads(out.stdout)
    return res["seconds"], np.array(res["final"])


def run_benchmark(args) -> int:
    suite = [inst for _, inst in load_suite(args.suite)][: args.batch]
    b, n = len(suite), suite[0].n_agents
    rng = np.random.default_rng(args.seed)
    actions = rng.integers(0, 5, size=(args.steps, b, n))
    work = args.steps * b * n
    t_ours, pos = _ours(suite, actions)
    print(f"instances: {b} x {n} agents, {suite[0].shape[0]}x{suite[0].shape[1]}, {args.steps} steps "
          f"(step + observe, rules pico)")
    print(f"pico-ros  : {work / t_ours:12,.0f} agent-steps/s  ({t_ours:.3f} s)")
    py = args.pogema_python
    if not py or not Path(py).exists():
        print("pogema    : skipped (no pogema venv; run `make pogema-venv`)")
        return 0
    t_pog, final = _pogema(py, suite, actions)
    same = bool(np.array_equal(final, pos))
    print(f"pogema 1.4: {work / t_pog:12,.0f} agent-steps/s  ({t_pog:.3f} s)")
    print(f"speed-up  : {t_pog / t_ours:.1f}x (target >= 5x)")
    print(f"final positions identical to pogema 'priority': {same}")
    return 0 if same else 1
