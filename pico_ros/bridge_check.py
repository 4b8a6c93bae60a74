"""The conformance check of a running bridge against the contract (pico_msgs_py.bridge), no rclpy.

`pico bridge-check --id N` (pico_ros.commands.bridge_check) feeds a Checker what it hears from
bridge N (exec states, poses; the map) and sends the commands the Checker asks for: after a quiet
spell (the heartbeats), a stay, a command with a tick behind the AGV's (stale: refused), a move to
a free neighbour and back (with one command sent during the first move that reached it: busy,
refused), and one command to a cell two steps away (non-adjacent: refused). At
the end every clause of CLAUSES passes or fails with its reason. Times: `now` is the checker's
wall clock (acknowledgement and move timeouts); rates and the pose checks use the bridge's own
stamps (so a bridge on sim time is judged in its own seconds).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pico_msgs_py.agent import Command
from pico_msgs_py.bridge import (ACK_TIMEOUT_S, CENTRE_TOL, HEARTBEAT_S, IDLE, MOVING, STALLED, AgvPose,
                                 ExecState, segment_offset)
from pico_msgs_py.grid import GridFrame

CLAUSES = {
    "discovery": "the map, an exec state and a pose arrive",
    "exec.schema": "every exec state is a valid pico.exec/1 of this agent (sealed, with a fleet key)",
    "pose.frame": "every pose is a valid pico.agv_pose/1: frame map, z = 0, a rotation about z, on the map",
    "pose.idle_centre": f"idle, the pose is on its cell's centre (within {CENTRE_TOL} cells)",
    "pose.on_segment": f"moving or stalled, the pose is between the two cells' centres (within {CENTRE_TOL})",
    "stamps": "exec and pose stamps never go back",
    "rate.exec": f"an exec state at least every {HEARTBEAT_S} s (bridge clock)",
    "rate.pose": f"a pose at least every {HEARTBEAT_S} s (bridge clock)",
    "cmd.stay": f"a stay: idle on the same cell with tick + 1, within {ACK_TIMEOUT_S} s",
    "cmd.ack": f"a move is answered (moving or stalled, its tick, from its cell to the target) within {ACK_TIMEOUT_S} s",
    "cmd.transitions": "idle -> moving (-> stalled -> moving) -> idle on the target with tick + 1, within the timeout",
    "cmd.refusal": f"a non-adjacent cell is refused within {ACK_TIMEOUT_S} s (refused + 1, why non_adjacent), "
                   "the AGV staying idle on its cell",
    "cmd.stale": f"a command with a tick behind the AGV's is refused within {ACK_TIMEOUT_S} s (why stale), "
                 "the AGV staying idle on its cell",
    "cmd.busy": f"a command while moving is refused within {ACK_TIMEOUT_S} s (refused + 1, why busy), "
                "the move going on to its target",
}
STEP_CLAUSE = {"stay": "cmd.stay", "move": "cmd.ack", "refuse": "cmd.refusal", "stale": "cmd.stale"}
REFUSED_WHY = {"refuse": "non_adjacent", "stale": "stale"}
RATE_SLACK = 1.1       # a gap up to 10 % over HEARTBEAT_S passes (timer jitter)
QUIET_S = 2.5          # listen this long before the first command (heartbeats while idle)
SETTLE_S = 0.5         # after the refusal: watch this long that the AGV does not move


@dataclass
class Step:
    name: str          # stay, move, refuse (non-adjacent), stale (a tick behind)
    target: tuple[int, int]
    cmd: Command | None = None
    sent: float = 0.0
    acked: float | None = None
    start: ExecState | None = None   # the idle state it was sent from
    probe_sent: float | None = None  # a move: when the command sent during it went out (cmd.busy)


@dataclass
class Checker:
    agent: int
    timeout_s: float = 10.0
    grid: np.ndarray | None = None
    frame: GridFrame | None = None
    execs: list = field(default_factory=list)       # (now, ExecState)
    poses: list = field(default_factory=list)       # (now, AgvPose)
    exec_errors: list = field(default_factory=list)
    pose_errors: list = field(default_factory=list)
    fails: dict = field(default_factory=dict)       # clause -> reason, found while running
    t0: float | None = None
    quiet_from: float | None = None
    steps: list = field(default_factory=list)
    step: Step | None = None
    ran: set = field(default_factory=set)           # the steps sent (stay, move, refuse)
    done_steps: list = field(default_factory=list)
    done: bool = False

    # --- what it hears ---------------------------------------------------------------------------

    def on_map(self, grid: np.ndarray, frame: GridFrame) -> None:
        if self.grid is None:
            self.grid, self.frame = np.asarray(grid, bool), frame

    def on_exec(self, now: float, st: ExecState | None, error: str = "") -> None:
        if st is None:
            self.exec_errors.append(error)
            return
        self.execs.append((now, st))
        s = self.step
        if s is None or s.cmd is None or s.acked is not None:
            return
        if s.name in REFUSED_WHY and st.refused > s.start.refused:
            s.acked = now
        elif s.name == "stay" and st.state == IDLE and st.tick > s.cmd.tick:
            s.acked = now
        elif s.name == "move" and st.tick == s.cmd.tick and st.state in (MOVING, STALLED):
            s.acked = now

    def on_pose(self, now: float, pose: AgvPose | None, error: str = "") -> None:
        if pose is None:
            self.pose_errors.append(error)
        else:
            self.poses.append((now, pose))

    # --- what it sends ---------------------------------------------------------------------------

    def _fail(self, clause: str, reason: str) -> None:
        self.fails.setdefault(clause, reason)

    def _idle(self) -> ExecState | None:
        return self.execs[-1][1] if self.execs and self.execs[-1][1].state == IDLE else None

    def _plan(self, st: ExecState) -> list[Step]:
        h, w = self.grid.shape
        a = st.cell
        free = [(a[0] + dr, a[1] + dc) for dr, dc in ((0, 1), (1, 0), (0, -1), (-1, 0))]
        free = [c for c in free if 0 <= c[0] < h and 0 <= c[1] < w and not self.grid[c]]
        far = [(a[0] + dr, a[1] + dc) for dr, dc in ((0, 2), (2, 0), (0, -2), (-2, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))]
        far = sorted((c for c in far if 0 <= c[0] < h and 0 <= c[1] < w), key=lambda c: bool(self.grid[c]))
        plan = [Step("stay", a), Step("stale", a)]  # (a stay with the tick the first stay used)
        if free:
            plan += [Step("move", free[0]), Step("move", a)]
        else:
            self._fail("cmd.transitions", f"no free neighbour of {a} to drive to")
        if far:
            plan.append(Step("refuse", far[0]))
        else:
            self._fail("cmd.refusal", f"no cell two steps from {a} on the map")
        return plan

    def poll(self, now: float) -> Command | None:
        """The command to send now, if any; sets `done` when the script is over."""
        if self.done:
            return None
        if self.t0 is None:
            self.t0 = now
        if self.quiet_from is None:
            if self.grid is not None and self._idle() is not None and (self.poses or self.pose_errors):
                self.quiet_from = now
            elif now - self.t0 > self.timeout_s:
                self._fail("discovery", "no map, exec state or pose within the timeout (or never idle)")
                self.done = True
            return None
        if now - self.quiet_from < QUIET_S:
            return None
        s = self.step
        if s is not None and self._probe_due(s):
            s.probe_sent = now
            self.ran.add("busy")
            return Command(self.agent, s.cmd.tick, *s.start.cell)  # back where it came from: busy
        if s is not None:
            if not self._finished(s, now):
                return None
            self.step = None
            self.done_steps.append(s)
        if not self.steps and s is None:
            idle = self._idle()
            if idle is None:
                return None
            self.steps = self._plan(idle)
        if not self.steps:
            self.done = True
            return None
        idle = self._idle()
        if idle is None:
            if now - self.quiet_from > QUIET_S + self.timeout_s * (1 + len(self.steps)):
                self._fail("cmd.transitions", "the AGV is not idle to take the next command")
                self.done = True
            return None
        s = self.steps.pop(0)
        tick = max(0, idle.tick - 1) if s.name == "stale" else idle.tick  # (after the stay: tick >= 1)
        s.cmd, s.sent, s.start = Command(self.agent, tick, *s.target), now, idle
        self.step = s
        self.ran.add(s.name)
        return s.cmd

    def _finished(self, s: Step, now: float) -> bool:
        """Judge the step in flight; True once it is over (passed or failed)."""
        age = now - s.sent
        if s.acked is None:
            if age <= ACK_TIMEOUT_S:
                return False
            clause = STEP_CLAUSE[s.name]
            self._fail(clause, f"no answer to {s.name} to {s.target} (tick {s.cmd.tick}) within {ACK_TIMEOUT_S} s")
            if s.name == "move":
                self._fail("cmd.transitions", f"the move to {s.target} did not start")
            return True
        if s.acked - s.sent > ACK_TIMEOUT_S:  # (answered, but late)
            self._fail(STEP_CLAUSE[s.name],
                       f"{s.name} answered after {s.acked - s.sent:.2f} s")
        after = [st for t, st in self.execs if t >= s.sent]
        if s.name == "stay":
            bad = [st for st in after if st.state != IDLE or st.cell != s.start.cell]
            if bad:
                self._fail("cmd.stay", f"a stay left the cell: {bad[0].state} at {bad[0].cell}")
            return True
        if s.name in REFUSED_WHY:
            if age < SETTLE_S:
                return False
            clause, want = STEP_CLAUSE[s.name], REFUSED_WHY[s.name]
            bad = [st for st in after if st.state != IDLE or st.cell != s.start.cell]
            ref = [st for st in after if st.refused > s.start.refused]
            if bad:
                self._fail(clause, f"the AGV moved on a refused command: {bad[0].state} to {bad[0].dest}")
            elif ref and ref[0].why != want:
                self._fail(clause, f"refused with why={ref[0].why}, expected {want}")
            return True
        return self._judge_move(s, after, age) and self._judge_busy(s, now)

    def _probe_due(self, s: Step) -> bool:
        """Whether to send the command that must be refused as busy now: once, during the first
        move heard carrying out its command."""
        if s.name != "move" or "busy" in self.ran or not self.execs:
            return False
        st = self.execs[-1][1]
        return st.state in (MOVING, STALLED) and st.tick == s.cmd.tick and self.execs[-1][0] >= s.sent

    def _judge_busy(self, s: Step, now: float) -> bool:
        """The command sent during move `s`, if one was: refused with why busy in time. False while
        its answer may still come."""
        if s.probe_sent is None:
            return True
        ref = [(t, st) for t, st in self.execs if t >= s.probe_sent and st.refused > s.start.refused]
        if not ref and now - s.probe_sent <= ACK_TIMEOUT_S:
            return False
        if not ref:
            self._fail("cmd.busy", f"no refusal of a command sent while moving {s.start.cell} -> {s.target} "
                                   f"within {ACK_TIMEOUT_S} s")
        elif ref[0][1].why != "busy":
            self._fail("cmd.busy", f"refused with why={ref[0][1].why}, expected busy")
        elif ref[0][0] - s.probe_sent > ACK_TIMEOUT_S:
            self._fail("cmd.busy", f"refused after {ref[0][0] - s.probe_sent:.2f} s")
        return True

    def _judge_move(self, s: Step, after: list, age: float) -> bool:
        a, b, k = s.start.cell, s.target, s.cmd.tick
        for st in after:
            if st.state in (MOVING, STALLED):
                if (st.cell, st.dest, st.tick) != (a, b, k):
                    self._fail("cmd.ack", f"{st.state} {st.cell} -> {st.dest} tick {st.tick}, expected {a} -> {b} tick {k}")
                    return True
            elif st.state == IDLE and st.cell == b and st.tick == k + 1:
                return True  # arrived
            elif st.state == IDLE and st.cell != a:
                self._fail("cmd.transitions", f"idle on {st.cell} (tick {st.tick}), expected {b} with tick {k + 1}")
                return True
            elif st.state not in (IDLE,):
                self._fail("cmd.transitions", f"state {st.state} during the move {a} -> {b}")
                return True
        if age > self.timeout_s:
            self._fail("cmd.transitions", f"the move {a} -> {b} did not end idle on {b} within {self.timeout_s} s")
            return True
        return False

    # --- the verdict -----------------------------------------------------------------------------

    def report(self) -> list[tuple[str, bool, str]]:
        """(clause, passed, reason or, when passed, what was measured) for every clause of CLAUSES."""
        f, info = dict(self.fails), {}
        if not self.execs or not (self.poses or self.pose_errors) or self.grid is None:
            f.setdefault("discovery", "heard: " + ", ".join(
                f"{k} {'yes' if v else 'no'}" for k, v in (("map", self.grid is not None), ("exec", bool(self.execs)),
                                                             ("pose", bool(self.poses or self.pose_errors)))))
        if self.exec_errors:
            f.setdefault("exec.schema", f"{len(self.exec_errors)} invalid exec states, first: {self.exec_errors[0]}")
        wrong = [st for _, st in self.execs if st.agent != self.agent]
        if wrong:
            f.setdefault("exec.schema", f"agent={wrong[0].agent} on agent {self.agent}'s topic")
        if self.pose_errors:
            f.setdefault("pose.frame", f"{len(self.pose_errors)} invalid poses, first: {self.pose_errors[0]}")
        self._judge_poses(f)
        for clause, items in (("exec", [st for _, st in self.execs]), ("pose", [p for _, p in self.poses])):
            stamps = [x.stamp_s for x in items]
            back = [i for i in range(1, len(stamps)) if stamps[i] < stamps[i - 1]]
            if back:
                f.setdefault("stamps", f"a {clause} stamp went back from {stamps[back[0] - 1]:.3f} to {stamps[back[0]]:.3f}")
            gaps = np.diff(stamps) if len(stamps) > 1 else np.zeros(0)
            if len(gaps) and gaps.max() > HEARTBEAT_S * RATE_SLACK:
                f.setdefault(f"rate.{clause}", f"a gap of {gaps.max():.2f} s between two {clause} messages")
            elif len(gaps):
                info[f"rate.{clause}"] = (f"{len(items)} messages, {len(gaps) / (stamps[-1] - stamps[0] or 1):.1f} "
                                          f"per s, longest gap {gaps.max():.2f} s")
        acks = [s.acked - s.sent for s in self.done_steps if s.acked is not None]
        if acks:
            info["cmd.ack"] = f"answers after {1000 * min(acks):.1f}..{1000 * max(acks):.1f} ms"
        for clause, name in (("cmd.stay", "stay"), ("cmd.ack", "move"), ("cmd.transitions", "move"),
                             ("cmd.refusal", "refuse"), ("cmd.stale", "stale"), ("cmd.busy", "busy")):
            if name not in self.ran:
                f.setdefault(clause, "not tried (the check ended before)" if name != "busy" else
                             "not tried (no exec state heard during a move)")
        return [(c, c not in f, f.get(c, info.get(c, ""))) for c in CLAUSES]

    def _judge_poses(self, f: dict) -> None:
        """Each pose against the exec state in force at its stamp (the last one stamped no later)."""
        if self.frame is None or not self.execs:
            f.setdefault("pose.idle_centre", "no pose while idle")
            return
        states = [st for _, st in self.execs]
        stamps = np.array([st.stamp_s for st in states])
        worst = {"pose.idle_centre": (0.0, 0, 0), "pose.on_segment": (0.0, 0, 0)}
        for _, p in self.poses:
            i = int(np.searchsorted(stamps, p.stamp_s, side="right")) - 1
            if i < 0:
                continue
            st = states[i]
            clause = "pose.idle_centre" if st.state == IDLE else "pose.on_segment"
            off = segment_offset(p, self.frame, st.cell, None if st.state == IDLE else st.dest)
            w, bad, n = worst[clause]
            worst[clause] = (max(w, off), bad + (off > CENTRE_TOL), n + 1)
        for clause, (w, bad, n) in worst.items():
            if bad:
                f.setdefault(clause, f"{bad} of {n} poses off by more than {CENTRE_TOL} cells (worst {w:.2f})")
        if worst["pose.idle_centre"][2] == 0:
            f.setdefault("pose.idle_centre", "no pose while idle")


def format_report(agent: int, rows: list[tuple[str, bool, str]]) -> str:
    lines = [f"{'PASS' if ok else 'FAIL'} {c}: {CLAUSES[c]}" + (f" ({why})" if ok and why else "" if ok else f" -- {why}")
             for c, ok, why in rows]
    failed = sum(not ok for _, ok, _ in rows)
    lines.append(f"bridge-check agent {agent}: " + ("PASS" if not failed else f"FAIL ({failed} of {len(rows)} clauses)"))
    return "\n".join(lines)
