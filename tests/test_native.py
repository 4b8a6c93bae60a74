"""The compiled core pico_native: BFS distance maps against a Python BFS and the numpy
fallback, input checks, and the raw odrmstar return values."""
from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pico_native
from sim.distance import distance_maps_numpy, guided_distance_maps_numpy, move_costs
from sim.odrmstar import distance_maps


def bfs(grid: np.ndarray, goal) -> np.ndarray:
    h, w = grid.shape
    d = np.full((h, w), -1, np.int32)
    if grid[goal]:
        return d
    d[goal] = 0
    q = deque([goal])
    while q:
        r, c = q.popleft()
        for rr, cc in ((r, c + 1), (r + 1, c), (r, c - 1), (r - 1, c)):
            if 0 <= rr < h and 0 <= cc < w and not grid[rr, cc] and d[rr, cc] < 0:
                d[rr, cc] = d[r, c] + 1
                q.append((rr, cc))
    return d


def test_distance_maps_exact_values():
    grid = np.array([[0, 0, 0, 0, 0],
                     [0, 1, 1, 1, 0],
                     [0, 0, 0, 1, 1]], dtype=bool)
    d = distance_maps(grid, np.array([[0, 0], [2, 2]]))
    assert d.dtype == np.int32 and d.shape == (2, 3, 5)
    np.testing.assert_array_equal(d[0], [[0, 1, 2, 3, 4], [1, -1, -1, -1, 5], [2, 3, 4, -1, -1]])
    np.testing.assert_array_equal(d[1], [[4, 5, 6, 7, 8], [3, -1, -1, -1, 9], [2, 1, 0, -1, -1]])


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), h=st.integers(1, 12), w=st.integers(1, 12),
       density=st.floats(0.0, 0.6), n=st.integers(1, 5))
def test_distance_maps_equal_python_bfs(seed, h, w, density, n):
    rng = np.random.default_rng(seed)
    grid = rng.random((h, w)) < density
    goals = np.stack([rng.integers(0, h, n), rng.integers(0, w, n)], axis=1)  # obstacles too
    got = distance_maps(grid, goals)
    want = np.stack([bfs(grid, tuple(g)) for g in goals.tolist()])
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got, distance_maps_numpy(grid, goals))


def test_distance_maps_bad_input():
    grid = np.zeros((3, 3), dtype=bool)
    with pytest.raises(ValueError, match="outside"):
        distance_maps(grid, np.array([[3, 0]]))
    with pytest.raises(ValueError, match="shape"):
        pico_native.distance_maps(grid, np.zeros((2, 3), dtype=np.int64))
    with pytest.raises(ValueError, match="2-D"):
        pico_native.distance_maps(np.zeros(4, dtype=bool), np.zeros((1, 2), dtype=np.int64))
    # any array-like converts as numpy does (truthy = obstacle); the result is a writable array
    d = pico_native.distance_maps([[0, 1], [0, 0]], [[0, 0]])
    assert d.dtype == np.int32 and d.flags.writeable
    np.testing.assert_array_equal(d[0], [[0, -1], [1, 2]])


def test_raw_odrmstar_result():
    grid = np.zeros((1, 4), dtype=bool)
    status, paths, expanded, peak = pico_native.odrmstar(
        grid, np.array([[0, 0], [0, 1]]), np.array([[0, 2], [0, 3]]), 1.0, 1.0, 64.0)
    assert status == "solved" and expanded >= 2 and peak > 0
    # agent 1 leads, agent 0 follows into the cell it vacates
    np.testing.assert_array_equal(paths, [[[0, 0], [0, 1], [0, 2]], [[0, 1], [0, 2], [0, 3]]])
    status, paths, _, _ = pico_native.odrmstar(
        grid, np.array([[0, 0], [0, 1]]), np.array([[0, 2], [0, 3]]), 1.0, 1.0, 64.0, "id_order")
    # with the id-order rule agent 0 may not follow agent 1 in the same step: it waits once
    assert status == "solved"
    np.testing.assert_array_equal(paths[0], [[0, 0], [0, 0], [0, 1], [0, 2]])


def test_raw_odrmstar_rejects_bad_limits():
    grid = np.zeros((2, 2), dtype=bool)
    s, g = np.array([[0, 0]]), np.array([[1, 1]])
    for kw in ({"eps": 0.9}, {"eps": float("nan")}, {"time_limit": -1.0}, {"memory_mb": 0.0}):
        with pytest.raises(ValueError):
            pico_native.odrmstar(grid, s, g, **kw)


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), h=st.integers(1, 12), w=st.integers(1, 12),
       density=st.floats(0.0, 0.6), n=st.integers(1, 5), against=st.integers(1, 40), lanes=st.integers(0, 5))
def test_guided_distance_maps_equal_the_numpy_layers(seed, h, w, density, n, against, lanes):
    """The compiled Dijkstra of Settings.highways == the numpy fallback (itself checked against a
    Python Dijkstra in tests/test_highways.py), goals on obstacles too."""
    rng = np.random.default_rng(seed)
    grid = rng.random((h, w)) < density
    goals = np.stack([rng.integers(0, h, n), rng.integers(0, w, n)], axis=1)
    got = np.asarray(pico_native.guided_distance_maps(grid, goals, move_costs(grid, against, lanes)))
    assert got.dtype == np.int32 and got.shape == (n, h, w)
    np.testing.assert_array_equal(got, guided_distance_maps_numpy(grid, goals, against, lanes))


def test_guided_distance_maps_bad_input():
    grid = np.zeros((3, 3), dtype=bool)
    costs = move_costs(grid, 3)
    with pytest.raises(ValueError, match="outside"):
        pico_native.guided_distance_maps(grid, np.array([[3, 0]]), costs)
    with pytest.raises(ValueError, match=r"costs must have shape \(5, 3, 3\)"):
        pico_native.guided_distance_maps(grid, np.array([[0, 0]]), costs[:4])
    costs[2, 1, 1] = 0
    with pytest.raises(ValueError, match=">= 1"):
        pico_native.guided_distance_maps(grid, np.array([[0, 0]]), costs)
