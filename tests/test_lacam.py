"""LaCAM* (sim.lacam, compiled core): completeness and the optimum of the anytime search against
the exhaustive joint A* of test_odrmstar, valid plans under every conflict rule (hypothesis),
determinism by seed, limits, the dense benchmark cell, the eval planner and `pico plan`."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim.generate import place_agents
from sim.instance import Instance
from sim.lacam import LaCAMConfig, lacam, make_planner, plan, plan_many
from sim.odrmstar import lower_bound
from sim.validate import validate_paths
from test_odrmstar import CASES, assert_runs_under_pico, check_plan, grid_of, joint_astar, primal_cost

PICO_SAVED = Path(__file__).resolve().parents[2] / "shared" / "benchmarks" / "pico-saved"
CONFLICTS = ("primal", "no_rotation", "id_order")


# ------------------------------------------------------------------ against exact search

@pytest.mark.parametrize("name,rows,starts,goals,opts", CASES, ids=[c[0] for c in CASES])
def test_exact_cases_solved_and_anytime_reaches_the_optimum(name, rows, starts, goals, opts):
    """The first plan is valid; with `anytime` the search runs until its open stack empties
    (well within the limit on these) and then holds the optimum of joint A*."""
    inst = Instance(grid_of(rows), starts, goals, name=name)
    for conflicts, want in zip(CONFLICTS, opts):
        first = lacam(inst, time_limit=5.0, conflicts=conflicts)
        if want is None:
            assert first.status == "no_solution" and first.paths is None
            continue
        assert first.status == "solved"
        check_plan(inst, first, conflicts)
        assert primal_cost(inst, first.paths) >= want
        best = lacam(inst, time_limit=5.0, conflicts=conflicts, anytime=True)
        assert best.time_s < 4.0  # the search finished: the plan is optimal
        check_plan(inst, best, conflicts)
        assert primal_cost(inst, best.paths) == want


def tiny_instance(seed: int, side: int, density: float, n: int) -> Instance | None:
    rng = np.random.default_rng(seed)
    grid = rng.random((side, side)) < density
    n = min(n, int((~grid).sum()) - 1)
    if n <= 0:
        return None
    return place_agents(grid, n, rng, name=f"tiny-{seed}")


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), side=st.integers(2, 4), density=st.sampled_from([0.0, 0.2, 0.35]),
       n=st.integers(1, 4), conflicts=st.sampled_from(CONFLICTS))
def test_complete_on_tiny_instances(seed, side, density, n, conflicts):
    """Crowded tiny maps (up to all free cells but one taken): LaCAM finds a plan exactly when
    joint A* says one exists, and proves "no_solution" otherwise."""
    inst = tiny_instance(seed, side, density, n)
    if inst is None:
        return
    opt = joint_astar(inst, conflicts)
    res = lacam(inst, time_limit=10.0, conflicts=conflicts, seed=seed % 1000)
    if opt is None:
        assert res.status == "no_solution" and res.paths is None
    else:
        assert res.status == "solved"
        check_plan(inst, res, conflicts)
        assert primal_cost(inst, res.paths) >= opt


# ------------------------------------------------------------------ properties

@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), side=st.integers(3, 12), density=st.sampled_from([0.0, 0.15, 0.3]),
       n=st.integers(1, 24), conflicts=st.sampled_from(CONFLICTS), anytime=st.booleans())
def test_every_plan_is_valid_and_ends_on_goals(seed, side, density, n, conflicts, anytime):
    rng = np.random.default_rng(seed)
    grid = rng.random((side, side)) < density
    n = min(n, int((~grid).sum()) // 2)
    if n == 0:
        return
    inst = place_agents(grid, n, rng)
    res = lacam(inst, time_limit=0.3, conflicts=conflicts, seed=seed, anytime=anytime)
    assert res.status in ("solved", "timeout", "no_solution")
    assert res.lower_bound == lower_bound(inst) >= 0
    if res.solved:
        joint = validate_paths(inst, res.paths)  # starts, goals, moves, vertex and swap conflicts
        np.testing.assert_array_equal(joint[:, -1], inst.goals)
        check_plan(inst, res, conflicts)  # id_order: runs under pico; no_rotation: once sequentialized
        assert res.sum_of_costs >= res.lower_bound
    else:
        assert res.paths is None


def test_deterministic_by_seed_and_plan_many_matches_serial():
    insts = [place_agents(np.random.default_rng(s).random((12, 12)) < 0.25, 30,
                          np.random.default_rng(100 + s)) for s in range(4)]
    cfg = LaCAMConfig(time_limit=5.0, seed=3, conflicts="no_rotation")
    serial = [lacam(i, 5.0, 3, "no_rotation") for i in insts]
    again = plan_many(insts, cfg, workers=2)
    for a, b in zip(serial, again):
        assert a.status == b.status == "solved"
        np.testing.assert_array_equal(a.paths, b.paths)
        assert a.expanded == b.expanded
    # the seed matters: another seed gives another plan for at least one instance
    other = [lacam(i, 5.0, 4, "no_rotation") for i in insts]
    assert any(o.paths.shape != a.paths.shape or not np.array_equal(o.paths, a.paths)
               for o, a in zip(other, serial))


def test_plan_on_raw_arrays_runs_under_the_rules():
    grid = grid_of(["##.##", "....."])
    inst = Instance(grid, [(1, 0), (1, 4)], [(1, 4), (1, 0)])
    res = plan(grid, inst.starts, inst.goals, time_limit_s=2.0, seed=0)
    assert res.solved and res.paths.shape[0] == 2
    validate_paths(inst, res.paths)
    assert_runs_under_pico(inst, res.paths)
    # a follow chain: sequentialized for pico, as planned for simultaneous
    inst = Instance(grid_of(["....."]), [(0, 0), (0, 1), (0, 2)], [(0, 2), (0, 3), (0, 4)])
    res = plan(inst.grid, inst.starts, inst.goals)
    assert_runs_under_pico(inst, res.paths)
    sim = plan(inst.grid, inst.starts, inst.goals, rules="simultaneous")
    assert sim.makespan == 2 < res.makespan
    with pytest.raises(ValueError, match="rules"):
        plan(inst.grid, inst.starts, inst.goals, rules="nope")


# ------------------------------------------------------------------ limits and bad input

def corridor_reorder() -> Instance:
    """20 agents in a 1x40 corridor whose goals swap the order of the first two: no plan
    exists (agents cannot pass in a corridor), and the space is far too big to exhaust."""
    goals = [(0, 2 * k + 1) for k in range(20)]
    goals[0], goals[1] = goals[1], goals[0]
    return Instance(np.zeros((1, 40), dtype=bool), [(0, 2 * k) for k in range(20)], goals)


def test_time_limit_is_respected():
    inst = corridor_reorder()
    t0 = time.perf_counter()
    res = lacam(inst, time_limit=0.5)
    wall = time.perf_counter() - t0
    assert res.status == "timeout" and res.paths is None
    # (it stops at the limit: without one it would search on for hours; the room above 0.5 s is
    # for a busy machine, where a check between expansions can come late)
    assert 0.5 <= res.time_s and wall < 2.0
    assert res.expanded > 100


def test_memory_cap_is_respected():
    res = lacam(corridor_reorder(), time_limit=10.0, memory_mb=1.0)
    assert res.status == "out_of_memory" and res.paths is None and res.time_s < 2.0


def test_separate_rooms_are_planned_apart():
    """Two rooms joined by nothing: each is solved on its own and the plans are put side by
    side (the longer one sets the makespan); an impossible room makes the whole plan fail."""
    grid = grid_of(["....#...", "....#..."])
    inst = Instance(grid, [(0, 0), (0, 5), (1, 7)], [(1, 3), (1, 5), (0, 7)])
    res = lacam(inst, time_limit=2.0, conflicts="id_order")
    assert res.solved
    check_plan(inst, res, "id_order")
    assert res.makespan == 4  # agent 0 walks 4; the other room needs fewer steps
    stuck = Instance(grid_of(["..#."]), [(0, 0), (0, 1), (0, 3)], [(0, 1), (0, 0), (0, 3)])
    assert lacam(stuck, time_limit=2.0).status == "no_solution"


def test_unreachable_goal_and_bad_input():
    res = lacam(Instance(grid_of([".#."]), [(0, 0)], [(0, 2)]))
    assert (res.status, res.paths, res.lower_bound) == ("no_solution", None, -1)
    grid = grid_of(["..#", "..."])
    with pytest.raises(ValueError, match="obstacle"):
        lacam(Instance(grid, [(0, 2)], [(1, 2)]))
    with pytest.raises(ValueError, match="shared"):
        lacam(Instance(grid, [(0, 0), (0, 1)], [(1, 0), (1, 0)]))
    with pytest.raises(ValueError, match="time_limit"):
        lacam(Instance(grid, [(0, 0)], [(1, 0)]), time_limit=0)
    with pytest.raises(ValueError, match="conflicts"):
        LaCAMConfig(conflicts="nope")
    with pytest.raises(ValueError, match="seed"):
        LaCAMConfig(seed=-1)


# ------------------------------------------------------------------ the dense benchmark cell

@pytest.mark.skipif(not PICO_SAVED.is_dir(), reason="pico-saved benchmarks not present")
def test_dense_cell_solved_fast_and_valid():
    from sim.movingai import load_instance

    d = PICO_SAVED / "20x20" / "64agents_density0.3"
    insts = [load_instance(d / f"id{k:02d}.map", d / f"id{k:02d}.scen") for k in range(6)]
    planner = make_planner({"rules": "pico", "time_limit": 10.0})
    for inst, res in zip(insts, planner.plan_many(insts)):
        assert res.solved, inst.name
        validate_paths(inst, res.paths)
        assert_runs_under_pico(inst, res.paths)  # sequentialized: runs move for move


# ------------------------------------------------------------------ eval planner and CLI

def test_registered_eval_planner():
    from sim.registry import make_planner as registry_make

    p = registry_make("lacam", {"time_limit": 3.0, "model": None, "eps": 2.0, "rules": "simultaneous"})
    assert p.cfg == LaCAMConfig(time_limit=3.0, conflicts="primal") and not p.sequential
    p = make_planner({})  # the evaluator's rules default to pico
    assert p.sequential and p.cfg.conflicts == "no_rotation"
    inst = Instance(grid_of(["...."]), [(0, 0), (0, 1)], [(0, 2), (0, 3)])
    res = p.plan(inst)
    assert_runs_under_pico(inst, res.paths)
    assert (res.makespan, res.sum_of_costs) == (3, 5)  # agent 0 follows agent 1 a step later


def test_eval_row(tmp_path):
    from sim.evaluate import EvalConfig, evaluate
    from sim.movingai import save_instance

    inst = Instance(grid_of(["#.#", "...", "#.#"]), [(1, 0), (0, 1), (1, 2)], [(1, 2), (2, 1), (1, 0)])
    save_instance(inst, tmp_path, "cross")
    from sim.evaluate import load_suite

    res = evaluate("lacam", load_suite(tmp_path), EvalConfig(options={"time_limit": 2.0}), progress=False)
    (cell,) = res["cells"]
    assert cell["SR"] == 100.0 and cell["CA"] == 0.0
    assert cell["records"][0]["plan_status"] == "solved"


def test_pico_plan_lacam_json_replays(tmp_path):
    from pico_ros.cli import main
    from sim.commands.replay import replay
    from sim.movingai import save_instance

    inst = Instance(grid_of(["#.#", "...", "#.#"]), [(1, 0), (0, 1), (1, 2)], [(1, 2), (2, 1), (1, 0)])
    m, s = save_instance(inst, tmp_path, "cross")
    out = tmp_path / "plan.json"
    assert main(["plan", "--planner", "lacam", "--map", str(m), "--scen", str(s),
                 "--conflicts", "id_order", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["status"] == "solved" and data["lower_bound"] == 6
    rep = replay(inst, data["paths"], rules="pico")
    assert rep["valid"] and rep["executed"]["SR"] == 100.0
