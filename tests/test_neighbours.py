"""The cell-lookup forms of CBRP and local coordination (sim.neighbours) equal the dense N x N
forms they replaced (kept here as references), on random scenes with hundreds of agents."""
import numpy as np
from hypothesis import given, settings, strategies as st

from models import cbrp
from sim.coordinate import _rank, asked, yielders
from sim.actions import DELTAS
from sim.neighbours import occupant_lookup, pairs_within


def dense_elect_round(state, p, pos, cfg):
    n = p.shape[1]
    view = cbrp.in_view(pos, cfg)
    rank = cbrp._ranks(p)
    outranks = rank[:, None, :] < rank[:, :, None] if cfg.tie_break == "lower_id" else p[:, None, :] > p[:, :, None]
    outranked = (view & outranks).any(-1)
    heads_seen = view & (state.role == cbrp.HEAD)[:, None, :] & ~np.eye(n, dtype=bool)[None]
    head_in_view = heads_seen.any(-1)
    role, wait = state.role.copy(), state.wait.copy()
    role[(role == cbrp.HEAD) & outranked] = cbrp.MEMBER
    lost = (role == cbrp.MEMBER) & ~head_in_view
    role[lost] = cbrp.UNDEFINED
    wait[lost] = 0
    und = role == cbrp.UNDEFINED
    role[und & head_in_view] = cbrp.MEMBER
    lone = und & ~head_in_view
    lead = lone & (~outranked | (wait >= cfg.wait_steps))
    role[lead] = cbrp.HEAD
    wait = np.where(lone & ~lead, wait + 1, 0)
    best = np.where(heads_seen, rank[:, None, :], n).argmin(-1)
    head = np.where(role == cbrp.HEAD, np.arange(n)[None], np.where(role == cbrp.MEMBER, best, -1))
    return role, wait, head


def dense_asked(pos, claimed, settled, precedence):
    b, n = settled.shape
    rank = _rank(np.broadcast_to(np.arange(n), (b, n)), precedence)
    tgt = pos + DELTAS[claimed]
    wants = (claimed != 0)[:, :, None] & (tgt[:, :, None, :] == pos[:, None, :, :]).all(-1)
    return (settled == 0) & (wants & (rank[:, :, None] > rank[:, None, :])).any(1)


def dense_yielders(pos, on_goal, wait, after):
    d = np.abs(pos[:, :, None, :] - pos[:, None, :, :]).sum(-1)
    return on_goal & ((d == 1) & (wait >= after)[:, None, :]).any(-1)


def scene(seed, b, n, side, distinct):
    rng = np.random.default_rng(seed)
    if distinct:
        pos = np.stack([np.stack(np.divmod(rng.permutation(side * side)[:n], side), -1) for _ in range(b)])
    else:
        pos = rng.integers(0, side, (b, n, 2))
    return rng, pos.astype(np.int64)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10**6), b=st.integers(1, 3), n=st.integers(1, 300), side=st.integers(2, 60),
       tie=st.sampled_from(cbrp.TIE_BREAKS), radius=st.sampled_from([1, 5]), distinct=st.booleans())
def test_cbrp_equals_the_dense_form(seed, b, n, side, tie, radius, distinct):
    n = min(n, side * side) if distinct else n
    rng, pos = scene(seed, b, n, side, distinct)
    cfg = cbrp.CBRPConfig(fov=2 * radius + 1, tie_break=tie)
    p = rng.choice([0.0, 0.5, 1.0], (b, n)) + (rng.random((b, n)) if seed % 2 else 0)  # ties too
    state = cbrp.CBRPState(rng.choice([cbrp.HEAD, cbrp.MEMBER, cbrp.UNDEFINED], (b, n)).astype(np.int8),
                           rng.integers(0, 3, (b, n)))
    got = cbrp.elect_round(state, p, pos, cfg)
    role, wait, head = dense_elect_round(state, p, pos, cfg)
    assert np.array_equal(got.role, role) and np.array_equal(got.wait, wait) and np.array_equal(got.head, head)
    m = rng.standard_normal((b, n, 8)).astype(np.float32)
    want = np.matmul(cbrp.routing_weights(got, pos, cfg), m.astype(np.float64)).astype(np.float32)
    np.testing.assert_allclose(cbrp.route(got, m, pos, cfg), want, rtol=1e-6, atol=1e-6)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10**6), b=st.integers(1, 3), n=st.integers(1, 300), side=st.integers(2, 40))
def test_coordination_rules_equal_the_dense_form(seed, b, n, side):
    n = min(n, side * side)
    rng, pos = scene(seed, b, n, side, True)
    claimed = rng.integers(0, 5, (b, n))
    settled = np.where(rng.random((b, n)) < 0.5, claimed, 0)
    prec = rng.choice([0.0, 1.0, 2.0], (b, n))
    assert np.array_equal(asked(pos, claimed, settled, prec), dense_asked(pos, claimed, settled, prec))
    on_goal, wait = rng.random((b, n)) < 0.5, rng.integers(0, 6, (b, n))
    assert np.array_equal(yielders(pos, on_goal, wait, 3), dense_yielders(pos, on_goal, wait, 3))


def test_pairs_and_occupants_exact():
    pos = np.array([[[0, 0], [0, 2], [5, 5], [0, 0]]])
    gi, gj = pairs_within(pos, 2)
    assert sorted(zip(gi.tolist(), gj.tolist())) == [(0, 0), (0, 1), (0, 3), (1, 0), (1, 1), (1, 3), (2, 2),
                                                     (3, 0), (3, 1), (3, 3)]
    assert (np.diff(gi) >= 0).all()
    assert occupant_lookup(pos[:, :3], np.array([[[0, 2], [5, 5], [1, 1], [-4, 9]]])).tolist() == [[1, 2, -1, -1]]
