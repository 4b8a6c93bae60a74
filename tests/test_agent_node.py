"""The agent protocol without ROS: AgentCore + PeerBus over an in-memory wire equal PicoPolicy;
fallbacks, drops and config errors. (The same classes run inside the ROS nodes; the ROS tests are
test_ros_*.py.)"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import UInt8MultiArray

from models.cbrp import CBRPConfig
from models.config import NetConfig
from models.export import export, load_model
from models.network import PicoNet
from models.policy import AgentPolicy, PicoPolicy, PolicyConfig
from pico_msgs_py import Beacon, Broadcast, ClusterMessage, Command, Observation
from pico_ros.agent_protocol import AgentCore, PeerBus
from pico_ros.batching import BatchingModule
from pico_ros.params import AGENT_PARAMETERS, AgentConfig, AgentConfigError, agent_config
from sim.env import BatchEnv
from sim.instance import Instance
from sim.settings import Settings

TINY = NetConfig(conv_channels=(8, 16), hidden=32, message=8, received_hidden=16)


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    torch.manual_seed(7)
    path = tmp_path_factory.mktemp("model") / "tiny.pt"
    export(PicoNet(TINY).eval(), path, {"seed": 7, "data": "none (random init)"})
    return load_model(path)


def random_instance(seed, side=10, n=6, density=0.15):
    rng = np.random.default_rng(seed)
    grid = rng.random((side, side)) < density
    free = np.argwhere(~grid)
    cells = free[rng.permutation(len(free))[: 2 * n]]
    return Instance(grid, cells[:n], cells[n:], name=f"rand{seed}")


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


class Wire:
    """In-memory stand-in for DDS: every published message reaches every process, in order,
    when deliver() runs; `mute` / `block` keep an agent's messages (of one kind) back for good (a
    late or dead agent). late = (probability, Generator, clock): a peer message is held back for
    U(0.05, 0.5) s of the clock with that probability, delivered by the first deliver() after, each
    sender's messages of one kind staying in order (as one reliable DDS writer keeps them)."""

    def __init__(self, late=None):
        self.buses: list[PeerBus] = []
        self.queue: list[tuple[float, str, object]] = []  # (release time, kind, message)
        self.commands: dict[int, Command] = {}
        self.mute: set[int] = set()
        self.block: set[tuple[int, str]] = set()  # (agent, kind) never sent: one message kind lost
        self.late, self.last_release = late, {}

    def publisher(self):
        def publish(agent_id, kind, ros_msg):
            if agent_id in self.mute or (agent_id, kind) in self.block:
                return
            if kind == "cmd":
                c = Command.from_msg(deserialize_message(ros_msg, UInt8MultiArray))
                self.commands[c.agent] = c
                return
            release = 0.0
            if self.late is not None:
                p, rng, clock = self.late
                release = clock() + rng.uniform(0.05, 0.5) if rng.random() < p else 0.0
                release = max(release, self.last_release.get((agent_id, kind), 0.0))
                self.last_release[(agent_id, kind)] = release
            self.queue.append((release, kind, ros_msg))
        return publish

    def deliver(self):
        now = self.late[2]() if self.late is not None else 0.0
        while True:
            due = next((k for k, m in enumerate(self.queue) if m[0] <= now), None)
            if due is None:
                return
            _, kind, msg = self.queue.pop(due)
            for bus in self.buses:
                bus.receive(kind, msg)


def make_fleet(model, cfg: AgentConfig, split, clock, policy_cfg=None, batch=False, wire=None):
    """One PeerBus per process; split: list of id lists. batch: encode each process's agents in
    one forward pass, as the agent host does."""
    wire = wire or Wire()
    cores = {}
    for ids in split:
        batcher = BatchingModule(model.module) if batch else None
        m = dataclasses.replace(model, module=batcher) if batch else model
        bus = PeerBus(cfg, model.message_size, wire.publisher(), batcher)
        bus.clock = clock
        wire.buses.append(bus)
        for i in ids:
            c = dataclasses.replace(cfg, id=i)
            core = AgentCore(c, AgentPolicy(m, i, policy_cfg or c.policy_config()), bus, clock)
            bus.agents[i] = core
            cores[i] = core
    return wire, cores


def feed(env, cores, tick, episode=0, order=None):
    obs, goal_vec = env.observe()
    for i in order if order is not None else sorted(cores):
        core = cores[i]
        r, c = env.pos[0, i].tolist()
        core.bus.observation(core, Observation(i, episode, tick, r, c, obs[0, i], goal_vec[0, i]))
    for bus in {id(c.bus): c.bus for c in cores.values()}.values():
        if bus.pending_obs:  # some of its agents were not fed (dead ones): the gather deadline
            bus.flush_obs()


def run_ros_like(model, inst, cfg, split, steps, order_seed=0, batch=False, goals_at=None, rules="pico"):
    """goals_at: the tick before whose observations the goals (stamped 0) arrive (None: never)."""
    clock = Clock()
    wire, cores = make_fleet(model, cfg, split, clock, batch=batch)
    for bus in wire.buses:
        bus.add_map(0, inst.grid)  # as /map, stamped with the episode's first tick
    env = BatchEnv([inst], max_steps=steps, rules=rules)
    rng = np.random.default_rng(order_seed)
    acts = []
    for t in range(steps):
        if t == goals_at:
            for i, core in cores.items():
                core.on_goal(*inst.goals[i], tick=0)
        wire.commands.clear()
        feed(env, cores, t, order=rng.permutation(sorted(cores)).tolist())
        wire.deliver()
        assert sorted(wire.commands) == sorted(cores), f"tick {t}: commands from {sorted(wire.commands)}"
        a = np.array([wire.commands[i].action_from(env.pos[0, i]) for i in range(inst.n_agents)])
        acts.append(a)
        env.step(a[None])
    return np.stack(acts), cores, wire


def batched(model, inst, pcfg, steps):
    env = BatchEnv([inst], max_steps=steps, rules=pcfg.rules)
    pol = PicoPolicy(model, pcfg)
    rng = np.random.default_rng(0)
    pol.reset(env, rng)
    acts, roles = [], []
    for _ in range(steps):
        a = pol.act(env, rng)[0]
        acts.append(a)
        roles.append(pol.state.role[0].copy())
        env.step(a[None])
    return np.stack(acts), np.stack(roles)


@pytest.mark.parametrize("rounds,split,batch", [(1, [[0, 1, 2, 3, 4, 5]], False), (1, [[0, 2, 4], [1, 3, 5]], True),
                                                (2, [[0], [1, 2], [3, 4, 5]], True)])
def test_protocol_equals_batched_policy(model, rounds, split, batch):
    inst = random_instance(3, side=9, n=6, density=0.1)
    cfg = AgentConfig(n_agents=6, rounds_per_step=rounds)
    want, roles = batched(model, inst, cfg.policy_config(), 14)
    got, cores, _ = run_ros_like(model, inst, cfg, split, 14, order_seed=rounds, batch=batch)
    assert np.array_equal(got, want)
    assert (roles == 1).any() and (roles == 0).any()  # heads and members both happened
    for c in cores.values():
        assert c.counters["ticks"] == 14
        assert not any(k.startswith("timeout") or k in ("own_message", "abandoned") for k in c.counters)
    for bus in {id(c.bus): c.bus for c in cores.values()}.values():
        assert not bus.dropped
        if batch and len(bus.agents) > 1:
            assert bus.batcher.batched == 14 * len(bus.agents)  # every tick, the first (a reset) too


@pytest.mark.parametrize("split", [[[0, 1, 2, 3, 4, 5]], [[0, 2, 4], [1, 3, 5]]])
def test_local_coordination_equals_batched_policy(model, split):
    inst = random_instance(8, side=7, n=6, density=0.1)
    cfg = AgentConfig(n_agents=6, settings=Settings(coordinate=True, unstick=3, yield_after=1, goal_bias=1.0, make_way=True, learn_distance=True))
    want, _ = batched(model, inst, cfg.policy_config(), 16)
    got, cores, _ = run_ros_like(model, inst, cfg, split, 16, batch=len(split) > 1, goals_at=0)
    assert np.array_equal(got, want)
    total = sum((c.counters for c in cores.values()), start=__import__("collections").Counter())
    assert total["claims_dropped"] > 0 and total["ticks"] == 6 * 16
    assert not any(k.startswith("timeout") or k in ("spoofed", "no_map", "abandoned") for k in total)


def test_claims_for_the_simultaneous_rules_equal_the_batched_policy(model):
    """AgentConfig.rules = simultaneous: the agents' claims let them follow any id, as the
    batched policy's do, in an episode stepped by those rules; the pico claims act otherwise."""
    inst = random_instance(8, side=7, n=6, density=0.1)
    fleet = Settings(coordinate=True, unstick=3, yield_after=1, goal_bias=1.0, make_way=True, learn_distance=True)
    cfg = AgentConfig(n_agents=6, settings=fleet, rules="simultaneous")
    want, _ = batched(model, inst, cfg.policy_config(), 16)
    for split in ([[0, 1, 2, 3, 4, 5]], [[0, 2, 4], [1, 3, 5]]):
        got, _, _ = run_ros_like(model, inst, cfg, split, 16, batch=len(split) > 1, goals_at=0, rules="simultaneous")
        assert np.array_equal(got, want)
    pico = AgentConfig(n_agents=6, settings=fleet)
    assert not np.array_equal(batched(model, inst, pico.policy_config(), 16)[0], want)
    with pytest.raises(ValueError, match="step rules"):
        PicoPolicy(model, cfg.policy_config()).reset(BatchEnv([inst], max_steps=4), np.random.default_rng(0))


@pytest.mark.parametrize("split", [[[0, 1, 2, 3, 4, 5]], [[0, 2, 4], [1, 3, 5]]])
def test_a_model_with_the_heuristic_channels_equals_the_batched_policy(tmp_path, split):
    """A 9-channel model (sim.observe's heuristic channels): each agent appends them from its own
    /map and goal, batched or not, and the fleet acts as the batched policy does."""
    torch.manual_seed(8)
    path = tmp_path / "h.pt"
    export(PicoNet(dataclasses.replace(TINY, in_channels=9)).eval(), path, {})
    hmodel = load_model(path)
    inst = random_instance(9, side=8, n=6, density=0.15)
    cfg = AgentConfig(n_agents=6, settings=Settings(coordinate=True, unstick=3, yield_after=1, goal_bias=1.0,
                                                    make_way=True, learn_distance=True))
    want, _ = batched(hmodel, inst, cfg.policy_config(), 14)
    got, cores, _ = run_ros_like(hmodel, inst, cfg, split, 14, batch=len(split) > 1, goals_at=0)
    assert np.array_equal(got, want)
    total = sum((c.counters for c in cores.values()), start=__import__("collections").Counter())
    assert total["ticks"] == 6 * 14 and not total["no_map_obs"]


def test_highways_equal_the_batched_policy(tmp_path):
    """Settings.highways on a small shelf map (1-wide aisles, so the guided distances differ
    from BFS): each agent's own guided map and, for a 9-channel model, the BFS heuristic
    channels give the batched policy's actions, one process or two."""
    from sim.distance import distance_maps

    torch.manual_seed(9)
    path = tmp_path / "h.pt"
    export(PicoNet(dataclasses.replace(TINY, in_channels=9)).eval(), path, {})
    hmodel = load_model(path)
    grid = np.zeros((7, 9), dtype=bool)
    for r in (1, 4):
        for c in (1, 5):
            grid[r:r + 2, c:c + 3] = True  # four 2x3 shelves: aisles at row 3, column 4
    starts = np.array([[0, 0], [3, 0], [6, 8], [3, 8], [0, 8], [6, 0]])
    goals = np.array([[3, 8], [6, 8], [0, 0], [3, 0], [6, 4], [0, 4]])
    inst = Instance(grid, starts, goals, name="shelves")
    assert (distance_maps(grid, goals, 5) != distance_maps(grid, goals)).any()
    for split in ([[0, 1, 2, 3, 4, 5]], [[0, 2, 4], [1, 3, 5]]):
        cfg = AgentConfig(n_agents=6, settings=Settings(coordinate=True, unstick=3, yield_after=1, goal_bias=1.0,
                                                        make_way=True, learn_distance=True, highways=5, lanes=2))
        want, _ = batched(hmodel, inst, cfg.policy_config(), 14)
        got, cores, _ = run_ros_like(hmodel, inst, cfg, split, 14, batch=len(split) > 1, goals_at=0)
        assert np.array_equal(got, want)
        plain = AgentConfig(n_agents=6, settings=dataclasses.replace(cfg.settings, highways=0, lanes=0))
        assert not np.array_equal(batched(hmodel, inst, plain.policy_config(), 14)[0], want)  # (it acts)


@pytest.mark.parametrize("late", ["map", "goal", "never"])
def test_with_goal_bias_the_choice_waits_for_the_episodes_map_and_goal(model, late):
    """/map and the goals travel on their own topics and may come after the first observations (a
    race CI runs showed): the agents wait for them, then choose as the batched policy; if the map
    never comes they choose without the bias at the phase deadline (counted)."""
    inst = line_instance(3)
    cfg = AgentConfig(n_agents=3, phase_deadline_s=0.2, settings=Settings(goal_bias=1.0))
    clock = Clock()
    wire, cores = make_fleet(model, cfg, [[0, 1], [2]], clock)

    def goals():
        for i, core in cores.items():
            core.on_goal(*inst.goals[i], tick=0)

    def maps():
        for bus in wire.buses:
            bus.add_map(0, inst.grid)

    (maps if late == "goal" else goals)()  # the other input is there from the start
    env = BatchEnv([inst], max_steps=5)
    feed(env, cores, 0)
    wire.deliver()
    assert wire.commands == {} and all(c.phase == "inputs" for c in cores.values())
    if late == "never":
        clock.t = 0.25
        for bus in wire.buses:
            bus.poll(clock.t)
        want, _ = batched(model, inst, dataclasses.replace(cfg, settings=Settings()).policy_config(), 1)
    else:
        (maps if late == "map" else goals)()
        want, _ = batched(model, inst, cfg.policy_config(), 1)
    wire.deliver()
    assert [wire.commands[i].action_from(env.pos[0, i]) for i in range(3)] == want[0].tolist()
    total = sum((c.counters for c in cores.values()), start=__import__("collections").Counter())
    assert (total["timeout_inputs"], total["no_map"]) == ((3, 3) if late == "never" else (0, 0))


def test_a_lost_claim_times_out_and_its_agent_is_taken_to_stay(model):
    inst = line_instance(3)
    cfg = AgentConfig(n_agents=3, phase_deadline_s=0.2, settings=Settings(coordinate=True))
    clock = Clock()
    wire, cores = make_fleet(model, cfg, [[0, 1], [2]], clock)
    wire.block = {(2, "claim")}
    env = BatchEnv([inst], max_steps=5)
    feed(env, cores, 0)
    wire.deliver()
    assert sorted(wire.commands) == [2]  # 0 and 1 wait for agent 2's claim
    assert cores[0].phase == "claim" and cores[1].phase == "claim"
    clock.t = 0.25
    cores[0].bus.poll(clock.t)
    wire.deliver()
    assert sorted(wire.commands) == [0, 1, 2]
    assert cores[0].counters["timeout_claim"] == 1 and cores[1].counters["timeout_claim"] == 1
    assert cores[2].counters["timeout_claim"] == 0


def test_unstick_with_goals_that_arrive_after_the_first_observations(model):
    inst = random_instance(5, side=9, n=6, density=0.1)
    cfg = AgentConfig(n_agents=6, settings=Settings(unstick=2))
    want, _ = batched(model, inst, cfg.policy_config(), 14)
    got, cores, _ = run_ros_like(model, inst, cfg, [[0, 1, 2], [3, 4, 5]], 14, batch=True, goals_at=1)
    assert np.array_equal(got, want)
    assert sum(c.counters["unstick_moves"] for c in cores.values()) > 0  # the rule fired
    assert cores[0].goal == tuple(inst.goals[0])


def test_a_goal_stamped_before_the_episode_is_not_its_goal(model):
    clock = Clock()
    _, cores = make_fleet(model, AgentConfig(n_agents=2), [[0, 1]], clock)
    core = cores[0]
    env = BatchEnv([random_instance(6, side=6, n=2, density=0.0)], max_steps=8)
    core.on_goal(1, 1, tick=0)
    feed(env, cores, 0, episode=0)
    assert core.goal == (1, 1)
    feed(env, cores, 5, episode=1)  # a new episode starts at tick 5; its goal has not come yet
    assert core.goal is None and core.episode_floor == 0
    core.on_goal(2, 2, tick=5)
    assert core.goal == (2, 2) and core.policy.mh0 == abs(env.pos[0, 0] - 2).sum()


def test_batching_module_returns_each_agents_own_row(model):
    bm = BatchingModule(model.module)
    g = torch.Generator().manual_seed(1)
    obs = [(torch.rand(1, 4, 11, 11, generator=g) < 0.3).float() for _ in range(3)]
    gv = [torch.rand(1, 3, generator=g) for _ in range(3)]
    hs = [torch.rand(1, 32, generator=g) for _ in range(3)]
    cs = [torch.rand(1, 32, generator=g) for _ in range(3)]
    rows = bm.encode_many([(o[0].numpy(), v[0].numpy(), h, c) for o, v, h, c in zip(obs, gv, hs, cs)])
    assert bm.batched == 3
    with torch.inference_mode():
        for k in (2, 0, 1):
            want = model.module.encode(obs[k], gv[k], hs[k], cs[k])
            assert all(a.shape == b.shape and torch.allclose(a, b, atol=1e-5) for a, b in zip(rows[k], want))
        received = [torch.rand(model.message_size, generator=g).numpy() for _ in range(3)]
        logits = bm.act_many([(rows[k][0], received[k]) for k in range(3)])
        for k in range(3):
            want = model.module.act(rows[k][0], torch.from_numpy(received[k][None]))
            assert logits[k].shape == (1, 5) and torch.allclose(logits[k], want, atol=1e-5)

def test_beacon_priority_travels_unchanged():
    # The election ranks the raw float32 priority (a logit, or the heuristic's score <= 0).
    xs = np.random.default_rng(0).standard_normal(200).astype(np.float32) * 20
    for x in xs.tolist() + [0.0, -0.0, 1e-40, 3e38, -3e38]:
        b = Beacon(1, 2, 3, 4, "head", x)
        assert Beacon.from_msg(b.to_msg()).priority == np.float32(x)


def _one_tick(model, inst, cfg, split, mute=(), clock=None):
    clock = clock or Clock()
    wire, cores = make_fleet(model, cfg, split, clock)
    wire.mute = set(mute)
    env = BatchEnv([inst], max_steps=5)
    feed(env, {i: c for i, c in cores.items()}, 0)
    wire.deliver()
    return wire, cores, clock, env


def line_instance(n=3):
    """n agents in a row on an open 6x6 map, all in each other's view."""
    grid = np.zeros((6, 6), bool)
    starts = np.array([[0, k] for k in range(n)])
    goals = np.array([[5, 5 - k] for k in range(n)])
    return Instance(grid, starts, goals, name="line")


def test_dead_agent_deadline_fallback_then_silence(model):
    inst = line_instance(3)
    cfg = AgentConfig(n_agents=3, phase_deadline_s=0.2)
    wire, cores, clock, env = _one_tick(model, inst, cfg, [[0, 1], [2]], mute={2})
    assert sorted(wire.commands) == []  # 0 and 1 wait for agent 2's beacon
    clock.t = 0.25
    for c in (cores[0], cores[1]):
        c.bus.poll(clock.t)
    wire.deliver()
    assert sorted(wire.commands) == [0, 1]  # the fallback decided within the tick
    assert cores[0].counters["timeout_beacon"] == 1 and cores[1].counters["timeout_beacon"] == 1
    assert cores[0].silent == {(0, 2)}
    # Next tick: agent 2 (silent, still standing there) is not waited for.
    env.step(np.array([[0, 0, 0]]))
    wire.commands.clear()
    feed(env, {0: cores[0], 1: cores[1]}, 1)
    wire.deliver()
    assert sorted(wire.commands) == [0, 1]
    assert cores[0].counters["timeout_beacon"] == 1
    # It speaks again (restarted): heard again and waited for from then on.
    wire.mute.clear()
    env.step(np.array([[0, 0, 0]]))
    wire.commands.clear()
    feed(env, cores, 2)
    wire.deliver()
    assert sorted(wire.commands) == [0, 1, 2] and cores[0].silent == set()


def test_head_dies_members_recover_within_the_tick(model):
    inst = line_instance(3)
    cfg = AgentConfig(n_agents=3, phase_deadline_s=0.2)
    clock = Clock()
    wire, cores = make_fleet(model, cfg, [[0], [1], [2]], clock)
    env = BatchEnv([inst], max_steps=10)
    feed(env, cores, 0)
    wire.deliver()
    feed_tick = 1
    env.step(np.array([[wire.commands[i].action_from(env.pos[0, i]) for i in range(3)]]))
    head = next(i for i, c in cores.items() if c.policy.is_head)
    wire.mute = {head}
    wire.commands.clear()
    alive = {i: c for i, c in cores.items() if i != head}
    feed(env, alive, feed_tick)
    wire.deliver()
    clock.t += 0.25
    for c in alive.values():
        c.bus.poll(clock.t)
    wire.deliver()
    assert sorted(wire.commands) == sorted(alive)  # decided within the tick the head vanished
    for c in alive.values():
        assert c.counters["timeout_beacon"] == 1
        assert c.policy.state.head != head


def _bus_with_agent(model, n=3):
    cfg = AgentConfig(n_agents=n)
    wire, cores = make_fleet(model, cfg, [[0], [1, 2]], Clock())
    return wire, cores


def test_bad_messages_are_dropped_and_counted(model):
    inst = line_instance(3)
    cfg = AgentConfig(n_agents=3)
    wire, cores, clock, env = _one_tick(model, inst, cfg, [[0], [1, 2]])
    bus0, bus12 = cores[0].bus, cores[1].bus
    assert sorted(wire.commands) == [0, 1, 2] and not bus0.dropped
    # malformed: a beacon label on a cluster topic; a NaN message vector; unknown agent id
    bus0.receive("cluster", Beacon(1, 1, 0, 1, "member", 0.5).to_bytes())
    bad = ClusterMessage(1, 1, 1, np.zeros(model.message_size, np.float32)).to_msg()
    bad.data[0] = float("nan")
    bus0.receive("cluster", serialize_message(bad))
    bus0.receive("beacon", Beacon(7, 1, 0, 1, "member", 0.5).to_bytes())
    bus0.receive("cluster", ClusterMessage(1, 1, 1, np.zeros(3, np.float32)).to_bytes())  # wrong size
    assert bus0.dropped == {"malformed": 1, "nonfinite": 1, "unknown_agent": 1, "shape": 1}
    # spoofed: an id this process hosts (agent 0) that it did not send
    bus0.receive("beacon", Beacon(0, 1, 0, 0, "head", 0.9).to_bytes())
    assert bus0.dropped["spoofed"] == 1
    # late: tick 0 is over for every local agent once they are at tick 1
    env.step(np.array([[0, 0, 0]]))
    feed(env, cores, 1)
    bus0.receive("cast", Broadcast(2, 0, (0, 1, 2), np.zeros(model.message_size, np.float32)).to_bytes())
    assert bus0.dropped["late"] == 1
    # a second beacon of agent 1 at another cell in the same tick, and another id on its cell
    wire.deliver()
    bus0.receive("beacon", Beacon(1, 1, 3, 3, "member", 0.5).to_bytes())
    bus0.receive("beacon", Beacon(2, 2, 0, 1, "member", 0.5).to_bytes())  # fine: tick 2 buffered
    bus0.receive("beacon", Beacon(1, 2, 0, 1, "member", 0.5).to_bytes())  # cell (0, 1) claimed by 2
    assert bus0.dropped["spoofed"] == 3
    # a second cluster message of agent 1 in tick 1
    assert sorted(wire.commands) == [0, 1, 2] and 1 in bus0.buffers[1].cluster
    bus0.receive("cluster", ClusterMessage(1, 1, 1, np.ones(model.message_size, np.float32)).to_bytes())
    assert bus0.dropped["duplicate"] == 1
    assert not any(k.startswith("timeout") for c in cores.values() for k in c.counters)


def test_beacon_on_an_empty_cell_is_spoofed_for_the_agent(model):
    inst = line_instance(2)
    cfg = AgentConfig(n_agents=3, phase_deadline_s=0.2)
    wire, cores = make_fleet(model, cfg, [[0]], Clock())
    env = BatchEnv([inst], max_steps=5)
    feed(env, cores, 0)  # agent 0 waits for the agent at (0, 1)
    cores[0].bus.receive("beacon", Beacon(2, 0, 1, 1, "head", 0.7).to_bytes())  # nobody stands on (1, 1)
    assert cores[0].counters["spoofed"] == 1 and cores[0].peers == {}


def test_config_errors():
    with pytest.raises(AgentConfigError, match="id 5"):
        AgentConfig(id=5, n_agents=3)
    with pytest.raises(AgentConfigError, match="phase_deadline_s"):
        AgentConfig(phase_deadline_s=-1.0)
    with pytest.raises(AgentConfigError, match="priority"):
        AgentConfig(priority="loud")
    with pytest.raises(AgentConfigError, match="fov"):
        AgentConfig(fov=4)
    with pytest.raises(AgentConfigError, match="unknown step rules 'diagonal'"):
        AgentConfig(rules="diagonal")
    from pico_ros.sim_node import ConfigError, SimConfig
    with pytest.raises(ConfigError, match="rules must be one of pico, simultaneous, got 'diagonal'"):
        SimConfig(rules="diagonal")
    assert agent_config({"phase_deadline_s": 1, "rounds_per_step": 2}).phase_deadline_s == 1.0
    with pytest.raises(AgentConfigError, match="integer"):
        agent_config({"rounds_per_step": 1.5})
    # the settings: a preset, single settings over it, one clear line for a bad one
    cfg = agent_config({"preset": "fleet", "goal_bias": 2, "n_agents": 4})
    assert cfg.settings == dataclasses.replace(Settings(coordinate=True, unstick=10, yield_after=5, goal_bias=3.0,
                                                        make_way=True, learn_distance=True), goal_bias=2.0)
    assert cfg.preset == "fleet" and agent_config({}).settings == Settings()
    with pytest.raises(AgentConfigError, match="unknown preset 'fast'"):
        agent_config({"preset": "fast"})
    with pytest.raises(AgentConfigError, match="shield must be true or false"):
        agent_config({"shield": 1.0})
    with pytest.raises(AgentConfigError, match="make_way needs coordinate"):
        agent_config({"preset": "fleet", "coordinate": False})
    with pytest.raises(AgentConfigError, match="safe needs n_agents"):  # (a never-heard agent: tests/test_loss.py)
        agent_config({"preset": "fleet", "safe": True})
    assert agent_config({"preset": "fleet", "safe": True, "n_agents": 4}).safe


def test_split_ids_for_pico_run():
    from pico_ros.commands.run import split_ids

    assert split_ids(16, 2) == [list(range(8)), list(range(8, 16))]
    assert split_ids(8, 3) == [[0, 1, 2], [3, 4], [5, 6, 7]]
    assert split_ids(8, 0, 3) == [[0, 1, 2], [3, 4, 5], [6, 7]]
    assert split_ids(64, 1, 64) == [list(range(64))]
    assert split_ids(3, 8) == [[0], [1], [2]]  # never an empty process
    with pytest.raises(ValueError):
        split_ids(0, 2)


def _job(tmp_path, **kw):
    from pico_ros.commands.run import Job

    return Job(Path("m.map"), Path("m.scen"), 4, [[0, 1], [2, 3]], "model.pt", tmp_path, **kw)


def test_pico_run_gives_the_agents_every_setting_once_and_checks_them_first(tmp_path):
    from pico_ros.commands.run import agent_argv

    job = _job(tmp_path, preset="fleet",
               settings=Settings(coordinate=True, goal_bias=3.0, make_way=True, learn_distance=True, unstick=10))
    argv = agent_argv(job, 1, [2, 3])
    params = dict(a.split(":=", 1) for a in argv[argv.index("--ros-args") + 1:] if a != "-p")
    assert params["ids"] == "[2,3]" and params["stats_file"] == str(tmp_path / "agents1.json")
    assert (params["goal_bias"], params["learn_distance"], params["unstick"], params["shield"]) == \
        ("3.0", "true", "10", "false")
    assert argv.count("-p") == len(params)  # each once
    assert set(params) - {"ids", "stats_file"} == set(AGENT_PARAMETERS) - {"id"}
    assert (params["preset"], params["yield_after"]) == ("fleet", "0")  # every setting goes, overrides included
    with pytest.raises(ValueError, match="learn_distance needs goal_bias"):
        Settings(learn_distance=True)


def test_pico_run_lifelong_hands_each_agent_the_seed_pico_eval_gives_it(tmp_path):
    """A lifelong job with a random mode: each agent process gets draw_seeds for its ids, the
    seeds reset_draws takes from `pico eval --lifelong`'s Generator; the host checks them."""
    from models.policy import reset_draws
    from pico_ros.agent_host import _draw_seeds
    from pico_ros.commands.run import agent_argv
    from sim.lifelong import lifelong_rng
    from sim.settings import PRESETS

    job = _job(tmp_path, preset="warehouse", settings=PRESETS["warehouse"], lifelong=True, seed=5)
    want = reset_draws(PolicyConfig(settings=PRESETS["warehouse"]), lifelong_rng(5, 4), 1, 4)[1][0].tolist()
    def params_of(argv):
        return dict(a.split(":=", 1) for a in argv[argv.index("--ros-args") + 1:] if a != "-p")

    params = params_of(agent_argv(job, 1, [2, 3]))
    assert params["draw_seeds"] == f"[{want[2]},{want[3]}]" and params["draw_seed"] == "-1"
    fleet = _job(tmp_path, preset="fleet", settings=PRESETS["fleet"], lifelong=True)
    assert "draw_seeds" not in params_of(agent_argv(fleet, 0, [0, 1]))  # the fleet preset draws nothing
    one_shot = _job(tmp_path, preset="warehouse", settings=PRESETS["warehouse"])
    assert "draw_seeds" not in params_of(agent_argv(one_shot, 0, [0, 1]))  # one-shot agents: by their ids
    assert _draw_seeds([7, 9], [2, 3]) == {2: 7, 3: 9} and _draw_seeds(None, [2]) == {}
    for bad in ([7], [7, -1], [7, True]):
        with pytest.raises(AgentConfigError, match="draw_seeds must be 2 integers >= 0"):
            _draw_seeds(bad, [2, 3])
    with pytest.raises(AgentConfigError, match="draw_seed must be -1"):
        AgentConfig(draw_seed=-2)


def test_pico_run_refuses_a_bad_agent_setting_before_starting_anything(capsys):
    from pico_ros.cli import main

    assert main(["run", "--no-coordinate", "--quiet"]) == 2  # the default preset, fleet, with one setting off
    assert capsys.readouterr().err == "pico run: make_way needs coordinate (it reads the claims)\n"


def test_broadcast_from_a_non_head_is_spoofed(model):
    inst = line_instance(3)
    cfg = AgentConfig(n_agents=3)
    wire, cores, clock, env = _one_tick(model, inst, cfg, [[0], [1, 2]])
    env.step(np.array([[wire.commands[i].action_from(env.pos[0, i]) for i in range(3)]]))
    member = next(i for i in (1, 2) if not cores[i].policy.is_head)
    wire.commands.clear()
    feed(env, cores, 1)
    cores[0].bus.receive("cast", Broadcast(member, 1, (0, 1, 2), np.ones(model.message_size, np.float32)).to_bytes())
    wire.deliver()
    assert sorted(wire.commands) == [0, 1, 2]
    assert not cores[member].policy.is_head  # still a member at tick 1, so its "broadcast" is forged
    assert cores[0].counters["spoofed"] == 1


def test_bench_ros_protocol_smoke(tmp_path):
    """`pico bench ros --protocol` runs the agents' protocol in-process and reports CPU per tick."""
    from pico_ros.benchmark import protocol_cpu
    from sim.paths import benchmarks_dir

    torch.manual_seed(3)
    path = tmp_path / "tiny.pt"
    export(PicoNet(TINY).eval(), path, {"seed": 3, "data": "none (random init)"})
    map_path = benchmarks_dir() / "20x20/8agents_density0.1/id00.map"
    r = protocol_cpu(map_path, 8, 6, str(path))
    assert r["agents"] == 8 and r["ticks"] == 5
    assert 0 < r["cpu_ms_per_tick"]["p50"] <= r["cpu_ms_per_tick"]["p99"]
    # every tick: 8 states, 8 beacons, 8 cluster messages, one broadcast per head (>= 1), 8 commands;
    # the peer messages delivered locally (as in a one-process `pico run`), only the commands published
    assert r["messages_per_tick"] >= 33 and r["published_per_tick"] == 8


def test_bench_ros_protocol_against_another_file(tmp_path):
    """`pico bench ros --protocol --against FILE` times two agent protocols in turns in one
    process: against a copy of itself both act alike; against a protocol that acts otherwise
    (here: every agent stays) the digests differ."""
    import pico_ros.agent_protocol as ap
    from pico_ros.benchmark import protocol_ab
    from sim.paths import benchmarks_dir

    torch.manual_seed(3)
    path = tmp_path / "tiny.pt"
    export(PicoNet(TINY).eval(), path, {"seed": 3, "data": "none (random init)"})
    map_path = benchmarks_dir() / "20x20/8agents_density0.1/id00.map"
    src = open(ap.__file__).read()
    same = tmp_path / "same.py"
    same.write_text(src)
    r = protocol_ab(map_path, 8, 6, str(path), same)
    assert r["agents"] == 8 and r["ticks"] == 5 and r["this_ms_p50"] > 0 and r["against_ms_p50"] > 0
    assert r["actions_sha256"][0] == r["actions_sha256"][1]
    stays = tmp_path / "stays.py"
    old = "        self.last_action = chosen\n"
    assert src.count(old) == 1
    stays.write_text(src.replace(old, "        self.last_action = 0\n"))
    r = protocol_ab(map_path, 8, 6, str(path), stays)
    assert r["actions_sha256"][0] != r["actions_sha256"][1]


@pytest.mark.parametrize("ablation", ["no_messages", "random_priority", "no_network", "distance_moves"])
def test_the_ablations_run_in_the_protocol_as_batched(model, ablation):
    """Settings.ablation (models.ablation) through the agents' protocol, network batched by the
    hosts, == the batched policy, each agent drawing from its default Generator (seeded by its id)."""
    inst = random_instance(8, side=7, n=6, density=0.1)
    cfg = AgentConfig(n_agents=6, settings=Settings(coordinate=True, unstick=3, yield_after=1, goal_bias=1.0,
                                                    make_way=True, learn_distance=True, ablation=ablation))
    env = BatchEnv([inst], max_steps=16)
    pol = PicoPolicy(model, cfg.policy_config())
    rng = np.random.default_rng(0)
    pol.reset(env, rng)
    if pol.gens is not None:  # the agents' own defaults (AgentPolicy.reset without rng)
        pol.gens = np.array([[np.random.default_rng(i) for i in range(6)]], dtype=object)
    want = []
    for _ in range(16):
        want.append(pol.act(env, rng)[0])
        env.step(want[-1][None])
    got, cores, _ = run_ros_like(model, inst, cfg, [[0, 2, 4], [1, 3, 5]], 16, batch=True, goals_at=0)
    assert np.array_equal(got, np.stack(want))
    assert sum(c.counters["ticks"] for c in cores.values()) == 6 * 16


PUSHED = Settings(coordinate=True, unstick=3, yield_after=1, goal_bias=1.0, make_way=True, learn_distance=True, push=True)


@pytest.mark.parametrize("rules,split,crowd", [("simultaneous", [[0, 1, 2, 3, 4, 5]], 0),
                                               ("simultaneous", [[0, 2, 4], [1, 3, 5]], 0),
                                               ("pico", [[0], [1, 2], [3, 4, 5]], 0),
                                               ("simultaneous", [[0, 2, 4], [1, 3, 5]], 4)])
def test_push_equals_batched_policy(model, rules, split, crowd):
    """Settings.push through the protocol (decide -> Push -> PIBT over the pushes in view -> claim ->
    settle) == the batched policy's sim.push.plan, and PIBT did change claims (with push_crowd,
    only where the agent sees that many others)."""
    inst = random_instance(8, side=7, n=6, density=0.1)
    cfg = AgentConfig(n_agents=6, settings=dataclasses.replace(PUSHED, push_crowd=crowd), rules=rules)
    want, _ = batched(model, inst, cfg.policy_config(), 16)
    unpushed = AgentConfig(n_agents=6, settings=dataclasses.replace(PUSHED, push=False), rules=rules)
    assert not np.array_equal(batched(model, inst, unpushed.policy_config(), 16)[0], want)  # push acts here
    got, cores, _ = run_ros_like(model, inst, cfg, split, 16, batch=len(split) > 1, goals_at=0, rules=rules)
    assert np.array_equal(got, want)
    total = sum((c.counters for c in cores.values()), start=__import__("collections").Counter())
    assert total["ticks"] == 6 * 16 and all(len(c.latency["push"]) == 16 for c in cores.values())
    assert not any(k.startswith("timeout") or k in ("spoofed", "no_map", "no_map_push", "abandoned") for k in total)
    for bus in {id(c.bus): c.bus for c in cores.values()}.values():
        assert not bus.dropped


def _pushing_fleet(model, inst, clock, block=()):
    cfg = AgentConfig(n_agents=inst.n_agents, phase_deadline_s=0.2, settings=PUSHED)
    wire, cores = make_fleet(model, cfg, [[0, 1], [2]], clock)
    wire.block = set(block)
    for bus in wire.buses:
        bus.add_map(0, inst.grid)
    for i, core in cores.items():
        core.on_goal(*inst.goals[i], tick=0)
    return wire, cores


def test_a_missing_push_is_a_staying_agent_and_counted(model):
    inst = line_instance(3)
    clock = Clock()
    wire, cores = _pushing_fleet(model, inst, clock, block={(2, "push")})
    planned = {}
    for i in (0, 1):
        plan = cores[i].policy.plan
        cores[i].policy.plan = lambda pushes, i=i, plan=plan: planned.setdefault(i, list(pushes)) and plan(pushes)
    env = BatchEnv([inst], max_steps=5)
    feed(env, cores, 0)
    wire.deliver()
    assert wire.commands == {} and cores[0].phase == cores[1].phase == "push" and cores[2].phase == "claim"
    clock.t = 0.25
    cores[0].bus.poll(clock.t)
    wire.deliver()
    assert sorted(wire.commands) == [0, 1, 2]
    assert [cores[i].counters["timeout_push"] for i in range(3)] == [1, 1, 0]
    beacon = cores[0].bus.buffers[0].beacons[2][0]
    for i in (0, 1):  # agent 2: its beacon's cell and priority, staying only, on its goal (0)
        assert [p for p in planned[i] if p[0] == 2] == [(2, 0, 2, (0.0, -np.inf, -np.inf, -np.inf, -np.inf),
                                                         beacon.priority, 0)]
        assert sorted(p[0] for p in planned[i]) == [0, 1, 2]


def test_a_malformed_or_spoofed_push_is_dropped_and_counted(model):
    from pico_msgs_py import Push

    inst = line_instance(3)
    clock = Clock()
    wire, cores = _pushing_fleet(model, inst, clock)
    env = BatchEnv([inst], max_steps=5)
    feed(env, cores, 0)
    wire.deliver()
    assert sorted(wire.commands) == [0, 1, 2]
    bus0 = cores[0].bus
    assert not bus0.dropped and bus0.counts.as_dict()["received"]["/pico/pushes"] == \
        {"accepted": 1, "own": 2, "dropped": {}}
    env.step(np.array([[0, 0, 0]]))
    wire.commands.clear()
    wire.block = {(2, "push")}  # its real one never comes: the forged ones below are all there is
    feed(env, cores, 1)
    wire.deliver()
    assert cores[0].phase == cores[1].phase == "push"
    for bad in (1, 0):  # a NaN, a +inf score
        msg = Push(2, 1, 0, 2, 0, np.zeros(5), 0.5).to_msg()
        msg.data[bad] = float("nan") if bad else float("inf")
        bus0.receive("push", serialize_message(msg))
    assert bus0.dropped == {"nonfinite": 2} and cores[0].phase == "push"
    bus0.receive("push", Push(2, 1, 3, 3, 0, np.zeros(5), 0.5).to_bytes())  # agent 2 stands on (0, 2)
    wire.deliver()
    assert sorted(wire.commands) == [0, 1, 2]
    assert bus0.counts.as_dict()["received"]["/pico/pushes"] == {"accepted": 2, "own": 4, "dropped": {"nonfinite": 2}}
    for i in (0, 1):  # taken as staying, not waited for longer
        assert (cores[i].counters["spoofed"], cores[i].counters["timeout_push"]) == (1, 0)


def test_a_command_sent_before_its_writer_matched_is_held_and_sent_once_matched():
    """The sim starts when its reader has matched an agent's cmd writer; the writer may match the
    reader later, and a volatile sample sent in between is lost. The node holds the newest command
    until its writer has a reader (the router's poll timer flushes it), then sends it at once."""
    from collections import Counter
    from types import SimpleNamespace

    from pico_ros.agent_node import AgentNode

    class Writer:
        readers, sent = 0, []

        def get_subscription_count(self):
            return self.readers

        def publish(self, msg):
            self.sent.append(msg)

    node = object.__new__(AgentNode)
    node.core, node.held_cmd, node.pub_cmd = SimpleNamespace(counters=Counter()), None, Writer()
    node.flush_cmd()  # nothing held: nothing sent
    assert node.publish("cmd", b"tick0") and node.publish("cmd", b"tick1")
    node.flush_cmd()  # still no reader: held
    assert node.pub_cmd.sent == [] and node.held_cmd == b"tick1" and node.core.counters["cmd_held"] == 2
    node.pub_cmd.readers = 1
    node.flush_cmd()
    node.flush_cmd()
    assert node.pub_cmd.sent == [b"tick1"] and node.held_cmd is None
    assert node.publish("cmd", b"tick2") and node.pub_cmd.sent == [b"tick1", b"tick2"]
