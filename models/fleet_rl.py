"""Reinforcement learning in the fleet setting: `pico train fleet`.

Imitation has not taught the crowd decisions (docs/training.md, second round: who waits, who
steps aside, who goes first). This stage learns them from the fleet's own outcomes:

  - rollouts: each instance (random 20x20 maps of the dense cells, drawn from `seed`, never the
    benchmark or the validation suite) runs K times in one BatchEnv through the very pipeline
    `pico eval --preset fleet` runs (PicoPolicy: CBRP, claims, unstick, yield, make-way), with two
    sources of exploration (`Explorer`): each unforced move is sampled from softmax(scores / tau)
    over the moves the greedy policy chooses from, scores being what the greedy policy argmaxes (the logits minus goal_bias
    x the BFS distance), and each priority gets Gaussian noise of sd `sigma` (the claim order);
  - credit: an agent's cost (its last step off the goal + 1, its sum-of-costs term) against the
    same agent's mean over the K rollouts of its instance (a group baseline, as in GRPO), mixed
    with the team's: A = -(alpha (c_i - mean_K c_i) + (1 - alpha) (C - mean_K C) / N), normalised
    over the iteration;
  - update: PPO's clipped objective on the recorded decisions, `epochs` passes. Only the decision
    heads train (priority_head, received_fc, policy_head), on features cached in the rollout, so an
    update is cheap and the trunk, LSTM and messages stay as imitation left them.

`method="best"` (self-imitation, deterministic): the first run of each instance is the greedy
policy itself (no sampling, no noise), the others explore as above; where the best run (lowest
team cost, solved before unsolved) beats the greedy one, the heads are trained to make that
run's decisions greedily: cross-entropy on its own moves (scores at temperature 1, the ones the
greedy policy argmaxes) and a squared error pulling the priority to the noisy one it used. What
runs is the greedy policy, so this improves that policy, not a stochastic one (PPO's problem
here, docs/training.md).

Checkpointed every iteration (heads, optimiser, Generator state) and resumable; a JSON-lines log
gets one row per iteration. Models are chosen on a validation suite afterwards, not here.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from sim.env import BatchEnv
from sim.generate import GenConfig, generate
from sim.settings import preset

from .export import LoadedModel
from .network import PicoNet
from .policy import PicoPolicy, PolicyConfig, choose_actions, valid_actions

HEADS = ("priority_head", "received_fc", "policy_head")
METHODS = ("ppo", "best", "branch")


@dataclass(frozen=True)
class FleetRLConfig:
    cells: tuple = ((32, 0.3), (64, 0.1), (64, 0.2), (64, 0.3), (32, 0.2))  # (agents, density), size 20
    size: int = 20
    instances: int = 2      # per iteration, all of one cell
    rollouts: int = 8       # K runs of each instance
    max_steps: int = 256
    tau: float = 1.0        # sampling temperature on the scores
    sigma: float = 0.3      # sd of the priority noise
    alpha: float = 0.5      # own cost vs team cost in the advantage
    lr: float = 3e-4
    epochs: int = 4
    clip: float = 0.2
    minibatch: int = 8192
    iterations: int = 100
    minutes: float | None = None
    seed: int = 0
    settings_preset: str = "fleet"
    heads: tuple = HEADS    # what trains; without policy_head and received_fc the moves stay greedy
    method: str = "ppo"     # or "best": imitate the best of the K runs where it beats the greedy run;
    #                         or "branch": counterfactual ranking labels for the priority head (models.fleet_branch)
    branch_agents: int = 8    # branch: agents raised / lowered per instance (K = 1 + 2 x this runs)
    horizon: int = 32         # branch: ticks the runs go on after the branching tick
    branch_t0_max: int = 96   # branch: the branching tick is drawn from 0..this
    branch_margin: float = 1.0  # branch: least difference of two agents' deltas that makes a label

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if self.method == "branch" and (tuple(self.heads) != ("priority_head",) or self.branch_agents < 2):
            raise ValueError("method branch trains the priority head alone (heads priority_head) and "
                             "needs branch_agents >= 2")
        if self.method == "best" and self.rollouts < 2:
            raise ValueError("method best needs rollouts >= 2 (the greedy run and at least one explorer)")

    @property
    def samples_moves(self) -> bool:
        return bool({"policy_head", "received_fc"} & set(self.heads))


class Explorer:
    """PicoPolicy's exploration hook: samples moves and perturbs priorities, and records what
    the update needs (per decision: its features, received message, the score offset that is not
    the network's, valid moves, the move taken, whether it was the agent's own choice)."""

    def __init__(self, cfg: FleetRLConfig, rng: np.random.Generator):
        self.cfg, self.rng = cfg, rng
        self.steps: list[dict] = []

    def _greedy_rows(self, rows, b: int) -> np.ndarray:
        """(b,) bool: the episodes of this call that run greedily (method best: each instance's first run)."""
        episodes = np.arange(b) if rows is None else np.asarray(rows)
        return (episodes % self.cfg.rollouts == 0) if self.cfg.method == "best" else np.zeros(b, bool)

    def priority(self, p: np.ndarray, rows=None) -> np.ndarray:
        self._noise = self.rng.normal(0.0, self.cfg.sigma, p.shape)
        self._noise[self._greedy_rows(rows, p.shape[0])] = 0.0
        self._prio = p
        return p + self._noise

    def actions(self, logits, scores, obs, mask, forced, feats, received, rows, n) -> np.ndarray:
        greedy = choose_actions(scores, obs, mask, forced)
        if not self.cfg.samples_moves:
            forced = np.ones(len(greedy), bool)  # every move greedy, none trained
        plain = np.repeat(self._greedy_rows(rows, len(greedy) // n), n)
        # the moves the greedy policy picks from: the valid ones with Settings.mask, else all (a
        # move into a neighbour's cell is a claim that may follow it; one into a wall, a stay)
        valid = (torch.from_numpy(valid_actions(obs).reshape(scores.shape)) if mask
                 else torch.ones(scores.shape, dtype=torch.bool))
        lg = (scores / self.cfg.tau).masked_fill(~valid, float("-inf"))
        prob = torch.softmax(lg, -1).numpy().astype(np.float64)
        u = self.rng.random(len(prob))[:, None]
        sampled = np.minimum((prob.cumsum(-1) < u).sum(-1), prob.shape[-1] - 1)
        own = np.ones(len(prob), bool) if forced is None else ~forced.ravel()
        act = np.where(own & ~plain, sampled, greedy)
        b = len(prob) // n
        episodes = np.repeat(np.arange(b) if rows is None else np.asarray(rows), n)
        self.steps.append({
            "feats": feats.clone(), "received": torch.as_tensor(received.reshape(len(prob), -1)).clone(),
            "offset": (scores - logits).clone(), "valid": valid, "act": torch.from_numpy(act),
            "own": torch.from_numpy(own), "noise": torch.from_numpy(self._noise.ravel()),
            "prio": torch.from_numpy(self._prio.ravel()), "episode": torch.from_numpy(episodes),
            "agent": torch.from_numpy(np.tile(np.arange(n), b))})
        return act

    def batch(self) -> dict:
        return {k: torch.cat([s[k] for s in self.steps]) for k in self.steps[0]}


def draw_instances(cfg: FleetRLConfig, rng: np.random.Generator) -> tuple[tuple, list]:
    agents, density = cfg.cells[int(rng.integers(len(cfg.cells)))]
    gen = GenConfig(size=cfg.size, density=density, n_agents=agents)
    return (agents, density), [generate(gen, rng) for _ in range(cfg.instances)]


def rollout(net: PicoNet, model: LoadedModel, insts: list, cfg: FleetRLConfig, rng: np.random.Generator):
    """K runs of each instance through the fleet pipeline -> (decisions, costs (B, N), success (B,))."""
    batch = [inst for inst in insts for _ in range(cfg.rollouts)]
    env = BatchEnv(batch, max_steps=cfg.max_steps)
    policy = PicoPolicy(model, PolicyConfig(priority="learned", settings=preset(cfg.settings_preset)))
    policy.explore = Explorer(cfg, rng.spawn(1)[0])  # its own stream: the policy's draws stay those of eval
    policy.reset(env, rng)
    with torch.no_grad():
        while not env.done.all():
            env.step(policy.act(env, rng))
    cost = (env.last_off + 1).astype(np.float64)
    return policy.explore.batch(), cost, env.success.copy(), env.makespan.copy()


def advantages(cost: np.ndarray, k: int, alpha: float) -> np.ndarray:
    """cost (G*K, N), K runs per instance in a row -> (G*K, N) advantages, normalised."""
    g, n = cost.shape[0] // k, cost.shape[1]
    c = cost.reshape(g, k, n)
    own = c - c.mean(1, keepdims=True)
    team = c.sum(-1, keepdims=True)
    team = (team - team.mean(1, keepdims=True)) / n
    a = -(alpha * own + (1 - alpha) * team).reshape(g * k, n)
    return a / (a.std() + 1e-8)


def log_probs(net: PicoNet, d: dict, cfg: FleetRLConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """(move log-prob, priority log-prob) of the recorded decisions under the net's heads now."""
    scores = net.act(d["feats"], d["received"]) + d["offset"]
    # (a forced move, not the agent's own and not trained, may be outside the valid set)
    allowed = d["valid"] | F.one_hot(d["act"], scores.shape[-1]).bool()
    lg = (scores / cfg.tau).masked_fill(~allowed, float("-inf"))
    move = torch.log_softmax(lg, -1).gather(1, d["act"][:, None]).squeeze(1)
    prio = net.priority_head(d["feats"]).squeeze(-1)
    taken = d["prio"] + d["noise"]
    prio_lp = -0.5 * ((taken - prio) / cfg.sigma) ** 2
    return move, prio_lp


def best_runs(cost: np.ndarray, success: np.ndarray, k: int) -> np.ndarray:
    """cost (G*K, N), success (G*K,), K runs per instance in a row, the first of each the greedy
    one -> the episode index of each instance's best run where it beats the greedy run (solved
    before unsolved, then the lower team cost; ties keep the greedy run), as a sorted array."""
    g = cost.shape[0] // k
    # each instance's runs ordered by (unsolved, team cost); lexsort is stable, so ties keep the greedy run
    best = np.lexsort((cost.sum(-1).reshape(g, k), ~success.reshape(g, k)), axis=-1)[:, 0]
    better = np.flatnonzero(best != 0)
    return better * k + best[better]


def imitate(net: PicoNet, optim, d: dict, runs: np.ndarray, cfg: FleetRLConfig, rng: np.random.Generator) -> dict:
    """method best: make the given runs' decisions the greedy ones (cross-entropy on their own
    moves, squared error on the priorities they used), `epochs` passes."""
    keep = torch.from_numpy(np.isin(d["episode"].numpy(), runs))
    stats = {"loss": 0.0, "imitated": int(len(runs))}
    if not keep.any():
        return stats
    d = {k: v[keep] for k, v in d.items()}
    total = len(d["act"])
    own = d["own"]
    for _ in range(cfg.epochs):
        for idx in np.array_split(rng.permutation(total), max(1, total // cfg.minibatch)):
            sub = {k: v[torch.from_numpy(idx)] for k, v in d.items()}
            loss = ((net.priority_head(sub["feats"]).squeeze(-1) - (sub["prio"] + sub["noise"]).float()) ** 2).mean()
            if cfg.samples_moves and sub["own"].any():
                scores = net.act(sub["feats"], sub["received"]) + sub["offset"]
                allowed = sub["valid"] | F.one_hot(sub["act"], scores.shape[-1]).bool()
                ce = F.cross_entropy(scores.masked_fill(~allowed, float("-inf")), sub["act"], reduction="none")
                loss = loss + ce[sub["own"]].mean()
            optim.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_([p for p in net.parameters() if p.requires_grad], 1.0)
            optim.step()
            stats["loss"] += float(loss.detach()) / cfg.epochs
    stats["own_moves"] = int(own.sum())
    return stats


def update(net: PicoNet, optim, d: dict, adv: torch.Tensor, cfg: FleetRLConfig, rng: np.random.Generator) -> dict:
    with torch.no_grad():
        old_move, old_prio = log_probs(net, d, cfg)
    own = d["own"].float()
    total = len(adv)
    stats = {"loss": 0.0, "clipped": 0.0}
    for _ in range(cfg.epochs):
        for idx in np.array_split(rng.permutation(total), max(1, total // cfg.minibatch)):
            i = torch.from_numpy(idx)
            sub = {k: v[i] for k, v in d.items()}
            move, prio = log_probs(net, sub, cfg)
            a = adv[i]
            loss = 0.0
            terms = [(prio, old_prio[i], torch.ones_like(a))]
            if cfg.samples_moves:
                terms.append((move, old_move[i], own[i]))
            for lp, old, w in terms:
                ratio = torch.exp(lp - old)
                obj = torch.minimum(ratio * a, ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * a)
                loss = loss - torch.where(w > 0, obj, 0.0).sum() / w.sum().clamp(min=1)
                stats["clipped"] += float(((ratio - 1).abs() > cfg.clip).float().mean()) / (len(terms) * cfg.epochs)
            optim.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_([p for p in net.parameters() if p.requires_grad], 1.0)
            optim.step()
            stats["loss"] += float(loss.detach()) / cfg.epochs
    return stats


def trainable(net: PicoNet, heads=HEADS) -> list:
    params = []
    for name, mod in net.named_children():
        on = name in heads
        for p in mod.parameters():
            p.requires_grad_(on)
            params += [p] if on else []
    return params


def load_net(path) -> PicoNet:
    from .export import load_model
    from .train import init_weights

    cfg = load_model(path).config
    net = PicoNet(cfg)
    net.load_state_dict(init_weights(path, cfg)[0])
    return net.eval()


def train_fleet(out, cfg: FleetRLConfig, init, resume: bool = False, progress: bool = True,
                snapshot_every: int = 0) -> PicoNet:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ck_path = out / "checkpoint.pt"
    net = load_net(init)
    optim = torch.optim.Adam(trainable(net, cfg.heads), lr=cfg.lr)
    rng = np.random.default_rng(cfg.seed)
    it, elapsed = 0, 0.0
    if resume and ck_path.exists():
        ck = torch.load(ck_path, map_location="cpu", weights_only=False)
        net.load_state_dict(ck["model"])
        optim.load_state_dict(ck["optim"])
        rng.bit_generator.state = ck["rng"]
        it, elapsed = ck["iteration"], ck["elapsed_s"]
    model = LoadedModel(module=net, config=net.cfg, path=str(init))
    buffer = ck.get("buffer") if resume and ck_path.exists() else None
    if cfg.method == "branch" and buffer is None:
        buffer = {"win": torch.zeros(0, net.cfg.hidden), "lose": torch.zeros(0, net.cfg.hidden)}
    log = (out / "log.jsonl").open("a")
    t0 = time.monotonic() - elapsed
    while it < cfg.iterations and (cfg.minutes is None or time.monotonic() - t0 < cfg.minutes * 60):
        cell, insts = draw_instances(cfg, rng)
        if cfg.method == "branch":
            row, buffer = _branch_iteration(net, optim, model, insts, cfg, rng, buffer)
            it += 1
            row = {"iteration": it, "agents": cell[0], "density": cell[1],
                   "elapsed_s": round(time.monotonic() - t0, 1), **row}
            log.write(json.dumps(row) + "\n")
            log.flush()
            if progress:
                print(f"fleet-branch {it}: {cell[0]} agents d={cell[1]} t0 {row['t0']} new labels {row['new']} "
                      f"(the head ranked {row['agreed_before']:.2f} of them right) "
                      f"buffer {row['labels']} loss {row['loss']:.3f} ({row['elapsed_s']:.0f} s)", flush=True)
            _save(net, optim, rng, it, t0, cfg, init, ck_path, out, snapshot_every, buffer)
            continue
        d, cost, success, makespan = rollout(net, model, insts, cfg, rng)
        if cfg.method == "best":
            stats = imitate(net, optim, d, best_runs(cost, success, cfg.rollouts), cfg, rng)
            greedy = np.arange(0, len(cost), cfg.rollouts)
            stats.update(greedy_success=float(success[greedy].mean()), greedy_soc=float(cost[greedy].sum(-1).mean()))
        else:
            adv_an = advantages(cost, cfg.rollouts, cfg.alpha)
            adv = torch.from_numpy(adv_an[d["episode"].numpy(), d["agent"].numpy()]).float()
            stats = update(net, optim, d, adv, cfg, rng)
        it += 1
        row = {"iteration": it, "agents": cell[0], "density": cell[1], "decisions": len(d["act"]),
               "success": float(success.mean()), "makespan": float(makespan.mean()),
               "soc": float(cost.sum(-1).mean()), "elapsed_s": round(time.monotonic() - t0, 1), **stats}
        log.write(json.dumps(row) + "\n")
        log.flush()
        if progress:
            of = f"/{cfg.iterations}" if cfg.iterations < 10**9 else ""
            extra = (f"greedy SR {stats['greedy_success']:.2f} SoC {stats['greedy_soc']:.0f}, imitated "
                     f"{stats['imitated']}" if cfg.method == "best" else f"clipped {stats['clipped']:.2f}")
            print(f"fleet-rl {it}{of}: {cell[0]} agents d={cell[1]} SR {row['success']:.2f} "
                  f"MS {row['makespan']:.1f} SoC {row['soc']:.0f} loss {stats['loss']:.3f} "
                  f"{extra} ({row['elapsed_s']:.0f} s)", flush=True)
        _save(net, optim, rng, it, t0, cfg, init, ck_path, out, snapshot_every, buffer)
    return net


def _save(net, optim, rng, it, t0, cfg, init, ck_path, out, snapshot_every, buffer) -> None:
    """The checkpoint (atomically: written aside, then renamed) and every snapshot_every-th model."""
    card = {"trained_by": "pico train fleet (models.fleet_rl)", "init": str(init), "fleet_rl": asdict(cfg),
            "iteration": it}
    torch.save({"config": net.cfg.to_dict(), "model": net.state_dict(), "optim": optim.state_dict(),
                "rng": rng.bit_generator.state, "iteration": it, "elapsed_s": time.monotonic() - t0,
                "card": card, "buffer": buffer}, ck_path.with_suffix(".tmp"))
    ck_path.with_suffix(".tmp").replace(ck_path)
    if snapshot_every and it % snapshot_every == 0:
        from .export import export
        export(net, out / f"model_it{it}.pt", card)


def _branch_iteration(net, optim, model, insts, cfg, rng, buffer) -> tuple[dict, dict]:
    """method branch: one branching round, its labels added to the buffer, the head fitted on all."""
    from .fleet_branch import agreement, branch_rollout, fit_head

    r = branch_rollout(model, insts, cfg, rng)
    new = len(r["win"])
    row = {"t0": r["t0"], "branched": r["branched"], "new": new, "same": r["same"],
           "agreed_before": agreement(net, r["win"], r["lose"]),
           "mean_abs_delta": r.get("mean_abs_delta", 0.0)}
    buffer = {k: torch.cat([buffer[k], r[k]]) for k in ("win", "lose")}
    row.update(fit_head(net, optim, buffer, cfg, rng))
    return row, buffer
