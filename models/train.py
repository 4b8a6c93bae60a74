"""Imitation learning (behaviour cloning of ODrM*) for PicoNet: `pico train il`.

Loss per agent-step: CE(policy, expert action) + alpha * BCE(priority) + BCE(blocking) + BCE(on-goal)
(alpha = 0.5, FACTS section 3), averaged over the valid steps of the batch.

Messages during training flow through the CBRP topology (models.cbrp) elected from the priorities
of a slow-moving EMA copy of the network (the paper's footnote): a topology built from the online
network's own priorities would move with every update. The target runs ahead of the online network
on the same chunk (no gradient), its priorities drive `cbrp.elect` step by step, and
`cbrp.routing_weights` gives the (T,G,N,N) matrices PicoNet.forward routes the messages with.

Batches: G episodes with the same agent count N (G*N ~ `agents_per_batch`), unrolled from the
first step with truncated BPTT over chunks of `chunk` steps (the LSTM state and the CBRP roles are
carried over, gradients are not); one optimizer step (Nadam) per chunk. Observations are computed
from the stored positions with sim.observe.

Long runs: `minutes` is a wall-clock budget over the whole run (resumes included), the learning
rate decays with a cosine over it; checkpoints every `checkpoint_every_s` and on SIGINT/SIGTERM;
`resume=True` continues from out/checkpoint.pt. A JSON-lines scalar log (out/log.jsonl) gets the
training losses/accuracies and validation on held-out episodes.
"""
from __future__ import annotations

import copy
import json
import math
import signal
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from sim.distance import distance_maps, next_cell_distance
from sim.observe import heuristic_channels, heuristic_maps, observe, with_heuristic

from . import cbrp
from .cbrp import CBRPConfig
from .config import NetConfig
from .dataset import Episode, load_dir
from .network import PicoNet
from sim.actions import DELTAS

from .policy import still_update, valid_actions

NETS = {
    "default": NetConfig(),
    "tiny": NetConfig(conv_channels=(8, 8), goal_hidden=4, hidden=16, message=8, received_hidden=8),
    "paper": NetConfig.paper(),
}


@dataclass(frozen=True)
class TrainConfig:
    net: NetConfig = field(default_factory=NetConfig)
    cbrp: CBRPConfig = field(default_factory=CBRPConfig)
    alpha: float = 0.5  # weight of the priority BCE
    # Weight of PRIMAL's valid-action loss: BCE(sigmoid(policy logits), valid moves). The expert
    # never tries an invalid move, so cloning alone leaves the argmax free to bump into walls and
    # agents forever in states the expert never reached; this term teaches what is invalid.
    valid_coef: float = 0.0
    # Weight of the action CE on "stuck" agent-steps: off the goal and not moved for the last
    # `stuck_after` steps. The greedy policy's failures are agents that stop short of their goal
    # for good while the expert's label there says move (docs/training.md); 1 = plain cloning.
    stuck_weight: float = 1.0
    stuck_after: int = 10
    # Weight of the priority's ranking loss on contested cells (contested_pairs): the claim rule
    # of the fleet setting lets the higher priority go, so the order should be the expert's.
    rank_coef: float = 0.0
    # Train the scores the goal bias ranks (Settings.goal_bias): the action CE on logit - BETA * the
    # distance from the cell each move leads to (relative to staying; the static BFS map, without
    # learn_distance's updates), so the logits learn where to depart from the distance order.
    score_bias: float = 0.0
    # Modules of PicoNet to train (e.g. ("priority_head",)); the others stay frozen. Empty: all.
    train_only: tuple = ()
    lr: float = 1e-3
    lr_final: float = 0.05  # final lr as a fraction of lr (cosine decay over the budget)
    chunk: int = 16  # truncated-BPTT length
    agents_per_batch: int = 128  # G * N per batch
    ema: float = 0.99  # target-network decay per optimizer step
    grad_clip: float = 10.0
    minutes: float | None = None  # wall-clock budget (None: only `iterations`)
    iterations: int | None = None  # optimizer steps (None: only `minutes`)
    val_fraction: float = 0.03
    val_max_episodes: int = 48
    val_every_s: float = 300.0
    checkpoint_every_s: float = 300.0
    log_every: int = 20  # optimizer steps between train log rows
    seed: int = 0
    threads: int = 2

    def __post_init__(self):
        check_budget("TrainConfig", self.minutes, self.iterations)
        if self.chunk < 1 or self.agents_per_batch < 1 or not 0 <= self.ema < 1:
            raise ValueError("TrainConfig: chunk >= 1, agents_per_batch >= 1, 0 <= ema < 1")
        if not self.stuck_weight >= 0 or self.stuck_after < 1:
            raise ValueError("TrainConfig: stuck_weight >= 0, stuck_after >= 1")


def check_budget(name: str, minutes: float | None, iterations: int | None) -> None:
    if minutes is None and iterations is None:
        raise ValueError(f"{name}: give a budget, minutes and/or iterations")
    if (minutes is not None and minutes <= 0) or (iterations is not None and iterations < 1):
        raise ValueError(f"{name}: minutes must be > 0 and iterations >= 1")


def budget_fraction(cfg, elapsed_s: float, steps: int) -> float:
    """How much of cfg's budget (cfg.minutes of wall clock and/or cfg.iterations steps) is spent."""
    fr = 0.0
    if cfg.minutes is not None:
        fr = max(fr, elapsed_s / (cfg.minutes * 60))
    if cfg.iterations is not None:
        fr = max(fr, steps / cfg.iterations)
    return fr


# ---- batches -------------------------------------------------------------------------------------


@dataclass
class Batch:
    """G same-N episodes padded to T steps: obs (T,G,N,4,f,f), goal_vec (T,G,N,3), pos (T,G,N,2),
    action/priority/blocking/on_goal (T,G,N), mask (T,G,N) (1 on real steps), stuck (T,G,N)
    (1 where the agent is off its goal and has not moved for `stuck_after` steps)."""

    obs: torch.Tensor
    goal_vec: torch.Tensor
    pos: np.ndarray
    action: torch.Tensor
    priority: torch.Tensor
    blocking: torch.Tensor
    on_goal: torch.Tensor
    mask: torch.Tensor
    stuck: torch.Tensor
    labelled: torch.Tensor | None = None  # (T,G,N) 1 where the step has an expert label (mask included)
    rank: torch.Tensor | None = None  # (T,G,N,N) 1 where agent i should go before agent j (contested_pairs)
    move_dist: torch.Tensor | None = None  # (T,G,N,5) each move's distance to go minus staying's, in [-1, 5]

    @property
    def steps(self) -> int:
        return self.obs.shape[0]


def still_steps(pos: np.ndarray) -> np.ndarray:
    """pos (T,N,2) -> (T,N): for how many steps before t each agent has stayed where it is at t."""
    out = np.zeros(pos.shape[:2], dtype=np.int64)
    for t in range(1, len(pos)):
        out[t] = still_update(out[t - 1], pos[t - 1], pos[t])
    return out


def contested_pairs(dist: np.ndarray, pos: np.ndarray, action: np.ndarray) -> np.ndarray:
    """Who the expert lets go first, for the priority's ranking loss. dist (N,H,W) BFS maps,
    pos (T,N,2), action (T,N) expert labels (-1: none) -> (T,N,N) bool, [t,i,j] where the expert
    moves i into a cell next to j that j's own shortest path also leads into (so both would
    claim it in the fleet setting) and keeps j out of it: i should outrank j (sim.coordinate
    lets the higher priority go)."""
    t, n = action.shape
    h, w = dist.shape[1:]
    a = np.maximum(action, 0)
    tgt = pos + DELTAS[a]
    inside = (tgt[..., 0] >= 0) & (tgt[..., 0] < h) & (tgt[..., 1] >= 0) & (tgt[..., 1] < w)
    mover = (action > 0) & inside  # (T, N): i moves into tgt[t, i]
    tr, tc = np.clip(tgt[..., 0], 0, h - 1), np.clip(tgt[..., 1], 0, w - 1)
    # d_j(tgt_i) and d_j(pos_j): (T, i, j)
    d_there = dist[np.arange(n)[None, None, :], tr[:, :, None], tc[:, :, None]]
    d_here = dist[np.arange(n)[None, :], pos[..., 0], pos[..., 1]][:, None, :]
    near = np.abs(pos[:, None, :, :] - tgt[:, :, None, :]).sum(-1) == 1
    j_out = (action >= 0)[:, None, :] & ~(tgt[:, None, :, :] == tgt[:, :, None, :]).all(-1)  # j labelled, not into tgt_i
    j_wants = (d_there >= 0) & (d_there == d_here - 1)
    pairs = mover[:, :, None] & near & j_wants & j_out
    pairs[:, np.arange(n), np.arange(n)] = False
    return pairs


def make_batch(episodes: list[Episode], fov: int = 11, stuck_after: int = 10, in_channels: int = 4) -> Batch:
    hc = heuristic_channels(in_channels)
    t = max(e.length for e in episodes)
    n = episodes[0].n_agents
    if any(e.n_agents != n for e in episodes):
        raise ValueError("make_batch: episodes of one batch must have the same agent count")
    cols = {k: [] for k in ("obs", "gv", "pos", "action", "priority", "blocking", "on_goal", "mask", "stuck",
                            "labelled", "rank", "move_dist")}
    for e in episodes:
        L = e.length
        pad = np.minimum(np.arange(t), L - 1)  # padded steps repeat the last real one (masked out)
        pos = e.pos[:-1].astype(np.int64)[pad]
        goals = np.broadcast_to(e.goals.astype(np.int64), (t, n, 2))
        o, gv = observe(np.broadcast_to(e.grid, (t,) + e.grid.shape), pos, goals, fov)
        dist = distance_maps(e.grid, e.goals.astype(np.int64))
        if hc:  # the episode's maps (N, C, ...), cropped at every step
            o = with_heuristic(o, heuristic_maps(e.grid, dist, fov, hc), pos, fov)
        act = e.action.astype(np.int64)
        cols["labelled"].append(((act >= 0)[pad]) & (np.arange(t) < L)[:, None])
        cols["rank"].append(contested_pairs(dist, e.pos[:-1].astype(np.int64), act)[pad]
                            & (np.arange(t) < L)[:, None, None])
        nd = next_cell_distance(np.broadcast_to(dist, (t,) + dist.shape), pos)  # (T, N, 5)
        cols["move_dist"].append(np.clip(nd - nd[..., :1], -1, 5))  # (off the map or walled: 5)
        cols["obs"].append(o)
        cols["gv"].append(gv)
        cols["pos"].append(pos)
        for k in ("action", "priority", "blocking", "on_goal"):
            cols[k].append(getattr(e, k)[pad])
        cols["action"][-1] = np.maximum(cols["action"][-1], 0)  # (unlabelled steps: masked out below)
        cols["mask"].append(np.broadcast_to((np.arange(t) < L)[:, None], (t, n)))
        cols["stuck"].append(((still_steps(e.pos[:-1]) >= stuck_after) & ~e.on_goal.astype(bool))[pad])
    st = lambda k, dt: torch.from_numpy(np.ascontiguousarray(np.stack(cols[k], 1), dtype=dt))
    return Batch(st("obs", np.float32), st("gv", np.float32), np.stack(cols["pos"], 1),
                 st("action", np.int64), st("priority", np.float32), st("blocking", np.float32),
                 st("on_goal", np.float32), st("mask", np.float32), st("stuck", np.float32),
                 st("labelled", np.float32), st("rank", np.float32), st("move_dist", np.float32))


class Batcher:
    """Random batches: an agent count is picked with probability proportional to its agent-steps,
    then G = max(1, agents_per_batch // N) of its episodes at random."""

    def __init__(self, episodes: list[Episode], agents_per_batch: int, rng: np.random.Generator):
        self.groups: dict[int, list[Episode]] = {}
        for e in episodes:
            self.groups.setdefault(e.n_agents, []).append(e)
        self.keys = sorted(self.groups)
        w = np.array([sum(e.length * e.n_agents for e in self.groups[k]) for k in self.keys], float)
        self.p = w / w.sum()
        self.agents_per_batch = agents_per_batch
        self.rng = rng

    def sample(self) -> list[Episode]:
        n = self.keys[int(self.rng.choice(len(self.keys), p=self.p))]
        eps = self.groups[n]
        g = min(len(eps), max(1, self.agents_per_batch // n))
        return [eps[i] for i in self.rng.choice(len(eps), size=g, replace=False)]


def split_episodes(episodes: list[Episode], cfg: TrainConfig) -> tuple[list[Episode], list[Episode]]:
    """Held-out validation episodes: every k-th one (deterministic, independent of the seed)."""
    n_val = min(cfg.val_max_episodes, int(len(episodes) * cfg.val_fraction))
    if n_val == 0 or len(episodes) < 2:
        return episodes, []
    k = len(episodes) // n_val
    val_idx = set(range(0, k * n_val, k))
    return ([e for i, e in enumerate(episodes) if i not in val_idx],
            [e for i, e in enumerate(episodes) if i in val_idx])


# ---- one batch -------------------------------------------------------------------------------------


def _masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return (x * mask).sum() / mask.sum().clamp_min(1.0)


def chunk_losses(out: dict, b: Batch, sl: slice, alpha: float, valid_coef: float = 0.0,
                 stuck_weight: float = 1.0, rank_coef: float = 0.0, score_bias: float = 0.0
                 ) -> tuple[torch.Tensor, dict]:
    m = b.mask[sl] if b.labelled is None else b.labelled[sl]  # the expert-labelled steps
    stuck = b.stuck[sl] * m
    scores = out["policy"] - score_bias * b.move_dist[sl] if score_bias else out["policy"]
    ce = F.cross_entropy(scores.flatten(0, 2), b.action[sl].flatten(), reduction="none").view_as(m)
    bce = lambda key: F.binary_cross_entropy_with_logits(out[key], getattr(b, key)[sl], reduction="none")
    ce_w = m + (stuck_weight - 1.0) * stuck  # a weighted mean: the weight shifts the balance only
    terms = {"ce": (ce * ce_w).sum() / ce_w.sum().clamp_min(1e-9), "priority_bce": _masked_mean(bce("priority"), m),
             "blocking_bce": _masked_mean(bce("blocking"), m), "on_goal_bce": _masked_mean(bce("on_goal"), m)}
    loss = terms["ce"] + alpha * terms["priority_bce"] + terms["blocking_bce"] + terms["on_goal_bce"]
    if rank_coef and b.rank is not None:
        # contested cells: the agent the expert moves in should outrank the one it keeps out
        p = out["priority"]
        pairs = b.rank[sl]
        diff = p.unsqueeze(-1) - p.unsqueeze(-2)  # [.., i, j] = p_i - p_j
        terms["rank"] = (F.softplus(-diff) * pairs).sum() / pairs.sum().clamp_min(1.0)
        loss = loss + rank_coef * terms["rank"]
        with torch.no_grad():  # per labelled step, so they add up like the rest (_with_stuck_accuracy divides)
            terms["rank_hits"] = ((diff > 0).float() * pairs).sum() / m.sum().clamp_min(1.0)
            terms["rank_pairs"] = pairs.sum() / m.sum().clamp_min(1.0)
    if valid_coef:
        valid = torch.from_numpy(valid_actions(b.obs[sl].numpy())).float()  # (T, G, N, 5)
        vb = F.binary_cross_entropy_with_logits(out["policy"], valid, reduction="none").mean(-1)
        terms["valid_bce"] = _masked_mean(vb, m)
        loss = loss + valid_coef * terms["valid_bce"]
    with torch.no_grad():
        hit = (scores.argmax(-1) == b.action[sl]).float()
        # stuck_* are means over all real steps, so they add up over chunks and batches like the
        # rest; _with_stuck_accuracy divides them at the end
        acc = {"acc_action": _masked_mean(hit, m), "stuck_hits": _masked_mean(hit * b.stuck[sl], m),
               "stuck_fraction": _masked_mean(b.stuck[sl], m)}
        for key in ("priority", "blocking", "on_goal"):
            acc[f"acc_{key}"] = _masked_mean(((out[key] > 0).float() == getattr(b, key)[sl]).float(), m)
    return loss, {"loss": loss.detach(), **{k: v.detach() for k, v in terms.items()}, **acc}


def run_batch(net: PicoNet, target: PicoNet, b: Batch, cfg: TrainConfig, optim=None, on_step=None) -> dict:
    """Unroll `b` chunk by chunk; with `optim`, one optimizer step per chunk (then `on_step()`).
    Returns the mask-weighted means of the chunk metrics."""
    t, g, n = b.obs.shape[:3]
    hs = net.cfg.hidden
    h = c = torch.zeros(g, n, hs)
    th = tc = torch.zeros(g, n, target.cfg.hidden)
    state = cbrp.initial_state(g, n, cfg.cbrp)
    totals, weight = {}, 0.0
    for s in range(0, t, cfg.chunk):
        sl = slice(s, min(t, s + cfg.chunk))
        with torch.no_grad():
            tout = target(b.obs[sl], b.goal_vec[sl], None, th, tc)
            th, tc = tout["h"], tout["c"]
            prio = tout["priority"].double().numpy()
        routing = np.empty((sl.stop - s, g, n, n))
        for i in range(sl.stop - s):
            state = cbrp.elect(state, prio[i], b.pos[s + i], cfg.cbrp)
            routing[i] = cbrp.routing_weights(state, b.pos[s + i], cfg.cbrp)
        routing = torch.from_numpy(routing).float()
        with torch.set_grad_enabled(optim is not None):
            out = net(b.obs[sl], b.goal_vec[sl], routing, h, c)
            loss, metrics = chunk_losses(out, b, sl, cfg.alpha, cfg.valid_coef, cfg.stuck_weight, cfg.rank_coef,
                                         cfg.score_bias)
        if optim is not None:
            optim.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_clip)
            optim.step()
            if on_step is not None:
                on_step()
        h, c = out["h"].detach(), out["c"].detach()
        w = float(b.mask[sl].sum())
        weight += w
        for k, v in metrics.items():
            totals[k] = totals.get(k, 0.0) + float(v) * w
    return _with_stuck_accuracy({k: v / max(weight, 1.0) for k, v in totals.items()}) | {"agent_steps": weight}


def _with_stuck_accuracy(m: dict) -> dict:
    """Adds acc_action_stuck, the action accuracy on stuck agent-steps (NaN when there were none)."""
    m = dict(m)
    f = m.get("stuck_fraction", 0.0)
    m["acc_action_stuck"] = m.get("stuck_hits", 0.0) / f if f > 0 else float("nan")
    if m.get("rank_pairs", 0.0) > 0:  # the share of contested pairs the priority orders as the expert did
        m["acc_rank"] = m["rank_hits"] / m["rank_pairs"]
    return m


@torch.no_grad()
def ema_update(target: PicoNet, net: PicoNet, decay: float) -> None:
    for pt, p in zip(target.parameters(), net.parameters()):
        pt.lerp_(p, 1.0 - decay)


def validate(net: PicoNet, target: PicoNet, val: list[Episode], cfg: TrainConfig) -> dict:
    """Metrics on the held-out episodes, agent-step weighted (routing from the target, as in training)."""
    if not val:
        return {}
    groups: dict[int, list[Episode]] = {}
    for e in val:
        groups.setdefault(e.n_agents, []).append(e)
    totals, weight = {}, 0.0
    net.eval()
    for n, eps in sorted(groups.items()):
        g = max(1, cfg.agents_per_batch // n)
        for k in range(0, len(eps), g):
            m = run_batch(net, target, make_batch(eps[k:k + g], cfg.net.fov, cfg.stuck_after, cfg.net.in_channels), cfg)
            w = m.pop("agent_steps")
            weight += w
            for key, v in m.items():
                if key not in ("acc_action_stuck", "acc_rank"):
                    totals[key] = totals.get(key, 0.0) + v * w
    net.train()
    return _with_stuck_accuracy({k: v / weight for k, v in totals.items()})


# ---- the loop ---------------------------------------------------------------------------------------


class _Stop:
    """SIGINT/SIGTERM set a flag; the loop checkpoints and exports at the next optimizer step."""

    def __init__(self):
        self.flag = False
        self.old = {}

    def __enter__(self):
        for s in (signal.SIGINT, signal.SIGTERM):
            try:
                self.old[s] = signal.signal(s, self._handle)
            except ValueError:  # not the main thread
                pass
        return self

    def _handle(self, *_):
        self.flag = True

    def __exit__(self, *exc):
        for s, h in self.old.items():
            signal.signal(s, h)


def _lr(cfg: TrainConfig, progress: float) -> float:
    p = min(max(progress, 0.0), 1.0)
    return cfg.lr * (cfg.lr_final + (1 - cfg.lr_final) * 0.5 * (1 + math.cos(math.pi * p)))


def _json_default(o):
    if isinstance(o, (np.integer, np.floating)):
        return o.item()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(type(o))


def init_weights(path, net_cfg: NetConfig) -> tuple[dict, dict]:
    """(online, target) state dicts for `--init`: a training checkpoint, or an exported model
    file (models.export; its target is itself). A network that takes more observation channels
    than the one saved (the heuristic channels, sim.observe) starts with zero weights on the new
    ones, so it begins as exactly the saved network and learns to use them."""
    from .export import load_model

    path = Path(path)
    try:
        lm = load_model(path)
    except ValueError:  # not a model file: a training checkpoint
        ck = torch.load(path, map_location="cpu", weights_only=False)
        saved, model, tgt = NetConfig.from_dict(ck["config"]), ck["model"], ck.get("target", ck["model"])
    else:
        saved = lm.config
        keys = set(PicoNet(saved).state_dict())  # (the scripted module also holds non-persistent buffers)
        model = {k.removeprefix("net."): v for k, v in lm.module.state_dict().items() if k.removeprefix("net.") in keys}
        tgt = model
    if saved == net_cfg:
        return model, tgt
    if {**saved.to_dict(), "in_channels": 0} != {**net_cfg.to_dict(), "in_channels": 0} \
            or saved.in_channels > net_cfg.in_channels:
        raise ValueError(f"--init {path} was trained with another network config")
    key = "trunk.0.weight"

    def widen(sd):
        sd = dict(sd)
        w = sd[key]
        wide = w.new_zeros((w.shape[0], net_cfg.in_channels) + tuple(w.shape[2:]))
        wide[:, :w.shape[1]] = w
        sd[key] = wide
        return sd

    return widen(model), widen(tgt)


def trainable(net: PicoNet, only: tuple) -> list:
    """The parameters to optimise: all, or those of the named modules (the others frozen)."""
    if not only:
        return list(net.parameters())
    names = {n for n, _ in net.named_children()}
    unknown = sorted(set(only) - names)
    if unknown:
        raise ValueError(f"--train-only: no module {unknown} in the network (it has {sorted(names)})")
    for name, module in net.named_children():
        module.requires_grad_(name in only)
    return [p for name in only for p in getattr(net, name).parameters()]


def train(data_dir, out, cfg: TrainConfig, resume: bool = False, progress: bool = True,
          episodes: list[Episode] | None = None, init=None) -> dict:
    """Train into `out` (checkpoint.pt, log.jsonl); returns the final summary (also in the
    checkpoint's card). `data_dir`: a folder of shards or a list of them; `episodes` overrides
    loading (tests). `init`: a checkpoint whose weights start a new run (e.g. after DAgger)."""
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / "checkpoint.pt"
    dirs = [] if data_dir is None else [data_dir] if isinstance(data_dir, (str, Path)) else list(data_dir)
    if episodes is None:
        episodes = [e for d in dirs for e in load_dir(d)]
    train_eps, val_eps = split_episodes(episodes, cfg)
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    net = PicoNet(cfg.net)
    target = copy.deepcopy(net).requires_grad_(False)
    optim = torch.optim.NAdam(trainable(net, cfg.train_only), lr=cfg.lr)
    step, elapsed, samples = 0, 0.0, 0.0
    if init is not None and not resume:
        model, tgt = init_weights(init, cfg.net)
        net.load_state_dict(model)
        target.load_state_dict(tgt)
    if resume:
        if not ckpt_path.is_file():
            raise FileNotFoundError(f"--resume: no checkpoint at {ckpt_path}")
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        if NetConfig.from_dict(ck["config"]) != cfg.net:
            raise ValueError(f"{ckpt_path} was trained with another network config")
        net.load_state_dict(ck["model"])
        target.load_state_dict(ck["target"])
        optim.load_state_dict(ck["optim"])
        step, elapsed, samples = ck["step"], ck["elapsed_s"], ck["samples"]
        rng.bit_generator.state = ck["rng"]
    batcher = Batcher(train_eps, cfg.agents_per_batch, rng)
    data_info = {"paths": [str(d) for d in dirs], "episodes": len(episodes), "train_episodes": len(train_eps),
                 "val_episodes": len(val_eps),
                 "agent_steps": int(sum(e.length * e.n_agents for e in train_eps)),
                 "init": str(init) if init else None, "datagen": {}}
    for d in dirs:
        meta = Path(d) / "datagen.json"
        if meta.is_file():
            data_info["datagen"][str(d)] = json.loads(meta.read_text())

    def progress_frac():
        return budget_fraction(cfg, elapsed, step)

    last_val: dict = {}

    def save():
        card = {"seed": cfg.seed, "data": data_info, "train": asdict(cfg) | {"net": cfg.net.to_dict()},
                "train_wall_time_s": round(elapsed, 1), "optimizer_steps": step,
                "agent_steps_seen": int(samples), "validation": last_val}
        ck = {"config": cfg.net.to_dict(), "model": net.state_dict(), "target": target.state_dict(),
              "optim": optim.state_dict(), "step": step, "elapsed_s": elapsed, "samples": samples,
              "rng": rng.bit_generator.state, "card": json.loads(json.dumps(card, default=_json_default))}
        tmp = ckpt_path.with_suffix(".tmp")
        torch.save(ck, tmp)
        tmp.replace(ckpt_path)
        return ck["card"]

    log = open(out / "log.jsonl", "a")

    def write(row):
        log.write(json.dumps(row, default=_json_default) + "\n")
        log.flush()

    def on_step():
        nonlocal step
        step += 1
        ema_update(target, net, cfg.ema)
        for gr in optim.param_groups:
            gr["lr"] = _lr(cfg, progress_frac())

    bar = tqdm(total=100, unit="%", desc="train il", disable=not progress,
               bar_format="{l_bar}{bar}| {n:.0f}/{total}% [{elapsed}<{remaining}{postfix}]")
    t_start = time.perf_counter() - elapsed
    last_ckpt = last_valt = time.perf_counter()
    running: dict = {}
    last_log = -cfg.log_every
    with _Stop() as stop:
        while progress_frac() < 1.0 and not stop.flag:
            b = make_batch(batcher.sample(), cfg.net.fov, cfg.stuck_after, cfg.net.in_channels)
            m = run_batch(net, target, b, cfg, optim, on_step)
            elapsed = time.perf_counter() - t_start
            samples += m["agent_steps"]
            for k, v in m.items():
                running[k] = 0.95 * running.get(k, v) + 0.05 * v if k != "agent_steps" else v
            if step - last_log >= cfg.log_every:
                last_log = step
                write({"split": "train", "step": step, "elapsed_s": round(elapsed, 1), "samples": int(samples),
                       "lr": optim.param_groups[0]["lr"], "n_agents": b.obs.shape[2],
                       **{k: round(v, 5) for k, v in m.items()}})
            now = time.perf_counter()
            if now - last_valt >= cfg.val_every_s:
                last_val = {"step": step, **validate(net, target, val_eps, cfg)}
                write({"split": "val", "elapsed_s": round(elapsed, 1), **last_val})
                last_valt = time.perf_counter()
            if now - last_ckpt >= cfg.checkpoint_every_s:
                save()
                last_ckpt = time.perf_counter()
            bar.n = min(100.0, 100 * progress_frac())
            bar.set_postfix(loss=f"{running['loss']:.3f}", acc=f"{running['acc_action']:.3f}",
                            sps=f"{samples / max(elapsed, 1e-9):.0f}")
            bar.refresh()
    bar.close()
    last_val = {"step": step, **validate(net, target, val_eps, cfg)}
    write({"split": "val", "elapsed_s": round(elapsed, 1), **last_val})
    card = save()
    log.close()
    card["interrupted"] = stop.flag
    return card


def export_checkpoint(ckpt_path, model_path, extra: dict | None = None) -> Path:
    """Export the online network of a training checkpoint as TorchScript + card (models.export)."""
    from .export import export

    ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
    net = PicoNet(NetConfig.from_dict(ck["config"]))
    net.load_state_dict(ck["model"])
    card = dict(ck.get("card") or {})
    card.update(extra or {})
    return export(net.eval(), model_path, card)
