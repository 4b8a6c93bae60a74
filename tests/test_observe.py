"""The observation is a crop of the global state; exact values on a hand-made case."""
import numpy as np
from hypothesis import given, settings, strategies as st

from sim.observe import AGENT_GOALS, AGENTS, OBSTACLES, OWN_GOAL, goal_vector, observe


def test_exact_small_case():
    grid = np.zeros((1, 5, 5), dtype=bool)
    grid[0, 2, 2] = True
    pos = np.array([[[0, 0], [0, 1], [4, 4]]])
    goals = np.array([[[4, 0], [0, 0], [0, 4]]])
    obs, gv = observe(grid, pos, goals, fov=3)
    o = obs[0, 0]
    assert o[AGENTS].tolist() == [[0, 0, 0], [0, 1, 1], [0, 0, 0]]
    assert o[OWN_GOAL].sum() == 0  # (4, 0) is outside the 3x3 window
    assert o[AGENT_GOALS].tolist() == [[0, 0, 0], [0, 1, 0], [0, 0, 0]]  # agent 1's goal is (0, 0)
    assert o[OBSTACLES].tolist() == [[1, 1, 1], [1, 0, 0], [1, 0, 0]]
    # agent 1 sees agent 0, whose goal (4, 0) projects onto its window's bottom-left corner
    assert obs[0, 1, AGENT_GOALS].tolist() == [[0, 0, 0], [0, 0, 0], [1, 0, 0]]
    assert obs[0, 1, OWN_GOAL].tolist() == [[0, 0, 0], [1, 0, 0], [0, 0, 0]]
    # agent 2 at (4, 4) sees the obstacle at (2, 2)? no: 3x3 window covers rows/cols 3..5
    assert obs[0, 2, OBSTACLES].tolist() == [[0, 0, 1], [0, 0, 1], [1, 1, 1]]
    np.testing.assert_allclose(gv[0], [[0, 1, 4], [-1, 0, 1], [0, -1, 4]])


def test_goal_vector_cap_and_zero():
    v = goal_vector(np.array([[0, 0], [3, 3]]), np.array([[0, 100], [3, 3]]))
    np.testing.assert_allclose(v, [[1, 0, 75], [0, 0, 0]])


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(3, 12), st.integers(1, 6), st.sampled_from([3, 5, 11]))
def test_observation_is_a_crop_of_the_global_state(seed, size, n, fov):
    rng = np.random.default_rng(seed)
    grid = rng.random((size, size)) < 0.2
    free = np.argwhere(~grid)
    if len(free) < n:
        return
    pos = free[rng.choice(len(free), n, replace=False)]
    goals = free[rng.choice(len(free), n, replace=False)]
    obs, _ = observe(grid[None], pos[None], goals[None], fov=fov)
    r = fov // 2
    agents = np.zeros_like(grid)
    agents[pos[:, 0], pos[:, 1]] = True
    for i in range(n):
        for a in range(fov):
            for b in range(fov):
                y, x = pos[i, 0] - r + a, pos[i, 1] - r + b
                inside = 0 <= y < size and 0 <= x < size
                assert obs[0, i, OBSTACLES, a, b] == (grid[y, x] if inside else 1)
                assert obs[0, i, AGENTS, a, b] == (agents[y, x] if inside else 0)
                assert obs[0, i, OWN_GOAL, a, b] == (inside and (goals[i] == (y, x)).all())
        # other goals: exactly the clamped goals of the agents in view
        want = np.zeros((fov, fov))
        for j in range(n):
            if j != i and (np.abs(pos[j] - pos[i]) <= r).all():
                g = np.clip(goals[j] - pos[i], -r, r) + r
                want[g[0], g[1]] = 1
        assert (obs[0, i, AGENT_GOALS] == want).all()


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10**6), b=st.integers(1, 4), h=st.integers(1, 14), w=st.integers(1, 14),
       n=st.integers(1, 12), fov=st.sampled_from([1, 3, 5, 11]), density=st.floats(0, 0.6))
def test_compiled_core_equals_the_numpy_reference(seed, b, h, w, n, fov, density):
    """pico_native.observe_into (what observe() runs) == observe_numpy, on any grids, crowds at the
    map's edges, goals anywhere (also outside the window and on other agents' cells)."""
    import pytest

    from sim import observe as ob

    if ob._native is None:
        pytest.skip("compiled core not built")
    rng = np.random.default_rng(seed)
    n = min(n, h * w)
    grid = rng.random((b, h, w)) < density
    pos = np.stack([np.stack(np.unravel_index(rng.choice(h * w, n, replace=False), (h, w)), -1) for _ in range(b)])
    goals = np.stack([rng.integers(0, h, (n,)), rng.integers(0, w, (n,))], -1)[None].repeat(b, 0)
    got, gv = ob.observe(grid, pos, goals, fov)
    want, wv = ob.observe_numpy(grid, pos, goals, fov)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(gv, wv)


def test_compiled_core_rejects_bad_shapes_and_cells():
    import pytest

    from sim import observe as ob

    if ob._native is None:
        pytest.skip("compiled core not built")
    grid = np.zeros((1, 4, 4), bool)
    out = np.zeros((1, 1, 4, 3, 3), np.float32)
    with pytest.raises(ValueError, match="outside"):
        ob._native.observe_into(grid, np.array([[[4, 0]]]), np.array([[[0, 0]]]), 3, out)
    with pytest.raises(ValueError, match="writable C-contiguous"):
        ob._native.observe_into(grid, np.array([[[1, 1]]]), np.array([[[0, 0]]]), 5, out)
    with pytest.raises(ValueError, match="expected"):
        ob._native.observe_into(grid[0], np.array([[1, 1]]), np.array([[0, 0]]), 3, out)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 10**6), st.integers(3, 20), st.integers(1, 30), st.sampled_from([3, 5, 11]))
def test_one_agent_observes_from_what_its_neighbours_told_it(seed, size, n, fov):
    """observe_one, from the agent's own cell and goal and the (cell, goal) of the agents inside
    its window only, equals its row of the fleet-wide observe; agents outside change nothing."""
    from sim.observe import observe_one

    rng = np.random.default_rng(seed)
    grid = rng.random((size, size)) < 0.2
    free = np.argwhere(~grid)
    n = min(n, len(free))
    if n == 0:
        return
    pos = free[rng.permutation(len(free))[:n]]
    goals = free[rng.integers(0, len(free), n)]
    obs, vec = observe(grid[None], pos[None], goals[None], fov)
    r = fov // 2
    for i in range(n):
        near = [(pos[j], goals[j]) for j in range(n) if j != i and (np.abs(pos[j] - pos[i]) <= r).all()]
        o, v = observe_one(grid, pos[i], goals[i], near, fov)
        assert np.array_equal(o, obs[0, i]) and np.array_equal(v, vec[0, i])
        if len(near) < n - 1:  # everyone, far ones included: the same
            o2, _ = observe_one(grid, pos[i], goals[i], [(pos[j], goals[j]) for j in range(n) if j != i], fov)
            assert np.array_equal(o2, obs[0, i])


def test_observe_many_equals_observe_one_of_each_agent():
    """observe_many (one observe call per number of neighbours) gives every agent exactly what
    observe_one gives it; an exact small case first."""
    from sim.observe import observe_many, observe_one

    grid = np.zeros((3, 3), bool)
    grid[0, 2] = True
    (o, v), = observe_many(grid, [((1, 1), (2, 2), [((0, 0), (2, 0))])], fov=3)
    want = np.zeros((4, 3, 3), np.float32)
    want[AGENTS, 1, 1] = want[AGENTS, 0, 0] = 1  # itself and its neighbour
    want[OWN_GOAL, 2, 2] = want[AGENT_GOALS, 2, 0] = 1
    want[OBSTACLES, 0, 2] = 1
    assert np.array_equal(o, want) and np.allclose(v, [2 ** -0.5, 2 ** -0.5, 2 ** 0.5]) and not o.flags.writeable
    rng = np.random.default_rng(5)
    grid = rng.random((12, 12)) < 0.2
    free = np.argwhere(~grid)
    pos, goals = free[rng.permutation(len(free))[:20]], free[rng.integers(0, len(free), 20)]
    agents = []
    for i in range(20):  # 0 .. several neighbours each, some far ones included
        near = [(tuple(pos[j]), tuple(goals[j])) for j in range(20) if j != i and rng.random() < 0.3]
        agents.append((tuple(pos[i]), tuple(goals[i]), near))
    assert len({len(n) for _, _, n in agents}) > 2
    for (o, v), (p, g, near) in zip(observe_many(grid, agents, fov=5), agents):
        o1, v1 = observe_one(grid, p, g, near, fov=5)
        assert np.array_equal(o, o1) and np.array_equal(v, v1)
    # everyone heard everyone in view (one fleet-wide observe), but agent 0 with another goal for one
    # neighbour and agent 1 with a far one too (both observed apart)
    agents = [(tuple(pos[i]), tuple(goals[i]), [(tuple(pos[j]), tuple(goals[j])) for j in range(20)
                                                 if j != i and (np.abs(pos[j] - pos[i]) <= 2).all()]) for i in range(20)]
    assert agents[0][2] and agents[1][2]
    agents[0][2][0] = ((agents[0][2][0][0][0], agents[0][2][0][0][1]), agents[0][0])  # (its goal: agent 0's cell)
    agents[1][2].append(((0, 0), (1, 1)))
    fleet = observe(grid[None], pos[None], goals[None], 5)
    for k, ((o, v), (p, g, near)) in enumerate(zip(observe_many(grid, agents, fov=5), agents)):
        o1, v1 = observe_one(grid, p, g, near, fov=5)
        assert np.array_equal(o, o1) and np.array_equal(v, v1)
        assert np.array_equal(o, fleet[0][0, k]) == (k != 0)  # (a far neighbour leaves no trace)
    # three of them listed, the fleet given (all 20; agent 5 is none of its rows): the same again
    book = [(tuple(pos[j]), tuple(goals[j])) for j in range(20)]
    some = [agents[3], agents[0], agents[5]]
    for (o, v), (p, g, near) in zip(observe_many(grid, some, fov=5, fleet=book, rows=[3, 0, None]), some):
        o1, v1 = observe_one(grid, p, g, near, fov=5)
        assert np.array_equal(o, o1) and np.array_equal(v, v1)
