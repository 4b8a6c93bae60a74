"""Execution without a global tick over ROS, without rclpy: each agent decides when its AGV's bridge
reports it idle at a cell, and drives into a cell only once it holds it (sim.holding). The rclpy
side is pico_ros.async_agent_node (`pico-async-agents`, one process hosting some of the agents).

One agent (AsyncAgent), what it reads and says:

  * /agv_<id>/exec (pico.exec/1, its bridge): where the AGV is and what it does; the state with
    the newest stamp counts. Its first idle state places it (sim.holding.Holder at that cell).
  * /agv_<id>/goal, /map: its goal and the map (the decision's inputs).
  * /pico/reports (pico.report/1, every agent): sim.holding.Report, and what the neighbours'
    decisions read of its own last one (models.async_agents.Said). Sent on every change and at
    least every `beat_s`, and soon after it hears a new claim of a cell near its AGV (the answer
    the claimant waits for). A receiver keeps the newest report of each sender (by seq).
  * /agv_<id>/cmd (pico.cmd/2, to its bridge): the next cell, with the tick the bridge asked for
    (its idle state's `tick`), sent only for a move it holds.

Its loop (poll(now), on a timer and on every message):

  idle at a cell, `move_s` after its last decision (at once after an arrival or a withdrawn claim):
      decide (models.async_agents.PicoAgents.decide, from the newest reports of the agents in its
      view: sim.async_exec.view_of) -> a stay (decide again in move_s) or a claim of the cell
  claiming: holds it (sim.holding.blocker is None) -> command the move; not within patience_s ->
      withdraw (it stayed) and decide again
  driving: the bridge reports idle on the destination -> arrived (the cell it left is free); idle
      on its cell, refused for good (non_adjacent, blocked, off_map) -> the move did not start
      (Holder.cancel); still idle on its cell ACK_TIMEOUT_S after the command -> sent again with
      the bridge's tick; in fault -> it keeps holding both cells

A missing or late message is never permission: an agent never heard blocks every claim, one heard
long ago could be on any cell within `1 + (now - stamp) / min_move_s` moves of where it was
(sim.holding.reach: min_move_s must be at most the shortest move any bridge makes), and a claim
holds only with every such agent's answer. A lost report (`loss`: each is dropped for each
receiving agent with that probability, seeded per receiver) only delays. Stamps are the senders'
clocks (ROS time): the hosts' clocks must agree (one host, or NTP/PTP) to well under min_move_s.
Settings.push (PIBT over one tick's moves, sim/push.py) needs a global tick: `pico run --async`
and `pico-async-agents` refuse it at start-up with one line.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from models.async_agents import Said
from pico_msgs_py import Command, ExecState, Expect, PeerReport, SchemaError, auth
from pico_msgs_py.bridge import ACK_TIMEOUT_S, BRIDGE_SENDER, FAULT, IDLE, TIMEOUT_S
from pico_msgs_py.cdr import CDRError, read_multiarray
from pico_msgs_py.counts import ACCEPTED, OWN, TopicCounts
from pico_msgs_py.names import REPORTS, cmd_topic, exec_topic
from sim.actions import DELTAS
from sim.async_exec import ACTIONS, view_of
from sim.holding import Holder, Report, blocker

WAITING, IDLE_AT, CLAIMING, DRIVING = "waiting", "idle", "claiming", "driving"
BRIDGE = frozenset((BRIDGE_SENDER,))
FOR_GOOD = ("non_adjacent", "blocked", "off_map")  # refusals that a second try would get again


@dataclass(frozen=True)
class AsyncConfig:
    """The protocol's timing (seconds) and the fleet's size."""

    n_agents: int
    move_s: float = 1.0          # a stay lasts this long before the next decision
    min_move_s: float = 0.8      # the shortest move any bridge makes (sim.holding.reach)
    beat_s: float = 0.25         # a report at least this often
    patience_s: float = 1.0      # a claim not held within this is withdrawn
    answer_radius: int = 2       # a new claim of a cell this close (Manhattan) to the AGV is answered at once
    loss: float = 0.0            # each report dropped for each receiving agent with this probability
    loss_seed: int = 0

    def __post_init__(self):
        if self.n_agents < 1:
            raise ValueError(f"n_agents must be >= 1, got {self.n_agents}")
        for k in ("move_s", "min_move_s", "beat_s", "patience_s"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{k} must be a finite number > 0, got {v}")
        if not 0.0 <= self.loss <= 1.0:
            raise ValueError(f"loss must be in [0, 1], got {self.loss}")


def _stamp(t: float) -> tuple[int, int]:
    sec = int(math.floor(t))
    return sec, min(int(round((t - sec) * 1e9)), 10**9 - 1)


def to_wire(report: Report, said: Said | None) -> PeerReport:
    """sim.holding.Report and the decision's payload -> pico.report/1."""
    sec, nsec = _stamp(report.stamp)
    acks = tuple(sorted((int(j), int(c)) for j, c in report.acks.items()))
    extra = {} if said is None else {"goal": said.goal, "priority": said.priority, "role": said.role,
                                     "waiting": said.waiting, "message": said.message, "cast": said.cast}
    return PeerReport(report.agent, report.seq, sec, nsec, report.cell, report.dest, report.claim,
                      report.precedence, report.claims, acks, **extra)


def from_wire(m: PeerReport) -> tuple[Report, Said | None]:
    """pico.report/1 -> (sim.holding.Report, Said or None)."""
    r = Report(m.agent, m.seq, m.stamp_s, m.cell, m.dest, m.claim, m.precedence, m.claims, dict(m.acks))
    if not m.decided:
        return r, None
    return r, Said(m.goal, m.priority, m.role, m.message, m.cast, m.waiting)


class AsyncAgent:
    """One agent's protocol (module docstring). `bus` provides decider, grid, cfg and the outputs
    send_report(agent, Report, Said) and send_command(agent, tick, cell)."""

    def __init__(self, agent: int, bus):
        self.id, self.bus, self.cfg = int(agent), bus, bus.cfg
        self.holder: Holder | None = None
        self.goal: tuple[int, int] | None = None
        self.goal_number = -1
        self.exec: ExecState | None = None
        self.exec_at = -math.inf       # when (own clock) the newest exec state came
        self.heard: dict[int, tuple[Report, Said | None]] = {}
        self.said: Said | None = None
        self.phase = WAITING
        self.joined = False
        self.next_decide = -math.inf
        self.claim_since = 0.0
        self.view: list = []
        self.cmd: tuple[int, tuple[int, int], float, int] | None = None  # (tick, dest, sent at, refused then)
        self.report_due = False
        self.last_sent = -math.inf
        self.counters: Counter = Counter()

    # --- inputs -------------------------------------------------------------------------------

    def on_goal(self, cell, number: int = 0) -> None:
        """A goal from the monitor (or a fleet manager); `number`: its goal pose's tick, 0 for the
        first and higher for each next one (lifelong). The highest heard holds; the decision after
        it heads there."""
        if self.goal is not None and number <= self.goal_number:
            if (int(cell[0]), int(cell[1])) != self.goal or number < self.goal_number:
                self.counters["goal_old"] += 1
            return
        self.goal, self.goal_number = (int(cell[0]), int(cell[1])), int(number)

    def on_exec(self, st: ExecState, now: float) -> None:
        """A state of this AGV from its bridge (the newest stamp counts)."""
        if self.exec is not None and st.stamp_s < self.exec.stamp_s:
            self.counters["exec_old"] += 1
            return
        self.exec, self.exec_at = st, now
        h = self.holder
        if h is None:
            if st.state == IDLE:
                self.holder, self.report_due = Holder(self.id, st.cell), True
            return
        if self.phase == DRIVING:
            tick, dest, _, refused = self.cmd
            if st.state == IDLE and st.cell == dest:
                h.arrive()  # the bridge reports it on the destination: the cell it left is free
                self._after_move(now, "arrivals")
            elif st.state == IDLE and st.cell == h.cell and st.refused > refused and st.why in FOR_GOOD:
                # refused for a reason that stays (the bridge's map disagrees): it never left its
                # cell. (A busy or stale refusal may be of an earlier, resent command: the agent
                # keeps holding both cells and sends again; a command the bridge took cannot be
                # cancelled by the refusal of another.)
                h.cancel()
                self._after_move(now, f"refused_{st.why}")
            elif st.state == FAULT:
                self.counters["fault"] += 1  # it holds both cells for as long as it stays so
        elif st.cell != h.cell and st.state == IDLE:
            self.counters["moved_unbidden"] += 1  # the AGV is where its bridge says
            h.cell, self.report_due = st.cell, True

    def _after_move(self, now: float, what: str) -> None:
        self.counters[what] += 1
        self.cmd, self.phase, self.report_due, self.next_decide = None, IDLE_AT, True, now

    def on_report(self, r: Report, said: Said | None) -> None:
        """A peer's report (delivered once per receiving agent; the newest seq counts)."""
        old = self.heard.get(r.agent)
        if old is not None and r.seq <= old[0].seq:
            self.counters["report_old"] += 1
            return
        self.heard[r.agent] = (r, said)
        h = self.holder
        if r.claim is not None and h is not None and (old is None or r.claims > old[0].claims):
            near = min(abs(r.claim[0] - c[0]) + abs(r.claim[1] - c[1]) for c in (h.cell, h.dest) if c is not None)
            if near <= self.cfg.answer_radius:
                self.report_due = True  # the claimant waits for this agent's answer

    # --- the loop -----------------------------------------------------------------------------

    def poll(self, now: float) -> None:
        h = self.holder
        if h is None:
            return
        if self.phase == WAITING and self._ready(now):
            self.phase, self.next_decide = IDLE_AT, now
        if self.phase == CLAIMING:
            self._try_hold(now)
        elif self.phase == IDLE_AT and now >= self.next_decide:
            if now - self.exec_at > TIMEOUT_S:
                self.counters["bridge_silent"] += 1  # no decision on a bridge we do not hear
                self.next_decide = now + self.cfg.move_s
            elif self.exec.state == IDLE and self.exec.cell == h.cell:
                self._decide(now)
        elif self.phase == DRIVING:
            self._check_ack(now)
        if self.report_due or now - self.last_sent >= self.cfg.beat_s:
            self._send(now)

    def _ready(self, now: float) -> bool:
        """The decision's inputs are in (the map, the goal, the AGV's cell) and its bridge listens."""
        if self.goal is None or self.bus.grid is None or not self.bus.bridge_ready(self.id):
            return False
        if not self.joined:
            self.bus.decider.join(self.id, self.holder.cell, self.goal, np.random.default_rng([self.bus.seed, self.id]))
            self.joined = True
        return True

    def _decide(self, now: float) -> None:
        h = self.holder
        heard = [(j, r, s) for j, (r, s) in sorted(self.heard.items())]
        view = view_of(h.cell, heard, self.bus.decider.view_radius)
        action, precedence, self.said = self.bus.decider.decide(self.id, h.cell, self.goal, view)
        self.view, action = view, int(action)
        self.counters["decisions"] += 1
        grid = self.bus.grid
        tr, tc = h.cell[0] + int(DELTAS[action][0]), h.cell[1] + int(DELTAS[action][1])
        if action == 0 or not (0 <= tr < grid.shape[0] and 0 <= tc < grid.shape[1]) or grid[tr, tc]:
            self.bus.decider.settled(self.id, 0, view)
            self.next_decide, self.report_due = now + self.cfg.move_s, True
            return
        h.claim((tr, tc), float(np.float32(precedence)))  # ranked with what travels: a float32
        self.counters["claims"] += 1
        self.phase, self.claim_since, self.report_due = CLAIMING, now, True
        self._send(now)  # the claim goes out before it can hold (the others must answer it)
        self._try_hold(now)

    def _try_hold(self, now: float) -> None:
        h = self.holder
        heard = {j: r for j, (r, _) in self.heard.items()}
        b = blocker(h.mine(now), heard, range(self.cfg.n_agents), now, self.cfg.min_move_s)
        st = self.exec
        if b is None and not (st.state == IDLE and st.cell == h.cell and now - self.exec_at <= TIMEOUT_S):
            b = (self.id, "bridge not idle")  # held, but its own AGV does not take a command now
        if b is None:
            src, dest = h.cell, h.grant()
            self.counters["moves"] += 1
            self.cmd = (self.exec.tick, dest, now, self.exec.refused)
            self.phase, self.report_due = DRIVING, True
            self.bus.send_command(self.id, self.exec.tick, dest)
            self.bus.decider.settled(self.id, ACTIONS[(dest[0] - src[0], dest[1] - src[1])], self.view)
            return
        self.blocked_by = b
        if now - self.claim_since >= self.cfg.patience_s:
            h.withdraw()
            self.counters["withdrawn"] += 1
            self.counters[f"withdrawn_{b[1].replace(' ', '_')}"] += 1
            self.bus.decider.settled(self.id, 0, self.view)
            self.phase, self.report_due = IDLE_AT, True
            self._decide(now)  # it has stayed patience_s

    def _check_ack(self, now: float) -> None:
        """A move not started ACK_TIMEOUT_S after its command (the bridge idle on the cell, its
        state newer than the command) is commanded again with the bridge's tick; the agent holds
        both cells meanwhile."""
        tick, dest, sent, refused = self.cmd
        st = self.exec
        if now - sent >= ACK_TIMEOUT_S and st.state == IDLE and st.cell == self.holder.cell and self.exec_at > sent:
            self.counters["cmd_resent"] += 1
            self.cmd = (st.tick, dest, now, st.refused)
            self.bus.send_command(self.id, st.tick, dest)

    def _send(self, now: float) -> None:
        acks = {j: r.claims for j, (r, _) in self.heard.items()}
        self.bus.send_report(self.id, self.holder.report(now, acks), self.said)
        self.report_due, self.last_sent = False, now

    def report(self) -> dict:
        return {"phase": self.phase, "cell": list(self.holder.cell) if self.holder else None,
                "goal_number": self.goal_number, **dict(sorted(self.counters.items()))}


class AsyncBus:
    """The agents of one process: wire input (sealed bytes) checked once, local delivery, loss.

    decider: models.async_agents.PicoAgents; publish_report(raw), publish_command(agent, raw):
    the wire's output (serialized messages); key: the fleet key (None: no authentication)."""

    def __init__(self, cfg: AsyncConfig, ids, decider, publish_report, publish_command, key: bytes | None = None,
                 seed: int = 0, message_size: int | None = None):
        self.cfg, self.decider, self.seed = cfg, decider, int(seed)
        self.publish_report, self.publish_command = publish_report, publish_command
        self.grid = None
        self.agents = {int(i): AsyncAgent(int(i), self) for i in ids}
        self.key, self.verifier = key, auth.Verifier(key)
        self.signers = {i: auth.Signer(key, str(i)) for i in self.agents} if key is not None else {}
        self.fleet = auth.Fleet(cfg.n_agents)
        self.counts = TopicCounts()
        self.lost: Counter = Counter()
        self.errors = 0
        self.rngs = {i: np.random.default_rng([cfg.loss_seed, i]) for i in self.agents}
        self.expect = Expect(n_agents=cfg.n_agents, dim=message_size)

    # --- inputs from the wire -------------------------------------------------------------------

    def bridge_ready(self, agent: int) -> bool:
        """Whether agent `agent`'s commands reach its bridge (the node: its subscription is matched)."""
        return True

    def set_map(self, grid) -> str | None:
        """The episode's map (the first one holds); the reason it is not taken, else None."""
        if self.grid is not None:
            return "duplicate"
        self.grid = np.asarray(grid, dtype=bool)
        self.decider.set_map(self.grid)
        self.expect = self.expect.replace(shape=self.grid.shape)
        return None

    def receive_report(self, raw: bytes) -> str:
        """A report from the wire -> its outcome (accepted, own, or why it was dropped)."""
        try:
            if isinstance(raw, bytes):
                raw = read_multiarray(raw)
            sender, m = self.verifier.open(raw, REPORTS, self.fleet)
            pr = PeerReport.from_msg(m, self.expect)
            if sender is not None and sender != str(pr.agent):
                return self._count(REPORTS, "spoofed")
        except SchemaError as e:
            return self._count(REPORTS, e.reason)
        except CDRError:
            return self._count(REPORTS, "malformed")
        except Exception as e:  # noqa: BLE001 - whatever arrives, the agents keep running
            self.log(f"error reading a message on {REPORTS}: {e!r}")
            return self._count(REPORTS, "error")
        if pr.agent in self.agents:
            return self._count(REPORTS, OWN)  # delivered here already
        self._deliver(*from_wire(pr))
        return self._count(REPORTS, ACCEPTED)

    def receive_exec(self, agent: int, raw, now: float) -> str:
        """A state from agent `agent`'s bridge (sealed as the bridge, with a fleet key), at `now`."""
        topic = exec_topic(agent)
        try:
            if isinstance(raw, bytes):
                raw = read_multiarray(raw)
            _, m = self.verifier.open(raw, topic, BRIDGE)
            st = ExecState.from_msg(m, Expect(agent=agent, shape=None if self.grid is None else self.grid.shape))
        except SchemaError as e:
            return self._count(topic, e.reason)
        except CDRError:
            return self._count(topic, "malformed")
        except Exception as e:  # noqa: BLE001
            self.log(f"error reading a message on {topic}: {e!r}")
            return self._count(topic, "error")
        self._guarded(lambda: self.agents[agent].on_exec(st, now))
        return self._count(topic, ACCEPTED)

    def _count(self, topic: str, outcome: str) -> str:
        self.counts.count(topic, outcome)
        return outcome

    def _deliver(self, r: Report, said: Said | None) -> None:
        for i, a in self.agents.items():
            if i == r.agent:
                continue
            if self.cfg.loss and self.rngs[i].random() < self.cfg.loss:
                self.lost[i] += 1  # this report never reaches agent i
                continue
            self._guarded(lambda a=a: a.on_report(r, said))

    # --- outputs --------------------------------------------------------------------------------

    def send_report(self, agent: int, report: Report, said: Said | None) -> None:
        self._deliver(report, said)  # the local agents at once; the others over the wire
        raw = to_wire(report, said).to_bytes()
        if self.key is not None:
            raw = self.signers[agent].seal_bytes(raw, REPORTS)
        self.publish_report(raw)
        self.counts.add_sent(REPORTS)

    def send_command(self, agent: int, tick: int, cell) -> None:
        raw = Command(agent, tick, int(cell[0]), int(cell[1])).to_bytes()
        topic = cmd_topic(agent)
        if self.key is not None:
            raw = self.signers[agent].seal_bytes(raw, topic, "u1")
        self.publish_command(agent, raw)
        self.counts.add_sent(topic)

    def poll(self, now: float) -> None:
        for a in self.agents.values():
            self._guarded(lambda a=a: a.poll(now))

    def _guarded(self, work) -> None:
        """Whatever goes wrong in one agent's step is counted and logged, never fatal."""
        try:
            work()
        except Exception as e:  # noqa: BLE001 - the agents keep running
            self.errors += 1
            self.log(f"error in the asynchronous agent protocol: {e!r}")

    def log(self, line: str) -> None:
        """A warning line (the node logs it; here: nothing)."""

    def stats(self) -> dict:
        return {"agents": {str(i): {**a.report(), "lost": self.lost[i]} for i, a in sorted(self.agents.items())},
                "dropped": {"protocol_error": self.errors} if self.errors else {}, "topics": self.counts.as_dict()}
