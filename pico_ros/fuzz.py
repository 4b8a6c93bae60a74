"""Fuzzing a real run: `pico run` (the sim and the agent processes) with a Rogue (pico_ros.rogue)
in its ROS domain, and the exact accounting of every message.

`pico bench fuzz` runs it and prints the figures; tests/test_fuzz.py runs a short one and checks
that the run's trajectory equals the batched policy's (the clean run), that nothing died and that
every message was counted: for every receiving process and topic,

    accepted = what the senders sent     (nothing real is lost or dropped)
    own      = what that process sent    (its messages on shared topics come back)
    dropped  = what the rogue sent, by reason (none over; what it sent after the last tick may
               arrive after the receiver stopped counting; TRANSIT_LOSS: a process stalled on
               a loaded machine may never hear a few, which its queue overwrote)

The rogue is paced to the receivers' queues and sends only a few messages per topic between two
ticks (pico_ros.rogue), so on a quiet machine the accounting is exact; `pico bench fuzz` says
whether it was.
"""
from __future__ import annotations

import json
import sys
import time
from collections import Counter
from pathlib import Path

SHARED = ("/pico/states", "/pico/beacons", "/pico/cluster", "/pico/broadcast", "/pico/claims", "/pico/pushes")  # pico_msgs_py.topics' (no rclpy here)
MAP = "/map"


TICK_FLOOR_S = 0.03  # the least wall time of a fuzzed run's tick (pico run --tick-period)


def run_argv(map_path, model, logs: Path, procs: int, episodes: int, max_steps: int, preset: str,
             overrides: dict | None = None) -> list[str]:
    from sim.settings import to_flags

    return [sys.executable, "-m", "pico_ros.cli", "run", "--preset", preset, "--map", str(map_path), "--model", str(model),
            "--procs", str(procs), "--episodes", str(episodes), "--max-steps", str(max_steps),
            "--json", str(logs / "run.json"), "--gif", "", "--logs", str(logs),
            "--phase-deadline", "3", "--cmd-deadline", "10", "--timeout", "300",
            # the rogue paces itself in seconds: a floor on the tick keeps the attack's length and
            # volume from shrinking on a fast machine (an AVX-512 EPYC ran 10 episodes in 9 s, and
            # the rogue sent 0-1,186 messages against about 2,000 on a busy 2-core machine)
            "--tick-period", str(TICK_FLOOR_S),
            "--role-markers",  # the sim hears the cluster messages too: its parsing is attacked as well
            *to_flags(overrides or {})]


def fuzz_run(launch, context, map_path, model, logs: Path, n_agents: int, procs: int = 2, episodes: int = 2,
             max_steps: int = 48, budget: int = 3000, seed: int = 0, timeout_s: float = 300.0,
             preset: str = "fleet", slow: float = 1.0, overrides: dict | None = None) -> dict:
    """Start `pico run --preset PRESET` (and the settings `overrides`) with launch(argv) (-> an object with poll()), run a Rogue in
    `context` beside it until the run ends; the run's results, its exit code and the rogue's report."""
    from rclpy.experimental.events_executor import EventsExecutor
    from rclpy.node import Node

    from pico_ros.rogue import Rogue
    from sim import settings

    logs.mkdir(parents=True, exist_ok=True)
    node = Node("pico_rogue", context=context)
    ex = EventsExecutor(context=context)
    ex.add_node(node)
    try:
        chosen = settings.resolve(preset, overrides or {})
        rogue = Rogue(node, n_agents, procs, episodes=episodes, intents=chosen.shield, claims=chosen.coordinate,
                      seed=seed, budget=budget, slow=slow, pushes=chosen.push)
        run = launch(run_argv(map_path, model, logs, procs, episodes, max_steps, preset, overrides))
        t0, end = time.monotonic(), time.monotonic() + timeout_s
        while run.poll() is None and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.002)
            rogue.step()
        wall = time.monotonic() - t0
        rc = run.poll()
    finally:
        ex.remove_node(node)
        ex.shutdown()
        node.destroy_node()
    out = logs / "run.json"
    return {"rc": rc, "wall_s": round(wall, 2), "rogue": rogue.report(),
            "results": json.loads(out.read_text()) if out.exists() else None}


def clean_run(model, inst, max_steps: int, preset: str = "fleet", overrides: dict | None = None):
    """The batched policy under `pico run`'s settings (default preset fleet, and `overrides`): the paths (MovingAI
    [x, y]) and the record a clean ROS run has (tests/test_ros_equivalence.py shows they are equal)."""
    import numpy as np

    from models.policy import make_planner
    from sim.env import BatchEnv

    env = BatchEnv([inst], max_steps=max_steps)
    pol, rng = make_planner({"model": str(model), "preset": preset, **(overrides or {})}), np.random.default_rng(0)
    pol.reset(env, rng)
    paths = [[p] for p in env.pos[0].tolist()]
    while not env.done.all():
        env.step(pol.act(env, rng))
        for p, q in zip(paths, env.pos[0].tolist()):
            p.append(q)
    return [[[c, r] for r, c in p] for p in paths], env.records()[0]


def _legit_sent(topic_counts: dict) -> Counter:
    """Every topic's messages sent by the sim and the agent processes together."""
    out = Counter()
    for c in topic_counts.values():
        out.update(c.get("sent", {}))
    return out


def check_counts(results: dict, rogue_report: dict, loss: float | None = None) -> list[str]:
    """The accounting above, per process and topic; the mismatches (none when every count agrees;
    loss 0: exactly, default TRANSIT_LOSS)."""
    procs = results["ros"]["topics"]
    sent = _legit_sent(procs)
    rogue = rogue_report["sent"]
    bad = []
    for proc, counts in sorted(procs.items()):
        for topic, c in sorted(counts.get("received", {}).items()):
            own = counts.get("sent", {}).get(topic, 0) if topic in SHARED else 0
            want = {"accepted": sent.get(topic, 0) - own, "own": own, "dropped": rogue.get(topic, {}),
                    "in_flight": rogue_report.get("after_last_tick", {}).get(topic, {})}
            if topic == MAP or topic.endswith("/goal"):
                want["accepted"] = c["accepted"]  # latched: what the sim published, as many times as it reached us
            got = {"accepted": c["accepted"], "own": c["own"], "dropped": c["dropped"]}
            if not counts_agree(got, want, TRANSIT_LOSS if loss is None else loss):
                bad.append(f"{proc} {topic}: got {got}, want {want}")
        for topic in rogue:  # every topic the rogue sent on reached this process if it subscribes to it
            if topic not in counts.get("received", {}) and _subscribes(proc, topic, counts):
                bad.append(f"{proc} {topic}: nothing counted, the rogue sent {rogue[topic]}")
    return bad


# Rogue messages a receiver may never hear, per (process, topic): a reliable keep-last queue still
# overwrites what a process stalled on a loaded machine has not read (measured under load 10 before
# the per-tick limit). A fraction, so that a reason a node fails to count still shows.
TRANSIT_LOSS = 0.02


def counts_agree(got: dict, want: dict, loss: float = TRANSIT_LOSS) -> bool:
    """Legitimate messages exactly; every drop reason at most what the rogue sent and at least
    that less what it sent after the run's last tick (`in_flight`: the receivers may have stopped
    counting), and all of them together short of that by at most `loss` of its messages (at
    least 1 allowed; loss 0: exactly)."""
    if (got["accepted"], got["own"]) != (want["accepted"], want["own"]):
        return False
    g, w, late = got["dropped"], want["dropped"], want.get("in_flight", {})
    if set(g) - set(w) or any(g[k] > w[k] for k in g):
        return False
    short = sum(max(0, w[k] - late.get(k, 0) - g.get(k, 0)) for k in w)
    return short <= (max(1, int(loss * sum(w.values()))) if loss else 0)


def _subscribes(proc: str, topic: str, counts: dict) -> bool:
    if proc == "sim":
        return topic.endswith("/cmd") or topic.endswith("/intent") or topic == "/pico/cluster"
    hosted = {k.split("/")[1] for k in counts.get("received", {}) if k.endswith("/tick")}
    if topic.endswith(("/tick", "/goal")):
        return topic.split("/")[1] in hosted
    return topic in SHARED or topic == MAP


# --- pico bench fuzz ---------------------------------------------------------------------------


def add_arguments(p):
    p.add_argument("--map", default=None, help="MovingAI map (default: pico-saved 20x20/8agents_density0.2/id00.map)")
    p.add_argument("--model", default=None, help="model file (default: the shipped one)")
    p.add_argument("--procs", type=int, default=2)
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--max-steps", type=int, default=64)
    p.add_argument("--budget", type=int, default=20000, help="messages the rogue sends at most")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--slow", type=float, default=1.0, help="the rogue's pace between messages on a topic, x this "
                                                           "(pico_ros.rogue.PACE_S)")
    p.add_argument("--logs", default="", help="folder for the run's logs (default: a temp folder)")
    from sim import settings

    settings.add_arguments(p, default_preset="fleet")


def run_benchmark(args) -> int:
    """A run under attack: the rogue's messages by reason and kind, the run's outcome against the
    batched policy's (the clean run), and the accounting check."""
    import signal
    import subprocess
    import tempfile

    from rclpy.context import Context

    import rclpy
    from pico_ros.commands.run import default_model
    from pico_ros.env import child_env, init_ros
    from sim import settings
    from sim.movingai import load_instance
    from sim.paths import benchmarks_dir

    _, preset, overrides = settings.from_args(args)
    m = Path(args.map) if args.map else benchmarks_dir() / "20x20/8agents_density0.2/id00.map"
    inst = load_instance(m, m.with_suffix(".scen"))
    model = args.model or default_model()
    logs = Path(args.logs) if args.logs else Path(tempfile.mkdtemp(prefix="pico-fuzz-"))
    ctx = Context()
    init_ros(context=ctx)
    procs = []

    def launch(argv):
        log = open(logs / "pico_run.log", "wb")
        p = subprocess.Popen(argv, env=child_env(), stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        procs.append(p)
        return p

    try:
        logs.mkdir(parents=True, exist_ok=True)
        out = fuzz_run(launch, ctx, m, model, logs, inst.n_agents, args.procs, args.episodes, args.max_steps,
                       args.budget, args.seed, preset=preset, slow=args.slow, overrides=overrides)
    finally:
        for p in procs:  # (pico run stops its children when it gets SIGINT)
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                p.wait(60)
        rclpy.try_shutdown(context=ctx)
    rogue, res = out["rogue"], out["results"]
    reasons = Counter()
    for c in rogue["sent"].values():
        reasons.update(c)
    print(f"pico bench fuzz: {m.name}, {settings.describe(preset, overrides)}, {inst.n_agents} agents in {args.procs} processes, {args.episodes} episode(s) "
          f"of at most {args.max_steps} steps; logs in {logs}")
    print(f"rogue: {rogue['total']} messages on {len(rogue['sent'])} topics; by the reason receivers must drop them: "
          + ", ".join(f"{k} {v}" for k, v in sorted(reasons.items())))
    print("by attack: " + ", ".join(f"{k} {v}" for k, v in sorted(rogue["kinds"].items())))
    print(f"pico run exit {out['rc']}, wall {out['wall_s']} s")
    if res is None:
        print("no results")
        return 1
    want_paths, ev = clean_run(model, inst, args.max_steps, preset, overrides)
    same = True
    for rec in res["cells"][0]["records"]:
        got = {k: rec[k] for k in ("SR", "CA", "MS")}
        want = {k: ev[k] for k in ("SR", "CA", "MS")}
        same &= got == want and rec.get("complete", False) and rec["paths"] == want_paths
        print(f"episode {rec['episode']}: {got} (clean run {want}), complete {rec.get('complete')}, "
              f"missing commands {rec['ros']['missing_commands']}")
    bad, inexact = check_counts(res, rogue), check_counts(res, rogue, loss=0)
    verdict = "exact" if not inexact else f"{len(inexact) - len(bad)} within transit loss, {len(bad)} mismatches"
    print(f"accounting: {verdict} over "
          f"{sum(len(c.get('received', {})) for c in res['ros']['topics'].values())} (process, topic) pairs")
    for line in inexact[:20]:
        print("  " + line)
    return 0 if (out["rc"] == 0 and same and not bad) else 1
