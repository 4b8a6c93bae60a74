"""The conformance clauses (pico_ros.bridge_check) against the fake AGV's motion model in simulated
time, no ROS: a conforming robot passes every clause; each kind of broken bridge fails its clause."""
import dataclasses

import numpy as np
import pytest

import pico_msgs_py as pm
from pico_ros.bridge_check import CLAUSES, Checker, format_report
from pico_ros.fake_agv import FakeAgv, FakeAgvConfig

GRID = np.zeros((4, 5), bool)
GRID[1, 1] = GRID[3, 3] = True
FRAME = pm.GridFrame(4, 5, 0.5)


def drive(robot, *, heartbeat=0.5, pose_shift=0.0, skip_refusals=False, ignore_ticks=False, silent_busy=False,
          dt=0.05, limit=60.0):
    """Run the checker against `robot` at 1 / dt steps of simulated time; returns report()."""
    c = Checker(robot.cfg.id, timeout_s=10.0)
    c.on_map(GRID, FRAME)
    now, last, last_t = 0.0, None, -1e9
    while not c.done and now < limit:
        cmd = c.poll(now)
        force = False
        if cmd is not None:
            if skip_refusals and pm.bridge.refusal(GRID, robot.cell, (cmd.row, cmd.col)) != "none":
                pass  # a broken bridge: it neither counts nor answers a command it will not do
            elif silent_busy and robot.move is not None:
                pass  # a broken bridge: a command while it moves is neither counted nor answered
            else:
                robot.command(max(cmd.tick, robot.tick) if ignore_ticks else cmd.tick, (cmd.row, cmd.col), now)
                force = True
        st = robot.state(now)
        key = (st.tick, st.state, st.cell, st.dest, st.refused)
        if force or key != last or now - last_t >= heartbeat:
            c.on_exec(now, st)
            last, last_t = key, now
        p = robot.pose(now, FRAME)
        c.on_pose(now, dataclasses.replace(p, x=p.x + pose_shift))
        now = round(now + dt, 9)
    return c.report()


def robot(**kw):
    return FakeAgv(FakeAgvConfig(**{"id": 4, "row": 0, "col": 0, "move_s": 0.5, **kw}), GRID)


def failed(rows):
    return {c for c, ok, _ in rows if not ok}


def test_a_conforming_robot_passes_every_clause_even_with_stalls():
    for seed in range(3):
        rows = drive(robot(jitter_s=0.2, stall_prob=0.7, stall_max_s=1.0, seed=seed))
        assert [c for c, _, _ in rows] == list(CLAUSES) and not failed(rows), format_report(4, rows)
    assert format_report(4, rows).endswith("bridge-check agent 4: PASS")


@pytest.mark.parametrize("broken,clauses", [
    (dict(pose_shift=0.15), {"pose.idle_centre", "pose.on_segment"}),  # 0.3 cells east
    (dict(heartbeat=5.0), {"rate.exec"}),                              # states only on change
    (dict(skip_refusals=True), {"cmd.refusal"}),                       # silent on a refused command
    (dict(ignore_ticks=True), {"cmd.stale"}),                          # takes a command of an old tick
    (dict(silent_busy=True), {"cmd.busy"}),                            # silent on a command while moving
])
def test_each_broken_bridge_fails_its_clause(broken, clauses):
    rows = drive(robot(), **broken)
    assert failed(rows) == clauses, format_report(4, rows)
    assert "FAIL (" in format_report(4, rows)


def test_no_bridge_fails_discovery_and_every_command_clause():
    c = Checker(0, timeout_s=1.0)
    c.on_map(GRID, FRAME)
    now = 0.0
    while not c.done:
        assert c.poll(now) is None
        now += 0.1
    assert failed(c.report()) == {"discovery", "pose.idle_centre", "cmd.stay", "cmd.ack", "cmd.transitions",
                                  "cmd.refusal", "cmd.stale", "cmd.busy"}
