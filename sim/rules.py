"""Step rules: how a joint action turns into new positions. Written once, used everywhere.

Two rule sets, chosen by name, both batched over B environments (numpy):

`pico` (v1, default): the official PICO/PRIMAL test harness. Agents move one at a time in id
    order against the live grid. A move out of bounds, into an obstacle, or into a cell occupied
    *at that moment* fails and the agent stays (OUT / OBSTACLE / AGENT). An agent may follow a
    lower-id agent that already moved away this step, but not a higher-id one (it hasn't moved
    yet), and rotations and swaps always fail.
`simultaneous` (v1): all agents move at once. Invalid moves (out of bounds, obstacle) stay.
    Swaps are blocked (both stay). A cell claimed by several agents goes to the lowest id, and a
    cell whose occupant stays is kept by it; losers stay, and their staying may block others in
    turn (reverts cascade to a fixed point). Following a moving agent and rotations of three or
    more are allowed. Losers count as AGENT collisions.
"""
from __future__ import annotations

from enum import IntEnum

import numpy as np

from .actions import DELTAS

RULES = {"pico": "1", "simultaneous": "1"}  # name -> version


class Event(IntEnum):
    STAY = 0  # chose to stay
    MOVED = 1  # moved as asked
    AGENT = 2  # blocked by an agent (CA)
    OBSTACLE = 3  # blocked by an obstacle (CO)
    OUT = 4  # blocked by the map border


def _check(grid, pos, actions):
    if grid.ndim != 3 or pos.ndim != 3 or pos.shape[2] != 2 or actions.shape != pos.shape[:2]:
        raise ValueError(f"bad shapes grid {grid.shape} pos {pos.shape} actions {actions.shape}")
    if actions.size and (actions.min() < 0 or actions.max() >= len(DELTAS)):
        raise ValueError(f"actions must be in 0..{len(DELTAS) - 1}")


def _targets(grid, pos, actions):
    """Intended cells and the static verdict (MOVED/STAY/OBSTACLE/OUT) for each agent."""
    _, h, w = grid.shape
    tgt = pos + DELTAS[actions]
    out = (tgt[..., 0] < 0) | (tgt[..., 0] >= h) | (tgt[..., 1] < 0) | (tgt[..., 1] >= w)
    r = np.clip(tgt[..., 0], 0, h - 1)
    c = np.clip(tgt[..., 1], 0, w - 1)
    b = np.arange(grid.shape[0])[:, None]
    obstacle = grid[b, r, c] & ~out
    ev = np.where(actions == 0, Event.STAY, Event.MOVED).astype(np.int8)
    ev[obstacle] = Event.OBSTACLE
    ev[out] = Event.OUT
    tgt = np.where((ev == Event.MOVED)[..., None], tgt, pos)
    return tgt, ev


def step_pico(grid, pos, actions):
    tgt, ev = _targets(grid, pos, actions)
    bsz, n, _ = pos.shape
    h, w = grid.shape[1:]
    rows = np.arange(bsz)
    src = pos[..., 0] * w + pos[..., 1]  # (B, N) flat cells
    dst = tgt[..., 0] * w + tgt[..., 1]
    occ = np.zeros((bsz, h * w), dtype=np.int32)
    np.add.at(occ, (np.repeat(rows, n), src.ravel()), 1)
    moving = (ev == Event.MOVED).astype(np.int32)
    went = np.zeros((bsz, n), dtype=bool)
    for i in range(n):  # id order against the live grid; few numpy calls per agent (hot loop)
        go = moving[:, i] & (occ[rows, dst[:, i]] == 0)
        occ[rows, src[:, i]] -= go
        occ[rows, dst[:, i]] += go
        went[:, i] = go
    ev[(ev == Event.MOVED) & ~went] = Event.AGENT
    return np.where(went[..., None], tgt, pos), ev


def step_simultaneous(grid, pos, actions):
    tgt, ev = _targets(grid, pos, actions)
    bsz, n, _ = pos.shape
    w = grid.shape[2]
    cells = grid.shape[1] * w
    ids = np.broadcast_to(np.arange(n), (bsz, n))
    bidx = np.broadcast_to(np.arange(bsz)[:, None], (bsz, n))
    here = pos[..., 0] * w + pos[..., 1]
    there = tgt[..., 0] * w + tgt[..., 1]
    moving = ev == Event.MOVED
    # Swaps: a moves onto b's cell while b moves onto a's cell.
    occupant = np.full((bsz, cells), -1, dtype=np.int64)
    occupant[bidx, here] = ids
    other = occupant[bidx, there]
    has = moving & (other >= 0)
    o = np.where(has, other, 0)
    swap = has & np.take_along_axis(moving, o, 1) & (np.take_along_axis(there, o, 1) == here)
    moving &= ~swap
    blocked = swap.copy()
    # Vertex claims to a fixed point: stayers hold their cell (-1), movers lowest id first.
    while True:
        dest = np.where(moving, there, here)
        claim = np.full((bsz, cells), n, dtype=np.int64)
        np.minimum.at(claim, (bidx.ravel(), dest.ravel()), np.where(moving, ids, -1).ravel())
        lose = moving & (claim[bidx, dest] != ids)
        if not lose.any():
            break
        moving &= ~lose
        blocked |= lose
    ev[blocked] = Event.AGENT
    new = np.where(moving[..., None], tgt, pos)
    return new, ev


_STEPS = {"pico": step_pico, "simultaneous": step_simultaneous}


def step(grid, pos, actions, rules: str = "pico"):
    """Apply one joint action. grid (B,H,W) bool, pos (B,N,2) int64, actions (B,N) int.

    Returns (new_pos (B,N,2) int64, events (B,N) int8 of `Event`).
    """
    if rules not in _STEPS:
        raise ValueError(f"unknown rules {rules!r}; choose from {sorted(_STEPS)}")
    grid = np.asarray(grid, dtype=bool)
    pos = np.asarray(pos, dtype=np.int64)
    actions = np.asarray(actions, dtype=np.int64)
    _check(grid, pos, actions)
    return _STEPS[rules](grid, pos, actions)
