"""The ODrM* expert (compiled core `pico_native`, built from sim/native by `make`).

`odrmstar(instance)` plans collision-free joint paths with PRIMAL's cost semantics: each step
costs 1 except waiting on one's own goal; vertex and swap conflicts are forbidden, following
into a cell vacated in the same step is allowed. The core releases the GIL, so `plan_many`
plans several instances at once on threads. `make_planner` is the `odrmstar` plan-then-execute
planner of `pico eval`.

`sequential=True` adds one constraint so that a plan also runs unchanged when agents move one at
a time in id order (sim.rules "pico"): no agent follows a higher-id agent into the cell that
agent leaves in the same step (which also rules out swaps and rotations).
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from .instance import Instance
from .planners import PlanResult
from .validate import plan_costs

try:  # the core is built by `make`; importing this module without it must still work
    import pico_native as _native
except ImportError:  # pragma: no cover - only on a machine where the core is not built
    _native = None

STATUSES = ("solved", "timeout", "out_of_memory", "no_solution")


@dataclass(frozen=True)
class ODrMStarConfig:
    eps: float = 2.0  # heuristic inflation: the plan costs at most eps x the optimum
    time_limit: float = 12.0  # seconds, wall clock
    memory_mb: float = 2048.0  # search memory cap (vertices, collision sets, open list)
    sequential: bool = False  # True: plans executable under the "pico" id-order step rules

    def __post_init__(self):
        if not (self.eps >= 1.0 and np.isfinite(self.eps)):
            raise ValueError(f"ODrMStarConfig: eps must be >= 1, got {self.eps}")
        if not (self.time_limit > 0 and np.isfinite(self.time_limit)):
            raise ValueError(f"ODrMStarConfig: time_limit must be positive, got {self.time_limit}")
        if not (self.memory_mb > 0 and np.isfinite(self.memory_mb)):
            raise ValueError(f"ODrMStarConfig: memory_mb must be positive, got {self.memory_mb}")


def _core():
    if _native is None:
        raise RuntimeError("the compiled core pico_native is not installed: run `make venv`")
    return _native


def distance_maps(grid: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """(N, H, W) int32: BFS distance from every cell to each goal, -1 = unreachable."""
    grid = np.ascontiguousarray(grid, dtype=bool)
    goals = np.ascontiguousarray(goals, dtype=np.int64).reshape(-1, 2)
    return _core().distance_maps(grid, goals)


def lower_bound(instance: Instance) -> int:
    """Sum over agents of the single-agent shortest path lengths (-1 if a goal is unreachable)."""
    d = distance_maps(instance.grid, instance.goals)
    s = d[np.arange(instance.n_agents), instance.starts[:, 0], instance.starts[:, 1]]
    return -1 if (s < 0).any() else int(s.sum())


def odrmstar(instance: Instance, eps: float = 2.0, time_limit: float = 12.0,
             memory_mb: float = 2048.0, sequential: bool = False) -> PlanResult:
    """Plan `instance`; status "solved" (paths (N, T+1, 2) int64 (row, col), every agent padded
    to the common makespan on its goal), "timeout", "out_of_memory" or "no_solution"."""
    cfg = ODrMStarConfig(eps, time_limit, memory_mb, sequential)
    t0 = time.perf_counter()
    status, paths, expanded, _peak = _core().odrmstar(
        instance.grid, instance.starts, instance.goals, cfg.eps, cfg.time_limit, cfg.memory_mb,
        cfg.sequential)
    elapsed = time.perf_counter() - t0
    res = PlanResult(status=status, paths=None, time_s=elapsed, lower_bound=lower_bound(instance),
                     expanded=int(expanded))
    if status == "solved":
        res.paths = np.asarray(paths, dtype=np.int64)
        costs = plan_costs(instance, res.paths)
        res.makespan, res.sum_of_costs = costs["makespan"], costs["sum_of_costs"]
    return res


def plan_many(instances: list[Instance], eps: float = 2.0, time_limit: float = 12.0,
              memory_mb: float = 2048.0, workers: int = 2, sequential: bool = False) -> list[PlanResult]:
    """odrmstar on each instance, `workers` at a time on threads (the core releases the GIL);
    results in input order. Each plan gets the full `memory_mb`, so peak use is workers x that."""
    ODrMStarConfig(eps, time_limit, memory_mb, sequential)  # fail before starting any thread
    one = lambda inst: odrmstar(inst, eps, time_limit, memory_mb, sequential)
    if workers <= 1 or len(instances) <= 1:
        return [one(i) for i in instances]
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(one, instances))


class ODrMStarPlanner:
    """Plan-then-execute planner for `pico eval --planner odrmstar [--eps] [--time-limit]`."""

    def __init__(self, cfg: ODrMStarConfig):
        self.cfg = cfg

    def plan(self, instance: Instance) -> PlanResult:
        c = self.cfg
        return odrmstar(instance, c.eps, c.time_limit, c.memory_mb, c.sequential)

    def plan_many(self, instances: list[Instance], workers: int = 2) -> list[PlanResult]:
        c = self.cfg
        return plan_many(instances, c.eps, c.time_limit, c.memory_mb, workers, c.sequential)


def make_planner(options: dict | None = None) -> ODrMStarPlanner:
    """Registry factory (sim.planners): options may hold eps, time_limit, memory_mb and
    sequential (None = default). Without `sequential`, the evaluator's step rules decide: under
    "pico" (id order) a PRIMAL plan that follows a higher-id agent cannot run as planned, so the
    plan is made sequential; under "simultaneous" PRIMAL's rules are kept."""
    opts = {k: v for k, v in (options or {}).items() if v is not None}
    defaults = ODrMStarConfig()
    opts.setdefault("sequential", opts.get("rules") == "pico")
    return ODrMStarPlanner(ODrMStarConfig(
        eps=float(opts.get("eps", defaults.eps)),
        time_limit=float(opts.get("time_limit", defaults.time_limit)),
        memory_mb=float(opts.get("memory_mb", defaults.memory_mb)),
        sequential=bool(opts.get("sequential", defaults.sequential)),
    ))
