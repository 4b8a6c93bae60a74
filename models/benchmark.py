"""`pico bench model`: inference time of the TorchScript model on one CPU thread.

Targets (issues 4 and 16): encode + act for one agent p50 <= 1 ms (what a ROS agent node runs
each tick); 64 agents batched p50 <= 5 ms (what the batched evaluator runs per episode and tick),
on every machine of our kind: the figures come with the CPU model, torch's kernels and threads,
and the page faults per batched call (models/cpu.py: without the malloc setting they cost a third
of the batched time on a 2-core AMD EPYC VM).
Also printed: the whole batched tick for 64 agents (encode, CBRP election and routing, act), and
the collision shield's joint action for them (sim/pibt.py, on a 20x20 map with 10 % obstacles,
larger for more than 90 agents), and local coordination (sim/coordinate.py): one agent settling its
move from the claims of the agents in its view, as a ROS agent does each tick, and the batched
resolution for all of them.
`--eval K`: the batched evaluator's wall time on the first K episodes of the 8- and 16-agent,
obstacle-free 20x20 benchmark cells, stepping the finished episodes through the network as well
(as before) against skipping them (PicoPolicy.act), with the identical outcomes checked.
"""
from __future__ import annotations

import resource
import tempfile
import time
from pathlib import Path

import numpy as np

TARGET_ONE_MS, TARGET_BATCH_MS = 1.0, 5.0


def add_arguments(p):
    p.add_argument("--model", default=None, help="model file (default: models/pico_default.pt; "
                   "a random-init model of the default size if that does not exist)")
    p.add_argument("--calls", type=int, default=1000, help="timed calls per measurement")
    p.add_argument("--agents", type=int, default=64, help="agents in the batched measurement")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval", type=int, default=0, metavar="K",
                   help="also time the evaluator on K episodes per cell, finished episodes stepped vs skipped")


def _time(fn, calls: int, warmup: int = 20) -> np.ndarray:
    """(2, calls) ms: each call's wall time, then this thread's CPU time (which other processes on
    the machine inflate far less: on a busy 2-core machine the wall p50 of a 2 ms call is many
    times its CPU time)."""
    for _ in range(warmup):
        fn()
    out = np.empty((2, calls))
    for i in range(calls):
        t0, c0 = time.perf_counter(), time.thread_time()
        fn()
        out[:, i] = time.perf_counter() - t0, time.thread_time() - c0
    return out * 1e3


def _load() -> tuple[float, ...]:
    """The 1, 5 and 15 minute load averages (other work on the machine skews the figures)."""
    try:
        return tuple(float(v) for v in open("/proc/loadavg").read().split()[:3])
    except (OSError, ValueError):
        return ()


def _model(path, tmp: str):
    from models.export import export, load_model
    from models.policy import DEFAULT_MODEL

    p = Path(path) if path else DEFAULT_MODEL
    if p.is_file():
        return load_model(p), str(p)
    if path:
        raise FileNotFoundError(f"model file not found: {p}")
    import torch

    from models.network import PicoNet
    torch.manual_seed(0)
    out = Path(tmp) / "random_init.pt"
    export(PicoNet().eval(), out, {"data": "none (random init)"})
    return load_model(out), f"random init, default NetConfig ({p.name} not found)"


def run_benchmark(args) -> int:
    import torch

    from models import cbrp

    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        model, label = _model(args.model, tmp)
        m, hs, ms, f = model.module, model.hidden_size, model.message_size, model.config.fov

        def inputs(k):
            obs = torch.from_numpy((rng.random((k, 4, f, f)) < 0.2).astype(np.float32))
            goal = torch.from_numpy(rng.normal(size=(k, 3)).astype(np.float32))
            return obs, goal, torch.zeros(k, hs), torch.zeros(k, hs), torch.zeros(k, ms)

        def step(obs, goal, h, c, rec):
            feats, _, _, _, _ = m.encode(obs, goal, h, c)
            return m.act(feats, rec)

        n = args.agents
        one, batch = inputs(1), inputs(n)
        pos = rng.integers(0, 20, size=(1, n, 2))
        state = cbrp.initial_state(1, n)

        def tick():
            nonlocal state
            feats, prio, msg, _, _ = m.encode(*batch[:4])
            state = cbrp.elect(state, prio.numpy().astype(np.float64)[None], pos)
            rec = cbrp.route(state, msg.numpy()[None], pos)[0]
            return m.act(feats, torch.from_numpy(rec))

        with torch.inference_mode():
            t1 = _time(lambda: step(*one), args.calls)
            _time(lambda: step(*batch), 0)  # (the warm-up: the first calls of a new shape optimise)
            faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            tb = _time(lambda: step(*batch), args.calls, warmup=0)
            faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults) / args.calls
            tt = _time(tick, args.calls)
        ts = _time(_shield_tick(n, rng), args.calls)
        one_claim, all_claims = _coordinate_calls(n, rng)
        tc1, tcb = _time(one_claim, args.calls), _time(all_claims, args.calls)
        tl1 = _time(_learn_call(rng), args.calls)
    from models.cpu import cpu_model, torch_cpu

    print(f"model: {label}; {args.calls} calls each")
    print(f"CPU: {cpu_model()}; {torch_cpu()}; load average {' '.join(f'{v:.2f}' for v in _load())}")
    rows = [(f"encode+act, 1 agent", t1, TARGET_ONE_MS), (f"encode+act, {n} agents batched", tb, TARGET_BATCH_MS),
            (f"full tick (+CBRP), {n} agents", tt, None), (f"collision shield, {n} agents", ts, None),
            ("settle from the claims in view, 1 agent", tc1, None), (f"coordination batched, {n} agents", tcb, None),
            ("learn_distance (LRTA* update), 1 agent", tl1, None)]
    for name, t, target in rows:
        p50, p99, cpu = np.percentile(t[0], 50), np.percentile(t[0], 99), np.percentile(t[1], 50)
        verdict = "" if target is None else f"  target p50 <= {target:g} ms: {'met' if p50 <= target else 'MISSED'}"
        print(f"  {name:<40} p50 {p50:7.3f} ms  p99 {p99:7.3f} ms  CPU p50 {cpu:7.3f} ms{verdict}")
    print(f"  page faults per batched encode+act call: {faults:.1f}")
    if args.eval:
        with tempfile.TemporaryDirectory() as tmp:
            eval_skip(_model(args.model, tmp)[0], args.eval)
    return 0


def _shield_tick(n: int, rng: np.random.Generator):
    """A call that runs the shield once for n agents with random logits on a fixed square map with
    10 % obstacles: 20x20, or larger so that the agents fill at most a quarter of it."""
    from sim.pibt import Shield

    side = max(20, int(np.ceil(np.sqrt(4 * n / 0.9))))
    grid = rng.random((side, side)) < 0.1
    free = np.argwhere(~grid)
    cells = free[rng.permutation(len(free))[: 2 * n]]
    pos, goals = cells[None, :n], cells[None, n:]
    shield = Shield()
    shield.reset(grid[None], goals)
    logits, prio = rng.normal(size=(1, n, 5)), rng.random((1, n))
    return lambda: shield.actions(pos, logits, prio)


def _coordinate_calls(n: int, rng: np.random.Generator):
    """Two calls on the shield's map and agents with random moves and priorities: one agent (the
    most crowded view) settling from the claims in its 11x11 view, and the batched resolution."""
    from sim.coordinate import resolve, resolve_one

    side = max(20, int(np.ceil(np.sqrt(4 * n / 0.9))))
    grid = rng.random((side, side)) < 0.1
    free = np.argwhere(~grid)
    pos = free[rng.permutation(len(free))[:n]][None]
    acts, prio = rng.integers(0, 5, size=(1, n)), rng.random((1, n))
    view = [np.abs(pos[0] - p).max(-1) <= 5 for p in pos[0]]
    me = int(np.argmax([v.sum() for v in view]))
    claims = [(j, *pos[0, j], int(acts[0, j]), float(prio[0, j])) for j in np.flatnonzero(view[me])]
    return (lambda: resolve_one(me, claims)), (lambda: resolve(grid[None], pos, acts, prio))


def _learn_call(rng: np.random.Generator):
    """One agent's learn_distance on its own distance map of a 20x20 map with 10 % obstacles."""
    from sim.distance import distance_maps, learn_distance

    grid = rng.random((20, 20)) < 0.1
    free = np.argwhere(~grid)
    pos, goal = free[rng.permutation(len(free))[:2]]
    dist = distance_maps(grid, goal[None])[None]
    moves = rng.random((1, 1, 5)) < 0.5
    return lambda: learn_distance(dist, pos[None, None], moves, np.array([[False]]))


def eval_skip(model, episodes: int) -> list[dict]:
    """Wall time of whole evaluation batches, finished episodes stepped vs skipped (same results)."""
    from models.policy import PicoPolicy
    from sim.env import BatchEnv
    from sim.evaluate import load_suite
    from sim.paths import benchmarks_dir

    rows = []
    for cell in ("8agents_density0", "16agents_density0"):
        insts = [i for _, i in load_suite([benchmarks_dir() / "20x20" / cell], episodes)]
        out = {}
        for skip in (False, True):
            env = BatchEnv(insts, "pico", 256)
            pol = PicoPolicy(model)
            rng = np.random.default_rng(0)
            pol.reset(env, rng)
            t0 = time.perf_counter()
            while not env.done.all():
                if skip:
                    a = pol.act(env, rng)
                else:
                    obs, gv = env.observe()
                    a = pol.step(obs, gv, env.pos, env.goals)
                env.step(a)
            out[skip] = (time.perf_counter() - t0, env.records())
        same = out[False][1] == out[True][1]
        rows.append({"cell": cell, "episodes": len(insts), "stepped_s": out[False][0], "skipped_s": out[True][0],
                     "same_results": same})
        print(f"  eval {cell} x {len(insts)}: finished stepped {out[False][0]:6.2f} s, skipped "
              f"{out[True][0]:6.2f} s ({out[False][0] / out[True][0]:.1f}x), same results: {same}")
    return rows
