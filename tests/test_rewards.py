"""PRIMAL's rewards and the blocking rule (sim.rewards)."""
import numpy as np
from hypothesis import given, settings, strategies as st

from sim.distance import distance_maps_numpy
from sim.rewards import BLOCKING_MARGIN, Blocking, RewardConfig, rewards
from sim.rules import Event


def test_rewards_per_event_exact():
    ev = np.array([[Event.MOVED, Event.STAY, Event.STAY, Event.AGENT, Event.OBSTACLE, Event.OUT, Event.STAY]])
    on_goal = np.array([[0, 0, 1, 0, 0, 0, 1]], bool)
    blocked = np.array([[0, 0, 0, 0, 0, 0, 2]])
    got = rewards(ev, on_goal, blocked)
    np.testing.assert_allclose(got, [[-0.3, -0.5, 0.0, -2.0, -2.0, -2.0, -2.0]], rtol=0, atol=1e-6)
    # Blocking counts only while on the goal; the finish bonus goes to every agent of a finished episode.
    cfg = RewardConfig(finish=20.0)
    got = rewards(ev, on_goal, np.ones_like(blocked), cfg, finished=np.array([True]))
    np.testing.assert_allclose(got, [[19.7, 19.5, 19.0, 18.0, 18.0, 18.0, 19.0]], rtol=0, atol=1e-5)


def test_blocking_corridor_counts():
    # Agent 0 sits on its goal in a 1-wide corridor that agents 1 and 2 must pass; agent 3 is out of view.
    grid = np.ones((3, 20), bool)
    grid[1, :] = False
    goals = np.array([[1, 3], [1, 6], [1, 7], [1, 19]])
    pos = np.array([[1, 3], [1, 1], [1, 0], [1, 12]])
    b = Blocking(grid, goals)
    np.testing.assert_array_equal(b.counts(pos), [2, 0, 0, 0])
    m = b.matrix(pos)
    assert m[0].tolist() == [False, True, True, False]
    # Batched over a time axis, and nobody blocks once agent 0 steps off its goal.
    pos2 = pos.copy()
    pos2[0] = [1, 4]
    np.testing.assert_array_equal(b.counts(np.stack([pos, pos2])), [[2, 0, 0, 0], [0, 0, 0, 0]])


def _brute(grid, goals, pos, fov=11):
    n = len(pos)
    out = np.zeros((n, n), bool)
    free = distance_maps_numpy(grid, goals)
    for i in range(n):
        if not (pos[i] == goals[i]).all():
            continue
        g = grid.copy()
        g[tuple(goals[i])] = True
        without = distance_maps_numpy(g, goals)
        for j in range(n):
            if j == i or np.abs(pos[i] - pos[j]).max() > fov // 2:
                continue
            d0, d1 = free[j][tuple(pos[j])], without[j][tuple(pos[j])]
            out[i, j] = d0 >= 0 and (d1 < 0 or d1 > d0 + BLOCKING_MARGIN)
    return out


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_blocking_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    h, w = int(rng.integers(3, 14)), int(rng.integers(3, 14))
    grid = rng.random((h, w)) < rng.uniform(0, 0.5)
    free = np.argwhere(~grid)
    n = int(min(len(free), rng.integers(1, 10)))
    if n == 0:
        return
    goals = free[rng.choice(len(free), n, replace=False)]
    pos = free[rng.choice(len(free), n, replace=False)]
    on = rng.random(n) < 0.6
    pos[on] = goals[on]
    np.testing.assert_array_equal(Blocking(grid, goals).matrix(pos), _brute(grid, goals, pos))
