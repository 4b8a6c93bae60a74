"""CBRP: exact roles on hand-made configurations, routing means, per-agent form == batched form."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from models import cbrp
from models.cbrp import HEAD as H, MEMBER as M, UNDEFINED as U


def run(positions_per_step, priorities_per_step, cfg=cbrp.CBRPConfig()):
    """Batched election of one episode (B=1); returns [(role, wait, head)] per step."""
    n = len(priorities_per_step[0])
    state = cbrp.initial_state(1, n, cfg)
    out = []
    for pos, p in zip(positions_per_step, priorities_per_step):
        state = cbrp.elect(state, np.array([p], float), np.array([pos]), cfg)
        out.append((state.role[0].tolist(), state.wait[0].tolist(), state.head[0].tolist()))
    return out


def test_all_in_view_highest_leads_others_join():
    pos = [(0, 0), (0, 2), (0, 4)]
    steps = run([pos] * 3, [[0.2, 0.9, 0.5]] * 3)
    # step 1: nobody leads yet -> all undefined; the unbeaten agent 1 leads at once, others wait.
    assert steps[0] == ([U, H, U], [1, 0, 1], [-1, 1, -1])
    assert steps[1] == ([M, H, M], [0, 0, 0], [1, 1, 1])
    assert steps[2] == steps[1]


def test_undefined_agent_waits_two_steps_then_leads():
    # chain: 0 sees 1, 1 sees 2, 0 does not see 2 (Chebyshev 10 > 5). 2 > 1 > 0.
    pos = [(0, 0), (0, 5), (0, 10)]
    steps = run([pos] * 4, [[0.5, 0.7, 0.9]] * 4)
    assert steps[0] == ([U, U, H], [1, 1, 0], [-1, -1, 2])
    assert steps[1] == ([U, M, H], [2, 0, 0], [-1, 2, 2])  # 0 still sees no head: waits
    assert steps[2] == ([H, M, H], [0, 0, 0], [0, 2, 2])  # waited wait_steps=2: leads
    # 0 leads but is outranked by member 1 in view -> demoted, no head in view -> undefined again.
    assert steps[3] == ([U, M, H], [1, 0, 0], [-1, 2, 2])


def test_wait_steps_zero_leads_immediately():
    pos = [(0, 0), (0, 5), (0, 10)]
    steps = run([pos] * 2, [[0.5, 0.7, 0.9]] * 2, cbrp.CBRPConfig(wait_steps=0))
    assert steps[0] == ([H, H, H], [0, 0, 0], [0, 1, 2])
    # 0 and 1 are outranked by a head in view -> members of it.
    assert steps[1] == ([M, M, H], [0, 0, 0], [1, 2, 2])


def test_ties_broken_by_lower_id():
    pos = [(3, 3), (4, 4), (2, 2)]
    steps = run([pos] * 2, [[0.5, 0.5, 0.5]] * 2)
    assert steps[0] == ([H, U, U], [0, 1, 1], [0, -1, -1])
    assert steps[1] == ([H, M, M], [0, 0, 0], [0, 0, 0])
    # Without tie-breaking equal priorities never outrank: every agent leads and stays head.
    steps = run([pos] * 2, [[0.5, 0.5, 0.5]] * 2, cbrp.CBRPConfig(tie_break="none"))
    assert steps[1] == ([H, H, H], [0, 0, 0], [0, 1, 2])


def test_heads_meeting_lower_one_joins_higher():
    far = [(0, 0), (0, 15), (10, 15), (19, 19)]
    near = [(0, 0), (0, 3), (10, 15), (19, 19)]  # agent 1 moved into agent 0's view
    p = [0.3, 0.8, 0.6, 0.1]
    steps = run([far, near, near], [p] * 3)
    # Nobody sees anybody (Chebyshev distances >= 9): each agent leads at once.
    assert steps[0] == ([H, H, H, H], [0, 0, 0, 0], [0, 1, 2, 3])
    assert steps[1] == ([M, H, H, H], [0, 0, 0, 0], [1, 1, 2, 3])
    assert steps[2] == steps[1]


def test_highest_ranked_head_chosen_among_several():
    pos = np.array([[(5, 5), (5, 0), (5, 10)]])  # 0 sees heads 1 and 2, which do not see each other
    state = cbrp.CBRPState(np.array([[M, H, H]], np.int8), np.zeros((1, 3), np.int64))
    new = cbrp.elect(state, np.array([[0.1, 0.4, 0.6]]), pos)
    assert new.role[0].tolist() == [M, H, H] and new.head[0].tolist() == [2, 1, 2]
    new = cbrp.elect(state, np.array([[0.1, 0.6, 0.6]]), pos)  # tie: the lower id
    assert new.head[0].tolist() == [1, 1, 2]


def test_routing_means_exact():
    pos = np.array([[(0, 0), (0, 5), (0, 10), (0, 20), (0, 21)]])
    state = cbrp.CBRPState(np.array([[H, M, H, M, M]], np.int8), np.zeros((1, 5), np.int64))
    m = np.array([[[0, 1], [2, 3], [4, 5], [8, 9], [16, 17]]], np.float32)
    got = cbrp.route(state, m, pos)
    # head 0 sends mean(m0, m1) = (1, 2); head 2 sends mean(m1, m2) = (3, 4).
    # 1 hears both -> (2, 3); 3 and 4 hear no head -> their own messages.
    assert got.dtype == np.float32
    assert got[0].tolist() == [[1, 2], [2, 3], [3, 4], [8, 9], [16, 17]]
    w = cbrp.routing_weights(state, pos)
    assert np.allclose(w.sum(-1), 1.0)
    assert w[0, 1].tolist() == [0.25, 0.5, 0.25, 0.0, 0.0]


def test_routing_three_way_mean():
    pos = np.array([[(0, 0), (1, 1), (2, 2)]])
    state = cbrp.CBRPState(np.array([[M, H, M]], np.int8), np.zeros((1, 3), np.int64))
    m = np.array([[[3.0], [6.0], [12.0]]], np.float32)
    assert cbrp.route(state, m, pos)[0, :, 0].tolist() == [7.0, 7.0, 7.0]


def test_bad_input_is_rejected():
    state = cbrp.initial_state(1, 2)
    with pytest.raises(ValueError, match="finite"):
        cbrp.elect(state, np.array([[0.1, np.nan]]), np.zeros((1, 2, 2), np.int64))
    with pytest.raises(ValueError, match="priorities must be"):
        cbrp.elect(state, np.array([0.1, 0.2]), np.zeros((1, 2, 2), np.int64))
    with pytest.raises(ValueError, match="state is for"):
        cbrp.elect(state, np.zeros((1, 3)), np.zeros((1, 3, 2), np.int64))
    with pytest.raises(ValueError):
        cbrp.CBRPConfig(fov=10)
    with pytest.raises(ValueError, match="non-finite"):
        cbrp.elect_one(cbrp.AgentState(0), 0.5, (0, 0), [cbrp.Beacon(1, float("nan"), (0, 1), M)])


# ---- per-agent form == batched form ---------------------------------------------------------


def per_agent_step(agents, p, pos, cfg):
    """Every agent runs elect_one on the beacons of all others (start-of-round roles)."""
    for _ in range(cfg.rounds_per_step):
        beacons = [cbrp.Beacon(a.agent_id, float(p[a.agent_id]), tuple(pos[a.agent_id]), a.role)
                   for a in agents]
        agents = [cbrp.elect_one(a, p[a.agent_id], pos[a.agent_id], beacons, cfg) for a in agents]
    return agents


def per_agent_route(agents, messages, pos, cfg):
    n = len(agents)
    inbox = [(j, tuple(pos[j]), messages[j]) for j in range(n)]
    casts = [(a.agent_id, tuple(pos[a.agent_id]), cbrp.broadcast_one(a.agent_id, pos[a.agent_id],
              messages[a.agent_id], inbox, cfg)) for a in agents if a.role == H]
    return np.stack([cbrp.receive_one(i, pos[i], messages[i], casts, cfg) for i in range(n)])


@st.composite
def episodes(draw):
    b = draw(st.integers(1, 3))
    n = draw(st.integers(1, 7))
    steps = draw(st.integers(1, 5))
    side = draw(st.integers(3, 16))
    cfg = cbrp.CBRPConfig(fov=draw(st.sampled_from([3, 5, 11])), wait_steps=draw(st.integers(0, 3)),
                          rounds_per_step=draw(st.integers(1, 2)),
                          tie_break=draw(st.sampled_from(cbrp.TIE_BREAKS)))
    seed = draw(st.integers(0, 2**32 - 1))
    return b, n, steps, side, cfg, seed


@settings(max_examples=150, deadline=None)
@given(episodes())
def test_per_agent_form_equals_batched(ep):
    b, n, steps, side, cfg, seed = ep
    rng = np.random.default_rng(seed)
    state = cbrp.initial_state(b, n, cfg)
    agents = [[cbrp.AgentState(i) for i in range(n)] for _ in range(b)]
    for _ in range(steps):
        pos = rng.integers(0, side, size=(b, n, 2))
        p = rng.integers(0, 4, size=(b, n)) / 4.0  # few values: ties happen
        msg = rng.normal(size=(b, n, 3)).astype(np.float32)
        state = cbrp.elect(state, p, pos, cfg)
        recv = cbrp.route(state, msg, pos, cfg)
        for k in range(b):
            agents[k] = per_agent_step(agents[k], p[k], pos[k], cfg)
            assert [a.role for a in agents[k]] == state.role[k].tolist()
            assert [a.wait for a in agents[k]] == state.wait[k].tolist()
            assert [a.head for a in agents[k]] == state.head[k].tolist()
            np.testing.assert_allclose(per_agent_route(agents[k], msg[k], pos[k], cfg), recv[k],
                                       rtol=1e-5, atol=1e-6)


def test_cbrp_imports_no_torch():
    import ast
    import inspect
    tree = ast.parse(inspect.getsource(cbrp))
    names = {a.name.split(".")[0] for node in ast.walk(tree) if isinstance(node, (ast.Import, ast.ImportFrom))
             for a in getattr(node, "names", [])}
    mods = {node.module.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module}
    assert "torch" not in names | mods
