"""Cell holding without a global tick: an AGV enters a cell only when its agent holds it.

Each agent decides only when its AGV is idle at a cell. To move, it claims the neighbouring cell
and tells everyone its `Report` (on every change and every heartbeat; any report may be late or
lost). It holds the cell, and commands the move, once every agent that could be on that cell
(by what it has heard) has answered this claim with a report that

  * acknowledges it (the answering agent had heard the claim before it sent that report), and
  * shows that agent neither on the cell nor driving into or out of it (so the previous occupant's
    bridge has reported leaving it: an AGV is "on" both cells of a move until it arrives), and
  * shows no claim of that cell that outranks this one (rank: sim.coordinate.rank_key, the learned
    priority, then the lower id; the claim rule of the lock-step coordination).

"Could be on the cell": an agent last heard at cell a (driving to b) at time s (its own clock)
can have started at most 1 + floor((now - s) / min_move_s) moves since, so it could be on any cell
within that many steps of a or b (Manhattan distance, a superset of the free cells it could
reach). An agent never heard could be anywhere. So a missing or late message is never
permission: the longer a neighbour is silent, the more cells it blocks, until it speaks again.

Why no two AGVs hold one cell: if i holds x, every agent j that could be near x acknowledged i's
claim. j's later reports show i's claim (it keeps the newest by sequence number), so j cannot hold
x while i's claim is pending unless it outranks i; and then i, whose newest report of j shows that
claim, does not hold x. Once i holds x its reports show it driving to or standing on x until it has
left, and j needs i's acknowledgement of its own claim, a report showing x taken. Moves into
neighbouring cells only, so no two AGVs swap either (the cell each wants is the other's).

Pure: no clock, no transport (sim.async_exec is the event-driven world that runs it; a ROS agent
is another).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Mapping

import numpy as np

from .coordinate import rank_key

Cell = tuple[int, int]


@dataclass(frozen=True)
class Report:
    """What an agent tells the others about its AGV and its claim."""

    agent: int
    seq: int  # per sender, increasing: a receiver keeps the newest
    stamp: float  # the sender's clock when it sent this (s)
    cell: Cell  # where the AGV stands, or the cell it is leaving while it drives
    dest: Cell | None = None  # the cell it drives to (its move was granted; a stall included)
    claim: Cell | None = None  # the cell it asks for, while idle
    precedence: float = 0.0  # of its claim (the learned priority)
    claims: int = 0  # how many claims it has made; its current one is number `claims`
    acks: Mapping[int, int] = field(default_factory=dict)  # agent -> `claims` of the newest report
    #                                                         heard from it before this was sent


def reach(stamp: float, now: float, min_move_s: float) -> int:
    """How many moves an agent heard at `stamp` can have started by `now`."""
    return 1 + int(max(now - stamp, 0.0) // min_move_s)


def could_be_on(report: Report | None, cell: Cell, now: float, min_move_s: float) -> bool:
    """Whether the agent of `report` (its newest heard; None: never heard) could be on `cell` now."""
    if report is None:
        return True
    r = reach(report.stamp, now, min_move_s)
    a, b = report.cell, report.dest
    return abs(a[0] - cell[0]) + abs(a[1] - cell[1]) <= r or \
        (b is not None and abs(b[0] - cell[0]) + abs(b[1] - cell[1]) <= r)


NOWHERE = -(10 ** 6)  # the destination of a report without one, in the rows of `where`


def where(report: Report) -> tuple:
    """A report as a row for could_be_on_many: (row, col, dest row, dest col, stamp)."""
    d = report.dest if report.dest is not None else (NOWHERE, NOWHERE)
    return report.cell[0], report.cell[1], d[0], d[1], report.stamp


def could_be_on_many(rows: np.ndarray, cell: Cell, now: float, min_move_s: float) -> np.ndarray:
    """could_be_on for many reports at once: rows (n, 5) of `where`, -> (n,) bool."""
    r = 1 + np.floor_divide(np.maximum(now - rows[:, 4], 0.0), min_move_s)
    return (np.abs(rows[:, 0] - cell[0]) + np.abs(rows[:, 1] - cell[1]) <= r) | \
        (np.abs(rows[:, 2] - cell[0]) + np.abs(rows[:, 3] - cell[1]) <= r)


def blocker(me: Report, heard: Mapping[int, Report | None], agents: Iterable[int], now: float,
            min_move_s: float) -> tuple[int, str] | None:
    """Who keeps agent `me.agent` from holding its claim `me.claim` now, and why: (agent, reason);
    None when it holds it. heard: the newest report heard from each agent (missing: never heard);
    agents: every agent of the fleet."""
    if me.claim is None:
        raise ValueError(f"agent {me.agent}: nothing claimed")
    x, mine = me.claim, rank_key(me.agent, me.precedence)
    for j in agents:
        if j == me.agent:
            continue
        r = heard.get(j)
        if r is None:
            return j, "never heard"
        if not could_be_on(r, x, now, min_move_s):
            continue
        if r.acks.get(me.agent, -1) < me.claims:
            return j, "no answer"
        if x == r.cell or x == r.dest:
            return j, "taken"
        if r.claim == x and rank_key(j, r.precedence) > mine:
            return j, "outranked"
    return None


def holds(me: Report, heard: Mapping[int, Report | None], agents: Iterable[int], now: float,
          min_move_s: float) -> bool:
    return blocker(me, heard, agents, now, min_move_s) is None


class Holder:
    """One agent's side of the protocol: idle at `cell` -> claim(target) -> grant() (it holds
    it: the AGV drives, dest = target) or withdraw() -> arrive() (idle at dest), or cancel() (the
    move never started: idle at cell)."""

    def __init__(self, agent: int, cell: Cell):
        self.agent, self.cell = int(agent), (int(cell[0]), int(cell[1]))
        self.dest: Cell | None = None
        self.claim_cell: Cell | None = None
        self.precedence = 0.0
        self.claims = 0
        self.seq = -1

    @property
    def idle(self) -> bool:
        return self.dest is None

    def claim(self, target: Cell, precedence: float) -> None:
        if not self.idle:
            raise ValueError(f"agent {self.agent} claims while driving")
        if abs(target[0] - self.cell[0]) + abs(target[1] - self.cell[1]) != 1:
            raise ValueError(f"agent {self.agent} at {self.cell} claims {target}, not a neighbour")
        self.claim_cell, self.precedence = (int(target[0]), int(target[1])), float(precedence)
        self.claims += 1

    def withdraw(self) -> None:
        self.claim_cell = None

    def grant(self) -> Cell:
        """The claim is held: the AGV drives there."""
        if self.claim_cell is None:
            raise ValueError(f"agent {self.agent}: nothing claimed")
        self.dest, self.claim_cell = self.claim_cell, None
        return self.dest

    def cancel(self) -> None:
        """The granted move did not start (the bridge refused it): the AGV stands on its cell."""
        if self.dest is None:
            raise ValueError(f"agent {self.agent} cancels without a move")
        self.dest = None

    def arrive(self) -> None:
        """The bridge reports the AGV at its destination: the cell it left is free."""
        if self.dest is None:
            raise ValueError(f"agent {self.agent} arrives without a move")
        self.cell, self.dest = self.dest, None

    def report(self, now: float, acks: Mapping[int, int]) -> Report:
        """The next report to send (seq + 1); acks: the `claims` count of the newest report heard
        from each agent."""
        self.seq += 1
        return Report(self.agent, self.seq, float(now), self.cell, self.dest, self.claim_cell,
                      self.precedence, self.claims, acks)

    def mine(self, now: float) -> Report:
        """This agent's claim as `blocker` takes it (no new seq)."""
        return Report(self.agent, self.seq, float(now), self.cell, self.dest, self.claim_cell,
                      self.precedence, self.claims, {})
