"""Local priority inheritance (sim/push.py): exact pushes under both step rules, agents off their
goals before those on them, then the precedence, the per-agent form equal to the batched one for any input, the settled moves
collision-free, and the policy with Settings.push the same one agent at a time as batched."""
import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from models.ablation import agent_generators
from models.policy import AgentPolicy, PicoPolicy, PolicyConfig
from sim.actions import EAST, STAY, WEST
from sim.coordinate import resolve
from sim.env import BatchEnv
from sim.pibt import pibt_one
from sim.push import crowded, off_goal, plan, plan_one
from sim.rules import Event, step
from sim.settings import Settings, SettingsError
from tests.test_ablation import FLEET, agents_tick, model, random_instance  # noqa: F401  (the tiny-model fixture)

NEG = -np.inf
CORRIDOR = np.zeros((1, 4), dtype=bool)


def scores(prefer: dict) -> list:
    """A score row from {action: score}, the rest never."""
    row = [NEG] * 5
    for k, v in prefer.items():
        row[k] = v
    return row


def one(grid, pos, rows, prec, away, rules="simultaneous"):
    return plan(np.asarray(grid, bool)[None], np.array(pos)[None], np.array(rows, float)[None],
                np.array(prec, float)[None], np.array(away)[None], rules)[0].tolist()


def test_an_agent_in_the_way_is_pushed_on_within_the_tick():
    # 0 wants east into 1's cell; 1 would rather stay (on its goal) but can go east
    rows = [scores({STAY: 0.0, EAST: 1.0}), scores({STAY: 1.0, EAST: 0.0, WEST: 0.5})]
    pos = [(0, 1), (0, 2)]
    assert one(CORRIDOR, pos, rows, [0, 0], [1, 0]) == [EAST, EAST]  # 1 inherits, leaves east, 0 follows
    # under pico (one at a time in id order) 0 cannot follow the higher id 1: it waits, 1 still leaves
    assert one(CORRIDOR, pos, rows, [0, 0], [1, 0], rules="pico") == [STAY, EAST]
    # 1 ranks first (off its goal too, higher precedence): it stays, 0 finds its cell taken
    assert one(CORRIDOR, pos, rows, [0, 1], [1, 1]) == [STAY, STAY]
    # with nowhere to go (1 at the corridor's end) the push fails and 0 stays
    assert one(CORRIDOR, [(0, 2), (0, 3)], rows, [0, 0], [1, 0]) == [STAY, STAY]


def test_off_the_goal_ranks_before_the_precedence_then_the_lower_id():
    rows = [scores({STAY: 0.0, EAST: 1.0}), scores({STAY: 0.0, WEST: 1.0})]  # both want (0, 1)
    pos = [(0, 0), (0, 2)]
    assert one(CORRIDOR, pos, rows, [0.9, 0.1], [0, 0]) == [EAST, STAY]
    assert one(CORRIDOR, pos, rows, [0.9, 0.1], [0, 1]) == [STAY, WEST]  # off its goal beats precedence
    assert one(CORRIDOR, pos, rows, [0.5, 0.5], [1, 1]) == [EAST, STAY]  # full tie: the lower id


def test_only_agents_within_the_view_take_part():
    grid = np.zeros((1, 9), dtype=bool)
    # 0 at col 0 wants east; 1 at col 1 is in its way; 2 at col 7 is outside 0's view (radius 5)
    rows = [scores({STAY: 0.0, EAST: 1.0}), scores({STAY: 1.0, EAST: 0.5}), scores({STAY: 1.0})]
    claims = [(i, 0, c, rows[i], 0.0, a) for i, (c, a) in enumerate([(0, 1), (1, 0), (7, 1)])]
    assert plan_one(0, grid, claims, "simultaneous") == EAST  # 1 is pushed on east, 0 follows
    assert plan_one(0, grid, claims, "simultaneous", radius=0) == EAST  # alone: 1 unseen, east is free
    stuck = [claims[0], (1, 0, 1, scores({STAY: 1.0}), 0.0, 0), claims[2]]  # 1 can only stay
    assert plan_one(0, grid, stuck, "simultaneous") == STAY  # seen: its cell is taken
    assert plan_one(0, grid, stuck, "simultaneous", radius=0) == EAST  # unseen (the claims catch it)
    # 2 standing right behind 1 blocks its escape only when 0 sees it
    far = [claims[0], claims[1], (2, 0, 2, scores({STAY: 1.0}), 9.0, 1)]
    assert plan_one(0, grid, far, "simultaneous") == STAY  # 2 next to 1, seen: 1 cannot leave
    assert plan_one(0, grid, far, "simultaneous", radius=1) == EAST  # 2 outside radius 1: 1 leaves
    with pytest.raises(ValueError, match="claims of agent 5"):
        plan_one(5, grid, claims)
    with pytest.raises(ValueError, match="more than one claim"):
        plan_one(0, grid, claims + [claims[1]])


def test_off_goal():
    pos = np.array([[[5, 5], [1, 1], [4, 9]]])
    assert off_goal(pos, np.array([[[0, 0], [1, 1], [4, 4]]])).tolist() == [[1, 0, 1]]
    assert off_goal((2, 3), (2, 3)) == 0


@st.composite
def crowds(draw):
    h, w = draw(st.integers(2, 9)), draw(st.integers(2, 9))
    seed = draw(st.integers(0, 2**31))
    rng = np.random.default_rng(seed)
    grid = rng.random((h, w)) < draw(st.floats(0, 0.4))
    free = np.argwhere(~grid)
    n = draw(st.integers(1, max(1, min(len(free), 14)))) if len(free) else 0
    if n == 0:
        grid[0, 0], free, n = False, np.array([[0, 0]]), 1
    pos = free[rng.permutation(len(free))[:n]]
    s = rng.normal(size=(n, 5)).round(1)  # (rounded: ties happen)
    s[rng.random((n, 5)) < 0.2] = NEG
    return grid, pos, s, rng.integers(0, 3, n).astype(float), rng.integers(0, 2, n), draw(st.sampled_from(["pico", "simultaneous"]))


@settings(max_examples=150, deadline=None)
@given(crowds(), st.integers(0, 9))
def test_per_agent_equals_batched_and_the_settled_moves_never_collide(case, radius):
    grid, pos, s, prec, away, rules = case
    n = len(pos)
    want = plan(grid[None], pos[None], s[None], prec[None], away[None], rules, radius)[0]
    claims = [(i, int(pos[i, 0]), int(pos[i, 1]), s[i], prec[i], int(away[i])) for i in range(n)]
    got = [plan_one(i, grid, claims, rules, radius) for i in range(n)]
    assert want.tolist() == got
    settled = resolve(grid[None], pos[None], want[None], prec[None], rules=rules)
    _, ev = step(grid[None], pos[None], settled, rules)
    assert (ev[0][settled[0] != STAY] == Event.MOVED).all()  # every settled move goes through
    if radius >= max(grid.shape):  # every agent sees all: the same as one PIBT over all
        order = sorted(range(n), key=lambda k: (away[k], prec[k], -k), reverse=True)
        assert want.tolist() == pibt_one(grid, pos, s, np.array(order), follow_any=rules == "simultaneous").tolist()


def test_crowded_counts_the_others_within_the_view():
    from sim.push import crowded_one
    pos = np.array([[[0, 0], [0, 5], [5, 5], [6, 0], [0, 0]]])  # agent 4 shares agent 0's cell
    # others within Chebyshev 5: 0 and 4 see 1, 2 and each other; 1 sees 0, 2, 4; 2 sees all; 3 sees 2 only
    assert crowded(pos, 1)[0].tolist() == [True] * 5
    assert crowded(pos, 2)[0].tolist() == [True, True, True, False, True]
    assert crowded(pos, 4)[0].tolist() == [False, False, True, False, False]
    assert crowded(pos, 5)[0].tolist() == [False] * 5
    assert crowded(pos, 4, radius=6)[0].tolist() == [True] * 5
    claims = [(k, int(r), int(c), None, 0.0, 1) for k, (r, c) in enumerate(pos[0])]
    assert [crowded_one(k, claims, 2) for k in range(5)] == crowded(pos, 2)[0].tolist()


def fleet_push(mode="full", rules="simultaneous", crowd=0) -> PolicyConfig:
    return PolicyConfig(settings=dataclasses.replace(FLEET, push=True, push_crowd=crowd, ablation=mode), rules=rules)


@pytest.mark.parametrize("together,crowd", [(False, 0), (True, 0), (True, 7)])
@pytest.mark.parametrize("mode", ["full", "no_network"])
def test_the_policy_one_agent_at_a_time_equals_batched(model, mode, together, crowd):  # noqa: F811
    n = 8
    inst = random_instance(5, side=7, n=n, density=0.1)
    env, env2 = BatchEnv([inst], max_steps=14, rules="simultaneous"), BatchEnv([inst], max_steps=14, rules="simultaneous")
    batched = PicoPolicy(model, fleet_push(mode, crowd=crowd))
    rng = np.random.default_rng(0)
    batched.reset(env, rng)
    gens = agent_generators(np.random.default_rng(0), (1, n))
    agents = [AgentPolicy(model, i, fleet_push(mode, crowd=crowd)) for i in range(n)]
    for i, a in enumerate(agents):
        a.reset(inst.starts[i], inst.goals[i], rng=gens[0, i])
        a.set_map(inst.grid)
    pushed, alone = 0, 0
    for _ in range(14):
        alone += int((~crowded(env.pos, crowd)).sum()) if crowd else 0
        want = batched.act(env, rng)[0]
        got, changed = agents_tick(agents, env2, push=True, together=together)
        pushed += changed
        assert np.array_equal(got, want)
        env.step(want[None])
        env2.step(got[None])
    assert pushed > 0  # PIBT changed some agent's claim
    assert (alone > 0) == bool(crowd)  # with push_crowd, some agents saw too few others for PIBT


def test_push_needs_coordinate():
    with pytest.raises(SettingsError, match="push needs coordinate"):
        Settings(push=True)
    with pytest.raises(SettingsError, match="push_crowd needs push"):
        Settings(coordinate=True, push_crowd=3)
    with pytest.raises(SettingsError, match="push_crowd must be an int >= 0"):
        Settings(coordinate=True, push=True, push_crowd=-1)


def test_what_an_agent_announces_for_push():
    from models.policy import push_scores
    s = np.array([[0.5, 1.25, -2.0, 0.1, 3.0]] * 3)
    out = push_scores(s, np.array([False, True, True]), np.array([False, False, True]))
    assert out[0].tolist() == [0.5, 1.25, -2.0, np.float32(0.1).item(), 3.0]  # float32, as the message carries
    assert out[1].tolist() == [NEG, 1.25, -2.0, np.float32(0.1).item(), 3.0]  # forced: never stays
    assert out[2].tolist() == [0.0, NEG, NEG, NEG, NEG]  # in a late move: only stays
