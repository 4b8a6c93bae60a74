"""`loss` (pico run --loss P): each peer message an agent sends is lost with probability P, from a
stream seeded by loss_seed and the agent's id; the agents fall back on their deadlines and still
command every tick. Without ROS (the in-memory wire of test_agent_node)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pico_ros.params import AgentConfig, AgentConfigError, agent_config
from sim.env import BatchEnv
from sim.settings import PRESETS
from tests.test_agent_node import Clock, feed, line_instance, make_fleet, model  # noqa: F401 (fixture)


def lossy_run(model, cfg, steps=6):
    inst = line_instance(3)
    clock = Clock()
    wire, cores = make_fleet(model, cfg, [[0, 1], [2]], clock)
    for bus in wire.buses:
        bus.add_map(0, inst.grid)
    for i, core in cores.items():
        core.on_goal(*inst.goals[i], tick=0)
    env = BatchEnv([inst], max_steps=steps)
    acts = []
    for t in range(steps):
        wire.commands.clear()
        feed(env, cores, t)
        wire.deliver()
        for _ in range(20):  # deadlines pass until every agent has commanded
            if len(wire.commands) == 3:
                break
            clock.t += cfg.phase_deadline_s + 0.01
            for bus in wire.buses:
                bus.poll(clock.t)
            wire.deliver()
        assert sorted(wire.commands) == [0, 1, 2], f"tick {t}"
        a = np.array([wire.commands[i].action_from(env.pos[0, i]) for i in range(3)])
        acts.append(a.tolist())
        env.step(a[None])
    return acts, {i: dict(c.counters) for i, c in cores.items()}


def test_lost_messages_are_seeded_counted_and_survived(model):
    cfg = AgentConfig(n_agents=3, phase_deadline_s=0.2, loss=0.3, preset="fleet", settings=PRESETS["fleet"])
    acts, counters = lossy_run(model, cfg)
    lost = [counters[i].get("lost", 0) for i in range(3)]
    assert sum(lost) > 0 and sum(counters[i].get("timeout_beacon", 0) + counters[i].get("timeout_claim", 0)
                                 + counters[i].get("timeout_role", 0) + counters[i].get("timeout_broadcast", 0)
                                 for i in range(3)) > 0
    again = lossy_run(model, cfg)
    assert again == (acts, counters)  # the same losses by seed
    other = lossy_run(model, dataclasses.replace(cfg, loss_seed=1))[1]
    assert [other[i].get("lost", 0) for i in range(3)] != lost or other != counters
    none = lossy_run(model, dataclasses.replace(cfg, loss=0.0))[1]
    assert all("lost" not in c for c in none.values())


def test_loss_is_checked():
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(AgentConfigError, match="loss"):
            AgentConfig(loss=bad)
    assert agent_config({"loss": 0, "loss_seed": 3}).loss == 0.0


def test_a_move_next_to_a_silent_neighbour_is_held(model):
    """A missing claim is never permission: a move into a cell that a neighbour whose claim did
    not come could have entered becomes stay (held_for_silent)."""
    from sim.safety import silent_could_enter

    assert silent_could_enter(np.zeros((3, 3), bool), (1, 2), [(2, (0, 2), 1)])
    assert not silent_could_enter(np.zeros((3, 3), bool), (1, 0), [(2, (0, 2), 1)])
    walled = np.zeros((3, 3), bool)
    walled[0, 1] = True
    assert not silent_could_enter(walled, (0, 1), [(2, (0, 2), 1)])  # not through an obstacle
    cfg = AgentConfig(n_agents=3, phase_deadline_s=0.2, loss=0.3, preset="fleet", settings=PRESETS["fleet"])
    _, counters = lossy_run(model, cfg, steps=10)
    assert sum(c.get("held_for_silent", 0) for c in counters.values()) > 0
