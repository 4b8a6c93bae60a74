"""The PIBT collision shield (sim/pibt.py): exact pushes, follows, backtracking; no collision
under the `pico` rules for any input; the batch Shield; PicoPolicy with the shield on."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sim.actions import EAST, NORTH, SOUTH, STAY, WEST
from sim.distance import UNREACHABLE, next_cell_distance
from sim.pibt import Shield, ShieldConfig, pibt_one, priority_order
from sim.rules import Event, step

NEG = -np.inf


def prefer(*ranked):
    """Scores (5,) that rank the given actions first to last; the others are never taken."""
    s = np.full(5, NEG)
    for k, a in enumerate(ranked):
        s[a] = float(len(ranked) - k)
    return s


def pocket():
    """2x3: a corridor on row 0 with a pocket below its middle cell."""
    grid = np.array([[0, 0, 0], [1, 0, 1]], dtype=bool)
    return grid


def test_a_lower_priority_higher_id_holder_is_pushed_aside_and_the_asker_waits():
    pos = np.array([(0, 0), (0, 1)])
    scores = np.stack([prefer(EAST), prefer(STAY, SOUTH)])
    acts = pibt_one(pocket(), pos, scores, order=np.array([0, 1]))
    # Agent 1 moves after agent 0 in id order, so agent 0 cannot follow it this step: it waits.
    assert acts.tolist() == [STAY, SOUTH]


def test_an_asker_follows_a_lower_id_holder_that_it_pushes():
    pos = np.array([(0, 1), (0, 0)])
    scores = np.stack([prefer(STAY, SOUTH), prefer(EAST)])
    acts = pibt_one(pocket(), pos, scores, order=np.array([1, 0]))
    assert acts.tolist() == [SOUTH, EAST]
    new, ev = step(pocket()[None], pos[None], acts[None])
    assert ev[0].tolist() == [Event.MOVED, Event.MOVED] and new[0].tolist() == [[1, 1], [0, 1]]


def test_a_holder_that_cannot_leave_makes_the_asker_take_its_next_choice():
    grid = np.zeros((1, 3), dtype=bool)
    pos = np.array([(0, 1), (0, 2)])  # agent 1 at the dead end: its only way out is agent 0's cell
    scores = np.stack([prefer(EAST, WEST), prefer(STAY, WEST)])
    assert pibt_one(grid, pos, scores, order=np.array([0, 1])).tolist() == [WEST, STAY]


def test_no_swaps():
    grid = np.zeros((1, 2), dtype=bool)
    pos = np.array([(0, 0), (0, 1)])
    scores = np.stack([prefer(EAST, STAY), prefer(WEST, STAY)])
    for order in ([0, 1], [1, 0]):
        assert pibt_one(grid, pos, scores, order=np.array(order)).tolist() == [STAY, STAY]


def test_the_first_in_order_wins_a_contested_empty_cell():
    grid = np.zeros((1, 3), dtype=bool)
    pos = np.array([(0, 0), (0, 2)])
    scores = np.stack([prefer(EAST, STAY), prefer(WEST, STAY)])
    assert pibt_one(grid, pos, scores, order=np.array([1, 0])).tolist() == [STAY, WEST]
    assert pibt_one(grid, pos, scores, order=np.array([0, 1])).tolist() == [EAST, STAY]


def test_priority_order_is_age_then_learned_then_lower_id():
    assert priority_order(np.array([0, 3, 3, 1]), np.array([0.9, 0.1, 0.5, 0.5])).tolist() == [2, 1, 3, 0]
    assert priority_order(np.array([2, 2]), np.array([0.5, 0.5])).tolist() == [0, 1]


def test_next_cell_distance():
    grid = np.array([[0, 0, 0], [1, 0, 1]], dtype=bool)
    from sim.distance import distance_maps
    dist = distance_maps(grid, np.array([(0, 2)]))
    d = next_cell_distance(dist, np.array([(0, 1)]))
    # stay, east, south, west, north from (0, 1) with the goal at (0, 2)
    assert d[0].tolist() == [1, 0, 2, 2, UNREACHABLE]
    # batched over episodes: (B, N, H, W) maps, (B, N, 2) positions
    both = next_cell_distance(np.stack([dist, dist]), np.array([[(0, 1)], [(0, 0)]]))
    assert both.shape == (2, 1, 5) and both[1, 0].tolist() == [2, 1, UNREACHABLE, UNREACHABLE, UNREACHABLE]


@st.composite
def scenes(draw):
    h, w = draw(st.integers(1, 6)), draw(st.integers(1, 6))
    grid = np.array(draw(st.lists(st.booleans(), min_size=h * w, max_size=h * w)), dtype=bool).reshape(h, w)
    free = [tuple(c) for c in np.argwhere(~grid).tolist()]
    if not free:
        grid[0, 0] = False
        free = [(0, 0)]
    cells = draw(st.lists(st.sampled_from(free), min_size=1, max_size=len(free), unique=True))
    n = len(cells)
    scores = np.array(draw(st.lists(st.sampled_from([NEG, -2.0, -1.0, 0.0, 0.5, 1.0, 3.0]),
                                    min_size=5 * n, max_size=5 * n))).reshape(n, 5)
    order = np.array(draw(st.permutations(list(range(n)))))
    return grid, np.array(cells), scores, order


@settings(max_examples=300, deadline=None)
@given(scenes())
def test_the_shielded_joint_action_runs_without_any_collision_under_pico(scene):
    grid, pos, scores, order = scene
    acts = pibt_one(grid, pos, scores, order)
    assert acts.shape == (len(pos),) and ((acts >= 0) & (acts < 5)).all()
    new, ev = step(grid[None], pos[None], acts[None], "pico")
    ev = ev[0]
    # every move asked for goes through: no agent, obstacle or border collision
    assert set(ev.tolist()) <= {Event.STAY, Event.MOVED}
    assert ((ev == Event.MOVED) == (acts != STAY)).all()
    assert len({tuple(c) for c in new[0].tolist()}) == len(pos)
    # a move the agent ranked -inf is never taken (staying is the fallback)
    chosen = scores[np.arange(len(pos)), acts]
    assert (np.isfinite(chosen) | (acts == STAY)).all()
    assert np.array_equal(acts, pibt_one(grid, pos, scores, order))  # deterministic


def test_under_the_simultaneous_rules_pibt_follows_any_id_and_rotates():
    pos = np.array([(0, 0), (0, 1)])  # the pico case above: 0 waits behind the higher id 1
    scores = np.stack([prefer(EAST), prefer(STAY, SOUTH)])
    assert pibt_one(pocket(), pos, scores, np.array([0, 1]), follow_any=True).tolist() == [EAST, SOUTH]
    square = np.array([(0, 0), (0, 1), (1, 1), (1, 0)])  # each wants the next one's cell
    scores = np.stack([prefer(EAST), prefer(SOUTH), prefer(WEST), prefer(NORTH)])
    grid = np.zeros((2, 2), dtype=bool)
    assert pibt_one(grid, square, scores, np.arange(4)).tolist() == [STAY] * 4
    assert pibt_one(grid, square, scores, np.arange(4), follow_any=True).tolist() == [EAST, SOUTH, WEST, NORTH]
    two = np.array([(0, 0), (0, 1)])  # and never a swap
    assert pibt_one(grid, two, np.stack([prefer(EAST), prefer(WEST)]), np.arange(2), follow_any=True).tolist() \
        == [STAY, STAY]


@settings(max_examples=300, deadline=None)
@given(scenes())
def test_vanilla_pibt_runs_without_any_collision_under_simultaneous_rules(scene):
    grid, pos, scores, order = scene
    acts = pibt_one(grid, pos, scores, order, follow_any=True)
    new, ev = step(grid[None], pos[None], acts[None], "simultaneous")
    assert ((ev[0] == Event.MOVED) == (acts != STAY)).all()
    assert len({tuple(c) for c in new[0].tolist()}) == len(pos)


def test_shield_ages_distance_bias_and_stuck_agents():
    grid = np.zeros((1, 1, 4), dtype=bool)
    goals = np.array([[(0, 3), (0, 0)]])
    sh = Shield(ShieldConfig(beta=10.0))
    sh.reset(grid, goals)
    pos = np.array([[(0, 1), (0, 0)]])
    flat = np.zeros((1, 2, 5))
    # the distance bias takes agent 0 east toward its goal; agent 1 is on its goal and stays
    assert sh.actions(pos, flat, np.zeros((1, 2))).tolist() == [[EAST, STAY]]
    assert sh.age.tolist() == [[1, 0]]
    # an agent flagged stuck ranks staying last, even against the bias (agent 1 on its goal)
    assert sh.actions(pos, flat, np.zeros((1, 2)), stuck=np.array([[False, True]])).tolist() == [[EAST, EAST]]
    assert sh.age.tolist() == [[2, 0]]


def test_shield_config_is_checked():
    for bad in (dict(beta=-1.0), dict(beta=float("nan")), dict(max_depth=0)):
        with pytest.raises(ValueError, match="ShieldConfig"):
            ShieldConfig(**bad)


def test_bench_model_prints_the_shield_timing(capsys):
    import argparse

    from models.benchmark import add_arguments, run_benchmark

    p = argparse.ArgumentParser()
    add_arguments(p)
    assert run_benchmark(p.parse_args(["--calls", "3", "--agents", "16"])) == 0
    out = capsys.readouterr().out
    assert "collision shield, 16 agents" in out and "p50" in out
    assert "settle from the claims in view, 1 agent" in out and "coordination batched, 16 agents" in out


def test_pibt_planner_swaps_two_agents_without_collisions():
    """The no-network baseline: two agents head-on in a 2-wide passage must pass each other."""
    from sim.env import BatchEnv
    from sim.instance import Instance
    from sim.registry import make_planner

    grid = np.zeros((2, 4), dtype=bool)
    inst = Instance(grid, np.array([(0, 0), (0, 3)]), np.array([(0, 3), (0, 0)]), name="swap")
    env = BatchEnv([inst, inst], max_steps=20)
    pol = make_planner("pibt")
    rng = np.random.default_rng(0)
    pol.reset(env, rng)
    while not env.done.all():
        env.step(pol.act(env, rng))
    assert env.success.all() and env.counts["CA"].sum() == 0
    # 5 steps is optimal; PIBT waits where the pico order forbids following a higher id, unless
    # its random tie-breaks (the eval Generator's) take the agents onto different rows at once
    assert [r["MS"] for r in env.records()] == [8, 5]


def test_pibt_planner_breaks_ties_at_random_so_agents_next_to_their_goals_do_not_livelock(monkeypatch):
    """Vanilla PIBT shuffles its equally good candidates. With fixed tie-breaks (TIE_NOISE 0) the
    last agents of this 64-agent open-map instance circle their goals for all 256 steps; with the
    eval Generator's tie-breaks it is solved in 29, the same run for the same seed."""
    import sim.pibt as pibt
    from sim.env import BatchEnv
    from sim.generate import GenConfig, generate

    inst = generate(GenConfig(size=20, density=0.0, n_agents=64), np.random.default_rng(0))

    def run():
        env = BatchEnv([inst], rules="simultaneous", max_steps=256)
        pol, rng = pibt.PibtPolicy(), np.random.default_rng(0)
        pol.reset(env, rng)
        while not env.done.all():
            env.step(pol.act(env, rng))
        return bool(env.success[0]), int(env.makespan[0]), int(env.counts["CA"][0])

    assert run() == run() == (True, 29, 0)
    monkeypatch.setattr(pibt, "TIE_NOISE", 0.0)
    assert run()[:2] == (False, 256)
