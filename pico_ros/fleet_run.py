"""`pico run --async`: a fleet that moves on its own clocks, no one stepping it.

    pico run --async [--bridges fake|external] [--map M --scen S --agents N] [--procs 2] [--agvs-per-proc 1]
             [--async-move-s 1 --async-jitter 0.2 --async-stall-prob 0.02 --async-stall-max 5]
             [--async-beat-s 0.25 --async-patience-s 1] [--loss P] [--max-steps 256] [--json F]

Processes, each with the run's ROS domain and fleet key (pico_ros.jobs.Children), the agents and
the monitor first, the bridges once those have their DDS participants (ready files):

  * the monitor (pico_ros.monitor_node): /map, the goals once everyone is up, the metrics;
  * with `--bridges fake` one `pico-fake-agv` per AGV (`--agvs-per-proc K`: K per process, each its
    own node and robot, one DDS participant per process) (pico_ros.fake_agv_node: its own clock; a
    move takes move_s * (1 + jitter * U(-1, 1)) s, and with probability stall_prob it stops once on
    the way for U(0, 1] * stall_max move durations); with `--bridges external` none (the user's
    bridges, one per AGV of the scen, are running);
  * the agents (pico_ros.async_agent_node), split over --procs processes, the holding rule with
    min_move_s = move_s * (1 - jitter) (the fake AGVs' shortest move) and --loss (each report
    dropped for each receiving agent with probability P).

With `--lifelong` (`--lorr INSTANCE.json`, or `--map M --scen S --agents N` with generated goals;
`--steps T` move durations; `--max-working F`, `--assigner`, `--reveal`) the monitor runs the task
system of `pico eval --async --lifelong` and publishes each agent's next errand on arrival; the
AGVs start on the instance's starts (a LoRR instance's map and starts are written to the logs as
MovingAI files for the monitor and the fake AGVs). Printed then: the table of `pico eval --lifelong`.

The run ends when the monitor has its result (success, or max_steps * move_s seconds); then
everything is stopped by pid. Printed: the table of `pico eval --async` (SR, MS, secs, TM, VC,
SW, NM), the wall time and the CPU seconds of each kind of process; the JSON has the layout of
`pico run`'s (one cell, its record with `occupancy` and `makespan_s`), plus an "async" block.
"""
from __future__ import annotations

import json
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

BRIDGES = ("fake", "external")
POLL_S = 0.2


@dataclass
class FleetJob:
    map_path: Path
    scen_path: Path
    n_agents: int
    groups: list
    model: str
    log_dir: Path
    preset: str = "fleet"
    overrides: dict = field(default_factory=dict)
    world: object = None          # sim.settings.AsyncSettings
    loss: float = 0.0
    bridges: str = "fake"
    max_steps: int = 256
    seed: int = 0
    timeout: float = 0.0
    start_timeout: float = 120.0
    pose_rate_hz: float = 10.0
    agvs_per_proc: int = 1        # fake AGVs per process (one DDS participant each process)
    lifelong: bool = False        # a task stream, max_steps move durations (the monitor's TaskBoard)
    lorr: str = ""                # its LoRR instance (else generated goals on map_path, seeded by seed)
    assigner: str = ""
    reveal: str = ""
    max_working: float = 0.0
    swap_tasks: bool = False
    redispatch: bool = False


def fake_agv_argv(job: FleetJob, ids) -> list[str]:
    """One pico-fake-agv process for the AGVs `ids` (an int: one)."""
    w = job.world
    ids = [ids] if isinstance(ids, int) else list(ids)
    one = {"id": ids[0]} if len(ids) == 1 else {"ids": "[" + ",".join(str(i) for i in ids) + "]"}
    p = {**one, "scen": job.scen_path, "move_s": float(w.move_s), "jitter_s": float(w.jitter * w.move_s),
         "stall_prob": float(w.stall_prob), "stall_max_s": float(w.stall_max * w.move_s), "seed": job.seed,
         "pose_rate_hz": float(job.pose_rate_hz)}
    return [sys.executable, "-m", "pico_ros.fake_agv_node", "--ros-args", *_params(p)]


def agents_argv(job: FleetJob, k: int, ids) -> list[str]:
    w = job.world
    p = {"ids": "[" + ",".join(str(i) for i in ids) + "]", "n_agents": job.n_agents, "model": job.model,
         "preset": job.preset, "settings": "'" + json.dumps(job.overrides, separators=(",", ":")).replace("'", "''") + "'",  # a YAML string
         "move_s": float(w.move_s), "min_move_s": float(w.min_move_s), "beat_s": float(w.beat_s),
         "patience_s": float(w.patience_s), "loss": float(job.loss), "loss_seed": job.seed, "seed": job.seed,
         "stats_file": job.log_dir / f"agents{k}.json", "ready_file": job.log_dir / f"agents{k}.ready"}
    return [sys.executable, "-m", "pico_ros.async_agent_node", "--ros-args", *_params(p)]


def monitor_argv(job: FleetJob) -> list[str]:
    p = {"map": job.map_path, "scen": job.scen_path, "agents": job.n_agents, "move_s": float(job.world.move_s),
         "max_steps": job.max_steps, "results": job.log_dir / "monitor.json", "start_timeout_s": float(job.start_timeout),
         "seed": job.seed, "ready_file": job.log_dir / "monitor.ready"}
    if job.lifelong:
        p.update(lifelong=True, lorr=job.lorr, assigner=job.assigner, reveal=job.reveal,
                 max_working=float(job.max_working), swap_tasks=job.swap_tasks, redispatch=job.redispatch)
    return [sys.executable, "-m", "pico_ros.monitor_node", "--ros-args", *_params(p)]


def _params(p: dict) -> list[str]:
    out = []
    for k, v in p.items():
        v = ("true" if v else "false") if isinstance(v, bool) else str(v) or "''"  # (YAML: '' is the empty string)
        out += ["-p", f"{k}:={v}"]
    return out


@dataclass
class FleetResult:
    monitor: dict | None
    stats: list
    wall_s: float
    cpu_s: dict          # process kind -> CPU seconds (user + system)
    rss_mb: dict         # process kind -> the sum of its processes' peak RSS (MiB)
    crashed: list
    signal: int | None
    timed_out: bool


def run_fleet(job: FleetJob, env: dict, say=print) -> FleetResult:
    """Start the monitor, the bridges and the agents; wait for the monitor's result (or a signal,
    or the timeout); stop everything by pid, the agents first (they write their stats)."""
    from pico_msgs_py.auth import KEY_ENV, new_key_file
    from pico_ros.jobs import Children, Sampler

    job.log_dir.mkdir(parents=True, exist_ok=True)
    env = {**env, KEY_ENV: str(new_key_file(job.log_dir / "fleet.key"))}
    kids, sampler = Children(env, job.log_dir), Sampler()
    stop = {"sig": None}
    old = {s: signal.signal(s, lambda signum, frame: stop.update(sig=signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    t0, crashed, timed_out = time.perf_counter(), [], False
    try:
        # The agents and the monitor first, the bridges once their DDS participants exist: on
        # loopback discovery a participant probes the ports of the first participant ids only, so
        # the many bridges must not take the low ids from the few processes everyone talks to.
        for k, ids in enumerate(job.groups):
            kids.start(f"agents{k}", agents_argv(job, k, ids))
        mon = kids.start("monitor", monitor_argv(job))
        ready = [job.log_dir / f"agents{k}.ready" for k in range(len(job.groups))] + [job.log_dir / "monitor.ready"]
        end = time.monotonic() + job.start_timeout
        while not all(f.exists() for f in ready) and time.monotonic() < end and stop["sig"] is None \
                and all(p.poll() is None for p in kids.procs.values()):
            time.sleep(0.05)
        if job.bridges == "fake":
            for k in range(0, job.n_agents, job.agvs_per_proc):
                kids.start(f"agv{k}", fake_agv_argv(job, range(k, min(k + job.agvs_per_proc, job.n_agents))))
        while mon.poll() is None and stop["sig"] is None:
            if job.timeout and time.perf_counter() - t0 > job.timeout:
                say(f"pico run: timeout of {job.timeout} s reached, stopping")
                timed_out = True
                break
            dead = [n for n, p in kids.procs.items() if n != "monitor" and p.poll() is not None]
            if dead:
                for n in dead:
                    say(f"pico run: {n} exited ({kids.procs[n].returncode}):\n{kids.log_tail(n)}")
                    crashed.append(f"{n} (exit {kids.procs[n].returncode})")
                break
            sampler(kids)
            time.sleep(POLL_S)
        sampler(kids)
    finally:
        agents = [n for n in kids.procs if n.startswith("agents")]
        kids.stop(agents)
        kids.stop([n for n in kids.procs if n.startswith("agv")])
        kids.stop(["monitor"])
        for s, h in old.items():
            signal.signal(s, h)
    wall = time.perf_counter() - t0
    if mon.returncode not in (0, 130, -signal.SIGINT):
        crashed.append(f"the monitor (exit {mon.returncode})")
    cpu, rss = {}, {}
    for name, s in sampler.cpu.items():
        kind = "agents" if name.startswith("agents") else "bridges" if name.startswith("agv") else name
        cpu[kind] = round(cpu.get(kind, 0.0) + s, 2)
        rss[kind] = rss.get(kind, 0) + sampler.rss.get(name, 0) // 2**20
    path = job.log_dir / "monitor.json"
    monitor = json.loads(path.read_text()) if path.exists() else None
    stats = [json.loads(f.read_text()) for f in (job.log_dir / f"agents{k}.json" for k in range(len(job.groups)))
             if f.exists()]
    return FleetResult(monitor, stats, wall, cpu, rss, crashed, stop["sig"], timed_out)


def prepare(args) -> tuple:
    """(instance, FleetJob) from `pico run --async`'s arguments; InputError on bad input."""
    from models.async_agents import PUSH_NEEDS_A_TICK
    from pico_ros.jobs import _default_paths, check_model, default_model, split_ids
    from sim import settings
    from sim.errors import InputError
    from sim.movingai import load_instance

    bad = [f for f, on in (("--delay-prob", args.delay_prob > 0), ("--bag", args.bag),
                           ("--swap-tasks and --redispatch without --lifelong",
                            (args.swap_tasks or args.redispatch) and not args.lifelong),
                           ("--safe", args.safe is not None), ("--episodes", args.episodes != 1),
                           ("--async-loss (use --loss)", hasattr(args, "async_loss")),
                           ("--async-latency-s (the transport's own)", hasattr(args, "async_latency_s"))) if on]
    if bad:
        raise InputError(f"pico run --async runs one episode with the holding rule; leave out {', '.join(bad)}")
    log_dir = Path(args.logs) if args.logs else Path(tempfile.mkdtemp(prefix="pico-fleet-"))
    bridges = args.bridges or "fake"
    if bridges not in BRIDGES:
        raise InputError(f"--bridges must be one of {BRIDGES}")
    if not 0.0 <= args.loss <= 1.0:
        raise InputError(f"--loss must be in [0, 1], got {args.loss}")
    per_proc = 1 if args.agvs_per_proc is None else args.agvs_per_proc
    if per_proc < 1 or (bridges == "external" and per_proc != 1):
        raise InputError(f"--agvs-per-proc must be >= 1 and goes with --bridges fake, got {per_proc}")
    if args.lifelong:
        map_path, scen_path, inst = lifelong_files(args, log_dir)
    else:
        if args.lorr or args.max_working:
            raise InputError("--lorr and --max-working are for lifelong runs (--lifelong)")
        map_path, scen_path = _default_paths(args)
        for p in (map_path, scen_path):
            if not p.is_file():
                raise InputError(f"{p} not found")
        inst = load_instance(map_path, scen_path, args.agents or None)
    try:
        chosen, preset, overrides = settings.from_args(args)
        world = settings.async_from_args(args)
        groups = split_ids(inst.n_agents, args.procs, args.agents_per_proc)
    except ValueError as e:
        raise InputError(str(e)) from None
    if chosen.shield:
        raise InputError("the collision shield needs a global tick; pico run --async runs without one")
    if chosen.push:
        raise InputError(PUSH_NEEDS_A_TICK)
    model = args.model or default_model()
    check_model(model)
    job = FleetJob(map_path, scen_path, inst.n_agents, groups, model, log_dir, preset, dict(overrides), world,
                   float(args.loss), bridges, args.steps if args.lifelong else args.max_steps, args.seed, args.timeout,
                   agvs_per_proc=per_proc, lifelong=bool(args.lifelong), lorr=args.lorr or "",
                   assigner=args.assigner or "", reveal=args.reveal or "", max_working=float(args.max_working),
                   swap_tasks=bool(args.swap_tasks), redispatch=bool(args.redispatch))
    return inst, job


def lifelong_files(args, log_dir: Path) -> tuple:
    """(map path, scen path, Instance of the starts) of `pico run --async --lifelong`: the
    arguments' map and scen, or a LoRR instance's map and starts written to log_dir as MovingAI
    files (what the monitor and the fake AGVs read)."""
    from pico_ros.jobs import lifelong_instance
    from sim.movingai import save_instance

    map_path, scen_path, inst = lifelong_instance(args)
    if args.lorr:
        log_dir.mkdir(parents=True, exist_ok=True)
        map_path, scen_path = save_instance(inst, log_dir, "lifelong")
    return map_path, scen_path, inst


def run(args) -> int:
    """`pico run --async ...` (pico_ros.commands.run dispatches here)."""
    import dataclasses

    from pico_ros.jobs import results_json
    from pico_ros.env import child_env
    from sim import settings
    from sim.evaluate import ASYNC_METRICS, format_table

    inst, job = prepare(args)
    env = child_env()
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, flush=True))
    w = job.world
    print(f"pico run --async: {settings.describe(job.preset, job.overrides)}", flush=True)
    say(f"pico run --async: {inst.n_agents} agents in {len(job.groups)} process(es), "
        + (f"{inst.n_agents} simulated AGVs in {-(-inst.n_agents // job.agvs_per_proc)} pico-fake-agv process(es) "
           f"(move {w.move_s:g} s, jitter {w.jitter:g}, stalls "
           f"{w.stall_prob:g} up to {w.stall_max} moves)" if job.bridges == "fake" else "external bridges")
        + f", loss {job.loss:g}, on {job.map_path.name}, ROS_DOMAIN_ID={env.get('ROS_DOMAIN_ID', 'default')}, "
          f"logs in {job.log_dir}")
    r = run_fleet(job, env, say)
    if not r.monitor or not r.monitor["episodes"]:
        print(f"pico run --async: no episode measured ({'; '.join(r.crashed) or 'see the monitor log'})",
              file=sys.stderr)
        return 130 if r.signal is not None else 1
    res = {**results_json(r.monitor, inst, job.map_path, r.stats, r.wall_s), "preset": job.preset,
           "overrides": job.overrides}
    cell = res["cells"][0]
    if job.lifelong:
        cell.update(instance=job.lorr or str(job.scen_path), max_working=job.max_working, swap_tasks=job.swap_tasks,
                    redispatch=job.redispatch,
                    cpu_s=round(sum(r.cpu_s.values()), 2))  # (every process of the fleet)
    else:
        cell["secs"] = cell["records"][0]["makespan_s"] if cell["incomplete"] == 0 else float("nan")
    counts: dict = {}
    for s in r.stats:
        for a in s.get("agents", {}).values():
            for k, v in a.items():
                if isinstance(v, int) and not isinstance(v, bool):
                    counts[k] = counts.get(k, 0) + v
    world = {k: v for k, v in dataclasses.asdict(w).items() if k not in ("loss", "latency_s")}  # (the transport's own)
    res["async"] = {**world, "min_move_s": w.min_move_s, "loss": job.loss, "bridges": job.bridges, "procs": len(job.groups),
                    "counts": dict(sorted(counts.items())), "cpu_s": r.cpu_s, "rss_mb": r.rss_mb}
    if job.lifelong:
        from sim.lifelong import format_lifelong_table

        print(format_lifelong_table([res]))
    else:
        print(format_table([res], ASYNC_METRICS))
    cores = sum(r.cpu_s.values()) / r.wall_s if r.wall_s else 0.0
    print(f"fleet: wall {r.wall_s:.1f} s; CPU s " + ", ".join(f"{k} {v:.1f}" for k, v in sorted(r.cpu_s.items()))
          + f" ({cores:.2f} cores on average); peak RSS MiB " + ", ".join(f"{k} {v}" for k, v in sorted(r.rss_mb.items()))
          + f"; moves {counts.get('moves', 0)}, withdrawn claims "
          f"{counts.get('withdrawn', 0)}, lost reports {counts.get('lost', 0)}, resent commands "
          f"{counts.get('cmd_resent', 0)}")
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(res, indent=1))
        print(f"results written to {out}")
    why = list(r.crashed) + (["the --timeout stopped it"] if r.timed_out else []) + (
        ["the episode did not complete"] if cell["incomplete"] else [])
    if why:
        print(f"pico run --async: {'; '.join(why)}", file=sys.stderr)
        return 130 if r.signal is not None else 1
    return 130 if r.signal is not None else 0
