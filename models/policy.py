"""The one PICO policy pipeline, batched (`pico eval`) and per agent (the ROS agent nodes).

Each tick, for every agent:
  1. observe (sim.observe: 4 FOV channels + goal vector; for a model with NetConfig.in_channels
     8 or 9 also the heuristic channels of the agent's BFS distance map of the known map);
  2. encode -> features, priority, message (the LSTM state carries over between ticks);
  3. CBRP election on the priorities (models.cbrp; the role state carries over);
  4. CBRP routing: heads broadcast the mean message of their view, every agent averages what it
     received (its own message if nothing came);
  5. act(features, received) -> 5 logits -> greedy argmax, optionally masked to the valid actions
     (not into an obstacle, out of the map or onto another agent, read from the observation);
     optionally (`unstick` K > 0) an agent off its goal that has not moved for K ticks takes its
     best valid move instead of staying (then its count starts again);
  6. optionally (`coordinate`) one more exchange among the agents in view: every agent announces
     the move it chose and its priority, and a move that would not surely go through under the
     `pico` rules becomes "stay" (sim.coordinate; decentralised, no move collides); with
     `yield_after` K an agent on its goal steps aside when a neighbour has waited K ticks off its
     goal, and `goal_bias` ranks the moves by logit minus beta * the distance to go (from the
     agent's own distance map of the known map, which `learn_distance` raises where the agent
     gets stuck: LRTA*'s update, sim.distance.learn_distance; with `highways` that map is the
     guided distance, with `lanes` also in open space, and a move ranks by its cost plus the
     distance from where it leads);
  7. or (`shield`) the joint action is chosen from all agents' logits by the collision
     shield (sim.pibt: PIBT, ranking moves by logit minus beta * the distance to go).

`PicoPolicy` runs this for a whole BatchEnv; `AgentPolicy` is the same steps for one agent, split
where a decentralised agent has to talk (beacons, broadcasts). A test shows both give the same
actions. Priorities: "learned" uses the network's priority logit (the same order as its sigmoid,
with fewer float ties); "heuristic" is the paper's PICO-heuristic ablation, p = -mh_t / mh_0 with
mh the Manhattan distance to the goal (mh_0 taken as >= 1), exact ties broken by a random key drawn
per agent at reset (the paper picks one of the tied agents at random).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import torch

from sim import coordinate, push
from sim.actions import DELTAS
from sim.distance import against_penalty, distance_maps, learn_distance, move_costs, next_cell_distance
from sim.observe import N_CHANNELS as N_BASE
from sim.observe import AGENTS, OBSTACLES, heuristic_channels, heuristic_maps, observe, with_heuristic
from sim.pibt import Shield
from sim.settings import Settings, from_mapping

from . import cbrp
from .ablation import DRAWS, Ablation, agent_seeds, distance_scores, draw, generators_of
from .cbrp import Beacon, CBRPConfig
from .export import LoadedModel, load_model

DEFAULT_MODEL = Path(__file__).resolve().parent / "pico_default.pt"
PRIORITIES = ("learned", "heuristic")
_TIE_EPS = 1e-9  # far below the smallest gap between distinct -mh_t/mh_0 values on maps < 1000 cells a side


@dataclass(frozen=True)
class PolicyConfig:
    cbrp: CBRPConfig = field(default_factory=CBRPConfig)
    priority: str = "learned"  # or "heuristic"
    # How each agent picks its move (masking, unstick, shield, coordination and its rules): one
    # home for them all, with the named presets and the flags derived from it (sim.settings).
    settings: Settings = field(default_factory=Settings)
    # the step rules the agents' claims settle their moves for (sim.rules; sim.coordinate): under
    # `simultaneous` an agent may follow any agent that leaves its cell, under `pico` a lower id
    rules: str = "pico"

    def __post_init__(self):
        if self.priority not in PRIORITIES:
            raise ValueError(f"PolicyConfig.priority must be one of {PRIORITIES}, got {self.priority!r}")
        coordinate.follows_any(self.rules)  # a clear error for an unknown name
        if not isinstance(self.settings, Settings):
            raise ValueError(f"PolicyConfig.settings must be a sim.settings.Settings, got {self.settings!r}")


def valid_actions(obs: np.ndarray) -> np.ndarray:
    """obs (..., 4, f, f) -> (..., 5) bool: the move's target cell holds no obstacle (out of the
    map counts as one) and no agent; staying is always valid."""
    r = obs.shape[-1] // 2
    cells = [(r + dr, r + dc) for dr, dc in DELTAS.tolist()]
    blocked = np.stack([(obs[..., OBSTACLES, i, j] > 0) | (obs[..., AGENTS, i, j] > 0) for i, j in cells], -1)
    blocked[..., 0] = False
    return ~blocked


def manhattan(pos: np.ndarray, goals: np.ndarray) -> np.ndarray:
    return np.abs(np.asarray(pos, np.int64) - np.asarray(goals, np.int64)).sum(-1)


def heuristic_priority(mh_t, mh_0, tie_key) -> np.ndarray:
    """-mh_t / max(mh_0, 1) plus a tiny random tie key in [0, 1): for equal mh_t the agent that
    started farther leads, exact ties go to the larger key."""
    return -np.asarray(mh_t, np.float64) / np.maximum(mh_0, 1) + _TIE_EPS * np.asarray(tie_key, np.float64)


def reset_draws(cfg: PolicyConfig, rng: np.random.Generator, b: int, n: int):
    """What PicoPolicy.reset draws from an episode's Generator, in its order: the heuristic
    priority's tie keys (B, N), then each agent's seed for its per-tick draws (B, N) int64, None
    when the settings draw nothing (models.ablation). `pico run --lifelong` hands the seeds to its
    ROS agents (AgentConfig.draw_seed), so that they draw what `pico eval` draws."""
    tie = rng.random((b, n)) if cfg.priority == "heuristic" else np.zeros((b, n))
    drawing = Ablation(cfg.settings.ablation).random or bool(cfg.settings.priority_noise)
    return tie, agent_seeds(rng, (b, n)) if drawing else None


def choose_actions(logits: torch.Tensor, obs: np.ndarray, mask: bool, stuck: np.ndarray | None = None) -> np.ndarray:
    """logits (K, 5), obs (K, 4, f, f) -> (K,) actions: the argmax (over the valid actions if
    `mask`); agents flagged in `stuck` (K,) (stuck or yielding) take their best valid move other
    than staying, and stay if they have none."""
    lg = logits
    if mask or (stuck is not None and stuck.any()):
        valid = torch.from_numpy(valid_actions(obs).reshape(logits.shape))
    if mask:
        lg = lg.masked_fill(~valid, float("-inf"))
    act = lg.argmax(-1).numpy().astype(np.int64)
    if stuck is not None and stuck.any():
        moves = valid.clone()
        moves[:, 0] = False
        forced = logits.masked_fill(~moves, float("-inf")).argmax(-1).numpy()
        act = np.where(stuck & moves.any(-1).numpy(), forced, act)
    return act


def still_update(still, prev_pos, pos) -> np.ndarray:
    """Counts of ticks without moving, one tick on: +1 where the agent is where it was, else 0."""
    return np.where((np.asarray(pos) == prev_pos).all(-1), np.asarray(still) + 1, 0)


def stuck_agents(still, prev_pos, pos, goals, after: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ticks-without-moving counts, for any batch shape, updated with this tick's positions ->
    (stuck: off the goal and not moved for `after` ticks (Settings.unstick; none if after is
    0), the new counts, restarted for the stuck agents, and the waiting ticks the agents announce
    (Settings.yield_after: the counts before the restart, 0 on the goal))."""
    pos = np.asarray(pos)
    still = still_update(still, prev_pos, pos)
    on_goal = (pos == np.asarray(goals)).all(-1)
    stuck = (still >= after) & ~on_goal if after else np.zeros(still.shape, dtype=bool)
    return stuck, np.where(stuck, 0, still), coordinate.waiting(still, on_goal)


def push_scores(scores: np.ndarray, forced, busy=None) -> np.ndarray:
    """(..., 5) move scores -> what an agent announces for sim.push: float32 (as its message
    carries them), staying never (-inf) for a forced agent, nothing but staying for one in a late
    move (sim.delays; it claims to stay)."""
    s = np.asarray(scores, np.float32).astype(np.float64)
    if forced is not None:
        s[..., 0] = np.where(forced, -np.inf, s[..., 0])
    if busy is not None:
        s[..., 1:] = np.where(np.asarray(busy)[..., None], -np.inf, s[..., 1:])
        s[..., 0] = np.where(busy, 0.0, s[..., 0])
    return s


def drop_blocked(actions: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """(K,) actions -> the moves into an obstacle or off the map (read from the observations
    (K, 4, f, f)) replaced by staying: what an agent claims (sim.coordinate)."""
    f = obs.shape[-1] // 2
    act = np.asarray(actions, dtype=np.int64)
    blocked = obs[np.arange(len(act)), OBSTACLES, f + DELTAS[act, 0], f + DELTAS[act, 1]] > 0
    return np.where(blocked, 0, act)


def _resolve(model) -> LoadedModel:
    if isinstance(model, LoadedModel):
        return model
    path = Path(model) if model else DEFAULT_MODEL
    if not path.is_file():
        raise FileNotFoundError(f"PICO model {path} not found: pass --model FILE, or write one with "
                                "`pico export --checkpoint CKPT` (or --random-init for an untrained one)")
    return load_model(path)


class PicoPolicy:
    """The pipeline for a BatchEnv: `reset(env, rng)`, then `act(env, rng) -> (B, N)` per tick.

    `model` is a LoadedModel or a path (None: models/pico_default.pt). After each act, `state`
    holds the CBRP state and `last` the tick's priorities, messages, received messages and logits
    (of the episodes in `last["rows"]`, None: all)."""

    def __init__(self, model=None, cfg: PolicyConfig = PolicyConfig()):
        self.model = _resolve(model)
        self.cfg = cfg
        self.ablation = Ablation(cfg.settings.ablation)  # what decides (models.ablation)
        self.state: cbrp.CBRPState | None = None
        self.last: dict = {}
        self.explore = None  # training only (models.fleet_rl.Explorer): sampled moves, noisy priorities

    def reset(self, env, rng: np.random.Generator):
        if env.rules != self.cfg.rules:
            raise ValueError(f"the policy settles moves for the {self.cfg.rules!r} step rules, the episodes "
                             f"run under {env.rules!r} (PolicyConfig.rules; pico eval's --rules sets both)")
        b, n = env.batch, env.n_agents
        hs = self.model.hidden_size
        self.h = torch.zeros(b * n, hs)
        self.c = torch.zeros(b * n, hs)
        self.state = cbrp.initial_state(b, n, self.cfg.cbrp)
        self.mh0 = manhattan(env.pos, env.goals)
        self.tie_key, seeds = reset_draws(self.cfg, rng, b, n)
        # Settings.unstick: ticks without moving; the first tick compares the start with itself
        self.still = np.full((b, n), -1, dtype=np.int64)
        self.prev_pos = np.array(env.pos, dtype=np.int64)
        self.grid = np.asarray(env.grid, dtype=bool)
        self.asked = np.zeros((b, n), dtype=bool)  # Settings.make_way, from the last tick's claims
        # Settings.goal_bias and the distance-ranked ablations: each agent's own distance map
        # (B, N, H, W); the heuristic channels (models taking them) come from the BFS maps, the
        # network's input as trained, whatever Settings.highways makes of the agents' own maps
        hc = heuristic_channels(self.model.config.in_channels)
        need_dist = bool(self.cfg.settings.goal_bias) or not self.ablation.network_moves
        hw, ln = self.cfg.settings.highways, self.cfg.settings.lanes
        static = ([distance_maps(g, gl) for g, gl in zip(env.grid, env.goals)]
                  if (need_dist and not hw) or hc else None)
        self.costs = np.stack([move_costs(g, hw, ln) for g in env.grid]) if need_dist and hw else None
        self.dist = None
        if need_dist:
            self.dist = np.stack(static if not hw else [distance_maps(g, gl, hw, ln, c)
                                                         for g, gl, c in zip(env.grid, env.goals, self.costs)])
        self.heur = (np.stack([heuristic_maps(g, d, env.fov, hc) for g, d in zip(env.grid, static)])
                     if hc else None)
        self.gens = None if seeds is None else generators_of(seeds)
        self.shield = None
        if self.cfg.settings.shield:
            self.shield = Shield(self.cfg.settings.shield_config())
            self.shield.reset(env.grid, env.goals, env.rules)
        self.goals = np.array(env.goals, dtype=np.int64)

    def follow_goals(self, grid, pos, goals) -> None:
        """Lifelong runs (sim.lifelong): the agents whose goal differs from the one this policy
        knows got a new one. Their distance map (goal_bias, learnt distances dropped) and the
        heuristic's mh_0 (from where the agent stands now) start again for it; the LSTM memory,
        CBRP role and waiting counts carry on, as AgentPolicy.set_goal does."""
        goals = np.asarray(goals, dtype=np.int64)
        changed = (goals != self.goals).any(-1)
        if not changed.any():
            return
        bs, ids = np.nonzero(changed)
        self.goals[bs, ids] = goals[bs, ids]
        self.mh0[bs, ids] = manhattan(np.asarray(pos)[bs, ids], goals[bs, ids])
        if self.dist is not None:
            for b in np.unique(bs):
                a = ids[bs == b]
                self.dist[b, a] = distance_maps(grid[b], goals[b, a], self.cfg.settings.highways,
                                                self.cfg.settings.lanes, None if self.costs is None else self.costs[b])
        if self.shield is not None:
            self.shield.follow_goals(goals)

    def act(self, env, rng: np.random.Generator) -> np.ndarray:
        """(B, N) actions for the env's state. Finished episodes are not computed (the env
        ignores their actions; they get 0); every episode's own pipeline is independent of the others."""
        self.follow_goals(env.grid, env.pos, env.goals)
        live = np.flatnonzero(~env.done)
        busy = getattr(env, "busy", None)  # agents in a late move (sim.delays) claim to stay
        if len(live) == env.batch:
            obs, goal_vec = env.observe()
            return self._shielded(self.step(obs, goal_vec, env.pos, env.goals, busy=busy), env.pos, None)
        actions = np.zeros((env.batch, env.n_agents), dtype=np.int64)
        if len(live):
            obs, goal_vec = observe(env.grid[live], env.pos[live], env.goals[live], env.fov)
            greedy = self.step(obs, goal_vec, env.pos[live], env.goals[live], rows=live,
                               busy=None if busy is None else busy[live])
            actions[live] = self._shielded(greedy, env.pos[live], live)
        return actions

    def _shielded(self, greedy: np.ndarray, pos: np.ndarray, rows) -> np.ndarray:
        """Settings.shield: the joint action from this tick's logits (else the greedy one)."""
        if self.shield is None:
            return greedy
        last = self.last
        return self.shield.actions(pos, last["logits"], last["priority"], last["stuck"], rows)

    def step(self, obs: np.ndarray, goal_vec: np.ndarray, pos: np.ndarray, goals: np.ndarray,
             rows: np.ndarray | None = None, busy: np.ndarray | None = None) -> np.ndarray:
        """The tick from observations: obs (B,N,4,f,f), goal_vec (B,N,3), pos/goals (B,N,2).
        rows: which episodes of the batch these are (None: all of them, in order). busy (B,N):
        agents in a late move (sim.delays), which claim to stay (with `coordinate`)."""
        if self.state is None:
            raise RuntimeError("PicoPolicy.step before reset")
        b, n = pos.shape[:2]
        full = rows is None
        hs = self.model.hidden_size
        h = self.h if full else self.h.view(-1, n, hs)[rows].reshape(b * n, hs)
        c = self.c if full else self.c.view(-1, n, hs)[rows].reshape(b * n, hs)
        state = self.state if full else cbrp.CBRPState(self.state.role[rows], self.state.wait[rows],
                                                       self.state.head[rows])
        if self.heur is not None and obs.shape[2] == N_BASE:
            obs = with_heuristic(obs, self.heur if full else self.heur[rows], pos, obs.shape[-1])
        stuck, wait = self._stuck(pos, goals, slice(None) if full else rows) if self.cfg.settings.tracks_still else (None, None)
        ab = self.ablation
        noise = self.cfg.settings.priority_noise
        draws = draw(self.gens if full else self.gens[rows]) if ab.random or noise else None
        m = self.model.module
        with torch.inference_mode():
            if ab.uses_network:
                feats, prio, msg, h, c = m.encode(
                    torch.from_numpy(obs.reshape((b * n,) + obs.shape[2:])),
                    torch.from_numpy(goal_vec.reshape(b * n, 3)), h, c)
                messages = msg.numpy().reshape(b, n, -1)
            else:
                messages = np.zeros((b, n, self.model.message_size), np.float32)
            if not ab.learned_priority:
                p = draws[..., 0]
            elif self.cfg.priority == "learned":
                p = prio.numpy().astype(np.float64).reshape(b, n)
            else:
                mh0, key = (self.mh0, self.tie_key) if full else (self.mh0[rows], self.tie_key[rows])
                p = heuristic_priority(manhattan(pos, goals), mh0, key)
            if noise and ab.learned_priority:
                p = p + noise * draws[..., 0]
            if self.explore is not None:
                p = self.explore.priority(p, rows)
            state = cbrp.elect(state, p, pos, self.cfg.cbrp)
            received = cbrp.route(state, messages, pos, self.cfg.cbrp)
            if not ab.messages:
                received = np.zeros_like(received)
            if ab.network_moves:
                logits = m.act(feats, torch.from_numpy(received.reshape(b * n, -1)))
            else:
                logits = torch.zeros(b * n, len(DELTAS))
            if full:
                self.h, self.c, self.state = h, c, state
            else:  # (inside inference mode: self.h may be an inference tensor)
                self.h.view(-1, n, hs)[rows] = h.view(b, n, hs)
                self.c.view(-1, n, hs)[rows] = c.view(b, n, hs)
                for k in ("role", "wait", "head"):
                    getattr(self.state, k)[rows] = getattr(state, k)
        self.last = {"rows": rows, "stuck": stuck, "priority": p, "message": messages, "received": received,
                     "logits": logits.numpy().reshape(b, n, -1)}
        scores = logits
        if self.dist is not None:
            dist = self.dist if full else self.dist[rows]
            pen = None if self.costs is None else against_penalty(self.costs if full else self.costs[rows], pos)
            if self.cfg.settings.learn_distance:
                nd = learn_distance(dist, pos, valid_actions(obs), (pos == goals).all(-1), pen)
                if not full:  # (a copy for a subset of rows: written back)
                    self.dist[rows] = dist
            else:
                nd = next_cell_distance(dist, pos, pen)
            if not ab.network_moves:
                scores = torch.from_numpy(distance_scores(nd, draws[..., 1:]).reshape(b * n, -1))
            elif self.cfg.settings.goal_bias:
                scores = logits - torch.from_numpy(self.cfg.settings.goal_bias * nd.reshape(b * n, -1))
        forced = stuck
        if self.cfg.settings.yield_after:
            forced = stuck | coordinate.yielders(pos, (pos == goals).all(-1), wait, self.cfg.settings.yield_after)
        if self.cfg.settings.make_way:
            asked = self.asked if full else self.asked[rows]
            forced = asked if forced is None else forced | asked
        flat_obs = obs.reshape((b * n,) + obs.shape[2:])
        forced_flat = None if forced is None else forced.ravel()
        if self.cfg.settings.push and self.explore is None:
            act = self._pushed(scores, forced, busy, pos, goals, p, rows)
            if self.cfg.settings.push_crowd:  # PIBT's move only in a crowd, else the agent's own
                own = choose_actions(scores, flat_obs, self.cfg.settings.mask, forced_flat)
                act = np.where(push.crowded(pos, self.cfg.settings.push_crowd).ravel(), act, own)
        elif self.explore is None:
            act = choose_actions(scores, flat_obs, self.cfg.settings.mask, forced_flat)
        else:
            act = self.explore.actions(logits, scores, flat_obs, self.cfg.settings.mask, forced_flat, feats,
                                       received, rows, n)
        if not self.cfg.settings.coordinate:
            return act.reshape(b, n)
        claims = drop_blocked(act, flat_obs).reshape(b, n)
        if busy is not None:
            claims = np.where(busy, 0, claims)
        settled = coordinate.resolve(self.grid if full else self.grid[rows], pos, claims, p, rules=self.cfg.rules)
        self.last["claims"] = claims  # (B, N) the moves claimed, before the claim round
        if self.cfg.settings.make_way:
            self.asked[slice(None) if full else rows] = coordinate.asked(pos, claims, settled, p)
        return settled

    def _pushed(self, scores, forced, busy, pos, goals, p, rows) -> np.ndarray:
        """Settings.push: each agent's move of PIBT over the agents in its view (sim.push), the
        forced ones (stuck, yielding, asked) ranking staying last, those in a late move staying."""
        s = push_scores(scores.numpy().reshape(pos.shape[:2] + (-1,)), forced, busy)
        grid = self.grid if rows is None else self.grid[rows]
        return push.plan(grid, pos, s, p, push.off_goal(pos, goals), self.cfg.rules).ravel()

    def _stuck(self, pos, goals, rows) -> tuple[np.ndarray, np.ndarray]:
        """Settings.unstick / yield_after: which agents of these episodes take a forced move
        this tick, and the waiting ticks they announce."""
        stuck, self.still[rows], wait = stuck_agents(self.still[rows], self.prev_pos[rows], pos, goals,
                                                     self.cfg.settings.unstick)
        self.prev_pos[rows] = pos
        return stuck, wait


class AgentPolicy:
    """The same pipeline for one agent, in the order a decentralised agent runs it each tick:

        prio, msg = agent.encode(obs, goal_vec, pos, goal)   # then announce agent.beacon(), msg
        agent.elect(beacons)                                 # once per CBRP round
        if agent.is_head: send agent.broadcast(inbox)        # inbox: (id, pos, message) heard
        action = agent.decide(broadcasts)                    # broadcasts: (head id, pos, vector)

    `beacon()` must be announced at the start of each round (it carries the role before it).
    With an ablation (Settings.ablation, models.ablation) that leaves out the network's outputs,
    encode() and choose() ignore them (given or not), so a host that batches the network runs it.
    """

    def __init__(self, model, agent_id: int, cfg: PolicyConfig = PolicyConfig()):
        self.model = _resolve(model)
        self.cfg = cfg
        self.ablation = Ablation(cfg.settings.ablation)
        self.agent_id = int(agent_id)
        self.grid = None  # the static map (set_map), for goal_bias and the heuristic channels
        self.heur = None  # the heuristic channels of the map (models taking them), made when first needed
        self.heur_channels = heuristic_channels(self.model.config.in_channels)

    def reset(self, start, goal, tie_key: float = 0.0, rng: np.random.Generator | None = None):
        """start/goal (row, col); tie_key: the agent's random key for heuristic-priority ties;
        rng: this agent's Generator for the ablations' draws (None: seeded by the agent id)."""
        self.rng = rng if rng is not None else np.random.default_rng(self.agent_id)
        hs = self.model.hidden_size
        self.h, self.c = torch.zeros(1, hs), torch.zeros(1, hs)
        self.state = cbrp.AgentState(self.agent_id, role=self.cfg.cbrp.initial_role)
        self.start = tuple(int(v) for v in start)
        self.mh0 = int(manhattan(start, goal))
        self.tie_key = float(tie_key)
        self.pos = tuple(int(v) for v in start)
        self.still, self.prev_pos = -1, np.array(self.pos)  # Settings.unstick (as in PicoPolicy)
        self._tick = None
        self.goal = tuple(int(v) for v in goal)
        self.dist = None  # Settings.goal_bias: this agent's distance map, made when first needed
        self.costs = None  # Settings.highways: the map's move costs (sim.distance.move_costs), made once for its errands
        self.asked = False  # Settings.make_way, from the last tick's claims

    def set_map(self, grid) -> None:
        """The static map (H, W) bool or None, for Settings.goal_bias (kept over episodes)."""
        self.grid = None if grid is None else np.asarray(grid, dtype=bool)
        self.dist = self.heur = self.costs = None

    def set_goal(self, goal, pos=None) -> None:
        """The episode's goal, when it was not known at reset (the heuristic priority's mh_0 and
        goal_bias's distance map depend on it; encode takes the goal every tick). pos: where the
        agent stands, for a lifelong run's next errand (mh_0 from there, as PicoPolicy.follow_goals);
        None: from the episode's start."""
        self.mh0 = int(manhattan(self.start if pos is None else pos, goal))
        self.goal = tuple(int(v) for v in goal)
        self.dist = self.heur = None

    def observation(self, obs: np.ndarray, pos) -> np.ndarray:
        """obs (4,f,f) as the sim sends it -> what this agent's model takes: for a model with the
        heuristic channels (NetConfig.in_channels 8 or 9) they are appended, from the agent's own
        map and goal (sim.observe.heuristic_maps, as PicoPolicy does); all zero while the map is
        unknown (flagged: no_map)."""
        obs = np.asarray(obs, np.float32)
        if not self.heur_channels or obs.shape[0] != N_BASE:
            return obs
        f = obs.shape[-1]
        if self.grid is None:
            return np.concatenate([obs, np.zeros((self.heur_channels, f, f), np.float32)])
        if self.heur is None or self.heur.shape[-1] != self.grid.shape[1] + 2 * (f // 2):
            static = distance_maps(self.grid, np.array([self.goal]))
            self.heur = heuristic_maps(self.grid, static, f, self.heur_channels)[0]
        return with_heuristic(obs, self.heur, np.asarray(pos), f)

    def memory(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The LSTM state (h, c) the next encode starts from."""
        return self.h, self.c

    def encode(self, obs: np.ndarray, goal_vec: np.ndarray, pos, goal, encoded=None) -> tuple[float, np.ndarray]:
        """obs (4,f,f), goal_vec (3,) of this agent at `pos` -> (priority, message (M,)).
        encoded: the module's encode outputs for exactly these inputs and memory(), computed in a
        batch with other agents (pico_ros.batching.BatchingModule); None computes them here.
        (encode_many of this agent alone.)"""
        return encode_many([self], [(obs, goal_vec, pos, goal, encoded)])[0]

    @property
    def is_head(self) -> bool:
        return self.state.role == cbrp.HEAD

    def beacon(self) -> Beacon:
        return Beacon(self.agent_id, self._tick["priority"], self.pos, self.state.role)

    def elect(self, beacons: Iterable[Beacon]) -> cbrp.AgentState:
        """One CBRP round on the beacons heard (call cfg.cbrp.rounds_per_step times per tick)."""
        self.state = cbrp.elect_one(self.state, self._tick["priority"], self.pos, beacons, self.cfg.cbrp)
        return self.state

    def broadcast(self, inbox: Iterable[tuple[int, Sequence[int], np.ndarray]]) -> np.ndarray:
        """What this head sends: the mean of its own message and those of the agents in view."""
        if not self.is_head:
            raise RuntimeError(f"agent {self.agent_id} is not a head; only heads broadcast")
        return cbrp.broadcast_one(self.agent_id, self.pos, self._tick["message"], inbox, self.cfg.cbrp)

    def receive(self, broadcasts: Iterable[tuple[int, Sequence[int], np.ndarray]]) -> np.ndarray:
        """The message the policy head gets from the broadcasts heard (a head includes its own)."""
        received = cbrp.receive_one(self.agent_id, self.pos, self._tick["message"], broadcasts, self.cfg.cbrp)
        self._tick["received"] = received if self.ablation.messages else np.zeros_like(received)
        return self._tick["received"]

    def act_inputs(self) -> tuple[torch.Tensor, np.ndarray]:
        """(features (1, H), received (M,)) of this tick, for a host that batches act()."""
        return self._tick["features"], self._tick["received"]

    @property
    def stuck(self) -> bool:
        """Whether this tick's action is a forced move (Settings.unstick)."""
        return self._tick["stuck"]

    @property
    def no_map(self) -> bool:
        """Whether this tick's choice needed the map for goal_bias and had none (chosen without)."""
        return self._tick.get("no_map", False)

    @property
    def waiting(self) -> int:
        """Ticks this agent has not moved while off its goal (0 on it), announced in its beacons
        for the neighbours' Settings.yield_after."""
        return self._tick["waiting"]

    def choose(self, logits: torch.Tensor, neighbours: Iterable[tuple[int, int, int]] = ()) -> int:
        """The action from this tick's act() logits (1, A): greedy (minus goal_bias * the distance
        to go), masked if configured, a forced move if the agent is stuck (unstick) or yields to a
        neighbour (yield_after; neighbours: (row, col, waiting) of the agents heard). With
        `coordinate` this is the claim; settle() gives the action taken. (choose_many of this
        agent alone: one code for one agent and for a process's agents at once.)"""
        return choose_many([self], [logits], [neighbours])[0]

    def push_claim(self, busy: bool = False) -> tuple[int, int, int, tuple, float, int]:
        """After choose(), with Settings.push: what this agent announces for sim.push, (id, row,
        col, scores of the 5 moves (staying -inf when forced; only staying when busy, in a late
        move), priority, 1 off its goal / 0 on it)."""
        s = push_scores(self._tick["push_scores"], None, np.array(busy))
        return (self.agent_id, self.pos[0], self.pos[1], tuple(s.tolist()), self._tick["priority"],
                int(push.off_goal(self.pos, self.goal)))

    def plan(self, pushes: Iterable[tuple]) -> int:
        """With Settings.push, between choose() and claim(): the move to claim, this agent's own
        of PIBT over the push claims heard (own included; sim.push.plan_one). Without the map yet
        (set_map) the greedy claim stays (flagged no_map)."""
        if self.grid is None:
            self._tick["no_map"] = True
            return self._tick["claim"]
        pushes = list(pushes)
        k = self.cfg.settings.push_crowd
        if k and not push.crowded_one(self.agent_id, pushes, k):
            return self._tick["claim"]  # no crowd in view: the agent's own best move
        self._tick["claim"] = push.plan_one(self.agent_id, self.grid, pushes, self.cfg.rules)
        return self._tick["claim"]

    def claim(self) -> tuple[int, int, int, int, float]:
        """After choose(), with `coordinate`: what this agent announces, (id, row, col, action,
        priority), its move into an obstacle or off the map already dropped."""
        return (self.agent_id, self.pos[0], self.pos[1], self._tick["claim"], self._tick["priority"])

    def settle(self, claims: Iterable[tuple[int, int, int, int, float]]) -> int:
        """The action taken, from the claims heard (own included; sim.coordinate.resolve_one).
        (settle_many of this agent alone.)"""
        return settle_many([self], [claims])[0]

    def shield_inputs(self) -> tuple[np.ndarray, float, bool]:
        """After choose(): what the collision shield takes from this agent for the tick (its row of
        PicoPolicy.last's logits, priority and stuck flags): (logits (A,), priority, stuck)."""
        return self._tick["logits"], self._tick["priority"], self._tick["stuck"]

    def decide(self, broadcasts: Iterable[tuple[int, Sequence[int], np.ndarray]],
               neighbours: Iterable[tuple[int, int, int]] = ()) -> int:
        """receive + act + choose: the action (with `coordinate`, the claim) from the broadcasts
        heard (a head includes its own) and the neighbours' (row, col, waiting) for yield_after.
        A host running many agents can instead batch act() over them (pico_ros.agent_protocol.PeerBus)."""
        received = self.receive(broadcasts)
        if not self.ablation.network_moves:
            return self.choose(torch.zeros(1, len(DELTAS)), neighbours)
        with torch.inference_mode():
            logits = self.model.module.act(self._tick["features"], torch.from_numpy(received[None]))
        return self.choose(logits, neighbours)


def _same_config(agents: Sequence["AgentPolicy"], what: str) -> None:
    cfg = agents[0].cfg
    if any(a.cfg is not cfg and a.cfg != cfg for a in agents):
        raise ValueError(f"{what}: the agents must share one PolicyConfig")


def encode_many(agents: Sequence[AgentPolicy], inputs: Sequence[tuple]) -> list[tuple[float, np.ndarray]]:
    """AgentPolicy.encode of several agents of one PolicyConfig at once (a process's agents at
    the start of the same tick): inputs[k] = (obs, goal_vec, pos, goal, encoded) of agent k ->
    its (priority, message); the ticks-without-moving counts (Settings.unstick, yield_after) of
    all of them in one stuck_agents call. Each agent's result and state are those it gets alone
    (AgentPolicy.encode is this function for one agent)."""
    if not agents:
        return []
    _same_config(agents, "encode_many")
    a0 = agents[0]
    ab, s = a0.ablation, a0.cfg.settings
    ticks = []
    for a, (obs, goal_vec, pos, goal, encoded) in zip(agents, inputs):
        draws = a.rng.random(DRAWS) if ab.random or s.priority_noise else None
        if not ab.uses_network:
            # (zeros where a batching host reads features: it may run the action head anyway)
            feats, prio, msg = torch.zeros(1, a.model.hidden_size), None, torch.zeros(1, a.model.message_size)
        else:
            obs = a.observation(obs, pos)
            if encoded is None:
                with torch.inference_mode():
                    encoded = a.model.module.encode(torch.from_numpy(np.array(obs, np.float32)[None]),
                                                    torch.from_numpy(np.array(goal_vec, np.float32)[None]),
                                                    a.h, a.c)
            feats, prio, msg, a.h, a.c = encoded
        a.pos = tuple(int(v) for v in pos)
        if not ab.learned_priority:
            p = float(draws[0])
        elif a.cfg.priority == "learned":
            p = float(prio[0])
        else:
            p = float(heuristic_priority(manhattan(pos, goal), a.mh0, a.tie_key))
        if s.priority_noise and ab.learned_priority:
            p = p + s.priority_noise * float(draws[0])
        ticks.append({"obs": obs, "features": feats, "priority": p, "message": msg[0].numpy(),
                      "stuck": False, "waiting": 0, "draws": draws})
    if s.tracks_still:
        here = np.array([a.pos for a in agents], dtype=np.int64)
        goals = np.array([tuple(x[3]) for x in inputs], dtype=np.int64).reshape(-1, 2)
        stuck, still, wait = stuck_agents(np.array([a.still for a in agents]), np.stack([a.prev_pos for a in agents]),
                                          here, goals, s.unstick)
        for k, (a, t) in enumerate(zip(agents, ticks)):
            a.still, a.prev_pos = still[k], here[k].copy()
            t["stuck"], t["waiting"] = bool(stuck[k]), int(wait[k])
    for a, t in zip(agents, ticks):
        a._tick = t
    return [(t["priority"], t["message"]) for t in ticks]


def choose_many(agents: Sequence[AgentPolicy], logits: Sequence[torch.Tensor],
                neighbours: Sequence[Iterable[tuple[int, int, int]]]) -> list[int]:
    """AgentPolicy.choose of several agents of one PolicyConfig at once (a process's agents that
    are that far in the same tick: pico_ros.agent_protocol.PeerBus._act), with each agent's
    logits (1, A) and neighbours: the same numpy work, batched over the agents (their distance maps
    stacked for learn_distance's update and written back). Each agent's result and state are
    those it gets alone (AgentPolicy.choose is this function for one agent)."""
    if not agents:
        return []
    _same_config(agents, "choose_many")
    a0 = agents[0]
    s, ab = a0.cfg.settings, a0.ablation
    k = len(agents)
    lg = torch.zeros(k, len(DELTAS)) if not ab.network_moves else torch.cat([torch.as_tensor(x) for x in logits])
    rows = lg.numpy()
    ticks = [a._tick for a in agents]
    for t, row in zip(ticks, rows):
        t["logits"] = row
    scores = lg
    needs_map = bool(s.goal_bias) or not ab.network_moves
    for a, t in zip(agents, ticks):
        t["no_map"] = needs_map and a.grid is None
    obs = np.stack([t["obs"] for t in ticks])
    mapped = [i for i, a in enumerate(agents) if needs_map and a.grid is not None]
    if mapped:  # (without a map yet: no distances, flagged)
        hw, ln = s.highways, s.lanes
        for i in mapped:
            a = agents[i]
            if a.dist is None:
                if hw and a.costs is None:  # (a function of the map alone: made once, not per errand)
                    a.costs = move_costs(a.grid, hw, ln)
                a.dist = distance_maps(a.grid, np.array([a.goal]), hw, ln, a.costs)[0]
        by_shape: dict[tuple, list[int]] = {}
        for i in mapped:
            by_shape.setdefault(agents[i].dist.shape, []).append(i)
        scores = lg.to(torch.float64, copy=True)  # (float32 logits exactly; the rows with a map replaced)
        for group in by_shape.values():
            g = [agents[i] for i in group]
            pos = np.array([a.pos for a in g], dtype=np.int64).reshape(-1, 2)
            pen = None if g[0].costs is None else against_penalty(np.stack([a.costs for a in g]), pos[:, None])[:, 0]
            if s.learn_distance:
                dist = np.stack([a.dist for a in g])
                nd = learn_distance(dist, pos, valid_actions(obs[group]), np.array([a.pos == a.goal for a in g]), pen)
                for a, d in zip(g, dist):
                    a.dist[...] = d  # (the update, made on the stacked copy)
            else:
                nd = next_cell_distance(np.stack([a.dist for a in g]), pos, pen)
            if not ab.network_moves:
                scores[group] = torch.from_numpy(distance_scores(nd, np.stack([ticks[i]["draws"][1:] for i in group])))
            else:
                scores[group] = lg[group].to(torch.float64) - torch.from_numpy(s.goal_bias * nd)
    forced = np.zeros(k, dtype=bool)
    for i, (a, nb) in enumerate(zip(agents, neighbours)):
        f = ticks[i]["stuck"]
        if s.yield_after:
            f = f or coordinate.yields_one(a.pos, a.pos == a.goal, nb, s.yield_after)
        if s.make_way:
            f = f or a.asked
        forced[i] = f
    act = choose_actions(scores, obs, s.mask, forced)
    claims = drop_blocked(act, obs)
    pushed = push_scores(scores.numpy(), forced) if s.push else None
    for i, t in enumerate(ticks):
        t["claim"] = int(claims[i])
        if pushed is not None:
            t["push_scores"] = pushed[i]
    return [int(x) for x in act]


def settle_many(agents: Sequence[AgentPolicy], claims: Sequence[Iterable[tuple[int, int, int, int, float]]]) -> list[int]:
    """AgentPolicy.settle of several agents of one PolicyConfig at once, each from the claims it
    heard (own included): one sim.coordinate.resolve_many over them."""
    if not agents:
        return []
    _same_config(agents, "settle_many")
    claims = [list(c) for c in claims]
    actions = coordinate.resolve_many([a.agent_id for a in agents], claims, rules=agents[0].cfg.rules)
    if agents[0].cfg.settings.make_way:
        for a, c, action in zip(agents, claims, actions):
            a.asked = coordinate.asked_one(a.agent_id, c, action)
    return actions


# ---- planners for `pico eval` (registered in sim.registry by models.planners) -------------------


def make_planner(options: dict | None = None) -> PicoPolicy:
    """`pico eval --planner pico [--model FILE] [--preset NAME] [single settings]`: options holds
    `model`, `preset` (default paper) and any sim.settings.Settings field."""
    o = dict(options or {})
    return PicoPolicy(o.get("model"), PolicyConfig(priority="learned", settings=from_mapping(o)[0],
                                                   rules=o.get("rules", "pico")))


def make_heuristic_planner(options: dict | None = None) -> PicoPolicy:
    """`pico eval --planner pico-heuristic`: the paper's ablation, p = -mh_t / mh_0."""
    o = dict(options or {})
    return PicoPolicy(o.get("model"), PolicyConfig(priority="heuristic", settings=from_mapping(o)[0],
                                                   rules=o.get("rules", "pico")))
