"""Check a joint solution (one path per agent) against an instance: the oracle for every planner.

Paths come as the `pico plan` / `pico replay` JSON: `paths`, one list per agent in scen order,
of [x, y] cells (x = column) from t = 0 to the end. Shorter paths are padded by waiting on their
last cell. Each violation raises its own PathError naming the agent and the time.
"""
from __future__ import annotations

import numpy as np

from .instance import Instance


class PathError(ValueError):
    def __init__(self, msg: str, agent: int | None = None, time: int | None = None):
        super().__init__(msg)
        self.agent, self.time = agent, time


class BadFormat(PathError): ...
class WrongStart(PathError): ...
class WrongGoal(PathError): ...
class NonAdjacentMove(PathError): ...
class ObstacleMove(PathError): ...
class VertexConflict(PathError): ...
class SwapConflict(PathError): ...


def paths_from_xy(paths) -> list[np.ndarray]:
    """[[[x, y], ...], ...] -> list of (T_i, 2) int64 (row, col) arrays."""
    if not isinstance(paths, (list, tuple)):
        raise BadFormat("`paths` must be a list with one path per agent")
    out = []
    for i, p in enumerate(paths):
        try:
            a = np.asarray(p, dtype=np.int64)
        except (TypeError, ValueError) as e:
            raise BadFormat(f"agent {i}: path is not a list of [x, y] integer pairs ({e})", i) from e
        if a.ndim != 2 or a.shape[1] != 2 or len(a) == 0:
            raise BadFormat(f"agent {i}: path must be a non-empty list of [x, y] pairs", i)
        out.append(a[:, ::-1].copy())
    return out


def paths_to_xy(joint: np.ndarray) -> list[list[list[int]]]:
    """(N, T+1, 2) (row, col) -> the JSON form [[[x, y], ...], ...]."""
    return [[[int(c), int(r)] for r, c in p] for p in np.asarray(joint)]


def pad_paths(paths: list[np.ndarray]) -> np.ndarray:
    t = max(len(p) for p in paths)
    return np.stack([np.concatenate([p, np.repeat(p[-1:], t - len(p), 0)]) for p in paths])


def validate_paths(instance: Instance, paths) -> np.ndarray:
    """Raise the first PathError found; return the padded joint paths (N, T+1, 2) (row, col).

    `paths` is either the JSON form (list of [x, y] lists) or a (N, T+1, 2) (row, col) array.
    """
    if isinstance(paths, np.ndarray):
        plist = [np.asarray(p, dtype=np.int64) for p in paths]
    else:
        plist = paths_from_xy(paths)
    n = instance.n_agents
    if len(plist) != n:
        raise BadFormat(f"{len(plist)} paths for {n} agents")
    h, w = instance.shape
    for i, p in enumerate(plist):
        if not np.array_equal(p[0], instance.starts[i]):
            raise WrongStart(f"agent {i} starts at {_xy(p[0])}, not at its start {_xy(instance.starts[i])}", i, 0)
        if not np.array_equal(p[-1], instance.goals[i]):
            raise WrongGoal(f"agent {i} ends at {_xy(p[-1])}, not at its goal {_xy(instance.goals[i])}", i, len(p) - 1)
        off = (p[:, 0] < 0) | (p[:, 0] >= h) | (p[:, 1] < 0) | (p[:, 1] >= w)
        if off.any():
            t = int(np.argmax(off))
            raise ObstacleMove(f"agent {i} leaves the map at t={t}: {_xy(p[t])}", i, t)
        blocked = instance.grid[p[:, 0], p[:, 1]]
        if blocked.any():
            t = int(np.argmax(blocked))
            raise ObstacleMove(f"agent {i} is on an obstacle at t={t}: {_xy(p[t])}", i, t)
        jump = np.abs(np.diff(p, axis=0)).sum(1) > 1
        if jump.any():
            t = int(np.argmax(jump)) + 1
            raise NonAdjacentMove(f"agent {i} jumps from {_xy(p[t - 1])} to {_xy(p[t])} at t={t}", i, t)
    joint = pad_paths(plist)
    for t in range(joint.shape[1]):
        cells = joint[:, t, 0] * w + joint[:, t, 1]
        uniq, counts = np.unique(cells, return_counts=True)
        if (counts > 1).any():
            c = uniq[counts > 1][0]
            a, b = np.nonzero(cells == c)[0][:2]
            raise VertexConflict(f"agents {a} and {b} both at {_xy(joint[a, t])} at t={t}", int(a), t)
        if t:
            prev = joint[:, t - 1, 0] * w + joint[:, t - 1, 1]
            where = {int(c): k for k, c in enumerate(prev)}
            for a in range(n):
                b = where.get(int(cells[a]))
                if b is not None and b != a and cells[b] == prev[a]:
                    raise SwapConflict(f"agents {a} and {b} swap {_xy(joint[a, t - 1])} <-> {_xy(joint[b, t - 1])} at t={t}", a, t)
    return joint


def plan_costs(instance: Instance, joint: np.ndarray) -> dict:
    """Makespan and sum of costs of valid joint paths (waiting on one's own goal at the end is free)."""
    off = (joint != instance.goals[:, None, :]).any(-1)  # (N, T+1)
    t = joint.shape[1]
    last_off = np.where(off.any(1), t - 1 - np.argmax(off[:, ::-1], axis=1), -1)
    costs = last_off + 1
    return {"makespan": int(costs.max(initial=0)), "sum_of_costs": int(costs.sum()),
            "moves": int((np.abs(np.diff(joint, axis=1)).sum(-1) > 0).sum())}


def _xy(cell) -> str:
    return f"(x={int(cell[1])}, y={int(cell[0])})"
