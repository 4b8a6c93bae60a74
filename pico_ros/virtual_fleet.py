"""The ROS fleet's pieces on one virtual clock, without rclpy: `pico-fake-agv`'s robots
(pico_ros.fake_agv), the agent processes' AsyncBus (pico_ros.async_protocol) and the monitor's
FleetWatch, wired by serialized (and, with a key, sealed) messages delivered at once. What `pico run
--async --bridges fake` runs over DDS, here deterministic and fast: the tests' and the debugger's
version of it (run_virtual).
"""
from __future__ import annotations

from collections import Counter

import numpy as np

from pico_msgs_py import Command, auth
from pico_msgs_py.bridge import BRIDGE_SENDER, HEARTBEAT_S
from pico_msgs_py.cdr import read_multiarray
from pico_msgs_py.names import cmd_topic, exec_topic
from pico_ros.async_protocol import AsyncBus, AsyncConfig
from pico_ros.fake_agv import FakeAgv, FakeAgvConfig
from pico_ros.fleet_watch import FleetWatch


def run_virtual(inst, decider, cfg: AsyncConfig, robot: FakeAgvConfig, groups, t_max_s: float, dt: float = 0.01,
                key: bytes | None = None, board=None) -> tuple[dict, list[AsyncBus]]:
    """One episode: `groups` the agent ids per process (each its own AsyncBus, decider shared:
    PicoAgents keeps per-agent state), `robot` the fake AGVs' settings (id, row, col replaced),
    the clock advanced by `dt` up to t_max_s; board: a sim.lifelong.TaskBoard for a lifelong run
    (the monitor's goals, numbered as it numbers them). -> (FleetWatch's record, the buses)."""
    import dataclasses

    grid = np.asarray(inst.grid, dtype=bool)
    n = inst.n_agents
    robots = [FakeAgv(dataclasses.replace(robot, id=i, row=int(s[0]), col=int(s[1])), grid)
              for i, s in enumerate(inst.starts.tolist())]
    seal = auth.Signer(key, BRIDGE_SENDER) if key is not None else None
    verify = auth.Verifier(key)
    now = 0.0
    buses: list[AsyncBus] = []
    owner = {}
    counts: Counter = Counter()

    def publish_report(raw):
        for b in buses:
            b.receive_report(raw)

    def publish_command(agent, raw):
        m = verify.open(read_multiarray(raw, "u1"), cmd_topic(agent), {str(agent)})[1]
        c = Command.from_msg(m)
        counts["commands"] += 1
        robots[agent].command(c.tick, (c.row, c.col), now)
        send_exec(agent)

    def send_exec(i):
        st = robots[i].state(now)
        last[i] = (st.tick, st.state, st.cell, st.dest, st.refused), now
        watch.on_exec(st)
        raw = st.to_bytes()
        owner[i].receive_exec(i, seal.seal_bytes(raw, exec_topic(i)) if seal else raw, now)
        send_goals(watch.take_new_goals())

    def send_goals(goals):
        for a, g, number in watch.numbered(goals):
            owner[a].agents[a].on_goal(g, number)

    for ids in groups:
        b = AsyncBus(cfg, ids, decider, publish_report, publish_command, key)
        b.set_map(grid)
        buses.append(b)
        owner.update({i: b for i in ids})
    watch = FleetWatch(inst.goals.tolist(), 0.0, robot.move_s, board, inst.starts)
    last = [None] * n
    watch.start()
    watch.take_new_goals()
    send_goals(dict(enumerate(watch.goals)))
    for i in range(n):
        send_exec(i)
    while now < t_max_s and watch.t_done is None:
        now = round(now + dt, 9)
        for i, r in enumerate(robots):
            st = r.state(now)
            key_ = (st.tick, st.state, st.cell, st.dest, st.refused)
            if key_ != last[i][0] or now - last[i][1] >= HEARTBEAT_S / 2:
                send_exec(i)
        for b in buses:
            b.poll(now)
        watch.check_stood(now)
        send_goals(watch.take_new_goals())
    for b in buses:
        for i, a in b.agents.items():
            watch.on_claims(i, a.counters["claims"])
    rec = watch.record(t_end=now, complete=True)
    rec["commands"] = counts["commands"]
    return rec, buses
