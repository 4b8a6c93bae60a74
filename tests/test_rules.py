"""Every collision case under both rule sets, with exact positions and events."""
import numpy as np
import pytest

from sim.actions import EAST, NORTH, SOUTH, STAY, WEST
from sim.rules import Event, step

A, M, O, X, S = Event.AGENT, Event.MOVED, Event.OBSTACLE, Event.OUT, Event.STAY


def run(rules, grid, pos, actions):
    g = np.array(grid, dtype=bool)[None]
    new, ev = step(g, np.array(pos)[None], np.array(actions)[None], rules)
    return new[0].tolist(), ev[0].tolist()


EMPTY = np.zeros((3, 4), dtype=bool)

# (name, grid, positions, actions, expected[pico], expected[simultaneous])
CASES = [
    ("head-on swap", EMPTY, [[0, 0], [0, 1]], [EAST, WEST],
     ([[0, 0], [0, 1]], [A, A]), ([[0, 0], [0, 1]], [A, A])),
    ("following chain, leader first", EMPTY, [[0, 2], [0, 1], [0, 0]], [EAST, EAST, EAST],
     ([[0, 3], [0, 2], [0, 1]], [M, M, M]), ([[0, 3], [0, 2], [0, 1]], [M, M, M])),
    ("following chain, follower first", EMPTY, [[0, 0], [0, 1], [0, 2]], [EAST, EAST, EAST],
     ([[0, 0], [0, 1], [0, 3]], [A, A, M]), ([[0, 1], [0, 2], [0, 3]], [M, M, M])),
    ("two into one cell", EMPTY, [[0, 0], [0, 2]], [EAST, WEST],
     ([[0, 1], [0, 2]], [M, A]), ([[0, 1], [0, 2]], [M, A])),
    ("two into one cell, higher id first in space", EMPTY, [[0, 2], [0, 0]], [WEST, EAST],
     ([[0, 1], [0, 0]], [M, A]), ([[0, 1], [0, 0]], [M, A])),
    ("into an obstacle", [[0, 1, 0, 0], [0] * 4, [0] * 4], [[0, 0]], [EAST],
     ([[0, 0]], [O]), ([[0, 0]], [O])),
    ("off the map", EMPTY, [[0, 0], [2, 3]], [NORTH, EAST],
     ([[0, 0], [2, 3]], [X, X]), ([[0, 0], [2, 3]], [X, X])),
    ("into a staying agent", EMPTY, [[0, 0], [0, 1]], [EAST, STAY],
     ([[0, 0], [0, 1]], [A, S]), ([[0, 0], [0, 1]], [A, S])),
    # 3 follows 2 follows 1; 1 loses (0, 3) to the lower id 0: the reverts cascade back to 3.
    ("blocked cascade", EMPTY, [[1, 3], [0, 2], [0, 1], [0, 0]], [NORTH, EAST, EAST, EAST],
     ([[0, 3], [0, 2], [0, 1], [0, 0]], [M, A, A, A]), ([[0, 3], [0, 2], [0, 1], [0, 0]], [M, A, A, A])),
]
# A 4-grid is bipartite, so the smallest rotation is a ring of four.
CASES.append(("4-ring rotation", EMPTY, [[0, 0], [0, 1], [1, 1], [1, 0]],
              [EAST, SOUTH, WEST, NORTH],  # a 4-agent ring rotating clockwise
              ([[0, 0], [0, 1], [1, 1], [1, 0]], [A, A, A, A]),
              ([[0, 1], [1, 1], [1, 0], [0, 0]], [M, M, M, M])))


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
@pytest.mark.parametrize("rules", ["pico", "simultaneous"])
def test_collision_cases(case, rules):
    name, grid, pos, actions, exp_pico, exp_sim = case
    exp = exp_pico if rules == "pico" else exp_sim
    assert run(rules, grid, pos, actions) == (exp[0], [int(e) for e in exp[1]])


def test_chain_into_free_cell():
    # Three agents of a 2x2 ring move along it into its one free cell.
    pos = [[0, 0], [0, 1], [1, 1]]
    acts = [EAST, SOUTH, WEST]  # 0->(0,1), 1->(1,1), 2->(1,0) (free): a chain through the gap
    assert run("simultaneous", EMPTY, pos, acts) == ([[0, 1], [1, 1], [1, 0]], [M, M, M])
    assert run("pico", EMPTY, pos, acts) == ([[0, 0], [0, 1], [1, 0]], [A, A, M])


def test_batch_independent():
    g = np.zeros((2, 3, 3), dtype=bool)
    pos = np.array([[[0, 0], [0, 1]], [[2, 2], [0, 0]]])
    act = np.array([[EAST, WEST], [WEST, SOUTH]])
    for rules in ("pico", "simultaneous"):
        new, ev = step(g, pos, act, rules)
        assert new[1].tolist() == [[2, 1], [1, 0]]
        assert ev[0].tolist() == [A, A]


def test_bad_input():
    g = np.zeros((1, 3, 3), dtype=bool)
    with pytest.raises(ValueError, match="unknown rules"):
        step(g, np.zeros((1, 1, 2), int), np.zeros((1, 1), int), "soft")
    with pytest.raises(ValueError, match="actions must be"):
        step(g, np.zeros((1, 1, 2), int), np.full((1, 1), 7), "pico")
    with pytest.raises(ValueError, match="bad shapes"):
        step(g, np.zeros((1, 2, 2), int), np.zeros((1, 3), int), "pico")
