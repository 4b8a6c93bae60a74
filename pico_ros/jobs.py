"""What the launchers share (`pico run`, `pico run --async`, `pico bench ros`): the child processes
stopped by pid, their CPU and memory sampled, the default instance, the model check, the results
JSON in `pico eval`'s layout. Light to import (no rclpy, no torch at import time)."""
from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

DEFAULT_CELL = "20x20/16agents_density0.1"
DEFAULT_INSTANCE = "id00"
GRACE_S = 10.0


def split_ids(n: int, procs: int, per_proc: int = 0) -> list[list[int]]:
    """Agent ids 0..n-1 in contiguous groups: `per_proc` each, else `procs` groups as even as possible."""
    if n < 1:
        raise ValueError(f"need at least one agent, got {n}")
    if per_proc < 0 or procs < 0:
        raise ValueError("--procs and --agents-per-proc must be >= 0")
    if per_proc:
        return [list(range(k, min(k + per_proc, n))) for k in range(0, n, per_proc)]
    procs = max(1, min(procs or 1, n))
    bounds = [round(k * n / procs) for k in range(procs + 1)]
    return [list(range(a, b)) for a, b in zip(bounds, bounds[1:])]


def _default_paths(args):
    from sim.paths import benchmarks_dir

    if args.map is None:
        m = benchmarks_dir() / DEFAULT_CELL / f"{DEFAULT_INSTANCE}.map"
        return m, m.with_suffix(".scen")
    m = Path(args.map)
    return m, Path(args.scen) if args.scen else m.with_suffix(".scen")


class Children:
    """The run's child processes; stop() ends them by pid (SIGINT, wait, SIGKILL)."""

    def __init__(self, env: dict, log_dir: Path):
        self.env, self.log_dir = env, log_dir
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        log = open(self.log_dir / f"{name}.log", "wb")
        p = subprocess.Popen(argv, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, start_new_session=True)
        log.close()
        self.procs[name] = p
        return p

    def stop(self, names=None, grace_s: float = GRACE_S) -> None:
        procs = [self.procs[n] for n in (names or list(self.procs))]
        for p in procs:
            if p.poll() is None:
                try:
                    os.kill(p.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        end = time.monotonic() + grace_s
        for p in procs:
            try:
                p.wait(max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.kill(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait()

    def log_tail(self, name: str, lines: int = 15) -> str:
        path = self.log_dir / f"{name}.log"
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:]) if path.exists() else ""


def results_json(sim_out: dict, inst, map_path: Path, agent_stats: list[dict], wall_s: float) -> dict:
    """`pico eval`'s layout: planner, rules, max_steps, seed, wall_s, cells[{size, agents, density,
    episodes, metrics..., records}], plus the ROS counters."""
    from sim.evaluate import cell_of
    from sim.metrics import aggregate

    cfg, records = sim_out["config"], sim_out["episodes"]
    complete = [r for r in records if r.get("complete", True)]
    cell = cell_of(inst, map_path)
    if cfg.get("lifelong"):
        # the cell of `pico eval --lifelong` (sim.lifelong.run_lifelong_cells): the run's lifelong metrics
        rec = records[-1]
        h, w = inst.grid.shape
        cells = [{"size": max(h, w), "agents": inst.n_agents, "density": round(float(inst.grid.mean()), 2),
                  "episodes": 1, "height": h, "width": w, "incomplete": len(records) - len(complete),
                  "wall_s": rec["ros"]["wall_s"], **{k: v for k, v in rec.items() if k not in ("paths", "ros")},
                  "records": records}]
    else:
        # the averages are over complete episodes only; "records" holds every episode
        cells = [{"size": cell.size, "agents": cell.agents, "density": cell.density, **aggregate(complete),
                  "incomplete": len(records) - len(complete), "records": records}]
    drops, agents = {}, {}
    for s in agent_stats:
        for k, v in s.get("dropped", {}).items():
            drops[k] = drops.get(k, 0) + v
        agents.update(s.get("agents", {}))
    fallbacks = {}
    for rep in agents.values():
        for k, v in rep.items():
            if (k.startswith("timeout") or k in ("own_message", "abandoned", "spoofed", "stale", "no_map")) and v:
                fallbacks[k] = fallbacks.get(k, 0) + v
    return {
        "planner": "pico-ros", "rules": cfg["rules"], "max_steps": cfg["max_steps"], "seed": cfg["seed"],
        "wall_s": round(wall_s, 2), **({"lifelong": True, "steps": cfg["max_steps"]} if cfg.get("lifelong") else {}),
        "cells": cells,
        "ros": {"agent_processes": len(agent_stats), "dropped_peer_messages": dict(sorted(drops.items())),
                "agent_fallbacks": dict(sorted(fallbacks.items())),
                "unstick_moves": sum(rep.get("unstick_moves", 0) for rep in agents.values()),
                "shield_beta": cfg.get("shield_beta") if cfg.get("shield") else None,  # None: no shield
                "claims_dropped": sum(rep.get("claims_dropped", 0) for rep in agents.values()),
                "lost_peer_messages": sum(rep.get("lost", 0) for rep in agents.values()),  # --loss
                "held_moves": sum(rep.get("held", 0) + rep.get("held_for_silent", 0) for rep in agents.values()),
                "delay_prob": cfg.get("delay_prob", 0.0), "delay_max": cfg.get("delay_max", 5),
                "agents": dict(sorted(agents.items(), key=lambda kv: int(kv[0]))),
                # every topic's received (accepted / own / dropped by reason) and sent counts, per process
                "topics": {"sim": sim_out.get("topics", {}),
                           **{s.get("node", f"agents{k}"): s.get("topics", {}) for k, s in enumerate(agent_stats)}}},
    }


def default_model() -> str:
    return str(Path(__file__).resolve().parents[1] / "models" / "pico_default.pt")


def check_model(path: str) -> None:
    """Load the model file as the agents will, before any process starts (a truncated or foreign
    file is one clear line, not agents dying at start-up)."""
    from models.export import load_model
    from sim.errors import InputError

    try:
        load_model(path)
    except FileNotFoundError:
        raise InputError(f"model {path} not found (train one, or `pico export --random-init`)") from None
    except (ValueError, RuntimeError, OSError, KeyError, EOFError) as e:
        raise InputError(f"model {path} cannot be loaded: {str(e).splitlines()[0] if str(e) else type(e).__name__}") \
            from None


class Sampler:
    """CPU times and peak RSS of the children, sampled; `mark()` notes the CPU at the episode's
    start (the first /clock tick) so start-up work is not counted."""

    def __init__(self):
        import psutil

        self.psutil = psutil
        self.procs: dict[str, object] = {}
        self.cpu: dict[str, float] = {}
        self.cpu_start: dict[str, float] = {}
        self.rss: dict[str, int] = {}
        self.started = False

    def __call__(self, kids) -> None:
        for name, p in kids.procs.items():
            if p.poll() is not None:
                continue
            try:
                proc = self.procs.setdefault(name, self.psutil.Process(p.pid))
                t = proc.cpu_times()
                self.cpu[name] = t.user + t.system
                self.rss[name] = max(self.rss.get(name, 0), proc.memory_info().rss)
            except self.psutil.Error:
                continue

    def mark(self) -> None:
        self.cpu_start = dict(self.cpu)
        self.started = True

    def episode_cpu(self, names) -> float:
        return sum(self.cpu.get(n, 0.0) - self.cpu_start.get(n, 0.0) for n in names)


def lifelong_instance(args):
    """(map path, scen path, Instance of the starts) of `pico run --lifelong` (lock-step or --async);
    InputError on bad input."""
    from sim.errors import InputError

    if bool(args.lorr) == bool(args.map):
        raise InputError("--lifelong needs either --lorr INSTANCE.json or --map M.map --scen S.scen --agents N")
    if args.episodes != 1 or args.delay_prob > 0:
        raise InputError("--lifelong runs one episode without --delay-prob")
    if args.steps < 1:
        raise InputError(f"--steps must be >= 1, got {args.steps}")
    from pico_ros.sim_node import SimConfig, lifelong_env

    if args.lorr:
        if not Path(args.lorr).is_file():
            raise InputError(f"{args.lorr} not found")
        cfg = SimConfig(lifelong=True, lorr=args.lorr, agents=args.agents, max_steps=1)
    else:
        if not (args.scen and args.agents):
            raise InputError("--lifelong --map needs --scen S.scen and --agents N")
        for p in (args.map, args.scen):
            if not Path(p).is_file():
                raise InputError(f"{p} not found")
        cfg = SimConfig(lifelong=True, map=args.map, scen=args.scen, agents=args.agents, seed=args.seed, max_steps=1)
    try:
        env = lifelong_env(cfg)  # (the parsers' errors are InputErrors)
    except InputError:
        raise
    except ValueError as e:
        raise InputError(str(e)) from None
    inst = env.instances[0]
    if args.lorr:
        return Path(args.lorr), Path(args.lorr), inst
    return Path(args.map), Path(args.scen), inst
