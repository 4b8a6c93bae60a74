"""The batched evaluator behind `pico eval`: run a planner over a suite, aggregate per cell."""
from __future__ import annotations

import dataclasses
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .delays import DelayConfig
from .env import BatchEnv
from .instance import Instance
from .metrics import SAFETY_FIELDS, aggregate
from .planners import PathFollower, is_policy
from .registry import make_planner

_CELL = re.compile(r"(\d+)agents_density([0-9.]+)$")


@dataclass(frozen=True, order=True)
class Cell:
    size: int
    agents: int
    density: float
    map: str = ""  # the map's name for a MovingAI benchmark map (its <map>-*.scen family), else ""


@dataclass
class EvalConfig:
    rules: str = "pico"
    max_steps: int = 256
    seed: int = 0
    batch: int = 100  # episodes stepped together
    options: dict = field(default_factory=dict)  # passed to the planner factory
    delay: DelayConfig = field(default_factory=DelayConfig)  # late moves (sim.delays); off by default
    safe: bool | None = None  # agents enter only cells they hold (sim.safety); None: on with delays

    @property
    def safe_execution(self) -> bool:
        return self.delay.on if self.safe is None else bool(self.safe)


def cell_of(inst: Instance, path: Path | None = None) -> Cell:
    """The suite cell from the pico-saved folder name, else from the instance itself."""
    m = _CELL.search(path.parent.name) if path is not None else None
    if m:
        return Cell(max(inst.shape), int(m.group(1)), float(m.group(2)))
    return Cell(max(inst.shape), inst.n_agents, round(inst.density, 2))


def load_suite(roots, limit_per_cell: int | None = None, agents=None) -> list[tuple[Cell, Instance]]:
    """Every .map with a same-named .scen under the root folder(s) (any depth), or the given .map
    files, sorted by cell then name. A .map without one is a MovingAI benchmark map: its scenario
    files `<map>-<type>-<k>.scen` beside it (random-1..25, even-1..25) are its instances.
    `agents` (counts): each scenario's first N agents, one cell per (map, N), as the MovingAI
    benchmark is run; `limit_per_cell` then counts scenario files per (map, N)."""
    from .movingai import load_instance

    from .errors import InputError

    roots = [Path(roots)] if isinstance(roots, (str, Path)) else [Path(r) for r in roots]
    for r in roots:
        if not r.exists():
            raise InputError(f"suite {r} not found")
    maps = sorted(m for r in roots for m in (r.rglob("*.map") if r.is_dir() else [r]))
    if not maps:
        raise InputError(f"no .map files under {', '.join(map(str, roots))}")
    if agents is not None and any(int(n) < 1 for n in agents):
        raise InputError(f"--agents: counts must be >= 1, got {list(agents)}")
    out, seen = [], {}
    for m in maps:
        same = m.with_suffix(".scen")
        family = sorted(m.parent.glob(f"{m.stem}-*.scen"), key=_scen_order) if not same.exists() else []
        for scen in [same] if same.exists() else family:
            for n in [None] if agents is None else [int(n) for n in agents]:
                key = (m.parent, n) if same.exists() else (m, n)
                if limit_per_cell is not None and seen.get(key, 0) >= limit_per_cell:
                    continue
                inst = load_instance(m, scen, n)
                seen[key] = seen.get(key, 0) + 1
                cell = cell_of(inst, m)
                out.append((Cell(cell.size, inst.n_agents, cell.density, m.stem) if family else cell, inst))
    if not out:
        raise InputError(f"no .map under {', '.join(map(str, roots))} has a .scen of the same name "
                         "or MovingAI scenarios <map>-*.scen beside it")
    out.sort(key=lambda ci: (ci[0], ci[1].name))
    return out


def _scen_order(path: Path):
    """maze-32-32-4-random-10.scen after -random-9: by type, then number."""
    stem, _, k = path.stem.rpartition("-")
    return (stem, int(k) if k.isdigit() else 0, k)


def run_batch(planner, instances: list[Instance], cfg: EvalConfig, rng: np.random.Generator,
              plans=None) -> list[dict]:
    """Run one BatchEnv of same-shaped episodes to the end; return the per-episode records."""
    env = BatchEnv(instances, rules=cfg.rules, max_steps=cfg.max_steps, delays=cfg.delay,
                   delay_rngs=delay_rngs(rng, len(instances)), trace=True)
    extra = [{} for _ in instances]
    if not is_policy(planner):
        plans = plans if plans is not None else [planner.plan(i) for i in instances]
        extra = [{"plan_status": p.status, "plan_time_s": round(p.time_s, 4)} for p in plans]
        planner = PathFollower([p.paths if p.solved else None for p in plans])
    if cfg.safe_execution:
        from .safety import SafeExecution
        planner = SafeExecution(planner)
    planner.reset(env, rng)
    while not env.done.all():
        env.step(planner.act(env, rng))
    recs = env.records()
    for r, e in zip(recs, extra):
        r.update(e)
    return recs


def delay_rngs(rng: np.random.Generator, n: int) -> list[np.random.Generator]:
    """One Generator per episode of a chunk for its stall schedule (sim.delays), spawned from the
    chunk's Generator (which keeps its own stream: the planner sees the same numbers)."""
    return rng.spawn(n)


def evaluate(planner_name: str, suite: list[tuple[Cell, Instance]], cfg: EvalConfig,
             progress: bool = True) -> dict:
    """Returns {"planner", "rules", "cells": [{size, agents, density, episodes, CA..., records}]}."""
    planner = make_planner(planner_name, cfg.options)
    by_cell: dict[Cell, list[Instance]] = {}
    for cell, inst in suite:
        by_cell.setdefault(cell, []).append(inst)
    cells, t0 = [], time.perf_counter()
    bar = tqdm(total=len(suite), desc=f"eval {planner_name}", unit="ep", disable=not progress)
    for cell, insts in sorted(by_cell.items()):
        records = []
        groups: dict[tuple, list[Instance]] = {}
        for inst in insts:  # a cell may mix shapes when built from a free-form folder
            groups.setdefault((inst.shape, inst.n_agents), []).append(inst)
        for group in groups.values():
            for k in range(0, len(group), cfg.batch):
                chunk = group[k:k + cfg.batch]
                # Seeded by cell and chunk, so a cell's result doesn't depend on the rest of the suite.
                rng = np.random.default_rng([cfg.seed, cell.size, cell.agents,
                                             int(round(cell.density * 1000)), k])
                plans = planner.plan_many(chunk) if hasattr(planner, "plan_many") else None
                records += run_batch(planner, chunk, cfg, rng, plans)
                bar.update(len(chunk))
        agg = aggregate(records)
        cells.append({"size": cell.size, "agents": cell.agents, "density": cell.density,
                      **({"map": cell.map} if cell.map else {}), **agg, "records": records})
    bar.close()
    return {"planner": planner_name, "rules": cfg.rules, "max_steps": cfg.max_steps,
            "seed": cfg.seed, "delay_prob": cfg.delay.prob, "delay_max": cfg.delay.max_extra,
            "safe_execution": cfg.safe_execution, "options": {k: v for k, v in cfg.options.items() if isinstance(v, (str, int, float, bool))},
            "wall_s": round(time.perf_counter() - t0, 2), "cells": cells}


def evaluate_async(planner_name: str, suite: list[tuple[Cell, Instance]], cfg: EvalConfig, world,
                   progress: bool = True) -> dict:
    """`pico eval --async`: every episode in the asynchronous world (sim.async_exec) with the
    planner's Decider and AsyncSettings `world`; cells as `evaluate` gives them, plus `secs`, the
    mean makespan in seconds. Episode k of a cell is seeded by (seed, cell, k) alone."""
    from .async_exec import run_episode
    from .registry import make_decider

    decider = make_decider(planner_name, cfg.options)
    by_cell: dict[Cell, list[Instance]] = {}
    for cell, inst in suite:
        by_cell.setdefault(cell, []).append(inst)
    cells, t0 = [], time.perf_counter()
    bar = tqdm(total=len(suite), desc=f"eval --async {planner_name}", unit="ep", disable=not progress)
    for cell, insts in sorted(by_cell.items()):
        records = []
        for k, inst in enumerate(insts):
            rng = np.random.default_rng([cfg.seed, cell.size, cell.agents, int(round(cell.density * 1000)), k])
            records.append(run_episode(inst, decider, world, cfg.max_steps, rng))
            bar.update(1)
        agg = aggregate(records)
        agg["secs"] = float(np.mean([r["makespan_s"] for r in records]))
        cells.append({"size": cell.size, "agents": cell.agents, "density": cell.density, **agg,
                      "records": records})
    bar.close()
    return {"planner": planner_name, "mode": "async", "max_steps": cfg.max_steps, "seed": cfg.seed,
            "async": dataclasses.asdict(world),
            "options": {k: v for k, v in cfg.options.items() if isinstance(v, (str, int, float, bool))},
            "wall_s": round(time.perf_counter() - t0, 2), "cells": cells}


TABLE_METRICS = ("CA", "CO", "SR", "MS", "CR", "TM")
ASYNC_METRICS = ("SR", "MS", "secs", "TM", "VC", "SW", "NM")  # secs: the makespan in seconds


def format_table(results: list[dict], metrics=None) -> str:
    """The paper's layout: one block per (size, agents), rows = planners, each metric over the
    densities of that block; by default TABLE_METRICS, then the physical safety metrics
    (sim.metrics.SAFETY_FIELDS) where the results have them."""
    if metrics is None:
        have = {m for res in results for c in res["cells"] for m in SAFETY_FIELDS if m in c}
        metrics = TABLE_METRICS + tuple(m for m in SAFETY_FIELDS if m in have)
    blocks: dict[tuple, dict[str, dict[float, dict]]] = {}
    for res in results:
        for c in res["cells"]:
            blocks.setdefault((c.get("map", ""), c["size"], c["agents"]), {}).setdefault(res["planner"], {})[c["density"]] = c
    lines = []
    for (name, size, agents), rows in sorted(blocks.items()):
        dens = sorted({d for r in rows.values() for d in r})
        dtxt = ", ".join(f"{d:g}" for d in dens)
        lines.append(f"{name}, {agents} agents (density {dtxt})" if name else
                     f"{size}x{size}, {agents} agents (densities {dtxt})")
        width = 7 * len(dens)
        head = f"{'planner':<16}" + "".join(f"|{m:^{width}}" for m in metrics)
        lines += [head, "-" * len(head)]
        for name, cells in rows.items():
            row = f"{name:<16}"
            for m in metrics:
                row += "|" + "".join(f"{_fmt(cells[d][m]) if m in cells.get(d, {}) else '-':>7}" for d in dens)
            lines.append(row)
        lines.append("")
    return "\n".join(lines)


def _fmt(v: float) -> str:
    return f"{v:.0f}" if abs(v) >= 100 else f"{v:.2f}" if abs(v) < 10 else f"{v:.1f}"
