"""Lifelong operation: the LoRR 2024 parser, task streams and assigners, the lifelong loop, the CLI."""
import json

import numpy as np
import pytest

from models.planners import register
from pico_ros.cli import main
from sim.distance import DistanceCache
from sim.generate import GenConfig, generate
from sim.lifelong import (LifelongEnv, TaskRules, free_neighbours, generated_env, lorr_env, redispatches, run_lifelong,
                          task_swaps, working_cap)
from sim.lorr import LorrError, load_lorr
from sim.movingai import load_instance, save_instance
from sim.paths import shared_dir
from sim.planners import GreedyPolicy
from sim.registry import make_planner
from sim.tasks import FifoAssigner, GoalStream, GreedyAssigner, ListStream, make_assigner

register()  # the learned planners (the pico CLI does this)

MAP = "type octile\nheight 3\nwidth 4\nmap\n.E..\n.@S.\n...T\n"


def write_instance(d, map_text=MAP, agents="# version for LoRR 2024\n2\n0\n3\n",
                   tasks="# version for LoRR 2024\n3\n1,6\n10\n8,9,4\n", **spec):
    d.mkdir(parents=True, exist_ok=True)
    (d / "m.map").write_text(map_text)
    (d / "a.agents").write_text(agents)
    (d / "t.tasks").write_text(tasks)
    js = {"mapFile": "m.map", "agentFile": "a.agents", "teamSize": 2, "taskFile": "t.tasks",
          "numTasksReveal": 1, "version": "2024 LoRR", **spec}
    (d / "i.json").write_text(json.dumps(js))
    return d / "i.json"


def test_parser_exact_values(tmp_path):
    inst = load_lorr(write_instance(tmp_path))
    assert inst.grid.tolist() == [[False, False, False, False], [False, True, False, False],
                                  [False, False, False, True]]
    assert inst.endpoints.sum() == 1 and inst.endpoints[0, 1] and inst.cells[1, 2] == "S"
    assert inst.starts.tolist() == [[0, 0], [0, 3]]
    assert [t.tolist() for t in inst.tasks] == [[[0, 1], [1, 2]], [[2, 2]], [[2, 0], [2, 1], [1, 0]]]
    assert (inst.team_size, inst.num_tasks_reveal, inst.pool_size) == (2, 1.0, 2)
    assert load_lorr(tmp_path / "i.json", n_agents=1).starts.tolist() == [[0, 0]]


@pytest.mark.parametrize("kw, where, text", [
    ({"map_text": MAP.replace(".E..", ".X..")}, "m.map:5:", "unknown cell character 'X' at column 1"),
    ({"map_text": MAP.replace("width 4", "width 5")}, "m.map:5:", "row 0 has 4 cells, header says width 5"),
    ({"agents": "2\n0\n"}, "a.agents:3:", "header says 2 agents, found 1 lines"),
    ({"agents": "2\n0\n5\n"}, "a.agents:3:", "agent 1: cell 5 (row 1, col 1) is an obstacle"),
    ({"agents": "2\n0\n0\n"}, "a.agents:3:", "agent 1 starts on cell 0, as agent 0 does"),
    ({"agents": "two\n0\n"}, "a.agents:1:", "expected the agent count"),
    ({"tasks": "1\n1,12\n"}, "t.tasks:2:", "task 0: cell 12 outside the 4x3 map"),
    ({"tasks": "1\n1,,2\n"}, "t.tasks:2:", "task 0: expected a cell index"),
    ({"tasks": "1\n11\n"}, "t.tasks:2:", "task 0: cell 11 (row 2, col 3) is an obstacle"),
    ({"tasks": "0\n"}, "t.tasks:1:", "no tasks"),
    ({"teamSize": "2"}, "i.json:1:", "teamSize must be an integer, got '2'"),
    ({"numTasksReveal": 0}, "i.json:1:", "numTasksReveal > 0"),
])
def test_parser_errors_are_one_clear_line(tmp_path, kw, where, text):
    spec = {k: v for k, v in kw.items() if k in ("teamSize", "numTasksReveal")}
    files = {k: v for k, v in kw.items() if k not in spec}
    with pytest.raises(LorrError) as e:
        load_lorr(write_instance(tmp_path, **files, **spec))
    msg = str(e.value)
    assert where in msg and text in msg and "\n" not in msg


def test_parser_missing_key_file_and_bad_json(tmp_path):
    p = write_instance(tmp_path)
    spec = json.loads(p.read_text())
    del spec["taskFile"]
    p.write_text(json.dumps(spec))
    with pytest.raises(LorrError, match="missing key 'taskFile'"):
        load_lorr(p)
    p.write_text("{")
    with pytest.raises(LorrError, match=r"i.json:1: not JSON"):
        load_lorr(p)
    p = write_instance(tmp_path / "b", mapFile="nope.map")
    with pytest.raises(FileNotFoundError, match="mapFile .*nope.map not found"):
        load_lorr(p)
    with pytest.raises(ValueError, match="asked for 3 agents"):
        load_lorr(write_instance(tmp_path / "c"), n_agents=3)


def test_parser_reads_the_shipped_instances():
    try:
        root = shared_dir() / "benchmarks" / "lorr2024" / "warehouse.domain"
    except FileNotFoundError:
        pytest.skip("no shared benchmarks")
    inst = load_lorr(root / "warehouse_small_r2_100.json")
    assert inst.grid.shape == (33, 57) and len(inst.starts) == 100 and len(inst.tasks) == 100_000
    assert inst.pool_size == 200 and inst.starts[0].tolist() == list(divmod(1395, 57))
    assert inst.tasks[0].tolist() == [list(divmod(1271, 57)), list(divmod(886, 57))]


def test_greedy_assigner_exact():
    """3x3 open grid. Agent 0 at (0,0), agent 2 at (2,2); agent 1 is busy. Pool in reveal order:
    task 5 [(2,1)], task 7 [(0,1), (0,2)], task 9 [(1,0)]. Agent 0: costs 3, 1+1=2, 1 -> task 9;
    agent 2: 1, 2+2=4, (9 taken) -> task 5."""
    grid = np.zeros((3, 3), dtype=bool)
    pos = np.array([[0, 0], [1, 1], [2, 2]])
    pool = {5: np.array([[2, 1]]), 7: np.array([[0, 1], [0, 2]]), 9: np.array([[1, 0]])}
    dist = DistanceCache(grid)
    assert GreedyAssigner().assign(np.array([0, 2]), pos, pool, dist) == {0: 9, 2: 5}
    # equal costs go to the task revealed first; agents beyond the pool stay free
    pool = {3: np.array([[0, 1]]), 4: np.array([[1, 0]])}
    assert GreedyAssigner().assign(np.array([0, 1, 2]), pos, pool, dist) == {0: 3, 1: 4}
    assert FifoAssigner().assign(np.array([0, 2]), pos, pool, dist) == {0: 3, 2: 4}


class Scripted:
    """A policy that plays fixed (B, N) actions, then stays."""

    def __init__(self, actions):
        self.actions, self.k = list(actions), 0

    def reset(self, env, rng):
        self.k = 0

    def act(self, env, rng):
        a = self.actions[self.k] if self.k < len(self.actions) else [0] * env.n_agents
        self.k += 1
        return np.array([a])


def test_lifelong_loop_exact_counts():
    """One agent in a 1x5 corridor, tasks [(0,2),(0,4)], [(0,0)] (then the file again), pool 1,
    greedy moves: errands reached at steps 2, 4 (task 0 done, latency 4), 8 (task 1), 10 (task 2's
    first errand)."""
    grid = np.zeros((1, 5), dtype=bool)
    stream = ListStream([np.array([[0, 2], [0, 4]]), np.array([[0, 0]])], pool_size=1)
    env = LifelongEnv(grid, np.array([[0, 0]]), stream, GreedyAssigner(), steps=10)
    assert env.goals.tolist() == [[[0, 2]]] and env.board.task.tolist() == [0]
    rec = run_lifelong(GreedyPolicy(), env, np.random.default_rng(0))
    assert env.board.log == [(2, 0, 0, 0), (4, 0, 0, 1), (8, 0, 1, 0), (10, 0, 2, 0)]
    want = {"steps": 10, "tasks_finished": 2, "errands_finished": 4, "throughput": 0.2, "mean_task_latency": 4.0,
            "longest_wait": 0, "longest_errand": 4, "CA": 0, "CO": 0}
    assert {k: rec[k] for k in want} == want
    assert env.board.task.tolist() == [2] and env.goals.tolist() == [[[0, 4]]]


def test_lifelong_waits_and_blocked_errands():
    """Agent 1 sits on agent 0's only way; agent 0's wait and open errand grow to the end; an agent
    that finishes with an empty pool keeps its cell as its goal."""
    grid = np.zeros((1, 4), dtype=bool)
    stream = ListStream([np.array([[0, 3]]), np.array([[0, 1]])], pool_size=2, wrap=False)
    env = LifelongEnv(grid, np.array([[0, 0], [0, 2]]), stream, FifoAssigner(), steps=6)
    # agent 0 (task 0, to (0,3)) steps onto (0,1), agent 1's errand (task 1), then both stay
    rec = run_lifelong(Scripted([[1, 0]] + [[0, 0]] * 5), env, np.random.default_rng(0))
    assert env.board.log == []
    assert rec["longest_wait"] == 6 and rec["longest_errand"] == 6 and rec["tasks_finished"] == 0
    assert np.isnan(rec["mean_task_latency"])
    env = LifelongEnv(grid, np.array([[0, 2], [0, 0]]), ListStream([np.array([[0, 3]])], 1, wrap=False),
                      FifoAssigner(), steps=3)
    rec = run_lifelong(Scripted([[1, 0]]), env, np.random.default_rng(0))
    assert rec["tasks_finished"] == 1 and env.board.task.tolist() == [-1, -1]
    assert env.goals.tolist() == [[[0, 3], [0, 0]]]
    assert rec["longest_wait"] == 0


def test_free_neighbours_exact():
    grid = np.array([[0, 0, 1], [0, 0, 0]], dtype=bool)
    assert free_neighbours(grid).tolist() == [[2, 2, 2], [2, 3, 1]]  # (an obstacle cell counts too)


@pytest.mark.parametrize("f, want", [(0, 7), (0.0, 7), (0.2, 2), (0.34, 3), (0.01, 1), (1, 10), (1.0, 10)])
def test_working_cap_exact(f, want):
    """A fraction of the 10 free cells of a 2x6 map with 2 walls, rounded, at least 1; 0: all 7 agents."""
    grid = np.zeros((2, 6), dtype=bool)
    grid[0, :2] = True
    assert working_cap(f, grid, 7) == want


@pytest.mark.parametrize("f", [-0.1, 1.5, float("nan"), float("inf"), True, "0.2", None])
def test_working_cap_refuses_what_is_not_a_fraction(f):
    with pytest.raises(ValueError, match="max_working must be a number from 0 to 1"):
        working_cap(f, np.zeros((2, 2), dtype=bool), 2)


def test_a_capped_stream_keeps_the_other_agents_idle_where_they_stand():
    """A 1x6 corridor, 3 agents, a cap of 1 (0.2 x 6 free cells). At the start agents 0 and 2 stand
    on dead ends (1 free neighbour), agent 1 between two free cells: the room goes to the narrowest
    cell, ties in id order, so agent 0 gets the task. Agent 1, idle, is moved right by a step and
    its goal moves with it (it does not come back). When agent 0 finishes on (0, 1) (2 free
    neighbours), agent 2, still on its dead end, takes the next task."""
    grid = np.zeros((1, 6), dtype=bool)
    stream = ListStream([np.array([[0, 1]]), np.array([[0, 0]])], pool_size=2)
    env = LifelongEnv(grid, np.array([[0, 0], [0, 3], [0, 5]]), stream, FifoAssigner(), steps=3, tasks=TaskRules(max_working=0.2))
    assert env.board.cap == 1 and env.board.task.tolist() == [0, -1, -1]
    assert env.goals[0].tolist() == [[0, 1], [0, 3], [0, 5]]
    env.step(np.array([[0, 1, 0]]))  # agent 1 steps east; agent 0 stays
    assert env.goals[0].tolist() == [[0, 1], [0, 4], [0, 5]] and env.board.task.tolist() == [0, -1, -1]
    env.step(np.array([[1, 0, 0]]))  # agent 0 reaches (0, 1): task 0 done, agent 2 takes task 1
    assert env.board.tasks_finished == 1 and env.board.task.tolist() == [-1, -1, 1]
    assert env.goals[0].tolist() == [[0, 1], [0, 4], [0, 0]]


def test_the_cap_holds_in_a_long_pibt_run(small_map):
    """PIBT's pushes move idle agents about: still never more than the cap hold tasks, and every
    idle agent's goal is its cell; without a cap every agent works (the pool is as large as the team)."""
    m, s = small_map
    env = generated_env(m, s, 10, 3, 200, tasks=TaskRules(max_working=0.02))
    assert 1 <= env.board.cap < 10
    rng, held, pol = np.random.default_rng(5), [], make_planner("pibt", {})
    pol.reset(env, rng)
    while not env.done.all():
        env.step(pol.act(env, rng))
        held.append(int((env.board.task >= 0).sum()))
        idle = env.board.task < 0
        assert (env.goals[0][idle] == env.pos[0][idle]).all()
    assert max(held) == env.board.cap and env.board.tasks_finished > 0
    assert generated_env(m, s, 10, 3, 5).board.cap == 10


def _swaps(pos, goals, tradable, idle, stood, grid=np.zeros((1, 6), dtype=bool)):
    return task_swaps(np.array(pos), np.array(goals), np.array(tradable), np.array(idle), np.array(stood),
                      DistanceCache(grid))


def test_task_swaps_exact():
    """A 1x6 corridor. Head-on (0 at col 1 for col 4, 1 at col 2 for col 0): the swap takes the
    pair from 3 + 2 to 1 + 2 steps. Following one another (goals cols 4 and 3) it would not
    shorten them (3 + 1 against 2 + 2): no trade. An idle neighbour nearer the errand takes the
    task. A task past its first errand, an agent that moved, an idle agent behind: no trade."""
    head_on = ([[0, 1], [0, 2]], [[0, 4], [0, 0]])
    assert _swaps(*head_on, [True, True], [False, False], [True, False]) == [(0, 1)]
    assert _swaps(*head_on, [True, True], [False, False], [False, True]) == [(1, 0)]
    assert _swaps(*head_on, [True, True], [False, False], [False, False]) == []
    assert _swaps(*head_on, [True, False], [False, False], [True, True]) == []  # 1's first errand is behind it
    assert _swaps([[0, 1], [0, 2]], [[0, 4], [0, 3]], [True, True], [False, False], [True, True]) == []
    assert _swaps([[0, 1], [0, 2]], [[0, 4], [0, 2]], [True, False], [False, True], [True, False]) == [(0, 1)]
    assert _swaps([[0, 1], [0, 0]], [[0, 4], [0, 0]], [True, False], [False, True], [True, False]) == []


def test_task_swaps_take_the_largest_gain_and_each_agent_once():
    """A 3x3 room, agent 0 in the middle for (0, 0): its idle neighbour north (gain 1) loses to the
    head-on agent west, bound for (1, 2) (gain 2 + 2 - 1 - 1 = 2). Agent 2, traded already, is not
    traded again by agent 3 behind it."""
    grid = np.zeros((3, 3), dtype=bool)
    pos = [[1, 1], [0, 1], [1, 0], [2, 0]]
    goals = [[0, 0], [0, 1], [1, 2], [0, 0]]
    got = _swaps(pos, goals, [True, False, True, True], [False, True, False, False], [True, False, True, True],
                 grid)
    assert got == [(0, 2)]


def test_a_traded_task_keeps_its_bookkeeping():
    """Two agents head-on in a 1x6 corridor, both waiting: after one step of stays they trade.
    Each task keeps its assignment step and errand age and goes on to be finished by the other
    agent; the trades count in the record."""
    grid = np.zeros((1, 6), dtype=bool)
    stream = ListStream([np.array([[0, 5]]), np.array([[0, 0]])], pool_size=2)
    env = LifelongEnv(grid, np.array([[0, 2], [0, 3]]), stream, FifoAssigner(), steps=8, tasks=TaskRules(swap_tasks=True))
    assert env.board.task.tolist() == [0, 1] and env.goals[0].tolist() == [[0, 5], [0, 0]]
    env.step(np.array([[0, 0]]))
    assert env.board.task.tolist() == [1, 0] and env.goals[0].tolist() == [[0, 0], [0, 5]]
    assert env.board.assigned_at.tolist() == [0, 0] and env.board.wait.tolist() == [0, 0] and env.board.trades == 1
    for _ in range(2):
        env.step(np.array([[3, 1]]))  # west, east
    assert env.board.tasks_finished == 2 and env.record()["task_trades"] == 1
    env2 = LifelongEnv(grid, np.array([[0, 2], [0, 3]]), ListStream([np.array([[0, 5]]), np.array([[0, 0]])], 2),
                       FifoAssigner(), steps=8)
    env2.step(np.array([[0, 0]]))
    assert env2.board.task.tolist() == [0, 1] and env2.record()["task_trades"] == 0


def test_redispatches_exact():
    """A free 3x7 floor. Agent 0 (row 0, col 0, bound for (0, 6): 6 steps) hands its task to idle
    agent 2 (1 step away) and goes idle; agent 1 (7 steps) then gets idle agent 3 (2 steps), not
    agent 2, who holds a task now; agent 4 (1 step from its errand) keeps its task: no idle agent
    is 2 steps nearer; agent 5 ((1, 1) for (0, 0), 2 steps) hands it to agent 0, idle since the
    first handover and standing on it (0 + 2 <= 2)."""
    grid = np.zeros((3, 7), dtype=bool)
    pos = np.array([[0, 0], [1, 0], [0, 5], [2, 6], [2, 2], [1, 1]])
    goals = np.array([[0, 6], [0, 6], [0, 5], [2, 6], [2, 3], [0, 0]])
    blocked = np.array([True, True, False, False, True, True])
    idle = np.array([False, False, True, True, False, False])
    got = redispatches(pos, goals, blocked, idle, DistanceCache(grid))
    assert got == [(0, 2), (1, 3), (5, 0)]
    assert idle.tolist() == [False, False, True, True, False, False]  # (the caller's array is left alone)
    # equidistant idle agents: the lowest id
    tie = redispatches(np.array([[0, 0], [0, 4], [1, 3]]), np.array([[0, 3], [0, 0], [0, 0]]),
                       np.array([True, False, False]), np.array([False, True, True]), DistanceCache(grid))
    assert tie == [(0, 1)]
    # an idle agent 1 step nearer (2 steps from the errand, against 3): only margin 1 hands it on
    near = (np.array([[2, 2], [0, 5]]), np.array([[2, 5], [0, 0]]), np.array([True, False]), np.array([False, True]))
    assert redispatches(*near, DistanceCache(grid)) == []
    assert redispatches(*near, DistanceCache(grid), margin=1) == [(0, 1)]


def test_redispatches_skip_an_idle_agent_that_cannot_reach_the_errand():
    """A wall splits a 3x5 floor: the idle agent behind it is nearer as the crow flies, never by BFS."""
    grid = np.zeros((3, 5), dtype=bool)
    grid[:, 2] = True
    pos, goals = np.array([[0, 0], [0, 3]]), np.array([[2, 1], [0, 3]])
    assert redispatches(pos, goals, np.array([True, False]), np.array([False, True]), DistanceCache(grid)) == []
    assert redispatches(np.array([[0, 0], [2, 0]]), goals, np.array([True, False]), np.array([False, True]),
                        DistanceCache(grid)) == [(0, 1)]


def test_a_redispatched_task_keeps_its_bookkeeping():
    """A 1x8 corridor with room for one working agent (0.1 x 8 cells): agent 0 in the dead end is
    offered the task (col 7) first; waiting one step, it hands the task to idle agent 1 at col 6,
    who finishes it one step later; the task keeps its assignment step and errand age."""
    grid = np.zeros((1, 8), dtype=bool)
    stream = ListStream([np.array([[0, 7]]), np.array([[0, 0]])], pool_size=1)
    env = LifelongEnv(grid, np.array([[0, 0], [0, 6]]), stream, FifoAssigner(), steps=8,
                      tasks=TaskRules(max_working=0.1, redispatch=True))
    assert env.board.cap == 1 and env.board.task.tolist() == [0, -1]
    env.step(np.array([[0, 0]]))
    assert env.board.task.tolist() == [-1, 0] and env.goals[0].tolist() == [[0, 0], [0, 7]]
    assert env.board.assigned_at.tolist() == [0, 0] and env.board.goal_since.tolist() == [0, 0] and env.board.wait.tolist() == [0, 0]
    env.step(np.array([[0, 1]]))  # agent 1 east onto col 7
    rec = env.record()
    assert rec["tasks_finished"] == 1 and rec["task_handovers"] == 1 and rec["task_trades"] == 0
    assert env.board.latencies == [2] and env.board.log == [(2, 1, 0, 0)]
    plain = LifelongEnv(grid, np.array([[0, 0], [0, 6]]), ListStream([np.array([[0, 7]])], 1), FifoAssigner(),
                        steps=8, tasks=TaskRules(max_working=0.1))
    plain.step(np.array([[0, 0]]))
    assert plain.board.task.tolist() == [0, -1] and plain.record()["task_handovers"] == 0


def test_task_rules_check_and_record_themselves():
    """TaskRules is the one setting of the cap, trades and handovers: it refuses a bad cap, records
    plain values for the JSON, and warns about handovers without a cap (no agent idles then)."""
    assert TaskRules(0.3, 1, 0).record() == {"max_working": 0.3, "swap_tasks": True, "redispatch": False}
    assert not TaskRules().any() and TaskRules(redispatch=True).any()
    for bad in (float("nan"), -0.1, 1.5, True):
        with pytest.raises(ValueError, match="max_working must be a number from 0 to 1"):
            TaskRules(bad)
    assert TaskRules(redispatch=True).note().startswith("--redispatch without --max-working")
    assert TaskRules(0.3, redispatch=True).note() == TaskRules(swap_tasks=True).note() == ""


def test_handovers_come_before_trades():
    """A 1x8 corridor, room for one working agent: agent 0 (col 1, bound for col 7) waits a step.
    Trades alone pass its task to idle agent 1 beside it (one step nearer); with handovers too, the
    task goes first to idle agent 2 at col 6, the nearest anywhere, and no trade follows."""
    grid = np.zeros((1, 8), dtype=bool)
    got = {}
    for tasks in (TaskRules(0.1, swap_tasks=True), TaskRules(0.1, swap_tasks=True, redispatch=True)):
        env = LifelongEnv(grid, np.array([[0, 1], [0, 2], [0, 6]]), ListStream([np.array([[0, 7]])], 1),
                          FifoAssigner(), steps=4, tasks=tasks)
        assert env.board.task.tolist() == [0, -1, -1]
        env.step(np.array([[0, 0, 0]]))
        got[tasks.redispatch] = (env.board.task.tolist(), env.board.trades, env.board.handovers)
    assert got == {False: ([-1, 0, -1], 1, 0), True: ([-1, -1, 0], 0, 1)}


@pytest.mark.parametrize("tasks", [TaskRules(0.05), TaskRules(0.05, swap_tasks=True), TaskRules(0.05, redispatch=True),
                                   TaskRules(0.05, swap_tasks=True, redispatch=True)])
def test_trades_keep_every_task_with_one_agent_in_a_long_pibt_run(small_map, tasks):
    """PIBT with a cap and trades or handovers: every held task is held once, idle agents stand on
    their goals, a task past its first errand never changes hands, and each rule acts here."""
    m, s = small_map
    env = generated_env(m, s, 10, 3, 200, tasks=tasks)
    rng, pol = np.random.default_rng(5), make_planner("pibt", {})
    pol.reset(env, rng)
    holder = {}  # task -> agent, for tasks past their first errand
    while not env.done.all():
        env.step(pol.act(env, rng))
        held = env.board.task[env.board.task >= 0]
        assert len(set(held.tolist())) == len(held) <= env.board.cap
        idle = env.board.task < 0
        assert (env.goals[0][idle] == env.pos[0][idle]).all()
        for a in np.flatnonzero((env.board.task >= 0) & (env.board.errand > 0)).tolist():
            assert holder.setdefault(int(env.board.task[a]), a) == a
    rec = env.record()
    assert (rec["task_trades"] > 0) == tasks.swap_tasks and (rec["task_handovers"] > 0) == tasks.redispatch


def test_trades_leave_a_task_alone_once_its_first_errand_is_reached():
    """A 1x6 corridor: agent 0 reaches the first of its task's two errands (col 3, then col 5) and
    stands head-on with agent 1 (col 4, bound for col 0), who waits. A swap would shorten the pair
    by 2 steps, but a task whose first errand is done stays with its agent (the LoRR rule)."""
    grid = np.zeros((1, 6), dtype=bool)
    stream = ListStream([np.array([[0, 3], [0, 5]]), np.array([[0, 0]])], pool_size=2)
    env = LifelongEnv(grid, np.array([[0, 2], [0, 4]]), stream, FifoAssigner(), steps=8, tasks=TaskRules(swap_tasks=True))
    env.step(np.array([[1, 0]]))  # agent 0 east onto its first errand, agent 1 waits
    assert env.board.errand.tolist() == [1, 0] and env.board.wait.tolist() == [0, 1]
    env.step(np.array([[0, 0]]))
    assert env.board.task.tolist() == [0, 1] and env.goals[0].tolist() == [[0, 5], [0, 0]] and env.board.trades == 0


def test_goal_stream_seeded_on_the_largest_region():
    grid = np.zeros((4, 4), dtype=bool)
    grid[:, 1] = True  # column 0 (4 cells) | columns 2..3 (8 cells)
    s1, s2 = (GoalStream(grid, np.array([[0, 3]]), 1, np.random.default_rng(5)) for _ in range(2))
    a = [s1.next()[1][0].tolist() for _ in range(50)]
    assert a == [s2.next()[1][0].tolist() for _ in range(50)]
    assert all(c >= 2 for _, c in a) and len({tuple(x) for x in a}) == 8
    with pytest.raises(ValueError, match="agent 0 starts at .* outside the map's largest connected region"):
        GoalStream(grid, np.array([[0, 0]]), 1, np.random.default_rng(5))


@pytest.fixture(scope="module")
def small_map(tmp_path_factory):
    inst = generate(GenConfig(12, 0.1, 10), np.random.default_rng(4))
    return save_instance(inst, tmp_path_factory.mktemp("ll"), "m12")


@pytest.mark.parametrize("planner", ["pibt", "greedy"])
def test_generated_goals_deterministic_by_seed(small_map, planner):
    m, s = small_map
    recs = []
    for seed in (1, 1, 2):
        env = generated_env(m, s, 10, seed, steps=40)
        recs.append((run_lifelong(make_planner(planner, {}), env, np.random.default_rng([seed, 10])), env.board.log))
    strip = [({k: v for k, v in r.items() if k not in ("wall_s", "cpu_s", "agent_steps_per_s")}, log) for r, log in recs]
    assert strip[0] == strip[1] and strip[0] != strip[2]
    assert strip[0][0]["errands_finished"] == len(strip[0][1]) > 0


FLEET = {"preset": "fleet"}


def test_pico_follows_new_goals(small_map):
    """The learned pipeline in a lifelong run: after a goal change its distance map is the new
    goal's (fresh: the learnt raises are dropped) and mh_0 counts from where the agent stands."""
    from sim.distance import distance_maps

    m, s = small_map
    env = generated_env(m, s, 10, 0, steps=30)
    pol = make_planner("pico", FLEET)
    rng = np.random.default_rng(0)
    pol.reset(env, rng)
    changes = 0
    while not env.done.all():
        before = env.goals.copy()
        env.step(pol.act(env, rng))
        changed = np.flatnonzero((env.goals[0] != before[0]).any(-1))
        if len(changed):
            changes += 1
            pos = env.pos.copy()
            pol.follow_goals(env.grid, env.pos, env.goals)
            fresh = distance_maps(env.grid[0], env.goals[0, changed])
            assert np.array_equal(pol.dist[0, changed], fresh)
            assert (pol.mh0[0, changed] == np.abs(pos[0, changed] - env.goals[0, changed]).sum(-1)).all()
    assert changes > 0 and env.board.tasks_finished > 0 and env.counts["CA"][0] == 0


def test_cli_lifelong_lorr_and_generated(tmp_path, small_map, capsys):
    p = write_instance(tmp_path / "inst")
    out = tmp_path / "r.json"
    assert main(["eval", "--lifelong", "--steps", "12", "--lorr", str(p), "--planner", "pibt", "--quiet",
                 "--json", str(out)]) == 0
    table = capsys.readouterr().out
    assert "pibt" in table and "thru/step" in table
    cell = json.loads(out.read_text())["cells"][0]
    for k in ("tasks_finished", "errands_finished", "throughput", "mean_task_latency", "longest_wait", "CA", "CO"):
        assert k in cell
    assert cell["agents"] == 2 and cell["pool"] == 2 and cell["assigner"] == "greedy"
    m, s = small_map
    assert main(["eval", "--lifelong", "--steps", "10", "--map", str(m), "--scen", str(s), "--agents", "4", "8",
                 "--planner", "greedy", "--quiet", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert [c["agents"] for c in res["cells"]] == [4, 8] and res["lifelong"]
    assert [(c["max_working"], c["working_cap"], c["swap_tasks"], c["task_trades"], c["redispatch"],
             c["task_handovers"]) for c in res["cells"]] == [(0.0, 4, False, 0, False, 0), (0.0, 8, False, 0, False, 0)]
    assert main(["eval", "--lifelong", "--steps", "10", "--map", str(m), "--scen", str(s), "--agents", "8",
                 "--planner", "greedy", "--quiet", "--max-working", "0.05", "--swap-tasks", "--redispatch",
                 "--json", str(out)]) == 0
    free = int((~load_instance(m, s, 8).grid).sum())
    cell = json.loads(out.read_text())["cells"][0]
    assert cell["working_cap"] == round(0.05 * free) == 7 and cell["swap_tasks"] is True and cell["redispatch"] is True
    assert "note: --redispatch without --max-working" not in capsys.readouterr().err
    assert main(["eval", "--lifelong", "--steps", "2", "--map", str(m), "--scen", str(s), "--agents", "4",
                 "--planner", "greedy", "--quiet", "--redispatch"]) == 0
    assert "pico eval: note: --redispatch without --max-working: no agent is idle" in capsys.readouterr().err
    assert main(["eval", "--lifelong", "--lorr", str(p), "--planner", "pibt", "--quiet", "--max-working", "1.5"]) == 1
    assert "max_working must be a number from 0 to 1 (a fraction of the free cells), got 1.5" in capsys.readouterr().err
    assert main(["eval", "--lifelong", "--lorr", str(p), "--planner", "odrmstar", "--quiet"]) == 1
    assert "lifelong runs need a planner that acts every step" in capsys.readouterr().err
    assert main(["eval", "--lifelong", "--map", str(m), "--planner", "pibt", "--quiet"]) == 1
    assert "needs --scen" in capsys.readouterr().err
    assert main(["eval", "--planner", "pibt", "--quiet"]) == 1
    assert "give --suite" in capsys.readouterr().err
    assert main(["eval", "--planner", "pibt", "--suite", str(m.parent), "--quiet", "--swap-tasks"]) == 1
    assert "--max-working, --swap-tasks and --redispatch are options of --lifelong runs" in capsys.readouterr().err


def test_plot_throughput_curve(tmp_path, small_map):
    from PIL import Image

    m, s = small_map
    out = tmp_path / "r.json"
    assert main(["eval", "--lifelong", "--steps", "8", "--map", str(m), "--scen", str(s), "--agents", "2", "6",
                 "--planner", "greedy", "--planner", "pibt", "--quiet", "--json", str(out)]) == 0
    png = tmp_path / "curve.png"
    assert main(["plot", str(out), "--out", str(png)]) == 0
    assert Image.open(png).size[0] > 300
    assert main(["plot", str(out), "--metric", "SR", "--out", str(png)]) == 1


def test_reveal_counts_held_tasks_as_the_start_kit():
    """numTasksReveal x teamSize = 2 with 2 agents: the kit reveals until 2 tasks are unfinished
    (both held after the first assignment, the pool is empty); "unassigned" keeps 2 in the pool."""
    grid = np.zeros((1, 6), dtype=bool)
    tasks = [np.array([[0, k]]) for k in range(6)]
    kit = LifelongEnv(grid, np.array([[0, 0], [0, 5]]), ListStream(tasks, 2), GreedyAssigner(), steps=5)
    assert kit.board.task.tolist() == [0, 1] and list(kit.board.pool) == []
    other = LifelongEnv(grid, np.array([[0, 0], [0, 5]]), ListStream(tasks, 2), GreedyAssigner(), steps=5,
                        reveal="unassigned")
    other.step(np.array([[1, 3]]))  # (refilled before each assignment)
    assert other.board.task.tolist() == [0, 1] and list(other.board.pool) == [2, 3]
    kit.step(np.array([[0, 0]]))  # agent 0 stands on task 0's cell: done; one task revealed, taken
    assert kit.board.tasks_finished == 1 and kit.board.task.tolist() == [2, 1] and list(kit.board.pool) == []
    kit.step(np.array([[1, 3]]))
    assert kit.board.task.tolist() == [2, 1] and list(kit.board.pool) == []
    with pytest.raises(ValueError, match="unknown reveal rule"):
        LifelongEnv(grid, np.array([[0, 0]]), ListStream(tasks, 2), GreedyAssigner(), steps=5, reveal="x")


@pytest.mark.parametrize("opts", [{"preset": "paper", "shield": True}, {"preset": "paper"}])
def test_learned_shield_and_paper_settings_in_lifelong_runs(small_map, opts):
    """The shield's distance maps and ages follow the new goals too (no collision, tasks done)."""
    m, s = small_map
    env = generated_env(m, s, 6, 0, steps=40)
    pol = make_planner("pico", opts)
    rec = run_lifelong(pol, env, np.random.default_rng(0))
    if opts.get("shield"):
        pol.follow_goals(env.grid, env.pos, env.goals)  # (the goals given after the last step)
        assert rec["CA"] == 0 and np.array_equal(pol.shield.goals, env.goals)
        from sim.distance import distance_maps
        assert np.array_equal(pol.shield.dist[0], distance_maps(env.grid[0], env.goals[0]))
    assert rec["errands_finished"] > 0


def test_bench_lifelong_smoke(tmp_path, capsys):
    p = write_instance(tmp_path)
    assert main(["bench", "lifelong", "--instance", str(p), "--agents", "1", "2", "--steps", "3", "--parts"]) == 0
    out = capsys.readouterr().out
    rows = [ln.split() for ln in out.splitlines() if ln.startswith(("pico ", "pibt "))]
    assert [(r[0], r[1]) for r in rows] == [("pico", "1"), ("pico", "2"), ("pibt", "1"), ("pibt", "2")]
    assert "rest (network, glue)" in out and all(float(r[3]) > 0 for r in rows)


def test_bench_lifelong_async_smoke(tmp_path, capsys):
    """--async: the learned planner in the asynchronous world, decisions counted, the parts split."""
    p = write_instance(tmp_path)
    assert main(["bench", "lifelong", "--async", "--instance", str(p), "--agents", "1", "2", "--steps", "3",
                 "--parts"]) == 0
    out = capsys.readouterr().out
    rows = [ln.split() for ln in out.splitlines() if ln.startswith("pico ")]
    assert [r[1] for r in rows] == ["1", "2"] and all(float(r[2]) > 0 and float(r[3]) > 0 for r in rows)
    assert "holding rule" in out and "transport" in out and "task board" in out


def _arrival_runs():
    from hypothesis import strategies as st

    return st.tuples(st.integers(0, 10**6), st.integers(1, 6), st.sampled_from([0.0, 0.1, 0.3]),
                     st.sampled_from(["greedy", "fifo"]), st.booleans(), st.booleans())


def test_the_board_driven_by_arrivals_keeps_its_invariants():
    """TaskBoard.arrived, as the asynchronous world and the monitor drive it, with random moves:
    no task is held twice, the cap holds, idle agents' goals are where they stand, no resting
    agent is left standing on an errand it holds, and every errand was reached where its agent
    stood. With trades and handovers (TaskBoard.stood, for an agent that did not move, which settles
    the board as an arrival does) a task past its first errand never changes hands."""
    from hypothesis import given, settings

    from sim.lifelong import TaskBoard

    @settings(max_examples=60, deadline=None, derandomize=True)
    @given(_arrival_runs())
    def check(run):
        seed, n, cap, assigner, swap, redispatch = run
        rng = np.random.default_rng(seed)
        events = zip(rng.integers(n, size=40), rng.integers(5, size=40), rng.random(40) < 0.7)
        grid = np.zeros((4, 5), bool)
        grid[1, 1:4] = True
        free = np.argwhere(~grid)
        pos = free[rng.permutation(len(free))[:n]].copy()
        spots = free[rng.permutation(len(free))[:3]]  # few errand cells: errands on an agent's own cell are common
        tasks = [[tuple(spots[k]) for k in rng.integers(3, size=rng.integers(1, 3))] for _ in range(30)]
        board = TaskBoard(grid, n, ListStream(tasks, max(1, n // 2)), make_assigner(assigner), "ongoing",
                          TaskRules(cap, swap, redispatch))
        board.reset(pos)
        resting = np.ones(n, bool)
        board.arrived(None, pos, resting, 0.0)
        t = 0.0
        for who, step, rest in events:
            a = int(who)
            d = [(0, 0), (0, 1), (1, 0), (0, -1), (-1, 0)][step]
            nxt = pos[a] + d
            moved = (0 <= nxt).all() and (nxt < grid.shape).all() and not grid[tuple(nxt)] and \
                not any((pos[b] == nxt).all() for b in range(n) if b != a)
            if moved:
                pos[a] = nxt
            resting[a] = True
            others = [b for b in range(n) if b != a]
            if others and not rest:
                resting[others[0]] = False  # one agent is on its way somewhere
            t += 0.5
            logged = len(board.log)
            started = {int(board.task[b]): b for b in range(n) if board.task[b] >= 0 and board.errand[b] > 0}
            if moved:
                board.arrived(a, pos, resting, t)
            else:
                board.stood(a, pos, resting, t)
            for k, b in started.items():
                assert board.task[b] == k or k not in board.errands  # kept, or finished
            held = board.task[board.task >= 0]
            assert len(set(held.tolist())) == len(held) <= board.cap
            idle = board.task < 0
            assert (board.goals[idle] == pos[idle]).all()
            assert not (resting & ~idle & (board.goals == pos).all(-1)).any()
            for when, b, k, e in board.log[logged:]:
                assert when == int(t) and resting[b] and tasks[k % len(tasks)][e] == tuple(pos[b])
            assert board.tasks_finished <= board.errands_finished == len(board.log)

    check()
