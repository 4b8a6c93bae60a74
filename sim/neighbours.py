"""Which agents stand near which: pairs within a Chebyshev radius, found through a cell lookup
(agents sorted by cell, each agent's (2r+1)^2 window cells searched), so the cost grows with
N x window instead of N x N. CBRP (models.cbrp) and local coordination (sim.coordinate) use it
to stay fast at hundreds of agents; their results equal the dense all-pairs forms."""
from __future__ import annotations

import numpy as np


def pairs_within(pos: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """pos (B, N, 2) int -> (gi, gj): flat agent indices b * N + i and b * N + j of every pair of
    agents of the same episode with max(|dr|, |dc|) <= radius, each agent paired with itself too,
    sorted by gi (then by window offset). Agents may share a cell."""
    pos = np.asarray(pos, dtype=np.int64)
    b, n = pos.shape[:2]
    if b * n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    p = pos.reshape(-1, 2) - pos.reshape(-1, 2).min(0) + radius  # (every window inside the box)
    h, w = int(p[:, 0].max()) + radius + 1, int(p[:, 1].max()) + radius + 1
    key = np.repeat(np.arange(b, dtype=np.int64), n) * (h * w) + p[:, 0] * w + p[:, 1]
    order = np.argsort(key, kind="stable")
    skey = key[order]
    d = np.arange(-radius, radius + 1, dtype=np.int64)
    offsets = (d[:, None] * w + d[None, :]).ravel()
    q = (key[:, None] + offsets[None, :]).ravel()  # (B*N * window,) cells, grouped by agent
    lo = np.searchsorted(skey, q, "left")
    cnt = np.searchsorted(skey, q, "right") - lo
    total = int(cnt.sum())
    gi = np.repeat(np.repeat(np.arange(b * n, dtype=np.int64), len(offsets)), cnt)
    first = np.repeat(lo - (np.cumsum(cnt) - cnt), cnt)
    gj = order[first + np.arange(total, dtype=np.int64)]
    return gi, gj


def occupant_lookup(pos: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """pos (B, N, 2), cells (B, K, 2) -> (B, K) the index of the agent standing on each cell of
    its episode (-1: none or outside the box of the agents); positions must be distinct."""
    pos = np.asarray(pos, dtype=np.int64)
    cells = np.asarray(cells, dtype=np.int64)
    b, n = pos.shape[:2]
    if n == 0:
        return np.full(cells.shape[:2], -1, dtype=np.int64)
    lo, hi = pos.reshape(-1, 2).min(0), pos.reshape(-1, 2).max(0)
    h, w = (hi - lo + 1).tolist()
    occ = np.full((b, h * w), -1, dtype=np.int64)
    rel = pos - lo
    occ[np.arange(b)[:, None], rel[..., 0] * w + rel[..., 1]] = np.arange(n)
    c = cells - lo
    inside = (c[..., 0] >= 0) & (c[..., 0] < h) & (c[..., 1] >= 0) & (c[..., 1] < w)
    flat = np.where(inside, c[..., 0] * w + c[..., 1], 0)
    return np.where(inside, occ[np.arange(b)[:, None], flat], -1)
