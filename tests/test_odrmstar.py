"""ODrM* (sim.odrmstar, compiled core): optimality against an exhaustive joint A* and pymapf's
CBS, the eps bound, conflict-free plans (hypothesis), limits, the eval planner and `pico plan`."""
from __future__ import annotations

import heapq
import itertools
import json
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim.actions import action_between
from sim.generate import place_agents
from sim.instance import Instance
from sim.odrmstar import (ODrMStarConfig, lower_bound, make_planner, odrmstar, plan_many,
                          sequentialize)
from sim.rules import step
from sim.validate import validate_paths

PICO_SAVED = Path(__file__).resolve().parents[2] / "shared" / "benchmarks" / "pico-saved"
MOVES = ((0, 0), (0, 1), (1, 0), (0, -1), (-1, 0))


# ------------------------------------------------------------------ oracles

def _bfs(grid, goal):
    h, w = grid.shape
    d = np.full((h, w), -1, np.int64)
    d[goal] = 0
    q = deque([goal])
    while q:
        r, c = q.popleft()
        for dr, dc in MOVES[1:]:
            rr, cc = r + dr, c + dc
            if 0 <= rr < h and 0 <= cc < w and not grid[rr, cc] and d[rr, cc] < 0:
                d[rr, cc] = d[r, c] + 1
                q.append((rr, cc))
    return d


def has_rotation(s, t) -> bool:
    """Three or more agents each moving into the cell the next one leaves, in a cycle."""
    occ = {p: i for i, p in enumerate(s)}
    for i in range(len(s)):
        cycle, k = [i], i
        while t[k] != s[k] and t[k] in occ and occ[t[k]] not in cycle:
            k = occ[t[k]]
            cycle.append(k)
        if t[k] != s[k] and occ.get(t[k]) == i and len(cycle) >= 3:
            return True
    return False


def joint_astar(inst: Instance, conflicts: str = "primal") -> int | None:
    """Optimal PRIMAL cost by A* over the full joint space (every agent moves at every step):
    1 per agent and step, 0 for staying on one's own goal; no vertex or swap conflict; with
    "no_rotation" no rotation of 3+ agents, with "id_order" no agent follows a higher-id agent
    into the cell it leaves."""
    grid = inst.grid
    starts = tuple(map(tuple, inst.starts.tolist()))
    goals = tuple(map(tuple, inst.goals.tolist()))
    dist = [_bfs(grid, g) for g in goals]
    if any(d[s] < 0 for d, s in zip(dist, starts)):
        return None
    h, w = grid.shape
    nbrs = {(r, c): [(r + dr, c + dc) for dr, dc in MOVES
                     if 0 <= r + dr < h and 0 <= c + dc < w and not grid[r + dr, c + dc]]
            for r in range(h) for c in range(w) if not grid[r, c]}
    heur = lambda s: sum(int(d[p]) for d, p in zip(dist, s))
    n = len(starts)
    best = {starts: 0}
    heap = [(heur(starts), 0, starts)]
    while heap:
        _, g, s = heapq.heappop(heap)
        if g > best[s]:
            continue
        if s == goals:
            return g
        for t in itertools.product(*(nbrs[p] for p in s)):
            if len(set(t)) < n:
                continue
            if any(t[i] == s[j] and (t[j] == s[i] or (conflicts == "id_order" and t[i] != s[i]))
                   for i in range(n) for j in range(i + 1, n)):
                continue
            if conflicts == "no_rotation" and has_rotation(s, t):
                continue
            cost = g + sum(0 if t[i] == s[i] == goals[i] else 1 for i in range(n))
            if cost < best.get(t, 1 << 60):
                best[t] = cost
                heapq.heappush(heap, (cost + heur(t), cost, t))
    return None


def primal_cost(inst: Instance, paths: np.ndarray) -> int:
    """The search objective: 1 per agent and step except staying on one's own goal."""
    stay = (paths[:, 1:] == paths[:, :-1]).all(-1)
    on_goal = (paths[:, 1:] == inst.goals[:, None, :]).all(-1)
    return int((~(stay & on_goal)).sum())


def check_plan(inst: Instance, res, conflicts: str = "primal") -> None:
    """Valid joint paths (sim.validate) of one common length. "id_order" plans run unchanged
    under the id-order `pico` step rules, "no_rotation" plans once sequentialized."""
    joint = validate_paths(inst, res.paths)
    assert joint.shape == res.paths.shape == (inst.n_agents, res.makespan + 1, 2)
    if conflicts == "id_order":
        assert_runs_under_pico(inst, res.paths)
    if conflicts != "primal":
        seq = sequentialize(inst, res.paths)  # the same cells in the same order per agent
        validate_paths(inst, seq)
        assert_runs_under_pico(inst, seq)
        for a in range(inst.n_agents):
            np.testing.assert_array_equal(_visits(seq[a]), _visits(res.paths[a]))


def _visits(path: np.ndarray) -> np.ndarray:
    """The cells of a path with repeats (waits) dropped."""
    keep = np.r_[True, (path[1:] != path[:-1]).any(-1)]
    return path[keep]


def assert_runs_under_pico(inst: Instance, paths: np.ndarray) -> None:
    pos = inst.starts[None].copy()
    for t in range(paths.shape[1] - 1):
        acts = np.array([[action_between(paths[a, t], paths[a, t + 1]) for a in range(inst.n_agents)]])
        pos, _ = step(inst.grid[None], pos, acts, rules="pico")
        np.testing.assert_array_equal(pos[0], paths[:, t + 1])


def grid_of(rows: list[str]) -> np.ndarray:
    return np.array([[ch == "#" for ch in r] for r in rows])


# ------------------------------------------------------------------ exact optima

# (name, rows, starts, goals, optimum for conflicts primal / no_rotation / id_order)
CASES = [
    # two agents swap ends of a corridor with one niche: one ducks in (8 moves + 3)
    ("niche", ["##.##", "....."], [(1, 0), (1, 4)], [(1, 4), (1, 0)], (11, 11, 12)),
    # B sits on its goal in a corridor: it steps into the niche and back (2), A walks by (2)
    ("goal_in_corridor", ["#.#", "..."], [(1, 0), (1, 1)], [(1, 2), (1, 1)], (4, 4, 6)),
    # three agents through a plus-shaped crossing
    ("crossing", ["#.#", "...", "#.#"], [(1, 0), (0, 1), (1, 2)], [(1, 2), (2, 1), (1, 0)], (11, 11, 13)),
    # a follow chain into the free cell of a 2x2: one step each, unless followers wait their turn
    ("chain", ["..", ".."], [(0, 0), (0, 1), (1, 1)], [(0, 1), (1, 1), (1, 0)], (3, 3, 6)),
    # four agents turn a 2x2 block by one cell: a rotation, or a detour through the free column
    ("rotate", ["...", "..."], [(0, 0), (0, 1), (1, 1), (1, 0)], [(0, 1), (1, 1), (1, 0), (0, 0)], (4, 6, 11)),
    # a 1x2 swap is impossible
    ("swap_1x2", [".."], [(0, 0), (0, 1)], [(0, 1), (0, 0)], (None, None, None)),
    # three agents across an empty 6x6: no interaction needed beyond sharing the space
    ("open6", ["......"] * 6, [(0, 0), (0, 5), (5, 0)], [(5, 5), (5, 0), (0, 5)], (30, 30, 30)),
]


@pytest.mark.parametrize("name,rows,starts,goals,opts", CASES, ids=[c[0] for c in CASES])
def test_eps1_equals_joint_astar_optimum(name, rows, starts, goals, opts):
    inst = Instance(grid_of(rows), starts, goals, name=name)
    for conflicts, want in zip(("primal", "no_rotation", "id_order"), opts):
        if name != "open6":  # the oracle is slow there; its values are fixed above
            assert joint_astar(inst, conflicts) == want
        res = odrmstar(inst, eps=1.0, time_limit=5.0, conflicts=conflicts)
        if want is None:
            assert res.status == "no_solution" and res.paths is None
            continue
        assert res.status == "solved"
        check_plan(inst, res, conflicts)
        assert primal_cost(inst, res.paths) == want


def test_sequentialize_orders_follows_and_rejects_rotations():
    # agent 0 follows agent 1 (higher id): under the pico rules it moves one step later
    inst = Instance(grid_of(["...."]), [(0, 0), (0, 1)], [(0, 2), (0, 3)])
    plan = np.array([[(0, 0), (0, 1), (0, 2)], [(0, 1), (0, 2), (0, 3)]])
    np.testing.assert_array_equal(sequentialize(inst, plan), [[(0, 0), (0, 0), (0, 1), (0, 2)],
                                                              [(0, 1), (0, 2), (0, 3), (0, 3)]])
    # with the ids the other way round the leader moves first and nothing changes
    inst2 = Instance(inst.grid, [(0, 1), (0, 0)], [(0, 3), (0, 2)])
    np.testing.assert_array_equal(sequentialize(inst2, plan[::-1]), plan[::-1])
    rot = Instance(grid_of(["..", ".."]), [(0, 0), (0, 1), (1, 1), (1, 0)], [(0, 1), (1, 1), (1, 0), (0, 0)])
    assert sequentialize(rot, np.stack([rot.starts, rot.goals], axis=1)) is None


def test_goal_in_corridor_figures():
    inst = Instance(grid_of(["#.#", "..."]), [(1, 0), (1, 1)], [(1, 2), (1, 1)])
    res = odrmstar(inst, eps=1.0)
    # B leaves its goal at t=1 and is back at t=2; A arrives at t=2
    assert (res.makespan, res.sum_of_costs, res.lower_bound) == (2, 4, 2)
    np.testing.assert_array_equal(res.paths[1], [(1, 1), (0, 1), (1, 1)])


def random_instance(seed: int, side: int, density: float, n: int) -> Instance:
    rng = np.random.default_rng(seed)
    grid = rng.random((side, side)) < density
    if (~grid).sum() < n:
        grid[:] = False
    return place_agents(grid, n, rng, name=f"rand-{seed}")


@pytest.mark.parametrize("seed", range(6))
def test_eps1_and_eps2_against_joint_astar_random(seed):
    inst = random_instance(seed, side=5, density=0.2, n=2 + seed % 2)
    opt = joint_astar(inst)
    res1 = odrmstar(inst, eps=1.0, time_limit=5.0)
    res2 = odrmstar(inst, eps=2.0, time_limit=5.0)
    if opt is None:
        assert res1.status == res2.status == "no_solution"
        return
    check_plan(inst, res1)
    check_plan(inst, res2)
    assert primal_cost(inst, res1.paths) == opt
    assert opt <= primal_cost(inst, res2.paths) <= 2.0 * opt


def test_against_pymapf_cbs():
    """pymapf's CBS is optimal for the standard sum of costs (each agent pays until it settles
    on its goal). PRIMAL's cost also frees waits on the goal *before* the agent leaves it again,
    so opt_primal <= opt_cbs, with equality whenever our plan never waits on a goal it leaves."""
    import pymapf

    compared, interacting = 0, 0
    for seed in range(10):
        inst = random_instance(300 + seed, side=6, density=0.2, n=5 + seed % 2)
        agents = [pymapf.Agent(str(i), tuple(s), tuple(g))
                  for i, (s, g) in enumerate(zip(inst.starts.tolist(), inst.goals.tolist()))]
        problem = pymapf.MAPFProblem(pymapf.GridMap(inst.grid.astype(int).tolist()), agents)
        sol = pymapf.ConflictBasedSearch(max_expansions=20000, time_limit=2.0).solve(problem)
        res = odrmstar(inst, eps=1.0, time_limit=5.0)
        if sol is None:
            continue
        assert res.status == "solved"
        check_plan(inst, res)
        ours = primal_cost(inst, res.paths)
        assert ours <= sol.sum_of_costs
        if ours == res.sum_of_costs:  # no free goal-waits: the two objectives coincide
            assert res.sum_of_costs == sol.sum_of_costs
        compared += 1
        interacting += sol.sum_of_costs > res.lower_bound
    assert compared >= 8 and interacting >= 4


# ------------------------------------------------------------------ properties

@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), side=st.integers(2, 8), density=st.sampled_from([0.0, 0.15, 0.3]),
       n=st.integers(1, 8), eps=st.sampled_from([1.0, 1.5, 2.0, 4.0]),
       conflicts=st.sampled_from(["primal", "no_rotation", "id_order"]))
def test_every_plan_is_conflict_free_and_ends_on_goals(seed, side, density, n, eps, conflicts):
    rng = np.random.default_rng(seed)
    grid = rng.random((side, side)) < density
    # at most a third of the free cells: crowded tiny maps need an exhaustive joint search
    n = min(n, int((~grid).sum()) // 3)
    if n == 0:
        return
    inst = place_agents(grid, n, rng)
    res = odrmstar(inst, eps=eps, time_limit=1.0, conflicts=conflicts)
    assert res.status in ("solved", "timeout", "no_solution")
    assert res.lower_bound == lower_bound(inst) >= 0
    if res.solved:
        check_plan(inst, res, conflicts)
        assert res.sum_of_costs >= res.lower_bound
    else:
        assert res.paths is None


def test_deterministic_and_plan_many_matches_serial():
    insts = [random_instance(200 + s, side=10, density=0.2, n=8) for s in range(6)]
    serial = [odrmstar(i, eps=2.0, time_limit=5.0) for i in insts]
    parallel = plan_many(insts, eps=2.0, time_limit=5.0, workers=2)
    for a, b in zip(serial, parallel):
        assert a.status == b.status
        if a.solved:
            np.testing.assert_array_equal(a.paths, b.paths)
            assert a.expanded == b.expanded


# ------------------------------------------------------------------ limits

def hard_instance() -> Instance:
    if PICO_SAVED.is_dir():
        from sim.movingai import load_instance

        d = PICO_SAVED / "20x20" / "64agents_density0.3"
        return load_instance(d / "id00.map", d / "id00.scen")
    return random_instance(7, side=20, density=0.3, n=64)


def test_time_limit_is_respected():
    inst = hard_instance()
    t0 = time.perf_counter()
    res = odrmstar(inst, eps=2.0, time_limit=0.5)
    wall = time.perf_counter() - t0
    assert res.status == "timeout" and res.paths is None
    assert 0.5 <= res.time_s and wall < 0.55
    assert res.expanded > 1000


def test_memory_cap_is_respected():
    res = odrmstar(hard_instance(), eps=2.0, time_limit=10.0, memory_mb=1.0)
    assert res.status == "out_of_memory" and res.paths is None
    assert res.time_s < 1.0


def test_gil_is_released_while_planning():
    """A Python thread keeps running while the core plans (it would stall with the GIL held)."""
    inst = hard_instance()
    done = threading.Event()
    ticks = 0

    def spin():
        nonlocal ticks
        while not done.is_set():
            ticks += 1
            time.sleep(0.001)

    th = threading.Thread(target=spin)
    th.start()
    odrmstar(inst, eps=2.0, time_limit=0.3)
    done.set()
    th.join()
    assert ticks > 50


def test_bad_input_is_a_clear_error():
    grid = grid_of(["..#", "..."])
    with pytest.raises(ValueError, match="obstacle"):
        odrmstar(Instance(grid, [(0, 2)], [(1, 2)]))
    with pytest.raises(ValueError, match="outside"):
        odrmstar(Instance(grid, [(0, 0)], [(5, 0)]))
    with pytest.raises(ValueError, match="shared"):
        odrmstar(Instance(grid, [(0, 0), (0, 1)], [(1, 0), (1, 0)]))
    with pytest.raises(ValueError, match="eps"):
        ODrMStarConfig(eps=0.5)
    with pytest.raises(ValueError, match="time_limit"):
        odrmstar(Instance(grid, [(0, 0)], [(1, 0)]), time_limit=0)


def test_unreachable_goal_is_no_solution():
    inst = Instance(grid_of([".#."]), [(0, 0)], [(0, 2)])
    res = odrmstar(inst)
    assert (res.status, res.paths, res.lower_bound) == ("no_solution", None, -1)


# ------------------------------------------------------------------ eval planner and CLI

def test_registered_eval_planner():
    from sim.registry import make_planner as registry_make

    planner = registry_make("odrmstar", {"eps": 1.0, "time_limit": 3.0, "model": None,
                                         "rules": "simultaneous"})
    assert planner.cfg == ODrMStarConfig(eps=1.0, time_limit=3.0) and not planner.sequential
    inst = Instance(grid_of(["##.##", "....."]), [(1, 0), (1, 4)], [(1, 4), (1, 0)])
    res = planner.plan(inst)
    assert res.solved and primal_cost(inst, res.paths) == 11
    p = make_planner({})  # the evaluator's rules default to pico
    assert p.sequential and p.cfg.conflicts == "no_rotation"
    # under pico the plan comes back sequentialized: it runs move for move
    inst = Instance(grid_of(["...."]), [(0, 0), (0, 1)], [(0, 2), (0, 3)])
    res = make_planner({"rules": "pico", "eps": 1.0}).plan(inst)
    assert_runs_under_pico(inst, res.paths)
    assert (res.makespan, res.sum_of_costs) == (3, 5)


def test_pico_plan_json_replays(tmp_path):
    from pico_ros.cli import main
    from sim.commands.replay import replay
    from sim.movingai import save_instance

    inst = Instance(grid_of(["#.#", "...", "#.#"]), [(1, 0), (0, 1), (1, 2)], [(1, 2), (2, 1), (1, 0)])
    m, s = save_instance(inst, tmp_path, "cross")
    out = tmp_path / "plan.json"
    assert main(["plan", "--map", str(m), "--scen", str(s), "--eps", "1", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["status"] == "solved" and data["lower_bound"] == 6
    assert len(data["paths"]) == 3 and data["paths"][0][0] == [0, 1]  # [x, y] of agent 0's start
    rep = replay(inst, data["paths"], rules="simultaneous")
    assert rep["valid"] and rep["executed"]["SR"] == 100.0
    assert rep["plan"]["sum_of_costs"] == data["sum_of_costs"]


@pytest.mark.skipif(not PICO_SAVED.is_dir(), reason="pico-saved benchmarks not present")
def test_bench_smoke(capsys, tmp_path):
    import argparse

    from sim.benchmarks.odrmstar import add_arguments, run_benchmark

    p = argparse.ArgumentParser()
    add_arguments(p)
    out = tmp_path / "bench.json"
    args = p.parse_args(["--agents", "8", "--densities", "0", "0.3", "--per-cell", "2",
                         "--datagen", "2", "--json", str(out)])
    assert run_benchmark(args) == 0
    text = capsys.readouterr().out
    assert "8 agents d=0.3" in text and "datagen 70x70" in text
    data = json.loads(out.read_text())
    assert [(c["agents"], c["density"], c["n"], c["solved"]) for c in data["cells"]] == [(8, 0.0, 2, 2), (8, 0.3, 2, 2)]
    assert [(d["side"], d["n"]) for d in data["datagen"]] == [(40, 2), (70, 2)]
