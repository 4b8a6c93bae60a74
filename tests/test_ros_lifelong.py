"""`pico run --lifelong` through the real nodes (the sim node with its task assigner and two
agent processes) equals the batched `pico eval --lifelong` step for step: the positions of every
tick, the errands reached (which agent, which task, when) and the lifelong metrics. The shipped
model and the default preset; deadlines generous, and the test asserts that no fallback fired."""
from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from conftest_ros import ros_domain, ros_environ, ros_launch  # noqa: F401
from models.planners import register
from sim.lifelong import TaskRules, generated_env, lifelong_rng, lorr_env, run_lifelong_cells
from sim.paths import shared_dir
from sim.registry import make_planner

register()

STEPS = 60
COUNTS = ("tasks_finished", "errands_finished", "throughput", "mean_task_latency", "longest_wait",
          "longest_errand", "task_trades", "task_handovers", "CA", "CO", "OOB", "TM", "moves")


def batched(env, seed: int, push: bool = False, options: dict | None = None):
    """The batched lifelong run of `pico eval --lifelong` (sim.lifelong.run_lifelong's loop, the
    planner's generator seeded as run_lifelong_cells seeds it), with the positions per tick."""
    pol = make_planner("pico", options or {"preset": "fleet", **({"push": True} if push else {})})
    rng = lifelong_rng(seed, env.n_agents)
    pol.reset(env, rng)
    paths = [[[c, r] for r, c in env.pos[0].tolist()]]
    while not env.done.all():
        env.step(pol.act(env, rng))
        paths.append([[c, r] for r, c in env.pos[0].tolist()])
    return paths, env.record(), [list(e) for e in env.board.log]


def run_ros(ros_launch, tmp_path, task_args):
    out = tmp_path / "run.json"
    run = ros_launch([sys.executable, "-m", "pico_ros.cli", "run", "--lifelong", "--steps", str(STEPS), *task_args,
                      "--procs", "2", "--json", str(out), "--gif", "", "--logs", str(tmp_path / "logs"),
                      "--timeout", "200", "--phase-deadline", "5", "--cmd-deadline", "20"], "pico_run")
    assert run.wait(240) == 0, run.log()
    return json.loads(out.read_text()), run.log()


def check_equal(res, log, paths, want, errands):
    assert res["lifelong"] and res["steps"] == STEPS
    cell = res["cells"][0]
    rec = cell["records"][0]
    got = rec["paths"]
    assert len(got[0]) == len(paths) == STEPS + 1
    for t in range(len(paths)):  # step for step, with the first differing step in the message
        got_t = [p[t] for p in got]
        assert got_t == paths[t], f"tick {t}: ROS {got_t} != batched {paths[t]}"
    assert rec["errand_log"] == errands
    for k in COUNTS:
        assert cell[k] == want[k], k
    assert want["errands_finished"] > 10  # agents did get and reach new errands
    assert "thru/step" in log and "pico-ros" in log
    # nothing late, lost or dropped: the equality is not luck with fallbacks
    assert rec["ros"]["missing_commands"] == 0 and not rec["ros"]["dropped_commands"]
    assert res["ros"]["agent_fallbacks"] == {} and res["ros"]["dropped_peer_messages"] == {}


def test_ros_lifelong_generated_goals_equals_batched(ros_launch, tmp_path):
    root = shared_dir() / "benchmarks" / "movingai"
    m, s = root / "random-32-32-10.map", root / "random-32-32-10-random-1.scen"
    if not m.exists() or not s.exists():
        pytest.skip(f"{m} not available")
    res, log = run_ros(ros_launch, tmp_path, ["--map", str(m), "--scen", str(s), "--agents", "16", "--seed", "3"])
    paths, want, errands = batched(generated_env(m, s, 16, 3, STEPS), 3)
    check_equal(res, log, paths, want, errands)
    # and the metrics are those `pico eval --lifelong` reports
    ev = run_lifelong_cells("pico", {"preset": "fleet"}, STEPS, seed=3, map_path=m, scen=s, agents=[16])["cells"][0]
    assert {k: res["cells"][0][k] for k in COUNTS} == {k: ev[k] for k in COUNTS}


def test_ros_lifelong_with_push_equals_batched(ros_launch, tmp_path):
    """The same with push: the agents' PIBT over the pushes they hear, in a lifelong run."""
    root = shared_dir() / "benchmarks" / "movingai"
    m, s = root / "random-32-32-10.map", root / "random-32-32-10-random-1.scen"
    if not m.exists() or not s.exists():
        pytest.skip(f"{m} not available")
    res, log = run_ros(ros_launch, tmp_path, ["--map", str(m), "--scen", str(s), "--agents", "16", "--seed", "3",
                                               "--push"])
    assert res["overrides"] == {"push": True}
    paths, want, errands = batched(generated_env(m, s, 16, 3, STEPS), 3, push=True)
    assert paths != batched(generated_env(m, s, 16, 3, STEPS), 3)[0]  # push changed this run
    check_equal(res, log, paths, want, errands)


def test_ros_lifelong_warehouse_preset_equals_batched(ros_launch, tmp_path):
    """The warehouse preset, a random mode: `pico run --lifelong` hands each agent the seed of its
    draws that `pico eval --lifelong` gives it (AgentConfig.draw_seed), so the random priority and
    the crowd-gated push retrace the batched run (crowd 2: 16 agents on a 32x32 map are sparse).
    With a cap of 15 working agents (0.016 x 922 free cells): the sim node's assigner leaves one
    idle, whose goal follows it when pushes move it, as in the batched env; with --redispatch and
    --swap-tasks its blocked agents hand tasks to the idle one and trade with neighbours as the
    batched env's do (4 handovers and 2 trades in 60 ticks)."""
    root = shared_dir() / "benchmarks" / "movingai"
    m, s = root / "random-32-32-10.map", root / "random-32-32-10-random-1.scen"
    if not m.exists() or not s.exists():
        pytest.skip(f"{m} not available")
    opts = {"preset": "warehouse", "push_crowd": 2}
    res, log = run_ros(ros_launch, tmp_path, ["--map", str(m), "--scen", str(s), "--agents", "16", "--seed", "4",
                                               "--preset", "warehouse", "--push-crowd", "2", "--max-working", "0.016",
                                               "--swap-tasks", "--redispatch"])
    assert res["preset"] == "warehouse" and res["overrides"] == {"push_crowd": 2}
    cell = res["cells"][0]
    tasks = TaskRules(max_working=0.016, swap_tasks=True, redispatch=True)
    assert cell["working_cap"] == 15 and all(cell[k] == v for k, v in tasks.record().items())
    env = generated_env(m, s, 16, 4, STEPS, tasks=tasks)
    paths, want, errands = batched(env, 4, options=opts)
    assert env.board.cap == 15 and want["task_trades"] > 0 and want["task_handovers"] > 0
    # other draws (the same goals, the planner seeded 6) make another run: wrong seeds would show
    # (without trades or handovers, at a cap of 9, seed 5 moves these 16 agents as seed 4 does)
    assert paths != batched(generated_env(m, s, 16, 4, STEPS, tasks=tasks), 6, options=opts)[0]
    check_equal(res, log, paths, want, errands)


def test_ros_lifelong_lorr_instance_equals_batched(ros_launch, tmp_path):
    """A tiny LoRR-format instance (8 agents on a 12x12 map, multi-errand tasks, the greedy
    assigner and the start kit's reveal rule)."""
    rng = np.random.default_rng(5)
    h = w = 12
    grid = rng.random((h, w)) < 0.1
    free = [int(k) for k in np.flatnonzero(~grid.ravel())]
    cells = rng.choice(free, size=8 + 3 * 40, replace=False if len(free) >= 128 else True)
    rows = ["".join("@" if grid[r, c] else "." for c in range(w)) for r in range(h)]
    d = tmp_path / "inst"
    d.mkdir()
    (d / "m.map").write_text(f"type octile\nheight {h}\nwidth {w}\nmap\n" + "\n".join(rows) + "\n")
    (d / "a.agents").write_text("8\n" + "\n".join(str(int(c)) for c in cells[:8]) + "\n")
    tasks = [",".join(str(int(c)) for c in rng.choice(free, size=int(rng.integers(1, 4)))) for _ in range(40)]
    (d / "t.tasks").write_text(f"{len(tasks)}\n" + "\n".join(tasks) + "\n")
    js = d / "i.json"
    js.write_text(json.dumps({"mapFile": "m.map", "agentFile": "a.agents", "teamSize": 8, "taskFile": "t.tasks",
                              "numTasksReveal": 1}))
    try:
        env = lorr_env(js, STEPS)
    except ValueError as e:  # (a start outside the largest region would be this seed's problem)
        pytest.fail(f"test instance: {e}")
    paths, want, errands = batched(env, 0)
    res, log = run_ros(ros_launch, tmp_path, ["--lorr", str(js)])
    check_equal(res, log, paths, want, errands)
