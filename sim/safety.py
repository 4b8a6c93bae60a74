"""Safe execution: an agent enters a cell only when it holds it. Written once, used by the batched
evaluator (`pico eval --delay-prob ...`) and the agents.

A move of an idle agent into a free cell of the map goes ahead only if

  * no other agent could be on that cell when the move starts: none stands on it (not even one
    about to leave it: the follower waits until the leaver has actually left), no busy agent
    (in a late move, sim.delays) drives to it, and no silent agent (not heard this tick) could
    have reached it: a silent agent is assumed to be anywhere within `radius` moves of the cell it
    was last heard on, over free cells;
  * and it wins the claim: of the idle agents heard moving into that cell, it has the highest
    precedence (then the lower id).

Everything else becomes "stay". Moves into obstacles or off the map are left alone (the world
refuses them). Then no two agents ever hold one cell at once (sim.occupancy: no vertex conflict,
swap or near-miss), however late any move starts. Only cells next to the agent matter, so the
claims and states of the agents within Manhattan distance radius + 2 of it are enough, and the
per-agent form (`hold_one`) equals the batched one (`hold`); tests check both.
"""
from __future__ import annotations

from collections import deque

import numpy as np

from .actions import DELTAS
from .coordinate import rank_key


def reach(grid: np.ndarray, cell, radius: int) -> set[tuple[int, int]]:
    """The free cells within `radius` moves of `cell` (itself included), moving over free cells."""
    grid = np.asarray(grid, dtype=bool)
    h, w = grid.shape
    start = (int(cell[0]), int(cell[1]))
    seen, todo = {start}, deque([(start, 0)])
    while todo:
        (r, c), d = todo.popleft()
        if d == radius:
            continue
        for dr, dc in DELTAS[1:].tolist():
            nxt = (r + dr, c + dc)
            if 0 <= nxt[0] < h and 0 <= nxt[1] < w and not grid[nxt] and nxt not in seen:
                seen.add(nxt)
                todo.append((nxt, d + 1))
    return seen


def could_occupy(grid: np.ndarray, pos: np.ndarray, busy: np.ndarray, dest: np.ndarray,
                 silent: np.ndarray | None = None) -> np.ndarray:
    """Batched: grid (B,H,W), pos (B,N,2), busy (B,N) bool, dest (B,N,2), silent (B,N) int radius
    (0: heard) -> (B,H,W) bool: the cells some agent could stand on or drive into now."""
    grid = np.asarray(grid, dtype=bool)
    pos = np.asarray(pos, dtype=np.int64)
    b, n = pos.shape[:2]
    rows = np.arange(b)[:, None]
    occ = np.zeros(grid.shape, dtype=bool)
    occ[rows, pos[..., 0], pos[..., 1]] = True
    d = np.where(np.asarray(busy, bool)[..., None], np.asarray(dest, np.int64), pos)
    occ[rows, d[..., 0], d[..., 1]] = True
    if silent is not None:
        for e, i in np.argwhere(np.asarray(silent) > 0):
            for cell in reach(grid[e], pos[e, i], int(silent[e, i])):
                occ[e][cell] = True
    return occ


def hold(grid, pos, actions, busy, dest, silent=None, precedence=None) -> np.ndarray:
    """Batched: grid (B,H,W) bool, pos (B,N,2), actions (B,N), busy (B,N) bool and dest (B,N,2)
    (sim.env.BatchEnv.busy / .dest), silent (B,N) radius or None, precedence (B,N) or None (all
    equal: the lower id wins) -> (B,N) actions: the moves the agents do not hold become 0, and the
    busy and silent agents' actions 0."""
    grid = np.asarray(grid, dtype=bool)
    pos = np.asarray(pos, dtype=np.int64)
    act = np.asarray(actions, dtype=np.int64)
    b, n = act.shape
    h, w = grid.shape[1:]
    quiet = np.asarray(busy, bool) | (np.asarray(silent) > 0 if silent is not None else False)
    act = np.where(quiet, 0, act)
    tgt = pos + DELTAS[act]
    inside = (tgt[..., 0] >= 0) & (tgt[..., 0] < h) & (tgt[..., 1] >= 0) & (tgt[..., 1] < w)
    r, c = np.clip(tgt[..., 0], 0, h - 1), np.clip(tgt[..., 1], 0, w - 1)
    rows = np.arange(b)[:, None]
    moving = (act != 0) & inside & ~grid[rows, r, c]
    taken = could_occupy(grid, pos, busy, dest, silent)[rows, r, c]
    prec = np.zeros((b, n)) if precedence is None else np.asarray(precedence, np.float64)
    ids = np.broadcast_to(np.arange(n), (b, n))
    rank = np.empty((b, n), dtype=np.int64)  # larger first: higher precedence, then the lower id
    np.put_along_axis(rank, np.lexsort((-ids, prec), axis=-1), np.broadcast_to(np.arange(n), (b, n)), axis=1)
    flat = r * w + c
    best = np.full((b, h * w), -1, dtype=np.int64)
    np.maximum.at(best, (np.repeat(np.arange(b), n), np.where(moving, flat, 0).ravel()),
                  np.where(moving, rank, -1).ravel())
    wins = best[rows, flat] == rank
    return np.where(moving & (taken | ~wins), 0, act)


def silent_could_enter(grid, target, silent) -> bool:
    """Whether any silent agent, (id, (row, col), radius) at its last known cell, could be on
    `target` (within radius moves over free cells): a missing message is never permission."""
    t = (int(target[0]), int(target[1]))
    return any(abs(at[0] - t[0]) + abs(at[1] - t[1]) <= radius and t in reach(grid, at, int(radius))
               for _, at, radius in silent)


def hold_one(me: int, grid, claims, busy=(), silent=()) -> int:
    """Per agent: grid (H,W) the static map; claims = (id, row, col, action, precedence) of the idle
    agents heard this tick, its own included; busy = (id, (row, col), (dest_row, dest_col)) of the
    agents heard to be in a late move; silent = (id, (row, col), radius) of the agents not heard,
    at their last known cell -> the action agent `me` takes."""
    grid = np.asarray(grid, dtype=bool)
    h, w = grid.shape
    mine = [c for c in claims if c[0] == me]
    if len(mine) != 1:
        raise ValueError(f"hold_one: need exactly one claim of agent {me} itself, got {len(mine)}")
    _, row, col, action, prec = mine[0]
    action = int(action)
    tr, tc = row + int(DELTAS[action][0]), col + int(DELTAS[action][1])
    if action == 0 or not (0 <= tr < h and 0 <= tc < w) or grid[tr, tc]:
        return action
    target = (tr, tc)
    taken = {(int(c[1]), int(c[2])) for c in claims if c[0] != me}
    for _, at, to in busy:
        taken |= {tuple(int(v) for v in at), tuple(int(v) for v in to)}
    if target in taken or silent_could_enter(grid, target, silent):
        return 0
    for j, r, c, a, p in claims:
        if j != me and a and (r + int(DELTAS[a][0]), c + int(DELTAS[a][1])) == target \
                and rank_key(j, p) > rank_key(me, prec):
            return 0
    return action


class SafeExecution:
    """A planner for the batched evaluator whose agents move only into cells they hold (`hold`
    on the inner planner's actions, with the env's busy agents; nobody is silent in the batch)."""

    def __init__(self, planner):
        self.planner = planner

    def reset(self, env, rng):
        self.planner.reset(env, rng)

    def act(self, env, rng):
        return hold(env.grid, env.pos, self.planner.act(env, rng), env.busy, env.dest)
