"""Local coordination (sim/coordinate.py): exact claims, follows and chains; no collision under
the `pico` rules (and, following any id, the `simultaneous` ones) for any input; the per-agent form equals the batched one on the claims of the
agents in view; the yield rule; PicoPolicy with it on is collision-free."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sim.actions import DELTAS, EAST, NORTH, SOUTH, STAY, WEST
from sim.coordinate import MAX_DEPTH, resolve, resolve_many, resolve_one, waiting, yielders, yields_one
from sim.rules import Event, step
from sim.settings import Settings
from tests.test_export import exported, random_instance  # noqa: F401  (the exported-model fixture)


def one(grid, pos, actions, prec, depth=MAX_DEPTH, rules="pico"):
    return resolve(np.asarray(grid, bool)[None], np.array(pos)[None], np.array(actions)[None],
                   np.array(prec, float)[None], depth, rules)[0].tolist()


OPEN = np.zeros((3, 4), dtype=bool)


def test_the_higher_priority_wins_an_empty_cell_then_the_lower_id():
    pos = [(0, 0), (0, 2)]  # both want (0, 1)
    assert one(OPEN, pos, [EAST, WEST], [0.1, 0.9]) == [STAY, WEST]
    assert one(OPEN, pos, [EAST, WEST], [0.9, 0.1]) == [EAST, STAY]
    assert one(OPEN, pos, [EAST, WEST], [0.5, 0.5]) == [EAST, STAY]  # tie: the lower id


def test_following_goes_only_behind_a_lower_id_that_surely_leaves():
    # 0 at (0,1) moves east into an empty cell; 1 at (0,0) follows it: 0 steps first, so it goes
    assert one(OPEN, [(0, 1), (0, 0)], [EAST, EAST], [0, 0]) == [EAST, EAST]
    # the same train with the ids the other way round: 1 would find 0 still there
    assert one(OPEN, [(0, 0), (0, 1)], [EAST, EAST], [0, 0]) == [STAY, EAST]
    # the leader loses its own cell to a higher priority: the follower stays too
    pos = [(0, 1), (0, 0), (0, 3)]
    assert one(OPEN, pos, [EAST, EAST, WEST], [0, 0, 1]) == [STAY, STAY, WEST]
    # the leader stays: no follow
    assert one(OPEN, [(0, 1), (0, 0)], [STAY, EAST], [0, 0]) == [STAY, STAY]


def test_under_the_simultaneous_rules_an_agent_follows_any_id():
    # the train that breaks under pico (1 ahead of 0) moves as one when all move at once
    assert one(OPEN, [(0, 0), (0, 1)], [EAST, EAST], [0, 0], rules="simultaneous") == [EAST, EAST]
    pos = [(0, 0), (0, 1), (0, 2)]  # ids rising towards the head: pico moves only the head
    assert one(OPEN, pos, [EAST] * 3, [0] * 3) == [STAY, STAY, EAST]
    assert one(OPEN, pos, [EAST] * 3, [0] * 3, rules="simultaneous") == [EAST] * 3
    # still no swaps, no rotations, no follow behind a leader that stays or loses its cell
    assert one(OPEN, [(0, 0), (0, 1)], [EAST, WEST], [0, 0], rules="simultaneous") == [STAY, STAY]
    square = [(0, 0), (0, 1), (1, 1), (1, 0)]
    assert one(OPEN, square, [EAST, SOUTH, WEST, NORTH], [0] * 4, rules="simultaneous") == [STAY] * 4
    assert one(OPEN, [(0, 0), (0, 1)], [EAST, STAY], [0, 0], rules="simultaneous") == [STAY, STAY]
    pos = [(0, 0), (0, 1), (0, 3)]  # 1 loses (0, 2) to 2's higher precedence: 0 stays behind it
    assert one(OPEN, pos, [EAST, EAST, WEST], [0, 0, 1], rules="simultaneous") == [STAY, STAY, WEST]
    with pytest.raises(ValueError, match="unknown step rules"):
        one(OPEN, pos, [EAST, EAST, WEST], [0, 0, 1], rules="diagonal")


def test_no_swaps_and_no_rotations():
    assert one(OPEN, [(0, 0), (0, 1)], [EAST, WEST], [0, 0]) == [STAY, STAY]
    square = [(0, 0), (0, 1), (1, 1), (1, 0)]  # a cycle of four, each into the next one's cell
    assert one(OPEN, square, [EAST, SOUTH, WEST, NORTH], [0, 0, 0, 0]) == [STAY] * 4


def test_chains_are_followed_down_to_the_depth():
    # a train 3 -> 2 -> 1 -> 0 -> empty cell, ids decreasing towards the head
    pos = [(0, 3), (0, 2), (0, 1), (0, 0)]
    acts = [SOUTH, EAST, EAST, EAST]
    assert one(OPEN, pos, acts, [0] * 4, depth=3) == acts
    assert one(OPEN, pos, acts, [0] * 4, depth=2) == [SOUTH, EAST, EAST, STAY]
    assert one(OPEN, pos, acts, [0] * 4, depth=0) == [SOUTH, STAY, STAY, STAY]
    with pytest.raises(ValueError, match="depth"):
        one(OPEN, pos, acts, [0] * 4, depth=-1)
    with pytest.raises(ValueError, match="depth"):  # the agents' own form: only what their view holds
        resolve_one(0, [(k, *pos[k], acts[k], 0.0) for k in range(4)], depth=MAX_DEPTH + 1)


def test_depth_none_follows_chains_of_any_length():
    """What one coordinator hearing every claim would settle: a train of 6 in a row moves as one
    under the simultaneous rules; the agents' own limit (3 links) stops the last two."""
    grid = np.zeros((1, 8), dtype=bool)
    pos = [(0, k) for k in range(6)]  # the head (0, 5) moves into the free (0, 6)
    acts = [EAST] * 6
    assert one(grid, pos, acts, [0] * 6, depth=None, rules="simultaneous") == acts
    assert one(grid, pos, acts, [0] * 6, rules="simultaneous") == [STAY, STAY] + [EAST] * 4
    # and never more than a chain can carry: the head blocked, nobody goes
    assert one(grid, pos, acts[:5] + [STAY], [0] * 6, depth=None, rules="simultaneous") == [STAY] * 6


def test_moves_into_obstacles_and_off_the_map_become_stay():
    grid = OPEN.copy()
    grid[1, 1] = True
    assert one(grid, [(0, 1), (0, 0)], [SOUTH, NORTH], [0, 0]) == [STAY, STAY]


@st.composite
def scenes(draw):
    h, w = draw(st.integers(2, 7)), draw(st.integers(2, 7))
    grid = np.array(draw(st.lists(st.booleans(), min_size=h * w, max_size=h * w)), bool).reshape(h, w)
    free = np.argwhere(~grid)
    if len(free) == 0:
        grid[0, 0] = False
        free = np.argwhere(~grid)
    n = draw(st.integers(1, len(free)))
    pick = draw(st.permutations(range(len(free))))[:n]
    acts = draw(st.lists(st.integers(0, 4), min_size=n, max_size=n))
    prec = draw(st.lists(st.sampled_from([0.0, 0.5, 1.0, 2.0]), min_size=n, max_size=n))  # ties too
    return grid, free[pick], np.array(acts), np.array(prec)


@settings(max_examples=300, deadline=None)
@given(scenes(), st.integers(0, MAX_DEPTH))
def test_every_resolved_move_goes_under_pico_and_only_moves_are_dropped(scene, depth):
    grid, pos, acts, prec = scene
    out = np.array(one(grid, pos, acts, prec, depth))
    assert ((out == acts) | (out == STAY)).all()
    _, ev = step(grid[None], pos[None], out[None], "pico")
    assert (ev[0][out != STAY] == Event.MOVED).all()


@settings(max_examples=300, deadline=None)
@given(scenes(), st.integers(0, MAX_DEPTH))
def test_every_resolved_move_goes_under_simultaneous_rules_too(scene, depth):
    grid, pos, acts, prec = scene
    out = np.array(one(grid, pos, acts, prec, depth, "simultaneous"))
    assert ((out == acts) | (out == STAY)).all()
    assert (out != STAY).sum() >= (np.array(one(grid, pos, acts, prec, depth)) != STAY).sum()
    _, ev = step(grid[None], pos[None], out[None], "simultaneous")
    assert (ev[0][out != STAY] == Event.MOVED).all()


@settings(max_examples=150, deadline=None)
@given(scenes(), st.integers(0, MAX_DEPTH), st.sampled_from(["pico", "simultaneous"]))
def test_per_agent_form_equals_batched_on_the_claims_in_view(scene, depth, rules):
    grid, pos, acts, prec = scene
    want = one(grid, pos, acts, prec, depth, rules)
    tgt = pos + DELTAS[acts]
    h, w = grid.shape
    inside = (tgt >= 0).all(1) & (tgt[:, 0] < h) & (tgt[:, 1] < w)
    free = inside.copy()
    free[inside] = ~grid[tgt[inside, 0], tgt[inside, 1]]
    claimed = np.where(free, acts, STAY)  # each agent drops its own blocked move
    claims = [(i, *pos[i], claimed[i], prec[i]) for i in range(len(pos))]
    views = [[c for c in claims if max(abs(c[1] - pos[i][0]), abs(c[2] - pos[i][1])) <= 5] for i in range(len(pos))]
    for i in range(len(pos)):
        assert resolve_one(i, views[i], depth, rules) == want[i]
    # all agents at once, each from its own view (rows of different lengths and boxes), in any order
    order = np.random.default_rng(len(pos)).permutation(len(pos)).tolist()
    assert resolve_many(order, [views[i][::-1] for i in order], depth, rules) == [int(want[i]) for i in order]


def test_resolve_many_pads_rows_of_other_lengths():
    """Row 0 alone: 0 wins the cell (1, 2) over 1 (lower id on equal precedence) and 2 follows 0;
    row 1 hears 1 only, whose move then goes; row 2 is 3 alone far away, its move goes."""
    claims = [(0, 1, 1, EAST, 0.5), (1, 0, 2, SOUTH, 0.5), (2, 1, 0, EAST, 0.1)]
    assert [resolve_one(i, claims) for i in range(3)] == [EAST, STAY, EAST]
    rows = [claims, [claims[1]], [(3, 9, 9, SOUTH, -1.0)], claims]
    assert resolve_many([0, 1, 3, 2], rows) == [EAST, SOUTH, SOUTH, EAST]
    assert resolve_many([], []) == []


def test_resolve_one_checks_its_claims():
    with pytest.raises(ValueError, match="itself"):
        resolve_one(3, [(0, 0, 0, EAST, 0.0)])
    with pytest.raises(ValueError, match="more than one"):
        resolve_one(0, [(0, 0, 0, EAST, 0.0), (0, 1, 1, STAY, 0.0)])


def test_yield_rule():
    pos = np.array([[(0, 0), (0, 1), (2, 2)]])
    on_goal = np.array([[True, False, True]])
    wait = waiting(np.array([[4, 3, 9]]), on_goal)
    assert wait.tolist() == [[0, 3, 0]]
    assert yielders(pos, on_goal, wait, after=3).tolist() == [[True, False, False]]
    assert yielders(pos, on_goal, wait, after=4).tolist() == [[False, False, False]]
    assert yields_one((0, 0), True, [(0, 1, 3), (2, 2, 0)], after=3)
    assert not yields_one((0, 0), False, [(0, 1, 3)], after=3)
    assert not yields_one((0, 0), True, [(1, 1, 9)], after=3)  # diagonal: not a 4-neighbour


def test_coordinated_policy_never_collides(exported):
    from models.export import load_model
    from models.policy import PicoPolicy, PolicyConfig
    from sim.env import BatchEnv

    model = load_model(exported[1])
    for cfg in (PolicyConfig(settings=Settings(coordinate=True)), PolicyConfig(settings=Settings(coordinate=True, unstick=3, yield_after=2, goal_bias=1.0)),
                PolicyConfig(priority="heuristic", settings=Settings(coordinate=True))):
        env = BatchEnv([random_instance(40 + k, side=8, n=12) for k in range(3)], max_steps=30)
        pol = PicoPolicy(model, cfg)
        rng = np.random.default_rng(1)
        pol.reset(env, rng)
        while not env.done.all():
            env.step(pol.act(env, rng))
        assert env.counts["CA"].sum() == 0 and env.counts["CO"].sum() == 0 and env.counts["OOB"].sum() == 0
        assert env.counts["moves"].sum() > 0


def test_policy_config_checks_the_coordination_fields():
    from models.policy import PolicyConfig

    with pytest.raises(ValueError, match="yield_after"):
        PolicyConfig(settings=Settings(yield_after=-1))
    with pytest.raises(ValueError, match="goal_bias"):
        PolicyConfig(settings=Settings(goal_bias=float("nan")))
    with pytest.raises(ValueError, match="shield"):
        PolicyConfig(settings=Settings(shield=True, coordinate=True))


def test_a_late_goal_gives_the_agent_the_distance_map_of_that_goal(exported):
    import torch

    from models.export import load_model
    from models.policy import AgentPolicy, PolicyConfig
    from sim.distance import distance_maps
    from sim.observe import observe

    inst = random_instance(5, side=8, n=2)
    a = AgentPolicy(load_model(exported[1]), 0, PolicyConfig(settings=Settings(goal_bias=1.0)))
    start, goal = tuple(inst.starts[0]), tuple(inst.goals[0])
    a.reset(start, start)  # the goal has not come yet (ROS: separate topics)
    a.set_map(inst.grid)
    a.set_goal(goal)
    obs, gv = observe(inst.grid[None], inst.starts[None], inst.goals[None], 11)
    a.encode(obs[0, 0], gv[0, 0], start, goal)
    a.choose(torch.zeros(1, 5))
    assert a.goal == goal and np.array_equal(a.dist, distance_maps(inst.grid, np.array([goal]))[0])
    assert not a.no_map
    a.set_map(None)
    a.choose(torch.zeros(1, 5))
    assert a.no_map  # no map: chosen without the bias, flagged for the agent's counters


# ---- learn_distance (sim.distance.learn_distance: LRTA*'s update of the agent's own map) ----

from sim.distance import UNREACHABLE, distance_maps, learn_distance  # noqa: E402

FREE = np.ones(5, dtype=bool)


def test_learn_distance_raises_a_cell_whose_way_on_is_blocked():
    grid = np.zeros((3, 3), dtype=bool)
    dist = distance_maps(grid, np.array([(0, 2)]))  # (1, 3, 3): (0,0) is 2 away
    learn_distance(dist, np.array([(0, 0)]), FREE[None], np.array([False]))
    assert dist[0, 0, 0] == 2  # the way on (east, 1) is free: nothing to learn
    free = FREE.copy()
    free[EAST] = False  # an agent stands east: the best free neighbour is south, 3 away
    nd = learn_distance(dist, np.array([(0, 0)]), free[None], np.array([False]))
    assert dist[0].tolist() == [[4, 1, 0], [3, 2, 1], [4, 3, 2]]  # only the agent's cell rose
    assert nd[0].tolist() == [4, 1, 3, UNREACHABLE, UNREACHABLE]  # what each move leads to, after it
    learn_distance(dist, np.array([(0, 1)]), np.zeros((1, 5), bool), np.array([False]))
    assert dist[0, 0, 1] == 1  # no free neighbour: unchanged
    on_goal = distance_maps(grid, np.array([(0, 2)]))
    learn_distance(on_goal, np.array([(0, 2)]), np.array([[True, False, True, True, True]]), np.array([True]))
    assert on_goal[0, 0, 2] == 0  # the goal stays 0


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 5), ticks=st.integers(1, 8))
def test_learned_distances_only_rise_and_only_where_agents_stand(seed, n, ticks):
    rng = np.random.default_rng(seed)
    grid = rng.random((6, 6)) < 0.2
    free_cells = np.argwhere(~grid)
    goals = free_cells[rng.choice(len(free_cells), n)]
    dist = distance_maps(grid, goals).astype(np.int64)
    before = dist.copy()
    stood = np.zeros_like(dist, dtype=bool)
    for _ in range(ticks):
        pos = free_cells[rng.choice(len(free_cells), n)]
        on_goal = (pos == goals).all(-1)
        learn_distance(dist, pos, rng.random((n, 5)) < 0.6, on_goal)
        stood[np.arange(n), pos[:, 0], pos[:, 1]] |= ~on_goal
    assert (dist >= before).all() and (dist[~stood] == before[~stood]).all()
    assert (dist[np.arange(n), goals[:, 0], goals[:, 1]] == 0).all()


def test_policy_config_learn_distance_needs_goal_bias():
    from models.policy import PolicyConfig

    with pytest.raises(ValueError, match="learn_distance needs goal_bias"):
        PolicyConfig(settings=Settings(learn_distance=True))
    assert PolicyConfig(settings=Settings(goal_bias=1.0, learn_distance=True)).settings.learn_distance
