"""Counterfactual priority labels in the fleet setting: `pico train fleet --method branch`.

Who should go first where two agents contend? Imitation (the expert's first step) and RL on the
episode's outcome gave no usable answer (docs/training.md): one episode of 64 agents makes ~13,000
decisions and its outcome says next to nothing about each. This method asks the question of one
decision at a time, by branching the fleet's own greedy rollout:

  - each instance runs K = 1 + 2M times in one BatchEnv through the fleet pipeline, greedily
    (PicoPolicy: CBRP, claims, unstick, yield, make-way), so the runs are identical up to tick t0;
  - at t0, M agents that may contend (off their goal, another agent within 2 cells) are picked;
    in run 2m+1 agent m's priority is raised above every other agent's, in run 2m+2 lowered below
    it, for that one tick; run 0 is left alone;
  - all runs go on greedily for `horizon` ticks; the team's remaining cost (every agent's BFS
    distance to its goal, summed) then tells what going first was worth: delta_m = cost(lowered) -
    cost(raised);
  - two branched agents of one instance whose deltas differ by at least `margin` make a ranking
    label (the one with the larger delta should rank higher), learnt by the priority head with a
    logistic loss on the difference of its outputs, from the features run 0 computed at t0.

Only the priority head trains (the claim order and CBRP's weights); the trunk, LSTM and move
heads stay as they are, so the features at t0 are exactly those the greedy policy has there.
Labels accumulate in a buffer (kept in the checkpoint) and every iteration trains on all of it,
so later rollouts, run by the updated head, add labels from the states it reaches (DAgger).
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from sim.distance import distance_maps
from sim.env import BatchEnv
from sim.settings import preset

from .policy import PicoPolicy, PolicyConfig, choose_actions


class BranchHook:
    """PicoPolicy's exploration hook for branching: greedy moves everywhere; at tick t0 it picks
    each instance's branched agents, raises / lowers their priority in their runs and keeps run
    0's features and priorities of that tick."""

    def __init__(self, env: BatchEnv, t0: int, k: int, m: int, rng: np.random.Generator):
        self.env, self.t0, self.k, self.m, self.rng = env, t0, k, m, rng
        g = env.batch // k
        self.agents = np.full((g, m), -1, dtype=np.int64)  # (G, M) branched agents, -1: none
        self.feats: torch.Tensor | None = None   # (G, N, hidden) run 0's features at t0
        self.prio: np.ndarray | None = None      # (G, N) run 0's priorities at t0
        self.same = False                        # every run of an instance was in one state at t0

    def priority(self, p: np.ndarray, rows=None) -> np.ndarray:
        if self.env.t != self.t0:
            return p
        rows = np.arange(self.env.batch) if rows is None else np.asarray(rows)
        if len(rows) != self.env.batch:
            return p  # an instance finished before t0: no branches this iteration
        pos = self.env.pos.reshape(-1, self.k, *self.env.pos.shape[1:])
        self.same = bool((pos == pos[:, :1]).all())
        self.prio = p.reshape(-1, self.k, p.shape[-1])[:, 0].copy()
        p = p.copy()
        lo, hi = p.min() - 1.0, p.max() + 1.0
        for g in range(len(self.agents)):
            self.agents[g] = self._pick(g)
            for j, a in enumerate(self.agents[g]):
                if a >= 0:
                    p[g * self.k + 2 * j + 1, a] = hi
                    p[g * self.k + 2 * j + 2, a] = lo
        return p

    def _pick(self, g: int) -> np.ndarray:
        """Up to M agents of instance g that may contend at t0: off the goal, another agent within 2."""
        pos, goals = self.env.pos[g * self.k], self.env.goals[g * self.k]
        gap = np.abs(pos[:, None] - pos[None]).sum(-1)
        np.fill_diagonal(gap, 99)
        cand = np.flatnonzero((pos != goals).any(-1) & (gap.min(1) <= 2))
        out = np.full(self.m, -1, dtype=np.int64)
        chosen = self.rng.permutation(cand)[: self.m]
        out[: len(chosen)] = chosen
        return out

    def actions(self, logits, scores, obs, mask, forced, feats, received, rows, n) -> np.ndarray:
        if self.env.t == self.t0 and self.prio is not None and self.feats is None:
            self.feats = feats.reshape(-1, self.k, n, feats.shape[-1])[:, 0].clone()
        return choose_actions(scores, obs, mask, forced)


def remaining_cost(env: BatchEnv, dist: np.ndarray) -> np.ndarray:
    """(B,) every agent's BFS distance to its goal from where it stands, summed. dist (B, N, H, W)."""
    b, n = env.pos.shape[:2]
    return dist[np.arange(b)[:, None], np.arange(n)[None], env.pos[..., 0], env.pos[..., 1]].sum(-1).astype(np.float64)


def deltas(cost: np.ndarray, k: int, m: int) -> np.ndarray:
    """cost (G*K,), runs 0, raised_0, lowered_0, raised_1, ... per instance -> (G, M) delta_m =
    cost(lowered) - cost(raised): > 0 when agent m going first left the team less to go."""
    c = cost.reshape(-1, k)
    return c[:, 2::2][:, :m] - c[:, 1::2][:, :m]


def pair_labels(agents: np.ndarray, delta: np.ndarray, margin: float) -> list[tuple[int, int, int]]:
    """agents, delta (G, M) -> [(instance, winner, loser)]: every two branched agents of one
    instance whose deltas differ by at least `margin`, the larger delta first."""
    out = []
    for g in range(len(agents)):
        ok = np.flatnonzero(agents[g] >= 0)
        for x in range(len(ok)):
            for y in range(x + 1, len(ok)):
                i, j = ok[x], ok[y]
                d = delta[g, i] - delta[g, j]
                if abs(d) >= margin:
                    w, lo = (i, j) if d > 0 else (j, i)
                    out.append((g, int(agents[g, w]), int(agents[g, lo])))
    return out


def branch_rollout(model, insts: list, cfg, rng: np.random.Generator) -> dict:
    """One branching round over `insts` (see the module's docstring) -> winner / loser features
    and counts."""
    k, m = 1 + 2 * cfg.branch_agents, cfg.branch_agents
    t0 = int(rng.integers(0, cfg.branch_t0_max + 1))
    batch = [inst for inst in insts for _ in range(k)]
    env = BatchEnv(batch, max_steps=t0 + cfg.horizon)
    policy = PicoPolicy(model, PolicyConfig(priority="learned", settings=preset(cfg.settings_preset)))
    hook = BranchHook(env, t0, k, m, rng.spawn(1)[0])
    policy.explore = hook
    policy.reset(env, rng)
    dist = np.stack([distance_maps(inst.grid, inst.goals) for inst in batch])
    with torch.no_grad():
        while not env.done.all():
            env.step(policy.act(env, rng))
    empty = {"win": torch.zeros(0, model.hidden_size), "lose": torch.zeros(0, model.hidden_size),
             "t0": t0, "branched": 0, "same": hook.same}
    if hook.feats is None or not hook.same:
        return empty
    delta = deltas(remaining_cost(env, dist), k, m)
    pairs = pair_labels(hook.agents, delta, cfg.branch_margin)
    if not pairs:
        return {**empty, "branched": int((hook.agents >= 0).sum())}
    g, w, lo = (np.array(x) for x in zip(*pairs))
    return {"win": hook.feats[g, w], "lose": hook.feats[g, lo], "t0": t0, "branched": int((hook.agents >= 0).sum()), "same": True,
            "mean_abs_delta": float(np.abs(delta[hook.agents >= 0]).mean())}


def rank_loss(head, win: torch.Tensor, lose: torch.Tensor) -> torch.Tensor:
    """Logistic loss on the priority head's output difference (winner over loser)."""
    return F.softplus(-(head(win) - head(lose)).squeeze(-1)).mean()


def fit_head(net, optim, buffer: dict, cfg, rng: np.random.Generator) -> dict:
    """`epochs` passes over the whole label buffer -> the mean loss and the buffer's size."""
    total = len(buffer["win"])
    stats = {"loss": 0.0, "labels": total}
    if not total:
        return stats
    for _ in range(cfg.epochs):
        for idx in np.array_split(rng.permutation(total), max(1, total // cfg.minibatch)):
            i = torch.from_numpy(idx)
            loss = rank_loss(net.priority_head, buffer["win"][i], buffer["lose"][i])
            optim.zero_grad()
            loss.backward()
            optim.step()
            stats["loss"] += float(loss.detach()) / cfg.epochs
    return stats


def agreement(net, win: torch.Tensor, lose: torch.Tensor) -> float:
    """Fraction of labels the head ranks right now."""
    if not len(win):
        return float("nan")
    with torch.no_grad():
        return float((net.priority_head(win) > net.priority_head(lose)).float().mean())
