"""`loss` (pico run --loss P): each peer message an agent sends is lost with probability P, from a
stream seeded by loss_seed and the agent's id; the agents fall back on their deadlines and still
command every tick. Without ROS (the in-memory wire of test_agent_node)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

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


def perceiving_run(model, inst, cfg, split, steps, delays=None, seed=0, unheard_at_first=(), late=0.0):
    """A lossy perceiving run (tests/test_perception.run_perceiving with the deadlines passing, the
    process's agents batched, one seed for the order, the stalls and the late messages; `late`: the
    share of peer messages the wire holds back 0.05-0.5 s) -> the env, the cores, the actions."""
    from sim.delays import DelayConfig
    from tests.test_perception import run_perceiving

    acts, cores, env = run_perceiving(model, inst, cfg, split, steps, order_seed=seed, batch=True,
                                      delays=DelayConfig(*delays) if delays else None, delay_seed=seed,
                                      deadlines=True, unheard_at_first=unheard_at_first,
                                      late=(late, seed) if late else None)
    return env, cores, acts.tolist()


def test_no_move_until_every_agent_of_the_fleet_has_been_heard(model):
    """An agent none of whose messages came at the first tick could stand anywhere, so no one
    moves that tick (held_for_unheard); once it is heard the fleet moves as if nothing was lost."""
    inst = line_instance(3)
    cfg = AgentConfig(n_agents=3, phase_deadline_s=0.2, preset="fleet", settings=PRESETS["fleet"])
    _, cores, acts = perceiving_run(model, inst, cfg, [[0, 1], [2]], 4, unheard_at_first=[2])
    _, _, free = perceiving_run(model, inst, cfg, [[0, 1], [2]], 1)
    assert free[0][:2] != [0, 0]  # heard, agents 0 and 1 move at once
    assert acts[0][:2] == [0, 0]  # agent 2 unheard: they stay
    held = [cores[i].counters.get("held_for_unheard", 0) for i in range(3)]
    assert held[:2] == [int(a != 0) for a in free[0][:2]] and held[2] == 0  # (2 heard 0 and 1)
    assert any(a != 0 for a in acts[1])  # heard at the second tick: on they go
    assert [cores[i].counters.get("held_for_unheard", 0) for i in range(3)] == held  # once only


def test_an_agent_lost_at_the_first_tick_is_not_driven_into_shipped_model():
    """The case the fuzzing of the lossy, delayed ROS protocol found (24 agents, 10 % loss, stalls
    0.02 / 5, shipped model): agent 19's state and beacon were lost at tick 0, agent 4 never heard
    of it and moved into its cell (the world refused it: CA 1). Now no move is made until all are heard."""
    from models.export import load_model
    from models.policy import DEFAULT_MODEL
    from tests.test_agent_node import random_instance

    shipped = load_model(DEFAULT_MODEL)
    inst = random_instance(135, side=12, n=24, density=0.1)
    cfg = AgentConfig(n_agents=24, settings=PRESETS["fleet"], safe=True, loss=0.1, loss_seed=135, phase_deadline_s=0.2)
    env, cores, _ = perceiving_run(shipped, inst, cfg, [list(range(0, 24, 2)), list(range(1, 24, 2))], 12,
                                   delays=(0.02, 5), seed=135)
    rec = env.records()[0]
    assert (rec["CA"], rec["VC"], rec["SW"], rec["NM"]) == (0, 0, 0, 0)
    assert sum(c.counters.get("held_for_unheard", 0) for c in cores.values()) > 0


@pytest.mark.parametrize("safe", [False, True])
def test_with_lost_claims_only_held_cells_are_safe(safe):
    """Lock-step with 15 % of the peer messages lost and no delays (shipped model, 24 agents): two
    agents that heard different claims settle a file of moves differently, so without `safe` a
    follower drives into a cell whose occupant stays (the world refuses it: CA). With `safe` (an
    agent enters only a cell it holds, never following) nothing is refused; `pico run --loss`
    turns it on (tests/test_run_checks.py)."""
    from models.export import load_model
    from models.policy import DEFAULT_MODEL
    from tests.test_agent_node import random_instance

    inst = random_instance(300, side=12, n=24, density=0.1)
    cfg = AgentConfig(n_agents=24, settings=PRESETS["fleet"], safe=safe, loss=0.15, loss_seed=300, phase_deadline_s=0.2)
    env, cores, _ = perceiving_run(load_model(DEFAULT_MODEL), inst, cfg, [list(range(0, 24, 2)), list(range(1, 24, 2))],
                                   6, seed=300)
    rec = env.records()[0]
    assert (rec["VC"], rec["SW"]) == (0, 0)
    assert (rec["CA"] > 0) == (not safe)


@settings(max_examples=60, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 10_000), loss=st.sampled_from([0.05, 0.2, 0.4]), stall=st.sampled_from([0.0, 0.1]),
       push=st.booleans(), late=st.sampled_from([0.0, 0.2]))
def test_safe_agents_never_enter_a_taken_cell_whatever_is_lost(model, seed, loss, stall, push, late):
    """The safety property under any pattern of lost and late messages (and stalled moves): with `safe`,
    no move the agents command is into a cell taken at that moment (CA 0: the world refuses none)
    and no two AGVs meet (VC / SW / NM 0). The fuzzing that found the never-heard hole: docs/fuzz_loss.py."""
    from tests.test_agent_node import random_instance

    inst = random_instance(seed, side=8, n=10, density=0.15)
    settings_ = dataclasses.replace(PRESETS["fleet"], push=push)
    cfg = AgentConfig(n_agents=10, settings=settings_, safe=True, loss=loss, loss_seed=seed, phase_deadline_s=0.2)
    env, _, _ = perceiving_run(model, inst, cfg, [list(range(0, 10, 2)), list(range(1, 10, 2))], 12,
                               delays=(stall, 3) if stall else None, seed=seed, late=late)
    rec = env.records()[0]
    assert (rec["CA"], rec["VC"], rec["SW"], rec["NM"]) == (0, 0, 0, 0)
