"""pico_ros.intake: one forged tick, map or goal cannot poison a receiver (issue 14)."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pico_ros.intake import LATE_TICKS, RESYNC_AFTER, TICK_WINDOW, MapBook, TickGate, behind, goal_outcome


def feed(gate, ticks):
    out = []
    for t in ticks:
        r = gate.check(t)
        if r is None:
            gate.take(t)
        out.append(r)
    return out


def test_a_future_tick_is_dropped_and_a_far_one_cannot_hold_the_agent():
    g = TickGate()
    assert feed(g, [0, 1, 2, 10**6, 3, 2, 4]) == [None, None, None, "future", None, "stale", None]
    # a forged tick inside the window is taken (without the fleet key it could be) ...
    g = TickGate()
    assert feed(g, [0, 1, 60, 2, 3, 4, 5]) == [None, None, None, "stale", "stale", None, None]
    assert g.tick == 5 and g.resyncs == 1  # ... but the real ticks win it back after RESYNC_AFTER
    assert RESYNC_AFTER == 3
    # a forged far-behind tick that got in first (a restarted agent takes any): the real ones win too
    g = TickGate()
    assert feed(g, [0, 1000, 1001, 1002, 1003]) == [None, "future", "future", None, None]
    # repeated or scattered stale ticks never resynchronise
    g = TickGate()
    assert feed(g, [500, 3, 3, 3, 4, 6, 7, 9, 501]) == [None] + ["stale"] * 7 + [None] and g.resyncs == 0


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 10**6), st.lists(st.integers(0, 2**31 - 1), max_size=5))
def test_the_real_clock_always_wins(start, forged):
    """Whatever forged ticks come first, the real ticks (consecutive) are followed after at most RESYNC_AFTER."""
    g = TickGate()
    feed(g, forged + [start])
    real = list(range(start + 1, start + 12))
    out = feed(g, real)
    assert all(r is None for r in out[RESYNC_AFTER:]) and g.tick == real[-1]


def test_map_book():
    b, a, c = MapBook(), np.zeros((4, 4), bool), np.ones((4, 4), bool)
    assert b.offer(0, a) is None
    assert b.offer(0, c) == "duplicate" and b.at(3) is a           # the first of a tick stays
    assert b.offer(3, np.zeros((5, 5), bool), now=3) == "shape"    # another size: kept ours
    assert b.offer(5 + TICK_WINDOW, c, now=4) == "future"
    assert b.offer(9, c, now=8) is None and b.at(9, floor=8) is c and b.at(8) is a
    assert b.offer(4, a, now=10) == "stale"
    assert b.at(8, floor=8) is None  # an episode that began after tick 8 has no map yet at tick 8


def test_goal_outcome():
    assert goal_outcome(5, None, -1) is None and goal_outcome(5, 3, 7) is None
    assert goal_outcome(2, 3, 7) == "stale" and goal_outcome(3, 3, 7) == "duplicate"
    assert goal_outcome(8 + TICK_WINDOW, 3, 7) == "future"


def test_behind_tells_late_from_stale():
    assert LATE_TICKS == 4
    assert [behind(t, 10) for t in (9, 6, 5, 0)] == ["late", "late", "stale", "stale"]
