"""ROS runtime speed: 64 agents on 20x20, one agent process vs 8 processes x 8 agents.

`pico bench ros` runs the real sim node and agent processes (pico_ros.commands.run.run_job) for
one episode per layout and prints: ticks per second (sim), the sim's tick wall time, each agent's
tick latency (observation received -> command sent) and its phases (encode, beacon round(s), role
round, broadcast, decide) as p50 / p99 over all agents and ticks, CPU (core-seconds per tick and
cores busy, during the episode) and peak resident memory, for the agent processes and the sim.
Targets: >= 10 ticks/s with 64 agents in one process on 2 cores; agent tick latency p99 <= 50 ms.
The machine's load average is printed with the figures: on a shared 2-core machine other jobs
slow both the ticks and the latencies.

Reading the agent latency of the one-process layout: its 64 agents share one Python thread, and
every agent's beacon round waits for the beacons of the agents in its view, so the whole process
works through the tick as one burst: each agent's latency (its observation's receipt to its
command) is close to the burst's length, i.e. the process's CPU per tick divided by the share
of a core it gets, not its own few hundred microseconds of work. The per-phase columns show
where the burst goes (encode includes waiting for the rest of the observations and the batched
forward pass).
"""
from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from models.cpu import cpu_model, freeze_start_up
from pico_ros.jobs import Sampler  # noqa: F401  (it samples the children's CPU)

PHASES = ("tick", "state", "encode", "beacon", "role", "cast", "decide")
DEFAULT_MAP = "20x20/64agents_density0.1/id00.map"
TARGET_TICKS_PER_S, TARGET_P99_MS = 10.0, 50.0


def add_arguments(p):
    from sim import settings

    p.add_argument("--map", default=None, help=f"MovingAI map (default: pico-saved {DEFAULT_MAP})")
    p.add_argument("--agents", type=int, default=64)
    p.add_argument("--steps", type=int, default=100, help="ticks per layout (one episode)")
    p.add_argument("--layouts", default="1x64,8x8", help="PROCSxAGENTS, comma-separated")
    p.add_argument("--model", default=None, help="model file (default: the shipped one, else a random-init "
                                                 "model of the default size)")
    p.add_argument("--json", default=None, help="write the figures here")
    # the agents' settings; default paper, the figures' baseline (--preset fleet: one claims round more per tick)
    settings.add_arguments(p, default_preset="paper")
    p.add_argument("--protocol", action="store_true",
                   help="only the agents' protocol and model, in-process, without DDS: CPU ms per tick of "
                        "one process hosting all agents (the sim's sealed ticks parsed and verified, states, "
                        "perception, encode, CBRP, peer messages built and delivered locally, commands "
                        "sealed, act; publishing is a no-op)")
    p.add_argument("--profile", type=int, default=0, metavar="N",
                   help="print the N top functions (own time, then cumulative) of a cProfile of the timed ticks "
                        "(--protocol), or of the one-agent-process layout's agent process and sim node "
                        "(the whole run)")
    p.add_argument("--against", default=None, metavar="FILE",
                   help="with --protocol: time this checkout's pico_ros/agent_protocol.py and FILE (another "
                        "version of it, e.g. from `git show REV:pico_ros/agent_protocol.py`) in turns, tick by "
                        "tick in one process, so that a machine whose speed drifts slows both alike")
    p.add_argument("--sim-obs", action="store_true",
                   help="with --protocol: the agents get the sim's observations (the debug topic) instead of "
                        "perceiving from the states (the default)")


def _model(path: str | None, tmp: Path) -> tuple[str, str]:
    from pico_ros.commands.run import default_model

    if path:
        return path, path
    if Path(default_model()).is_file():
        return default_model(), "models/pico_default.pt"
    import torch

    from models.config import NetConfig
    from models.export import export
    from models.network import PicoNet

    torch.manual_seed(0)
    out = tmp / "random_default_size.pt"
    export(PicoNet(NetConfig()).eval(), out, {"data": "none (random init, for timing)"})
    return str(out), "random-init NetConfig() (no shipped model yet)"


def _clock_watch():
    """An rclpy node in the run's domain that notes the first and last /clock tick."""
    from rclpy.experimental.events_executor import EventsExecutor
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock

    from pico_msgs_py import topics
    from pico_ros.env import init_ros

    init_ros()  # the run's domain (set by run_benchmark), localhost discovery
    node = Node("pico_bench_clock")
    seen = {"first": None, "last": None, "n": 0}

    def cb(msg):
        now = time.monotonic()
        seen["first"] = seen["first"] or now
        seen["last"], seen["n"] = now, seen["n"] + 1

    node.create_subscription(Clock, topics.CLOCK, cb, topics.CLOCK_QOS)
    ex = EventsExecutor()
    ex.add_node(node)
    return node, ex, seen


def run_layout(procs: int, per_proc: int, map_path: Path, n_agents: int, steps: int, model: str, tmp: Path,
               watch, chosen=None, preset: str = "paper", profile_dir: Path | None = None) -> dict:
    """One layout's run; chosen: the agents' sim.settings.Settings (None: the preset's);
    profile_dir: the agent processes run under cProfile, their stats written there."""
    from pico_ros.commands.run import Job, run_job, split_ids
    from pico_ros.env import child_env
    from sim import settings

    node, ex, seen = watch
    seen.update(first=None, last=None, n=0)
    groups = split_ids(n_agents, procs, per_proc)
    job = Job(map_path, map_path.with_suffix(".scen"), n_agents, groups, model,
              tmp / f"{procs}x{per_proc}", max_steps=steps, cmd_deadline=5.0, phase_deadline=2.0,
              timeout=600.0, preset=preset, settings=chosen or settings.preset(preset))
    sampler = Sampler()

    def on_poll(kids):
        ex.spin_once(timeout_sec=0.0)
        if seen["first"] is None or seen["n"] < steps:
            sampler(kids)  # the last sample falls at the end of the episode
        if seen["first"] is not None and not sampler.started:
            sampler.mark()

    env = child_env()
    if profile_dir:
        from pico_ros.env import PROFILE_ENV

        env[PROFILE_ENV] = str(profile_dir)
    res = run_job(job, env, say=lambda *a: None, on_poll=on_poll)
    if res.sim_out is None or not res.sim_out["episodes"]:
        raise RuntimeError(f"layout {procs}x{per_proc}: the run produced no episode (logs in {job.log_dir})")
    rec = res.sim_out["episodes"][0]
    lat = {k: [] for k in PHASES}
    fallbacks = 0
    for st in res.stats:
        for per_agent in st["latency_s"].values():
            for k in PHASES:
                lat[k] += per_agent.get(k, [])
        for rep in st["agents"].values():
            fallbacks += sum(v for k, v in rep.items() if k.startswith("timeout"))
    ticks = rec["steps"]
    agents = [f"agents{k}" for k in range(len(groups))]
    ep_wall = rec["ros"]["wall_s"]
    cpu_agents, cpu_sim = sampler.episode_cpu(agents), sampler.episode_cpu(["sim"])
    q = lambda xs, p: round(float(np.percentile(xs, p)) * 1000, 2) if xs else None  # noqa: E731
    return {
        "layout": f"{len(groups)} proc x {max(len(g) for g in groups)} agents", "procs": len(groups),
        "agents": n_agents, "ticks": ticks, "episode_wall_s": ep_wall,
        "ticks_per_s": round(ticks / ep_wall, 2) if ep_wall else None,
        "sim_tick_ms": {"p50": rec["ros"]["tick_p50_ms"], "p99": rec["ros"]["tick_p99_ms"]},
        "agent_ms": {k: {"p50": q(v, 50), "p99": q(v, 99)} for k, v in lat.items()},
        "cpu_s_per_tick": {"agents": round(cpu_agents / ticks, 4), "sim": round(cpu_sim / ticks, 4)},
        "cores_busy": {"agents": round(cpu_agents / ep_wall, 2), "sim": round(cpu_sim / ep_wall, 2)},
        "rss_mb": {"agents": round(sum(sampler.rss.get(a, 0) for a in agents) / 2**20, 1),
                   "sim": round(sampler.rss.get("sim", 0) / 2**20, 1)},
        "missing_commands": rec["ros"]["missing_commands"], "agent_fallbacks": fallbacks,
    }


def format_rows(rows: list[dict]) -> str:
    head = (f"{'layout':<22}{'ticks/s':>8}{'sim tick p50/p99':>18}{'agent tick p50/p99':>20}"
            + "".join(f"{k + ' p50/p99':>18}" for k in PHASES[1:])
            + f"{'CPU s/tick ag/sim':>19}{'cores ag/sim':>14}{'RSS MB ag/sim':>16}")
    lines = [head, "-" * len(head)]
    for r in rows:
        a = r["agent_ms"]
        pair = lambda d: f"{d['p50']}/{d['p99']}"  # noqa: E731
        lines.append(f"{r['layout']:<22}{r['ticks_per_s']:>8}{pair(r['sim_tick_ms']):>18}{pair(a['tick']):>20}"
                     + "".join(f"{pair(a[k]):>18}" for k in PHASES[1:])
                     + f"{r['cpu_s_per_tick']['agents']:>10}/{r['cpu_s_per_tick']['sim']:<8}"
                     + f"{r['cores_busy']['agents']:>8}/{r['cores_busy']['sim']:<5}"
                     + f"{r['rss_mb']['agents']:>10}/{r['rss_mb']['sim']:<6}")
    return "\n".join(lines)


def _protocol_setup(map_path: Path, n_agents: int, model: str, chosen):
    """(instance, the model batched as the agent host runs it, the agents' AgentConfig)."""
    import dataclasses

    import torch

    from models.export import load_model
    from pico_ros.batching import BatchingModule, warm_up
    from pico_ros.params import AgentConfig
    from sim.movingai import load_instance
    from sim.settings import Settings

    torch.set_num_threads(1)  # as the agent host
    inst = load_instance(map_path, map_path.with_suffix(".scen"), n_agents)
    loaded = load_model(model)
    warm_up(loaded, 11)
    m = dataclasses.replace(loaded, module=BatchingModule(loaded.module))
    return inst, m, AgentConfig(n_agents=inst.n_agents, settings=chosen or Settings())


def _protocol_bus(agent_protocol, inst, m, cfg, key, publish):
    """One process's PeerBus hosting every agent of `inst` (agent_protocol: the module whose
    PeerBus and AgentCore run), its peer messages delivered locally as in a one-process run."""
    import dataclasses

    from models.policy import AgentPolicy

    bus = agent_protocol.PeerBus(cfg, m.message_size, publish, m.module, key)
    bus.local_only = lambda agent_id, kind: True  # (PeerRouter asks DDS; here no one else listens)
    bus.add_map(0, np.asarray(inst.grid, dtype=bool))  # /map of the episode (perception, goal_bias)
    for i in range(inst.n_agents):
        c = dataclasses.replace(cfg, id=i)
        bus.agents[i] = agent_protocol.AgentCore(c, AgentPolicy(m, i, c.policy_config()), bus)
        bus.agents[i].on_goal(*inst.goals[i])
    freeze_start_up()  # as the agent host does before it spins
    return bus


def _sealed_ticks(signer, env, t: int, topics: list) -> list:
    """The sim's sealed TickPose bytes of tick t for every agent of `env` (the sim's work, not timed)."""
    from pico_msgs_py import TickPose

    return [signer.seal_bytes(TickPose(i, 0, t, r, c).to_bytes(), topics[i])
            for i, (r, c) in enumerate(env.pos[0].tolist())]


def _step_env(bus, env, digest) -> None:
    """The agents' actions of the tick into the digest, and the episode stepped with them."""
    acts = [bus.agents[i].last_action for i in range(len(bus.agents))]
    digest.update(repr(acts).encode())
    env.step(np.array([acts]))


def protocol_ab(map_path: Path, n_agents: int, steps: int, model: str, against: Path, chosen=None) -> dict:
    """protocol_cpu's measurement (perception, sealed ticks) of two agent protocols in one
    process, tick by tick in turn (which goes first alternates): this checkout's
    pico_ros/agent_protocol.py and the file `against` (e.g. `git show REV:pico_ros/agent_protocol.py`).
    Each drives its own copy of the episode. On a machine whose speed drifts, separate runs do not
    compare; turns within one process do. Returns each side's CPU per tick, the median of the
    per-tick ratios (this / against) and each side's actions sha256 (equal when only speed changed)."""
    import hashlib
    import importlib.util
    import secrets
    import sys

    from pico_msgs_py import auth, names
    from pico_ros import agent_protocol
    from sim.env import BatchEnv

    spec = importlib.util.spec_from_file_location("pico_ros._agent_protocol_against", against)
    other = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = other  # (its dataclasses look their module up)
    spec.loader.exec_module(other)
    inst, m, cfg = _protocol_setup(map_path, n_agents, model, chosen)
    topics = [names.tick_topic(i) for i in range(inst.n_agents)]
    sides = []
    for mod in (agent_protocol, other):
        key = secrets.token_bytes(32)
        sides.append({"bus": _protocol_bus(mod, inst, m, cfg, key, lambda *a: None), "sim": auth.Signer(key, auth.SIM),
                      "env": BatchEnv([inst], max_steps=steps + 1), "cpu": [], "digest": hashlib.sha256()})
    for t in range(steps):
        for side in (sides if t % 2 == 0 else sides[::-1]):
            bus, env = side["bus"], side["env"]
            raw = _sealed_ticks(side["sim"], env, t, topics)
            t0 = time.process_time()
            for i in range(inst.n_agents):
                bus.receive_tick(bus.agents[i], raw[i], topics[i])
            side["cpu"].append(time.process_time() - t0)
            _step_env(bus, env, side["digest"])
    this, that = (np.array(side["cpu"][1:]) * 1000 for side in sides)  # (the first tick resets every memory)
    return {"agents": inst.n_agents, "ticks": len(this), "against": str(against),
            "this_ms_p50": round(float(np.median(this)), 2), "against_ms_p50": round(float(np.median(that)), 2),
            "ratio_median": round(float(np.median(this / that)), 3),
            "actions_sha256": [side["digest"].hexdigest()[:16] for side in sides]}


def protocol_cpu(map_path: Path, n_agents: int, steps: int, model: str, chosen=None, sim_obs: bool = False,
                 profile: int = 0) -> dict:
    """CPU time per tick of the agent protocol of one process hosting all agents, without DDS:
    the same AgentCore / PeerBus / BatchingModule as the agent host, with a fleet key as in `pico
    run`: each tick starts from the sim's sealed TickPose bytes (PeerBus.receive_tick), the agents
    send their states and perceive (sim.observe.observe_one), their peer messages are delivered
    locally and not sealed (PeerBus.local_only: as in a one-process `pico run`, where no one outside
    hears them), their commands sealed, publishing a no-op. sim_obs:
    the agents get the sim's observations instead (the debug topic; no key, as before perception).
    The episode is the sim's, driven by the agents' commands. chosen: the agents'
    sim.settings.Settings (None: the paper's); with coordinate the claims are delivered locally too.
    profile: print the `profile` top functions (own time) of a cProfile of the timed part."""
    import hashlib
    import secrets

    from pico_msgs_py import Expect, Observation, auth, names
    from pico_msgs_py.agent import observation_bytes
    from pico_msgs_py.cdr import read_multiarray
    from pico_ros import agent_protocol
    from sim.env import BatchEnv

    inst, m, cfg = _protocol_setup(map_path, n_agents, model, chosen)
    batcher = m.module
    sent = {"n": 0}

    def publish(agent_id, kind, raw):
        sent["n"] += 1

    key = None if sim_obs else secrets.token_bytes(32)
    sim = None if key is None else auth.Signer(key, auth.SIM)
    bus = _protocol_bus(agent_protocol, inst, m, cfg, key, publish)
    env = BatchEnv([inst], max_steps=steps + 1)
    topics = [names.tick_topic(i) for i in range(inst.n_agents)]
    prof = None
    if profile:
        import cProfile

        prof = cProfile.Profile()  # (wall clock, one thread: a CPU-time timer costs 3x more per call)
    cpu = []
    digest = hashlib.sha256()  # of every tick's actions: a change of speed must not change them
    for t in range(steps):
        if sim_obs:
            obs, gv = env.observe()
            raw = [observation_bytes(i, 0, t, *env.pos[0, i].tolist(), obs.shape[-1],
                                     np.concatenate([gv[0, i], obs[0, i].ravel()])) for i in range(inst.n_agents)]
        else:
            raw = _sealed_ticks(sim, env, t, topics)
        if prof is not None and t > 0:
            prof.enable()
        t0 = time.process_time()
        for i in range(inst.n_agents):
            if sim_obs:
                o = Observation.from_msg(read_multiarray(raw[i]), Expect(agent=i, n_agents=inst.n_agents))
                bus.observation(bus.agents[i], o)
            else:
                bus.receive_tick(bus.agents[i], raw[i], topics[i])
        cpu.append(time.process_time() - t0)
        if prof is not None:
            prof.disable()
        _step_env(bus, env, digest)
    if prof is not None:
        import pstats

        st = pstats.Stats(prof)
        st.sort_stats("tottime").print_stats(profile)
        st.sort_stats("cumulative").print_stats(profile)
    xs = np.array(cpu[1:]) * 1000  # the first tick resets every agent's memory (encoded one by one)
    fallbacks = sum(v for a in bus.agents.values() for k, v in a.counters.items() if k.startswith("timeout"))
    return {"agents": inst.n_agents, "ticks": len(xs), "perception": not sim_obs, "cpu_ms_per_tick": {
        "p50": round(float(np.median(xs)), 2), "mean": round(float(xs.mean()), 2),
        "p99": round(float(np.percentile(xs, 99)), 2)},
        "messages_per_tick": round(sum(bus.counts.sent.values()) / steps, 1),  # (delivered locally or published)
        "published_per_tick": round(sent["n"] / steps, 1),
        "fallbacks": fallbacks, "dropped": dict(bus.dropped), "actions_sha256": digest.hexdigest()[:16]}


def run_benchmark(args) -> int:
    from pico_ros.env import apply_ros_env
    from sim import settings
    from sim.paths import benchmarks_dir

    try:
        chosen, preset, overrides = settings.from_args(args)
    except ValueError as e:
        raise SystemExit(f"pico bench ros: {e}") from None
    print(f"pico bench ros: {settings.describe(preset, overrides)}")
    if args.protocol:
        map_path = Path(args.map) if args.map else benchmarks_dir() / DEFAULT_MAP
        tmp = Path(tempfile.mkdtemp(prefix="pico-bench-ros-"))
        model, model_name = _model(args.model, tmp)
        if args.against:
            r = protocol_ab(map_path, args.agents, args.steps, model, Path(args.against), chosen)
            print(f"pico bench ros --protocol --against {args.against}: {r['agents']} agents in one process on "
                  f"{map_path.name}, model {model_name}, {r['ticks']} ticks each, in turns, CPU {cpu_model()}\n"
                  f"  protocol CPU per tick p50: this checkout {r['this_ms_p50']} ms, against {r['against_ms_p50']} ms; "
                  f"per-tick ratio (this / against) median {r['ratio_median']}; actions sha256 "
                  f"{' / '.join(r['actions_sha256'])}"
                  + ("" if len(set(r["actions_sha256"])) == 1 else " (the two protocols act differently)"))
            if args.json:
                Path(args.json).write_text(json.dumps({**r, **settings.record(preset, overrides)}, indent=1))
            return 0
        r = protocol_cpu(map_path, args.agents, args.steps, model, chosen, args.sim_obs, args.profile)
        c = r["cpu_ms_per_tick"]
        print(f"pico bench ros --protocol: {r['agents']} agents in one process on {map_path.name}, model "
              f"{model_name}, {r['ticks']} ticks, " + ("the sim's observations" if args.sim_obs else "perception, sealed")
              + f", CPU {cpu_model()}, load average {os.getloadavg()[0]:.2f}\n"
              f"  protocol CPU per tick: p50 {c['p50']} ms, mean {c['mean']} ms, p99 {c['p99']} ms; "
              f"{r['messages_per_tick']} messages sent per tick, {r['published_per_tick']} of them published "
              f"(publishing not timed); fallbacks {r['fallbacks']}, "
              f"dropped {r['dropped'] or 0}; actions sha256 {r['actions_sha256']}")
        if args.json:
            Path(args.json).write_text(json.dumps({**r, **settings.record(preset, overrides)}, indent=1))
        return 0
    apply_ros_env()  # the children inherit this domain, and the clock watcher is in it too
    map_path = Path(args.map) if args.map else benchmarks_dir() / DEFAULT_MAP
    layouts = []
    for item in args.layouts.split(","):
        p, _, a = item.strip().partition("x")
        if not (p.isdigit() and a.isdigit()) or int(p) * int(a) < args.agents:
            raise SystemExit(f"pico bench ros: layout {item!r} must be PROCSxAGENTS covering {args.agents} agents")
        layouts.append((int(p), int(a)))
    tmp = Path(tempfile.mkdtemp(prefix="pico-bench-ros-"))
    model, model_name = _model(args.model, tmp)
    load0 = os.getloadavg()[0]
    print(f"pico bench ros: {args.agents} agents on {map_path.name}, {args.steps} ticks per layout, model "
          f"{model_name}, CPU {cpu_model()}, load average {load0:.2f}"
          + (", local coordination on (claims round)" if chosen.coordinate else ""))
    watch = _clock_watch()
    rows = []
    try:
        for procs, per in layouts:
            prof_dir = tmp / f"profile_{procs}x{per}" if args.profile and procs == 1 else None
            rows.append(run_layout(procs, per, map_path, args.agents, args.steps, model, tmp, watch,
                                   chosen, preset, prof_dir))
            print(f"  {rows[-1]['layout']}: {rows[-1]['ticks_per_s']} ticks/s", flush=True)
    finally:
        import rclpy

        node, ex, _ = watch
        ex.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown()
    print(format_rows(rows))
    profiles = sorted(tmp.glob("profile_*/*.prof")) if args.profile else []
    for f in sorted(profiles, key=lambda f: not f.name.startswith("agent_host")):  # the agents', then the sim's
        import pstats

        who = "the agent process" if f.name.startswith("agent_host") else "the sim node"
        print(f"cProfile of {who} ({f}):")
        st = pstats.Stats(str(f))
        st.sort_stats("tottime").print_stats(args.profile)
        st.sort_stats("cumulative").print_stats(args.profile)
    one = next((r for r in rows if r["procs"] == 1), None)
    if one:
        print(f"targets (1 process, {args.agents} agents): ticks/s {one['ticks_per_s']} (>= {TARGET_TICKS_PER_S}), "
              f"agent tick p99 {one['agent_ms']['tick']['p99']} ms (<= {TARGET_P99_MS}); "
              f"load average now {os.getloadavg()[0]:.2f}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"model": model_name, "map": str(map_path), "cpus": os.cpu_count(),
                                               "cpu_model": cpu_model(),
                                               "load_average": load0, **settings.record(preset, overrides),
                                               "layouts": rows}, indent=1))
        print(f"figures written to {args.json}")
    return 0
