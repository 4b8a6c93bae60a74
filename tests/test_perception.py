"""Perception in the agent (the default tick start): the sim sends each agent only its cell
(pico.tick/1); every agent announces its cell and goal (pico.state/1) and builds its own
observation (sim.observe.observe_one) from /map, its goal and its neighbours' states. Over the
in-memory wire of test_agent_node, the trajectory equals the batched PicoPolicy of `pico eval`."""
from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from pico_msgs_py import TickPose
from pico_ros.params import AgentConfig
from sim.env import BatchEnv
from sim.settings import PRESETS, Settings
from tests.test_agent_node import Clock, Wire, batched, make_fleet, model, random_instance  # noqa: F401 (fixture)


def run_perceiving(model, inst, cfg, split, steps, order_seed=0, batch=False, goals_late=False, delays=None,
                   delay_seed=9, deadlines=False, unheard_at_first=(), late=None):
    """The sim's side of a perceiving run over the in-memory wire: each tick a TickPose to every
    agent (in a seeded order), then the commands step the env (trace on; the step rules of cfg).
    deadlines: the phase deadlines pass while a command is missing (a lossy run, tests/test_loss.py);
    unheard_at_first: agents none of whose peer messages go out at the first tick; late =
    (probability, seed): peer messages held back on the wire (test_agent_node.Wire)."""
    clock = Clock()
    wire = Wire(late=(late[0], np.random.default_rng(late[1]), clock) if late else None)
    wire, cores = make_fleet(model, cfg, split, clock, batch=batch, wire=wire)
    wire.block = {(j, kind) for j in unheard_at_first for kind in ("state", "beacon", "cluster", "cast", "claim", "push")}
    for bus in wire.buses:
        bus.add_map(0, inst.grid)
    if not goals_late:
        for i, core in cores.items():
            core.on_goal(*inst.goals[i], tick=0)
    env = BatchEnv([inst], max_steps=steps, delays=delays, delay_rngs=[np.random.default_rng(delay_seed)], trace=True,
                   rules=cfg.rules)
    rng = np.random.default_rng(order_seed)
    acts = []
    for t in range(steps):
        wire.commands.clear()
        for i in rng.permutation(sorted(cores)).tolist():
            r, c = env.pos[0, i].tolist()
            cores[i].bus.tick(cores[i], TickPose(i, 0, t, r, c, int(env.busy[0, i]), *env.dest[0, i].tolist()))
            wire.deliver()
        if goals_late and t == 0:
            for i, core in cores.items():  # after the first tick's states went out
                core.on_goal(*inst.goals[i], tick=0)
            wire.deliver()
        wire.deliver()
        for _ in range(40 if deadlines else 0):  # deadlines pass until every agent has commanded
            if len(wire.commands) == inst.n_agents:
                break
            clock.t += cfg.phase_deadline_s + 0.01
            for bus in wire.buses:
                bus.poll(clock.t)
            wire.deliver()
        assert sorted(wire.commands) == sorted(cores), f"tick {t}: commands from {sorted(wire.commands)}"
        a = np.array([wire.commands[i].action_from(env.pos[0, i]) for i in range(inst.n_agents)])
        acts.append(a)
        env.step(a[None])
        wire.block = set()
        if deadlines:
            clock.t += 1.0
    return np.stack(acts), cores, env


@pytest.mark.parametrize("settings,split,batch", [
    (Settings(), [[0, 1, 2, 3, 4, 5, 6, 7]], False),
    (Settings(), [[0, 2, 4, 6], [1, 3, 5, 7]], True),
    (PRESETS["fleet"], [[0, 1, 2], [3, 4, 5, 6, 7]], True),
])
def test_perceiving_agents_equal_the_batched_policy(model, settings, split, batch):
    inst = random_instance(11, side=14, n=8, density=0.15)  # a 14x14 map: agents come in and out of view
    cfg = AgentConfig(n_agents=8, settings=settings)
    want, _ = batched(model, inst, cfg.policy_config(), 20)
    got, cores, _ = run_perceiving(model, inst, cfg, split, 20, order_seed=3, batch=batch)
    assert np.array_equal(got, want)
    total = sum((c.counters for c in cores.values()), start=Counter())
    assert total["ticks"] == 8 * 20
    assert not any(k.startswith("timeout") or k in ("spoofed", "no_map", "abandoned", "stale_state") for k in total), total
    assert max(len(c.known) for c in cores.values()) == 7  # everyone heard everyone's state
    for bus in {id(c.bus): c.bus for c in cores.values()}.values():
        if batch and len(bus.agents) > 1:  # the observations made here are encoded in one batch too
            assert bus.batcher.batched == 20 * len(bus.agents)


def test_goal_that_comes_after_the_tick_starts_is_waited_for(model):
    inst = random_instance(4, side=8, n=4, density=0.1)
    cfg = AgentConfig(n_agents=4, settings=PRESETS["fleet"])
    want, _ = batched(model, inst, cfg.policy_config(), 8)
    got, cores, _ = run_perceiving(model, inst, cfg, [[0, 1], [2, 3]], 8, goals_late=True)
    assert np.array_equal(got, want)


def test_a_silent_neighbour_is_shown_where_it_was_last_heard(model):
    inst = random_instance(5, side=6, n=3, density=0.0)
    cfg = AgentConfig(n_agents=3, phase_deadline_s=0.2)
    clock = Clock()
    wire, cores = make_fleet(model, cfg, [[0, 1], [2]], clock)
    for bus in wire.buses:
        bus.add_map(0, inst.grid)
    for i, core in cores.items():
        core.on_goal(*inst.goals[i], tick=0)
    for t in range(2):
        if t == 1:
            wire.mute = {2}  # agent 2 falls silent
        wire.commands.clear()
        for i in range(3):
            cores[i].bus.tick(cores[i], TickPose(i, 0, t, *inst.starts[i]))
        wire.deliver()
        if t == 1:
            assert sorted(wire.commands) == [] and cores[0].phase == "state"
            clock.t += 0.25
            for bus in wire.buses:
                bus.poll(clock.t)
            wire.deliver()
    assert cores[0].counters["timeout_state"] == 1 and cores[0].counters["stale_state"] == 1
    r, c = inst.starts[2] - inst.starts[0] + 5
    assert cores[0].obs.fov[0, r, c] == 1.0  # agent 2 in 0's view at its last cell


def test_perceiving_agents_under_delays_hold_their_cells_as_pico_eval_does(model):
    """With late moves (sim.delays) and AgentConfig.safe, the agents (told by the sim which AGVs are
    busy, and by each other's states) take the same actions as `pico eval`'s safe execution
    (sim.safety.hold over the fleet) on the same stall schedule: no conflict of any kind."""
    from models.policy import PicoPolicy
    from sim.delays import DelayConfig
    from sim.safety import SafeExecution

    inst = random_instance(12, side=9, n=8, density=0.1)
    cfg = AgentConfig(n_agents=8, settings=PRESETS["fleet"], safe=True)
    delays = DelayConfig(0.2, 3)
    env = BatchEnv([inst], max_steps=30, delays=delays, delay_rngs=[np.random.default_rng(9)], trace=True)
    pol, rng = SafeExecution(PicoPolicy(model, cfg.policy_config())), np.random.default_rng(0)
    pol.reset(env, rng)
    late = 0
    for _ in range(30):
        late += int(env.busy.sum())
        env.step(pol.act(env, rng))
    assert late > 0  # moves did start late
    _, cores, renv = run_perceiving(model, inst, cfg, [[0, 1, 2, 3], [4, 5, 6, 7]], 30, batch=True, delays=delays)
    rec = renv.records()[0]
    assert (rec["VC"], rec["SW"], rec["NM"]) == (0, 0, 0)
    assert [p.tolist() for p in renv.trace] == [p.tolist() for p in env.trace]  # the same trajectory
    total = sum((c.counters for c in cores.values()), start=Counter())
    assert total["held"] > 0  # the rule did hold moves back


def test_the_heard_states_table_keeps_only_the_episodes_in_play():
    """PeerBus keeps one table of the newest State per agent for the episodes its agents are in or
    begin next (PeerBus.heard_of); a State of any other episode, a forged one among them, neither
    enters a table nor evicts one, and the tables of episodes two behind go."""
    from pico_msgs_py import State
    from pico_ros.agent_protocol import PeerBus

    bus = PeerBus(AgentConfig(n_agents=4), message_size=8, publish=lambda *a: None)
    bus.began_episode(3)
    assert bus._store_one("state", State(1, 3, 10, 2, 2, 5, 5)) is None
    assert bus._store_one("state", State(1, 3, 9, 1, 1, 5, 5)) is None  # older: the table keeps tick 10
    assert bus._store_one("state", State(2, 10**6, 10, 3, 3, 5, 5)) is None  # buffered, not in a table
    assert bus._store_one("state", State(3, 4, 10, 4, 4, 6, 6)) is None  # the next episode: kept
    assert bus.heard_of(3) == {1: ((2, 2), (5, 5), 10)}
    assert bus.heard_of(4) == {3: ((4, 4), (6, 6), 10)} and bus.heard_of(10**6) == {}
    assert sorted(bus.buffers[10].states) == [1, 2, 3]
    bus.began_episode(5)
    assert sorted(bus.heard) == [4]


def test_a_process_observes_its_agents_in_one_batch_a_tick(model, monkeypatch):
    """PeerBus._perceive_due: the agents of a process that perceive a tick in waves (each once
    its neighbours' states are in) are observed in one observe_many call, once none is still to
    perceive; the trajectory stays the batched policy's."""
    import pico_ros.agent_protocol as ap

    calls = []
    real = ap.observe_many
    monkeypatch.setattr(ap, "observe_many", lambda grid, agents, *a, **k: calls.append(len(agents))
                        or real(grid, agents, *a, **k))
    inst = random_instance(11, side=14, n=8, density=0.15)
    cfg = AgentConfig(n_agents=8, settings=Settings())
    want, _ = batched(model, inst, cfg.policy_config(), 10)
    got, _, _ = run_perceiving(model, inst, cfg, [list(range(8))], 10, order_seed=3, batch=True)
    assert np.array_equal(got, want)
    assert calls == [8] * 10
