"""`pico eval` end to end on small suites: JSON layout, determinism, the baselines."""
import json
from pathlib import Path

import numpy as np
import pytest

from pico_ros.cli import main
from sim.evaluate import EvalConfig, evaluate, format_table, load_suite
from sim.generate import GenConfig, generate
from sim.movingai import save_instance
from sim.paths import benchmarks_dir
from sim.planners import GreedyPolicy
from sim.registry import make_planner

BENCH = benchmarks_dir() / "20x20"
CELL_KEYS = {"size", "agents", "density", "episodes", "CA", "CO", "SR", "MS", "CR", "TM", "records"}


@pytest.fixture(scope="module")
def suite_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("suite")
    rng = np.random.default_rng(3)
    for n in (2, 4):
        for d in (0.0, 0.2):
            cell = root / "8x8" / f"{n}agents_density{d:g}"
            for k in range(3):
                save_instance(generate(GenConfig(8, d, n), rng), cell, f"id{k:02d}")
    return root


def test_eval_json_layout_and_determinism(suite_dir, tmp_path, capsys):
    out = tmp_path / "r.json"
    args = ["eval", "--planner", "greedy", "--suite", str(suite_dir), "--json", str(out), "--quiet"]
    assert main(args) == 0
    table = capsys.readouterr().out
    assert "8x8, 2 agents (densities 0, 0.2)" in table and "greedy" in table
    res = json.loads(out.read_text())
    assert res["planner"] == "greedy" and res["rules"] == "pico"
    assert [(c["agents"], c["density"]) for c in res["cells"]] == [(2, 0.0), (2, 0.2), (4, 0.0), (4, 0.2)]
    for c in res["cells"]:
        assert CELL_KEYS <= set(c) and c["episodes"] == 3 == len(c["records"])
        assert c["SR"] == np.mean([r["SR"] for r in c["records"]])
    again = tmp_path / "r2.json"
    main(args[:-3] + ["--json", str(again), "--quiet"])
    assert json.loads(again.read_text())["cells"] == res["cells"]


def test_greedy_beats_random_on_the_benchmark():
    suite = load_suite(BENCH / "8agents_density0.1", limit_per_cell=20)
    cfg = EvalConfig(seed=0)
    g = evaluate("greedy", suite, cfg, progress=False)["cells"][0]
    r = evaluate("random", suite, cfg, progress=False)["cells"][0]
    assert g["SR"] > 30 and r["SR"] == 0 and g["CO"] == 0 and r["CO"] > 0


def test_format_table_paper_layout():
    cells = [{"size": 20, "agents": 8, "density": d, "CA": 1.0, "CO": 0.0, "SR": 100.0, "MS": 30.0,
              "CR": 0.03, "TM": 99.0} for d in (0.0, 0.1)]
    txt = format_table([{"planner": "x", "cells": cells}])
    lines = txt.splitlines()
    assert lines[0] == "20x20, 8 agents (densities 0, 0.1)"
    assert lines[3] == ("x               |   1.00   1.00|   0.00   0.00|    100    100|"
                        "   30.0   30.0|   0.03   0.03|   99.0   99.0")


def test_greedy_takes_shortest_steps_and_avoids_agents():
    from sim.env import BatchEnv
    from sim.instance import Instance

    rng = np.random.default_rng(0)
    # agent 0 is blocked east by agent 1 (on its goal): it stays, since every other move is longer
    blocked = BatchEnv([Instance(np.zeros((1, 5), bool), [[0, 0], [0, 1]], [[0, 4], [0, 1]])])
    # free moves: agent 0 steps south onto its goal; agent 1 (obstacle north of it) goes east
    grid = np.zeros((2, 3), bool)
    grid[0, 1] = True
    free = BatchEnv([Instance(grid, [[0, 0], [1, 1]], [[1, 0], [0, 2]])])
    g = GreedyPolicy()
    g.reset(blocked, rng)
    assert g.act(blocked, rng).tolist() == [[0, 0]]
    g.reset(free, rng)
    assert g.act(free, rng).tolist() == [[2, 1]]


def test_unknown_planner():
    with pytest.raises(ValueError, match="unknown planner"):
        make_planner("nope")


def test_pico_eval_bad_input_is_one_clear_line(tmp_path, capsys):
    from pico_ros.cli import main

    assert main(["eval", "--planner", "pico", "--model", str(tmp_path / "none.pt"), "--suite", str(tmp_path),
                 "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("pico eval: ") and "Traceback" not in err


def test_a_movingai_map_is_run_over_its_scenario_family_at_each_agent_count(tmp_path):
    import numpy as np

    from sim.evaluate import Cell, load_suite
    from sim.instance import Instance
    from sim.movingai import write_map, write_scen

    grid = np.zeros((4, 5), bool)
    grid[1, 1] = True
    write_map(tmp_path / "tiny.map", grid)
    starts = np.array([[0, 0], [3, 4], [2, 2]])
    for k in (1, 2, 10):  # -random-10 sorts after -random-2
        inst = Instance(grid, np.roll(starts, k, 0), np.roll(starts, k + 1, 0))
        write_scen(tmp_path / f"tiny-random-{k}.scen", inst, "tiny.map")
    suite = load_suite(tmp_path, limit_per_cell=2, agents=[1, 3])
    cells = [(c, i.n_agents, i.name.rsplit("/", 1)[-1]) for c, i in suite]
    assert cells == [(Cell(5, 1, 0.05, "tiny"), 1, "tiny-random-1.scen"), (Cell(5, 1, 0.05, "tiny"), 1, "tiny-random-2.scen"),
                     (Cell(5, 3, 0.05, "tiny"), 3, "tiny-random-1.scen"), (Cell(5, 3, 0.05, "tiny"), 3, "tiny-random-2.scen")]
    np.testing.assert_array_equal(suite[2][1].starts, np.roll(starts, 1, 0))
    with pytest.raises(ValueError, match="asked for 4 agents"):
        load_suite(tmp_path, agents=[4])
