"""Reinforcement learning, the paper's A3C stage, run synchronously: `pico train rl`.

Advantage actor-critic on the agents' own experience, after behaviour cloning (`--init`):
  - rollouts: G same-size instances from the training mixture (models.dataset.SampleConfig) run
    in a BatchEnv under the evaluation's `pico` rules through the one policy pipeline (encode ->
    CBRP election on the network's priorities -> routing -> act), actions sampled from the
    softmax over the valid actions (PRIMAL trains with valid-action masking);
  - rewards: PRIMAL's, per agent (sim.rewards: move -0.3, stay off goal -0.5, collision -2,
    blocking -1 per blocked neighbour);
  - every `rollout` steps one update on that segment: the segment is re-run through
    PicoNet.forward with the same CBRP routing (gradients flow through the messages), n-step
    returns with gamma bootstrapped from the value of the state after the segment (no bootstrap
    once an episode has ended), and the loss (FACTS section 3)
        policy + value_coef * value + valid_coef * valid-action + blocking_coef * blocking
        + on_goal_coef * on-goal BCE - entropy_coef * entropy;
    the policy term is off for the first `critic_warmup` updates, since cloning never trained
    the value head, and advantages are normalised per update (`normalize_advantages`), which
    keeps a still-biased critic from pushing every taken action down;
  - imitation keeps going (the official code: imitation with probability 0.5 per episode): after
    each RL batch, with probability `il_prob`, one imitation batch from the ODrM* data
    (models.train.run_batch, the same loss as `pico train il`, which also trains the priority head).

A3C runs its workers asynchronously to use many cores; on 2 cores the same update, batched over
the G x N agents of one BatchEnv, is simpler and deterministic (one seed, numpy Generator).
Checkpoints have the layout of models.train's, so `--init`, `--resume` and `pico export` work on
both. A JSON-lines log (out/log.jsonl) gets one row per update and per episode batch.
"""
from __future__ import annotations

import copy
import json
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from sim.env import BatchEnv
from sim.rewards import Blocking, RewardConfig, rewards

from . import cbrp
from .cbrp import CBRPConfig
from .config import NetConfig
from .dataset import SampleConfig, load_dir, sample_instance
from .network import PicoNet
from .policy import valid_actions
from .train import (Batcher, TrainConfig, _json_default, _lr, _Stop, budget_fraction, check_budget, ema_update,
                    make_batch, run_batch)

# The 20x20-heavy mixture of the later DAgger rounds: the test family's size, many agents.
RL_SAMPLE = SampleConfig(sides=((20, 0.7), (15, 0.1), (25, 0.1), (30, 0.1)),
                         agents=((8, 0.15), (16, 0.25), (32, 0.3), (64, 0.3)))


@dataclass(frozen=True)
class RLConfig:
    sample: SampleConfig = RL_SAMPLE
    rewards: RewardConfig = field(default_factory=RewardConfig)
    cbrp: CBRPConfig = field(default_factory=CBRPConfig)
    agents_per_batch: int = 128  # G * N agents per BatchEnv
    rollout: int = 32  # steps per update (n-step returns, truncated BPTT)
    max_steps: int = 256
    gamma: float = 0.95
    lr: float = 3e-5
    lr_final: float = 0.05  # cosine decay over the budget, as in models.train
    value_coef: float = 0.5
    entropy_coef: float = 0.01
    valid_coef: float = 0.5
    blocking_coef: float = 0.5
    on_goal_coef: float = 1.0  # as in the imitation loss
    critic_warmup: int = 100  # updates with the policy term off
    # The value head learns on detached features: the cloned trunk was never shaped for values, and
    # value-loss gradients through it wrecked the cloned policy within ~60 updates (run rl1: agents on
    # goal at the end of training episodes fell from ~95 % to ~10 % before the policy term was on).
    critic_detach: bool = True
    # Sample only the valid actions (PRIMAL), or all five, so that bumps happen and cost `collision`
    # as they do in the unmasked evaluation.
    sample_valid_only: bool = True
    normalize_advantages: bool = True  # per update: zero mean, unit std over the live agent-steps
    il_prob: float = 0.5  # probability of one imitation batch after each RL batch (needs data)
    il_chunk: int = 16
    alpha: float = 0.5  # priority BCE weight in the imitation batches
    ema: float = 0.99  # target network (CBRP routing of the imitation batches, as in models.train)
    grad_clip: float = 10.0
    minutes: float | None = None
    iterations: int | None = None  # RL updates
    seed: int = 0
    threads: int = 2
    checkpoint_every_s: float = 300.0

    def __post_init__(self):
        check_budget("RLConfig", self.minutes, self.iterations)
        if self.rollout < 1 or self.agents_per_batch < 1 or not 0 < self.gamma <= 1 or not 0 <= self.il_prob <= 1:
            raise ValueError("RLConfig: rollout >= 1, agents_per_batch >= 1, 0 < gamma <= 1, 0 <= il_prob <= 1")

    def il_config(self, net: NetConfig) -> TrainConfig:
        """The imitation batches' settings (models.train)."""
        return TrainConfig(net=net, cbrp=self.cbrp, alpha=self.alpha, valid_coef=self.valid_coef,
                           chunk=self.il_chunk, agents_per_batch=self.agents_per_batch, iterations=1,
                           grad_clip=self.grad_clip)


# ---- rollouts ----------------------------------------------------------------------------------------


def sample_batch(cfg: RLConfig, rng: np.random.Generator, max_tries: int = 50) -> list:
    """G instances of one side and agent count: the first drawn from the mixture, the rest with its
    side and agent count (redrawn when the free-cell cap changes the count)."""
    first = sample_instance(cfg.sample, rng)
    side, n = first.grid.shape[0], first.n_agents
    same = replace(cfg.sample, sides=((side, 1.0),), agents=((n, 1.0),))
    out = [first]
    g = max(1, cfg.agents_per_batch // n)
    for _ in range(max_tries * g):
        if len(out) == g:
            break
        inst = sample_instance(same, rng)
        if inst.n_agents == n:
            out.append(inst)
    return out


def sample_actions(logits: torch.Tensor, valid: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Sample from softmax(logits) renormalised over the valid actions; (..., 5) -> (...)."""
    p = torch.softmax(logits.masked_fill(~torch.from_numpy(valid), float("-inf")), -1).double().numpy()
    u = rng.random(p.shape[:-1])[..., None]
    return np.minimum((np.cumsum(p, -1) < u * p.sum(-1, keepdims=True)).sum(-1), p.shape[-1] - 1)


@dataclass
class Segment:
    """Up to `rollout` steps of one BatchEnv: obs (T,G,N,4,f,f), goal_vec (T,G,N,3), routing
    (T,G,N,N), action / reward / alive / blocking / on_goal (T,G,N), valid (T,G,N,5) the valid
    actions and support (T,G,N,5) those the sampling could pick, the LSTM state it started from h0/c0 (G,N,H), the bootstrap value (G,N) and whether each step ended
    its episode (T,G)."""

    obs: torch.Tensor
    goal_vec: torch.Tensor
    routing: torch.Tensor
    action: torch.Tensor
    reward: np.ndarray
    alive: np.ndarray
    ended: np.ndarray
    valid: np.ndarray
    support: np.ndarray
    blocking: np.ndarray
    on_goal: np.ndarray
    h0: torch.Tensor
    c0: torch.Tensor
    bootstrap: np.ndarray


class Runner:
    """One batch of episodes being played: `segment(net, rng)` plays the next `rollout` steps."""

    def __init__(self, env: BatchEnv, cfg: RLConfig, hidden: int):
        self.env, self.cfg = env, cfg
        g, n = env.batch, env.n_agents
        self.h = torch.zeros(g, n, hidden)
        self.c = torch.zeros(g, n, hidden)
        self.state = cbrp.initial_state(g, n, cfg.cbrp)
        self.blocking = [Blocking(i.grid, i.goals, env.fov) for i in env.instances]
        self.blocked = self._blocked()  # (G, N) neighbours each agent blocks now
        self.returns = np.zeros((g, n))  # undiscounted, for the log

    def _blocked(self) -> np.ndarray:
        return np.stack([b.counts(p) for b, p in zip(self.blocking, self.env.pos)])

    @torch.no_grad()
    def segment(self, net: PicoNet, rng: np.random.Generator) -> Segment:
        env, cfg = self.env, self.cfg
        g, n = env.batch, env.n_agents
        h0, c0 = self.h, self.c
        cols = {k: [] for k in ("obs", "gv", "routing", "action", "reward", "alive", "ended", "valid",
                                "support", "blocking", "on_goal")}
        h, c = h0.reshape(g * n, -1), c0.reshape(g * n, -1)
        for _ in range(cfg.rollout):
            if env.done.all():
                break
            obs, gv = env.observe()
            feats, prio, msg, h, c = net.encode(torch.from_numpy(obs.reshape((g * n,) + obs.shape[2:])),
                                                torch.from_numpy(gv.reshape(g * n, 3)), h, c)
            self.state = cbrp.elect(self.state, prio.double().numpy().reshape(g, n), env.pos, cfg.cbrp)
            w = cbrp.routing_weights(self.state, env.pos, cfg.cbrp)
            received = torch.matmul(torch.from_numpy(w).float(), msg.reshape(g, n, -1)).reshape(g * n, -1)
            logits = net.act(feats, received).reshape(g, n, -1)
            valid = valid_actions(obs)
            support = valid if cfg.sample_valid_only else np.ones_like(valid)
            action = sample_actions(logits, support, rng)
            alive = ~env.done
            blocked_before, on_goal_before = self.blocked > 0, env.on_goal
            ev = env.step(action)
            self.blocked = self._blocked()
            r = rewards(ev, env.on_goal, self.blocked, cfg.rewards, finished=env.success & alive) * alive[:, None]
            self.returns += r
            for k, v in (("obs", obs), ("gv", gv), ("routing", w), ("action", action), ("reward", r),
                         ("alive", np.broadcast_to(alive[:, None], (g, n))), ("ended", alive & env.done),
                         ("valid", valid), ("support", support), ("blocking", blocked_before), ("on_goal", on_goal_before)):
                cols[k].append(v)
        self.h, self.c = h.reshape(g, n, -1), c.reshape(g, n, -1)
        # Bootstrap from the value of the state after the segment, for the episodes still running.
        boot = np.zeros((g, n))
        if not env.done.all():
            obs, gv = env.observe()
            feats = net.encode(torch.from_numpy(obs.reshape((g * n,) + obs.shape[2:])),
                               torch.from_numpy(gv.reshape(g * n, 3)), h, c)[0]
            boot = net.heads(feats)[2].double().numpy().reshape(g, n) * ~env.done[:, None]
        st = lambda k, dt: np.ascontiguousarray(np.stack(cols[k]), dtype=dt)
        return Segment(torch.from_numpy(st("obs", np.float32)), torch.from_numpy(st("gv", np.float32)),
                       torch.from_numpy(st("routing", np.float32)), torch.from_numpy(st("action", np.int64)),
                       st("reward", np.float64), st("alive", np.float64), st("ended", bool), st("valid", bool),
                       st("support", bool), st("blocking", np.float32), st("on_goal", np.float32), h0, c0, boot)


def discounted_returns(reward: np.ndarray, ended: np.ndarray, bootstrap: np.ndarray, gamma: float) -> np.ndarray:
    """reward (T,G,N), ended (T,G) (the episode ended on that step), bootstrap (G,N) -> (T,G,N)
    n-step returns R_t = r_t + gamma * R_{t+1}, cut where an episode ended."""
    out = np.zeros_like(reward, dtype=np.float64)
    ret = np.asarray(bootstrap, np.float64)
    for t in range(len(reward) - 1, -1, -1):
        ret = reward[t] + gamma * ret * ~ended[t][:, None]
        out[t] = ret
    return out


def segment_loss(net: PicoNet, seg: Segment, cfg: RLConfig, policy_on: bool = True) -> tuple[torch.Tensor, dict]:
    out = net(seg.obs, seg.goal_vec, seg.routing, seg.h0, seg.c0)
    if cfg.critic_detach:
        out["value"] = net.heads(out["features"].detach())[2]
    m = torch.from_numpy(seg.alive).float()
    mean = lambda x: (x * m).sum() / m.sum().clamp_min(1.0)
    valid, support = torch.from_numpy(seg.valid), torch.from_numpy(seg.support)
    logp = torch.log_softmax(out["policy"].masked_fill(~support, float("-inf")), -1)
    logp_a = logp.gather(-1, seg.action.unsqueeze(-1)).squeeze(-1)
    # Actions outside the support have logp = -inf and probability 0: their terms are 0 (and so are their gradients).
    entropy = -(logp.exp() * logp.masked_fill(~support, 0.0)).sum(-1)
    ret = torch.from_numpy(discounted_returns(seg.reward, seg.ended, seg.bootstrap, cfg.gamma)).float()
    adv = (ret - out["value"]).detach()
    if cfg.normalize_advantages:
        mu = mean(adv)
        adv = (adv - mu) / mean((adv - mu) ** 2).sqrt().clamp_min(1e-6)
    terms = {
        "policy": mean(-logp_a * adv),
        "value": mean((ret - out["value"]) ** 2),
        "entropy": mean(entropy),
        "valid_bce": mean(F.binary_cross_entropy_with_logits(out["policy"], valid.float(), reduction="none").mean(-1)),
        "blocking_bce": mean(F.binary_cross_entropy_with_logits(out["blocking"], torch.from_numpy(seg.blocking),
                                                                reduction="none")),
        "on_goal_bce": mean(F.binary_cross_entropy_with_logits(out["on_goal"], torch.from_numpy(seg.on_goal),
                                                               reduction="none")),
    }
    loss = (cfg.value_coef * terms["value"] + cfg.valid_coef * terms["valid_bce"]
            + cfg.blocking_coef * terms["blocking_bce"] + cfg.on_goal_coef * terms["on_goal_bce"])
    if policy_on:
        loss = loss + terms["policy"] - cfg.entropy_coef * terms["entropy"]
    return loss, {"loss": float(loss.detach()), **{k: float(v.detach()) for k, v in terms.items()},
                  "mean_return": float(mean(ret)), "agent_steps": float(m.sum())}


# ---- the loop ------------------------------------------------------------------------------------------


def train_rl(out, cfg: RLConfig, init=None, data_dirs=(), resume: bool = False, progress: bool = True,
             net_cfg: NetConfig | None = None) -> dict:
    """RL into `out` (checkpoint.pt, log.jsonl) from the weights of checkpoint `init` (or a fresh
    network of `net_cfg`); `data_dirs`: ODrM* data for the imitation batches. Returns the card."""
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / "checkpoint.pt"
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    source = ckpt_path if resume else init
    ck = None
    if resume and not ckpt_path.is_file():
        raise FileNotFoundError(f"--resume: no checkpoint at {ckpt_path}")
    if source is not None:
        ck = torch.load(source, map_location="cpu", weights_only=False)
        net_cfg = NetConfig.from_dict(ck["config"])
    net = PicoNet(net_cfg or NetConfig())
    if net.cfg.in_channels != 4:
        raise ValueError("pico train rl: the RL stage takes the paper's 4 observation channels only "
                         f"(this network takes {net.cfg.in_channels})")
    target = copy.deepcopy(net).requires_grad_(False)
    if ck is not None:
        net.load_state_dict(ck["model"])
        target.load_state_dict(ck.get("target", ck["model"]))
    optim = torch.optim.NAdam(net.parameters(), lr=cfg.lr)
    step, elapsed, samples, batches = 0, 0.0, 0.0, 0
    if resume:
        optim.load_state_dict(ck["optim"])
        step, elapsed, samples = ck["step"], ck["elapsed_s"], ck["samples"]
        batches = ck.get("rl_batches", 0)
        rng.bit_generator.state = ck["rng"]
    episodes = [e for d in data_dirs for e in load_dir(d)]
    datagen = {str(d): json.loads((Path(d) / "datagen.json").read_text())
               for d in data_dirs if (Path(d) / "datagen.json").is_file()}
    il_cfg = cfg.il_config(net.cfg)
    batcher = Batcher(episodes, cfg.agents_per_batch, rng) if episodes and cfg.il_prob > 0 else None
    il_steps = ck.get("il_steps", 0) if resume else 0

    def il_step():
        nonlocal il_steps
        il_steps += 1
        ema_update(target, net, cfg.ema)

    def frac():
        return budget_fraction(cfg, elapsed, step)

    def save():
        card = {"seed": cfg.seed, "stage": "rl", "init": str(init) if init else None,
                "data": {"paths": [str(d) for d in data_dirs], "episodes": len(episodes), "datagen": datagen},
                "rl": json.loads(json.dumps(asdict(cfg), default=_json_default)),
                "train_wall_time_s": round(elapsed, 1), "optimizer_steps": step, "rl_batches": batches,
                "il_optimizer_steps": il_steps, "agent_steps_seen": int(samples)}
        state = {"config": net.cfg.to_dict(), "model": net.state_dict(), "target": target.state_dict(),
                 "optim": optim.state_dict(), "step": step, "elapsed_s": elapsed, "samples": samples,
                 "rl_batches": batches, "il_steps": il_steps, "rng": rng.bit_generator.state,
                 "card": json.loads(json.dumps(card, default=_json_default))}
        tmp = ckpt_path.with_suffix(".tmp")
        torch.save(state, tmp)
        tmp.replace(ckpt_path)
        return state["card"]

    log = open(out / "log.jsonl", "a")
    write = lambda row: (log.write(json.dumps(row, default=_json_default) + "\n"), log.flush())
    bar = tqdm(total=100, unit="%", desc="train rl", disable=not progress,
               bar_format="{l_bar}{bar}| {n:.0f}/{total}% [{elapsed}<{remaining}{postfix}]")
    t0 = time.perf_counter() - elapsed
    last_ckpt = time.perf_counter()
    with _Stop() as stop:
        while frac() < 1.0 and not stop.flag:
            env = BatchEnv(sample_batch(cfg, rng), rules="pico", max_steps=cfg.max_steps)
            runner = Runner(env, cfg, net.cfg.hidden)
            while not env.done.all() and frac() < 1.0 and not stop.flag:
                seg = runner.segment(net, rng)
                for gr in optim.param_groups:
                    gr["lr"] = _lr(cfg, frac())
                loss, m = segment_loss(net, seg, cfg, policy_on=step >= cfg.critic_warmup)
                optim.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_clip)
                optim.step()
                ema_update(target, net, cfg.ema)
                step += 1
                samples += m["agent_steps"]
                elapsed = time.perf_counter() - t0
                write({"split": "rl", "step": step, "elapsed_s": round(elapsed, 1), "t": env.t,
                       "n_agents": env.n_agents, **{k: round(v, 5) for k, v in m.items()}})
                bar.n = min(100.0, 100 * frac())
                bar.set_postfix(ret=f"{m['mean_return']:.2f}", ent=f"{m['entropy']:.2f}", n=env.n_agents)
                bar.refresh()
            batches += 1
            write({"split": "episode", "step": step, "elapsed_s": round(elapsed, 1), "n_agents": env.n_agents,
                   "size": env.grid.shape[1], "success": float(env.success.mean()), "t": env.t,
                   "on_goal": float(env.on_goal.mean()), "return": float(runner.returns.mean())})
            if batcher is not None and rng.random() < cfg.il_prob and not stop.flag:
                mi = run_batch(net, target, make_batch(batcher.sample(), net.cfg.fov), il_cfg, optim, il_step)
                elapsed = time.perf_counter() - t0
                write({"split": "il", "step": step, "elapsed_s": round(elapsed, 1),
                       **{k: round(v, 5) for k, v in mi.items()}})
            if time.perf_counter() - last_ckpt >= cfg.checkpoint_every_s:
                save()
                last_ckpt = time.perf_counter()
    bar.close()
    card = save()
    log.close()
    card["interrupted"] = stop.flag
    return card
