"""The five actions, shared by every rule set, observation and planner.

Positions are (row, col) everywhere inside the project; MovingAI files use x = col, y = row and
are converted at the file boundary (sim.movingai). The order matches PRIMAL's dirDict.
"""
import numpy as np

STAY, EAST, SOUTH, WEST, NORTH = 0, 1, 2, 3, 4
NAMES = ("stay", "east", "south", "west", "north")
# (d_row, d_col) per action id.
DELTAS = np.array([(0, 0), (0, 1), (1, 0), (0, -1), (-1, 0)], dtype=np.int64)
N_ACTIONS = 5


def action_between(a, b) -> int:
    """The action that moves cell a=(r, c) to the 4-adjacent (or same) cell b; ValueError otherwise."""
    d = (int(b[0]) - int(a[0]), int(b[1]) - int(a[1]))
    for i, (dr, dc) in enumerate(DELTAS.tolist()):
        if (dr, dc) == d:
            return i
    raise ValueError(f"cells {tuple(a)} and {tuple(b)} are not adjacent")
