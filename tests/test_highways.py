"""Highways (Settings.highways, sim.distance.corridor_directions / guided_distance_maps): the
corridor rule, the guided distance (exact values, a Dijkstra reference, invariants against BFS),
the setting's flag and checks, and the agent protocol still equal to the batched policy."""
from __future__ import annotations

import argparse
import heapq

import numpy as np
import pytest
from hypothesis import given, settings as hsettings, strategies as st

from sim import settings
from sim.actions import DELTAS, EAST, NORTH, SOUTH, WEST
from sim.distance import (UNREACHABLE, against_penalty, corridor_directions, distance_maps, distance_maps_numpy,
                          guided_distance_maps, learn_distance, move_costs, next_cell_distance)
from sim.settings import PRESETS, Settings, SettingsError

# 3 x 5: two pillars make 1-wide passages: (0,1) (0,3) (2,1) (2,3) horizontal, (1,0) (1,2) (1,4) vertical
TINY = np.array([[0, 0, 0, 0, 0],
                 [0, 1, 0, 1, 0],
                 [0, 0, 0, 0, 0]], dtype=bool)


def test_corridor_directions_alternate_by_rank():
    # rows 0 and 2 hold horizontal corridors: east, then west; columns 0, 2, 4: south, north, south
    want = np.array([[0, EAST, 0, EAST, 0],
                     [SOUTH, 0, NORTH, 0, SOUTH],
                     [0, WEST, 0, WEST, 0]])
    assert np.array_equal(corridor_directions(TINY), want)
    # ranks, not parity: vertical aisles at columns 1 and 5 (both odd) still go opposite ways
    shelves = np.ones((3, 7), dtype=bool)
    shelves[0, :] = shelves[2, :] = False
    shelves[1, 1] = shelves[1, 5] = False
    d = corridor_directions(shelves)
    assert (d[1, 1], d[1, 5]) == (SOUTH, NORTH)
    assert not corridor_directions(np.zeros((4, 4), dtype=bool)).any()  # open space: no corridor


def test_guided_distance_exact_on_the_tiny_map():
    """Goal (0,0), a move against a corridor costs 3 (worked by hand: e.g. (0,2) goes west into
    (0,1), an east corridor: 3 + 1 = 4; (0,4) is 3 + 5 = 8 west, or 1 + d(1,4) south with
    d(1,4) = 9, the way north into (0,4) being free only from (1,4) itself)."""
    got = guided_distance_maps(TINY, np.array([[0, 0]]), 3)[0]
    want = np.array([[0, 1, 4, 5, 8],
                     [1, -1, 5, -1, 9],
                     [4, 5, 6, 7, 8]])
    assert np.array_equal(got, want)
    bfs = np.array([[0, 1, 2, 3, 4],
                    [1, -1, 3, -1, 5],
                    [2, 3, 4, 5, 6]])
    assert np.array_equal(distance_maps(TINY, np.array([[0, 0]]))[0], bfs)
    assert np.array_equal(distance_maps(TINY, np.array([[0, 0]]), 3)[0], want)  # the one entry
    assert np.array_equal(guided_distance_maps(TINY, np.array([[0, 0]]), 1)[0], bfs)  # K = 1: plain BFS
    # a goal on an obstacle or off the map reaches nothing, as in BFS
    assert (guided_distance_maps(TINY, np.array([[1, 1], [5, 0]]), 3) == -1).all()
    with pytest.raises(ValueError, match="must be >= 1"):
        guided_distance_maps(TINY, np.array([[0, 0]]), 0)


def test_lanes_exact_on_an_open_square():
    """2 x 2, no corridor; lanes: row 0 east, row 1 west, column 0 south, column 1 north, a move
    against one costs 3. To (0,0): from (0,1) west against row 0 (3), from (1,0) north against
    column 0 (3), from (1,1) west along row 1 then 3 (4)."""
    open_ = np.zeros((2, 2), dtype=bool)
    assert np.array_equal(guided_distance_maps(open_, np.array([[0, 0]]), 1, 3)[0], [[0, 3], [3, 4]])
    assert np.array_equal(distance_maps(open_, np.array([[0, 0]]), 1, 3)[0], [[0, 3], [3, 4]])
    assert np.array_equal(guided_distance_maps(open_, np.array([[0, 0]]), 5)[0], [[0, 1], [1, 2]])  # no lanes
    costs = move_costs(open_, 1, 3)
    assert costs.shape == (5, 2, 2) and (costs[0] == 0).all()
    assert np.array_equal(costs[EAST], [[1, 1], [3, 3]]) and np.array_equal(costs[NORTH], [[3, 1], [3, 1]])


def test_a_move_is_priced_by_its_cost_plus_where_it_leads():
    """against_penalty: at (0,2) of TINY, west into (0,1) (an east corridor) and south into (1,2)
    (a north one) cost 3, so 2 beyond a step; east with (0,3)'s direction and north (off the map) 0."""
    costs = move_costs(TINY, 3)
    assert np.array_equal(against_penalty(costs, np.array([[0, 2]])), [[0, 0, 2, 2, 0]])
    pen = against_penalty(costs[None], np.array([[[0, 2], [2, 2]]]))  # batched: (B, N, 5)
    assert pen.shape == (1, 2, 5) and np.array_equal(pen[0, 1], [0, 2, 0, 0, 0])  # (2,3) goes west
    dist = guided_distance_maps(TINY, np.array([[0, 0]]), 3)[None]  # (1, 1, H, W)
    nd = next_cell_distance(dist, np.array([[[0, 2]]]), pen[:, :1])
    assert np.array_equal(nd[0, 0], [4, 5, 7, 1 + 2, UNREACHABLE])  # stay, E, S, W (d 1, cost 3), N
    # learn_distance prices the moves the same way: with west blocked by an agent, the cell rises
    # to the cheapest free move (east, 1 + 5), not to 1 + the nearest neighbour's distance
    d = dist.copy()
    free = np.array([[[True, True, True, False, False]]])
    got = learn_distance(d, np.array([[[0, 2]]]), free, np.array([[False]]), pen[:, :1])
    assert d[0, 0, 0, 2] == 6 and got[0, 0, 0] == 6 and got[0, 0, 2] == 7


def dijkstra(grid, goal, against, lanes=0):
    """Reference: least cost from every cell to `goal`, a move into a corridor cell against its
    direction costing `against` and, with lanes, a move into another free cell against its row's
    (east on even rows) or column's (south on even columns) lane costing `lanes` (written from
    the rule, cell by cell)."""
    h, w = grid.shape
    pref = corridor_directions(grid)
    opposite = {EAST: WEST, WEST: EAST, NORTH: SOUTH, SOUTH: NORTH}

    def lane_against(r, c, a):
        if not lanes or pref[r, c]:
            return False
        lane = (EAST if r % 2 == 0 else WEST) if a in (EAST, WEST) else (SOUTH if c % 2 == 0 else NORTH)
        return lane == opposite[a]

    dist = np.full((h, w), -1, dtype=np.int64)
    if not (0 <= goal[0] < h and 0 <= goal[1] < w) or grid[goal[0], goal[1]]:
        return dist
    best = {tuple(goal): 0}
    heap = [(0, tuple(goal))]
    while heap:
        d, (r, c) = heapq.heappop(heap)
        if d > best[(r, c)]:
            continue
        dist[r, c] = d
        for a in (EAST, SOUTH, WEST, NORTH):  # a move from (rr, cc) into (r, c) in direction a
            rr, cc = r - DELTAS[a, 0], c - DELTAS[a, 1]
            if 0 <= rr < h and 0 <= cc < w and not grid[rr, cc]:
                nd = d + (against if pref[r, c] == opposite[a] else lanes if lane_against(r, c, a) else 1)
                if nd < best.get((rr, cc), 1 << 60):
                    best[(rr, cc)] = nd
                    heapq.heappush(heap, (nd, (rr, cc)))
    return dist


@hsettings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), h=st.integers(1, 10), w=st.integers(1, 10),
       density=st.floats(0, 0.6), n=st.integers(1, 4), against=st.integers(1, 6), lanes=st.integers(0, 4))
def test_guided_distance_is_dijkstra_and_never_below_bfs(seed, h, w, density, n, against, lanes):
    rng = np.random.default_rng(seed)
    grid = rng.random((h, w)) < density
    goals = np.stack([rng.integers(0, h, n), rng.integers(0, w, n)], -1)
    got = guided_distance_maps(grid, goals, against, lanes)
    bfs = distance_maps_numpy(grid, goals)
    assert got.dtype == np.int32 and got.shape == (n, h, w)
    for i, g in enumerate(goals):
        assert np.array_equal(got[i], dijkstra(grid, g, against, lanes))
    assert np.array_equal(got >= 0, bfs >= 0)  # finite exactly where BFS is
    assert (got >= bfs).all()  # never shorter than BFS
    assert (got <= max(against, lanes) * bfs)[bfs >= 0].all()  # nor dearer than the BFS path at the top price
    free_goal = ~grid[goals[:, 0], goals[:, 1]]
    assert (got[np.arange(n), goals[:, 0], goals[:, 1]][free_goal] == 0).all()  # 0 at the goal
    if against == 1 and lanes <= 1:
        assert np.array_equal(got, bfs)


def test_the_setting_is_a_flag_a_ros_parameter_and_checked():
    from pico_ros.params import AGENT_PARAMETERS

    p = argparse.ArgumentParser()
    settings.add_arguments(p)
    s, name, over = settings.from_args(p.parse_args(["--highways", "30"]))
    assert s == Settings(**{**settings.as_mapping(PRESETS["fleet"]), "highways": 30}) and over == {"highways": 30}
    assert "highways" in AGENT_PARAMETERS
    assert Settings().highways == 0 and PRESETS["fleet"].highways == 0
    with pytest.raises(SettingsError, match="highways needs goal_bias"):
        Settings(highways=3)
    with pytest.raises(SettingsError, match="highways must be an int >= 0"):
        Settings(highways=-1, goal_bias=1.0)
    assert Settings(highways=3, ablation="no_network").highways == 3  # distance-ranked: fine alone
    assert settings.from_args(p.parse_args(["--highways", "30", "--lanes", "3"]))[2] == {"highways": 30, "lanes": 3}
    assert "lanes" in AGENT_PARAMETERS
    with pytest.raises(SettingsError, match="lanes needs highways"):
        Settings(goal_bias=1.0, lanes=3)
