"""The agent protocol of PICO over ROS 2 topics, without rclpy: one agent's tick (AgentCore) and
what the agents of one process share (PeerBus: per-tick buffers of peer messages, local delivery,
batched act()). The rclpy side is pico_ros.agent_node (one AGV's node), pico_ros.peer_router (the
process's shared subscriptions) and pico_ros.agent_host (the process).

Each AGV is an rclpy node `pico_agent` in namespace /agv_<id>: it subscribes to its tick and
goal (/agv_<id>/tick, /agv_<id>/goal) and publishes its command (/agv_<id>/cmd); states, beacons,
cluster messages, broadcasts, claims and pushes go over the shared topics (/pico/states,
/pico/beacons, /pico/cluster, /pico/broadcast, /pico/claims, /pico/pushes; pico_msgs_py.topics
says why shared). A process runs one or many agent nodes (pico_ros.agent_host); the process's
PeerBus (on the wire: pico_ros.peer_router, one subscription per shared topic) parses every peer
message once, keeps it in a per-tick buffer and pokes the local agents.

Protocol of tick t (deterministic: with every message on time, the result equals the batched
PicoPolicy of `pico eval`, which tests/test_ros_equivalence.py checks end to end)
-------------------------------------------------------------------------------------------
0. Perception (the default; docs/perception.md): the sim's TickPose(t) (pico.tick/1: the AGV's
   cell, and whether it is in a late move) arrives -> the agent sends its State (cell, goal,
   busy) on /pico/states, waits for the states of the agents that can be in its view (those heard
   at t-1 within one move of its window; everyone at an episode's first tick) and the episode's
   map and goal, and builds its observation as sim.observe.observe_one does (the process's agents
   in batches once the bus is quiet: PeerBus._observe, sim.observe.observe_many). (An observation made
   elsewhere, on_obs, enters here directly: the in-memory tests and the sim's debug topic.)
   obs(t) -> AgentPolicy.encode. The observation's agent channel tells which cells of the
   window hold another agent: exactly those agents are "in view" (the CBRP view is the FOV window),
   so the agent knows how many beacons to wait for.
1. Beacon rounds r = 0 .. R-1 (R = rounds_per_step): publish Beacon(tick t, role at the start of
   round r, priority, own cell); wait for round r's beacon of every agent in view; run one
   election round (AgentPolicy.elect). Round 0's beacons tell who (id) stands on which cell.
2. Role round: publish the ClusterMessage (own message vector, and the role *after* the
   election in `head`: own id = head, the head's id = member, -1 = undefined), so everyone knows
   which agents in view are heads. Wait for the cluster message of every agent in view (CBRP as
   coded: a head averages all the messages of its view, not only its members').
3. Broadcast: a head publishes Broadcast(mean message, to = the agents in its view). Every agent
   waits for the broadcast of each head in view, then AgentPolicy.receive(broadcasts, own included
   when a head); the process runs act() for all its agents that are that far in one batch once it
   has nothing else to do (PeerBus._act), and each agent chooses (the choices of the agents of that
   batch made at once: models.policy.choose_many) -> Command(tick t, next cell) on
   /agv_<id>/cmd. With `shield` on the agent sends Intent(tick t, logits, priority, stuck) on
   /agv_<id>/intent instead, and the sim chooses the joint action (sim/pibt.py), since the shield
   needs every agent's ranked moves at once.
4. Pushes (only with `coordinate` and `push` on, sim/push.py): after its choice the agent sends its
   Push (tick t, cell, the scores of its 5 moves as AgentPolicy.push_claim gives them: staying
   -inf when forced, only staying in a late move; priority; 1 off its goal, 0 on it) on /pico/pushes, waits
   for the push of every agent in view and claims AgentPolicy.plan(the pushes, own included): its
   own move of PIBT over them. The map is waited for as with goal_bias (PIBT reads it).
5. Claims (only with `coordinate` on, sim/coordinate.py): the chosen move goes out as a Claim
   (tick t, cell, action, priority) on /pico/claims instead of a command; the agent waits for the
   claim of every agent in view, settles its move (AgentPolicy.settle: a move that would not surely
   go under the pico rules becomes stay; the process settles the agents whose claims are in at once
   when it is quiet, PeerBus._settle, models.policy.settle_many) and sends that as its Command.
   The yield rule (`yield_after`) reads the neighbours' waiting ticks from their round-0 beacons. With `safe`
   (AgentConfig; on with the sim's delays) the settled move goes only into a cell the agent holds
   (sim.safety.hold_one: no following, not a busy neighbour's destination, not where a silent one
   could be); an agent in a late move claims to stay.
Beacons of one sender reach a receiver in publication order (reliable QoS, one writer), so the
n-th beacon of agent j for tick t is its round n. Inboxes are sorted by id, so the float sums are
the same whatever order messages arrive in.

Late and missing messages (each phase waits at most `phase_deadline_s`, then falls back; every
fallback is counted and reported on /diagnostics):
  state missing            observe with the states that came (timeout_state); an agent not heard
                           this tick is shown at its last known cell (stale_state); while a member
                           of the fleet (n_agents) has never been heard this episode, it could be
                           anywhere: no move (held_for_unheard)
  round-r beacon missing   elect with the beacons that came (timeout_beacon); a cell whose agent
                           stays silent in round 0 is marked silent and not waited for in later
                           ticks while an agent stands there (a dead AGV stays put), until a beacon
                           claims it again (rejoin)
  cluster message missing  that agent is taken for a non-head, and heads average the messages
                           that came (timeout_role)
  broadcast missing        the mean of the broadcasts that came, or the own message if none
                           (timeout_broadcast, own_message): as models.cbrp.receive_one does
  push missing             that agent (or one whose push names another cell than its beacon,
                           counted spoofed) is planned staying at its beacon's cell, with its
                           beacon's priority, on its goal (timeout_push); silent agents in view too
  claim missing            that agent is taken to stand where its beacon put it (timeout_claim), and
                           an agent in view that sent no beacon where it stands; and since a
                           missing message is never permission, a move into a cell next to such
                           a silent agent becomes stay too (held_for_silent, sim.safety)
  map or goal missing      with goal_bias, the choice waits for the episode's map and goal (they
                           travel on their own topics and may come after the first observation),
                           then is made with what is there (timeout_inputs; no_map without a map)
  next obs before the end  the unfinished tick is abandoned (abandoned)
Dropped, never used (counted by reason): malformed / out-of-range / non-finite messages (the
pico_msgs_py schema errors), late ticks (up to LATE_TICKS behind every local agent: a slow
peer or link) and stale ones (older), duplicates, and spoofed ones: a message that claims an
id this process hosts but was not sent by it, a beacon whose cell disagrees with the sender's
round-0 cell of the same tick or claims a cell of the receiver's window where its observation
shows no agent, or a broadcast from an agent that did not announce itself head. Without DDS
security (not in these wheels, FACTS section 6) nothing can tell a forger that copies an agent's
id *and* cell from that agent; the first message wins.

Equal to `pico eval` for priority=learned (the float32 logit travels exactly). With
priority=heuristic the ROS agents use tie key 0 (exact ties go to the lower id) and the float32 of
-mh_t/mh_0, so exact ties can be broken differently from the batched policy's random keys.

Configuration: pico_ros.params.AgentConfig (the ROS parameters of the agent processes).
Wire input: PeerBus.receive takes the serialized bytes of a shared topic's message and is the one
place where a peer's message is parsed and checked before any agent sees it.
"""
from __future__ import annotations

import time
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from models.cbrp import ROLE_NAMES
from models.cbrp import Beacon as CBRPBeacon
from models.policy import AgentPolicy, choose_many, encode_many, settle_many
from pico_msgs_py import (Beacon, Broadcast, Claim, ClusterMessage, Command, Expect, Intent, Observation, Push,
                          SchemaError, State)
from pico_msgs_py import auth, names
from pico_msgs_py.cdr import CDRError, read_multiarray
from pico_msgs_py.counts import ACCEPTED, OWN, TopicCounts
from pico_msgs_py.errors import SpoofError
from pico_ros.intake import TICK_WINDOW, MapBook, TickGate, behind, goal_outcome
from pico_ros.params import AgentConfig
from sim.actions import DELTAS
from sim.observe import AGENTS, observe_many
from sim.safety import hold_one, silent_could_enter

IDLE, BEACON, ROLE, CAST, DECIDE, INPUTS, PUSH, CLAIM = "idle", "beacon", "role", "cast", "decide", "inputs", "push", "claim"
SETTLE = "settle"  # the claims are in: the bus settles the move (batched with the other agents ready)
STATE = "state"  # perception: waiting for the neighbours' states (and the map and goal) of the tick
PHASES = ("state", "encode", "beacon", "role", "cast", "decide", "push", "claim", "tick")  # latency report keys
LATENCY_WINDOW = 512  # ticks of latencies kept per agent
_ROLE_CODES = {name: code for code, name in ROLE_NAMES.items()}  # "head" -> cbrp.HEAD, ...
_UNHEARD = (None, None, -1)  # AgentCore.known's entry of an agent not heard yet
STAYS = (0.0, -np.inf, -np.inf, -np.inf, -np.inf)  # the push scores taken for an agent whose Push is missing


@dataclass
class TickBuffer:
    """The peer messages of one tick, parsed once per process and shared by its agents."""

    beacons: dict = field(default_factory=dict)   # sender -> [Beacon of round 0, 1, ..., R-1]
    heard: dict = field(default_factory=dict)     # sender -> the same as models.cbrp.Beacon (made once)
    cells: dict = field(default_factory=dict)     # (row, col) -> sender, from round-0 beacons
    cluster: dict = field(default_factory=dict)   # sender -> ClusterMessage
    casts: dict = field(default_factory=dict)     # sender -> Broadcast
    claims: dict = field(default_factory=dict)    # sender -> Claim
    pushes: dict = field(default_factory=dict)    # sender -> Push (Settings.push)
    states: dict = field(default_factory=dict)    # sender -> State (its cell and goal)
    state_waiters: dict = field(default_factory=dict)  # sender -> local agents gathering this tick's states
    local: list = field(default_factory=list)     # the local agents that have started this tick
    _seeing: dict = field(default_factory=dict)   # cell -> seeing(cell), while `local` is unchanged

    def join(self, core) -> None:
        self.local.append(core)
        self._seeing.clear()

    def seeing(self, cell, radius: int) -> list:
        """The local agents of this tick whose window holds `cell` (a sender's beacon, cluster
        message and broadcast ask for the same cell)."""
        got = self._seeing.get(cell)
        if got is None:
            r, c = cell
            got = self._seeing[cell] = [a for a in self.local
                                        if -radius <= a.pos[0] - r <= radius and -radius <= a.pos[1] - c <= radius]
        return got


@dataclass(frozen=True)
class Perceived:
    """What an agent observes from at a tick (AgentCore._perceive): its episode and tick, cell,
    goal, the (cell, goal) of the neighbours it heard, the map; t0: when it began gathering."""

    episode: int
    tick: int
    pos: tuple
    goal: tuple
    near: list
    grid: np.ndarray
    t0: float


class AgentCore:
    """The protocol of one agent (see the module docstring), without rclpy.

    `bus` provides `buffer(tick) -> TickBuffer`, `send(agent_core, message)` and `dirty` (ids of
    agents to `advance()` once it has delivered its pending messages); inputs come in
    through on_goal / on_obs / on_peer and the clock through poll(now)."""

    def __init__(self, cfg: AgentConfig, policy, bus, clock=time.monotonic):
        self.cfg, self.policy, self.bus, self.clock = cfg, policy, bus, clock
        self.id = cfg.id
        self.rounds = cfg.rounds_per_step
        self.tick, self.episode, self.phase = -1, -1, IDLE
        self._goal: tuple[tuple[int, int], int | None] | None = None  # (cell, tick stamped)
        self.episode_floor = -1  # the last tick seen before the current episode
        self.silent: set = set()
        self.gate = TickGate()  # the observations' ticks (pico_ros.intake)
        self.counters: Counter = Counter()
        self.latency = {k: deque(maxlen=LATENCY_WINDOW) for k in PHASES}
        self.last_action: int | None = None
        self.role_name = "member"
        self.state_tick = -1  # perception (on_tick): the tick whose states are being gathered
        self.busy_dest = None  # the destination of this AGV's late move (TickPose.busy)
        self.known_from = 0  # the tick this agent began its episode: it knows the states heard since (known)
        self.late = False
        self.settling = None  # (claims, silent, unheard) of the tick, while the bus settles the move (SETTLE)

    # --- inputs -------------------------------------------------------------------------------

    def on_goal(self, row: int, col: int, tick: int | None = None) -> None:
        """The agent's goal; `tick`: its stamp (the sim stamps it with its episode's first tick).
        A goal may come after the episode's first observations (separate topics): it then
        applies from the next tick on."""
        self._goal = ((int(row), int(col)), None if tick is None else int(tick))
        if self.goal is not None and self.episode >= 0 and (tick is None or tick <= max(self.tick, self.state_tick)):
            # late for the running episode (not the next one's); a lifelong errand's mh_0 counts from here
            self.policy.set_goal(self.goal, self.pos if self.cfg.lifelong else None)
        if self.phase in (INPUTS, STATE):
            self.bus.wake_waiting()

    def held_goal_stamp(self) -> int | None:
        return None if self._goal is None else self._goal[1]

    def _goal_in(self) -> bool:
        """The goal of the tick being perceived is here. Lifelong (cfg.lifelong): an agent that
        stands on its goal has reached that errand, so the sim sends it a goal stamped with this
        tick (its next errand, or the same cell again); it waits for that one, so every agent's
        goal of tick t is in before tick t's decision, whatever order the topics arrive in."""
        if self.goal is None:
            return False
        if not self.cfg.lifelong or self.goal != tuple(self.pos):
            return True
        stamp = self._goal[1]
        return stamp is None or stamp >= self.state_tick

    def _follow_goal(self) -> None:
        """Lifelong: a goal that came before its tick reaches the policy now (a fresh distance
        map and mh_0 from here; the LSTM memory carries on), as PicoPolicy.follow_goals does."""
        if self.cfg.lifelong and self.goal is not None and tuple(self.policy.goal) != self.goal:
            self.policy.set_goal(self.goal, self.pos)

    @property
    def goal(self) -> tuple[int, int] | None:
        """The current episode's goal, None until it has arrived (one stamped at or before the
        previous episode's last tick belongs to that episode)."""
        if self._goal is None or (self._goal[1] is not None and self._goal[1] <= self.episode_floor):
            return None
        return self._goal[0]

    def on_obs(self, obs: Observation, t_received: float | None = None, encoded=None) -> None:
        """A new tick. t_received: when the observation arrived (latencies count from there, so a
        batched encode's wait is included). encoded: this agent's row of a batched encode of
        the same inputs (PeerBus._start_tick), used unless the agent starts a new episode."""
        got = self.enter_tick(obs, t_received, encoded)
        if got is not None:
            _, self.message = self.policy.encode(*got)
            self.start_tick()

    def enter_tick(self, obs: Observation, t_received: float | None = None, encoded=None) -> tuple | None:
        """on_obs up to the policy's encode: the policy's encode inputs (obs, goal_vec, pos, goal,
        encoded), None if the observation is not taken."""
        if obs.tick <= self.tick:
            self.counters["stale"] += 1
            return None
        if self.phase != IDLE:
            self.counters["abandoned"] += 1
        if obs.fov.shape[-1] != self.cfg.fov:
            self.counters["obs_fov_mismatch"] += 1  # the sim and this agent disagree on the FOV
            return None
        t0 = self.clock() if t_received is None else t_received
        self.t_start = t0
        pos = (obs.row, obs.col)
        if self.begin_episode(obs):
            encoded = None  # computed from the old episode's memory
        self.tick, self.obs, self.pos = obs.tick, obs, pos
        self.bus.tick_moved()
        self._follow_goal()
        if encoded is None:  # (a batched encode synced it already)
            self.sync_map(obs.tick)
        return obs.fov, obs.goal_vec, pos, self.goal or pos, encoded

    def start_tick(self) -> None:
        """on_obs after the policy's encode (self.message set): the window, the cells in view,
        the first beacon round."""
        obs, pos, t0 = self.obs, self.pos, self.t_start
        r = obs.fov.shape[-1] // 2
        self.window = (pos[0] - r, pos[1] - r, pos[0] + r, pos[1] + r)
        rows, cols = np.nonzero(obs.fov[AGENTS])
        r0, c0 = pos[0] - r, pos[1] - r
        cells = set(zip((rows + r0).tolist(), (cols + c0).tolist()))
        cells.discard(pos)
        self.occupied = cells
        self.silent &= cells
        self.peers: dict[int, tuple[int, int]] = {}
        self.unseen: set = set()  # cells of beacons from agents our observation does not show
        self.heads: list[int] = []
        self.buf = self.bus.buffer(self.tick)
        self.buf.join(self)
        self.counters["ticks"] += 1
        self._mark("encode", t0)
        self._start_round(0)
        self.advance()

    # --- perception: the default tick start (the sim sends only the AGV's cell) ---------------

    def on_tick(self, tp, t_received: float | None = None) -> None:
        """A new tick from the sim's TickPose (agent, episode, tick, row, col): announce this
        agent's State (cell and goal), wait for the states of the neighbours that can be in view
        (those within one move of the window at the last tick; everyone at an episode's first
        tick) and for the episode's map and goal, then build the observation
        (sim.observe.observe_one) and go on as on_obs does."""
        if tp.tick <= max(self.tick, self.state_tick):
            self.counters["stale"] += 1
            return
        if self.phase != IDLE:
            self.counters["abandoned"] += 1
        self.t_start = self.clock() if t_received is None else t_received
        if self.begin_episode(tp):
            self.known_from = tp.tick
        self.state_tick, self.pos = tp.tick, (tp.row, tp.col)
        self.busy_dest = (tp.dest_row, tp.dest_col) if tp.busy else None  # in a late move: no command taken
        self.phase, self.round_t0 = STATE, self.clock()
        self.deadline, self.late = self.round_t0 + self.cfg.phase_deadline_s, False
        self.state_sent = False
        self.buf = self.bus.buffer(tp.tick)
        reach, prev, me = self.cfg.fov // 2 + 1, tp.tick - 1, self.id
        heard, self.waiting = self.bus.heard_of(self.episode), set()
        if prev >= self.known_from:  # whom it heard at the last tick within one move of the window
            r0, c0 = self.pos  # (chained comparisons: this runs for every pair of agents each tick)
            self.waiting = {j for j, (cell, _, t) in heard.items() if t == prev
                            and -reach <= cell[0] - r0 <= reach and -reach <= cell[1] - c0 <= reach}
            self.waiting.discard(me)
        if not self.waiting and (prev < self.known_from or not self.known):
            # the episode's first tick here, or no one heard yet: anyone's state may bring it into view
            self.waiting = set(range(self.bus.n)) - {me}
        self.waiting -= set(self.buf.states)
        for j in self.waiting:  # PeerBus._store_one tells this agent when j's state comes
            self.buf.state_waiters.setdefault(j, []).append(self)
        self.advance()

    @property
    def known(self) -> dict:
        """agent -> (cell, goal, tick heard): each other agent's newest State of this episode
        heard since this agent began it (PeerBus.heard_of, the process's shared table)."""
        lo = self.known_from
        return {j: e for j, e in self.bus.heard_of(self.episode).items() if e[2] >= lo and j != self.id}

    def _send_state(self) -> None:
        goal = self.goal if self.goal is not None else self.pos  # (late without a goal: its cell)
        dest = self.busy_dest or self.pos
        self._send(State(self.id, self.episode, self.state_tick, self.pos[0], self.pos[1], goal[0], goal[1],
                         int(self.busy_dest is not None), dest[0], dest[1]))
        self.state_sent = True

    def _perceived(self) -> bool:
        """STATE: send the state once the goal is in; ready once the neighbours' states, the map
        and the goal are in (or the deadline has passed)."""
        if not self.state_sent and (self._goal_in() or self.late):
            self._send_state()
        inputs = self._goal_in() and self.bus.map_at(self.state_tick, self.episode_floor) is not None
        return self.late or (not self.waiting and inputs)

    def _perceive(self) -> None:
        """Observe from the map, this agent's cell and goal and what the neighbours told it."""
        tick = self.state_tick
        grid = self.bus.map_at(tick, self.episode_floor)
        if grid is None:  # no map yet, even after the deadline: nothing to observe, no command
            self.counters["no_map_obs"] += 1
            self.phase = IDLE
            return
        r = self.cfg.fov // 2
        near = []
        r0, c0 = self.pos
        lo, me = self.known_from, self.id
        inside = [(j, e) for j, e in self.bus.heard_of(self.episode).items()  # (only those in the window sorted)
                  if -r <= e[0][0] - r0 <= r and -r <= e[0][1] - c0 <= r and e[2] >= lo and j != me]
        inside.sort(key=lambda x: x[0])
        for j, (cell, goal, t) in inside:
            if t != tick:
                self.counters["stale_state"] += 1  # not heard this tick: shown where it was last
            near.append((cell, goal))
        self._follow_goal()
        goal = self.goal if self.goal is not None else self.pos
        self.phase = IDLE
        # observed in one batch with the process's other agents once the bus is quiet
        # (PeerBus._observe: sim.observe.observe_one's result), then encoded in one batch too
        self.bus.perceive(self, Perceived(self.episode, tick, self.pos, goal, near, grid, self.round_t0))

    def perceived(self, p: "Perceived", fov, vec) -> None:
        """The observation of `p` (what _perceive gathered): on to the batched encode."""
        self._mark("state", p.t0)
        obs = Observation.trusted(self.id, p.episode, p.tick, p.pos[0], p.pos[1], fov, vec)
        self.bus.observation(self, obs)  # encoded in one batch with the process's other agents, as the sim's were

    def begin_episode(self, obs: Observation) -> bool:
        """Reset the memory if `obs` starts a new episode (True then)."""
        if obs.episode == self.episode:
            return False
        pos = (obs.row, obs.col)
        if self.episode >= 0:
            self.episode_floor = self.tick
        self.policy.reset(pos, self.goal or pos, rng=self._draw_rng(obs.episode))
        self.episode, self.silent = obs.episode, set()
        self.bus.began_episode(obs.episode)
        return True

    def _draw_rng(self, episode: int) -> np.random.Generator | None:
        """The Generator of the episode's random draws (AgentConfig.draw_seed); None: the id's."""
        seed = self.cfg.draw_seed
        if seed < 0:
            return None
        return np.random.default_rng(seed if episode == 0 else [seed, episode])

    def on_peer(self, kind: str, sender: int, msg) -> None:
        """A message of the current tick from another agent was added to the buffer."""
        if self.phase == IDLE:
            if kind == "beacon":
                self.silent.discard((msg.row, msg.col))  # a silent agent speaks again: wait for it next tick
            return
        if kind == "beacon":
            if sender not in self.peers:
                self._claim(sender, msg)
            elif sender in self.waiting and self.phase == BEACON:
                if len(self.buf.beacons[sender]) > self.round:
                    self.waiting.discard(sender)
        elif kind == "cluster" and self.phase == ROLE:
            self.waiting.discard(sender)
        elif kind == "cast" and self.phase == CAST:
            self.waiting.discard(sender)
        elif (kind == "claim" and self.phase == CLAIM) or (kind == "push" and self.phase == PUSH):
            self.waiting.discard(sender)
        if not (self.waiting or self.phase == BEACON and self.round == 0 and self.waiting_cells):
            self.bus.dirty.add(self.id)  # advanced once the bus has delivered what it has; while a phase
            # still waits for messages (or round 0 for the beacons of cells in view), advance() returns

    def poll(self, now: float) -> None:
        """Apply the deadline of the current phase."""
        if self.phase not in (IDLE, DECIDE, SETTLE) and now >= self.deadline:  # (CLAIM has one too)
            self._timeout()
            self.advance()

    # --- phases -------------------------------------------------------------------------------

    def _claim(self, sender: int, b: Beacon) -> None:
        """A round-0 beacon: is its cell one of the occupied cells we are waiting for?"""
        cell = (b.row, b.col)
        r0, c0, r1, c1 = self.window
        if not (r0 <= cell[0] <= r1 and c0 <= cell[1] <= c1):
            return  # out of view: not ours to hear
        if cell not in self.occupied:
            self.counters["spoofed"] += 1  # no agent stands there in our observation
            self.unseen.add(cell)  # not a peer; but a missing state is never permission (safe)
            return
        self.peers[sender] = cell
        self.silent.discard(cell)  # a silent agent speaks again (rejoined)
        if self.phase == BEACON:
            self.waiting_cells.discard(cell)
            if self.round > 0 and len(self.buf.beacons[sender]) <= self.round:
                self.waiting.add(sender)  # late joiner of this tick: wait for its current round too

    def _start_round(self, r: int) -> None:
        self.phase, self.round = BEACON, r
        self.round_t0 = self.clock()
        self.deadline = self.round_t0 + self.cfg.phase_deadline_s
        self._send(self._beacon())
        if r == 0:
            self.waiting_cells = self.occupied - self.silent
            for cell in list(self.occupied):
                j = self.buf.cells.get(cell)
                if j is not None:
                    self._claim(j, self.buf.beacons[j][0])
        self.waiting = {j for j in self.peers if len(self.buf.beacons[j]) <= r}

    def _beacon(self) -> Beacon:
        b = self.policy.beacon()
        self.role_name = ROLE_NAMES[int(b.role)]
        return Beacon(self.id, self.tick, self.pos[0], self.pos[1], self.role_name, b.priority,
                      self.policy.waiting)

    def advance(self) -> None:
        """Move through every phase whose messages are all in."""
        while self.phase != IDLE:
            if self.phase == STATE:
                if not self._perceived():
                    return
                self._perceive()
            elif self.phase == BEACON:
                if self.waiting or (self.round == 0 and self.waiting_cells):
                    return
                self._elect()
            elif self.phase == ROLE:
                if self.waiting:
                    return
                self._start_cast()
            elif self.phase == CAST:
                if self.waiting:
                    return
                self._decide()
            elif self.phase == INPUTS:
                if not self._inputs_in():
                    return
                self._choose(self.held_logits)
            elif self.phase == PUSH:
                if self.waiting:
                    return
                self._plan()
            elif self.phase == CLAIM:
                if self.waiting:
                    return
                self._settle()
            else:  # DECIDE: the bus calls finish(); SETTLE: settled()
                return

    def _elect(self) -> None:
        r, got = self.round, self.buf.heard
        heard = [got[j][r] for j in sorted(self.peers) if len(got[j]) > r]  # peers[j] is the beacon's cell
        self.policy.elect(heard)
        self._mark("beacon", self.round_t0)
        if r + 1 < self.rounds:
            self._start_round(r + 1)
            return
        self.phase, self.round = ROLE, self.rounds
        self.round_t0 = self.clock()
        self.deadline = self.round_t0 + self.cfg.phase_deadline_s
        st = self.policy.state
        self.role_name = ROLE_NAMES[int(st.role)]
        self._send(ClusterMessage(self.id, st.head, self.tick, np.asarray(self.message, np.float32)))
        self.waiting = {j for j in self.peers if j not in self.buf.cluster}

    def _start_cast(self) -> None:
        self._mark("role", self.round_t0)
        self.phase = CAST
        self.round_t0 = self.clock()
        self.deadline = self.round_t0 + self.cfg.phase_deadline_s
        cl = self.buf.cluster
        self.heads = [j for j in sorted(self.peers) if j in cl and cl[j].head == j]
        if self.policy.is_head:
            inbox = [(j, self.peers[j], self.buf.cluster[j].vector) for j in sorted(self.peers) if j in self.buf.cluster]
            self.own_cast = self.policy.broadcast(inbox)
            to = tuple(sorted(set(self.peers) | {self.id}))
            self._send(Broadcast(self.id, self.tick, to, self.own_cast))
        self.waiting = {j for j in self.heads if j not in self.buf.casts}

    def _decide(self) -> None:
        self._mark("cast", self.round_t0)
        t0 = self.clock()
        casts = [(j, self.peers[j], self.buf.casts[j].vector) for j in self.heads if j in self.buf.casts]
        if self.policy.is_head:
            casts.append((self.id, self.pos, self.own_cast))
            casts.sort(key=lambda c: c[0])
        if self.heads and not casts:
            self.counters["own_message"] += 1
        cl = self.buf.cluster
        forged = sum(1 for j in self.buf.casts if j in self.peers and j not in self.heads
                     and j in cl and cl[j].head != j)
        if forged:  # broadcasts from peers that announced another role
            self.counters["spoofed"] += forged
        self.policy.receive(casts)
        self.phase, self.t_decide = DECIDE, t0
        self.bus.request_act(self)  # the bus runs act (batched over the agents ready) -> finish()

    def finish(self, logits, chosen: int | None = None) -> None:
        """act()'s logits (1, A) for this tick: choose the action and send the command (with
        `coordinate`: the claim, and the command once the claims in view are in). With
        goal_bias the choice waits for this episode's map and goal first (phase INPUTS).
        chosen: the policy's choice from these logits, made already (PeerBus._act, batched)."""
        if not self.can_choose():
            self.phase, self.held_logits = INPUTS, logits
            self.deadline = self.clock() + self.cfg.phase_deadline_s
            return
        self._choose(logits, chosen)

    def can_choose(self) -> bool:
        """Whether the choice can be made now (goal_bias and push wait for the map and goal)."""
        return not (self.cfg.settings.goal_bias or self.cfg.settings.push) or self._inputs_in()

    def choice_inputs(self) -> list:
        """Before the policy chooses: the map it needs given to it; returns the neighbours'
        (row, col, waiting) it chooses with."""
        if self.cfg.settings.goal_bias or self.cfg.settings.push:  # (push: PIBT reads the map)
            grid = self._map()
            if grid is not self.policy.grid:
                self.policy.set_map(grid)
        return self._neighbours()

    def sync_map(self, tick: int) -> None:
        """A model with the heuristic observation channels reads the episode's map when it
        encodes (AgentPolicy.observation); without the map yet they are zero (counted)."""
        if not getattr(self.policy, "heur_channels", 0):
            return
        grid = self.bus.map_at(tick, self.episode_floor)
        if grid is None:
            self.counters["no_map_obs"] += 1
        elif grid is not self.policy.grid:
            self.policy.set_map(grid)

    def _map(self):
        """The map of this tick's episode (maps are stamped with its first tick), None if not in."""
        return self.bus.map_at(self.tick, self.episode_floor)

    def _inputs_in(self) -> bool:
        """The episode's map and goal are both in (what goal_bias's distance map is made of)."""
        return self._map() is not None and self.goal is not None

    def _choose(self, logits, chosen: int | None = None) -> None:
        if chosen is None:
            chosen = self.policy.choose(logits, self.choice_inputs())
        self.last_action = chosen
        if self.policy.stuck:
            self.counters["unstick_moves"] += 1  # a forced move (AgentConfig.unstick)
        if self.policy.no_map:
            self.counters["no_map"] += 1  # goal_bias without /map yet: chosen without the bias
        if self.cfg.settings.shield:  # the sim picks the joint action from every agent's intent
            logits, priority, stuck = self.policy.shield_inputs()
            self._send(Intent(self.id, self.tick, logits, priority, stuck))
        elif self.cfg.settings.coordinate:
            self._mark("decide", self.t_decide)
            if self.cfg.settings.push:  # in a late move it announces staying only, as in pico eval
                me, row, col, scores, priority, off_goal = self.policy.push_claim(self.busy_dest is not None)
                self.own_push = Push(me, self.tick, row, col, off_goal, scores, priority)
                self._send(self.own_push)
                self._wait_for(PUSH, self.buf.pushes)
            else:
                self._send_claim()
            return
        else:
            self._send(Command.move(self.id, self.tick, self.pos, self.last_action))
        self.phase = IDLE
        self._mark("decide", self.t_decide)
        self._mark("tick", self.t_start)

    def _wait_for(self, phase: str, box: dict) -> None:
        """Wait (phase PUSH or CLAIM) for the message of every agent in view not in `box` yet."""
        self.phase, self.round_t0 = phase, self.clock()
        self.deadline = self.round_t0 + self.cfg.phase_deadline_s
        self.waiting = {j for j in self.peers if j not in box}
        self.bus.dirty.add(self.id)

    def _send_claim(self) -> None:
        me, row, col, action, priority = self.policy.claim()
        if self.busy_dest is not None:
            action = 0  # in a late move (sim.delays): it claims to stay, as in pico eval
        self.own_claim = Claim(me, self.tick, row, col, action, priority)
        self._send(self.own_claim)
        self._wait_for(CLAIM, self.buf.claims)

    def _plan(self) -> None:
        """All pushes in view are in (or the deadline passed): the move to claim, PIBT over them
        (AgentPolicy.plan). A peer without its Push (or with one from another cell than its
        beacon's), or a silent agent in view, stays in the plan: nobody plans into its cell."""
        pushes = [self.own_push.as_tuple()]
        for j in sorted(self.peers):
            p = self.buf.pushes.get(j)
            if p is not None and (p.row, p.col) == self.peers[j]:
                pushes.append(p.as_tuple())
                continue
            if p is not None:
                self.counters["spoofed"] += 1  # a push from another cell than the sender's beacon
            pushes.append((j, *self.peers[j], STAYS, self.buf.beacons[j][0].priority, 0))
        taken = {self.pos} | set(self.peers.values())
        for k, cell in enumerate(sorted(self.occupied - taken)):
            pushes.append((-1 - k, *cell, STAYS, 0.0, 0))
        self.policy.plan(pushes)
        if self.policy.grid is None:
            self.counters["no_map_push"] += 1  # without /map: the greedy claim
        self._mark("push", self.round_t0)
        self._send_claim()

    def _busy_in_view(self) -> list:
        """(id, cell, destination) of the agents in view that are in a late move, from their states."""
        out = []
        for j in sorted(self.peers):
            st = self.buf.states.get(j)
            if st is not None and st.busy:
                out.append((j, (st.row, st.col), (st.dest_row, st.dest_col)))
        return out

    def _neighbours(self) -> list[tuple[int, int, int]]:
        """(row, col, waiting) of the agents in view, from their round-0 beacons (yield_after)."""
        return [(b.row, b.col, b.waiting) for b in (self.buf.beacons[j][0] for j in sorted(self.peers))]

    def _settle(self) -> None:
        """All claims in view are in (or the deadline passed): settle the move, send the command."""
        claims, silent, never_heard = [self.own_claim.as_tuple()], [], False
        for j in sorted(self.peers):
            c = self.buf.claims.get(j)
            if c is not None and (c.row, c.col) == self.peers[j]:
                claims.append(c.as_tuple())
                continue
            if c is not None:
                self.counters["spoofed"] += 1  # a claim from another cell than the sender's beacon
            claims.append((j, *self.peers[j], 0, self.buf.beacons[j][0].priority))  # it stands there...
            silent.append((j, self.peers[j], 1))  # ... or is on its way to any cell next to it
        if self.state_tick == self.tick:  # this tick was perceived here (on_tick), from the states
            for j in sorted(self.peers):  # a state that did not come: it may be in a late move next to it
                if j not in self.buf.states and self.buf.claims.get(j) is not None:
                    silent.append((j, self.peers[j], 1))
            for k, cell in enumerate(sorted(self.unseen)):  # a beacon from a cell our observation shows empty
                silent.append((-1000 - k, cell, 1))
            # heard of but not a peer this tick (its state came late or is old): anywhere it could have
            # gone since, one move more; the silent cells are only asked whether they reach a cell next
            # to this agent (silent_could_enter), so the farther are left out
            r0, c0 = self.pos
            unheard, heard, lo, me = [], 0, self.known_from, self.id
            for j, (cell, _, t) in self.bus.heard_of(self.episode).items():  # (AgentCore.known, inline)
                if j != me and t >= lo:
                    heard += 1
                    if j not in self.peers:
                        radius = self.tick - t + 1
                        dr, dc, reach = cell[0] - r0, cell[1] - c0, radius + 1
                        if -reach <= dr <= reach and -reach <= dc <= reach and abs(dr) + abs(dc) <= reach:
                            unheard.append((j, cell, radius))
            unheard.sort(key=lambda x: x[0])
            silent.extend(unheard)
            # a member of the fleet never heard this episode could stand anywhere, next to us too:
            # until everyone has been heard once, no move is permitted (a lost first state)
            never_heard = heard < self.bus.n - 1
        taken = {self.pos} | set(self.peers.values())
        for k, cell in enumerate(sorted(self.occupied - taken)):  # in view but silent: the same
            claims.append((-1 - k, *cell, 0, 0.0))
            silent.append((-1 - k, cell, 1))
        self.phase, self.settling = SETTLE, (claims, silent, never_heard)
        self.bus.request_settle(self)  # the bus settles the agents ready (batched) -> settled()

    def settled(self, action: int | None = None) -> None:
        """The policy's settled move from the claims _settle gathered (None: settled here, alone):
        the safety rules, then the command."""
        claims, silent, never_heard = self.settling
        self.phase = CLAIM  # (should this raise, the claim phase goes on as before: settled again)
        self.last_action = self.policy.settle(claims) if action is None else action
        if self.cfg.safe and self.last_action and self._map() is not None:
            mine = (self.id, *self.pos, self.last_action, self.own_claim.priority)
            others = [c for c in claims if c[0] != self.id]
            busy = [(j, st_cell, dest) for j, st_cell, dest in self._busy_in_view()]
            held = hold_one(self.id, self._map(), [mine] + others, busy, silent)
            if held != self.last_action:
                self.last_action = held
                self.counters["held"] += 1  # AgentConfig.safe: the cell was not held
        if never_heard and self.last_action:
            self.last_action = 0
            self.counters["held_for_unheard"] += 1  # an agent never heard could be in the target cell
        if silent and self.last_action and self._map() is not None:
            me = self.own_claim
            target = (me.row + int(DELTAS[self.last_action][0]), me.col + int(DELTAS[self.last_action][1]))
            if silent_could_enter(self._map(), target, silent):  # a missing claim is never permission
                self.last_action = 0
                self.counters["held_for_silent"] += 1
        if self.last_action != self.own_claim.action:
            self.counters["claims_dropped"] += 1  # the move would not surely go: stayed
        self._send(Command.move(self.id, self.tick, self.pos, self.last_action))
        self.phase = IDLE
        self._mark("claim", self.round_t0)
        self._mark("tick", self.t_start)

    def _timeout(self) -> None:
        if self.phase == STATE:
            self.counters["timeout_state"] += 1  # observe with the states that came
            self.waiting, self.late = set(), True
        elif self.phase == BEACON:
            self.counters["timeout_beacon"] += 1
            if self.round == 0:
                self.silent |= self.waiting_cells
                self.waiting_cells = set()
            self.waiting = set()
        elif self.phase == ROLE:
            self.counters["timeout_role"] += 1
            self.waiting = set()
        elif self.phase == CAST:
            self.counters["timeout_broadcast"] += 1
            self.waiting = set()
        elif self.phase == INPUTS:
            self.counters["timeout_inputs"] += 1
            self._choose(self.held_logits)  # with what is there (no map: no bias, counted no_map)
        elif self.phase == PUSH:
            self.counters["timeout_push"] += 1  # the missing ones stay (_plan)
            self.waiting = set()
        elif self.phase == CLAIM:
            self.counters["timeout_claim"] += 1
            self.waiting = set()

    # --- helpers ------------------------------------------------------------------------------

    def _send(self, msg) -> None:
        self.bus.send(self, msg)

    def _mark(self, phase: str, t0: float) -> None:
        self.latency[phase].append(self.clock() - t0)

    def report(self) -> dict:
        """Counters, and latency p50 / p99 over the last LATENCY_WINDOW ticks, for /diagnostics
        and the stats file."""
        out = {"role": self.role_name, **dict(sorted(self.counters.items()))}
        for k, v in self.latency.items():
            if v:
                xs = np.sort(np.fromiter(v, float, len(v)))
                for q in (50, 99):  # nearest rank
                    out[f"{k}_p{q}_ms"] = round(float(xs[min(len(xs) - 1, int(q / 100 * len(xs)))]) * 1000, 3)
        return out


SIM = frozenset((auth.SIM,))  # the only sender of ticks and observations (pico_msgs_py.auth)
MAX_BUFFERED_TICKS = 4   # ticks a process keeps (the current ones and a little ahead)
_NOTHING_HEARD: dict = {}  # PeerBus.heard_of of an episode without a table (never written)
OBS_GATHER_S = 0.005     # wait at most this long for the rest of a tick's observations


class PeerBus:
    """What the agents of one process share, without rclpy: the per-tick buffers of peer messages
    (each parsed once), the drop counters, and direct delivery of the local agents' messages to
    each other. `publish(agent_id, kind, raw)` sends on the wire; `receive(kind, raw)` is the
    wire's input; both carry serialized messages (bytes: pico_msgs_py.cdr), so our own messages
    coming back are recognised without parsing them. Work is queued and run by `run()`, never
    re-entered, so a poke never lands inside another agent's step. `batcher`: a
    pico_ros.batching.BatchingModule, to encode and act for the process's agents in one pass."""

    SCHEMAS = {"state": State, "beacon": Beacon, "cluster": ClusterMessage, "cast": Broadcast, "claim": Claim,
               "push": Push}
    KINDS = {State: "state", Beacon: "beacon", ClusterMessage: "cluster", Broadcast: "cast", Claim: "claim",
             Push: "push", Command: "cmd", Intent: "cmd"}
    TOPICS = {"state": names.STATES, "beacon": names.BEACONS, "cluster": names.CLUSTER, "cast": names.BROADCAST,
              "claim": names.CLAIMS, "push": names.PUSHES}

    def __init__(self, cfg: AgentConfig, message_size: int, publish, batcher=None, key: bytes | None = None):
        """key: the fleet key (pico_msgs_py.auth): our messages go out sealed, and only sealed ones
        from a fleet member are taken (None: no authentication)."""
        self.n, self.rounds, self.publish = cfg.n_agents, cfg.rounds_per_step, publish
        self.counts = TopicCounts()  # every message received, by topic and outcome; every one sent
        self.key, self.verifier, self.signers = key, auth.Verifier(key), {}
        self.fleet = auth.Fleet(self.n)
        self.map_book = MapBook()
        self.radius = cfg.fov // 2
        self.agents: dict[int, AgentCore] = {}
        self.buffers: dict[int, TickBuffer] = {}
        self.heard: dict[int, dict] = {}  # episode -> agent -> (cell, goal, tick) of its newest State
        self.top_episode = -1  # the newest episode a local agent has begun
        self.echo: dict[int, Counter] = {}  # tick -> fingerprints of our publications, awaiting their echo
        self.dropped: Counter = Counter()
        self.expect = {k: Expect(n_agents=self.n or None, dim=None if k == "beacon" else message_size)
                       for k in self.SCHEMAS}
        self._queue: deque = deque()
        self.dirty: set[int] = set()  # agents with news to act on
        self._busy = False
        self.clock = time.monotonic
        self.on_command = None  # hook: called with (core) after each command
        # hook: (agent id, kind) -> True when no one outside this process hears that agent's `kind`
        # messages (the wire's PeerRouter asks DDS); such a message is only stored here, unsealed
        self.local_only = lambda agent_id, kind: False
        self.batcher = batcher
        self.pending_obs: dict[int, tuple] = {}  # agent id -> (observation, arrival), waiting for the batch
        self.pending_act: list[AgentCore] = []    # agents whose act() runs once the bus is quiet
        self.pending_perceive: list[tuple] = []   # (agent, Perceived) to observe in one batch (_perceive_due)
        self.t_first_perceive = 0.0
        self.pending_settle: list[AgentCore] = []  # agents whose claims are in, settled once the bus is quiet
        self._span = None  # _tick_span's cache (None: to be made)
        self._tick_expects: dict = {}  # (agent, map shape) -> Expect of its ticks
        self.t_first_obs = 0.0
        self.loss, self.loss_seed, self._loss_rngs = cfg.loss, cfg.loss_seed, {}

    def _loss_rng(self, core: AgentCore) -> np.random.Generator:
        """Each agent's own stream of losses (AgentConfig.loss), seeded by loss_seed and its id."""
        if core.id not in self._loss_rngs:
            self._loss_rngs[core.id] = np.random.default_rng([self.loss_seed, core.id])
        return self._loss_rngs[core.id]

    def now(self) -> int:
        """The process's tick: the newest of its agents' (-1 before the first observation)."""
        return max((a.tick for a in self.agents.values()), default=-1)

    def add_map(self, tick: int, grid) -> str | None:
        """A map (H, W) bool published at `tick` (an episode's first), or the reason it is not
        taken (pico_ros.intake.MapBook: another size than the run's, stale, duplicate, future)."""
        why = self.map_book.offer(int(tick), grid, self.now())
        if why is None:
            self.wake_waiting()
        return why

    def wake_waiting(self) -> None:
        """An episode input (map, goal) came: advance the agents waiting for theirs."""
        self.dirty.update(i for i, a in self.agents.items() if a.phase in (INPUTS, STATE))
        self.run(lambda: None)

    def map_at(self, tick: int, floor: int = -1):
        """The map in force at `tick` of an episode that began after tick `floor`: the newest
        published in (floor, tick] (None: this episode's map has not come yet)."""
        return self.map_book.at(tick, floor)

    def topic(self, agent: int, kind: str) -> str:
        if kind == "cmd":
            return (names.intent_topic if self.agents[agent].cfg.settings.shield else names.cmd_topic)(agent)
        return self.TOPICS[kind]

    def seal(self, agent: int, topic: str, msg) -> bytes:
        """The schema object `msg`, serialized and sealed by `agent` (only serialized without a
        key); its sequence number is marked seen, so a replay of our own message is one."""
        if self.key is None:
            return msg.to_bytes()
        s = self.signers.get(agent)
        if s is None:
            s = self.signers[agent] = auth.Signer(self.key, str(agent))
        out = s.seal_schema(msg, topic)
        self.verifier.note(str(agent), topic, s.seq[topic] - 1)
        return out

    def heard_of(self, episode: int) -> dict:
        """agent -> (cell, goal, tick) of its newest State of `episode` heard here: one table for
        the process's agents, which AgentCore.known reads (not to be written)."""
        return self.heard.get(episode, _NOTHING_HEARD)

    def began_episode(self, episode: int) -> None:
        """A local agent began `episode`: the tables of episodes before the one before it go."""
        if episode > self.top_episode:
            self.top_episode = episode
            for old in [e for e in self.heard if e < episode - 1]:
                del self.heard[old]

    def _hear_state(self, msg) -> None:
        """Keep a State in its episode's table if it is newer than what that table holds. Only the
        episodes the local agents are in or begin next have tables: a State of any other episode
        (a forged one among them) is only buffered, as before the tables."""
        if not self.top_episode - 1 <= msg.episode <= self.top_episode + 1:
            return
        heard = self.heard.setdefault(msg.episode, {})
        if msg.tick > heard.get(msg.agent, _UNHEARD)[2]:  # where it is: whom to wait for next tick
            heard[msg.agent] = ((msg.row, msg.col), (msg.goal_row, msg.goal_col), msg.tick)

    def buffer(self, tick: int) -> TickBuffer:
        buf = self.buffers.get(tick)
        if buf is None:
            buf = self.buffers[tick] = TickBuffer()
            for old in sorted(self.buffers)[:-MAX_BUFFERED_TICKS]:
                del self.buffers[old]
                self.echo.pop(old, None)
        return buf

    def send(self, core: AgentCore, msg) -> None:
        kind = self.KINDS[type(msg)]
        topic = self.topic(core.id, kind)
        if kind == "cmd":
            if self.publish(core.id, kind, self.seal(core.id, topic, msg)) is not False:
                self.counts.add_sent(topic)
            if self.on_command:
                self.on_command(core)
            return
        if self.loss and self._loss_rng(core).random() < self.loss:
            core.counters["lost"] += 1  # AgentConfig.loss: this peer message never reaches anyone
            return
        # With one process hosting every listener its agents get the message below; sealing and
        # sending it would only bring its echo back (~514 seals a tick at 100 agents).
        sent = self.local_only(core.id, kind)
        if not sent:
            raw = self.seal(core.id, topic, msg)
            box = self.echo.get(msg.tick)
            if box is None:
                box = self.echo[msg.tick] = Counter()
            box[raw] += 1
            sent = self.publish(core.id, kind, raw) is not False
        if sent:
            self.counts.add_sent(topic)
        self._queue.append(lambda: self._store(kind, msg))

    def run(self, work) -> None:
        """Run `work` and everything it queues, one item at a time; then advance the agents that
        got messages (in id order), once each rather than once per message, until all is quiet."""
        self._queue.append(work)
        if self._busy:
            return
        self._busy = True
        try:
            while self._queue or self.dirty or self.pending_act or self.pending_perceive or self.pending_settle:
                while self._queue:
                    self._guarded(self._queue.popleft())
                for i in sorted(self.dirty):
                    self.dirty.discard(i)
                    self._guarded(self.agents[i].advance)
                if not (self._queue or self.dirty):
                    if self._perceive_due():
                        self._guarded(self._observe)
                    elif not (self.pending_act or self.pending_settle):
                        break  # only perceptions waiting for the rest of the tick's (_perceive_due)
                    elif self.pending_settle:
                        self._guarded(self._settle)
                    else:
                        self._guarded(self._act)
        finally:
            self._busy = False

    def _guarded(self, work) -> None:
        """Whatever goes wrong in one step of the protocol is counted and logged, never fatal."""
        try:
            work()
        except Exception as e:  # noqa: BLE001 - the agents keep running
            self.dropped["protocol_error"] += 1
            self.log(f"error in the agent protocol: {e!r}")

    def log(self, line: str) -> None:
        """A warning line (the rclpy side logs it; here: nothing)."""

    def perceive(self, core: AgentCore, p: Perceived) -> None:
        if not self.pending_perceive:
            self.t_first_perceive = self.clock()
        self.pending_perceive.append((core, p))

    def _perceive_due(self) -> bool:
        """The pending perceptions are observed in one batch once no local agent is still to
        perceive their tick, or OBS_GATHER_S after the first (as the observations gather for the
        encode, which waits for all of them anyway): one observe of the fleet a tick instead of
        one per wave of agents."""
        if not self.pending_perceive:
            return False
        if self.clock() - self.t_first_perceive >= OBS_GATHER_S:
            return True
        t = self.pending_perceive[0][1].tick
        return all(a.state_tick >= t and a.phase != STATE for a in self.agents.values())

    def _observe(self) -> None:
        """The observations of the agents that have perceived (in the order they did), made by
        sim.observe.observe_many: a few batched observe calls instead of one per agent."""
        todo, self.pending_perceive = self.pending_perceive, []
        by_map: dict[tuple, list] = {}  # (one map and tick: in practice one group)
        for core, p in todo:
            by_map.setdefault((id(p.grid), p.tick), []).append((core, p))
        made = {}
        for (_, tick), items in by_map.items():
            grid, fov = items[0][1].grid, items[0][0].cfg.fov
            buf = self.buffers.get(tick)  # the tick's states: what the agents most often observe
            states = buf.states if buf is not None else {}
            ids = sorted(states)
            fleet = [((states[j].row, states[j].col), (states[j].goal_row, states[j].goal_col)) for j in ids]
            where = {j: k for k, j in enumerate(ids)}
            try:
                out = observe_many(grid, [(p.pos, p.goal, p.near) for _, p in items], fov,
                                   fleet=fleet, rows=[where.get(core.id) for core, _ in items])
            except Exception:  # noqa: BLE001 - then one by one: only the agent it fails for loses its tick
                out = [None] * len(items)
                for k, (_, p) in enumerate(items):
                    self._guarded(lambda: out.__setitem__(k, observe_many(grid, [(p.pos, p.goal, p.near)], fov)[0]))
            made.update((id(p), o) for (_, p), o in zip(items, out) if o is not None)
        for core, p in todo:
            if id(p) in made:
                self._guarded(lambda: core.perceived(p, *made[id(p)]))

    def request_act(self, core: AgentCore) -> None:
        self.pending_act.append(core)

    def request_settle(self, core: AgentCore) -> None:
        self.pending_settle.append(core)

    def _settle(self) -> None:
        """The settled moves of the agents whose claims are in, batched per PolicyConfig
        (models.policy.settle_many: each the move it settles alone); each then sends its command
        (in the order they got ready). A batch that fails is left to its agents."""
        ready, self.pending_settle = [a for a in self.pending_settle if a.phase == SETTLE], []
        out = self._per_config(ready, lambda g: settle_many([a.policy for a in g], [a.settling[0] for a in g]),
                               "settle")
        for a in ready:
            self._guarded(lambda: a.settled(out.get(a.id)))

    def _act(self) -> None:
        """act() for every agent that has its received message, in one forward pass when a batcher
        is there; each agent then sends its command (in id order)."""
        ready = sorted(self.pending_act, key=lambda a: a.id)
        self.pending_act = []
        if not ready:
            return
        items = [a.policy.act_inputs() for a in ready]
        if self.batcher is not None and len(ready) > 1:
            rows = self.batcher.act_many(items)
        else:
            import torch

            with torch.inference_mode():
                rows = [a.policy.model.module.act(f, torch.from_numpy(r[None])) for a, (f, r) in zip(ready, items)]
        go = [(a, lg) for a, lg in zip(ready, rows) if a.phase == DECIDE]
        logits = {a.id: lg for a, lg in go}
        # the policies' choices of the agents that can choose now (models.policy.choose_many:
        # what each would choose alone); the others, and a batch that fails, choose in finish
        chosen = self._per_config([a for a, _ in go if a.can_choose()],
                                  lambda g: choose_many([a.policy for a in g], [logits[a.id] for a in g],
                                                        [a.choice_inputs() for a in g]), "choice")
        for a, lg in go:
            a.finish(lg, chosen.get(a.id))

    def _per_config(self, agents: list, run, what: str) -> dict:
        """run(group) -> one result per agent, for each group of 2+ agents whose AgentPolicy shares
        a PolicyConfig (a batched models.policy function) -> agent id -> result. A batch that fails
        is logged and left to its agents (each works alone, counted where it fails)."""
        groups: dict = {}
        for a in agents:
            if isinstance(a.policy, AgentPolicy):
                groups.setdefault(a.policy.cfg, []).append(a)
        out = {}
        for group in groups.values():
            if len(group) < 2:
                continue
            try:
                results = run(group)
            except Exception as e:  # noqa: BLE001 - then one by one
                self.log(f"batched {what} failed, one agent at a time: {e!r}")
                continue
            out.update((a.id, r) for a, r in zip(group, results))
        return out

    def receive(self, kind: str, raw: bytes) -> None:
        """A message from the wire (its serialized bytes): our own echo is counted as such, a bad
        one is dropped and counted (its seal, its schema, a tick outside the window), a good one
        is stored (_store counts it then)."""
        topic = self.TOPICS[kind]
        for box in self.echo.values():
            if box.get(raw):
                box[raw] -= 1  # our own message coming back; already delivered locally
                self.counts.count(topic, OWN)
                return
        try:
            sender, m = self.verifier.open(read_multiarray(raw), topic, self.fleet)
            msg = self.SCHEMAS[kind].from_msg(m, self._expect(kind))
            if sender is not None and sender != str(msg.agent):
                raise SpoofError(msg.NAME, f"agent={msg.agent} sealed by {sender}")
            if msg.agent in self.agents:  # claims an id this process hosts, but we did not send it
                raise SpoofError(msg.NAME, f"agent={msg.agent} is ours")
        except SchemaError as e:
            return self._drop(topic, e.reason)
        except CDRError:
            return self._drop(topic, "malformed")
        except Exception as e:  # noqa: BLE001 - whatever arrives, the agents keep running
            self.log(f"error reading a message on {topic}: {e!r}")
            return self._drop(topic, "error")
        self.run(lambda: self._store(kind, msg, topic))

    def _expect(self, kind: str) -> Expect:
        shape = self.map_book.shape
        return self.expect[kind] if shape is None else self.expect[kind].replace(shape=shape)

    def _drop(self, topic: str, reason: str) -> None:
        self.counts.count(topic, reason)
        self.dropped[reason] += 1

    def _store(self, kind: str, msg, topic: str | None = None) -> None:
        """Buffer a peer message of a tick (`topic`: it came from the wire, and is counted here;
        None: one of ours, delivered locally)."""
        why = self._store_one(kind, msg)
        if topic is not None:
            if why is None:
                self.counts.count(topic, ACCEPTED)
            else:
                self._drop(topic, why)

    def tick_moved(self) -> None:
        """A local agent's tick changed (AgentCore.tick): the span of their ticks is made anew."""
        self._span = None

    def _tick_span(self) -> tuple:
        """(lowest, highest) tick of the local agents that have begun one; () before any has."""
        if self._span is None:
            ticks = [a.tick for a in self.agents.values() if a.tick >= 0]
            self._span = (min(ticks), max(ticks)) if ticks else ()
        return self._span

    def _store_one(self, kind: str, msg) -> str | None:
        span = self._tick_span()
        if span and msg.tick < span[0]:  # older than every local agent's tick: of no use now
            return behind(msg.tick, span[0])  # late (a slow peer or link) or stale (a replay)
        if span and msg.tick >= span[1] + MAX_BUFFERED_TICKS:
            return "future"  # further ahead than any peer can be
        buf, j = self.buffer(msg.tick), msg.agent
        if kind == "state":
            if j in buf.states:
                return "duplicate"
            buf.states[j] = msg
            self._hear_state(msg)
            t = msg.tick
            for a in buf.state_waiters.pop(j, ()):  # the agents gathering this tick's states that wait for j
                if a.phase == STATE and a.state_tick == t and j in a.waiting:
                    a.waiting.discard(j)
                    if not a.waiting:  # (while it waits for more, advancing it changes nothing)
                        self.dirty.add(a.id)
            return None
        if kind == "beacon":
            got = buf.beacons.get(j, [])
            cell = (msg.row, msg.col)
            if got and cell != (got[0].row, got[0].col):
                return "spoofed"  # an agent does not move within a tick
            if not got and buf.cells.get(cell, j) != j:
                return "spoofed"  # another agent already claimed that cell
            if len(got) >= self.rounds:
                return "duplicate"
            buf.beacons.setdefault(j, got).append(msg)
            buf.heard.setdefault(j, []).append(CBRPBeacon(j, msg.priority, cell, _ROLE_CODES[msg.role]))
            buf.cells[cell] = j
        else:
            box = {"cluster": buf.cluster, "cast": buf.casts, "claim": buf.claims, "push": buf.pushes}[kind]
            if j in box:
                return "duplicate"
            box[j] = msg
            first = buf.beacons.get(j)
            if not first:
                return None  # nobody here knows j yet: its beacon brings it into view, and the buffer has this
            cell = (first[0].row, first[0].col)
        for a in buf.seeing(cell, self.radius):  # only the local agents of that tick that see the sender
            if a.id != j and a.tick == msg.tick:
                a.on_peer(kind, j, msg)
        return None

    def receive_tick(self, core: AgentCore, raw: bytes, topic: str) -> str | None:
        """The sim's tick for `core` from the wire (its serialized bytes on `topic`): sealed by the
        sim (with a fleet key), well-formed, its cells on the map, its tick inside the window
        around the agent's (pico_ros.intake.TickGate); else dropped and counted (the reason is
        returned; None: it started the tick)."""
        from pico_msgs_py import TickPose

        try:
            _, m = self.verifier.open(read_multiarray(raw), topic, SIM)
            tp = TickPose.from_msg(m, self._tick_expect(core.id))
            why = core.gate.check(tp.tick)
        except SchemaError as e:
            why = e.reason
        except CDRError:
            why = "malformed"
        except Exception as e:  # noqa: BLE001 - a bad message never stops the agent
            self.log(f"error reading {topic}: {e!r}")
            why = "error"
        self.counts.count(topic, why or ACCEPTED)
        if why is not None:
            core.counters[f"tick_{why}"] += 1
            return why
        core.gate.take(tp.tick)
        if tp.tick <= max(core.tick, core.state_tick):  # the gate followed the sim's clock back from a forged tick
            core.tick, core.state_tick = min(core.tick, tp.tick - 1), min(core.state_tick, tp.tick - 1)
            self.tick_moved()
        self.tick(core, tp)
        return None

    def _tick_expect(self, agent: int) -> Expect:
        """What a tick for `agent` must be: its own, of a fleet member, on the map (made once per map size)."""
        key = (agent, self.map_book.shape)
        got = self._tick_expects.get(key)
        if got is None:
            got = self._tick_expects[key] = Expect(agent=agent, n_agents=self.n or None, shape=self.map_book.shape)
        return got

    def tick(self, core: AgentCore, tp) -> None:
        """The sim's TickPose for one local agent: its tick starts (perception, AgentCore.on_tick)."""
        now = self.clock()
        self.run(lambda: core.on_tick(tp, now))

    def observation(self, core: AgentCore, obs) -> None:
        """Observations of one tick come in a burst: gather the local agents' ones and encode them
        in one batch once all are in (or OBS_GATHER_S after the first)."""
        now = self.clock()
        if not self.pending_obs:
            self.t_first_obs = now
        self.pending_obs[core.id] = (obs, now)
        if len(self.pending_obs) == len(self.agents):
            self.flush_obs()

    def flush_obs(self) -> None:
        pending, self.pending_obs = self.pending_obs, {}
        self.run(lambda: self._start_tick(pending))

    def _start_tick(self, pending: dict) -> None:
        """Encode the gathered observations in one batch (agents starting an episode reset their
        memory first), then let each agent run, in id order."""
        rows = {}
        if self.batcher is not None and len(pending) > 1:
            for i, (obs, _) in pending.items():
                if obs.tick > self.agents[i].tick:
                    self.agents[i].begin_episode(obs)
            batch = [i for i, (obs, _) in pending.items()
                     if obs.episode == self.agents[i].episode and obs.tick > self.agents[i].tick
                     and obs.fov.shape[-1] == self.agents[i].cfg.fov]
            if batch:
                for i in batch:
                    self.agents[i].sync_map(pending[i][0].tick)
                out = self.batcher.encode_many([
                    (self.agents[i].policy.observation(pending[i][0].fov, (pending[i][0].row, pending[i][0].col)),
                     pending[i][0].goal_vec) + self.agents[i].policy.memory() for i in batch])
                rows = dict(zip(batch, out))
        entered = {}
        for i in sorted(pending):
            got = self.agents[i].enter_tick(*pending[i], encoded=rows.get(i))
            if got is not None:
                entered[i] = got
        groups: dict = {}  # the policies' encode, batched per PolicyConfig (models.policy.encode_many)
        for i in entered:
            a = self.agents[i]
            key = a.policy.cfg if isinstance(a.policy, AgentPolicy) else ("alone", i)
            groups.setdefault(key, []).append(i)
        for ids in groups.values():
            if len(ids) > 1:
                out = encode_many([self.agents[i].policy for i in ids], [entered[i] for i in ids])
            else:
                out = [self.agents[ids[0]].policy.encode(*entered[ids[0]])]
            for i, (_, msg) in zip(ids, out):
                self.agents[i].message = msg
        for i in entered:
            self.agents[i].start_tick()

    def poll(self, now: float) -> None:
        if self.pending_obs and now - self.t_first_obs >= OBS_GATHER_S:
            self.flush_obs()
        self.run(lambda: [a.poll(now) for a in self.agents.values()])

    def stats(self) -> dict:
        return {"dropped": dict(sorted(self.dropped.items())),
                "agents": {str(i): a.report() for i, a in sorted(self.agents.items())},
                "topics": self.counts.as_dict()}
