"""docs/jam_plans_whatif.py: the window goals it gives (exact), and a run that plans jams and stays
collision-free (it patches PicoPolicy's internals, so a change there must fail here, not in the doc)."""
from __future__ import annotations

import ast
import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from sim.distance import distance_maps
from sim.paths import benchmarks_dir

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "docs" / "jam_plans_whatif.py"


def _load():
    spec = importlib.util.spec_from_file_location("jam_plans_whatif", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_window_goals_own_when_reachable_else_nearest_cell():
    jp = _load()
    grid = np.zeros((3, 7), bool)
    grid[0:2, 3] = True  # a wall with a gap in the bottom row
    pos = np.array([[0, 0], [0, 1], [2, 2]])
    goals = np.array([[1, 1], [0, 6], [2, 0]])
    win = np.zeros((3, 7), bool)
    win[:, :5] = True  # columns 0..4
    usable = win & ~grid
    to_goal = distance_maps(grid, goals)
    # agent 0: its own goal; agent 1: its goal (0, 6) is outside, the window cell nearest it is
    # (0, 4) (distance 2 to the goal), reached through the gap; agent 2: its own goal
    assert jp.window_goals(usable, win, pos, goals, np.arange(3), to_goal) == [(1, 1), (0, 4), (2, 0)]
    # two agents whose nearest cell is the same: the second takes the next one
    goals2 = np.array([[0, 6], [1, 6], [2, 0]])
    got = jp.window_goals(usable, win, pos, goals2, np.arange(3), distance_maps(grid, goals2))
    assert got[:2] == [(0, 4), (1, 4)] and len(set(got)) == 3


def test_window_distances_stay_inside_the_window():
    """The BFS window_goals reaches cells with: sim.distance's, over the window's free cells only."""
    usable = np.ones((3, 3), bool)
    usable[1, 1] = False
    d = distance_maps(~usable, np.array([[0, 0]]))[0]
    assert d.tolist() == [[0, 1, 2], [1, -1, 3], [2, 3, 4]]


def test_a_dense_run_plans_jams_without_collisions(tmp_path):
    out = tmp_path / "r.json"
    cell = benchmarks_dir() / "20x20" / "64agents_density0.2"
    run = subprocess.run([sys.executable, str(SCRIPT), "--radius", "5", "--", "--planner", "pico", "--suite",
                          str(cell), "--per-cell", "1", "--max-steps", "60", "--quiet", "--json", str(out)],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert run.returncode == 0, run.stderr[-2000:]
    counts = ast.literal_eval(re.search(r"jam plans: (\{.*\})", run.stderr).group(1))
    assert counts["planned"] >= 1 and counts["planned_agents"] > counts["planned"]
    c = json.loads(out.read_text())["cells"][0]
    assert c["CA"] == 0 and c["VC"] == 0 and c["SW"] == 0


def test_local_openers_decide_from_what_they_hear_within_2r():
    jp = _load()
    jp.OPT.radius = 5
    pos = np.array([[0, 0], [20, 0], [12, 0], [30, 30]])
    running = SimpleNamespace(jam_plans=[[{"centre": np.array([3, 0]), "agents": np.array([0])}]])
    assert jp.suppressed(running, 0, 2, pos, [1, 2, 3])  # candidate 1 is 8 away
    assert not jp.suppressed(running, 0, 1, pos, [1, 2, 3])  # the running window's opener is 17 away
    assert not jp.suppressed(running, 0, 3, pos, [1, 2, 3])
    assert jp.suppressed(running, 0, 2, pos, [2])  # the running window's opener is 9 away
    assert not jp.suppressed(SimpleNamespace(jam_plans=[[]]), 0, 2, pos, [2, 3])


def test_forget_resets_only_an_agent_alone_in_its_view():
    jp = _load()
    grid = np.zeros((12, 12), bool)
    goals = np.array([[0, 11], [11, 0], [11, 1]])
    pos = np.array([[0, 0], [11, 11], [10, 10]])  # agent 0 alone; 1 and 2 see each other
    static = distance_maps(grid, goals)
    raised = static.copy()
    raised[:, 5, 5] += 7  # what learn_distance left behind
    pol = SimpleNamespace(dist=raised[None].copy(), costs=None, jam_to_goal=[static], jam_goals=goals[None].copy())
    jp.forget(pol, pos[None], goals[None], None)
    assert (pol.dist[0, 0] == static[0]).all()
    assert (pol.dist[0, 1:] == raised[1:]).all()
    assert jp.COUNTS["forgot"] == 1
