"""The agent protocol with a fleet key, without ROS (issue 14): sealed messages between two
processes give the batched policy's actions; forged, replayed, foreign, out-of-window and broken
messages are dropped and counted exactly, by topic and reason; a map of another size is refused
and the held one stays."""
from __future__ import annotations

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Float32MultiArray

from pico_msgs_py import Beacon, Command, Observation, auth, cdr
from pico_ros.agent_protocol import AgentCore, PeerBus
from pico_ros.params import AgentConfig
from sim.env import BatchEnv
from test_agent_node import Clock, batched, model, random_instance  # noqa: F401

KEY = bytes(range(32))


def sealed_fleet(model, cfg, split, clock):
    """Processes (PeerBus) with the fleet key over an in-memory wire; commands checked as the sim does."""
    from models.policy import AgentPolicy

    sim = auth.Verifier(KEY)
    wire = {"queue": [], "commands": {}, "buses": []}

    def publish(agent_id, kind, raw):
        if kind == "cmd":
            topic = f"/agv_{agent_id}/cmd"
            _, m = sim.open(cdr.read_multiarray(raw, "u1"), topic, {str(agent_id)})
            wire["commands"][agent_id] = Command.from_msg(m)
        else:
            wire["queue"].append((kind, raw))

    cores = {}
    for ids in split:
        bus = PeerBus(cfg, model.message_size, publish, key=KEY)
        bus.clock = clock
        wire["buses"].append(bus)
        for i in ids:
            c = AgentConfig(n_agents=cfg.n_agents, id=i)
            cores[i] = bus.agents[i] = AgentCore(c, AgentPolicy(model, i, c.policy_config()), bus, clock)
    return wire, cores


def deliver(wire):
    while wire["queue"]:
        kind, raw = wire["queue"].pop(0)
        for bus in wire["buses"]:
            bus.receive(kind, raw)


def test_sealed_protocol_equals_batched_and_forgeries_are_counted(model):
    inst = random_instance(3, side=9, n=6, density=0.1)
    cfg = AgentConfig(n_agents=6)
    steps = 6
    want, _ = batched(model, inst, cfg.policy_config(), steps)
    wire, cores = sealed_fleet(model, cfg, [[0, 2, 4], [1, 3, 5]], Clock())
    env = BatchEnv([inst], max_steps=steps)
    seen = []
    for t in range(steps):
        wire["commands"].clear()
        obs, gv = env.observe()
        for i, core in sorted(cores.items()):
            r, c = env.pos[0, i].tolist()
            core.bus.observation(core, Observation(i, 0, t, r, c, obs[0, i], gv[0, i]))
        seen += [raw for kind, raw in wire["queue"] if kind == "beacon"]
        deliver(wire)
        a = np.array([wire["commands"][i].action_from(env.pos[0, i]) for i in range(6)])
        assert np.array_equal(a, want[t]), t
        env.step(a[None])
    bus0, bus1 = wire["buses"]
    sent = {k: bus0.counts.sent[k] + bus1.counts.sent[k] for k in ("/pico/beacons", "/pico/cluster")}
    assert bus0.counts.as_dict()["received"]["/pico/beacons"] == {
        "accepted": bus1.counts.sent["/pico/beacons"], "own": bus0.counts.sent["/pico/beacons"], "dropped": {}}
    assert sent["/pico/beacons"] == 6 * steps

    # Forgeries at process 0 (agents 0, 2, 4) during tick `steps - 1`.
    real = next(r for r in reversed(seen) if b"agent=1 " in r)  # agent 1's last beacon (process 1's)
    m = cdr.read_multiarray(real)
    env_label, sender, seq, _ = auth.split_trailer(m.layout.dim[0].label)
    b = Beacon.from_msg(cdr.MultiArray(cdr.Layout((cdr.Dim(env_label, 1, 1), *m.layout.dim[1:]), 0), m.data))

    def beacon(**kw):
        return Beacon(**{**dict(agent=b.agent, tick=b.tick, row=b.row, col=b.col, role=b.role,
                                priority=b.priority, waiting=b.waiting), **kw}).to_bytes()

    topic = "/pico/beacons"
    insider = auth.Signer(KEY, "1", start=seq + 10**6)  # with the key: checks below the seal
    forged = [
        (beacon(), "no_tag"),
        (auth.Signer(bytes(32), "1").seal_bytes(beacon(), topic), "bad_tag"),
        (auth.Signer(KEY, "9").seal_bytes(beacon(agent=9), topic), "foreign_sender"),  # not in a fleet of 6
        (real, "replay"),
        (real[:-6], "malformed"),
        (auth.Signer(KEY, "2").seal_bytes(beacon(agent=2), topic), "spoofed"),        # one of process 0's own ids
        (auth.Signer(KEY, "3").seal_bytes(beacon(), topic), "spoofed"),               # sealed by 3, says agent 1
        (insider.seal_bytes(beacon(tick=b.tick + 100), topic), "future"),
        (insider.seal_bytes(beacon(tick=b.tick - 3), topic), "late"),                  # a slow peer's
        (insider.seal_bytes(beacon(tick=0), topic), "stale"),                           # a replay's (b.tick is 5)
        (insider.seal_bytes(beacon(row=40), topic), "range"),                         # off the 9x9 map
        (insider.seal_bytes(beacon(), topic), "duplicate"),                           # its real one is in
    ]
    before = bus0.counts.as_dict()["received"][topic]
    bus0.map_book.shape = (9, 9)
    for raw, _ in forged:
        bus0.receive("beacon", raw)
    after = bus0.counts.as_dict()["received"][topic]
    want_drops = {}
    for _, why in forged:
        want_drops[why] = want_drops.get(why, 0) + 1
    assert after["accepted"] == before["accepted"] and after["own"] == before["own"]
    assert after["dropped"] == want_drops


def test_a_map_of_another_size_is_refused_and_the_held_one_stays(model):
    bus = PeerBus(AgentConfig(n_agents=2), 8, lambda *a: None)
    grid = np.zeros((9, 9), bool)
    assert bus.add_map(0, grid) is None
    assert bus.add_map(0, np.zeros((5, 5), bool)) == "shape"
    assert bus.add_map(3, np.ones((9, 9), bool)) is None and bus.map_at(3) is not grid
    assert bus.add_map(2, grid) == "stale" and bus.map_at(2) is grid


def test_sealed_perception_equals_batched_and_forged_ticks_and_states_are_counted(model):
    """Perception (pico.tick/1 from the sim, pico.state/1 between the agents) with the fleet key:
    the batched policy's actions; a tick is taken only sealed by the sim, for this agent, on the
    map and inside the tick window; a state only sealed by its own agent; every drop counted."""
    from pico_msgs_py import State, TickPose

    inst = random_instance(11, side=14, n=8, density=0.15)
    cfg = AgentConfig(n_agents=8)
    steps = 8
    want, _ = batched(model, inst, cfg.policy_config(), steps)
    wire, cores = sealed_fleet(model, cfg, [[0, 2, 4, 6], [1, 3, 5, 7]], Clock())
    for bus in wire["buses"]:
        bus.add_map(0, inst.grid)
    for i, core in cores.items():
        core.on_goal(*inst.goals[i], tick=0)
    sim = auth.Signer(KEY, auth.SIM)
    env = BatchEnv([inst], max_steps=steps)
    states, ticks = [], {}
    for t in range(steps):
        wire["commands"].clear()
        for i, core in sorted(cores.items()):
            r, c = env.pos[0, i].tolist()
            ticks[i] = sim.seal_bytes(TickPose(i, 0, t, r, c).to_bytes(), f"/agv_{i}/tick")
            assert core.bus.receive_tick(core, ticks[i], f"/agv_{i}/tick") is None
            states += [raw for kind, raw in wire["queue"] if kind == "state"]
            deliver(wire)
        a = np.array([wire["commands"][i].action_from(env.pos[0, i]) for i in range(8)])
        assert np.array_equal(a, want[t]), t
        env.step(a[None])
    bus0, bus1 = wire["buses"]
    assert bus0.counts.as_dict()["received"]["/pico/states"] == {
        "accepted": bus1.counts.sent["/pico/states"], "own": bus0.counts.sent["/pico/states"], "dropped": {}}
    assert bus0.counts.sent["/pico/states"] + bus1.counts.sent["/pico/states"] == 8 * steps
    assert not any(k.startswith("timeout") for c in cores.values() for k in c.counters)

    # Forged ticks for agent 0 (process 0), at tick steps - 1.
    topic, core = "/agv_0/tick", cores[0]
    r, c = env.pos[0, 0].tolist()

    def tick(**kw):
        return TickPose(**{**dict(agent=0, episode=0, tick=steps - 1, row=r, col=c), **kw}).to_bytes()

    forged = [
        (tick(), "no_tag"),
        (auth.Signer(bytes(32), auth.SIM).seal_bytes(tick(), topic), "bad_tag"),
        (auth.Signer(KEY, "0").seal_bytes(tick(), topic), "foreign_sender"),  # an agent may not send ticks
        (ticks[0], "replay"),
        (ticks[0][:-6], "malformed"),
        (sim.seal_bytes(tick(agent=1), topic), "spoofed"),                  # agent 1's tick on agent 0's topic
        (sim.seal_bytes(tick(tick=steps + 100), topic), "future"),          # outside the tick window
        (sim.seal_bytes(tick(tick=steps - 2), topic), "stale"),
        (sim.seal_bytes(tick(row=40), topic), "range"),                     # off the 14x14 map
    ]
    before = bus0.counts.as_dict()["received"][topic]
    assert before == {"accepted": steps, "own": 0, "dropped": {}}
    for raw, why in forged:
        assert bus0.receive_tick(core, raw, topic) == why
    after = bus0.counts.as_dict()["received"][topic]
    assert after == {"accepted": steps, "own": 0, "dropped": {why: 1 for _, why in forged}}
    assert core.tick == steps - 1 and {k: v for k, v in core.counters.items() if k.startswith("tick_")} == {
        f"tick_{why}": 1 for _, why in forged}

    # Forged states at process 0 (agents 0, 2, 4, 6), at tick steps - 1.
    real = next(s for s in reversed(states) if b"agent=1 " in s)  # agent 1's last state (process 1's)
    m = cdr.read_multiarray(real)
    env_label, sender, seq, _ = auth.split_trailer(m.layout.dim[0].label)
    st = State.from_msg(cdr.MultiArray(cdr.Layout((cdr.Dim(env_label, 1, m.layout.dim[0].stride), *m.layout.dim[1:]),
                                                  0), m.data))
    assert (st.agent, st.tick) == (1, steps - 1)

    def state(**kw):
        f = dict(agent=st.agent, episode=st.episode, tick=st.tick, row=st.row, col=st.col, goal_row=st.goal_row,
                 goal_col=st.goal_col)
        return State(**{**f, **kw}).to_bytes()

    topic = "/pico/states"
    insider = auth.Signer(KEY, "1", start=seq + 10**6)
    forged = [
        (state(), "no_tag"),
        (auth.Signer(bytes(32), "1").seal_bytes(state(), topic), "bad_tag"),
        (auth.Signer(KEY, "9").seal_bytes(state(agent=9), topic), "foreign_sender"),  # not in a fleet of 8
        (auth.Signer(KEY, auth.SIM).seal_bytes(state(), topic), "foreign_sender"),    # the sim sends no states
        (real, "replay"),
        (real[:-6], "malformed"),
        (auth.Signer(KEY, "2").seal_bytes(state(agent=2), topic), "spoofed"),         # one of process 0's own ids
        (auth.Signer(KEY, "3").seal_bytes(state(), topic), "spoofed"),                # sealed by 3, says agent 1
        (insider.seal_bytes(state(tick=st.tick + 100), topic), "future"),
        (insider.seal_bytes(state(tick=st.tick - 3), topic), "late"),
        (insider.seal_bytes(state(tick=0), topic), "stale"),
        (insider.seal_bytes(state(row=40), topic), "range"),                          # off the 14x14 map
        (insider.seal_bytes(state(), topic), "duplicate"),                            # its real one is in
    ]
    before = bus0.counts.as_dict()["received"][topic]
    for raw, _ in forged:
        bus0.receive("state", raw)
    after = bus0.counts.as_dict()["received"][topic]
    want_drops = {}
    for _, why in forged:
        want_drops[why] = want_drops.get(why, 0) + 1
    assert after["accepted"] == before["accepted"] and after["own"] == before["own"]
    assert after["dropped"] == want_drops
    assert all(c.known.get(1, ((st.row, st.col),))[0] == (st.row, st.col) for c in cores.values() if c.id != 1)


def test_a_forged_tick_in_the_window_cannot_silence_the_agent(model):
    """An insider's tick 50 (sealed by the sim's key, inside the window) is taken; the sim's real
    ticks after it are stale, until three in a row bring the agent back to the sim's clock
    (pico_ros.intake.TickGate), where it perceives and commands again."""
    from pico_msgs_py import TickPose

    inst = random_instance(5, side=9, n=1, density=0.1)
    cfg = AgentConfig(n_agents=1)
    wire, cores = sealed_fleet(model, cfg, [[0]], Clock())
    bus, core = wire["buses"][0], cores[0]
    bus.add_map(0, inst.grid)
    core.on_goal(*inst.goals[0], tick=0)
    sim, topic = auth.Signer(KEY, auth.SIM), "/agv_0/tick"
    r, c = inst.starts[0].tolist()

    def tick(t):
        wire["commands"].clear()
        why = bus.receive_tick(core, sim.seal_bytes(TickPose(0, 0, t, r, c).to_bytes(), topic), topic)
        deliver(wire)
        return why, (wire["commands"][0].tick if 0 in wire["commands"] else None)

    assert [tick(t) for t in range(3)] == [(None, 0), (None, 1), (None, 2)]
    assert tick(50) == (None, 50)                                       # the forgery, inside the window
    assert [tick(t) for t in (3, 4)] == [("stale", None), ("stale", None)]
    assert tick(5) == (None, 5)                                         # third in a row: resynchronised
    assert tick(6) == (None, 6)
    assert core.gate.resyncs == 1 and core.counters["tick_stale"] == 2
    assert bus.counts.as_dict()["received"][topic] == {"accepted": 6, "own": 0, "dropped": {"stale": 2}}
