"""The asynchronous world (sim/async_exec.py) and `pico eval --async`: no vertex conflict and no swap
in the occupancy intervals, whatever the durations, stalls, latencies and losses."""
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sim.async_exec as async_exec
from sim.async_exec import Decider, RandomDecider, run_episode
from sim.instance import Instance
from sim.occupancy import interval_conflicts, overlaps
from sim.paths import benchmarks_dir
from sim.settings import AsyncSettings, SettingsError

BENCH = benchmarks_dir() / "20x20"


class East(Decider):
    """Every agent always wants to go east, with a random precedence per decision: a crowd."""

    def reset(self, grid, starts, goals, rng):
        self.rng = rng

    def decide(self, agent, cell, goal, view):
        return 1, float(self.rng.random()), None


@st.composite
def instances(draw_):
    side = draw_(st.integers(3, 7))
    rng = np.random.default_rng(draw_(st.integers(0, 10**6)))
    grid = rng.random((side, side)) < draw_(st.sampled_from([0.0, 0.15, 0.3]))
    free = np.argwhere(~grid)
    if len(free) < 2:
        grid[:] = False
        free = np.argwhere(~grid)
    n = draw_(st.integers(1, max(1, min(8, len(free) // 2))))
    cells = free[rng.permutation(len(free))[: 2 * n]]
    return Instance(grid, cells[:n], cells[n:])


worlds = st.builds(AsyncSettings, jitter=st.sampled_from([0.0, 0.2, 0.5]), stall_prob=st.sampled_from([0.0, 0.02, 0.3]),
                   stall_max=st.integers(1, 5), loss=st.sampled_from([0.0, 0.05, 0.3, 0.7]),
                   latency_s=st.sampled_from([0.01, 0.05, 0.6]), beat_s=st.sampled_from([0.1, 0.25, 1.0]),
                   patience_s=st.sampled_from([0.3, 1.0]))


def check_intervals(rec, inst):
    """Each agent's intervals chain: starts at its start cell at 0, neighbouring cells, ordered."""
    for i, held in enumerate(rec["occupancy"]):
        assert held[0][:3] == [int(inst.starts[i][1]), int(inst.starts[i][0]), 0.0]
        for (x0, y0, a0, a1), (x1, y1, b0, b1) in zip(held, held[1:]):
            assert abs(x0 - x1) + abs(y0 - y1) == 1 and a0 <= b0 <= a1 <= b1


@settings(max_examples=60, deadline=None)
@given(instances(), worlds, st.sampled_from(["random", "east"]), st.integers(0, 2**32 - 1))
def test_no_vertex_conflict_and_no_swap_ever(inst, world, name, seed):
    decider = RandomDecider() if name == "random" else East()
    rec = run_episode(inst, decider, world, 20, np.random.default_rng(seed))
    assert overlaps(rec["occupancy"]) == []
    assert (rec["VC"], rec["SW"], rec["NM"]) == (0, 0, 0)
    assert rec["CA"] == 0 and rec["moves"] <= rec["TM"]
    check_intervals(rec, inst)


def test_without_the_rule_agents_collide(monkeypatch):
    """The property above can fail: granting every claim at once gives conflicts."""
    monkeypatch.setattr(async_exec, "blocker", lambda *a, **k: None)
    total = {"VC": 0, "SW": 0}
    for s in range(4):
        rng = np.random.default_rng(s)
        free = np.argwhere(np.ones((5, 5), bool))[rng.permutation(25)[:20]]
        inst = Instance(np.zeros((5, 5), bool), free[:10], free[10:])
        rec = run_episode(inst, RandomDecider(), AsyncSettings(), 20, np.random.default_rng(s))
        for k in total:
            total[k] += rec[k]
        assert bool(overlaps(rec["occupancy"])) == bool(rec["VC"] + rec["SW"])
    assert total["VC"] > 0 and total["SW"] > 0


def test_the_waiters_index_mirrors_the_claims(monkeypatch):
    """A sender wakes the claims waiting on it from AsyncWorld.waiters: before every send, each
    agent's waiters are exactly the claims waiting on it, in the order of `claiming`."""
    send, seen = async_exec.AsyncWorld.send, []

    def checked(world, i):
        for j in range(world.n):
            want = [k for k, (w, _) in world.claiming.items() if w == j]
            assert sorted(world.waiters[j], key=world.claim_order.__getitem__) == want
        seen.append(len(world.claiming))
        send(world, i)

    monkeypatch.setattr(async_exec.AsyncWorld, "send", checked)
    rng = np.random.default_rng(3)
    free = np.argwhere(np.ones((5, 5), bool))[rng.permutation(25)[:20]]
    inst = Instance(np.zeros((5, 5), bool), free[:10], free[10:])
    run_episode(inst, East(), AsyncSettings(loss=0.2), 15, np.random.default_rng(3))
    assert max(seen) >= 3 and len(seen) > 100  # a crowd: several claims waited at once


def test_interval_conflicts_of_planted_intervals():
    swap = [[[0, 0, 0, 1.5], [1, 0, 1, 3]], [[1, 0, 0, 1.4], [0, 0, 1.1, 3]]]
    assert interval_conflicts(swap) == {"VC": 0, "SW": 1, "NM": 0}
    vertex = [[[0, 0, 0, 3]], [[1, 0, 0, 1.5], [0, 0, 1, 3]]]
    assert interval_conflicts(vertex) == {"VC": 1, "SW": 0, "NM": 0}
    handover = [[[0, 0, 0, 2.0], [1, 0, 1, 3]], [[0, 1, 0, 2.0], [0, 0, 2.0, 3]]]
    assert interval_conflicts(handover) == {"VC": 0, "SW": 0, "NM": 1}
    gap = [[[0, 0, 0, 2.0], [1, 0, 1, 3]], [[0, 1, 0, 2.05], [0, 0, 2.05, 3]]]
    assert interval_conflicts(gap) == {"VC": 0, "SW": 0, "NM": 0}


def test_deterministic_by_seed_and_all_at_goal_is_success():
    inst = Instance(np.zeros((6, 6), bool), np.array([[0, 0], [5, 5], [0, 5]]), np.array([[0, 0], [5, 5], [0, 5]]))
    rec = run_episode(inst, RandomDecider(), AsyncSettings(), 10, np.random.default_rng(0))
    assert (rec["SR"], rec["MS"], rec["moves"]) == (100.0, 0.0, 0)
    inst = Instance(np.zeros((6, 6), bool), np.array([[0, 0], [5, 5], [2, 2]]), np.array([[1, 1], [4, 4], [3, 3]]))
    a = run_episode(inst, RandomDecider(), AsyncSettings(loss=0.2), 30, np.random.default_rng(7))
    b = run_episode(inst, RandomDecider(), AsyncSettings(loss=0.2), 30, np.random.default_rng(7))
    assert a == b and a["counts"]["lost"] > 0
    c = run_episode(inst, RandomDecider(), AsyncSettings(loss=0.2), 30, np.random.default_rng(8))
    assert c["occupancy"] != a["occupancy"]


def test_async_settings_are_checked():
    assert AsyncSettings().min_move_s == pytest.approx(0.8)
    for bad in ({"loss": 1.5}, {"jitter": 1.0}, {"move_s": 0}, {"stall_max": 0}, {"beat_s": float("nan")},
                {"stall_prob": "x"}):
        with pytest.raises(SettingsError):
            AsyncSettings(**bad)
    assert AsyncSettings(move_s=2).move_s == 2.0


def test_pico_eval_async_smoke(tmp_path, capsys):
    """The shipped model in the asynchronous world, 2 episodes of the 8-agent cell, 5 % loss."""
    from pico_ros.cli import main

    out = tmp_path / "async.json"
    args = ["eval", "--planner", "pico", "--suite", str(BENCH / "8agents_density0.1"), "--per-cell", "2", "--async",
            "--async-loss", "0.05", "--max-steps", "64", "--quiet", "--json", str(out)]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "asynchronous execution: move_s 1.0" in text and "secs" in text
    res = json.loads(out.read_text())
    assert res["mode"] == "async" and res["async"]["loss"] == 0.05
    (cell,) = res["cells"]
    assert cell["episodes"] == 2 and cell["VC"] == 0 and cell["SW"] == 0
    for r in cell["records"]:
        assert overlaps(r["occupancy"]) == [] and r["counts"]["lost"] > 0 and r["moves"] > 0
    assert cell["SR"] == 100.0  # these two episodes are easy: the shipped model solves them in lock-step too
    assert main(args[:-2] + ["--delay-prob", "0.02"]) == 1
    assert "--async has its own delays" in capsys.readouterr().err
    assert main(["eval", "--planner", "odrmstar", "--suite", str(BENCH / "8agents_density0.1"), "--async"]) == 1
    assert "no asynchronous form" in capsys.readouterr().err


def test_view_of_keeps_the_reports_within_the_radius():
    from sim.async_exec import view_of
    from sim.holding import Report

    heard = [(j, Report(j, 0, 0.0, cell), None) for j, cell in ((1, (5, 5)), (2, (7, 6)), (3, (8, 8)), (4, (2, 5)))]
    assert [j for j, _, _ in view_of((5, 5), heard, 2)] == [1, 2]
    assert [j for j, _, _ in view_of((5, 5), heard, 3)] == [1, 2, 3, 4]


# --- lifelong (a TaskBoard drives the goals) ---------------------------------------------------


class TowardGoal(Decider):
    """Along the row toward the goal (one-row maps), else stay."""

    def decide(self, agent, cell, goal, view):
        return (0 if goal[1] == cell[1] else 1 if goal[1] > cell[1] else 3), 0.0, None


def _board(grid, tasks, starts, pool=1, rules=None):
    from sim.lifelong import TaskBoard, TaskRules
    from sim.tasks import ListStream, make_assigner

    board = TaskBoard(grid, len(starts), ListStream(tasks, pool, wrap=False), make_assigner("fifo"), "ongoing",
                      rules or TaskRules())
    board.reset(np.array(starts))
    return board


def test_lifelong_errands_come_on_arrival():
    """One agent on a 1x6 row, moves of exactly 1 s from t = 0.25 (the first beat): it reaches (0, 2)
    at 2.25 s (board time 2), then (0, 0) at 4.25 s (time 4); then it idles where it stands."""
    grid = np.zeros((1, 6), bool)
    board = _board(grid, [[(0, 2)], [(0, 0)]], [(0, 0)])
    inst = Instance(grid, np.array([[0, 0]]), np.array([[0, 0]]))
    world = AsyncSettings(jitter=0.0, stall_prob=0.0)
    rec = run_episode(inst, TowardGoal(), world, 10, np.random.default_rng(0), board)
    assert board.log == [(2, 0, 0, 0), (4, 0, 1, 0)]
    assert (rec["tasks_finished"], rec["errands_finished"], rec["moves"], rec["steps"]) == (2, 2, 4, 10)
    assert rec["throughput"] == 0.2 and rec["mean_task_latency"] == 2.0 and rec["longest_wait"] == 1
    assert board.task.tolist() == [-1] and board.goals.tolist() == [[0, 0]]
    assert (rec["VC"], rec["SW"]) == (0, 0) and "SR" not in rec


def test_lifelong_an_errand_on_the_agents_own_cell_is_done_at_once():
    """An errand handed to an agent resting on that cell (at the start, or the next task's first
    errand where the last one ended) is done then, as the lock-step board finds it at the next
    step; without that the agent would stand on its goal with the task for ever."""
    grid = np.zeros((1, 6), bool)
    inst = Instance(grid, np.array([[0, 0]]), np.array([[0, 0]]))
    world = AsyncSettings(jitter=0.0, stall_prob=0.0)
    board = _board(grid, [[(0, 0)], [(0, 2)], [(0, 2)]], [(0, 0)])
    rec = run_episode(inst, TowardGoal(), world, 10, np.random.default_rng(0), board)
    assert board.log == [(0, 0, 0, 0), (2, 0, 1, 0), (2, 0, 2, 0)]
    assert (rec["tasks_finished"], rec["moves"], rec["longest_wait"]) == (3, 2, 1)


def test_lifelong_cap_and_no_conflicts_with_the_shipped_model():
    """Twelve agents of the shipped model on a 10x10 map with generated goals under a cap of 4
    working: never more than 4 hold a task, no overlapping intervals, the same run twice."""
    from models.async_agents import make_agents
    from sim.lifelong import TaskBoard, TaskRules
    from sim.tasks import GoalStream, make_assigner

    rng = np.random.default_rng(3)
    grid = rng.random((10, 10)) < 0.1
    free = np.argwhere(~grid)
    starts = free[rng.permutation(len(free))[:12]]

    def run(seed):
        board = TaskBoard(grid, 12, GoalStream(grid, starts, 12, np.random.default_rng(5)), make_assigner("fifo"),
                          "unassigned", TaskRules(max_working=4 / len(free)))
        board.reset(starts)
        held = []
        real = board.refill_and_assign

        def watched(pos, t):
            got = real(pos, t)
            held.append(int((board.task >= 0).sum()))
            return got

        board.refill_and_assign = watched
        rec = run_episode(Instance(grid, starts, starts), make_agents({"preset": "fleet"}), AsyncSettings(), 40,
                          np.random.default_rng(seed), board)
        return rec, held, board

    rec, held, board = run(0)
    assert board.cap == 4 and max(held) == 4 and rec["tasks_finished"] > 0
    assert overlaps(rec["occupancy"]) == [] and (rec["VC"], rec["SW"]) == (0, 0)
    again, _, _ = run(0)
    assert again == rec


class FirstStays(TowardGoal):
    """Agent 0 never moves; the others go along the row toward their goal."""

    def decide(self, agent, cell, goal, view):
        return (0, 0.0, None) if agent == 0 else super().decide(agent, cell, goal, view)


def test_lifelong_a_stuck_agent_hands_its_task_to_the_idle_one_nearer():
    """Handovers without a global tick: agent 0 holds the one task (the cap is 1) and stays for
    its first decision at 0.25 s, 6 cells from the errand; idle agent 1 stands 1 cell from it, so
    the task goes to agent 1 (TaskBoard.stood), which drives there in 1 s (board time 1). Then
    agent 0 gets the next task, 3 cells away with agent 1 as far: it keeps it."""
    from sim.lifelong import TaskRules

    grid = np.zeros((1, 8), bool)
    starts = [(0, 0), (0, 5)]
    board = _board(grid, [[(0, 6)], [(0, 3)]], starts, rules=TaskRules(max_working=1 / 8, redispatch=True))
    assert board.task.tolist() == [0, -1]
    inst = Instance(grid, np.array(starts), np.array(starts))
    rec = run_episode(inst, FirstStays(), AsyncSettings(jitter=0.0, stall_prob=0.0), 6, np.random.default_rng(0), board)
    assert board.log == [(1, 1, 0, 0)] and board.handovers == 1 and board.trades == 0
    assert board.task.tolist() == [1, -1] and board.goals.tolist() == [[0, 3], [0, 6]]
    assert (rec["tasks_finished"], rec["moves"], rec["VC"], rec["SW"]) == (1, 1, 0, 0)


def test_lifelong_a_task_handed_to_an_agent_on_its_errand_is_done_at_once():
    """The idle agent the task goes to stands on the errand: it is done at the handover (board
    time 0), with no move; without that it would stand there with the task for ever."""
    from sim.lifelong import TaskRules

    grid = np.zeros((1, 8), bool)
    starts = [(0, 0), (0, 6)]
    board = _board(grid, [[(0, 6)]], starts, rules=TaskRules(max_working=1 / 8, redispatch=True))
    inst = Instance(grid, np.array(starts), np.array(starts))
    rec = run_episode(inst, FirstStays(), AsyncSettings(jitter=0.0, stall_prob=0.0), 4, np.random.default_rng(0), board)
    assert board.log == [(0, 1, 0, 0)] and board.handovers == 1
    assert (rec["tasks_finished"], rec["moves"]) == (1, 0)


def test_lifelong_neighbours_trade_without_a_global_tick():
    """Trades: agent 0 stays 3 cells short of its errand at the row's end, with idle agent 1
    beside it, 1 cell nearer: agent 1 takes the task (a gain of 1) and goes."""
    from sim.lifelong import TaskRules

    grid = np.zeros((1, 5), bool)
    starts = [(0, 1), (0, 2)]
    board = _board(grid, [[(0, 4)]], starts, rules=TaskRules(max_working=1 / 5, swap_tasks=True))
    assert board.task.tolist() == [0, -1]
    inst = Instance(grid, np.array(starts), np.array(starts))
    rec = run_episode(inst, FirstStays(), AsyncSettings(jitter=0.0, stall_prob=0.0), 5, np.random.default_rng(0), board)
    assert board.trades == 1 and board.handovers == 0 and board.log == [(2, 1, 0, 0)]
    assert (rec["tasks_finished"], rec["moves"], rec["VC"], rec["SW"]) == (1, 2, 0, 0)


def test_pico_eval_async_lifelong_smoke(tmp_path, capsys):
    """`pico eval --async --lifelong` on a LoRR instance: a JSON cell with the task metrics and the
    physical conflicts (0), marked async; trades and handovers run too."""
    from pico_ros.cli import main

    lorr = benchmarks_dir().parent / "lorr2024" / "warehouse.domain" / "warehouse_small_r2_100.json"
    out = tmp_path / "al.json"
    args = ["eval", "--async", "--lifelong", "--steps", "20", "--lorr", str(lorr), "--agents", "20",
            "--planner", "pico", "--quiet", "--json", str(out)]
    assert main(args) == 0
    assert "VC" in capsys.readouterr().out
    res = json.loads(out.read_text())
    (cell,) = res["cells"]
    assert res["mode"] == "async" and res["lifelong"] and cell["agents"] == 20 and cell["steps"] == 20
    assert cell["errands_finished"] > 0 and (cell["VC"], cell["SW"]) == (0, 0)
    assert overlaps(cell["occupancy"]) == []
    assert main(args[:-2] + ["--swap-tasks", "--redispatch", "--max-working", "0.01"]) == 0  # (TaskBoard.stood)
    capsys.readouterr()
    assert main(args[:-2] + ["--preset", "warehouse"]) == 1  # its push needs a tick: refused, not left out
    assert "needs a global tick" in capsys.readouterr().err
