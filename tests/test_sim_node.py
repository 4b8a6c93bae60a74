"""The sim node with real ROS: a tiny instance, a scripted fake agent in the test process."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

from conftest_ros import python_node_argv, ros_context, ros_domain, ros_environ, ros_launch, ros_probe  # noqa: F401
from pico_ros import env as ros_env_mod
from pico_ros.params import coerce
from pico_ros.sim_node import ConfigError, SimConfig

# --- environment defaults -------------------------------------------------------------------


def test_ros_env_defaults_to_localhost_and_a_domain_of_our_own():
    assert ros_env_mod.domain_for_pid(0) == 1 and ros_env_mod.domain_for_pid(100) == 101
    assert ros_env_mod.domain_for_pid(101) == 1
    env = ros_env_mod.ros_env(environ={})
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert 1 <= int(env["ROS_DOMAIN_ID"]) <= 101
    assert ros_env_mod.ros_env(7, environ={})["ROS_DOMAIN_ID"] == "7"
    # A parent's domain is inherited, so children of `pico run` share one.
    assert ros_env_mod.ros_env(environ={"ROS_DOMAIN_ID": "42"})["ROS_DOMAIN_ID"] == "42"


def test_ros_env_fleet_mode_keeps_ros_defaults():
    assert ros_env_mod.ros_env(environ={"PICO_ROS_FLEET": "1"}) == {}
    assert ros_env_mod.ros_env(5, environ={"PICO_ROS_FLEET": "1"}) == {"ROS_DOMAIN_ID": "5"}


def test_ros_env_rejects_a_bad_domain():
    with pytest.raises(ros_env_mod.RosEnvError, match="integer"):
        ros_env_mod.ros_env(environ={"ROS_DOMAIN_ID": "abc"})
    with pytest.raises(ros_env_mod.RosEnvError, match="0..232"):
        ros_env_mod.ros_env(300, environ={})


def test_child_env_drops_localhost_only_and_dds_profiles(ros_domain):
    env = ros_env_mod.child_env(ros_domain, {"ROS_LOCALHOST_ONLY": "1", "PATH": "/bin",
                                             "FASTDDS_DEFAULT_PROFILES_FILE": "/tmp/p.xml",
                                             "FASTRTPS_DEFAULT_PROFILES_FILE": "/tmp/p.xml"})
    assert not set(ros_env_mod.DROPPED_LOCAL) & set(env) and env["PATH"] == "/bin"
    assert env["ROS_DOMAIN_ID"] == str(ros_domain)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    # a real fleet keeps its profile
    fleet = ros_env_mod.child_env(None, {"PICO_ROS_FLEET": "1", "FASTDDS_DEFAULT_PROFILES_FILE": "/tmp/p.xml"})
    assert fleet["FASTDDS_DEFAULT_PROFILES_FILE"] == "/tmp/p.xml"


# --- configuration --------------------------------------------------------------------------


def test_config_coercion_and_errors():
    cfg = coerce(SimConfig, {"density": 0, "episodes": 3.0, "record_paths": False})
    assert (cfg.density, cfg.episodes, cfg.record_paths) == (0.0, 3, False)
    for bad, match in [({"episodes": 1.5}, "integer"), ({"density": "x"}, "number"),
                       ({"map": "a.map"}, "map and scen"), ({"fov": 10}, "odd"),
                       ({"executor": "multi"}, "executor"), ({"record_paths": 1}, "true or false"),
                       ({"max_working": 0.2}, "max_working is for lifelong runs"),
                       ({"swap_tasks": True}, "swap_tasks is for lifelong runs"),
                       ({"redispatch": True}, "redispatch is for lifelong runs"),
                       ({"lifelong": True, "map": "a.map", "scen": "a.scen", "agents": 2, "max_working": 1.5},
                        r"max_working must be a number from 0 to 1 \(a fraction of the free cells\), got 1.5"),
                       ({"lifelong": True, "map": "a.map", "scen": "a.scen", "agents": 2, "max_working": float("nan")},
                        "got nan")]:
        with pytest.raises(ConfigError, match=match):
            coerce(SimConfig, bad, ConfigError)


# --- commands: bad ones are dropped and counted, in-process -----------------------------------


def test_bad_commands_are_dropped_and_counted(ros_context):
    from std_msgs.msg import UInt8MultiArray

    from pico_msgs_py import Command
    from pico_ros.sim_node import SimNode

    sim = SimNode(context=ros_context, overrides={"agents": 2, "size": 5, "start_timeout_s": 0.0})
    try:
        sim.tick, sim.collecting = 3, True
        sim.cells[:] = [[2, 2], [2, 2]]  # a command names the next cell: east of (2, 2) is (2, 3)
        cb0, cb1 = sim._command_cb(0), sim._command_cb(1)
        cb0(Command(1, 3, 2, 3).to_msg())               # agent 1's id on agent 0's topic
        cb0(Command(0, 2, 2, 3).to_msg())               # last tick's: late
        cb0(Command(0, 0, 2, 3).to_msg())               # 3 behind: still late (a slow agent or link)
        cb1(Command(1, 4, 2, 1).to_msg())               # the next tick's: future
        cb0(UInt8MultiArray(data=[1]))                  # no envelope
        cb0(Command(5, 3, 2, 3).to_msg())               # no such agent
        bad_cell = Command(0, 3, 2, 3).to_msg()
        bad_cell.layout.dim[0].label = "pico.cmd/2 agent=0 tick=3 row=-2 col=3"
        cb0(bad_cell)
        cb0(None)                                       # not even a message
        cb0(Command(0, 3, 2, 3).to_msg())               # good: east
        cb0(Command(0, 3, 1, 2).to_msg())               # second for the same tick
        cb1(Command(1, 3, 0, 0).to_msg())               # not next to its cell: taken, refused (it stays)
        assert sim.pending.tolist() == [1, 0]
        assert sim.refused.tolist() == [0, 1] and sim.why == ["none", "non_adjacent"]
        sim.collecting = False
        cb1(Command(1, 3, 2, 1).to_msg())               # after the deadline: late
        assert dict(sim.dropped) == {"spoofed": 1, "late": 3, "future": 1, "malformed": 1, "unknown_agent": 1,
                                     "range": 1, "error": 1, "duplicate": 1}
        assert sim.pending.tolist() == [1, 0]
        sim.tick, sim.collecting, sim.pending[:] = 8, True, -1
        cb0(Command(0, 3, 2, 3).to_msg())               # 5 ticks behind: stale (a replay, a lost clock)
        assert sim.dropped["stale"] == 1 and sim.pending.tolist() == [-1, -1]
        sim.tick, sim.collecting, sim.pending[:] = 4, True, -1
        cb1(Command(1, 4, 1000, 2).to_msg())           # far off the map: refused, it stays
        cb0(Command(0, 4, 2, 1).to_msg())              # west: taken
        assert sim.pending.tolist() == [3, 0] and sim.refused.tolist() == [0, 2] and sim.why[1] == "off_map"
    finally:
        sim.destroy()


def test_commands_are_authenticated_and_every_message_counted(ros_context, tmp_path):
    """With a fleet key, a command for an AGV is accepted only sealed by that AGV's agent; every
    message received is counted once under its topic (issue 14), raw bytes included."""
    from pico_msgs_py import Command, auth
    from pico_msgs_py.cdr import read_multiarray
    from pico_ros.sim_node import SimNode

    key_file = auth.new_key_file(tmp_path / "fleet.key")
    key = auth.load_key(key_file)
    sim = SimNode(context=ros_context, overrides={"agents": 2, "size": 5, "start_timeout_s": 0.0,
                                                  "fleet_key_file": str(key_file)})
    try:
        sim.tick, sim.collecting = 3, True
        sim.cells[:] = [[2, 2], [2, 2]]
        cb0 = sim._command_cb(0)
        a0, a1 = auth.Signer(key, "0", start=10), auth.Signer(key, "1")
        seal = lambda s, cmd, topic="/agv_0/cmd": s.seal_bytes(cmd.to_bytes(), topic, "u1")
        good = seal(a0, Command(0, 3, 2, 3))
        cb0(Command(0, 3, 1, 2).to_bytes())                      # unsealed
        cb0(seal(a1, Command(0, 3, 1, 2)))                       # agent 1 commanding agent 0
        cb0(seal(auth.Signer(bytes(32), "0"), Command(0, 3, 1, 2)))  # another key
        cb0(b"\x00\x01\x00\x00\xff\xff")                          # not a MultiArray at all
        cb0(good)                                                # accepted
        cb0(good)                                                # replayed
        cb0(seal(a0, Command(0, 3, 1, 2)))                       # a second one for the tick
        assert sim.pending.tolist() == [1, -1]
        assert sim.counts.as_dict()["received"] == {"/agv_0/cmd": {"accepted": 1, "own": 0, "dropped": {
            "bad_tag": 1, "duplicate": 1, "foreign_sender": 1, "malformed": 1, "no_tag": 1, "replay": 1}}}
        assert sum(sim.dropped.values()) == 6
        # the sim's ticks (and its debug observations) go out sealed by "sim", each counted sent
        from pico_msgs_py import GridFrame, TickPose
        from sim.env import BatchEnv

        sim.frame = GridFrame(5, 5)
        sent, ticks = [], []
        sim.pub_obs = [type("P", (), {"publish": lambda self, m: sent.append(m)})() for _ in range(2)]
        sim.pub_tick = [type("P", (), {"publish": lambda self, m: ticks.append(m)})() for _ in range(2)]
        env = BatchEnv([sim.instances[0]], max_steps=4)
        sim._publish_state(env)
        ver = auth.Verifier(key)
        assert [ver.open(read_multiarray(m), f"/agv_{i}/obs", {"sim"})[0] for i, m in enumerate(sent)] == ["sim", "sim"]
        opened = [ver.open(read_multiarray(m), f"/agv_{i}/tick", {"sim"}) for i, m in enumerate(ticks)]
        assert [who for who, _ in opened] == ["sim", "sim"]
        assert [(tp.agent, tp.tick, (tp.row, tp.col)) for tp in (TickPose.from_msg(m) for _, m in opened)] == [
            (i, 3, tuple(env.pos[0, i].tolist())) for i in range(2)]
        with pytest.raises(auth.AuthError) as e:  # each tick once
            ver.open(read_multiarray(ticks[0]), "/agv_0/tick", {"sim"})
        assert e.value.reason == "replay"
        assert sim.counts.sent == {"/agv_0/obs": 1, "/agv_1/obs": 1, "/agv_0/tick": 1, "/agv_1/tick": 1,
                                   "/agv_0/exec": 1, "/agv_1/exec": 1}
    finally:
        sim.destroy()

    with pytest.raises(ValueError, match="hex digits"):
        (tmp_path / "bad.key").write_text("nope")
        SimNode(context=ros_context, overrides={"agents": 2, "size": 5, "fleet_key_file": str(tmp_path / "bad.key")})


def test_shield_mode_takes_intents_and_chooses_the_joint_action(ros_context):
    from pico_msgs_py import Command, Intent
    from pico_ros.sim_node import SimNode
    from sim.env import BatchEnv
    from sim.pibt import Shield

    sim = SimNode(context=ros_context, overrides={"agents": 2, "size": 5, "start_timeout_s": 0.0,
                                                  "cmd_deadline_s": 0.0, "shield": True, "shield_beta": 0.5})
    try:
        assert [s.topic_name for s in sim.sub_cmd] == ["/agv_0/intent", "/agv_1/intent"]
        inst = sim.instances[0]
        env = BatchEnv([inst], max_steps=8)
        sim.shield = Shield(sim.cfg.shield_config())
        sim.shield.reset(inst.grid[None], inst.goals[None])
        sim.tick, sim.collecting = 3, True
        cb0 = sim._command_cb(0, Intent)
        logits = np.array([0.0, 5.0, 4.0, 3.0, 2.0])
        cb0(Command(0, 3, 2, 3).to_msg())                       # a command: not an intent
        nan = Intent(0, 3, logits, 0.5, False).to_msg()
        nan.data = [float("nan")] * 7
        cb0(nan)
        cb0(Intent(1, 3, logits, 0.5, False).to_msg())          # agent 1's on agent 0's topic
        cb0(Intent(0, 3, logits, 0.5, False).to_msg())          # good; agent 1 sends nothing
        assert dict(sim.dropped) == {"malformed": 1, "nonfinite": 1, "spoofed": 1}
        actions, missing = sim._collect(env)
        assert missing == 1 and actions[1] == 0                  # a silent agent stays
        ref = Shield(sim.cfg.shield_config())
        ref.reset(inst.grid[None], inst.goals[None])
        silent = np.array([0.0, -np.inf, -np.inf, -np.inf, -np.inf])
        want = ref.actions(env.pos, np.stack([logits, silent])[None], np.array([[0.5, 0.0]]),
                           np.zeros((1, 2), bool))[0]
        assert actions.tolist() == want.tolist()
        assert sim.intents == [None, None]                      # cleared for the next tick
    finally:
        sim.destroy()

    with pytest.raises(ConfigError, match="shield_beta"):
        coerce(SimConfig, {"shield_beta": -1.0}, ConfigError)


# --- the node end to end ----------------------------------------------------------------------

MAP = "type octile\nheight 4\nwidth 4\nmap\n....\n.@..\n....\n....\n"
# Agent 0: (0,0) -> (0,3). Agent 1: (2,0) -> (2,3), detouring north into the obstacle once.
SCEN = ("version 1\n"
        "0\ttiny.map\t4\t4\t0\t0\t3\t0\t3\n"
        "0\ttiny.map\t4\t4\t0\t2\t3\t2\t3\n")
E, S, W, N, STAY = 1, 2, 3, 4, 0
SCRIPT = {0: [E, E, E], 1: [N, E, STAY, S, E, E, E]}
SKIP = (0, 1, 2)  # in episode 0 agent 1 sends nothing at step 2 (it would have stayed anyway)


def expected_run():
    from sim.env import BatchEnv
    from sim.movingai import parse_map
    from sim.instance import Instance

    inst = Instance(parse_map(MAP), [[0, 0], [2, 0]], [[0, 3], [2, 3]])
    env = BatchEnv([inst], max_steps=16)
    paths = [[[0, 0]], [[0, 2]]]
    while not env.done[0]:
        acts = [SCRIPT[i][env.t] if env.t < len(SCRIPT[i]) else STAY for i in range(2)]
        env.step(np.array([acts]))
        for i, (r, c) in enumerate(env.pos[0].tolist()):
            paths[i].append([c, r])
    return env.records()[0], paths


def test_sim_node_runs_episodes_with_a_scripted_agent(tmp_path, ros_probe, ros_launch):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import OccupancyGrid
    from std_msgs.msg import Float32MultiArray, UInt8MultiArray
    from visualization_msgs.msg import MarkerArray

    import pico_msgs_py as pm
    from pico_msgs_py import topics as t

    (tmp_path / "tiny.map").write_text(MAP)
    (tmp_path / "tiny.scen").write_text(SCEN)
    params = tmp_path / "sim.yaml"
    params.write_text("pico_sim:\n  ros__parameters:\n    episodes: 2\n    cmd_deadline_s: 1\n"
                      "    max_steps: 16\n    publish_obs: true\n"  # this scripted agent reads the sim's observations
                      "    role_markers: true\n")  # and the markers show its cluster messages' roles
    results = tmp_path / "out" / "results.json"

    maps = ros_probe.subscribe(t.MAP, OccupancyGrid, t.LATCHED_QOS)
    poses = ros_probe.subscribe(t.pose_topic(0), PoseStamped, t.SENSOR_QOS)
    execs = ros_probe.subscribe(t.exec_topic(0), Float32MultiArray, t.EXEC_QOS)
    goals = ros_probe.subscribe(t.goal_topic(1), PoseStamped, t.LATCHED_QOS)
    diags = ros_probe.subscribe(t.DIAGNOSTICS, DiagnosticArray, t.DIAGNOSTICS_QOS)
    markers = ros_probe.subscribe(t.MARKERS, MarkerArray, t.MARKERS_QOS)
    cmd_pubs = [ros_probe.publisher(t.cmd_topic(i), UInt8MultiArray, t.COMMAND_QOS) for i in range(2)]
    cluster_pub = ros_probe.publisher(t.CLUSTER, Float32MultiArray, t.SHARED_QOS)
    first_tick: dict[int, int] = {}
    seen = []

    def agent(i):
        def on_obs(msg):
            o = pm.Observation.from_msg(msg, pm.Expect(agent=i, shape=(4, 4)))
            first_tick.setdefault(o.episode, o.tick)
            step = o.tick - first_tick[o.episode]
            seen.append((o.episode, i, step, o.row, o.col))
            if (o.episode, i, step) == SKIP:
                return
            if i == 0 and o.episode == 0 and step == 1:
                # Junk first, on the same topic: each is dropped and counted, none stops the tick.
                cmd_pubs[0].publish(pm.Command.move(1, o.tick, (o.row, o.col), W).to_msg())      # spoofed
                cmd_pubs[0].publish(pm.Command.move(0, o.tick - 1, (o.row, o.col), W).to_msg())  # late
                cmd_pubs[0].publish(UInt8MultiArray(data=[3]))              # malformed
            head = 0  # agent 0 leads, agent 1 is its member
            cluster_pub.publish(pm.ClusterMessage(i, head, o.tick, np.zeros(4, np.float32)).to_msg())
            action = SCRIPT[i][step] if step < len(SCRIPT[i]) else STAY
            cmd_pubs[i].publish(pm.Command.move(i, o.tick, (o.row, o.col), action).to_msg())
        return on_obs

    for i in range(2):
        ros_probe.node.create_subscription(Float32MultiArray, t.obs_topic(i), agent(i), t.OBS_QOS)

    sim = ros_launch(python_node_argv("pico_ros.sim_node", "--params-file", str(params), params={
        "map": str(tmp_path / "tiny.map"), "scen": str(tmp_path / "tiny.scen"),
        "results": str(results), "start_timeout_s": 20.0}), "sim")
    assert ros_probe.spin_until(lambda: sim.poll() is not None, timeout=60), "sim did not finish"
    ros_probe.spin(0.2)
    assert sim.poll() == 0, sim.log()

    want, want_paths = expected_run()
    assert (want["SR"], want["MS"], want["CO"], want["CA"], want["TM"]) == (100.0, 7, 1, 0, 9)
    out = json.loads(results.read_text())
    assert [e["episode"] for e in out["episodes"]] == [0, 1]
    for ep in out["episodes"]:
        for k, v in want.items():
            if k != "instance":
                assert ep[k] == v, k
        assert ep["paths"] == want_paths and ep["complete"] is True
    ros0, ros1 = out["episodes"][0]["ros"], out["episodes"][1]["ros"]
    assert ros0["missing_commands"] == 1 and ros1["missing_commands"] == 0
    assert ros0["dropped_commands"] == {"malformed": 1, "spoofed": 1, "late": 1}
    assert ros1["dropped_commands"] == {}
    # Episode 1 starts on the tick after episode 0's final state.
    assert (ros0["first_tick"], ros0["last_tick"], ros1["first_tick"]) == (0, 7, 8)
    assert first_tick == {0: 0, 1: 8}
    # Each agent saw one observation per step, ending on its path's second-to-last cell.
    assert sorted(s for s in seen if s[:2] == (1, 1))[-1] == (1, 1, 6, 2, 2)

    # Map and goal were latched; the pose of agent 0 ends on its goal.
    assert maps and pm.GridMap.from_msg(maps[-1]).grid.tolist() == \
        [[False] * 4, [False, True, False, False], [False] * 4, [False] * 4]
    frame = pm.GridFrame(4, 4, 1.0)
    assert pm.CellPose.from_msg(goals[-1], frame) == pm.CellPose(2, 3, 8)
    last = pm.CellPose.from_msg(poses[-1], frame)  # best effort: the very last one may be lost
    assert (last.row, last.col) == (0, 3) and last.tick >= 11
    # The sim as a bridge (pico_msgs_py.bridge): agent 0 idle on its path's cell as each tick begins,
    # moving from one cell to the next during the tick's step; poses on cell centres.
    states = [pm.ExecState.from_msg(m, pm.Expect(agent=0, shape=(4, 4))) for m in execs]
    path0 = [(r, c) for c, r in want_paths[0]]
    ep0 = [s for s in states if s.sec < len(path0)]
    assert {s.sec: (s.cell, s.tick) for s in ep0 if s.state == "idle"} == {k: (p, k) for k, p in enumerate(path0)}
    assert [(s.sec, s.cell, s.dest) for s in ep0 if s.state == "moving"] == [
        (k, path0[k], path0[k + 1]) for k in range(len(path0) - 1) if path0[k] != path0[k + 1]]
    assert {s.state for s in states} == {"idle", "moving"} and all(s.refused == 0 for s in states)
    for p in poses:
        cell = pm.CellPose.from_msg(p, frame)
        assert pm.AgvPose.from_msg(p, frame).cell_coords(frame) == (cell.row, cell.col)
    final = [m for d in diags for m in pm.Metrics.from_msg(d) if m.values.get("done") == 1]
    assert [(m.episode, m.values["SR"], m.values["MS"]) for m in final] == [(0, 100.0, 7), (1, 100.0, 7)]
    assert markers and markers[-1].markers[1].ns == "pico.markers/1 agents"
    # Agent 0's cluster messages call it a head: its field of view is drawn as a cluster.
    assert any(m.ns == "pico.markers/1 clusters" for a in markers for m in a.markers)


def test_topic_names_and_types_through_the_graph(tmp_path, ros_probe, ros_launch):
    from pico_msgs_py import topics as t

    sim = ros_launch(python_node_argv("pico_ros.sim_node", params={
        "agents": 2, "size": 6, "start_timeout_s": 30.0}), "sim")
    want = {spec.resolve(i) if "<id>" in spec.name else spec.name: spec.type_name
            for spec in t.TOPICS for i in range(2) if spec.only_when not in ("shield on", "push on", "publish_obs on", "async on")}
    # The sim publishes or subscribes every topic except the agents' states, beacons, cluster
    # messages (only with role_markers), broadcast and claims (and, by default, no observations:
    # the agents make their own).
    want = {k: v for k, v in want.items() if k not in (t.STATES, t.BEACONS, t.CLUSTER, t.BROADCAST, t.CLAIMS)}
    ok = ros_probe.spin_until(lambda: all(k in ros_probe.topic_types() for k in want), timeout=20)
    types = ros_probe.topic_types()
    assert ok, sorted(set(want) - set(types))
    for name, type_name in want.items():
        assert types[name] == [type_name], name
    # Endpoints are discovered before the node names that own them: wait for both.
    map_pubs = lambda: [(p.node_name, p.qos_profile.durability.name)
                        for p in ros_probe.node.get_publishers_info_by_topic(t.MAP)]
    ros_probe.spin_until(lambda: map_pubs() == [(t.SIM_NODE, "TRANSIENT_LOCAL")], timeout=10)
    assert map_pubs() == [(t.SIM_NODE, "TRANSIENT_LOCAL")]
    assert not any(k.endswith("/obs") for k in ros_probe.topic_types())  # no observation publisher
    # Nor does it hear the cluster messages (role_markers off): they stay in the agents' processes.
    assert ros_probe.node.get_subscriptions_info_by_topic(t.CLUSTER) == []
    assert sim.poll() is None  # still waiting for its agents; teardown stops it by pid


def test_help_lists_the_parameters(capsys):
    from pico_ros.sim_node import main

    assert main(["pico-sim", "--help"]) == 0
    assert "cmd_deadline_s   float  default 1.0" in capsys.readouterr().out


def test_bad_parameters_exit_with_a_message(ros_launch):
    sim = ros_launch(python_node_argv("pico_ros.sim_node", params={"map": "nowhere.map"}), "sim")
    assert sim.wait(30) == 2
    assert "map and scen go together" in sim.log()


def test_harness_children_run_local(ros_environ, ros_domain):
    assert ros_environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert ros_environ["ROS_DOMAIN_ID"] == str(ros_domain) and 1 <= ros_domain <= 101
    assert ros_domain == ros_env_mod.domain_for_pid(os.getpid())


def test_sigint_mid_episode_keeps_the_partial_result(tmp_path, ros_probe, ros_launch):
    """No agent ever answers: every agent stays (counted); Ctrl-C writes what was run, exit 130.
    (With the SingleThreadedExecutor, so that option is exercised too.)"""
    from diagnostic_msgs.msg import DiagnosticArray

    import pico_msgs_py as pm
    from pico_msgs_py import topics as t

    diags = ros_probe.subscribe(t.DIAGNOSTICS, DiagnosticArray, t.DIAGNOSTICS_QOS)
    results = tmp_path / "r.json"
    sim = ros_launch(python_node_argv("pico_ros.sim_node", params={
        "agents": 3, "size": 8, "seed": 4, "cmd_deadline_s": 0.05, "start_timeout_s": 0.0,
        "results": str(results), "executor": "single"}), "sim")
    assert ros_probe.spin_until(lambda: len(diags) >= 3, timeout=30), sim.log()
    assert sim.stop() == 130
    ep = json.loads(results.read_text())["episodes"]
    assert len(ep) == 1 and ep[0]["complete"] is False
    steps = ep[0]["steps"]
    assert steps >= 3 and ep[0]["ros"]["missing_commands"] == 3 * steps
    assert ep[0]["TM"] == 0 and ep[0]["SR"] == 0.0
    assert all(len(p) == steps + 1 and p[0] == p[-1] for p in ep[0]["paths"])
    live = [m.values for d in diags for m in pm.Metrics.from_msg(d)]
    assert all(v["missing_commands"] == 3 * v["step"] for v in live)


def test_only_init_ros_starts_rclpy():
    """Every project process gets the local discovery defaults: rclpy.init is called in one place
    (pico_ros.env.init_ros) and in the test harness, which sets the same variables itself."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    calls = sorted(str(p.relative_to(root)) for d in ("pico_ros", "pico_msgs_py", "sim", "models", "tests")
                   for p in (root / d).rglob("*.py") if re.search(r"\brclpy\.init\(", p.read_text()))
    assert calls == ["pico_ros/env.py", "tests/conftest_ros.py"]


def test_init_ros_applies_the_local_defaults(monkeypatch):
    import rclpy

    seen = {}
    monkeypatch.setattr(rclpy, "init", lambda **kw: seen.update(dict(os.environ), kw=kw))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    for k in ("ROS_DOMAIN_ID", "ROS_STATIC_PEERS"):  # so that monkeypatch restores what init_ros sets
        monkeypatch.setenv(k, os.environ.get(k, ""))
    for k in ("ROS_DISCOVERY_SERVER", "FASTDDS_BUILTIN_TRANSPORTS", "ROS_LOCALHOST_ONLY"):
        monkeypatch.setenv(k, "x")
    ros_env_mod.init_ros(args=["a"], domain_id=7)
    assert seen["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and seen["ROS_DOMAIN_ID"] == "7"
    assert not {"ROS_DISCOVERY_SERVER", "FASTDDS_BUILTIN_TRANSPORTS", "ROS_LOCALHOST_ONLY"} & set(seen)
    assert seen["kw"]["args"] == ["a"]


def test_a_bad_domain_id_still_leaves_a_local_process_on_loopback(monkeypatch):
    """apply_ros_env fails closed: the RosEnvError comes, but the range is LOCALHOST already."""
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    monkeypatch.setenv("ROS_DOMAIN_ID", "not-a-number")
    monkeypatch.setenv("ROS_STATIC_PEERS", "10.0.0.9")
    monkeypatch.setenv("ROS_DISCOVERY_SERVER", "10.0.0.9:11811")
    with pytest.raises(ros_env_mod.RosEnvError):
        ros_env_mod.apply_ros_env()
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and os.environ["ROS_STATIC_PEERS"] == ""
    assert "ROS_DISCOVERY_SERVER" not in os.environ


def test_the_venv_hook_keeps_a_process_local_when_pico_ros_cannot_be_imported(tmp_path):
    """A broken pico_ros first on the path (a checkout mid-merge): the hook applies the defaults
    from pico_ros/env.py itself instead of letting the process start on the subnet."""
    import subprocess
    import sys
    import sysconfig
    from pathlib import Path

    site = Path(sysconfig.get_paths()["purelib"])
    if not (site / ros_env_mod.SITE_HOOK).is_file() or not (site / f"{ros_env_mod.HOOK_MODULE}.py").is_file():
        pytest.skip("the site hook is not installed (make writes it into the project's venv)")
    (tmp_path / "pico_ros").mkdir()
    (tmp_path / "pico_ros" / "__init__.py").write_text("raise ImportError('a broken checkout')\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "PICO_ROS"))}
    env |= {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "PYTHONPATH": str(tmp_path)}
    code = "import os; print(os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE'), os.environ.get('ROS_DOMAIN_ID'))"
    rng, domain = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                 timeout=60).stdout.split()
    assert rng == "LOCALHOST" and 1 <= int(domain) <= 101


@pytest.mark.parametrize("fleet", [False, True])
def test_importing_pico_ros_applies_the_local_defaults(fleet):
    """A process that imports PICO's ROS package and then initialises rclpy itself (a tool, a
    user's script) still keeps discovery on this host, unless it is a fleet."""
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "PICO_ROS"))}
    env |= {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_LOCALHOST_ONLY": "0"}
    if fleet:
        env["PICO_ROS_FLEET"] = "1"
    code = ("import os, pico_ros; e = os.environ; "
            "print(e.get('ROS_AUTOMATIC_DISCOVERY_RANGE'), e.get('ROS_DOMAIN_ID'), e.get('ROS_LOCALHOST_ONLY'))")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    rng, domain, localhost_only = out.stdout.split()
    if fleet:
        assert (rng, domain, localhost_only) == ("SUBNET", "None", "0")
    else:
        assert rng == "LOCALHOST" and 1 <= int(domain) <= 101 and localhost_only == "None"


def test_every_python_process_of_the_venv_starts_local():
    """The venv's site hook (pico_ros.env.SITE_HOOK, written by make): a process that never imports
    PICO (a plain rclpy script) starts with the local discovery defaults, unless it is a fleet."""
    import subprocess
    import sys
    import sysconfig
    from pathlib import Path

    hook = Path(sysconfig.get_paths()["purelib"]) / ros_env_mod.SITE_HOOK
    if not hook.is_file():
        pytest.skip(f"{hook} not installed (make writes it into the project's venv)")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "PICO_ROS"))}
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    code = "import os; print(os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE'), os.environ.get('ROS_DOMAIN_ID'))"
    for fleet, want in ((False, "LOCALHOST"), (True, "SUBNET")):
        run_env = env | ({"PICO_ROS_FLEET": "1"} if fleet else {})
        rng, domain = subprocess.run([sys.executable, "-c", code], env=run_env, capture_output=True, text=True,
                                     timeout=60).stdout.split()
        assert rng == want and (fleet or 1 <= int(domain) <= 101)


def test_the_sim_reports_late_moves_as_stalled_then_moving(ros_context):
    """The sim as the bridge of every AGV (pico_msgs_py.bridge): with every move late (delay_prob 1),
    an AGV that commands east is `stalled` from its cell to the next with that command's tick while
    it waits, `moving` in the tick it drives, then idle on the new cell."""
    from pico_msgs_py import ExecState
    from pico_msgs_py.cdr import read_multiarray
    from pico_ros.sim_node import DELAY_STREAM, SimNode
    from sim.env import BatchEnv

    sim = SimNode(context=ros_context, overrides={"agents": 1, "size": 6, "start_timeout_s": 0.0,
                                                  "delay_prob": 1.0, "delay_max": 2, "markers": False})
    try:
        out = []
        sim.pub_exec = [type("P", (), {"publish": lambda self, m: out.append(ExecState.from_msg(read_multiarray(m)))})()]
        from pico_msgs_py import GridFrame

        sim.frame = GridFrame(6, 6)
        inst = sim.instances[0]
        env = BatchEnv([inst], max_steps=8, delays=sim.cfg.delay_config(),
                       delay_rngs=[np.random.default_rng([0, DELAY_STREAM, 0])])
        start = tuple(env.pos[0, 0].tolist())
        east = 1 if start[1] < 5 and not inst.grid[start[0], start[1] + 1] else 3
        for tick in range(6):
            sim.tick = tick
            sim._publish_state(env)
            cells, was_busy = env.pos[0].copy(), env.busy[0].copy()
            env.step(np.array([[east if tick == 0 else 0]]))
            sim._publish_moves(env, cells, was_busy)
        seen = [(s.sec, s.state, s.tick, s.cell, s.dest) for s in out]
        nxt = (start[0], start[1] + (1 if east == 1 else -1))
        stalled = [x for x in seen if x[1] == "stalled"]
        moving = [x for x in seen if x[1] == "moving"]
        assert stalled and all(x[2:] == (0, start, nxt) for x in stalled)  # command 0's move, both cells held
        assert len(moving) == 1 and moving[0][2:] == (0, start, nxt) and moving[0][0] > stalled[0][0]
        assert seen[-1][1:] == ("idle", 5, nxt, nxt)
    finally:
        sim.destroy()
