"""`pico run`: the main job. Starts the sim node and the agents as ROS 2 processes, runs the
episodes, prints the metrics table, writes the results JSON (the fields of `pico eval`) and an
animated GIF, and shuts everything down, Ctrl-C included.

Every child runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and one ROS_DOMAIN_ID of the run's
own (pico_ros.env; PICO_ROS_FLEET=1 keeps the ROS defaults), and gets the path of a fleet key made
fresh for the run (PICO_FLEET_KEY_FILE, pico_msgs_py.auth): its messages are sealed, and a
participant without the key can only have its messages dropped and counted. Children get their own session, so a
terminal's Ctrl-C reaches only this process, which then stops them in order by pid: SIGINT to the
sim (it writes the episodes so far), then to the agents, then SIGKILL to any still alive after
the grace period.

Results never overstate: an episode cut off (Ctrl-C, --timeout, every agent gone) is kept in the
JSON with "complete": false but left out of the table's averages (counted beside them), and the
run exits non-zero with one line saying why when a child crashed or an episode did not complete.
Input is checked before any process starts (map, scen, agent count, the model file loaded, the
sim's and agents' settings): a problem is one line (sim.errors.InputError) and exit status 2.

With `--bag DIR` a recorder node (pico_ros.recorder) starts first and stops last: it subscribes
to every topic of the run, the sim waits for it before tick 0, and DIR becomes a rosbag2 bag in
MCAP of the whole run (`pico replay --bag DIR` prints the run's table from it).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from pico_ros.jobs import (DEFAULT_CELL, DEFAULT_INSTANCE, GRACE_S, Children, _default_paths,  # noqa: F401
                           check_model, default_model, lifelong_instance, results_json, split_ids)
from sim.lifelong import TaskRules, add_task_rule_args, task_rules_from_args
from sim.rules import RULES
from sim.settings import Settings

HELP = "the main job: the sim node and PICO agents as ROS 2 processes (table, JSON, GIF)"
POLL_S = 0.2


def add_arguments(p):
    from sim import settings

    p.add_argument("--map", default=None, help="MovingAI .map (default: a 20x20 pico-saved instance, 16 agents)")
    p.add_argument("--scen", default=None, help="MovingAI .scen for --map (default: the .map's name with .scen)")
    p.add_argument("--agents", type=int, default=0, help="agents to use (0: all of the scen)")
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument("--procs", type=int, default=2, help="agent processes (agents split evenly)")
    p.add_argument("--agents-per-proc", type=int, default=0, help="agents per process (overrides --procs)")
    p.add_argument("--model", default=None, help="TorchScript model (default: models/pico_default.pt)")
    p.add_argument("--json", default="results/run.json", help="results JSON ('' for none)")
    p.add_argument("--gif", default="results/run.gif", help="animated GIF of the last episode ('' for none)")
    p.add_argument("--max-steps", type=int, default=256)
    p.add_argument("--rounds-per-step", type=int, default=1, help="CBRP election rounds per tick")
    p.add_argument("--rules", default="pico", choices=list(RULES),
                   help="step rules of the sim and the agents' claims, as pico eval --rules (sim/rules.py)")
    settings.add_arguments(p)  # --preset NAME (default fleet) and the single settings that override it
    p.add_argument("--cmd-deadline", type=float, default=1.0, help="sim: seconds to wait for the commands of a tick")
    p.add_argument("--tick-period", type=float, default=0.0, metavar="S",
                   help="sim: the least wall time of a tick, e.g. 0.5 to watch a run at a robot's pace (0: as fast "
                        "as the agents answer; the trajectory is the same)")
    p.add_argument("--phase-deadline", type=float, default=0.3, help="agents: seconds a protocol phase waits for peers")
    p.add_argument("--delay-prob", type=float, default=0.0, metavar="P",
                   help="sim: a move starts late with probability P per agent and tick, as in pico eval (sim/delays.py)")
    p.add_argument("--delay-max", type=int, default=5, metavar="K", help="sim: a late move waits 1..K ticks (default 5)")
    p.add_argument("--safe", action=argparse.BooleanOptionalAction, default=None,
                   help="agents: enter a cell only when holding it, as pico eval --safe (sim/safety.py; needs "
                        "--coordinate, as the default preset has; default: on with --delay-prob or --loss, off "
                        "without: an agent may follow a neighbour only when both heard the same claims)")
    p.add_argument("--loss", type=float, default=0.0, metavar="P",
                   help="agents: each peer message (state, beacon, cluster message, broadcast, claim, push) is "
                        "lost with probability P, seeded per agent (0: none); turns --safe on")
    p.add_argument("--timeout", type=float, default=0.0, help="stop the run after this many seconds (0: none)")
    p.add_argument("--bag", default="", help="record every topic of the run into this new folder: a rosbag2 "
                                            "bag in MCAP (ros2 bag info/play, Foxglove; pico replay --bag)")
    p.add_argument("--logs", default="", help="folder for the children's logs and stats (default: a temp folder)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--role-markers", action="store_true",
                   help="sim: colour the RViz markers by CBRP role (the sim then hears every agent's cluster "
                        "message: more messages per tick)")
    g = p.add_argument_group("execution without a global tick (docs/real-fleet.md): no sim steps anyone; a monitor "
                             "publishes the map and goals and measures what the bridges report")
    g.add_argument("--async", dest="async_run", action="store_true",
                   help="the agents decide when their AGV is idle and enter only cells they hold (sim/holding.py); "
                        "--loss drops each report for each receiving agent (pico_ros/fleet_run.py)")
    g.add_argument("--bridges", choices=["fake", "external"], default=None,
                   help="with --async: one pico-fake-agv process per AGV, or none (your bridges run)")
    g.add_argument("--agvs-per-proc", type=int, default=None, metavar="K",
                   help="with --async --bridges fake: K simulated AGVs per pico-fake-agv process (default 1)")
    settings.add_async_arguments(p)  # --async-move-s, --async-jitter, --async-stall-prob, ... (the fake AGVs' and the rule's)
    g = p.add_argument_group("lifelong operation (docs/lifelong.md): the sim's task assigner gives each agent its "
                             "next errand on arrival, the options of `pico eval --lifelong`")
    g.add_argument("--lifelong", action="store_true", help="one run of --steps ticks with a task stream")
    g.add_argument("--steps", type=int, default=1000, help="ticks of a lifelong run")
    g.add_argument("--lorr", default=None, metavar="INSTANCE.json",
                   help="a LoRR 2024 instance: map, starts and task file (--agents N: the first N starts)")
    g.add_argument("--seed", type=int, default=0, help="with --map/--scen: the seed of the generated goals")
    g.add_argument("--assigner", choices=["greedy", "fifo"], default=None,
                   help="task assigner (default: greedy for --lorr, fifo for --map)")
    g.add_argument("--reveal", choices=["ongoing", "unassigned"], default=None,
                   help="what the pool size counts (default: ongoing for --lorr, unassigned for --map)")
    add_task_rule_args(g)


def _ros_list(ids) -> str:
    return "[" + ",".join(str(i) for i in ids) + "]"


@dataclass
class Job:
    """One run of the sim node and the agent processes."""

    map_path: Path
    scen_path: Path
    n_agents: int
    groups: list          # agent ids per process
    model: str
    log_dir: Path
    episodes: int = 1
    max_steps: int = 256
    rounds_per_step: int = 1
    rules: str = "pico"  # the sim's step rules, which the agents' claims settle for (sim/rules.py)
    settings: Settings = field(default_factory=Settings)  # the agents' decision settings
    preset: str = "paper"  # the name they started from (passed on to the agents, reported)
    cmd_deadline: float = 1.0
    tick_period: float = 0.0  # the sim's least wall time per tick (SimConfig.tick_period_s)
    phase_deadline: float = 0.3
    timeout: float = 0.0  # stop after this many seconds (0: none)
    start_timeout: float = 120.0
    authenticate: bool = True  # a fresh fleet key for the run, handed to the children (pico_msgs_py.auth)
    delay_prob: float = 0.0  # the sim's late moves (sim/delays.py)
    delay_max: int = 5
    loss: float = 0.0  # each peer message lost with this probability (AgentConfig.loss)
    safe: bool = False  # the agents enter only cells they hold (AgentConfig.safe)
    bag: str = ""          # record the run into this rosbag2 folder (pico_ros.recorder); "": none
    bag_data: dict = field(default_factory=dict)  # the bag's custom_data
    lifelong: bool = False  # a task stream (docs/lifelong.md): max_steps ticks, one episode
    lorr: str = ""          # its LoRR instance (else generated goals on map_path, seeded by seed)
    seed: int = 0
    assigner: str = ""      # "": pico eval --lifelong's defaults
    reveal: str = ""
    tasks: TaskRules = field(default_factory=TaskRules)  # the sim's cap, trades and handovers (sim.lifelong)
    role_markers: bool = False  # the sim colours its markers by CBRP role (it then hears the cluster messages)


@dataclass
class JobResult:
    sim_out: dict | None  # the sim's results JSON (config, episodes)
    stats: list           # each agent process's stats file
    wall_s: float
    signal: int | None    # the signal that stopped the run, if any
    sim_rc: int | None
    crashed: list = dataclasses.field(default_factory=list)  # "name (exit code)" of each child that died
    timed_out: bool = False

    def failure(self, episodes: int) -> str:
        """One line saying why the run's results are not the whole run ("" when they are)."""
        why = []
        if self.crashed:
            why.append(f"{', '.join(sorted(self.crashed))} crashed")
        if self.timed_out:
            why.append("the --timeout stopped it")
        recs = (self.sim_out or {}).get("episodes", [])
        done = sum(1 for r in recs if r.get("complete", True))
        if done < episodes:
            why.append(f"{done} of {episodes} episode(s) completed")
        return "; ".join(why)


def agent_config(job: Job):
    """The AgentConfig the job's agent processes run with (AgentConfigError: one clear line)."""
    from pico_ros.params import AgentConfig

    return AgentConfig(n_agents=job.n_agents, model=str(job.model), rounds_per_step=int(job.rounds_per_step),
                       phase_deadline_s=float(job.phase_deadline), preset=job.preset, settings=job.settings,
                       loss=float(job.loss), safe=bool(job.safe), lifelong=bool(job.lifelong), rules=job.rules)


def agent_params(job: Job) -> dict:
    """The ROS parameters every agent process of the job gets (all of AgentConfig's but the id)."""
    from pico_ros.params import agent_parameters

    params = agent_parameters(agent_config(job))
    del params["id"]
    return params


def _ros_value(v) -> str:
    return ("true" if v else "false") if isinstance(v, bool) else str(v)


def draw_seeds(job: Job) -> list[int] | None:
    """Each agent's AgentConfig.draw_seed in a lifelong run: those `pico eval --lifelong` seeds its
    agents' draws with (models.policy.reset_draws), so a random mode retraces it; None: the
    settings draw nothing, or a one-shot run (its agents seed their draws by their ids)."""
    from models.policy import reset_draws
    from sim.lifelong import lifelong_rng

    if not job.lifelong:
        return None
    _, seeds = reset_draws(agent_config(job).policy_config(), lifelong_rng(job.seed, job.n_agents), 1, job.n_agents)
    return None if seeds is None else [int(s) for s in seeds[0]]


def agent_argv(job: Job, k: int, ids) -> list[str]:
    params = {"ids": _ros_list(ids), "stats_file": job.log_dir / f"agents{k}.json", **agent_params(job)}
    seeds = draw_seeds(job)
    if seeds is not None:
        params["draw_seeds"] = _ros_list([seeds[i] for i in ids])
    return [sys.executable, "-m", "pico_ros.agent_host", "--ros-args",
            *[a for name, v in params.items() for a in ("-p", f"{name}:={_ros_value(v)}")]]


def _sim_instance(job: Job) -> list[str]:
    if not job.lifelong:
        return ["-p", f"map:={job.map_path}", "-p", f"scen:={job.scen_path}"]
    task = ["-p", f"lorr:={job.lorr}"] if job.lorr else ["-p", f"map:={job.map_path}", "-p", f"scen:={job.scen_path}"]
    return ["-p", "lifelong:=true", *task, "-p", f"seed:={job.seed}",
            *(["-p", f"assigner:={job.assigner}"] if job.assigner else []),
            *(["-p", f"reveal:={job.reveal}"] if job.reveal else []),
            *[arg for k, v in job.tasks.record().items() if v for arg in ("-p", f"{k}:={str(v).lower()}")]]


def sim_argv(job: Job) -> list[str]:
    return [sys.executable, "-m", "pico_ros.sim_node", "--ros-args",
            *_sim_instance(job), "-p", f"agents:={job.n_agents}",
            "-p", f"episodes:={job.episodes}", "-p", f"max_steps:={job.max_steps}", "-p", f"rules:={job.rules}",
            "-p", f"results:={job.log_dir / 'sim.json'}", "-p", f"cmd_deadline_s:={float(job.cmd_deadline)}",
            "-p", f"tick_period_s:={float(job.tick_period)}",
            "-p", f"start_timeout_s:={float(job.start_timeout)}", "-p", f"recorders:={1 if job.bag else 0}",
            "-p", f"delay_prob:={float(job.delay_prob)}", "-p", f"delay_max:={int(job.delay_max)}",
            "-p", f"role_markers:={'true' if job.role_markers else 'false'}"] + (
        ["-p", "shield:=true", "-p", f"shield_beta:={float(job.settings.shield_beta)}"] if job.settings.shield else [])


def recorder_argv(job: Job) -> list[str]:
    from pico_msgs_py.topics import run_topics

    run = run_topics(job.n_agents, shield=job.settings.shield, coordinate=job.settings.coordinate, pushes=job.settings.push)
    names = [n for n, _ in run]
    # the agents' publishers it must have matched before the sim starts: one per own topic, all on a shared one
    pubs = [f"{n}={1 if '<id>' in spec.name else job.n_agents}" for n, spec in run if spec.publisher.startswith("agent")]
    custom = [f"{k}={v}" for k, v in job.bag_data.items()]
    return [sys.executable, "-m", "pico_ros.recorder", "--ros-args", "-p", f"bag:={job.bag}",
            "-p", f"ready_file:={job.log_dir / 'recorder.ready'}", "-p", f"topics:={_str_list(names)}",
            "-p", f"publishers:={_str_list(pubs)}"] + (
        ["-p", f"custom_data:={_str_list(custom)}"] if custom else [])


def _str_list(xs) -> str:
    return "[" + ",".join("'" + str(x).replace("'", "''") + "'" for x in xs) + "]"  # a YAML list of strings


def _recorder_ready(job: Job, kids: "Children", stop: dict, say) -> bool:
    """Wait until the bag recorder has matched the agents' publishers (then nothing of tick 0 is lost)."""
    ready, rec = job.log_dir / "recorder.ready", kids.procs["recorder"]
    end = time.monotonic() + job.start_timeout
    while not ready.exists():
        agents_gone = all(p.poll() is not None for n, p in kids.procs.items() if n.startswith("agents"))
        if rec.poll() is not None or agents_gone or time.monotonic() > end or stop["sig"] is not None:
            say(f"pico run: the bag recorder is not ready (exit {rec.poll()}); its log:\n{kids.log_tail('recorder')}")
            return False
        time.sleep(0.05)
    return True


def run_job(job: Job, env: dict, say=print, on_poll=None) -> JobResult:
    """Start the recorder (with a bag), the agents, then the sim; wait for the sim to finish (or a signal, or the timeout);
    stop everything by pid. on_poll(children) runs every POLL_S meanwhile (the benchmark samples
    CPU and memory there)."""
    job.log_dir.mkdir(parents=True, exist_ok=True)
    if job.authenticate:  # a fresh key per run, in a file only we can read: the children get its path
        from pico_msgs_py.auth import KEY_ENV, new_key_file

        env = {**env, KEY_ENV: str(new_key_file(job.log_dir / "fleet.key"))}
    kids = Children(env, job.log_dir)
    stop = {"sig": None}

    def on_signal(signum, frame):
        stop["sig"] = signum

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    sim_json = job.log_dir / "sim.json"
    t0 = time.perf_counter()
    sim, crashed, timed_out = None, [], False
    try:
        if job.bag:  # first, so that it has subscribed before anyone publishes
            kids.start("recorder", recorder_argv(job))
        names = []
        for k, ids in enumerate(job.groups):
            names.append(f"agents{k}")
            kids.start(names[-1], agent_argv(job, k, ids))
        if job.bag and not _recorder_ready(job, kids, stop, say):
            raise _NoRecorder
        sim = kids.start("sim", sim_argv(job))
        done = 0
        while sim.poll() is None and stop["sig"] is None:
            if job.timeout and time.perf_counter() - t0 > job.timeout:
                say(f"pico run: timeout of {job.timeout} s reached, stopping")
                timed_out = True
                break
            for n in [n for n in names if kids.procs[n].poll() is not None]:
                say(f"pico run: agent process {n} exited ({kids.procs[n].returncode}):\n{kids.log_tail(n)}")
                crashed.append(f"agent process {n} (exit {kids.procs[n].returncode})")  # before the sim finished
                names.remove(n)
            if not names:  # no agent left to command anyone: stop (the sim writes what it has)
                say("pico run: every agent process exited, stopping")
                break
            if on_poll is not None:
                on_poll(kids)
            done = _report_progress(sim_json, done, job.episodes, say)
            time.sleep(POLL_S)
        if stop["sig"] is not None:
            say("pico run: stopping (signal)")
    except _NoRecorder:
        pass
    finally:
        agents = [n for n in kids.procs if n.startswith("agents")]
        if "sim" in kids.procs:
            kids.stop(["sim"])  # the sim first: it writes the episodes finished so far
        if agents:
            kids.stop(agents)   # then the agents: they write their stats on SIGINT
        if "recorder" in kids.procs:
            kids.stop(["recorder"])  # last: it has had every message; it writes the bag's metadata
        for s, h in old.items():
            signal.signal(s, h)
    # What our stop leaves: 0 or 130 (stopped cleanly), -SIGINT (stopped while Python was still
    # starting up), -SIGKILL (did not stop within the grace period); anything else is a crash.
    stopped = (0, 130, -signal.SIGINT, -signal.SIGKILL)
    if sim is not None and sim.returncode not in stopped:
        crashed.append(f"the sim (exit {sim.returncode})")
    for n, p in kids.procs.items():  # a child that fails on its way out (stats or bag may be missing)
        if n != "sim" and p.returncode not in stopped and not any(f" {n} " in c for c in crashed):
            what = f"agent process {n}" if n.startswith("agents") else f"the {n}"
            crashed.append(f"{what} (exit {p.returncode} on stopping)")
    wall = time.perf_counter() - t0
    sim_out = json.loads(sim_json.read_text()) if sim_json.exists() else None
    stats = [json.loads(f.read_text()) for f in (job.log_dir / f"agents{k}.json" for k in range(len(job.groups)))
             if f.exists()]
    if sim_out is None:
        say(f"pico run: the sim wrote no results (exit {sim.returncode if sim else None}); its log:\n"
            f"{kids.log_tail('sim', 30)}")
    return JobResult(sim_out, stats, wall, stop["sig"], sim.returncode if sim else None, crashed, timed_out)


class _NoRecorder(Exception):
    """--bag was asked for and the recorder never got ready: the sim is not started."""


def _report_progress(sim_json: Path, done: int, total: int, say) -> int:
    if sim_json.exists():
        try:
            n = len(json.loads(sim_json.read_text())["episodes"])
        except (json.JSONDecodeError, KeyError, OSError):
            return done
        if n > done:
            say(f"pico run: episode {n}/{total} done")
            return n
    return done


def check_sim_params(job: Job) -> None:
    """The sim's settings, checked as its node will (ConfigError is an InputError)."""
    from pico_ros.params import coerce
    from pico_ros.sim_node import ConfigError, SimConfig

    where = ({"lorr": job.lorr} if job.lorr else {"map": str(job.map_path), "scen": str(job.scen_path)})
    coerce(SimConfig, {**where, "lifelong": job.lifelong, "seed": job.seed, "assigner": job.assigner,
                       "reveal": job.reveal, **job.tasks.record(),
                       "agents": job.n_agents, "rules": job.rules,
                       "episodes": job.episodes, "max_steps": job.max_steps, "cmd_deadline_s": job.cmd_deadline,
                       "tick_period_s": float(job.tick_period),
                       "start_timeout_s": job.start_timeout, "shield": job.settings.shield,
                       "shield_beta": job.settings.shield_beta, "delay_prob": float(job.delay_prob),
                       "delay_max": int(job.delay_max)}, ConfigError)


def prepare(args):
    """(instance, Job, preset, overrides) from the command line; every input problem raises
    InputError (one line)."""
    from sim import settings
    from sim.delays import DelayConfig
    from sim.errors import InputError
    from sim.movingai import load_instance

    if args.agents < 0:
        raise InputError(f"--agents must be >= 0, got {args.agents}")
    if args.lifelong:
        map_path, scen_path, inst = lifelong_instance(args)
    else:
        if args.lorr:
            raise InputError("--lorr is for lifelong runs (--lifelong)")
        map_path, scen_path = _default_paths(args)
        for p in (map_path, scen_path):
            if not p.is_file():
                raise InputError(f"{p} not found")
        inst = load_instance(map_path, scen_path, args.agents or None)  # InstanceError: an InputError
    if args.episodes < 1:
        raise InputError("--episodes must be >= 1")
    if not (math.isfinite(args.timeout) and args.timeout >= 0):
        raise InputError(f"--timeout must be finite and >= 0, got {args.timeout}")
    if args.bag and Path(args.bag).exists():
        raise InputError(f"--bag {args.bag} exists; give a new folder")
    model = args.model or default_model()
    try:  # the agents' settings, checked before anything starts (AgentConfigError: an InputError)
        chosen, preset, overrides = settings.from_args(args)
        job = Job(map_path, scen_path, inst.n_agents, split_ids(inst.n_agents, args.procs, args.agents_per_proc),
                  model, Path(args.logs) if args.logs else Path(tempfile.mkdtemp(prefix="pico-run-")),
                  episodes=args.episodes, max_steps=args.steps if args.lifelong else args.max_steps,
                  rounds_per_step=args.rounds_per_step, rules=args.rules, lifelong=args.lifelong, lorr=args.lorr or "",
                  seed=args.seed, assigner=args.assigner or "", reveal=args.reveal or "", tasks=task_rules_from_args(args),
                  settings=chosen, preset=preset, cmd_deadline=args.cmd_deadline, tick_period=args.tick_period,
                  phase_deadline=args.phase_deadline, timeout=args.timeout, bag=args.bag,
                  delay_prob=args.delay_prob, delay_max=args.delay_max, loss=args.loss,
                  safe=(args.delay_prob > 0 or args.loss > 0) if args.safe is None else args.safe,
                  role_markers=args.role_markers)
        agent_config(job)
        DelayConfig(args.delay_prob, args.delay_max)
    except InputError:
        raise
    except ValueError as e:
        raise InputError(str(e)) from None
    check_sim_params(job)
    check_model(model)
    safe_note = ("--loss turns --safe on: an agent enters only a cell it holds (a lost claim could let a follower "
                 "into a cell whose occupant stays); --no-safe turns it off"
                 if args.loss > 0 and args.delay_prob == 0 and args.safe is None else None)
    for note in (depth_note(job.n_agents, len(job.groups)), job.tasks.note(), safe_note):
        if note:
            print(f"pico run: note: {note}", file=sys.stderr)
    if job.bag:
        from sim.evaluate import cell_of

        cell = cell_of(inst, map_path)
        job.bag_data = {"pico.size": cell.size, "pico.agents": cell.agents, "pico.density": cell.density,
                        "pico.instance": f"{map_path.parent.name}/{map_path.name}", "pico.preset": preset,
                        "pico.overrides": json.dumps(overrides, sort_keys=True)}
    return inst, job, preset, overrides


def depth_note(n_agents: int, procs: int) -> str | None:
    """A warning for a fleet bigger than the shared topics' queues across processes: a reader
    takes each phase's burst of one message per agent, plus the next phase's early ones, from a
    queue of SHARED_DEPTH, and beyond it DDS drops the oldest unread (pico_msgs_py/topics.py)."""
    from pico_msgs_py.topics import SHARED_DEPTH

    if procs > 1 and 2 * n_agents > SHARED_DEPTH:
        return (f"{n_agents} agents in {procs} processes: the shared topics hold {SHARED_DEPTH} messages, "
                f"so a process that falls behind loses peer messages and waits out its phase deadlines; "
                f"run them in one process (--agents-per-proc {n_agents}) or at most {SHARED_DEPTH // 2} agents")
    return None


def missed_note(missing: int, agent_ticks: int, cmd_deadline: float, procs: int) -> str | None:
    """A hint when more than 5 % of the commands missed the sim's deadline: the agents stood still
    on those ticks, so the run says more about the host than about the planner (400 agents in 4
    processes on 2 cores missed 99 % with the default deadline, docs/lifelong.md)."""
    if not agent_ticks or missing <= 0.05 * agent_ticks:
        return None
    return (f"{missing} of {agent_ticks} commands ({100 * missing / agent_ticks:.0f} %) missed the {cmd_deadline:g} s "
            "deadline, so those agents stood still: the agent processes could not keep up"
            + (f"; {procs} processes on one host each take every peer message, one process "
               "(--agents-per-proc N) costs less" if procs > 1 else "")
            + "; a larger --cmd-deadline (and --phase-deadline) waits for them")


def run(args) -> int:
    from pico_ros.env import child_env
    from sim import settings
    from sim.evaluate import format_table

    if args.async_run:
        from pico_ros import fleet_run

        return fleet_run.run(args)
    given = [f"--async-{k.removeprefix('async_').replace('_', '-')}" for k in vars(args)
             if k.startswith("async_") and k != "async_run"] + (["--bridges"] if args.bridges else []) + (
        ["--agvs-per-proc"] if args.agvs_per_proc is not None else [])
    if given:
        from sim.errors import InputError

        raise InputError(f"{', '.join(sorted(given))}: only with --async")
    inst, job, preset, overrides = prepare(args)
    map_path, chosen = job.map_path, job.settings
    env = child_env()
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, flush=True))
    print(f"pico run: {settings.describe(preset, overrides)}", flush=True)
    say(f"pico run: {inst.n_agents} agents in {len(job.groups)} process(es) on {map_path.name}, "
        f"{args.episodes} episode(s), ROS_DOMAIN_ID={env.get('ROS_DOMAIN_ID', 'default')}, logs in {job.log_dir}")
    r = run_job(job, env, say)
    interrupted = 130 if r.signal is not None else 0
    failure = r.failure(job.episodes)
    if r.sim_out is None or not r.sim_out["episodes"]:
        print(f"pico run: no episode finished{'; ' + failure if failure else ''}", file=sys.stderr)
        return interrupted or 1
    res = {**results_json(r.sim_out, inst, map_path, r.stats, r.wall_s), **settings.record(preset, overrides)}
    if job.lifelong:
        from sim.lifelong import format_lifelong_table

        print(format_lifelong_table([res]))
    else:
        print(format_table([res]))
    cell = res["cells"][0]
    if cell["incomplete"]:
        print(f"incomplete episodes: {cell['incomplete']} (in the JSON, not in the averages above)")
    ros = res["ros"]
    missing = sum(e["ros"]["missing_commands"] for e in r.sim_out["episodes"])
    print(f"ROS: missing commands {missing}, "
          f"dropped peer messages {sum(ros['dropped_peer_messages'].values())}, "
          f"agent fallbacks {ros['agent_fallbacks'] or 'none'}, "
          + (f"unstick moves {ros['unstick_moves']}, " if chosen.unstick else "")
          + (f"shield on (beta {chosen.shield_beta:g}), " if chosen.shield else "")
          + (f"claims dropped {ros.get('claims_dropped', 0)}, " if chosen.coordinate else "") + f"wall {r.wall_s:.1f} s")
    ticks = sum(e.get("steps", 0) * e.get("n_agents", 0) for e in r.sim_out["episodes"])
    note = missed_note(missing, ticks, job.cmd_deadline, len(job.groups))
    if note:
        print(f"pico run: note: {note}", file=sys.stderr)
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(res, indent=1))
        print(f"results written to {out}")
    if args.bag:
        if (Path(args.bag) / "metadata.yaml").is_file():
            print(f"bag written to {args.bag} (pico replay --bag {args.bag}; ros2 bag info {args.bag})")
        else:
            log = Children(env, job.log_dir).log_tail("recorder")
            print(f"pico run: the bag recorder wrote no metadata.yaml; its log:\n{log}", file=sys.stderr)
    if args.gif:
        from pico_ros.gif import render_episode

        last = r.sim_out["episodes"][-1]
        g = render_episode(inst.grid, last["paths"], inst.goals, args.gif,  # (lifelong: the starts)
                           title=f"{map_path.stem} ep{last['episode']}")
        print(f"animation written to {g}")
    if failure:
        print(f"pico run: {failure}", file=sys.stderr)
        return interrupted or 1
    return interrupted
