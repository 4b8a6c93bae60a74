"""LaCAM*: a complete and fast classical MAPF planner (compiled core `pico_native`, sim/native).

LaCAM (Okumura, AAAI 2023) searches over configurations depth first; PIBT proposes each next
configuration and a lazily grown tree of constraints per configuration makes the search
complete: it finds a plan whenever one exists and answers "no_solution" only after trying
every reachable configuration. Agents in different connected components of the map are
planned apart. The plan returned is the cheapest over every transition between configurations
that the search met; `anytime=True` refines it further until the time limit (LaCAM*, IJCAI
2023). The first plan comes fast (64 agents on a 20x20 map at obstacle density 0.3: median
about 1 ms, all 100 benchmark instances within 0.5 s), but it is far from optimal: expect sums
of costs 2-4x the lower bound on dense maps, well above ODrM*'s (docs/lacam.md). Under the
"pico" rules prefer conflicts="no_rotation" plus `sequentialize`: "id_order" solves few dense
instances (PIBT may not push a higher id out of the cell it wants).

API (the expert labeller's entry points; every plan is checked by sim.validate's rules):

    from sim.lacam import plan, lacam
    res = plan(grid, starts, goals, time_limit_s=10.0, seed=0)   # -> PlanResult, rules "pico"
    if res.solved:
        res.paths  # (N, T+1, 2) int64 (row, col), every agent padded to the common makespan;
                   # each step is one joint action that runs exactly as planned under `rules`
    else:
        res.status  # "timeout", "out_of_memory" or "no_solution" (proved), res.paths is None
    res = lacam(instance, time_limit=10.0, seed=0, conflicts="no_rotation")  # the raw search

grid (H, W) bool (True = obstacle), starts / goals (N, 2) int64 (row, col) free cells, none
shared. The result is a sim.planners.PlanResult as ODrM*'s `odrmstar` returns (status, paths,
time_s, makespan, sum_of_costs, lower_bound; `expanded` = configurations reached). Same seed,
same input: same plan (unless the time limit cut the search). `plan(..., rules=...)` plans as
`pico eval --planner lacam` does: under "pico" (the project's id-order step rules) a
"no_rotation" plan, sequentialized; under "simultaneous" a "primal" one.

`conflicts` of `lacam` picks the joint moves allowed, as for ODrM* (sim.odrmstar):
- "no_rotation" (default): no vertex or swap conflict, follows of any agent allowed but no
  rotation of three or more; `sequentialize` (sim.odrmstar) turns such a plan into one that
  runs under "pico" (a follow of a higher id then goes one step later);
- "id_order": also no agent enters the cell of a higher-id agent in the same step, so every
  step runs as planned under "pico" without sequentializing (but few dense instances solve);
- "primal": vertex and swap conflicts only (runs under the "simultaneous" rules).
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from .instance import Instance
from .odrmstar import CONFLICTS, finish_plan, lower_bound, set_paths
from .planners import PlanResult

try:  # the core is built by `make`; importing this module without it must still work
    import pico_native as _native
except ImportError:  # pragma: no cover - only on a machine where the core is not built
    _native = None


@dataclass(frozen=True)
class LaCAMConfig:
    time_limit: float = 10.0  # seconds, wall clock
    seed: int = 0  # PIBT tie-breaks and the order of constraint trees
    conflicts: str = "no_rotation"  # see the module docstring
    memory_mb: float = 2048.0  # search memory cap
    anytime: bool = False  # refine the first plan until time_limit (LaCAM*)

    def __post_init__(self):
        if not (self.time_limit > 0 and np.isfinite(self.time_limit)):
            raise ValueError(f"LaCAMConfig: time_limit must be positive, got {self.time_limit}")
        if not (self.memory_mb > 0 and np.isfinite(self.memory_mb)):
            raise ValueError(f"LaCAMConfig: memory_mb must be positive, got {self.memory_mb}")
        if self.conflicts not in CONFLICTS:
            raise ValueError(f"LaCAMConfig: conflicts must be one of {CONFLICTS}, got {self.conflicts!r}")
        if not (isinstance(self.seed, (int, np.integer)) and 0 <= self.seed < 2**64):
            raise ValueError(f"LaCAMConfig: seed must be an integer in [0, 2**64), got {self.seed!r}")


def _core():
    if _native is None or not hasattr(_native, "lacam"):
        raise RuntimeError("the compiled core pico_native (with lacam) is not installed: run `make venv`")
    return _native


def lacam(instance: Instance, time_limit: float = 10.0, seed: int = 0, conflicts: str = "no_rotation",
          memory_mb: float = 2048.0, anytime: bool = False) -> PlanResult:
    """Plan `instance`; see the module docstring."""
    cfg = LaCAMConfig(time_limit, seed, conflicts, memory_mb, anytime)
    t0 = time.perf_counter()
    status, paths, nodes, _peak = _core().lacam(
        instance.grid, instance.starts, instance.goals, cfg.time_limit, int(cfg.seed), cfg.conflicts,
        cfg.memory_mb, cfg.anytime)
    elapsed = time.perf_counter() - t0
    res = PlanResult(status=status, paths=None, time_s=elapsed, lower_bound=lower_bound(instance),
                     expanded=int(nodes))
    if status == "solved":
        set_paths(instance, res, np.asarray(paths, dtype=np.int64))
    return res


def plan(grid, starts, goals, time_limit_s: float = 10.0, seed: int = 0, rules: str = "pico",
         memory_mb: float = 2048.0) -> PlanResult:
    """Plan raw arrays (grid (H, W) bool, starts / goals (N, 2) (row, col)) for the step `rules`:
    the returned paths run step for step under them (see the module docstring)."""
    if rules not in ("pico", "simultaneous"):
        raise ValueError(f"rules must be 'pico' or 'simultaneous', got {rules!r}")
    inst = Instance(np.asarray(grid, dtype=bool), np.asarray(starts, dtype=np.int64).reshape(-1, 2),
                    np.asarray(goals, dtype=np.int64).reshape(-1, 2))
    planner = make_planner({"rules": rules, "time_limit": time_limit_s, "seed": seed, "memory_mb": memory_mb})
    return planner.plan(inst)


def plan_many(instances: list[Instance], cfg: LaCAMConfig = LaCAMConfig(), workers: int = 2) -> list[PlanResult]:
    """`lacam` on each instance, `workers` at a time on threads (the core releases the GIL);
    results in input order."""
    one = lambda inst: lacam(inst, cfg.time_limit, cfg.seed, cfg.conflicts, cfg.memory_mb, cfg.anytime)
    if workers <= 1 or len(instances) <= 1:
        return [one(i) for i in instances]
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(one, instances))


class LaCAMPlanner:
    """Plan-then-execute planner for `pico eval --planner lacam [--time-limit S]`. With
    `sequential` (rules "pico") a "no_rotation" or "primal" plan comes back sequentialized (an
    "id_order" plan already runs move for move); a plan with a rotation then counts as not found."""

    def __init__(self, cfg: LaCAMConfig, sequential: bool = False):
        self.cfg, self.sequential = cfg, sequential

    def plan(self, instance: Instance) -> PlanResult:
        return self.plan_many([instance], workers=1)[0]

    def plan_many(self, instances: list[Instance], workers: int = 2) -> list[PlanResult]:
        return [self._finish(i, r) for i, r in zip(instances, plan_many(instances, self.cfg, workers))]

    def _finish(self, instance: Instance, res: PlanResult) -> PlanResult:
        return finish_plan(instance, res, self.sequential, self.cfg.conflicts)


def make_planner(options: dict | None = None) -> LaCAMPlanner:
    """Registry factory (sim.planners): options may hold time_limit, seed, conflicts, memory_mb,
    anytime and rules (None = default). Under "pico" (the default) plans are "no_rotation",
    sequentialized; under "simultaneous", "primal"."""
    opts = {k: v for k, v in (options or {}).items() if v is not None}
    d = LaCAMConfig()
    pico = opts.get("rules", "pico") == "pico"
    cfg = LaCAMConfig(
        time_limit=float(opts.get("time_limit", d.time_limit)),
        seed=int(opts.get("seed", d.seed)),
        conflicts=str(opts.get("conflicts", "no_rotation" if pico else "primal")),
        memory_mb=float(opts.get("memory_mb", d.memory_mb)),
        anytime=bool(opts.get("anytime", d.anytime)),
    )
    return LaCAMPlanner(cfg, sequential=pico)
