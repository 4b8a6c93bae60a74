"""What-if runs of `pico eval` in which a jam is planned by LaCAM inside one agent's window: what a
cluster head could do if it planned for the agents around it and broadcast the plan (docs/ablation.md,
"Jams planned inside a window"). The agents cannot do this today (no plan message exists, and
without --local the choice of windows sees the whole episode); the runs measure what it would be
worth.

    .venv/bin/python docs/jam_plans_whatif.py [--after S] [--radius R] [--limit L] [--near D] [--local] \
        [--horizon H] [--open] [--anytime] [--forget] -- PICO_EVAL_ARGS...
    .venv/bin/python docs/jam_plans_whatif.py --radius 5 -- --planner pico --suite DIR/64agents_density0.2

After each tick's own decision (any preset or ablation), per episode and in id order: an agent off
its goal that has not moved for S ticks and is in no plan opens a window, the cells within Chebyshev
distance R of it, if the window is disjoint from the open ones and holds no agent of theirs. Every
agent inside joins. Goals: an agent's own if it lies inside and is reachable within the window, else
the reachable window cell nearest its goal (BFS on the whole map, ties by distance within the
window), all distinct. LaCAM (sim.lacam, time limit L, no rotations) plans the window with every
cell outside it an obstacle. The participants follow the plan one step a tick; the others' moves
into a window cell become stays, and the claim round (sim.coordinate.resolve, chains of any length,
participants first) settles the tick. A plan whose move is stopped, or whose agents are not where it
says, is dropped; its agents decide for themselves again. The counts (windows tried, planned, with
their agents and steps, unsolved by LaCAM's status, finished, dropped) are printed at the end.

--forget: an agent with no other agent in its view takes its BFS distance map again, dropping
what learn_distance raised during the jam (not with highways, whose maps are not plain BFS).
--anytime: LaCAM* refines each window's plan until the time limit (every call takes the whole
limit; the plans came out barely shorter).
--open: the others may enter a window, ranked below its participants in the claim round (a plan
whose move they stop is dropped).
--horizon H: a plan is followed for at most H steps, then its window is free again.
--near D: only agents whose goal lies within D cells open windows (the jams of the last steps).
--local: the choice of openers that agents could make themselves: an agent opens no window while
a lower-id candidate, or the opener of a running window, is within 2R (so that it decides from
what it hears within 2R, and windows opened at once never overlap).

LaCAM's time limit is wall-clock, so a run under load can time out on a window that it solves
quietly (1-3 % of the windows tried on the 20x20 suites, 4-75 % in the warehouse runs), so the
figures can vary from run to run.
"""
from __future__ import annotations

import argparse
import collections
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from models.policy import PicoPolicy  # noqa: E402
from pico_ros.cli import main as pico  # noqa: E402
from sim import coordinate  # noqa: E402
from sim.actions import DELTAS, action_between  # noqa: E402
from sim.distance import distance_maps  # noqa: E402
from sim.instance import Instance  # noqa: E402
from sim.lacam import make_planner  # noqa: E402

COUNTS: collections.Counter = collections.Counter()
OPT = argparse.Namespace(after=8, radius=5, limit=0.05, near=0, local=False, horizon=0, open=False, anytime=False,
                        forget=False)


def window_goals(usable, win, pos, goals, agents, to_goal) -> list | None:
    """Each participant's goal in the window (see the module docstring), distinct; None if some
    agent has no cell left."""
    want, used = [], set()
    for a in agents.tolist():
        d = distance_maps(~usable, pos[a:a + 1])[0]  # BFS from the agent over the window's free cells
        g = tuple(goals[a])
        if win[g] and d[g] >= 0 and g not in used:
            pick = g
        else:
            cells = np.argwhere((d >= 0) & (to_goal[a] >= 0))
            order = np.lexsort((d[cells[:, 0], cells[:, 1]], to_goal[a][cells[:, 0], cells[:, 1]]))
            pick = next((tuple(cells[j]) for j in order.tolist() if tuple(cells[j]) not in used), None)
            if pick is None:
                return None
        want.append(pick)
        used.add(pick)
    return want


def candidates(policy, e: int, pos, goals, busy: set) -> list[int]:
    """Episode e's agents that may open a window: off the goal, still for OPT.after ticks, in no
    plan (not in `busy`), and (OPT.near) with the goal within OPT.near cells (Chebyshev)."""
    off = ~(pos == goals).all(-1)
    near = np.abs(goals - pos).max(-1) <= OPT.near if OPT.near else True
    return [i for i in np.flatnonzero(off & near & (policy.jam_still[e] >= OPT.after)).tolist() if i not in busy]


def suppressed(policy, e: int, i: int, pos, cand) -> bool:
    """OPT.local: what agent i can decide from what it hears within 2R: a lower-id candidate or a
    running window's opener that near would make the windows overlap."""
    close = lambda c: np.abs(np.asarray(c) - pos[i]).max() <= 2 * OPT.radius
    return any(close(pos[j]) for j in cand if j < i) or any(close(pl["centre"]) for pl in policy.jam_plans[e])


def open_window(policy, e: int, grid, pos, goals, taken) -> None:
    """Episode e: the candidates open windows, by id."""
    h, w = grid.shape
    busy = {a for pl in policy.jam_plans[e] for a in pl["agents"].tolist()}
    cand = candidates(policy, e, pos, goals, busy)
    for i in cand:
        if OPT.local and suppressed(policy, e, i, pos, cand):
            continue
        (r0, c0), rad = pos[i], OPT.radius
        win = np.zeros((h, w), bool)
        win[max(0, r0 - rad):r0 + rad + 1, max(0, c0 - rad):c0 + rad + 1] = True
        agents = np.flatnonzero(win[pos[:, 0], pos[:, 1]])
        if (win & taken).any() or busy.intersection(agents.tolist()):
            continue
        COUNTS["tried"] += 1
        usable = win & ~grid
        want = window_goals(usable, win, pos, goals, agents, policy.jam_to_goal[e])
        if want is None:
            COUNTS["no_goals"] += 1
            continue
        # no rotations under either rules: the claim round settles follows, not cycles
        planner = make_planner({"rules": policy.cfg.rules, "time_limit": OPT.limit, "conflicts": "no_rotation",
                                "anytime": OPT.anytime})
        res = planner.plan(Instance(~usable, pos[agents], np.array(want, dtype=np.int64)))
        if not res.solved or res.paths.shape[1] <= 1:
            COUNTS[f"unsolved_{res.status}" if not res.solved else "nothing_to_do"] += 1
            continue
        COUNTS["planned"] += 1
        COUNTS["planned_agents"] += len(agents)
        COUNTS["planned_steps"] += res.paths.shape[1] - 1
        policy.jam_plans[e].append({"agents": agents, "cells": win, "paths": res.paths, "k": 0,
                                    "centre": pos[i].copy()})
        taken |= win
        busy.update(agents.tolist())


def plan_moves(policy, e: int, grid, pos, own, priority) -> np.ndarray:
    """Episode e's actions with its plans followed, settled by the claim round."""
    act, prec = own.copy(), priority.astype(np.float64).copy()
    part, inwin = np.zeros(len(act), bool), np.zeros(grid.shape, bool)
    for pl in policy.jam_plans[e]:
        k = pl["k"]
        for j, a in enumerate(pl["agents"].tolist()):
            act[a] = action_between(pl["paths"][j, k], pl["paths"][j, k + 1])
        part[pl["agents"]] = True
        prec[pl["agents"]] += 1e9
        inwin |= pl["cells"]
    tgt = np.clip(pos + DELTAS[act], 0, np.array(grid.shape) - 1)
    if not OPT.open:
        act = np.where(~part & inwin[tgt[:, 0], tgt[:, 1]], 0, act)
    settled = coordinate.resolve(grid[None], pos[None], act[None], prec[None], depth=None, rules=policy.cfg.rules)[0]
    stopped = part & (settled != act)
    kept = []
    for pl in policy.jam_plans[e]:
        if stopped[pl["agents"]].any():
            COUNTS["dropped_stopped"] += 1
            settled[pl["agents"]] = 0
        else:
            pl["k"] += 1
            kept.append(pl)
    policy.jam_plans[e] = kept
    # the dropped plans' agents stay now, which may stop a chain behind them: settle once more
    return coordinate.resolve(grid[None], pos[None], settled[None], prec[None], depth=None, rules=policy.cfg.rules)[0]


_reset, _step = PicoPolicy.reset, PicoPolicy.step


def reset(self, env, rng):
    _reset(self, env, rng)
    self.jam_still = np.zeros((env.batch, env.n_agents), np.int64)  # ticks off goal without moving
    self.jam_prev = np.array(env.pos, np.int64)
    self.jam_plans = [[] for _ in range(env.batch)]  # per episode: {agents, cells, paths, k, centre}
    self.jam_goals = np.array(env.goals, np.int64)
    self.jam_to_goal = [distance_maps(g, gl) for g, gl in zip(env.grid, env.goals)]


def forget(self, pos, goals, rows) -> None:
    """--forget: an agent with no other agent in its view (Chebyshev 5) drops what learn_distance
    raised and takes its BFS map again (the one jam_to_goal holds for its goal; not with highways,
    whose maps are not plain BFS)."""
    if self.dist is None or self.costs is not None:
        return
    for k, e in enumerate(range(len(pos)) if rows is None else np.asarray(rows).tolist()):
        near = np.abs(pos[k][:, None, :] - pos[k][None, :, :]).max(-1)
        np.fill_diagonal(near, np.iinfo(near.dtype).max)
        alone = (near.min(-1) > 5) & (goals[k] == self.jam_goals[e]).all(-1)
        for a in np.flatnonzero(alone).tolist():
            if (self.dist[e, a] != self.jam_to_goal[e][a]).any():
                COUNTS["forgot"] += 1
                self.dist[e, a] = self.jam_to_goal[e][a]


def step(self, obs, goal_vec, pos, goals, rows=None, busy=None):
    if OPT.forget:
        forget(self, pos, goals, rows)
    own = _step(self, obs, goal_vec, pos, goals, rows=rows, busy=busy)
    out = own.copy()
    for k, e in enumerate(range(len(pos)) if rows is None else np.asarray(rows).tolist()):
        p, g, grid = pos[k], goals[k], self.grid[e]
        moved = (p != self.jam_prev[e]).any(-1)
        self.jam_still[e] = np.where(moved | (p == g).all(-1), 0, self.jam_still[e] + 1)
        self.jam_prev[e] = p
        if (g != self.jam_goals[e]).any():  # lifelong runs: new goals
            self.jam_goals[e] = g
            self.jam_to_goal[e] = distance_maps(grid, g)
        kept = []
        for pl in self.jam_plans[e]:
            done = pl["k"] >= min(pl["paths"].shape[1] - 1, OPT.horizon or np.inf)
            if done or (pl["paths"][:, pl["k"]] != p[pl["agents"]]).any():
                COUNTS["finished" if done else "dropped_astray"] += 1
            else:
                kept.append(pl)
        self.jam_plans[e] = kept
        taken = np.zeros(grid.shape, bool)
        for pl in kept:
            taken |= pl["cells"]
        open_window(self, e, grid, p, g, taken)
        if self.jam_plans[e]:
            out[k] = plan_moves(self, e, grid, p, own[k], self.last["priority"][k])
    return out


def main(argv: list[str]) -> int:
    if "--" not in argv:
        raise SystemExit("usage: jam_plans_whatif.py [--after S] [--radius R] [--limit L] [--near D] [--local] "
                         "[--horizon H] [--open] [--anytime] [--forget] -- PICO_EVAL_ARGS...")
    i = argv.index("--")
    p = argparse.ArgumentParser()
    p.add_argument("--after", type=int, default=8, help="ticks without moving that open a window [8]")
    p.add_argument("--radius", type=int, default=5, help="window: Chebyshev radius (5: the 11x11 view) [5]")
    p.add_argument("--limit", type=float, default=0.05, help="LaCAM's time limit per window, s [0.05]")
    p.add_argument("--near", type=int, default=0, help="only agents whose goal is within this many cells open "
                                                       "windows (0: any) [0]")
    p.add_argument("--horizon", type=int, default=0, help="follow at most H steps of a plan, then free the "
                                                           "window (0: the whole plan) [0]")
    p.add_argument("--forget", action="store_true", help="an agent alone in its view takes its BFS distance "
                                                         "map again (one-shot runs)")
    p.add_argument("--anytime", action="store_true", help="LaCAM* refines each plan until the time limit")
    p.add_argument("--open", action="store_true", help="outsiders may enter a window (ranked below its "
                                                       "participants; a plan they stop is dropped)")
    p.add_argument("--local", action="store_true", help="an agent opens no window while a lower-id candidate or "
                                                        "a running window's opener is within 2R")
    p.parse_args(argv[:i], namespace=OPT)
    PicoPolicy.reset, PicoPolicy.step = reset, step
    print(f"what-if: jams planned by LaCAM in windows of radius {OPT.radius} after {OPT.after} ticks stuck",
          file=sys.stderr)
    sys.argv = ["pico", "eval", *argv[i + 1:]]
    rc = pico()
    print("jam plans:", dict(sorted(COUNTS.items())), file=sys.stderr)
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
