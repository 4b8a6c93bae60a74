"""Local coordination: one round of move claims among the agents in view, decentralised.

Each agent announces the move it chose (after dropping a move into an obstacle or off the map,
which it sees itself) and its precedence (the learned PICO priority: higher goes first, then the
lower id). A move then goes ahead only if it is sure to go through under the `pico` rules
(sim.rules.step_pico: agents step in id order against the live grid):

  * into a cell that is empty now: if the mover has the highest precedence of all who claim it;
  * into the cell of agent j: if it wins that claim too, j has a lower id (j steps first) and j's
    own move goes ahead, followed down chains of at most `depth` agents;
  * every other move becomes "stay".

Under the `simultaneous` rules (`rules="simultaneous"`: all agents move at once, a cell may be
entered as its occupant leaves it) the same rule holds without the id condition: an agent may
follow any agent whose move goes ahead. Warehouse fleets move in files along 1-wide aisles, and
under `pico` every file breaks wherever an agent follows a higher id.

So no move collides, and no two agents swap. Everything one agent needs lies within Manhattan
distance depth + 2 of it (its target, that cell's claimants, the agent it follows and so on down
the chain), so with depth <= 3 the claims of the agents inside its 11x11 field of view are enough
and the per-agent form (`resolve_one`) equals the batched one (`resolve`); tests check both.

`waiting` and `yielders` are the deadlock rule that goes with it: an agent on its goal steps
aside when a neighbour next to it has waited off its own goal for `after` ticks.
"""
from __future__ import annotations

import numpy as np

from sim.actions import DELTAS
from sim.neighbours import occupant_lookup
from sim.rules import RULES

MAX_DEPTH = 3  # chains beyond this would need claims from outside the field of view
_STEPS = [tuple(d) for d in DELTAS.tolist()]  # (drow, dcol) of each action, as Python ints


def rank_key(agent: int, precedence: float) -> tuple[float, int]:
    """The claim order of one agent, larger first: higher precedence, then the lower id (what
    `_rank` orders a batch by; sim.holding ranks its claims with it)."""
    return (float(precedence), -int(agent))


def _rank(ids: np.ndarray, precedence: np.ndarray) -> np.ndarray:
    """(B,N) -> one rank per agent, larger first: higher precedence, then the lower id."""
    b, n = ids.shape
    order = np.lexsort((-ids, precedence), axis=-1)
    rank = np.empty_like(order)
    np.put_along_axis(rank, order, np.broadcast_to(np.arange(n), (b, n)), axis=1)
    return rank


def follows_any(rules: str) -> bool:
    """Whether an agent may follow any agent that leaves its cell (the step rules' name), or only
    a lower id (`pico`)."""
    if rules not in RULES:
        raise ValueError(f"unknown step rules {rules!r}; choose from {', '.join(RULES)}")
    return rules == "simultaneous"


def _claims(here: np.ndarray, there: np.ndarray, moving: np.ndarray, ids: np.ndarray,
            precedence: np.ndarray, cells: int, depth: int, follow_any: bool = False) -> np.ndarray:
    """The rule on flat cell indices. here/there (B,N) cells, moving (B,N) bool, ids (B,N) int
    (the id order of the pico rules), precedence (B,N) float -> (B,N) bool: the moves that go.
    follow_any: a winner may follow any agent whose move goes (the simultaneous rules)."""
    b, n = here.shape
    rows = np.arange(b)[:, None]
    rank = _rank(ids, precedence)
    best = np.full((b, cells), -1, dtype=np.int64)
    np.maximum.at(best, (np.repeat(np.arange(b), n), np.where(moving, there, 0).ravel()),
                  np.where(moving, rank, -1).ravel())
    wins = moving & (best[rows, there] == rank)
    occupant = np.full((b, cells), -1, dtype=np.int64)
    occupant[rows, here] = np.arange(n)
    occ = np.where(moving, occupant[rows, there], -1)
    goes = wins & (occ < 0)
    follows = wins & (occ >= 0)
    j = np.where(follows, occ, 0)
    if not follow_any:
        follows &= np.take_along_axis(ids, j, 1) < ids
    for _ in range(depth):  # one more link of each chain per pass
        goes = goes | (follows & np.take_along_axis(goes, j, 1))
    return goes


def resolve(grid: np.ndarray, pos: np.ndarray, actions: np.ndarray, precedence: np.ndarray,
            depth: int | None = MAX_DEPTH, rules: str = "pico") -> np.ndarray:
    """Batched: grid (B,H,W) bool, pos (B,N,2), actions (B,N), precedence (B,N) -> (B,N) actions,
    the moves that would not surely go under `rules` replaced by 0 (stay). Agent ids are the indices.
    A depth above MAX_DEPTH, or None (chains of any length), needs claims from outside an agent's
    view: what one coordinator hearing every claim would settle, which no agent can (it measures
    what the limit costs, docs/lifelong_drops.py)."""
    if depth is None:
        depth = len(actions[0]) if len(actions) else 0  # a chain has fewer links than agents
    elif depth < 0:
        raise ValueError(f"coordination depth must be >= 0 (or None), got {depth}")
    grid = np.asarray(grid, dtype=bool)
    pos = np.asarray(pos, dtype=np.int64)
    act = np.asarray(actions, dtype=np.int64)
    b, n = act.shape
    h, w = grid.shape[1:]
    tgt = pos + DELTAS[act]
    inside = (tgt[..., 0] >= 0) & (tgt[..., 0] < h) & (tgt[..., 1] >= 0) & (tgt[..., 1] < w)
    r, c = np.clip(tgt[..., 0], 0, h - 1), np.clip(tgt[..., 1], 0, w - 1)
    moving = (act != 0) & inside & ~grid[np.arange(b)[:, None], r, c]
    ids = np.broadcast_to(np.arange(n), (b, n))
    goes = _claims(pos[..., 0] * w + pos[..., 1], r * w + c, moving, ids,
                   np.asarray(precedence, np.float64), h * w, depth, follows_any(rules))
    return np.where(goes, act, 0)


def resolve_one(me: int, claims, depth: int = MAX_DEPTH, rules: str = "pico") -> int:
    """Per agent: `claims` = (id, row, col, action, precedence) of every agent heard this tick,
    its own included, actions already free of obstacles (each agent drops its own) -> the action
    agent `me` takes. Equal to `resolve` when the claims of every agent within Manhattan distance
    depth + 2 of `me` are there. (resolve_many of one agent.)"""
    return resolve_many([me], [claims], depth, rules)[0]


def resolve_many(mes, claim_sets, depth: int = MAX_DEPTH, rules: str = "pico") -> list[int]:
    """resolve_one of several agents at once, each from its own claims (what it heard): mes[k]
    and claim_sets[k] -> the action agent mes[k] takes, in one `_claims` call over a row per agent
    (rows padded with claims that stay, in a cell of their own, last in the order)."""
    if not 0 <= depth <= MAX_DEPTH:
        raise ValueError(f"coordination depth must be in 0..{MAX_DEPTH}, got {depth}")
    if not len(mes):
        return []
    lens = np.array([len(c) for c in claim_sets], dtype=np.int64)
    b, n = len(lens), int(lens.max())
    # (float64 holds the ids, cells and actions exactly, and the precedences as given)
    flat = np.array([x for c in claim_sets for x in c], dtype=np.float64).reshape(-1, 5)
    row = np.repeat(np.arange(b), lens)
    cid = flat[:, 0].astype(np.int64)
    order = np.lexsort((cid, row))  # each row's claims by id
    row, cid, flat = row[order], cid[order], flat[order]
    col = np.arange(len(cid)) - np.repeat(np.cumsum(lens) - lens, lens)
    if ((row[1:] == row[:-1]) & (cid[1:] == cid[:-1])).any():
        raise ValueError("resolve_one: more than one claim for an agent id")
    me = np.asarray(mes, dtype=np.int64)
    mine = np.flatnonzero(cid == me[row])
    if len(mine) != b:
        missing = sorted(set(range(b)) - set(row[mine].tolist()))
        raise ValueError(f"resolve_one: no claim of agent {mes[missing[0]]} itself")
    own = col[mine]
    real = np.zeros((b, n), dtype=bool)
    real[row, col] = True
    prec = np.full((b, n), -np.inf)
    ids = np.full((b, n), np.iinfo(np.int64).max, dtype=np.int64)
    act = np.zeros((b, n), dtype=np.int64)
    pos = np.zeros((b, n, 2), dtype=np.int64)
    ids[row, col] = cid
    pos[row, col] = flat[:, 1:3].astype(np.int64)
    act[row, col] = flat[:, 3].astype(np.int64)
    prec[row, col] = flat[:, 4].astype(np.float64)
    tgt = pos + DELTAS[act]
    # a local box per row around all its cells involved, one cell of margin (cell indices of
    # one width for all rows); the padding's cell lies past every box
    m = real[..., None]
    big = np.iinfo(np.int64).max // 4
    lo = np.minimum(np.where(m, pos, big).min(1), np.where(m, tgt, big).min(1)) - 1  # (B, 2)
    size = np.maximum(np.where(m, pos, -big).max(1), np.where(m, tgt, -big).max(1)) + 2 - lo
    w = int(size[:, 1].max())
    cells = int(size[:, 0].max()) * w
    here = np.where(real, (pos[..., 0] - lo[:, :1]) * w + pos[..., 1] - lo[:, 1:], cells)
    there = np.where(real, (tgt[..., 0] - lo[:, :1]) * w + tgt[..., 1] - lo[:, 1:], cells)
    goes = _claims(here, there, real & (act != 0), ids, prec, cells + 1, depth, follows_any(rules))
    picked = np.arange(b), own
    return np.where(goes[picked], act[picked], 0).tolist()


def asked(pos: np.ndarray, claimed: np.ndarray, settled: np.ndarray, precedence: np.ndarray) -> np.ndarray:
    """Batched: pos (B,N,2) (distinct cells), the claimed and settled actions (B,N), precedence
    (B,N) -> (B,N) bool: the agents that stay this tick while an agent of higher precedence claimed
    their cell (the make-way rule: they step aside at the next tick)."""
    pos = np.asarray(pos, dtype=np.int64)
    claimed = np.asarray(claimed, np.int64)
    b, n = claimed.shape
    ids = np.broadcast_to(np.arange(n), (b, n))
    rank = _rank(ids, np.asarray(precedence, np.float64))
    holder = np.where(claimed != 0, occupant_lookup(pos, pos + DELTAS[claimed]), -1)  # whose cell j claims
    eb, j = np.nonzero(holder >= 0)
    i = holder[eb, j]
    higher = rank[eb, j] > rank[eb, i]
    out = np.zeros((b, n), dtype=bool)
    out[eb[higher], i[higher]] = True
    return (np.asarray(settled) == 0) & out


def asked_one(me: int, claims, settled: int) -> bool:
    """Per agent, from the claims heard (as resolve_one takes them) and its own settled action."""
    if settled != 0:
        return False
    mine = next(c for c in claims if c[0] == me)
    cell, rank = (mine[1], mine[2]), rank_key(me, mine[4])
    for c in claims:
        if c[0] != me and c[3] != 0:
            dr, dc = _STEPS[c[3]]
            if (c[1] + dr, c[2] + dc) == cell and rank_key(c[0], c[4]) > rank:
                return True
    return False


def waiting(still: np.ndarray, on_goal: np.ndarray) -> np.ndarray:
    """What an agent announces for the deadlock rule: ticks it has not moved while off its goal
    (0 on the goal)."""
    return np.where(on_goal, 0, still)


def yielders(pos: np.ndarray, on_goal: np.ndarray, wait: np.ndarray, after: int) -> np.ndarray:
    """Batched: pos (B,N,2) (distinct cells), on_goal (B,N), wait (B,N) from `waiting` -> (B,N)
    bool: the agents on their goal with a 4-neighbour that has waited `after` ticks or more."""
    pos = np.asarray(pos, dtype=np.int64)
    blocked = np.asarray(wait) >= after
    near = np.zeros(blocked.shape, dtype=bool)
    for d in DELTAS[1:]:
        j = occupant_lookup(pos, pos + d)
        near |= (j >= 0) & np.take_along_axis(blocked, np.maximum(j, 0), 1)
    return np.asarray(on_goal) & near


def yields_one(pos, on_goal: bool, neighbours, after: int) -> bool:
    """Per agent: neighbours = (row, col, waiting) of the agents heard -> whether it steps aside."""
    return bool(on_goal) and any(abs(r - pos[0]) + abs(c - pos[1]) == 1 and wt >= after
                                 for r, c, wt in neighbours)
