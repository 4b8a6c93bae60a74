"""Execution without a global tick: an event-driven world in which every AGV moves on its own clock
and the agents talk only through reports that may be late or lost (the holding rule: sim.holding).

One episode (`run_episode`):

  * An agent decides only when its AGV is idle at a cell (`Decider.decide`, from the reports it
    has heard of the agents in its view): a stay lasts one move duration, then it decides again; a
    move becomes a claim of the neighbouring cell. The claim is held (sim.holding.blocker) or, after
    `patience_s`, withdrawn: the agent stayed, and decides again.
  * A held claim is a move: the AGV occupies both cells from then until it arrives, which takes
    move_s * (1 + U(-jitter, jitter)) and, with probability stall_prob, 1..stall_max move_s more
    (a stall before it drives: LoRR 2026 uses 0.02 and 5). Its report then shows it idle at the
    new cell: the bridge has reported leaving the old one.
  * Every agent sends its report on each change and every `beat_s`, and answers a claim it hears
    from an agent that may need it. Each report reaches each other agent after U(0, latency_s],
    or never, with probability `loss`. A receiver keeps the newest report of each sender.
  * Success: every AGV idle on its goal at one time, within max_steps move durations.
  * Lifelong (a sim.lifelong.TaskBoard given, reset at the starts: its first tasks handed out, as
    sim.lifelong.make_lifelong_env builds it): goals are the board's. When an AGV arrives on the
    errand it holds, the board moves it on to the next (or frees it) and hands out pool tasks to
    free agents; the run lasts max_steps move durations. Times on the board are whole move
    durations since the start.

All randomness comes from the episode's Generator (split per purpose, so a decider cannot change
the durations, stalls or losses). The record holds SR, MS (move durations), makespan_s (seconds),
the holding counts, and `occupancy` in the format of sim.occupancy (seconds), whose conflicts
(sim.occupancy.interval_conflicts) give VC / SW / NM.

Transport is simulated lazily: each report keeps one arrival time per receiver (inf: lost), and
"the newest report agent i has heard from j by time t" is looked up when needed; a report's acks
(sim.holding.Report.acks) are read the same way at its send time. This is the same as delivering
every report as an event, at a fraction of the cost. What matters of the newest two reports of
each sender (cell, destination, stamp, arrival at each receiver) is also kept in arrays, so that
the per-decision questions over the whole fleet (who is in view, who could be on the claimed cell,
who must answer) are vector operations; older reports are looked up one by one (`_heard_where`).
"""
from __future__ import annotations

import heapq
from collections import Counter, deque
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .actions import DELTAS
from .holding import NOWHERE, Holder, Report, blocker, could_be_on_many, where
from .occupancy import interval_conflicts
from .settings import AsyncSettings

ACTIONS = {tuple(d): a for a, d in enumerate(DELTAS.tolist())}  # (drow, dcol) -> action
KEPT_REPORTS = 64  # per sender; a receiver that heard none of them counts as never having heard it
# Of these, the newest few are kept in arrays too (arrival at each receiver, cell, destination,
# stamp), so that what an agent has heard of the whole fleet is a vector lookup; a sender whose
# newest NEWEST_KEPT reports are all still on their way to it is looked up in its log. In a jam
# at 1000 agents a sender often has two or three reports in flight (it answers every claim near
# it): with 2 kept, 175 of the 1000 senders went to the log per lookup, with 4 20 (session 20;
# 4 x N x N arrival times are 32 MB at 1000 agents).
NEWEST_KEPT = 4


@dataclass(frozen=True)
class Heard:
    """A report as a receiver has it, with the decider's payload of the sender (None: none yet)."""

    report: Report
    payload: object
    arrive: np.ndarray  # (N,) arrival time at each agent, inf where lost


class Decider:
    """What the world asks of the agents' policy (models.async_agents.PicoAgents is the PICO one).

    reset(grid, starts, goals, rng); view_radius: the Chebyshev radius of the reports it is given;
    decide(agent, cell, goal, view) -> (action, precedence, payload), view: (id, Report, payload)
    of the agents heard in view (payload None: not decided yet), action 0..4 (a move into an
    obstacle or off the map is taken as a stay); settled(agent, action, view): what became of
    the decision (the move, or 0)."""

    view_radius = 5

    def reset(self, grid, starts, goals, rng) -> None:
        pass

    def decide(self, agent, cell, goal, view):
        raise NotImplementedError

    def settled(self, agent, action, view) -> None:
        pass


def view_of(cell, heard, radius: int) -> list:
    """What a decision at `cell` is given: the (id, Report, payload) of `heard` (the newest report
    of each other agent, in id order) whose cell is within Chebyshev `radius` of it."""
    return [(j, r, p) for j, r, p in heard if max(abs(r.cell[0] - cell[0]), abs(r.cell[1] - cell[1])) <= radius]


class RandomDecider(Decider):
    """Uniform random actions and precedences: the floor, and the harshest test of the rule."""

    def reset(self, grid, starts, goals, rng):
        self.rng = rng

    def decide(self, agent, cell, goal, view):
        return int(self.rng.integers(0, len(DELTAS))), float(self.rng.random()), None


class _Acks(Mapping):
    """The acks of a report of `agent` sent at `t`: sender -> `claims` of its newest report heard."""

    def __init__(self, world, agent, t):
        self.world, self.agent, self.t = world, agent, t

    def __getitem__(self, j):
        m = self.world.heard(self.agent, j, self.t)
        if m is None:
            raise KeyError(j)
        return m.report.claims

    def __iter__(self):
        return (j for j in range(self.world.n) if j != self.agent and self.world.heard(self.agent, j, self.t))

    def __len__(self):
        return sum(1 for _ in self)


class _Newest(Mapping):
    """What agent `agent` has heard by `t`: sender -> its newest Report."""

    def __init__(self, world, agent, t):
        self.world, self.agent, self.t = world, agent, t

    def __getitem__(self, j):
        m = self.world.heard(self.agent, j, self.t) if j != self.agent else None
        if m is None:
            raise KeyError(j)
        return m.report

    def __iter__(self):
        return iter(range(self.world.n))

    def __len__(self):
        return self.world.n


class AsyncWorld:
    """One episode: instance (grid, starts, goals), a Decider, AsyncSettings, a time limit of
    max_steps move durations, and the episode's Generator."""

    def __init__(self, inst, decider: Decider, cfg: AsyncSettings, max_steps: int, rng: np.random.Generator,
                 board=None):
        self.grid = np.asarray(inst.grid, dtype=bool)
        self.board = board
        if board is not None:
            inst = type(inst)(inst.grid, inst.starts, board.goals.copy(), name=inst.name)
        self.goals = [tuple(int(v) for v in g) for g in inst.goals]
        self.holders = [Holder(i, s) for i, s in enumerate(inst.starts.tolist())]
        self.n = len(self.goals)
        self.cfg, self.decider = cfg, decider
        self.t_max = max_steps * cfg.move_s
        self.max_steps = max_steps
        self.rng_move, self.rng_stall, self.rng_net, rng_decide = rng.spawn(4)
        self.logs = [deque(maxlen=KEPT_REPORTS) for _ in range(self.n)]
        # the newest NEWEST_KEPT reports of each sender: arrival [receiver, sender], and (row, col,
        # dest row, dest col, stamp) per sender (index 0 the newest)
        self.arrival = np.full((NEWEST_KEPT, self.n, self.n), np.inf)
        self.rows = np.full((NEWEST_KEPT, self.n, 5), float(NOWHERE))
        self.payload = [None] * self.n
        self.view = [[] for _ in range(self.n)]  # each agent's view at its last decision
        self.claiming: dict[int, tuple] = {}  # agent -> (the agent it waits to hear from, why)
        # who waits on whom (the reverse of claiming), and each claiming agent's place in
        # claiming's order, so that a sender wakes its waiters in that order without a scan
        self.waiters: list[set] = [set() for _ in range(self.n)]
        self.claim_order: dict[int, int] = {}
        self.claims_begun = 0
        self.occupancy = [[[int(s[1]), int(s[0]), 0.0, None]] for s in inst.starts.tolist()]
        self.on_goal_since = [0.0 if tuple(s) == g else None for s, g in zip(inst.starts.tolist(), self.goals)]
        self.counts: Counter = Counter()
        self.events: list = []
        self._order = 0
        self.now = 0.0
        if board is not None:
            self.next_errands(None)  # errands handed out on an agent's start cell are done at once
        decider.reset(self.grid, np.asarray(inst.starts), np.array(self.goals, dtype=np.int64), rng_decide)

    # --- events -----------------------------------------------------------------------------

    def push(self, t: float, kind: str, agent: int, arg=None) -> None:
        self._order += 1
        heapq.heappush(self.events, (t, self._order, kind, agent, arg))

    def run(self) -> dict:
        for i in range(self.n):
            self.send(i)
            self.push(self.cfg.beat_s, "beat", i)
            self.push(self.cfg.beat_s, "decide", i)  # after the first reports have gone round
        done = self.success()
        while self.events and not done:
            t, _, kind, i, arg = heapq.heappop(self.events)
            if t > self.t_max:
                break
            self.now = t
            if kind == "beat":
                self.send(i)
                self.push(t + self.cfg.beat_s, "beat", i)
            elif kind == "decide":
                self.decide(i)
            elif kind == "answer":
                self.send(i)
            elif kind == "wake":
                if self.claiming.get(i) is not None and self.holders[i].claims == arg:
                    self.try_hold(i)
            elif kind == "give_up":
                if i in self.claiming and self.holders[i].claims == arg:
                    self.give_up(i)
            elif kind == "arrive":
                done = self.arrive(i)
        return self.record(done)

    def duration(self) -> float:
        j = self.cfg.jitter
        return self.cfg.move_s * (1 + (self.rng_move.uniform(-j, j) if j else 0.0))

    def decide(self, i: int) -> None:
        h = self.holders[i]
        known, w = self._heard_where(i, self.now)
        near = known & (np.maximum(np.abs(w[:, 0] - h.cell[0]), np.abs(w[:, 1] - h.cell[1])) <= self.decider.view_radius)
        view = [(j, m.report, m.payload) for j in np.flatnonzero(near).tolist() if (m := self.heard(i, j, self.now))]
        action, precedence, self.payload[i] = self.decider.decide(i, h.cell, self.goals[i], view)
        self.view[i] = view
        self.counts["decisions"] += 1
        action = int(action)
        tr, tc = h.cell[0] + int(DELTAS[action][0]), h.cell[1] + int(DELTAS[action][1])
        hh, ww = self.grid.shape
        if action == 0 or not (0 <= tr < hh and 0 <= tc < ww) or self.grid[tr, tc]:
            self.decider.settled(i, 0, view)
            self.stood(i)
            self.send(i)
            self.push(self.now + self.duration(), "decide", i)
            return
        h.claim((tr, tc), precedence)
        self.counts["claims"] += 1
        self.send(i)
        sent = self.logs[i][-1]
        must = known & np.isfinite(sent.arrive) & could_be_on_many(w, (tr, tc), self.now, self.cfg.min_move_s)
        for j in np.flatnonzero(must).tolist():  # those that may have to answer it: once they hear it
            self.push(float(sent.arrive[j]), "answer", j)
        self.push(self.now + self.cfg.patience_s, "give_up", i, h.claims)
        self.try_hold(i)

    def try_hold(self, i: int) -> None:
        h = self.holders[i]
        known, w = self._heard_where(i, self.now)
        # only the agents never heard and those that could be on the cell can keep i from it
        maybe = np.flatnonzero(~known | could_be_on_many(w, h.claim_cell, self.now, self.cfg.min_move_s)).tolist()
        b = blocker(h.mine(self.now), _Newest(self, i, self.now), maybe, self.now, self.cfg.min_move_s)
        if b is not None:
            self.wait_on(i, b)  # woken when that agent's next report (that may matter) reaches us
            self.counts[f"wait_{b[1].replace(' ', '_')}"] += 1
            for m in reversed(self.logs[b[0]]):  # and by those on their way already
                if m.arrive[i] <= self.now:
                    break
                if np.isfinite(m.arrive[i]):
                    self.push(float(m.arrive[i]), "wake", i, h.claims)
            return
        self.stop_waiting(i)
        src = h.cell
        dest = h.grant()
        action = ACTIONS[(dest[0] - src[0], dest[1] - src[1])]
        self.counts["moves"] += 1
        self.occupancy[i].append([dest[1], dest[0], self.now, None])
        if src == self.goals[i]:
            self.on_goal_since[i] = None
        d = self.duration()
        if self.rng_stall.random() < self.cfg.stall_prob:
            d += int(self.rng_stall.integers(1, self.cfg.stall_max + 1)) * self.cfg.move_s
            self.counts["stalls"] += 1
        self.push(self.now + d, "arrive", i)
        self.send(i)
        self.decider.settled(i, action, self.view[i])

    def give_up(self, i: int) -> None:
        self.stop_waiting(i)
        self.holders[i].withdraw()
        self.counts["withdrawn"] += 1
        self.send(i)
        self.decider.settled(i, 0, self.view[i])
        self.stood(i)
        self.decide(i)  # it has stayed patience_s

    def arrive(self, i: int) -> bool:
        h = self.holders[i]
        self.occupancy[i][-2][3] = self.now  # the cell it left
        h.arrive()
        if h.cell == self.goals[i]:
            self.on_goal_since[i] = self.now
        if self.board is not None:
            self.next_errands(i)
        self.send(i)
        if self.success():
            return True
        self.decide(i)
        return False

    def stood(self, i: int) -> None:
        """Lifelong: agent i stayed for its last decision; the board's handovers and trades may
        act for it (sim.lifelong.TaskBoard.stood)."""
        b = self.board
        if b is None or not (b.tasks.swap_tasks or b.tasks.redispatch):
            return
        self._new_goals(b.stood(i, *self._floor(), self.now / self.cfg.move_s))

    def _new_goals(self, agents) -> None:
        """The board changed these agents' goals: each heads for its new one."""
        for a in np.asarray(agents).tolist():
            self.goals[a] = g = (int(self.board.goals[a, 0]), int(self.board.goals[a, 1]))
            self.on_goal_since[a] = self.now if self.holders[a].idle and self.holders[a].cell == g else None

    def next_errands(self, i: int | None) -> None:
        """Lifelong: agent i has arrived (None: the start); the errands done where agents rest, the
        board hands out what it can, and every agent whose goal changed heads for its new one."""
        self._new_goals(self.board.arrived(i, *self._floor(), self.now / self.cfg.move_s))

    def _floor(self) -> tuple[np.ndarray, np.ndarray]:
        """What the board is told of the AGVs: where each stands (or is leaving), and which rest."""
        return (np.array([h.cell for h in self.holders], dtype=np.int64),
                np.array([h.idle for h in self.holders]))

    def success(self) -> bool:
        if self.board is not None:
            return False  # lifelong: the run lasts its time
        return all(h.idle and h.cell == g for h, g in zip(self.holders, self.goals))

    # --- transport --------------------------------------------------------------------------

    def send(self, i: int) -> None:
        report = self.holders[i].report(self.now, _Acks(self, i, self.now))
        cfg = self.cfg
        arrive = self.now + cfg.latency_s * (1.0 - self.rng_net.random(self.n))  # (0, latency_s]
        lost = self.rng_net.random(self.n) < cfg.loss
        lost[i] = False
        arrive[lost] = np.inf
        arrive[i] = self.now
        self.counts["lost"] += int(lost.sum())
        log = self.logs[i]
        before = log[-1].report if log else None
        moved = before is None or (report.cell, report.dest, report.claim, report.claims) != \
            (before.cell, before.dest, before.claim, before.claims)
        log.append(Heard(report, self.payload[i], arrive))
        self.arrival[1:, :, i] = self.arrival[:-1, :, i]
        self.arrival[0, :, i] = arrive
        self.rows[1:, i] = self.rows[:-1, i]
        self.rows[0, i] = where(report)
        for k in sorted(self.waiters[i], key=self.claim_order.__getitem__):
            # "taken" and "outranked" last until the blocker's AGV or claim changes; the others
            # (never heard, no answer) may end with any report
            if np.isfinite(arrive[k]) and (moved or self.claiming[k][1] in ("never heard", "no answer")):
                self.push(float(arrive[k]), "wake", k, self.holders[k].claims)

    def wait_on(self, i: int, b: tuple) -> None:
        """Agent i's claim waits to hear from b[0] (for the reason b[1])."""
        old = self.claiming.get(i)
        if old is None:
            self.claims_begun += 1
            self.claim_order[i] = self.claims_begun
        else:
            self.waiters[old[0]].discard(i)
        self.claiming[i] = b
        self.waiters[b[0]].add(i)

    def stop_waiting(self, i: int) -> None:
        old = self.claiming.pop(i, None)
        if old is not None:
            self.waiters[old[0]].discard(i)

    def _heard_where(self, i: int, t: float) -> tuple[np.ndarray, np.ndarray]:
        """What agent i has heard of each agent by t, as arrays: known (n,) (False for i itself and
        for those it never heard, as `heard` says), and the (row, col, dest row, dest col, stamp)
        of the newest report of each that reached it (n, 5)."""
        arrived = self.arrival[:, i] <= t  # (NEWEST_KEPT, n)
        slot = arrived.argmax(0)  # the newest of them that has reached i
        w = self.rows[slot, np.arange(self.n)]
        known = arrived.any(0)
        known[i] = False
        for j in np.flatnonzero(~known).tolist():  # an older report, or none
            if j == i or len(self.logs[j]) <= NEWEST_KEPT:
                continue  # (the arrays hold all it has sent: none has reached i)
            m = self.heard(i, j, t)
            if m is not None:
                known[j], w[j] = True, where(m.report)
        return known, w

    def heard(self, i: int, j: int, t: float) -> Heard | None:
        """The newest report of j that has reached i by t (None: none of those kept)."""
        for m in reversed(self.logs[j]):
            if m.arrive[i] <= t:
                return m
        return None

    # --- the record ---------------------------------------------------------------------------

    def record(self, success: bool) -> dict:
        t_end = self.now if success else self.t_max
        if self.board is not None:
            return self.lifelong_record()
        occ = [[[x, y, t0, t_end if t1 is None else t1] for x, y, t0, t1 in held] for held in self.occupancy]
        ms = self.cfg.move_s
        soc = sum(t_end if s is None else s for s in self.on_goal_since) / ms
        rec = {"CA": 0, "CO": 0, "OOB": 0, "SR": 100.0 if success else 0.0,
               "MS": round(t_end / ms, 3) if success else float(self.max_steps), "CR": 0.0,
               "TM": self.counts["claims"], "moves": self.counts["moves"], "SOC": round(soc, 3),
               "makespan_s": round(t_end, 3), **interval_conflicts(occ),
               "counts": dict(sorted(self.counts.items())), "occupancy": occ}
        return rec


    def lifelong_record(self) -> dict:
        """A lifelong run's record: the board's task metrics at the time limit (longest_wait: the
        most move durations an agent with a task went without arriving anywhere, the open waits at
        the end included), the physical conflicts and the counts; `occupancy` as one-shot runs."""
        t_end = self.t_max
        occ = [[[x, y, t0, t_end if t1 is None else t1] for x, y, t0, t1 in held] for held in self.occupancy]
        return {**self.board.record(self.max_steps, by_arrivals=True), "CA": 0, "CO": 0, "OOB": 0, "CR": 0.0, "TM": self.counts["claims"],
                "moves": self.counts["moves"], **interval_conflicts(occ),
                "counts": dict(sorted(self.counts.items())), "occupancy": occ}


def run_episode(inst, decider: Decider, cfg: AsyncSettings, max_steps: int, rng: np.random.Generator,
                board=None) -> dict:
    """One episode of asynchronous execution -> its record (module docstring); board: a
    sim.lifelong.TaskBoard reset at the starts, for a lifelong run of max_steps move durations."""
    return AsyncWorld(inst, decider, cfg, max_steps, rng, board).run()
