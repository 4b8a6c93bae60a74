"""The cell-holding rule of execution without a global tick (sim/holding.py), exactly."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.holding import Holder, Report, blocker, could_be_on, could_be_on_many, holds, reach, where

MIN_MOVE = 0.8  # s: the shortest move
FLEET = range(3)


def claim(agent, cell, target, precedence=0.0, claims=1, stamp=0.0):
    return Report(agent, 0, stamp, cell, claim=target, precedence=precedence, claims=claims)


def answer(agent, cell, acks, stamp=0.1, **kw):
    return Report(agent, 1, stamp, cell, acks=acks, **kw)


def test_reach_grows_one_cell_per_shortest_move():
    assert [reach(0.0, t, MIN_MOVE) for t in (0.0, 0.79, 0.81, 1.7, 2.5)] == [1, 1, 2, 3, 4]
    assert reach(5.0, 4.0, MIN_MOVE) == 1  # a stamp from the future (clock skew) is no younger than now
    r = Report(2, 0, 0.0, (5, 5), dest=(5, 6))
    assert could_be_on(r, (5, 7), 0.1, MIN_MOVE) and could_be_on(r, (4, 5), 0.1, MIN_MOVE)
    assert not could_be_on(r, (5, 8), 0.1, MIN_MOVE) and not could_be_on(r, (3, 5), 0.1, MIN_MOVE)
    assert could_be_on(None, (99, 99), 0.0, MIN_MOVE)  # never heard: anywhere


def test_two_agents_contending_the_higher_priority_wins():
    a = claim(0, (0, 0), (0, 1), precedence=0.5)
    b = claim(1, (0, 2), (0, 1), precedence=0.9)
    heard_by_a = {1: answer(1, (0, 2), {0: 1}, claim=(0, 1), precedence=0.9, claims=1),
                  2: answer(2, (9, 9), {})}
    heard_by_b = {0: answer(0, (0, 0), {1: 1}, claim=(0, 1), precedence=0.5, claims=1),
                  2: answer(2, (9, 9), {})}
    assert blocker(a, heard_by_a, FLEET, 0.2, MIN_MOVE) == (1, "outranked")
    assert blocker(b, heard_by_b, FLEET, 0.2, MIN_MOVE) is None
    # equal priorities: the lower id wins (sim.coordinate.rank_key)
    b_eq = claim(1, (0, 2), (0, 1), precedence=0.5)
    heard_by_a[1] = answer(1, (0, 2), {0: 1}, claim=(0, 1), precedence=0.5, claims=1)
    assert holds(a, heard_by_a, FLEET, 0.2, MIN_MOVE)
    assert blocker(b_eq, heard_by_b, FLEET, 0.2, MIN_MOVE) == (0, "outranked")


def test_a_claim_needs_an_answer_that_heard_it():
    a = claim(0, (0, 0), (0, 1), claims=3)
    far = {2: answer(2, (9, 9), {})}
    assert blocker(a, {1: answer(1, (0, 2), {0: 2}), **far}, FLEET, 0.2, MIN_MOVE) == (1, "no answer")  # an older claim
    assert blocker(a, {1: answer(1, (0, 2), {}), **far}, FLEET, 0.2, MIN_MOVE) == (1, "no answer")
    assert holds(a, {1: answer(1, (0, 2), {0: 3}), **far}, FLEET, 0.2, MIN_MOVE)
    assert blocker(a, {1: answer(1, (0, 2), {0: 3})}, FLEET, 0.2, MIN_MOVE) == (2, "never heard")


def test_a_silent_neighbour_blocks_every_cell_it_could_reach():
    silent = answer(1, (5, 5), {}, stamp=0.0)  # heard once, at t = 0, and never since
    near, far = (5, 8), (5, 9)  # 3 and 4 steps from where it was heard
    at = {near: (5, 9), far: (5, 10)}
    for now, blocked in ((0.1, set()), (1.0, set()), (1.7, {near}), (2.5, {near, far})):
        for target in (near, far):
            me = claim(0, at[target], target, stamp=now)
            heard = {1: silent, 2: answer(2, (0, 0), {0: 1})}
            got = blocker(me, heard, FLEET, now, MIN_MOVE)
            assert (got == (1, "no answer")) == (target in blocked), (now, target)
            assert got is None or got == (1, "no answer")


def test_the_previous_occupant_must_report_leaving():
    a = claim(0, (0, 0), (0, 1))
    far = {2: answer(2, (9, 9), {})}
    standing = answer(1, (0, 1), {0: 1})
    driving_out = answer(1, (0, 1), {0: 1}, dest=(0, 2))
    driving_in = answer(1, (1, 1), {0: 1}, dest=(0, 1))
    left = answer(1, (0, 2), {0: 1})
    for r in (standing, driving_out, driving_in):
        assert blocker(a, {1: r, **far}, FLEET, 0.2, MIN_MOVE) == (1, "taken")
    assert holds(a, {1: left, **far}, FLEET, 0.2, MIN_MOVE)


def test_holder_cycle_and_reports():
    h = Holder(4, (2, 3))
    with pytest.raises(ValueError, match="not a neighbour"):
        h.claim((3, 4), 0.1)
    with pytest.raises(ValueError, match="nothing claimed"):
        h.grant()
    h.claim((2, 4), 0.7)
    r0 = h.report(1.0, {1: 2})
    assert (r0.seq, r0.cell, r0.dest, r0.claim, r0.precedence, r0.claims, r0.acks) == (0, (2, 3), None, (2, 4), 0.7, 1, {1: 2})
    h.withdraw()
    h.claim((1, 3), 0.2)
    assert h.grant() == (1, 3) and not h.idle
    with pytest.raises(ValueError, match="while driving"):
        h.claim((0, 3), 0.1)
    r1 = h.report(2.0, {})
    assert (r1.seq, r1.cell, r1.dest, r1.claim, r1.claims) == (1, (2, 3), (1, 3), None, 2)
    h.arrive()
    r2 = h.report(3.0, {})
    assert (r2.cell, r2.dest, r2.claim) == ((1, 3), None, None) and h.idle
    with pytest.raises(ValueError, match="without a move"):
        h.arrive()
    h.claim((1, 2), 0.3)
    h.grant()
    h.cancel()  # the bridge refused the move: it stands where it was
    r3 = h.report(4.0, {})
    assert (r3.cell, r3.dest, r3.claim, r3.claims) == ((1, 3), None, None, 3) and h.idle
    with pytest.raises(ValueError, match="cancels without a move"):
        h.cancel()


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 12), st.integers(0, 12), st.booleans(), st.sampled_from([(0, 1), (1, 0), (0, -1), (-1, 0)]),
                          st.floats(0, 10, allow_nan=False)), min_size=1, max_size=20),
       st.tuples(st.integers(0, 12), st.integers(0, 12)), st.floats(0, 12, allow_nan=False))
def test_could_be_on_many_is_could_be_on_for_each(reports, cell, now):
    """The batched form the asynchronous world asks over the whole fleet says what the per-report
    one says, float reach included (stamps after now, stamps a shortest move apart)."""
    rs = [Report(k, 0, stamp, (r, c), dest=(r + d[0], c + d[1]) if moving else None)
          for k, (r, c, moving, d, stamp) in enumerate(reports)]
    rows = np.array([where(x) for x in rs], dtype=float)
    assert could_be_on_many(rows, cell, now, MIN_MOVE).tolist() == [could_be_on(x, cell, now, MIN_MOVE) for x in rs]


def test_could_be_on_many_exactly():
    rows = np.array([where(Report(0, 0, 0.0, (5, 5), dest=(5, 6))), where(Report(1, 0, 0.0, (5, 5))),
                     where(Report(2, 0, 1.7, (0, 0)))], dtype=float)
    assert could_be_on_many(rows, (5, 7), 0.1, MIN_MOVE).tolist() == [True, False, False]
    assert could_be_on_many(rows, (0, 2), 2.5, MIN_MOVE).tolist() == [False, False, True]  # reach 1 + 0.8 // 0.8 = 2
    assert could_be_on_many(rows, (0, 2), 2.4, MIN_MOVE).tolist() == [False, False, False]
