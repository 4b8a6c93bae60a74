"""Local priority inheritance: each agent runs PIBT over the agents it hears, decentralised.

The claim round (sim.coordinate) only lets a move go where it surely goes through; an agent that
stands in the way of a higher-priority one steps aside a tick later at best (make_way). PIBT
(Okumura et al. 2019) settles such chains within the tick: the agent in the way inherits the
priority and must leave, recursively, or the asker takes its next choice. PIBT needs everyone's
ranked moves, which a decentralised agent does not have, so here every agent runs it over the
agents within its field of view (what it hears: their cells, their ranked move scores and their
precedence, whether they stand on their goals) and keeps only its own move, which it then claims.
Agents whose views differ may plan differently; the claim round that follows stays the safety net,
so no move collides.

PIBT's order: agents off their goals before those on them, then the precedence (the learned PICO
priority, the claim round's order too), then the lower id. Agents resting on their goals rank
last, so they are pushed aside; with the precedence alone they block aisles for good (the dense
validation cells: 192 of 400 solved against 256). Vanilla PIBT's age (ticks since the goal was
last reached) ranked first too solved 252 there, but in lifelong runs it ranks the agents
otherwise than the claims do and collapsed (400 agents on warehouse_small: 804 tasks against
2,648; docs/lifelong.md; both variants since removed).

`plan_one` is the per-agent form (the ROS agents), `plan` the batched one (`pico eval`): the same
function over the same neighbourhoods, so they agree exactly; tests check both.
"""
from __future__ import annotations

import numpy as np

from .coordinate import follows_any
from .neighbours import pairs_within
from .pibt import pibt_core, prepare

VIEW = 5  # Chebyshev radius of the agents an agent hears: its 11x11 field of view


def off_goal(pos, goals) -> np.ndarray:
    """(..., 2) cells and goals -> (...,) int: 1 off its goal, 0 on it (PIBT's first key)."""
    return (np.asarray(pos) != np.asarray(goals)).any(-1).astype(np.int64)


def _local(free_not: list, cells: list, ranked: list, near, precedence, away, me: int, follow_any: bool) -> int:
    """PIBT over one neighbourhood (`near`: agent numbers in id order, as the `pico` rules need;
    cells, ranked from sim.pibt.prepare; away: off_goal) -> the move of agent `me`."""
    order = sorted(near, key=lambda k: (away[k], precedence[k], -k), reverse=True)
    act = pibt_core(free_not, cells, ranked, {cells[k]: k for k in near}, order, follow_any=follow_any, until=me)
    return act.get(me, 0)


def crowded(pos: np.ndarray, k: int, radius: int = VIEW) -> np.ndarray:
    """pos (B, N, 2) -> (B, N) bool: at least k other agents within `radius` (Settings.push_crowd)."""
    pos = np.asarray(pos, dtype=np.int64)
    gi, _ = pairs_within(pos, radius)
    return (np.bincount(gi, minlength=pos.shape[0] * pos.shape[1]) - 1 >= k).reshape(pos.shape[:2])


def crowded_one(me: int, claims, k: int, radius: int = VIEW) -> bool:
    """Per agent: claims as plan_one's -> whether at least k others are within `radius` of agent `me`."""
    r0, c0 = next((c[1], c[2]) for c in claims if c[0] == me)
    return sum(c[0] != me and max(abs(c[1] - r0), abs(c[2] - c0)) <= radius for c in claims) >= k


def plan_one(me: int, grid: np.ndarray, claims, rules: str = "pico", radius: int = VIEW) -> int:
    """Per agent: grid (H,W) bool, claims = (id, row, col, scores (5,), precedence, off_goal) of
    the agents heard (own included) -> the move PIBT gives agent `me` over those within `radius`."""
    mine = [c for c in claims if c[0] == me]
    if len(mine) != 1:
        raise ValueError(f"push.plan_one: {len(mine)} claims of agent {me} itself")
    r0, c0 = mine[0][1], mine[0][2]
    near = sorted((c for c in claims if max(abs(c[1] - r0), abs(c[2] - c0)) <= radius), key=lambda c: c[0])
    ids = [c[0] for c in near]
    if len(set(ids)) != len(ids):
        raise ValueError("push.plan_one: more than one claim for an agent id")
    cells, ranked = prepare([(c[1], c[2]) for c in near], [c[3] for c in near])
    return _local(np.asarray(grid, bool).tolist(), cells, ranked, range(len(near)), [float(c[4]) for c in near],
                  [int(c[5]) for c in near], ids.index(me), follows_any(rules))


def plan(grid: np.ndarray, pos: np.ndarray, scores: np.ndarray, precedence: np.ndarray, away: np.ndarray,
         rules: str = "pico", radius: int = VIEW) -> np.ndarray:
    """Batched: grid (B,H,W), pos (B,N,2), scores (B,N,5), precedence and off_goal (B,N) ->
    (B,N) moves, each agent's own move of PIBT over the agents within `radius` of it."""
    grid = np.asarray(grid, dtype=bool)
    pos = np.asarray(pos, dtype=np.int64)
    b, n = pos.shape[:2]
    follow_any = follows_any(rules)
    gi, gj = pairs_within(pos, radius)
    starts = np.searchsorted(gi, np.arange(b * n + 1)).tolist()
    gj = gj.tolist()
    scores = np.asarray(scores, np.float64)
    precedence = np.asarray(precedence, np.float64)
    away = np.asarray(away, np.int64)
    out = np.zeros((b, n), dtype=np.int64)
    for e in range(b):
        free_not = grid[e].tolist()
        cells, ranked = prepare(pos[e], scores[e])
        prec, aw = precedence[e].tolist(), away[e].tolist()
        for i in range(n):
            g = e * n + i
            near = sorted(j - e * n for j in gj[starts[g]:starts[g + 1]])
            out[e, i] = _local(free_not, cells, ranked, near, prec, aw, i, follow_any)
    return out
