"""Single-agent distance maps (4-connected, ignoring other agents): BFS, or guided by highways.

The compiled core (sim/native, module `pico_native`) computes the BFS maps when it is installed;
the numpy version is the fallback and the reference the core is tested against.

Highways (Settings.highways, Settings.lanes; traffic guidance as in Cohen et al. 2016's highways
and the LoRR winners' guidance graphs): every 1-wide straight corridor of the map gets a direction,
and a move into a corridor cell against it costs K (`highways`) instead of 1, so agents whose
shortest paths would meet head-on in a 1-wide aisle take aisles of opposite directions instead;
with `lanes` L the open cells get lanes too. The rule, from the map alone (`corridor_directions`,
`move_costs`):
  * a free cell whose north and south neighbours are both blocked (an obstacle or off the map),
    and not both east and west, lies in a horizontal corridor; east-west the same way, vertical;
  * the rows that hold horizontal corridor cells, taken top to bottom, alternate east, west, east,
    ...; the columns that hold vertical ones, left to right, alternate south, north, south, ...
    (by rank, not row parity: warehouse aisles are often every 4th column);
  * lanes (L > 0): in every other free cell, horizontal moves go east on even rows and west on
    odd ones, vertical moves south on even columns and north on odd ones (a one-way street grid),
    a move into an open cell against its lane costing L;
  * every other move costs 1, staying 0.
The guided distance (`guided_distance_maps`) is the least cost from a cell to the goal under
these costs: never below the BFS distance, finite exactly where BFS is, 0 at the goal, equal to
BFS when every cost is 1. `distance_maps(grid, goals, corridor_cost, lane_cost)` is the one entry every
consumer of the agents' distance maps calls; `against_penalty` gives the decision the price of
the move itself (a move is ranked by its cost plus the distance from where it leads).
"""
from __future__ import annotations

import numpy as np

from .actions import DELTAS, EAST, NORTH, SOUTH, STAY, WEST

UNREACHABLE = 1e6  # next_cell_distance of a cell no path leads from (never chosen over a real one)

try:  # the compiled core is optional at import time (it is built by `make`)
    import pico_native as _native
except ImportError:  # pragma: no cover - exercised only on a machine without the core
    _native = None


def distance_maps_numpy(grid: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """(N, H, W) int32: BFS distance from each cell to goals[i]; -1 where unreachable."""
    grid = np.asarray(grid, dtype=bool)
    goals = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
    n, (h, w) = len(goals), grid.shape
    dist = np.full((n, h, w), -1, dtype=np.int32)
    free = ~grid
    frontier = np.zeros((n, h, w), dtype=bool)
    frontier[np.arange(n), goals[:, 0], goals[:, 1]] = True
    frontier &= free[None]
    d = 0
    while frontier.any():
        dist[frontier] = d
        grown = np.zeros_like(frontier)
        grown[:, 1:, :] |= frontier[:, :-1, :]
        grown[:, :-1, :] |= frontier[:, 1:, :]
        grown[:, :, 1:] |= frontier[:, :, :-1]
        grown[:, :, :-1] |= frontier[:, :, 1:]
        frontier = grown & free[None] & (dist < 0)
        d += 1
    return dist


def distance_maps(grid: np.ndarray, goals: np.ndarray, corridor_cost: int = 0, lane_cost: int = 0,
                  costs: np.ndarray | None = None) -> np.ndarray:
    """(N, H, W) int32 distances to each goal, -1 = unreachable: BFS (compiled core if present),
    or with `corridor_cost` K >= 1 (Settings.highways; lane_cost: Settings.lanes) the guided
    distance (guided_distance_maps; `costs`: the map's move_costs, if made already)."""
    if corridor_cost:
        return guided_distance_maps(grid, goals, corridor_cost, lane_cost, costs)
    if _native is not None and hasattr(_native, "distance_maps"):
        grid = np.ascontiguousarray(grid, dtype=bool)
        goals = np.ascontiguousarray(goals, dtype=np.int64).reshape(-1, 2)
        return np.asarray(_native.distance_maps(grid, goals), dtype=np.int32)
    return distance_maps_numpy(grid, goals)


def corridor_directions(grid: np.ndarray) -> np.ndarray:
    """(H, W) int8: the preferred action (sim.actions EAST/SOUTH/WEST/NORTH) of each cell of a
    1-wide straight corridor, 0 elsewhere (the rule in the module docstring)."""
    grid = np.asarray(grid, dtype=bool)
    walled = np.pad(grid, 1, constant_values=True)  # off the map counts as blocked
    free = ~grid
    n_s = walled[:-2, 1:-1] & walled[2:, 1:-1]
    e_w = walled[1:-1, :-2] & walled[1:-1, 2:]
    horizontal, vertical = free & n_s & ~e_w, free & e_w & ~n_s
    out = np.zeros(grid.shape, dtype=np.int8)
    for k, r in enumerate(np.flatnonzero(horizontal.any(1))):
        out[r, horizontal[r]] = EAST if k % 2 == 0 else WEST
    for k, c in enumerate(np.flatnonzero(vertical.any(0))):
        out[vertical[:, c], c] = SOUTH if k % 2 == 0 else NORTH
    return out


_OPPOSITE = np.array([STAY, WEST, NORTH, EAST, SOUTH], dtype=np.int8)


def move_costs(grid: np.ndarray, corridor_cost: int, lane_cost: int = 0) -> np.ndarray:
    """(5, H, W) int32: what the move of each action into each cell costs: 0 for staying; 1, or
    `corridor_cost` (>= 1, Settings.highways) against a corridor cell's direction
    (corridor_directions), or `lane_cost` (Settings.lanes; 0: no lanes) against an open cell's
    lane (the module docstring)."""
    grid = np.asarray(grid, dtype=bool)
    corridor, lane_cost = int(corridor_cost), int(lane_cost)
    if corridor < 1 or lane_cost < 0:
        raise ValueError(f"the corridor cost must be >= 1 and the lane cost >= 0, got {corridor} and {lane_cost}")
    h, w = grid.shape
    pref = corridor_directions(grid)
    rows, cols = np.mgrid[0:h, 0:w]
    out = np.ones((len(DELTAS), h, w), dtype=np.int32)
    out[STAY] = 0
    for a in (EAST, SOUTH, WEST, NORTH):
        out[a][pref == _OPPOSITE[a]] = corridor
        if lane_cost:
            lane = (np.where(rows % 2 == 0, EAST, WEST) if a in (EAST, WEST)
                    else np.where(cols % 2 == 0, SOUTH, NORTH))
            out[a][(pref == 0) & (lane == _OPPOSITE[a])] = lane_cost
    return out


def guided_distance_maps(grid: np.ndarray, goals: np.ndarray, corridor_cost: int, lane_cost: int = 0,
                         costs: np.ndarray | None = None) -> np.ndarray:
    """(N, H, W) int32: the least cost from each cell to goals[i] under move_costs(grid,
    corridor_cost, lane_cost) (`costs`, if the caller made them already: they depend on the map
    only); -1 where unreachable. The compiled core's Dijkstra when present (a lifelong agent
    makes one per errand: `pico eval --lifelong` of 100 agents on warehouse_small with the warehouse
    preset took 7.5 s per 100 steps with the numpy layers, 3.6 s with it), else
    guided_distance_maps_numpy."""
    grid = np.asarray(grid, dtype=bool)
    goals = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
    h, w = grid.shape
    inside = ((goals >= 0) & (goals < (h, w))).all()
    if _native is not None and hasattr(_native, "guided_distance_maps") and inside:
        costs = move_costs(grid, corridor_cost, lane_cost) if costs is None else costs
        return np.asarray(_native.guided_distance_maps(grid, goals, costs), dtype=np.int32)
    return guided_distance_maps_numpy(grid, goals, corridor_cost, lane_cost)


def guided_distance_maps_numpy(grid: np.ndarray, goals: np.ndarray, corridor_cost: int,
                               lane_cost: int = 0) -> np.ndarray:
    """guided_distance_maps without the compiled core: Dial's algorithm by cost layers over the
    free cells, all goals at once (goals off the map: all -1)."""
    grid = np.asarray(grid, dtype=bool)
    goals = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
    table = move_costs(grid, corridor_cost, lane_cost).reshape(len(DELTAS), -1)
    n, (h, w) = len(goals), grid.shape
    out = np.full((n, h, w), -1, dtype=np.int32)
    cells = np.flatnonzero(~grid.ravel())
    if not n or not len(cells):
        return out
    f = len(cells)
    index = np.full(h * w, f, dtype=np.int64)  # free cell -> its compact index; f: none
    index[cells] = np.arange(f)
    r, c = np.divmod(cells, w)
    nb = np.empty((f, 4), dtype=np.int64)  # the free cell each move leads to (f: none)
    cost = np.ones((f, 4), dtype=np.int64)  # what the move costs
    for k, a in enumerate((EAST, SOUTH, WEST, NORTH)):
        rr, cc = r + DELTAS[a, 0], c + DELTAS[a, 1]
        inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
        tgt = np.where(inside, rr * w + cc, 0)
        nb[:, k] = np.where(inside, index[tgt], f)
        cost[:, k] = np.where(inside, table[a][tgt], 1)
    top = int(cost.max())
    unknown = np.iinfo(np.int32).min  # (never equals a layer's wanted value; the "none" column too)
    dist = np.full((n, f + 1), unknown, dtype=np.int64)
    g = goals[:, 0] * w + goals[:, 1]
    ok = (goals[:, 0] >= 0) & (goals[:, 0] < h) & (goals[:, 1] >= 0) & (goals[:, 1] < w)
    gi = np.where(ok, index[np.where(ok, g, 0)], f)
    have = gi < f
    dist[np.flatnonzero(have), gi[have]] = 0
    level, quiet = 0, 0
    while quiet < top:  # no cell reached for `top` layers in a row: all are done
        level += 1
        reached = np.zeros((n, f), dtype=bool)
        for k in range(4):
            reached |= dist[:, nb[:, k]] == (level - cost[:, k])
        reached &= dist[:, :f] < 0
        if reached.any():
            dist[:, :f][reached] = level
            quiet = 0
        else:
            quiet += 1
    out.reshape(n, h * w)[:, cells] = np.where(dist[:, :f] < 0, -1, dist[:, :f])
    return out


def against_penalty(costs: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """costs (..., 5, H, W) move_costs of each map, pos (..., N, 2) -> (..., N, 5) float: what each
    move costs beyond 1 (staying and moves off the map: 0). Added to next_cell_distance, a move
    ranks by its cost plus the distance from where it leads (the guided map alone prices the cell
    the agent would enter, not the wrong-way step into it)."""
    costs = np.asarray(costs)
    pos = np.asarray(pos, dtype=np.int64)
    h, w = costs.shape[-2:]
    flat = costs.reshape(-1, len(DELTAS), h * w)
    tgt = pos.reshape(len(flat), -1, 1, 2) + DELTAS
    inside = (tgt[..., 0] >= 0) & (tgt[..., 0] < h) & (tgt[..., 1] >= 0) & (tgt[..., 1] < w)
    idx = np.clip(tgt[..., 0], 0, h - 1) * w + np.clip(tgt[..., 1], 0, w - 1)  # (B, N, 5)
    c = flat[np.arange(len(flat))[:, None, None], np.arange(len(DELTAS)), idx]
    extra = np.where(inside & (np.arange(len(DELTAS)) > 0), c - 1, 0).astype(np.float64)
    return extra.reshape(pos.shape[:-1] + (len(DELTAS),))


def next_cell_distance(dist: np.ndarray, pos: np.ndarray, penalty: np.ndarray | None = None) -> np.ndarray:
    """dist (..., N, H, W) BFS maps (-1 unreachable), pos (..., N, 2) -> (..., N, 5): the distance
    from the cell each action leads to (UNREACHABLE off the map, in an obstacle, or with no path),
    plus `penalty` (..., N, 5) (against_penalty; None: nothing)."""
    if penalty is not None:
        return next_cell_distance(dist, pos) + penalty
    h, w = dist.shape[-2:]
    flat = dist.reshape(-1, h, w)
    tgt = np.asarray(pos).reshape(-1, 2)[:, None, :] + DELTAS[None]
    inside = (tgt[..., 0] >= 0) & (tgt[..., 0] < h) & (tgt[..., 1] >= 0) & (tgt[..., 1] < w)
    r, c = np.clip(tgt[..., 0], 0, h - 1), np.clip(tgt[..., 1], 0, w - 1)
    d = flat[np.arange(len(flat))[:, None], r, c].astype(np.float64)
    return np.where(inside & (d >= 0), d, UNREACHABLE).reshape(dist.shape[:-2] + (len(DELTAS),))


def learn_distance(dist: np.ndarray, pos: np.ndarray, free: np.ndarray, on_goal: np.ndarray,
                   penalty: np.ndarray | None = None) -> np.ndarray:
    """LRTA*'s update of an agent's own distance map, in place: dist (..., N, H, W), pos (..., N, 2),
    free (..., N, 5) the moves whose target is free now (no obstacle, no agent), on_goal (..., N).
    The distance of the agent's cell is raised to 1 + the least distance among its free
    neighbours, so a cell that agents keep blocking looks farther each time until the agent goes
    round (the classic real-time search fix for loops; distances only rise, the goal stays 0).
    Agents on their goal are left alone. With `penalty` (against_penalty) a move's price is its
    cost, 1 + penalty, plus the distance from where it leads. Returns next_cell_distance(dist,
    pos, penalty) after the update (what the goal bias ranks by, without a second lookup)."""
    if not dist.flags.c_contiguous:  # (a reshape would copy, and the update would be lost)
        raise ValueError("learn_distance: dist must be C-contiguous (it is updated in place)")
    h, w = dist.shape[-2:]
    flat = dist.reshape(-1, h, w)
    p = np.asarray(pos, dtype=np.int64).reshape(-1, 2)
    nd = next_cell_distance(dist, pos, penalty).reshape(-1, len(DELTAS))
    ok = np.asarray(free, dtype=bool).reshape(-1, len(DELTAS)).copy()
    ok[:, 0] = False
    ok &= nd < UNREACHABLE
    best = np.where(ok, nd, np.inf).min(-1)
    k = np.flatnonzero(ok.any(-1) & ~np.asarray(on_goal, dtype=bool).reshape(-1))
    if len(k):
        cur = flat[k, p[k, 0], p[k, 1]]
        flat[k, p[k, 0], p[k, 1]] = np.maximum(cur, (best[k] + 1).astype(flat.dtype))
        nd[k, 0] = flat[k, p[k, 0], p[k, 1]]  # staying leads to the agent's own, raised cell
    return nd.reshape(dist.shape[:-2] + (len(DELTAS),))


class DistanceCache:
    """BFS distance maps to goal cells of one grid, each computed once (many at a time in the
    compiled core); lifelong runs ask for the same errand cells again and again. Holds at most
    `max_bytes` of maps (then it starts afresh)."""

    def __init__(self, grid: np.ndarray, max_bytes: int = 256 << 20):
        self.grid = np.ascontiguousarray(grid, dtype=bool)
        h, w = self.grid.shape
        self.maps: dict[tuple[int, int], np.ndarray] = {}
        self.limit = max(1, max_bytes // (4 * h * w))

    def get(self, cells: np.ndarray) -> np.ndarray:
        """cells (K, 2) (row, col) -> (K, H, W) int32 distances to each (-1 unreachable), a new array."""
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        keys = [(int(r), int(c)) for r, c in cells]
        missing = list(dict.fromkeys(k for k in keys if k not in self.maps))
        if len(self.maps) + len(missing) > self.limit:
            self.maps = {}
            missing = list(dict.fromkeys(keys))
        if missing:
            for k, m in zip(missing, distance_maps(self.grid, np.array(missing, dtype=np.int64))):
                self.maps[k] = m
        h, w = self.grid.shape
        return np.stack([self.maps[k] for k in keys]) if keys else np.zeros((0, h, w), np.int32)
