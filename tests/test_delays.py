"""Delays, safe execution and physical safety (sim/delays.py, sim/safety.py, sim/occupancy.py):
the exact stall schedule by seed; the hold rule, exact and batched == per agent; no conflict of
any kind under delays with it on (and conflicts without it); the metrics and the occupancy
validator on planted trajectories; `pico eval --delay-prob` end to end."""
import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pico_ros.cli import main
from sim.actions import DELTAS, EAST, NORTH, SOUTH, STAY, WEST
from sim.delays import DelayConfig, draw
from sim.env import BatchEnv
from sim.instance import Instance
from sim.occupancy import conflicts, intervals, overlaps
from sim.planners import GreedyPolicy, RandomPolicy
from sim.safety import SafeExecution, hold, hold_one, reach
from tests.test_export import random_instance


class Constant:
    """Every agent asks for the same action every tick."""

    def __init__(self, action):
        self.action = action

    def reset(self, env, rng):
        pass

    def act(self, env, rng):
        return np.full((env.batch, env.n_agents), self.action)


class Planted:
    """A Generator stand-in that returns planted draws: `late[t]` the agents whose move at tick t
    is late, by `extra[t]` ticks."""

    def __init__(self, late: dict, n: int):
        self.late, self.n, self.t = late, n, 0

    def random(self, n):
        u = np.ones(n)
        u[list(self.late.get(self.t, {}))] = 0.0
        return u

    def integers(self, lo, hi, n):
        e = np.ones(n, dtype=np.int64)
        for i, k in self.late.get(self.t, {}).items():
            e[i] = k
        self.t += 1
        return e


def run(env, planner, rng=None, safe=False):
    rng = rng or np.random.default_rng(0)
    planner = SafeExecution(planner) if safe else planner
    planner.reset(env, rng)
    while not env.done.all():
        env.step(planner.act(env, rng))
    return env.records()


# ---- the delay model --------------------------------------------------------------------------

def test_stall_schedule_is_exact_by_seed():
    corridor = Instance(np.zeros((2, 12), bool), [[0, 0], [1, 0]], [[0, 11], [1, 11]])
    env = BatchEnv([corridor], max_steps=12, delays=DelayConfig(0.3, 3), delay_rngs=[np.random.default_rng(5)],
                   trace=True)
    busy = []
    for _ in range(12):
        busy.append(env.busy[0].tolist())
        env.step([[EAST, EAST]])
    # default_rng(5)'s draws make these moves late: tick 1 both (by 1 and 2 ticks), tick 6 agent 1
    # (by 2), tick 7 agent 0 (by 1), tick 10 agent 1 (by 2); agent 1's late draw at tick 2 falls on
    # a busy tick and is not used
    assert [p[0, :, 1].tolist() for p in env.trace] == [
        [0, 0], [1, 1], [1, 1], [2, 1], [3, 2], [4, 3], [5, 4], [6, 4], [6, 4], [7, 5], [8, 6], [9, 6], [10, 6]]
    assert [i for i, b in enumerate(busy) if b[0]] == [2, 8]
    assert [i for i, b in enumerate(busy) if b[1]] == [2, 3, 7, 8, 11]
    # the same draws, read off the documented formula
    g = np.random.default_rng(5)
    late = [draw([g], 2, DelayConfig(0.3, 3)) for _ in range(12)]
    assert late[1][0][0].tolist() == [True, True] and late[1][1][0].tolist() == [1, 2]
    # the schedule does not depend on what the agents do: an agent that waits draws the same
    env2 = BatchEnv([corridor], max_steps=12, delays=DelayConfig(0.3, 3), delay_rngs=[np.random.default_rng(5)],
                    trace=True)
    env2.step([[STAY, STAY]])
    for _ in range(11):
        env2.step([[EAST, EAST]])
    # tick 1's draws still hold: 0 late by 1 (arrives at 3), 1 late by 2 (arrives at 4)
    assert [p[0, :, 1].tolist() for p in env2.trace][:7] == [[0, 0], [0, 0], [0, 0], [1, 0], [2, 1], [3, 2], [4, 3]]


def test_no_delay_is_the_lock_step_world():
    insts = [random_instance(s, side=8, n=6) for s in range(3)]
    a = BatchEnv(insts, max_steps=20)
    b = BatchEnv(insts, max_steps=20, delays=DelayConfig(0.0, 5), delay_rngs=None, trace=True)
    ra, rb = run(a, RandomPolicy()), run(b, RandomPolicy())
    for x, y in zip(ra, rb):
        assert {k: x[k] for k in x} == {k: y[k] for k in x}
        assert {"VC", "SW", "NM", "occupancy"} <= set(y)


def test_delay_config_is_checked():
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="probability"):
            DelayConfig(bad, 5)
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="max"):
            DelayConfig(0.1, bad)
    with pytest.raises(ValueError, match="Generator"):
        BatchEnv([random_instance(0, side=6, n=2)], delays=DelayConfig(0.1, 2))


def test_a_follower_behind_a_late_leader_collides_unless_it_holds_its_cell():
    # 0 at (0,1) and 1 at (0,0) both drive east; 0's first move is late by 2 ticks
    train = Instance(np.zeros((1, 6), bool), [[0, 1], [0, 0]], [[0, 5], [0, 4]])

    def env():
        return BatchEnv([train], max_steps=12, delays=DelayConfig(0.5, 2), delay_rngs=[Planted({0: {0: 2}}, 2)],
                        trace=True)
    lock = run(env(), Constant(EAST))[0]
    # 1 followed at tick 0 and stood on 0's cell at tick 1 (VC), drove on and 0 entered (2,0) as
    # 1 left it (NM); 1 then overtook 0 and the two block each other's goals
    assert (lock["VC"], lock["SW"], lock["NM"], lock["SR"]) == (1, 0, 1, 0.0)
    assert overlaps(lock["occupancy"]) == [(1, 0, 1, 0, 0, 2), (2, 0, 1, 0, 2, 3)]
    safe = run(env(), Constant(EAST), safe=True)[0]
    assert (safe["VC"], safe["SW"], safe["NM"]) == (0, 0, 0) and overlaps(safe["occupancy"]) == []
    assert safe["SR"] == 100.0 and safe["MS"] == 7
    # 0 holds (1,0) until it has driven off at 3, and 1 starts entering it only then
    assert safe["occupancy"][0] == [[1, 0, 0, 3], [2, 0, 2, 4], [3, 0, 3, 5], [4, 0, 4, 6], [5, 0, 5, 7]]
    assert safe["occupancy"][1] == [[0, 0, 0, 4], [1, 0, 3, 5], [2, 0, 4, 6], [3, 0, 5, 7], [4, 0, 6, 7]]


# ---- the hold rule -------------------------------------------------------------------------------

OPEN = np.zeros((3, 4), dtype=bool)


def one(grid, pos, actions, busy=None, dest=None, silent=None, prec=None):
    n = len(pos)
    busy = np.zeros(n, bool) if busy is None else np.asarray(busy)
    dest = np.asarray(pos) if dest is None else np.asarray(dest)
    return hold(np.asarray(grid)[None], np.array(pos)[None], np.array(actions)[None], busy[None], dest[None],
                None if silent is None else np.array(silent)[None],
                None if prec is None else np.array(prec, float)[None])[0].tolist()


def test_hold_rule_exact():
    # no following: the leader is still on its cell when the move would start
    assert one(OPEN, [(0, 1), (0, 0)], [EAST, EAST]) == [EAST, STAY]
    # the claim: the higher precedence, then the lower id
    assert one(OPEN, [(0, 0), (0, 2)], [EAST, WEST]) == [EAST, STAY]
    assert one(OPEN, [(0, 0), (0, 2)], [EAST, WEST], prec=[0.1, 0.9]) == [STAY, WEST]
    # a busy agent's destination is taken, and its own action ignored
    assert one(OPEN, [(0, 0), (1, 1)], [EAST, EAST], busy=[False, True], dest=[(0, 0), (0, 1)]) == [STAY, STAY]
    # a silent agent could be anywhere within its radius, over free cells
    grid = OPEN.copy()
    grid[1, 2] = True
    assert one(grid, [(0, 0), (2, 3)], [EAST, STAY], silent=[0, 2]) == [EAST, STAY]  # (0,1) 3+ moves away
    assert one(grid, [(0, 0), (2, 3)], [EAST, STAY], silent=[0, 4]) == [STAY, STAY]
    # moves into obstacles and off the map are the world's to refuse
    assert one(grid, [(0, 2), (2, 0)], [SOUTH, SOUTH]) == [SOUTH, SOUTH]
    assert reach(grid, (2, 3), 2) == {(2, 3), (2, 2), (1, 3), (0, 3), (2, 1)}


@st.composite
def scenes(draw_):
    h, w = draw_(st.integers(2, 7)), draw_(st.integers(2, 7))
    grid = np.array(draw_(st.lists(st.booleans(), min_size=h * w, max_size=h * w)), bool).reshape(h, w)
    grid[0, 0] = False
    free = np.argwhere(~grid)
    n = draw_(st.integers(1, len(free)))
    pos = free[draw_(st.permutations(range(len(free))))[:n]]
    acts = np.array(draw_(st.lists(st.integers(0, 4), min_size=n, max_size=n)))
    kind = draw_(st.lists(st.sampled_from(["idle", "idle", "busy", "silent"]), min_size=n, max_size=n))
    busy = np.array([k == "busy" for k in kind])
    dest = np.array([p + DELTAS[draw_(st.integers(1, 4))] if b else p for p, b in zip(pos, busy)])
    dest = np.clip(dest, 0, [h - 1, w - 1])
    silent = np.array([draw_(st.integers(1, 3)) if k == "silent" else 0 for k in kind])
    prec = np.array(draw_(st.lists(st.sampled_from([0.0, 1.0, 2.0]), min_size=n, max_size=n)))
    return grid, pos, acts, busy, dest, silent, prec


@settings(max_examples=300, deadline=None)
@given(scenes())
def test_hold_one_equals_the_batched_rule(scene):
    grid, pos, acts, busy, dest, silent, prec = scene
    batched = one(grid, pos, acts, busy, dest, silent, prec)
    idle = [i for i in range(len(pos)) if not busy[i] and not silent[i]]
    claims = [(i, *pos[i].tolist(), int(acts[i]), float(prec[i])) for i in idle]
    for i in range(len(pos)):
        if i not in idle:
            assert batched[i] == STAY
            continue
        b = [(j, pos[j].tolist(), dest[j].tolist()) for j in range(len(pos)) if busy[j]]
        s = [(j, pos[j].tolist(), int(silent[j])) for j in range(len(pos)) if silent[j]]
        assert hold_one(i, grid, claims, b, s) == batched[i], i


@st.composite
def instances(draw_):
    side = draw_(st.integers(3, 8))
    rng = np.random.default_rng(draw_(st.integers(0, 10**6)))
    grid = rng.random((side, side)) < draw_(st.sampled_from([0.0, 0.15, 0.3]))
    free = np.argwhere(~grid)
    n = draw_(st.integers(1, max(1, min(12, len(free) // 2))))
    if len(free) < 2:
        grid[:] = False
        free = np.argwhere(~grid)
    cells = free[rng.permutation(len(free))[: 2 * n]]
    return Instance(grid, cells[:n], cells[n:])


@settings(max_examples=60, deadline=None)
@given(instances(), st.sampled_from([0.1, 0.3, 0.6]), st.integers(1, 4), st.sampled_from(["random", "greedy", "east"]),
       st.integers(0, 2**32 - 1))
def test_safe_execution_never_conflicts_under_delays(inst, prob, k, name, seed):
    planner = {"random": RandomPolicy(), "greedy": GreedyPolicy(), "east": Constant(EAST)}[name]
    rng = np.random.default_rng(seed)
    env = BatchEnv([inst], max_steps=25, delays=DelayConfig(prob, k), delay_rngs=rng.spawn(1), trace=True)
    rec = run(env, planner, rng, safe=True)[0]
    assert (rec["VC"], rec["SW"], rec["NM"]) == (0, 0, 0)
    assert overlaps(rec["occupancy"]) == []


def test_without_the_rule_delays_make_conflicts():
    """The property above can fail: the same planners without the rule collide under delays."""
    total = 0
    for s in range(6):
        rng = np.random.default_rng(s)
        env = BatchEnv([random_instance(s, side=6, n=10, density=0.0)], max_steps=25,
                       delays=DelayConfig(0.3, 3), delay_rngs=rng.spawn(1), trace=True)
        rec = run(env, GreedyPolicy(), rng)[0]
        total += rec["VC"] + rec["SW"]
        assert bool(overlaps(rec["occupancy"])) == bool(rec["VC"] + rec["SW"] + rec["NM"])
    assert total > 0


def test_the_fleet_setting_is_safe_under_delays():
    from models.policy import PicoPolicy, PolicyConfig
    from sim.settings import PRESETS

    cfg = PolicyConfig(settings=PRESETS["fleet"])
    insts = [random_instance(70 + k, side=10, n=12, density=0.15) for k in range(4)]
    rng = np.random.default_rng(2)
    env = BatchEnv(insts, max_steps=60, delays=DelayConfig(0.2, 5), delay_rngs=rng.spawn(4), trace=True)
    recs = run(env, PicoPolicy(None, cfg), rng, safe=True)
    assert [(r["VC"], r["SW"], r["NM"]) for r in recs] == [(0, 0, 0)] * 4
    assert all(overlaps(r["occupancy"]) == [] for r in recs)
    assert sum(r["moves"] for r in recs) > 0


# ---- metrics and the occupancy validator ---------------------------------------------------------

def test_metrics_and_intervals_of_planted_trajectories():
    # columns of a 1-row world at ticks 0..2: 0 drives east, 1 follows it at zero headway, 2
    # swaps with 3, and 4 drives into the cell where 5 stands
    traj = np.array([[[0, 1], [0, 0], [0, 4], [0, 5], [0, 7], [0, 8]],
                     [[0, 2], [0, 1], [0, 5], [0, 4], [0, 8], [0, 8]],
                     [[0, 2], [0, 1], [0, 5], [0, 4], [0, 8], [0, 8]]])
    assert conflicts(traj) == {"VC": 2, "SW": 1, "NM": 1}
    occ = intervals(traj)
    assert occ[0] == [[1, 0, 0, 1], [2, 0, 0, 2]]
    assert occ[1] == [[0, 0, 0, 1], [1, 0, 0, 2]]
    assert occ[5] == [[8, 0, 0, 2]] and occ[4] == [[7, 0, 0, 1], [8, 0, 0, 2]]
    found = overlaps(occ)
    assert (1, 0, 0, 1, 0, 1) in found  # the zero-headway follow on (1, 0)
    assert (8, 0, 4, 5, 0, 2) in found  # the vertex conflict
    assert len(found) == 4  # plus the swap's two cells
    assert conflicts(traj[:1]) == {"VC": 0, "SW": 0, "NM": 0} and intervals(traj[:1])[0] == [[1, 0, 0, 0]]


def test_validator_catches_a_planted_overlap():
    safe = [[[0, 0, 0, 3], [1, 0, 2, 10]], [[1, 0, 10, 12], [2, 0, 11, 12]]]
    assert overlaps(safe) == []  # touching at 10 is a handover, not an overlap
    planted = [[[0, 0, 0, 3], [1, 0, 2, 10]], [[1, 0, 9.5, 12], [2, 0, 11, 12]]]
    assert overlaps(planted) == [(1, 0, 0, 1, 9.5, 10)]
    with pytest.raises(ValueError, match="ends before"):
        overlaps([[[0, 0, 5, 4]]])


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 6), st.integers(0, 12), st.integers(0, 2**32 - 1))
def test_validator_agrees_with_the_metrics_on_random_walks(n, steps, seed):
    rng = np.random.default_rng(seed)
    pos = rng.integers(0, 3, (n, 2))
    traj = [pos]
    for _ in range(steps):
        pos = np.clip(pos + DELTAS[rng.integers(0, 5, n)], 0, 2)
        traj.append(pos)
    traj = np.array(traj)
    m = conflicts(traj)
    assert min(m.values()) >= 0
    # (with no step at all every interval is the one instant 0: nothing can overlap)
    assert bool(overlaps(intervals(traj))) == (steps > 0 and sum(m.values()) > 0)


# ---- pico eval -------------------------------------------------------------------------------------

def test_pico_eval_with_delays(tmp_path, capsys):
    from sim.generate import GenConfig, generate
    from sim.movingai import save_instance

    rng = np.random.default_rng(4)
    for k in range(3):
        save_instance(generate(GenConfig(8, 0.1, 6), rng), tmp_path / "s" / "6agents_density0.1", f"id{k:02d}")
    out = tmp_path / "r.json"
    args = ["eval", "--planner", "greedy", "--suite", str(tmp_path / "s"), "--quiet", "--delay-prob", "0.3",
            "--delay-max", "3", "--json", str(out)]
    assert main(args) == 0
    table = capsys.readouterr().out
    assert "VC" in table and "SW" in table and "NM" in table
    res = json.loads(out.read_text())
    assert (res["delay_prob"], res["delay_max"], res["safe_execution"]) == (0.3, 3, True)
    cell = res["cells"][0]
    assert (cell["VC"], cell["SW"], cell["NM"]) == (0.0, 0.0, 0.0)
    for r in cell["records"]:
        assert len(r["occupancy"]) == 6 and overlaps(r["occupancy"]) == []
        assert all(iv[2] <= iv[3] <= r["steps"] for a in r["occupancy"] for iv in a)
    main(args[:-1] + [str(tmp_path / "r2.json")])
    assert json.loads((tmp_path / "r2.json").read_text())["cells"] == res["cells"]  # deterministic by seed
    assert main(args[:-4] + ["--no-safe", "--json", str(tmp_path / "r3.json")]) == 0
    assert json.loads((tmp_path / "r3.json").read_text())["safe_execution"] is False
    capsys.readouterr()
    assert main(["eval", "--planner", "greedy", "--suite", str(tmp_path / "s"), "--delay-prob", "2"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["pico eval: delay probability must be in [0, 1], got 2.0"]
