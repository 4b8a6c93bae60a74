"""PICO's observation (FACTS section 2), batched: 4 binary FOV channels plus the goal vector.

Channels of the (fov x fov) window centred on the agent:
  0 AGENTS      positions of the agent itself and of every other agent
  1 OWN_GOAL    the agent's own goal, if inside the window
  2 AGENT_GOALS goals of the other agents *visible* in the window, clamped onto the window border
                when outside it (PRIMAL's projection)
  3 OBSTACLES   obstacles; cells outside the map count as obstacles
Optional heuristic channels (DHC / DCC / SCRIMP style), computed from the agent's BFS distance
map of the known static map (sim.distance, other agents ignored):
  4..7 HEURISTIC  one per move (east, south, west, north: actions 1..4): the cells of the window
                  from which that move shortens the agent's BFS distance to its own goal by one
  8    DISTANCE   (optional) the BFS distance of each cell, min(d, cap) / cap; 1 where no path
                  leads to the goal or off the map
Models say which they take by NetConfig.in_channels (4: the paper's observation, 8 or 9).
The maps are made once per episode (`heuristic_maps`, padded for cropping) and cropped each tick
(`crop_heuristic`), so the batched policy, training and the ROS agents share the same two functions.

Goal vector: [dx/|d|, dy/|d|, min(|d|, cap)] with dx the column offset and dy the row offset to
the goal ([0, 0, 0] on the goal). The crops are slices of a padded global map, so the observation
is by construction a crop of the global state.

The compiled core (sim/native, `pico_native.observe_into`) fills the channels when it is
installed (~4x faster at 100 x 64 agents); `observe_numpy` is the fallback and the reference the
core is tested against (tests/test_observe.py).
"""
from __future__ import annotations

from itertools import chain

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

try:  # the compiled core is optional at import time (it is built by `make`)
    import pico_native as _native
except ImportError:  # pragma: no cover - exercised only on a machine without the core
    _native = None

AGENTS, OWN_GOAL, AGENT_GOALS, OBSTACLES = range(4)
N_CHANNELS = 4
HEURISTIC = 4  # first of the 4 per-move channels
DISTANCE = 8
CHANNEL_COUNTS = (4, 8, 9)  # the paper's 4; + the per-move channels; + the distance
GOAL_DIST_CAP = 75.0


def _crop(padded: np.ndarray, pos: np.ndarray, fov: int) -> np.ndarray:
    """padded (B, H+2r, W+2r, C); pos (B, N, 2) -> (B, N, C, fov, fov) windows centred on pos."""
    windows = sliding_window_view(padded, (fov, fov), axis=(1, 2))  # (B, H, W, C, fov, fov) view
    return windows[np.arange(pos.shape[0])[:, None], pos[..., 0], pos[..., 1]]


def goal_vector(pos: np.ndarray, goals: np.ndarray, cap: float = GOAL_DIST_CAP) -> np.ndarray:
    d = (goals - pos).astype(np.float32)  # (..., 2) = (dy, dx)
    mag = np.sqrt((d**2).sum(-1))
    safe = np.where(mag > 0, mag, 1.0)
    return np.stack([d[..., 1] / safe, d[..., 0] / safe, np.minimum(mag, cap)], -1).astype(np.float32)


def observe(grid, pos, goals, fov: int = 11, cap: float = GOAL_DIST_CAP):
    """grid (B,H,W) bool, pos/goals (B,N,2) -> obs (B,N,4,fov,fov) float32, goal_vec (B,N,3)."""
    if fov % 2 != 1 or fov < 1:
        raise ValueError(f"fov must be odd and positive, got {fov}")
    if _native is None or not hasattr(_native, "observe_into"):
        return observe_numpy(grid, pos, goals, fov, cap)
    grid = np.ascontiguousarray(grid, dtype=bool)
    pos = np.ascontiguousarray(pos, dtype=np.int64)
    goals = np.ascontiguousarray(goals, dtype=np.int64)
    obs = np.zeros(pos.shape[:2] + (N_CHANNELS, fov, fov), dtype=np.float32)
    _native.observe_into(grid, pos, goals, fov, obs)
    return obs, goal_vector(pos, goals, cap)


def observe_numpy(grid, pos, goals, fov: int = 11, cap: float = GOAL_DIST_CAP):
    """observe() in numpy: the reference of the compiled core, and its fallback."""
    if fov % 2 != 1 or fov < 1:
        raise ValueError(f"fov must be odd and positive, got {fov}")
    grid = np.asarray(grid, dtype=bool)
    pos = np.asarray(pos, dtype=np.int64)
    goals = np.asarray(goals, dtype=np.int64)
    bsz, n, _ = pos.shape
    h, w = grid.shape[1:]
    r, cells = fov // 2, fov * fov
    bi = np.arange(bsz)[:, None]

    # Agents and obstacles: one padded (B, H+2r, W+2r, 2) map, cropped once for both channels.
    world = np.zeros((bsz, h + 2 * r, w + 2 * r, 2), dtype=bool)
    world[..., 1] = True
    world[:, r:r + h, r:r + w, 1] = grid
    world[bi, pos[..., 0] + r, pos[..., 1] + r, 0] = True
    size = bsz * n * N_CHANNELS * cells
    buf = np.zeros(size + 1, dtype=np.float32)  # + a spare element for writes that must not land
    obs = buf[:-1].reshape(bsz, n, N_CHANNELS, fov, fov)
    obs[:, :, AGENTS::OBSTACLES - AGENTS] = _crop(world, pos, fov)

    base = (np.arange(bsz * n).reshape(bsz, n) * N_CHANNELS) * cells  # start of each agent's obs
    rel = goals - pos  # own goal; invisible ones write into the spare last element
    inside = (np.abs(rel[..., 0]) <= r) & (np.abs(rel[..., 1]) <= r)
    own = base + OWN_GOAL * cells + (rel[..., 0] + r) * fov + rel[..., 1] + r
    buf[np.where(inside, own, size)] = 1.0
    buf[size] = 0.0

    # Other agents' goals: pairs (i sees j) with j inside i's window, goal clamped to the border.
    # Flat int32 (B*N,) coordinates: broadcasting over a trailing axis of 2 is slow.
    pr, pc, qr, qc = (np.ascontiguousarray(a, dtype=np.int32).reshape(-1) for a in
                      (pos[..., 0], pos[..., 1], goals[..., 0], goals[..., 1]))
    r2, c2 = pr.reshape(bsz, n), pc.reshape(bsz, n)
    seen = (np.abs(r2[:, None, :] - r2[:, :, None]) <= r) & (np.abs(c2[:, None, :] - c2[:, :, None]) <= r)
    seen[:, np.arange(n), np.arange(n)] = False  # (B, i, j): i sees j
    me, j = np.divmod(np.flatnonzero(seen), n)  # me = b * n + i
    other = me - me % n + j
    gr = np.clip(qr[other] - pr[me], -r, r) + r
    gc = np.clip(qc[other] - pc[me], -r, r) + r
    buf[me * (N_CHANNELS * cells) + (AGENT_GOALS * cells) + gr * fov + gc] = 1.0

    return obs, goal_vector(pos, goals, cap)


def observe_one(grid, pos, goal, neighbours=(), fov: int = 11, cap: float = GOAL_DIST_CAP):
    """One agent's observation from what it knows itself: the static map (H,W), its own cell and
    goal, and the (cell, goal) of the neighbours it heard -> (obs (4,fov,fov), goal_vec (3,)).
    Equal to its row of `observe` on the whole fleet when `neighbours` holds every other agent
    inside its window (agents outside it leave no trace; tests/test_observe.py checks it)."""
    cells = [tuple(pos)] + [tuple(c) for c, _ in neighbours]
    goals = [tuple(goal)] + [tuple(g) for _, g in neighbours]
    obs, vec = observe(np.asarray(grid, dtype=bool)[None], np.array(cells, np.int64).reshape(1, -1, 2),
                       np.array(goals, np.int64).reshape(1, -1, 2), fov, cap)
    return obs[0, 0], vec[0, 0]


PAD = 8  # observe_many: neighbour counts rounded up to a multiple of this


def observe_many(grid, agents, fov: int = 11, cap: float = GOAL_DIST_CAP, fleet=None, rows=None) -> list:
    """observe_one for several agents on one map: agents = [(pos, goal, neighbours), ...] ->
    [(obs (4,fov,fov), goal_vec (3,)), ...], each equal to observe_one(grid, pos, goal,
    neighbours), in a few `observe` calls instead of one per agent; the results are read-only.

    An agent's observation depends only on its own cell and goal and the set of (cell, goal) of
    its neighbours inside its window. `fleet`: the (cell, goal) of every agent (default: the
    listed ones), rows[k]: which of them agent k is (None: none). An agent that is its row of the
    fleet and whose neighbours are exactly the fleet's others inside its window (the usual case
    when everyone was heard) gets its row of one `observe` of the whole fleet. The others are
    observed in batches of equal neighbour counts (the rows of a batch are independent), padded
    up to a multiple of PAD with copies of the agent's first neighbour (seen twice: the same
    marks as once); an agent without neighbours is batched apart."""
    grid = np.asarray(grid, dtype=bool)
    out: list = [None] * len(agents)
    if not agents:
        return out
    if fleet is None:
        fleet, rows = [(p, g) for p, g, _ in agents], range(len(agents))
    rest = list(range(len(agents)))
    if len(fleet):
        pos = np.array([tuple(c) for c, _ in fleet], np.int64).reshape(-1, 2)
        goals = np.array([tuple(g) for _, g in fleet], np.int64).reshape(-1, 2)
        r = fov // 2
        seen = (np.abs(pos[:, None, 0] - pos[None, :, 0]) <= r) & (np.abs(pos[:, None, 1] - pos[None, :, 1]) <= r)
        np.fill_diagonal(seen, False)
        pairs = list(zip(map(tuple, pos.tolist()), map(tuple, goals.tolist())))
        same, rest = [], []
        for k, ((p, g, near), i) in enumerate(zip(agents, rows)):
            ok = i is not None and pairs[i] == (tuple(p), tuple(g))
            if ok:
                try:
                    heard = set(near)  # ((row, col), (goal_row, goal_col)) tuples
                except TypeError:  # (arrays)
                    heard = {(tuple(c), tuple(q)) for c, q in near}
                ok = {pairs[m] for m in np.flatnonzero(seen[i]).tolist()} == heard
            (same if ok else rest).append(k)
        if same:
            obs, vec = observe(grid[None], pos[None], goals[None], fov, cap)
            obs.flags.writeable = vec.flags.writeable = False
            for k in same:
                out[k] = (obs[0, rows[k]], vec[0, rows[k]])
    groups: dict[int, list[int]] = {}
    for k in rest:
        groups.setdefault(-(-len(agents[k][2]) // PAD) * PAD, []).append(k)
    for n, ks in groups.items():
        cells, goals = [], []
        for k in ks:
            pos, goal, near = agents[k]
            pad = near[:1] * (n - len(near))
            cells.append(pos)
            goals.append(goal)
            for c, g in [*near, *pad]:
                cells.append(c)
                goals.append(g)
        shape = (len(ks), n + 1, 2)
        cells = np.fromiter(chain.from_iterable(cells), np.int64, 2 * len(cells)).reshape(shape)
        goals = np.fromiter(chain.from_iterable(goals), np.int64, 2 * len(goals)).reshape(shape)
        obs, vec = observe(np.broadcast_to(grid, (len(ks),) + grid.shape), cells, goals, fov, cap)
        obs, vec = obs[:, 0], vec[:, 0]
        obs.flags.writeable = vec.flags.writeable = False
        for b, k in enumerate(ks):
            out[k] = (obs[b], vec[b])
    return out


def heuristic_channels(in_channels: int) -> int:
    """How many heuristic channels a model with `in_channels` inputs takes (0, 4 or 5)."""
    if in_channels not in CHANNEL_COUNTS:
        raise ValueError(f"observation channels must be one of {CHANNEL_COUNTS}, got {in_channels}")
    return in_channels - N_CHANNELS


def heuristic_maps(grid, dist, fov: int = 11, channels: int = 4, cap: float = GOAL_DIST_CAP) -> np.ndarray:
    """grid (H,W) bool, dist (N,H,W) BFS distances to each agent's goal (-1 unreachable, as
    sim.distance.distance_maps) -> (N, channels, H+2r, W+2r) float32, r = fov // 2: the heuristic
    channels of the whole map (module docstring), padded by r (0 outside for the per-move channels,
    1 for the distance) so that `crop_heuristic` is a plain slice."""
    if channels not in (4, 5):
        raise ValueError(f"heuristic channels must be 4 or 5, got {channels}")
    grid = np.asarray(grid, dtype=bool)
    dist = np.asarray(dist, dtype=np.int64).reshape((-1,) + grid.shape)
    n, (h, w), r = len(dist), grid.shape, fov // 2
    # distances padded by one cell of "no path" so that every neighbour lookup is a slice
    d = np.full((n, h + 2, w + 2), -1, dtype=np.int64)
    d[:, 1:-1, 1:-1] = dist
    here = d[:, 1:-1, 1:-1]
    out = np.zeros((n, channels, h + 2 * r, w + 2 * r), dtype=np.float32)
    for k, (dr, dc) in enumerate(((0, 1), (1, 0), (0, -1), (-1, 0))):  # actions 1..4 (sim.actions)
        there = d[:, 1 + dr:1 + dr + h, 1 + dc:1 + dc + w]
        out[:, k, r:r + h, r:r + w] = (here > 0) & (there >= 0) & (there == here - 1)
    if channels == 5:
        out[:, 4] = 1.0
        out[:, 4, r:r + h, r:r + w] = np.where(here >= 0, np.minimum(here, cap) / cap, 1.0)
    return out


def crop_heuristic(padded: np.ndarray, pos: np.ndarray, fov: int = 11) -> np.ndarray:
    """padded (..., N, C, H+2r, W+2r) from heuristic_maps, pos (..., N, 2) -> (..., N, C, fov, fov):
    the window of each agent's own maps centred on it. The leading dims of `padded` may be fewer
    than those of pos (e.g. one episode's maps and pos (T, N, 2)): they are broadcast."""
    pos = np.asarray(pos, dtype=np.int64)
    maps = padded.shape[:-3]
    k = np.arange(int(np.prod(maps))).reshape(maps)
    k = np.broadcast_to(k, pos.shape[:-1]).ravel()
    flat = padded.reshape((-1,) + padded.shape[-3:])
    p = pos.reshape(-1, 2)
    win = sliding_window_view(flat, (fov, fov), axis=(2, 3))  # (K, C, H, W, fov, fov), a view
    out = win[k, :, p[:, 0], p[:, 1]]  # (len(p), C, fov, fov)
    return out.reshape(pos.shape[:-1] + padded.shape[-3:-2] + (fov, fov))


def with_heuristic(obs: np.ndarray, padded: np.ndarray | None, pos: np.ndarray, fov: int = 11) -> np.ndarray:
    """obs (..., 4, f, f) -> (..., 4 + C, f, f): the heuristic channels of `padded` (heuristic_maps
    of each agent, as crop_heuristic takes them) appended; obs itself if padded is None."""
    if padded is None:
        return obs
    return np.concatenate([obs, crop_heuristic(padded, pos, fov)], axis=-3)
