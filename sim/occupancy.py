"""Physical safety of an executed trajectory: cell occupancy intervals and conflict counts.

The world (sim.env, sim.delays) moves agents at integer ticks: between ticks t and t + 1 an agent
stands on its cell or drives along one edge. An AGV driving from A to B overlaps both cells, so an
agent *holds* a cell from the start of the move into it to the end of the move out of it:

    occupancy: per agent, [x, y, t_from, t_to] for each cell it held, in order (MovingAI x = column,
    y = row; times in ticks of the episode: a move started at tick t ends at t + 1; the first cell
    is held from 0, the last one to the episode's end).

Two agents' intervals on one cell must not overlap (sharing an end point is fine: one left as the
other started to enter). Every overlap is one of three kinds, counted per episode:

  VC  vertex conflicts: two agents standing on one cell at one tick (counted per tick and pair);
  SW  swaps: two agents driving along one edge in opposite directions in one tick (per pair);
  NM  near-misses: an agent started entering a cell in the very tick another agent was leaving it
      (zero headway: allowed by the lock-step `pico` rules, where a follower goes behind a lower id
      that moves; a collision had the leaver been late), counted per pair, swaps left out.

`overlaps` is an independent check of the intervals alone (tests use it on the evaluator's output);
it finds an overlap exactly where VC + SW + NM > 0.
"""
from __future__ import annotations

import bisect

import numpy as np


def _flat(traj: np.ndarray) -> np.ndarray:
    traj = np.asarray(traj, dtype=np.int64)
    if traj.ndim != 3 or traj.shape[2] != 2 or len(traj) < 1:
        raise ValueError(f"trajectory must be (T+1, N, 2) cells, got shape {traj.shape}")
    return traj[..., 0] * (int(traj[..., 1].max()) + 1) + traj[..., 1]


def _pairs(keys: np.ndarray) -> int:
    """Pairs of equal values in a 1-D array."""
    if keys.size == 0:
        return 0
    _, c = np.unique(keys, return_counts=True)
    return int((c * (c - 1) // 2).sum())


def conflicts(traj) -> dict:
    """traj (T+1, N, 2): each agent's (row, col) at ticks 0..T -> {"VC", "SW", "NM"} counts."""
    cell = _flat(traj)
    t1, n = cell.shape
    k = int(cell.max()) + 1
    ticks = np.arange(t1)[:, None]
    vc = _pairs((ticks * k + cell).ravel())
    if t1 < 2:
        return {"VC": vc, "SW": 0, "NM": 0}
    a, b = cell[:-1], cell[1:]
    moving = a != b
    tt = np.broadcast_to(ticks[:-1], a.shape)[moving]
    src, dst = a[moving], b[moving]
    # Swaps: a driver u -> v and one v -> u in the same tick.
    fwd = (tt * k + src) * k + dst
    rev = (tt * k + dst) * k + src
    u, cnt = np.unique(fwd, return_counts=True)
    idx = np.searchsorted(u, rev)
    hit = (idx < len(u)) & (u[np.minimum(idx, len(u) - 1)] == rev)
    sw = int(np.where(hit, cnt[np.minimum(idx, len(u) - 1)], 0).sum()) // 2
    # Handovers: the cell one agent leaves is the cell another enters, in one tick.
    left, lcnt = np.unique(tt * k + src, return_counts=True)
    entered = tt * k + dst
    j = np.searchsorted(left, entered)
    ok = (j < len(left)) & (left[np.minimum(j, len(left) - 1)] == entered)
    handovers = int(np.where(ok, lcnt[np.minimum(j, len(left) - 1)], 0).sum())
    return {"VC": vc, "SW": sw, "NM": handovers - 2 * sw}


def intervals(traj) -> list[list[list[int]]]:
    """traj (T+1, N, 2) -> per agent the [x, y, t_from, t_to] of each cell it held (see above)."""
    traj = np.asarray(traj, dtype=np.int64)
    t_end = len(traj) - 1
    out = []
    for i in range(traj.shape[1]):
        cells = traj[:, i]
        moves = np.flatnonzero((cells[1:] != cells[:-1]).any(-1))  # a move during [t, t + 1]
        starts = np.concatenate([[0], moves])  # the tick each cell's interval begins
        ends = np.concatenate([moves + 1, [t_end]])
        at = np.concatenate([[0], moves + 1])  # a tick at which the agent stands there
        out.append([[int(cells[s, 1]), int(cells[s, 0]), int(f), int(e)]
                    for s, f, e in zip(at, starts, ends)])
    return out


def overlaps(occupancy) -> list[tuple]:
    """The validator: occupancy as `intervals` gives it (any source, times int or float) -> every
    pair of intervals of two different agents on one cell that overlap for a positive time, as
    (x, y, agent_a, agent_b, t_from, t_to) of the overlap; [] when the occupancy is safe."""
    by_cell: dict[tuple, list] = {}
    for agent, held in enumerate(occupancy):
        for x, y, t0, t1 in held:
            if not t0 <= t1:
                raise ValueError(f"agent {agent}: interval [{t0}, {t1}] on ({x}, {y}) ends before it starts")
            by_cell.setdefault((x, y), []).append((t0, t1, agent))
    found = []
    for (x, y), ivs in sorted(by_cell.items()):
        ivs.sort()
        for k, (a0, a1, a) in enumerate(ivs):
            for b0, b1, b in ivs[k + 1:]:
                if b0 >= a1:
                    break
                if b != a and min(a1, b1) > b0:
                    found.append((x, y, a, b, b0, min(a1, b1)))
    return found


def interval_conflicts(occupancy, eps: float = 1e-9) -> dict:
    """VC / SW / NM from occupancy intervals alone (any source, times int or float; what the
    asynchronous world, sim.async_exec, reports). An agent's consecutive intervals are its moves:
    from its k-th cell to its (k+1)-th during [start of the (k+1)-th, end of the k-th].

      SW  pairs of moves along one edge in opposite directions that overlap in time;
      VC  the other overlaps (`overlaps`; each swap also overlaps on both of its cells);
      NM  an agent started entering a cell within `eps` of the time another finished leaving it
          (zero headway, as in `conflicts`)."""
    found = overlaps(occupancy)
    edges: dict[tuple, list] = {}
    for agent, held in enumerate(occupancy):
        for (x0, y0, _, e), (x1, y1, s, _) in zip(held, held[1:]):
            edges.setdefault(((x0, y0), (x1, y1)), []).append((s, e, agent))
    sw = 0
    for (u, v), moves in edges.items():
        if u < v:
            for s1, e1, a in moves:
                for s2, e2, b in edges.get((v, u), ()):
                    if a != b and min(e1, e2) > max(s1, s2):
                        sw += 1
    by_cell: dict[tuple, list] = {}
    for agent, held in enumerate(occupancy):
        for x, y, t0, t1 in held:
            by_cell.setdefault((x, y), []).append((t0, t1, agent))
    nm = 0
    for ivs in by_cell.values():
        ivs.sort()
        starts = [b0 for b0, _, _ in ivs]
        for a0, a1, a in ivs:
            lo, hi = bisect.bisect_left(starts, a1 - eps), bisect.bisect_right(starts, a1 + eps)
            nm += sum(1 for b0, b1, b in ivs[lo:hi] if b != a and b1 > b0 and a1 > a0)
    return {"VC": max(len(found) - 2 * sw, 0), "SW": sw, "NM": nm}
