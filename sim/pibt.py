"""A collision shield for learned policies: PIBT over each agent's ranked moves (CS-PIBT).

The greedy PICO policy fails in two ways (docs/training.md): agents bump into each other (the
paper's CA) and agents stop short of their goals for good, each waiting for another to move. A
shield keeps the policy's preferences but chooses the joint action with Priority Inheritance with
Backtracking (Okumura et al. 2019), as Veerapaneni et al. (ICAPS 2024, "Improving learnt local
MAPF policies with heuristic search") do for learned policies:

- Agents decide in priority order. Each takes its best-scoring move whose cell is free for the
  next step; if that cell holds an agent that has not decided yet, the holder inherits the
  priority and must move out of the way (recursively); if it cannot, the asker takes its next
  choice (backtracking). An agent that finds nothing stays.
- Priority: PIBT's age (ticks since the agent last stood on its goal), so an agent that has been
  away longest leads and every agent eventually gets through; ties go to the learned priority, then
  to the lower id.
- Scores: the policy's logits minus `beta` times the BFS distance to the goal of the cell each
  move leads to (the cost-to-go bias of the ICAPS paper: the policy sees only its 11x11 window,
  the distance knows the map). `beta = 0` uses the policy alone.

Made for the `pico` step rules (sim/rules.py: agents move one at a time in id order, a move into
a cell still occupied fails). An agent may take a cell that another agent leaves in the same step
only if that agent has the lower id (it moves first). Asking a higher-id agent to leave is still
allowed, but the asker then waits this step and the cell is kept empty. Hence every move of the
shielded joint action goes through under `pico`: no agent collisions, no swaps, no rotations
(a rotation would need every agent to follow a lower id), and `test_pibt.py` checks it.
Under the `simultaneous` rules (all move at once) it is vanilla PIBT: an agent may take the cell
of any agent that leaves it in the same step, so files move as one and rotations of three or more
happen (swaps never); the rules come from the environment (`env.rules`).

Pure numpy / Python; the one implementation used by batched evaluation and the ROS sim node.
Cost: one BFS distance map per agent and episode (N x H x W int32: 64 agents on 20x20 is 100 KB,
1,000 agents on 200x200 160 MB), and per tick a Python pass over the agents (`pico bench model`
prints it: about 0.6 ms for 64 agents).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .actions import DELTAS
from .coordinate import follows_any
from .distance import distance_maps, next_cell_distance

KEPT_EMPTY = -1  # in `taken`: a cell left empty this step (its holder leaves, its asker waits)
_DR, _DC = DELTAS[:, 0].tolist(), DELTAS[:, 1].tolist()


@dataclass(frozen=True)
class ShieldConfig:
    # weight of the BFS distance against the policy's logits; 3 was best on the validation suite
    # (docs/training.md: 0.5 / 1 / 2 / 3 / 4 / 8 gave 912 / 1056 / 1180 / 1216 / 1204 / 1200)
    beta: float = 3.0
    max_depth: int = 512    # longest push chain (deeper asks fail, so the recursion stays bounded)

    def __post_init__(self):
        if not np.isfinite(self.beta) or self.beta < 0:
            raise ValueError(f"ShieldConfig.beta must be finite and >= 0, got {self.beta!r}")
        if int(self.max_depth) < 1:
            raise ValueError(f"ShieldConfig.max_depth must be >= 1, got {self.max_depth!r}")


def pibt_one(grid: np.ndarray, pos: np.ndarray, scores: np.ndarray, order: np.ndarray,
             max_depth: int = 512, follow_any: bool = False) -> np.ndarray:
    """One episode: grid (H,W) bool, pos (N,2), scores (N,5) (higher = preferred; -inf = never),
    order (N,) agent ids, highest priority first -> (N,) actions that `pico` runs collision-free
    (follow_any: that the `simultaneous` rules run collision-free, agents following any agent)."""
    cells, ranked = prepare(pos, scores)
    holder = {cell: a for a, cell in enumerate(cells)}
    act = pibt_core(np.asarray(grid, bool).tolist(), cells, ranked, holder, order, max_depth, follow_any)
    return np.asarray([act.get(a, 0) for a in range(len(cells))], dtype=np.int64)


def prepare(pos: np.ndarray, scores: np.ndarray) -> tuple[list, list]:
    """pos (N,2), scores (N,5) -> (the cells as tuples, each agent's allowed moves best first):
    what pibt_core takes, made once per tick."""
    cells = [tuple(p) for p in np.asarray(pos, dtype=np.int64).tolist()]
    s = np.asarray(scores, np.float64)
    ranked = np.argsort(-s, axis=1, kind="stable")
    allowed = np.take_along_axis(s, ranked, 1) > -np.inf  # -inf: never (staying stays the last resort)
    return cells, [[k for k, ok in zip(r, a) if ok] for r, a in zip(ranked.tolist(), allowed.tolist())]


def pibt_core(free_not: list, cells: list, ranked: list, holder: dict, order, max_depth: int = 512,
              follow_any: bool = False, until: int | None = None) -> dict:
    """PIBT itself. free_not: grid.tolist() (True = obstacle); cells[a], ranked[a] from `prepare`;
    holder: cell -> agent, the agents that take part (others are not there); order: those
    agents, highest priority first -> {agent: action} (agents not in it: 0). Agent numbers are
    the id order of the `pico` rules. until: stop once that agent's move is final (sim.push
    needs only its own)."""
    h, w = len(free_not), len(free_not[0])
    act: dict = {}
    taken: dict = {}  # cell -> the agent that will stand there next step (KEPT_EMPTY: nobody)

    def stay(a):
        act[a] = 0
        taken[cells[a]] = a

    def decide(a, asker, depth) -> bool:
        """a picks a cell; with `asker` set, a must leave its cell. False: a could not move."""
        here = cells[a]
        for k in ranked[a]:
            v = (here[0] + _DR[k], here[1] + _DC[k])
            if not (0 <= v[0] < h and 0 <= v[1] < w) or free_not[v[0]][v[1]] or v in taken:
                continue
            if k == 0:  # staying: only when nobody asked a to leave (then its cell is taken)
                stay(a)
                return True
            if asker is not None and v == cells[asker]:
                continue  # a swap
            b = holder.get(v)
            if b is None or b in act:  # free, or its holder already decided to leave
                if b is not None and b > a and not follow_any:
                    continue  # b moves after a in id order: v is still occupied when a moves
                taken[v], act[a] = a, k
                return True
            if depth >= max_depth:
                continue
            if b < a or follow_any:  # b moves first (or at once): a follows it into v
                taken[v], act[a] = a, k
                if decide(b, a, depth + 1):
                    return True
                taken[v] = b  # b stays in v after all
                del act[a]
            elif asker is None:  # b moves after a: b leaves v, a waits a step, v stays empty
                taken[v] = KEPT_EMPTY
                stay(a)
                if decide(b, a, depth + 1):
                    return True
                del taken[here]
                taken[v] = b
                del act[a]
        if asker is None:
            stay(a)
        else:
            act[a] = 0  # cannot leave: stays in the cell its asker wanted (taken[] set by it)
        return False

    for a in order:
        a = int(a)
        if a not in act:
            decide(a, None, 0)
        if until is not None and until in act:
            break
    return act


def priority_order(age: np.ndarray, learned: np.ndarray) -> np.ndarray:
    """(N,) ages and learned priorities -> agent ids, highest age first, then highest learned
    priority, then the lower id."""
    ids = np.arange(len(age))
    return np.lexsort((ids, -np.asarray(learned, np.float64), -np.asarray(age)))


class Shield:
    """The shield for a batch of episodes: `reset(grids, goals)` once per episode, then
    `actions(pos, logits, learned, stuck, rows)` per tick. It keeps the PIBT ages and the distance
    maps; stuck agents (PolicyConfig.unstick) rank staying last."""

    def __init__(self, cfg: ShieldConfig = ShieldConfig()):
        self.cfg = cfg

    def reset(self, grids: np.ndarray, goals: np.ndarray, rules: str = "pico") -> None:
        self.follow_any = follows_any(rules)
        self.grids = np.asarray(grids, dtype=bool)
        self.goals = np.array(goals, dtype=np.int64)  # (a copy: follow_goals compares with it)
        self.dist = [distance_maps(g, gl) for g, gl in zip(self.grids, self.goals)]
        self.age = np.zeros(self.goals.shape[:2], dtype=np.int64)

    def follow_goals(self, goals: np.ndarray) -> None:
        """Lifelong runs: agents whose goal changed get the new goal's distance map and start
        again at age 0 (lifelong PIBT: a new goal resets the priority)."""
        goals = np.asarray(goals, dtype=np.int64)
        changed = (goals != self.goals).any(-1)
        if not changed.any():
            return
        self.goals = goals.copy()
        for b in np.flatnonzero(changed.any(-1)):
            a = np.flatnonzero(changed[b])
            self.dist[b][a] = distance_maps(self.grids[b], goals[b, a])
        self.age[changed] = 0

    def scores(self, row: int, pos, logits, stuck=None) -> np.ndarray:
        s = np.asarray(logits, np.float64) - self.cfg.beta * next_cell_distance(self.dist[row], pos)
        if stuck is not None:
            s[np.asarray(stuck, bool), 0] = -np.inf
        return s

    def actions(self, pos, logits, learned, stuck=None, rows=None) -> np.ndarray:
        """pos (K,N,2), logits (K,N,5), learned priorities (K,N), stuck (K,N) or None, rows: the
        episodes these are (None: all) -> (K,N) actions. Ages count this tick's positions."""
        rows = np.arange(len(self.goals)) if rows is None else np.asarray(rows)
        pos = np.asarray(pos, dtype=np.int64)
        on_goal = (pos == self.goals[rows]).all(-1)
        self.age[rows] = np.where(on_goal, 0, self.age[rows] + 1)
        out = np.zeros(pos.shape[:2], dtype=np.int64)
        for j, e in enumerate(rows):
            s = self.scores(e, pos[j], logits[j], None if stuck is None else stuck[j])
            order = priority_order(self.age[e], learned[j])
            out[j] = pibt_one(self.grids[e], pos[j], s, order, self.cfg.max_depth, self.follow_any)
        return out


TIE_NOISE = 1e-3  # PibtPolicy's random tie-breaks: far below the distance term's steps (beta = 3)


class PibtPolicy:
    """`pico eval --planner pibt`: the shield with no learned policy, i.e. plain PIBT on BFS
    distances under the env's step rules, moves of equal distance in random order (from the
    eval's Generator), as vanilla PIBT shuffles its candidates: with fixed tie-breaks agents next
    to their goals livelock (64 agents, density 0, simultaneous rules: 60 % solved against 100 %).
    The baseline that says what the learned logits add to `--shield`."""

    def __init__(self, options: dict | None = None):
        self.shield = Shield(ShieldConfig())

    def reset(self, env, rng):
        self.shield.reset(env.grid, env.goals, env.rules)

    def act(self, env, rng):
        self.shield.follow_goals(env.goals)
        live = np.flatnonzero(~env.done)
        out = np.zeros((env.batch, env.n_agents), dtype=np.int64)
        if len(live):
            ties = TIE_NOISE * rng.random((len(live), env.n_agents, len(DELTAS)))  # distance decides
            out[live] = self.shield.actions(env.pos[live], ties, np.zeros(ties.shape[:2]), rows=live)
        return out
