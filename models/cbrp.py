"""CBRP, the cluster-based routing protocol PICO builds its communication topology with.

Pure numpy (no torch): the one implementation used by training, batched evaluation and the ROS
agents. Two forms of the same rules:

- batched: `elect(state, priorities (B,N), positions (B,N,2), cfg)` and
  `route(state, messages (B,N,M), positions, cfg)`;
- per agent: `elect_one(me, my_priority, my_pos, beacons, cfg)`, `broadcast_one(...)` (what a
  head sends) and `receive_one(...)` (what every agent feeds its policy), from only what an agent
  hears. A test shows both forms agree.

Rules (FACTS section 3, the official code's choices where the paper is silent)
-------------------------------------------------------------------------------
- View: agent j is in i's view when it stands inside i's fov x fov window, i.e. Chebyshev
  distance <= fov // 2 (5 for the 11x11 FOV). Every agent is in its own view. View is symmetric.
- Rank: j *outranks* i when p_j > p_i, or p_j == p_i and j < i (`tie_break="lower_id"`); with
  `tie_break="none"` equal priorities never outrank (the official code's strict `<`).
- Roles: HEAD, MEMBER, UNDEFINED; every agent starts as MEMBER with wait 0, and the state persists
  over the episode. One round (`rounds_per_step` rounds per timestep) is *synchronous*: each agent
  decides from its own state and its neighbours' beacons (id, priority, position, role at the start
  of the round), so a decentralised agent can run it after one beacon exchange. "Head in view"
  below means another agent in view whose role was HEAD at the start of the round. In order, for
  agent i:
    1. a HEAD outranked by an agent in view becomes MEMBER;
    2. a MEMBER with no head in view becomes UNDEFINED with wait 0;
    3. an UNDEFINED agent with a head in view becomes MEMBER; otherwise, if nothing in view
       outranks it, or it has already waited `wait_steps` rounds, it becomes HEAD; otherwise its
       wait grows by one and it stays UNDEFINED.
  A member's head is the highest-ranked head in view; a head's is itself; an undefined agent has
  none (-1). So a member that loses its head stays UNDEFINED for `wait_steps` rounds (waiting for a
  higher-ranked neighbour to take the lead) before it leads itself.
- Routing (after the election, with the new roles): every head broadcasts the mean of the messages
  of all agents in its view (itself and other heads included, whatever their role), to all agents in
  its view. Every agent feeds its policy the mean of all broadcasts it received, i.e. of every head
  in its view (itself if it is a head), not only its own head's; an agent with no head in view uses
  its own message. This is what the official code does (aggregateAndBoardcast + reduceMessageBuffer).

Where this departs from the official code (mapf_gym.py, pico_testing.py), on purpose
-----------------------------------------------------------------------------------------
The official code runs the three checks as sequential passes over agents in id order, reading
roles as they change, and its waiting counter has bugs: an undefined agent calls the wait function
once per higher-priority neighbour, with exactly one such neighbour its counter goes 0 -> 1 -> 0
every step so it never becomes a head, and a local maximum waits one step before leading. Those
order- and count-dependent effects cannot be reproduced by an agent that only hears its neighbours,
so the rules above keep the stated protocol (FACTS section 3, paper section IV-B: an agent that
nothing outranks and that sees no head leads at once) and make it synchronous.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Iterable, NamedTuple, Sequence

import numpy as np

from sim.neighbours import pairs_within

HEAD, MEMBER, UNDEFINED = 1, 0, -1
ROLE_NAMES = {HEAD: "head", MEMBER: "member", UNDEFINED: "undefined"}
TIE_BREAKS = ("lower_id", "none")


@dataclass(frozen=True)
class CBRPConfig:
    """fov: the (odd) side of the square neighbourhood, the agent's FOV (paper Table III: 11).
    wait_steps: rounds an undefined agent waits for a head before it leads (official code: 2).
    rounds_per_step: election rounds per timestep (official code: 1).
    tie_break: "lower_id" (equal priorities: the lower id outranks) or "none" (never outranks)."""

    fov: int = 11
    wait_steps: int = 2
    rounds_per_step: int = 1
    tie_break: str = "lower_id"
    initial_role: int = MEMBER

    def __post_init__(self):
        if self.fov < 1 or self.fov % 2 != 1:
            raise ValueError(f"CBRPConfig.fov must be odd and positive, got {self.fov}")
        if self.wait_steps < 0 or self.rounds_per_step < 1:
            raise ValueError(f"CBRPConfig: wait_steps >= 0 and rounds_per_step >= 1, got "
                             f"{self.wait_steps}, {self.rounds_per_step}")
        if self.tie_break not in TIE_BREAKS:
            raise ValueError(f"CBRPConfig.tie_break must be one of {TIE_BREAKS}, got {self.tie_break!r}")
        if self.initial_role not in ROLE_NAMES:
            raise ValueError(f"CBRPConfig.initial_role must be one of {sorted(ROLE_NAMES)}")

    @property
    def radius(self) -> int:
        return self.fov // 2


# ----------------------------------------------------------------------------------------------
# Batched form


@dataclass
class CBRPState:
    """role (B,N) int8, wait (B,N) int64 rounds spent undefined, head (B,N) int64 (-1: none)."""

    role: np.ndarray
    wait: np.ndarray
    head: np.ndarray = field(default=None)

    def __post_init__(self):
        if self.head is None:
            self.head = np.full(self.role.shape, -1, dtype=np.int64)

    def copy(self) -> "CBRPState":
        return CBRPState(self.role.copy(), self.wait.copy(), self.head.copy())


def initial_state(batch: int, n_agents: int, cfg: CBRPConfig = CBRPConfig()) -> CBRPState:
    return CBRPState(np.full((batch, n_agents), cfg.initial_role, dtype=np.int8),
                     np.zeros((batch, n_agents), dtype=np.int64))


def in_view(positions: np.ndarray, cfg: CBRPConfig = CBRPConfig()) -> np.ndarray:
    """positions (B,N,2) -> (B,N,N) bool, [b,i,j] = j inside i's window (self included)."""
    p = np.asarray(positions, dtype=np.int64)
    return (np.abs(p[:, :, None, :] - p[:, None, :, :]) <= cfg.radius).all(-1)


def _ranks(priorities: np.ndarray) -> np.ndarray:
    """(B,N) -> (B,N) rank, 0 = highest priority, equal priorities ordered by lower id."""
    b, n = priorities.shape
    order = np.lexsort((np.broadcast_to(np.arange(n), (b, n)), -priorities), axis=-1)
    ranks = np.empty_like(order)
    np.put_along_axis(ranks, order, np.arange(n)[None].repeat(b, 0), axis=-1)
    return ranks


def _check(priorities, positions, state: CBRPState | None = None):
    p = np.asarray(priorities, dtype=np.float64)
    pos = np.asarray(positions, dtype=np.int64)
    if p.ndim != 2 or pos.shape != p.shape + (2,):
        raise ValueError(f"CBRP: priorities must be (B,N) and positions (B,N,2), got {p.shape}, {pos.shape}")
    if not np.isfinite(p).all():
        raise ValueError("CBRP: priorities must be finite (NaN or inf given)")
    if state is not None and state.role.shape != p.shape:
        raise ValueError(f"CBRP: state is for {state.role.shape} agents, priorities are {p.shape}")
    return p, pos


def elect_round(state: CBRPState, priorities, positions, cfg: CBRPConfig = CBRPConfig()) -> CBRPState:
    """One synchronous election round (rules in the module docstring); returns a new state.
    The view pairs come from a cell lookup (sim.neighbours), not an N x N matrix."""
    p, pos = _check(priorities, positions, state)
    b, n = p.shape
    rank = _ranks(p)
    gi, gj = pairs_within(pos, cfg.radius)
    rf, pf = rank.ravel(), p.ravel()
    if cfg.tie_break == "lower_id":
        outranks = rf[gj] < rf[gi]  # j outranks i (never itself)
    else:
        outranks = pf[gj] > pf[gi]
    outranked = (np.bincount(gi[outranks], minlength=b * n) > 0).reshape(b, n)
    sees_head = (state.role.ravel()[gj] == HEAD) & (gi != gj)
    head_in_view = (np.bincount(gi[sees_head], minlength=b * n) > 0).reshape(b, n)

    role = state.role.copy()
    wait = state.wait.copy()
    role[(role == HEAD) & outranked] = MEMBER  # 1
    lost = (role == MEMBER) & ~head_in_view  # 2
    role[lost] = UNDEFINED
    wait[lost] = 0
    und = role == UNDEFINED  # 3
    role[und & head_in_view] = MEMBER
    lone = und & ~head_in_view
    lead = lone & (~outranked | (wait >= cfg.wait_steps))
    role[lead] = HEAD
    wait = np.where(lone & ~lead, wait + 1, 0)

    best_rank = np.full(b * n, n, dtype=np.int64)  # the highest-ranked head in view
    np.minimum.at(best_rank, gi[sees_head], rf[gj[sees_head]])
    best_rank = best_rank.reshape(b, n)
    by_rank = np.argsort(rank, axis=-1)
    best = np.where(best_rank < n, np.take_along_axis(by_rank, np.minimum(best_rank, n - 1), 1), 0)
    head = np.where(role == HEAD, np.arange(n)[None], np.where(role == MEMBER, best, -1))
    return CBRPState(role, wait, head.astype(np.int64))


def elect(state: CBRPState, priorities, positions, cfg: CBRPConfig = CBRPConfig()) -> CBRPState:
    """One timestep of election: `cfg.rounds_per_step` rounds on the same priorities/positions."""
    for _ in range(cfg.rounds_per_step):
        state = elect_round(state, priorities, positions, cfg)
    return state


def routing_weights(state: CBRPState, positions, cfg: CBRPConfig = CBRPConfig()) -> np.ndarray:
    """(B,N,N) float64 W with received = W @ messages (rows sum to 1; see the module docstring).

    Kept as a matrix so that training can route messages differentiably (torch.matmul(W, m))."""
    pos = np.asarray(positions, dtype=np.int64)
    view = in_view(pos, cfg).astype(np.float64)
    gather = view / view.sum(-1, keepdims=True)  # [h,j]: a head's mean over its view
    heads = (state.role == HEAD)[:, None, :] & (view > 0)  # [i,h]: head h in i's view
    n_heads = heads.sum(-1, keepdims=True)
    w = np.einsum("bih,bhj->bij", heads / np.maximum(n_heads, 1), gather)
    lonely = n_heads[..., 0] == 0
    w[lonely] = 0.0
    bi, ii = np.nonzero(lonely)
    w[bi, ii, ii] = 1.0
    return w


def route(state: CBRPState, messages, positions, cfg: CBRPConfig = CBRPConfig()) -> np.ndarray:
    """messages (B,N,M) -> received (B,N,M) float32, per the routing rule in the module docstring:
    routing_weights(...) @ messages, summed over the view pairs of a cell lookup instead."""
    m = np.asarray(messages)
    if m.ndim != 3 or m.shape[:2] != state.role.shape:
        raise ValueError(f"CBRP route: messages must be {state.role.shape + ('M',)}, got {m.shape}")
    b, n, k = m.shape
    flat = m.reshape(b * n, k).astype(np.float64)
    gi, gj = pairs_within(positions, cfg.radius)  # sorted by gi; every agent sees itself
    count = np.bincount(gi, minlength=b * n)
    gather = np.add.reduceat(flat[gj], np.cumsum(count) - count) / count[:, None]  # a head's mean
    heard = state.role.ravel()[gj] == HEAD  # head j in i's view (i itself if a head)
    n_heads = np.bincount(gi[heard], minlength=b * n)
    total = np.zeros_like(flat)
    np.add.at(total, gi[heard], gather[gj[heard]])
    out = np.where(n_heads[:, None] > 0, total / np.maximum(n_heads, 1)[:, None], flat)
    return out.astype(np.float32).reshape(b, n, k)


# ----------------------------------------------------------------------------------------------
# Per-agent form: what one agent computes from what it hears


class Beacon(NamedTuple):
    """What an agent announces each round: id, priority, (row, col) and role at round start."""

    agent_id: int
    priority: float
    position: tuple[int, int]
    role: int


@dataclass(frozen=True)
class AgentState:
    agent_id: int
    role: int = MEMBER
    wait: int = 0
    head: int = -1


def _sees(a, b, cfg: CBRPConfig) -> bool:
    return max(abs(int(a[0]) - int(b[0])), abs(int(a[1]) - int(b[1]))) <= cfg.radius


def elect_one(me: AgentState, my_priority: float, my_pos, beacons: Iterable[Beacon],
              cfg: CBRPConfig = CBRPConfig()) -> AgentState:
    """One election round for one agent; `beacons` may hold any agents (those out of view and the
    agent's own beacon are ignored). Returns the agent's new state (role, wait, head)."""
    pi, i = float(my_priority), int(me.agent_id)
    if not math.isfinite(pi):
        raise ValueError(f"CBRP: agent {i} priority is not finite: {my_priority}")
    outranked = False
    best = None  # (priority, id) of the best head in view
    r0, c0, radius = int(my_pos[0]), int(my_pos[1]), cfg.radius
    lower_id = cfg.tie_break == "lower_id"
    for b in beacons:  # (the ROS agents call this for every agent, every tick: kept lean)
        j = int(b.agent_id)
        dr, dc = int(b.position[0]) - r0, int(b.position[1]) - c0
        if j == i or not (-radius <= dr <= radius and -radius <= dc <= radius):
            continue
        pj = float(b.priority)
        if not math.isfinite(pj):
            raise ValueError(f"CBRP: beacon of agent {j} has a non-finite priority {b.priority}")
        outranked = outranked or pj > pi or (lower_id and pj == pi and j < i)
        if b.role == HEAD and (best is None or pj > best[0] or (pj == best[0] and j < best[1])):
            best = (pj, j)
    role, wait = me.role, me.wait
    if role == HEAD and outranked:
        role = MEMBER
    if role == MEMBER and best is None:
        role, wait = UNDEFINED, 0
    if role == UNDEFINED:
        if best is not None:
            role = MEMBER
        elif not outranked or wait >= cfg.wait_steps:
            role = HEAD
        else:
            return replace(me, role=UNDEFINED, wait=wait + 1, head=-1)
    head = i if role == HEAD else best[1]
    return replace(me, role=role, wait=0, head=head)


def elect_one_step(me: AgentState, my_priority: float, my_pos, beacon_rounds: Sequence[Iterable[Beacon]],
                   cfg: CBRPConfig = CBRPConfig()) -> AgentState:
    """`cfg.rounds_per_step` rounds, one list of received beacons per round."""
    if len(beacon_rounds) != cfg.rounds_per_step:
        raise ValueError(f"CBRP: {cfg.rounds_per_step} beacon rounds expected, got {len(beacon_rounds)}")
    for beacons in beacon_rounds:
        me = elect_one(me, my_priority, my_pos, beacons, cfg)
    return me


def _mean(vectors: list[np.ndarray]) -> np.ndarray:
    return np.mean(np.stack(vectors).astype(np.float64), axis=0).astype(np.float32)


def broadcast_one(my_id: int, my_pos, my_message, inbox: Iterable[tuple[int, tuple, np.ndarray]],
                  cfg: CBRPConfig = CBRPConfig()) -> np.ndarray:
    """What a head sends: the mean of its own message and those of every agent in its view.
    inbox: (agent_id, position, message) of any agents; out-of-view ones and its own are ignored."""
    msgs = [np.asarray(my_message)]
    for j, pos, m in inbox:
        if int(j) != int(my_id) and _sees(my_pos, pos, cfg):
            msgs.append(np.asarray(m))
    return _mean(msgs)


def receive_one(my_id: int, my_pos, my_message, broadcasts: Iterable[tuple[int, tuple, np.ndarray]],
                cfg: CBRPConfig = CBRPConfig()) -> np.ndarray:
    """What an agent feeds its policy: the mean of the broadcasts of the heads in its view (its own
    included when it is a head), or its own message when none came.
    broadcasts: (head_id, head_position, broadcast) of any heads; out-of-view ones are ignored."""
    got = [np.asarray(m) for j, pos, m in broadcasts if _sees(my_pos, pos, cfg)]
    return _mean(got) if got else np.asarray(my_message, dtype=np.float32)
