"""The ODrM* expert (compiled core `pico_native`, built from sim/native by `make`).

`odrmstar(instance)` plans collision-free joint paths with PRIMAL's cost semantics: each step
costs 1 except waiting on one's own goal; vertex and swap conflicts are forbidden, following
into a cell vacated in the same step is allowed. The core releases the GIL, so `plan_many`
plans several instances at once on threads. `make_planner` is the `odrmstar` plan-then-execute
planner of `pico eval`.

`conflicts` picks which joint moves count as conflicts:
- "primal": vertex and swap conflicts only (PRIMAL's expert; runs as planned under the
  "simultaneous" step rules);
- "no_rotation": also rotations of three or more agents. Under the id-order "pico" rules a
  follow of a higher-id agent fails for one tick but goes through on the next, so
  `sequentialize` turns such a plan into one that runs exactly under "pico";
- "id_order": also any follow of a higher-id agent: every step runs as planned under "pico"
  (a tighter constraint: more plans cost more or time out).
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
CONFLICTS = ("primal", "no_rotation", "id_order")


@dataclass(frozen=True)
class ODrMStarConfig:
    eps: float = 2.0  # heuristic inflation: the plan costs at most eps x the optimum
    time_limit: float = 12.0  # seconds, wall clock
    memory_mb: float = 2048.0  # search memory cap (vertices, collision sets, open list)
    conflicts: str = "primal"  # see the module docstring

    def __post_init__(self):
        if not (self.eps >= 1.0 and np.isfinite(self.eps)):
            raise ValueError(f"ODrMStarConfig: eps must be >= 1, got {self.eps}")
        if not (self.time_limit > 0 and np.isfinite(self.time_limit)):
            raise ValueError(f"ODrMStarConfig: time_limit must be positive, got {self.time_limit}")
        if not (self.memory_mb > 0 and np.isfinite(self.memory_mb)):
            raise ValueError(f"ODrMStarConfig: memory_mb must be positive, got {self.memory_mb}")
        if self.conflicts not in CONFLICTS:
            raise ValueError(f"ODrMStarConfig: conflicts must be one of {CONFLICTS}, got {self.conflicts!r}")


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
             memory_mb: float = 2048.0, conflicts: str = "primal") -> PlanResult:
    """Plan `instance`; status "solved" (paths (N, T+1, 2) int64 (row, col), every agent padded
    to the common makespan on its goal), "timeout", "out_of_memory" or "no_solution"."""
    cfg = ODrMStarConfig(eps, time_limit, memory_mb, conflicts)
    t0 = time.perf_counter()
    status, paths, expanded, _peak = _core().odrmstar(
        instance.grid, instance.starts, instance.goals, cfg.eps, cfg.time_limit, cfg.memory_mb,
        cfg.conflicts)
    elapsed = time.perf_counter() - t0
    res = PlanResult(status=status, paths=None, time_s=elapsed, lower_bound=lower_bound(instance),
                     expanded=int(expanded))
    if status == "solved":
        set_paths(instance, res, np.asarray(paths, dtype=np.int64))
    return res


def set_paths(instance: Instance, res: PlanResult, paths: np.ndarray) -> None:
    """Store joint paths in `res` with their makespan and sum of costs."""
    res.paths = paths
    costs = plan_costs(instance, paths)
    res.makespan, res.sum_of_costs = costs["makespan"], costs["sum_of_costs"]


def finish_plan(instance: Instance, res: PlanResult, sequential: bool, conflicts: str) -> PlanResult:
    """A solved plan made to run under the "pico" rules when `sequential` (an "id_order" plan
    already does); a plan that cannot be sequentialized becomes "no_solution". Shared by the
    ODrM* and LaCAM planners."""
    if sequential and res.solved and conflicts != "id_order":
        seq = sequentialize(instance, res.paths)
        if seq is None:
            res.status, res.paths = "no_solution", None
        else:
            set_paths(instance, res, seq)
    return res


def sequentialize(instance: Instance, paths: np.ndarray) -> np.ndarray | None:
    """The plan as it runs under the id-order "pico" step rules when each agent keeps the plan's
    order of visits to every cell: agents take their moves in id order, and an agent enters a
    cell only after every agent that the plan puts there earlier has left it. A follow of a
    lower id goes through in the same step, a follow of a higher id one step later. Returns
    joint paths whose every step runs exactly under "pico", or None when the plan has a
    rotation (its agents would wait on each other forever)."""
    n, t_end = paths.shape[0], paths.shape[1] - 1
    cells = paths[..., 0] * instance.shape[1] + paths[..., 1]  # (N, T+1)
    visits: dict[int, list[tuple[int, int, int]]] = {}  # cell -> (agent, first t, last t)
    for a in range(n):
        t = 0
        while t <= t_end:
            e = t
            while e < t_end and cells[a, e + 1] == cells[a, t]:
                e += 1
            visits.setdefault(int(cells[a, t]), []).append((a, t, e))
            t = e + 1
    k = np.zeros(n, dtype=np.int64)  # plan time each agent has reached
    out = [paths[:, 0].copy()]
    while (k < t_end).any():
        moved = False
        for a in range(n):
            while k[a] < t_end and cells[a, k[a] + 1] == cells[a, k[a]]:
                k[a] += 1  # a planned wait needs no step
            if k[a] == t_end:
                continue
            s = k[a] + 1
            if all(k[b] > last for b, first, last in visits[int(cells[a, s])] if b != a and first < s):
                k[a] = s
                moved = True
        if not moved:  # only planned waits were left, or everyone waits on someone (a rotation)
            if (k == t_end).all():
                break
            return None
        out.append(paths[np.arange(n), k])
    return np.stack(out, axis=1)


def plan_many(instances: list[Instance], eps: float = 2.0, time_limit: float = 12.0,
              memory_mb: float = 2048.0, workers: int = 2, conflicts: str = "primal") -> list[PlanResult]:
    """odrmstar on each instance, `workers` at a time on threads (the core releases the GIL);
    results in input order. Each plan gets the full `memory_mb`, so peak use is workers x that."""
    ODrMStarConfig(eps, time_limit, memory_mb, conflicts)  # fail before starting any thread
    one = lambda inst: odrmstar(inst, eps, time_limit, memory_mb, conflicts)
    if workers <= 1 or len(instances) <= 1:
        return [one(i) for i in instances]
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(one, instances))


class ODrMStarPlanner:
    """Plan-then-execute planner for `pico eval --planner odrmstar [--eps] [--time-limit]`.

    With `sequential` (the evaluator's rules are "pico") plans come back sequentialized, so the
    evaluator's path follower replays them move for move; a plan with a rotation (possible
    only with conflicts="primal") then counts as not found."""

    def __init__(self, cfg: ODrMStarConfig, sequential: bool = False):
        self.cfg, self.sequential = cfg, sequential

    def plan(self, instance: Instance) -> PlanResult:
        c = self.cfg
        return self._finish(instance, odrmstar(instance, c.eps, c.time_limit, c.memory_mb, c.conflicts))

    def plan_many(self, instances: list[Instance], workers: int = 2) -> list[PlanResult]:
        c = self.cfg
        res = plan_many(instances, c.eps, c.time_limit, c.memory_mb, workers, c.conflicts)
        return [self._finish(i, r) for i, r in zip(instances, res)]

    def _finish(self, instance: Instance, res: PlanResult) -> PlanResult:
        return finish_plan(instance, res, self.sequential, self.cfg.conflicts)


def make_planner(options: dict | None = None) -> ODrMStarPlanner:
    """Registry factory (sim.registry): options may hold eps, time_limit, memory_mb, conflicts
    and rules (None = default). Under the "pico" rules (the default) plans default to
    conflicts="no_rotation" and are sequentialized; under "simultaneous" PRIMAL's rules hold."""
    opts = {k: v for k, v in (options or {}).items() if v is not None}
    defaults = ODrMStarConfig()
    pico = opts.get("rules", "pico") == "pico"
    cfg = ODrMStarConfig(
        eps=float(opts.get("eps", defaults.eps)),
        time_limit=float(opts.get("time_limit", defaults.time_limit)),
        memory_mb=float(opts.get("memory_mb", defaults.memory_mb)),
        conflicts=str(opts.get("conflicts", "no_rotation" if pico else "primal")),
    )
    return ODrMStarPlanner(cfg, sequential=pico)
