"""Faults with real processes: four AGVs, each in its own `pico-agent` process, on a 6x6 map (all
in each other's view, so there is one CBRP head). One scenario, run once for the module:
  1. a test process injects malformed, spoofed and stale messages;
  2. the head's process is killed (SIGKILL) mid-episode;
  3. after a few ticks it is started again.
The tests below each check one consequence. Timings: the sim waits 1.2 s for a tick's commands,
the agents 0.2 s per protocol phase (two phases time out in the tick a head dies, so the survivors
answer after about 0.4 s). On a busy machine the kill tick can cost more: Fast DDS's shared-memory
transport checks a port whose process died with a 1 s timeout (healthy_check_timeout_ms), and
with four busy loops beside the test the survivors' phases then took 1.0 and 2.0 s (whole seconds)
and all of them missed that one tick (docs/ros.md). The tests allow that tick and nothing more."""
from __future__ import annotations

import json
import sys
import time
from collections import defaultdict

import numpy as np
import pytest
import torch

from conftest_ros import RosProbe, RosProcess, python_node_argv
from models.config import NetConfig
from models.export import export
from models.network import PicoNet
from pico_msgs_py import Beacon, ClusterMessage, Metrics, SchemaError, topics
from sim.instance import Instance
from sim.movingai import save_instance

N = 4


def _instance():
    grid = np.zeros((6, 6), bool)
    starts = np.array([[0, 0], [0, 5], [5, 0], [5, 5]])
    goals = np.array([[5, 3], [3, 0], [0, 2], [2, 5]])
    return Instance(grid, starts, goals, name="faults6")


@pytest.fixture(scope="module")
def scenario(ros_context_module, ros_environ, tmp_path_factory):
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float32MultiArray, MultiArrayDimension

    tmp = tmp_path_factory.mktemp("faults")
    torch.manual_seed(7)
    model = tmp / "tiny.pt"
    export(PicoNet(NetConfig(conv_channels=(8, 16), hidden=32, message=8, received_hidden=16)).eval(), model, {})
    map_path, scen_path = save_instance(_instance(), tmp, "faults6")
    results = tmp / "sim.json"

    def agent(i, tag=""):
        argv = python_node_argv("pico_ros.agent_host", params={
            "id": i, "n_agents": N, "model": str(model), "phase_deadline_s": 0.2, "diagnostics_every": 2,
            "stats_file": str(tmp / f"agent{i}{tag}.json")})
        return RosProcess(argv, f"agent{i}{tag}", ros_environ, tmp)

    procs = {i: agent(i) for i in range(N)}
    extra = []
    sim = RosProcess(python_node_argv("pico_ros.sim_node", params={
        "map": str(map_path), "scen": str(scen_path), "max_steps": 400, "cmd_deadline_s": 1.2,
        "tick_period_s": 0.1, "results": str(results)}), "sim", ros_environ, tmp)
    probe = RosProbe(ros_context_module, "pico_faults_probe")
    out = {"tmp": tmp}
    try:
        clock = probe.subscribe(topics.CLOCK, Clock, topics.CLOCK_QOS)
        raw_cluster = probe.subscribe(topics.CLUSTER, Float32MultiArray, topics.SHARED_QOS)
        diags = probe.subscribe(topics.DIAGNOSTICS, DiagnosticArray, topics.DIAGNOSTICS_QOS)
        tick = lambda: clock[-1].clock.sec if clock else -1  # noqa: E731

        parsed = {"n": 0, "roles": defaultdict(list)}

        def roles():
            """(agent, tick) -> [its role after the election], from its cluster message."""
            for m in raw_cluster[parsed["n"]:]:
                try:
                    c = ClusterMessage.from_msg(m)
                except SchemaError:
                    continue  # our own garbage
                parsed["roles"][(c.agent, c.tick)].append(c.role)
            parsed["n"] = len(raw_cluster)
            return parsed["roles"]

        def complete_tick():
            """The latest tick >= 6 for which we heard every agent's cluster message (the probe
            may discover some agents' writers later than the sim starts)."""
            r = roles()
            done = [t for t in range(6, tick() + 1) if all(len(r.get((i, t), ())) == 1 for i in range(N))]
            return done[-1] if done else None

        assert probe.spin_until(lambda: complete_tick() is not None, 120), \
            f"the sim never got going (tick {tick()}, roles {dict(roles())})"
        t = complete_tick()
        heads = [i for i in range(N) if roles()[(i, t)][-1:] == ["head"]]
        assert len(heads) == 1, f"one head expected at tick {t}: {dict(roles())}"
        head = heads[0]
        others = [i for i in range(N) if i != head]
        out.update(head=head, others=others)

        # 1. bad messages: each reaches every agent process (from tick 8 on, ticks 0 and 1 are
        # more than the 4 buffered ticks behind every agent: stale, not late)
        assert probe.spin_until(lambda: tick() >= 8, 30)
        pub_b = probe.publisher(topics.BEACONS, Float32MultiArray, topics.SHARED_QOS)
        pub_c = probe.publisher(topics.CLUSTER, Float32MultiArray, topics.SHARED_QOS)
        a, b = others[0], others[1]
        pub_tick = probe.publisher(topics.tick_topic(a), Float32MultiArray, topics.OBS_QOS)
        probe.spin(0.5)  # let the new publishers match
        garbage = Float32MultiArray(data=[1.0, 2.0])
        garbage.layout.dim = [MultiArrayDimension(label="nonsense", size=1, stride=2)]
        pub_b.publish(garbage)                                                  # malformed
        nan = ClusterMessage(a, a, tick(), np.zeros(8, np.float32)).to_msg()
        nan.data[3] = float("nan")
        pub_c.publish(nan)                                                      # nonfinite
        pub_b.publish(Beacon(a, 0, 0, 0, "head", 0.5).to_msg())                 # spoofs a, stale tick
        pub_b.publish(Beacon(b, 1, 0, 0, "head", 0.5).to_msg())                 # spoofs b, stale tick
        pub_tick.publish(garbage)                                               # malformed tick
        out["bad_at"] = tick()
        assert probe.spin_until(lambda: tick() >= out["bad_at"] + 3, 30)

        # 2. kill the head
        procs[head].proc.kill()
        procs[head].proc.wait(10)
        out["killed_at"] = tick()
        assert probe.spin_until(lambda: tick() >= out["killed_at"] + 6, 60), "the sim stopped after the kill"

        # 3. restart it
        out["restarted_at"] = tick()
        extra.append(agent(head, "_restarted"))
        back = lambda: any(b_ == head and t_ > out["restarted_at"] for b_, t_ in roles())  # noqa: E731
        # (once, in a clean-clone CI run of session 18, the restarted process heard nothing at all in
        # 60 s while the sim ticked on: its DDS participant was not discovered; not reproduced)
        assert probe.spin_until(back, 120), f"the restarted agent never spoke: {extra[-1].log()[-2000:]}"
        out["rejoined_at"] = min(t_ for b_, t_ in roles() if b_ == head and t_ > out["restarted_at"])
        assert probe.spin_until(lambda: tick() >= out["rejoined_at"] + 6, 60)
        out["roles"] = dict(roles())
        out["sim_metrics"] = {m.tick: m.values for msg in diags for m in Metrics.from_msg(msg)
                              if m.source == "pico_sim"}
        out["agent_metrics"] = [m for msg in diags for m in Metrics.from_msg(msg) if m.source != "pico_sim"]
    finally:
        sim.stop()
        for p in list(procs.values()) + extra:
            p.stop()
        probe.destroy()
    out["result"] = json.loads(results.read_text())["episodes"][0]
    out["stats"] = {i: json.loads((tmp / f"agent{i}.json").read_text()) for i in out.get("others", [])}
    out["stats_restarted"] = json.loads((tmp / f"agent{out['head']}_restarted.json").read_text())
    return out


def _missing_per_tick(sc):
    m = sc["sim_metrics"]
    ticks = sorted(m)
    return {t: m[t]["missing_commands"] - m[p]["missing_commands"] for p, t in zip(ticks, ticks[1:])}


def test_sim_keeps_running_when_an_agent_process_is_killed(scenario):
    rec = scenario["result"]
    assert rec["ros"]["last_tick"] >= scenario["rejoined_at"] + 6  # it ran on, well past the kill
    missing = _missing_per_tick(scenario)
    dead = range(scenario["killed_at"] + 2, scenario["restarted_at"] + 1)
    assert all(missing[t] == 1 for t in dead)  # exactly the dead agent, counted every tick
    assert rec["ros"]["missing_commands"] >= len(dead)
    # Nothing was missing before the kill, the bad messages notwithstanding.
    assert all(missing[t] == 0 for t in missing if t < scenario["killed_at"])


def test_members_of_a_dead_head_recover_within_a_tick(scenario):
    head, others, k = scenario["head"], scenario["others"], scenario["killed_at"]
    missing = _missing_per_tick(scenario)
    # The survivors answered every tick but, on a busy machine, the one the head died in (see the
    # module's docstring): nobody else is missing at any other tick.
    lost = [t for t, v in missing.items() if v > 1]
    assert len(lost) <= 1 and all(k - 1 <= t <= k + 1 for t in lost), (k, missing)
    for i in others:
        rep = scenario["stats"][i]["agents"][str(i)]
        waits = sum(v for key, v in rep.items() if key.startswith("timeout"))
        # One tick of waiting for the dead head (its state, round 0, and the role round if it died
        # mid-tick), then never again: it is not heard at that tick, so nobody waits for it after.
        # The restarted process's first ticks (loading the model) may cost a wait or two more, and
        # a busy machine one more (a clean-clone CI run counted 5: state 3, beacon 2). Waiting for
        # the dead head at every tick of the >= 6 dead ticks would count 12 or more.
        assert 1 <= waits <= 6, rep
    roles = scenario["roles"]
    new_heads = [(t, i) for (i, t), r in roles.items() if i in others and r[-1] == "head" and t > k]
    assert new_heads and min(t for t, _ in new_heads) <= k + 4  # a survivor leads (CBRP wait_steps = 2)


def test_restarted_agent_rejoins(scenario):
    head, r = scenario["head"], scenario["rejoined_at"]
    missing = _missing_per_tick(scenario)
    late = [t for t in missing if t > r + 2]
    assert late and all(missing[t] == 0 for t in late)  # its commands come again
    rep = scenario["stats_restarted"]["agents"][str(head)]
    assert rep["ticks"] >= 5
    ticks = {t for (i, t) in scenario["roles"] if i == head and t > r}
    assert len(ticks) >= 5  # its beacons are heard every tick


def test_malformed_spoofed_and_stale_messages_are_dropped_and_counted(scenario):
    a, b = scenario["others"][0], scenario["others"][1]
    for i in scenario["others"]:
        dropped = scenario["stats"][i]["dropped"]
        want = {"malformed": 1, "nonfinite": 1}
        want["spoofed"] = 1 if i in (a, b) else 0      # the beacon claiming its own id
        want["stale"] = 1 if i in (a, b) else 2        # the other one: an old tick
        got = {k: dropped.get(k, 0) for k in want}
        # (a real peer's message that comes after its tick, on a busy machine, is counted late)
        assert got == want, (i, dropped)
    assert scenario["stats"][a]["agents"][str(a)]["tick_malformed"] == 1
    # ... and reported on /diagnostics by each agent process
    reports = [m for m in scenario["agent_metrics"] if m.source.startswith("pico_agent_host_")]
    assert any(m.values.get("dropped_malformed") == 1 and m.values.get("dropped_nonfinite") == 1 for m in reports)


def test_pico_run_stops_when_every_agent_process_exits(tmp_path, ros_environ):
    """Agents that cannot start (here: a model file that is not one) leave nobody to command the
    fleet: `pico run` stops the sim at once (it writes what it has) instead of running out the
    episode on missing commands."""
    from pico_ros.commands.run import Job, run_job, split_ids

    inst = Instance(np.zeros((5, 5), bool), np.array([[0, 0], [4, 4]]), np.array([[4, 0], [0, 4]]), name="two")
    m, scen = save_instance(inst, tmp_path, "two")
    bad = tmp_path / "bad.pt"
    bad.write_text("not a model")
    job = Job(m, scen, 2, split_ids(2, 2), str(bad), tmp_path / "logs", max_steps=200,
              cmd_deadline=1.0, timeout=150)
    said = []
    r = run_job(job, dict(ros_environ), said.append)
    assert sum("exited" in s and "agents" in s for s in said) == 2, said
    assert "pico run: every agent process exited, stopping" in said, said
    assert r.signal is None and not any("timeout" in s for s in said)
    # ... and says so: both agent processes crashed, the episode did not complete
    assert sorted(r.crashed) == ["agent process agents0 (exit 2)", "agent process agents1 (exit 2)"], (r.crashed, said)
    assert r.failure(1) == ("agent process agents0 (exit 2), agent process agents1 (exit 2) crashed; "
                            "0 of 1 episode(s) completed")
