"""The metrics of a fleet that moves on its own clocks, from what its bridges report (no rclpy; the
node is pico_ros.monitor_node, `pico run --async`).

Each AGV holds the cells of its newest execution state (pico_msgs_py.bridge.ExecState.held: its
cell, and the destination while it drives, stalls or is in fault there). `FleetWatch.on_exec`
turns the states into occupancy intervals (sim.occupancy's format: per agent [x, y, t_from,
t_to], MovingAI x = column, y = row, seconds since the episode began at `t0` on the bridges'
clocks): a cell's interval opens at the stamp of the first state that holds it and closes at the
stamp of the first state that no longer does. The episode succeeds once every AGV is idle on its
goal at one time (the stamp of the state that made it so). The record has the fields of `pico eval
--async`'s (sim.async_exec): SR, MS (in move durations), makespan_s, moves, TM (claims, from the
agents' reports), SOC, VC / SW / NM (sim.occupancy.interval_conflicts) and `occupancy`.

Lifelong (a sim.lifelong.TaskBoard given, `pico run --async --lifelong`): the goals are the board's.
Each time an AGV reports itself idle at a cell it was not idle at before (it has arrived), the
board takes that arrival (TaskBoard.arrived, as in `pico eval --async --lifelong`); the goals it
changed wait in `new_goals` for the monitor to publish. With the board's trades or handovers
(sim.lifelong.TaskRules), `check_stood(t)` (called by the monitor as time passes) hands an AGV
that has rested a whole move duration at a cell off its errand, since it arrived there or since
the last check, to TaskBoard.stood: the bridges do not show an agent's decision to stay, so a move
duration of rest stands for it (the asynchronous world of `pico eval` has one decision per move
duration of rest). There is no success; the record holds the board's task metrics (times in whole
move durations) with the physical conflicts.
"""
from __future__ import annotations

import numpy as np

from pico_msgs_py.bridge import IDLE, ExecState
from sim.occupancy import interval_conflicts


class FleetWatch:
    """goals: (row, col) per agent; t0: the episode's start on the bridges' clock (s); move_s: the
    nominal move duration (MS = makespan_s / move_s)."""

    def __init__(self, goals, t0: float, move_s: float = 1.0, board=None, starts=None):
        self.board, self.new_goals = board, {}
        if board is not None:
            self.pos = np.array(starts, dtype=np.int64).reshape(-1, 2)  # where each AGV is (or is leaving)
            self.rest_since = [0.0] * len(self.pos)  # since when each has rested where it is (or was checked)
            goals = board.goals
        self.goals = [(int(r), int(c)) for r, c in goals]
        self.n, self.t0, self.move_s = len(self.goals), float(t0), float(move_s)
        self.goal_number = [-1] * self.n  # of the last goal sent to each agent (numbered)
        self.last: list[ExecState | None] = [None] * self.n
        self.occupancy: list[list[list]] = [[] for _ in range(self.n)]
        self.open: list[dict] = [{} for _ in range(self.n)]  # cell -> its interval in occupancy
        self.on_goal_since: list[float | None] = [None] * self.n
        self.moves = [0] * self.n
        self.claims = [0] * self.n
        self.t_done: float | None = None
        self.t_last = 0.0

    def time(self, stamp_s: float) -> float:
        return max(0.0, stamp_s - self.t0)

    def on_exec(self, st: ExecState) -> bool:
        """The newest state of AGV st.agent (older stamps are ignored); True once the episode has
        succeeded."""
        i = st.agent
        old = self.last[i]
        if old is not None and st.stamp_s < old.stamp_s:
            return self.t_done is not None
        self.last[i] = st
        t = self.time(st.stamp_s)
        self.t_last = max(self.t_last, t)
        held = st.held
        for cell in [c for c in self.open[i] if c not in held]:
            self.open[i].pop(cell)[3] = t  # it has left the cell
        for cell in held:
            if cell not in self.open[i]:
                if self.occupancy[i]:
                    self.moves[i] += 1  # it enters another cell
                iv = [cell[1], cell[0], t if self.occupancy[i] else 0.0, None]
                self.occupancy[i].append(iv)
                self.open[i][cell] = iv
        if self.board is not None and st.state == IDLE and (old is None or old.state != IDLE or old.cell != st.cell):
            self._arrived(i, st.cell, t)
        at_goal = st.state == IDLE and st.cell == self.goals[i]
        if at_goal and self.on_goal_since[i] is None:
            self.on_goal_since[i] = t
        elif not at_goal:
            self.on_goal_since[i] = None
        if self.t_done is None and self.board is None and all(s is not None and s.state == IDLE and s.cell == g
                                       for s, g in zip(self.last, self.goals)):
            self.t_done = t
        return self.t_done is not None

    def _arrived(self, i: int | None, cell, t: float) -> None:
        """Lifelong: AGV i is idle at `cell` at t s (None: the start, every AGV resting where it was
        last heard or at its start); the goals the board changes go to new_goals."""
        if i is not None:
            self.pos[i] = cell
            self.rest_since[i] = t
        self._changed(self.board.arrived(i, self.pos, self._resting(), t / self.move_s))

    def _resting(self) -> np.ndarray:
        """Which AGVs rest (idle, or not heard yet: where they started)."""
        return np.array([s is None or s.state == IDLE for s in self.last])

    def _changed(self, agents) -> None:
        """The board changed these agents' goals: they go to new_goals."""
        for a in np.asarray(agents).tolist():
            self.goals[a] = self.new_goals[a] = (int(self.board.goals[a, 0]), int(self.board.goals[a, 1]))

    def check_stood(self, t: float) -> None:
        """Lifelong with trades or handovers: each AGV idle at a cell for a whole move duration
        since it arrived (or since it was last checked) by t s has stood: the board's rules may act
        for it (TaskBoard.stood); the goals changed go to new_goals."""
        b = self.board
        if b is None or not (b.tasks.swap_tasks or b.tasks.redispatch):
            return
        for i, st in enumerate(self.last):
            if st is None or st.state != IDLE or t - self.rest_since[i] < self.move_s:
                continue
            self.rest_since[i] = t
            self._changed(b.stood(i, self.pos, self._resting(), t / self.move_s))

    def start(self) -> None:
        """Lifelong: the episode begins; errands handed out on an AGV's own cell are done at once."""
        if self.board is not None:
            self._arrived(None, None, 0.0)

    def take_new_goals(self) -> dict:
        """The goals changed since the last call ({agent: (row, col)}), to publish."""
        new, self.new_goals = self.new_goals, {}
        return new

    def numbered(self, goals: dict) -> list[tuple[int, tuple[int, int], int]]:
        """(agent, goal, number) for each of `goals` ({agent: (row, col)}), in agent order: each
        agent's goals are numbered 0 for its first, then 1, 2, ... (what an agent keeps the highest
        of: pico_ros.async_protocol.AsyncAgent.on_goal)."""
        out = []
        for a, g in sorted(goals.items()):
            self.goal_number[a] += 1
            out.append((a, g, self.goal_number[a]))
        return out

    def on_claims(self, agent: int, claims: int) -> None:
        """The claim count of an agent's newest report (TM)."""
        self.claims[agent] = max(self.claims[agent], int(claims))

    def heard_all(self) -> bool:
        return all(s is not None for s in self.last)

    def record(self, t_end: float | None = None, max_steps: int = 256, complete: bool | None = None) -> dict:
        """The episode's record; t_end: where an unfinished episode was cut (default: the last
        state); complete: it ran to success or to its time limit (default: it succeeded)."""
        done = self.t_done is not None
        end = self.t_done if done else (self.t_last if t_end is None else t_end)
        occ = [[[x, y, round(a, 6), round(end if b is None else min(b, end), 6)] for x, y, a, b in held
                if a <= end] for held in self.occupancy]
        if self.board is not None:
            return {**self.board.record(int(end / self.move_s), by_arrivals=True), "CA": 0, "CO": 0, "OOB": 0, "CR": 0.0,
                    "TM": sum(self.claims), "moves": sum(self.moves), **interval_conflicts(occ),
                    "complete": bool(complete), "occupancy": occ}
        soc = sum(end if s is None else s for s in self.on_goal_since) / self.move_s
        return {"CA": 0, "CO": 0, "OOB": 0, "SR": 100.0 if done else 0.0,
                "MS": round(end / self.move_s, 3) if done else float(max_steps), "CR": 0.0,
                "TM": sum(self.claims), "moves": sum(self.moves), "SOC": round(soc, 3),
                "makespan_s": round(end, 3), **interval_conflicts(occ), "complete": done if complete is None else bool(complete), "occupancy": occ}
