"""Inspection: with the sim and three agents running (a two-agent host and a single `pico-agent`,
both from params/agent.yaml), rclpy's graph API shows exactly the topics of pico_msgs_py.topics,
each with its standard type (what `ros2 topic list -t` prints), the AGV nodes in their
namespaces, the latched map, and the agents' reports on /diagnostics."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

from conftest_ros import python_node_argv, ros_context, ros_domain, ros_environ, ros_launch, ros_probe  # noqa: F401
from models.config import NetConfig
from models.export import export
from models.network import PicoNet
from pico_msgs_py import Metrics, topics

ROOT = Path(__file__).resolve().parents[1]
N = 3


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    torch.manual_seed(7)
    path = tmp_path_factory.mktemp("model") / "tiny.pt"
    export(PicoNet(NetConfig(conv_channels=(8, 16), hidden=32, message=8, received_hidden=16)).eval(), path, {})
    return path


def with_params_file(module: str, params_file: str, **params) -> list[str]:
    """`python -m module --ros-args --params-file F -p k:=v ...`: rcl lets the later of the two
    win, so the -p overrides come after the file."""
    argv = python_node_argv(module, params=params)
    return argv[:4] + ["--params-file", params_file] + argv[4:]


def test_topic_names_types_nodes_and_diagnostics(ros_launch, ros_probe, model_file):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import DurabilityPolicy
    from rosgraph_msgs.msg import Clock

    agent_yaml, sim_yaml = str(ROOT / "params" / "agent.yaml"), str(ROOT / "params" / "sim.yaml")
    # preset paper over the file's fleet: a run without local coordination (no claims topic)
    common = {"n_agents": N, "model": str(model_file), "diagnostics_every": 2, "preset": "paper"}
    ros_launch(with_params_file("pico_ros.agent_host", agent_yaml, ids="[0,1]", **common), "host01")
    ros_launch(with_params_file("pico_ros.agent_host", agent_yaml, id=2, **common), "agent2")
    ros_launch(with_params_file("pico_ros.sim_node", sim_yaml, agents=N, size=8, max_steps=200,
                                tick_period_s=0.1), "sim")
    clock = ros_probe.subscribe(topics.CLOCK, Clock, topics.CLOCK_QOS)
    diags = ros_probe.subscribe(topics.DIAGNOSTICS, DiagnosticArray, topics.DIAGNOSTICS_QOS)

    def agent_reports():
        return {m.source: m for msg in diags for m in Metrics.from_msg(msg)}

    everyone = {f"agv_{i}" for i in range(N)}
    assert ros_probe.spin_until(lambda: clock and clock[-1].clock.sec >= 5 and everyone <= set(agent_reports()), 90), \
        f"the sim never got going: clock {clock[-1].clock.sec if clock else None}, reports {sorted(agent_reports())}"
    want = {}
    for spec in topics.TOPICS:
        if spec.only_when in ("shield on", "coordinate on", "push on", "publish_obs on", "async on"):
            continue  # this run has neither the shield nor local coordination, no debug observations, a tick
        for i in (range(N) if "<id>" in spec.name else [None]):
            want[spec.resolve(i)] = [spec.type_name]
    got = ros_probe.topic_types()
    for builtin in ("/rosout", "/parameter_events"):
        got.pop(builtin, None)
    assert got == want

    nodes = set(ros_probe.node.get_node_names_and_namespaces())
    assert {("pico_agent", f"/agv_{i}") for i in range(N)} | {("pico_sim", "/")} <= nodes
    assert sum(1 for name, _ in nodes if name.startswith("pico_agent_host_")) == 2
    for i in range(N):  # every AGV publishes its own beacons and commands
        pubs = ros_probe.node.get_publishers_info_by_topic(topics.cmd_topic(i))
        assert [(p.node_name, p.node_namespace) for p in pubs] == [("pico_agent", f"/agv_{i}")]
    beacon_writers = {p.node_namespace for p in ros_probe.node.get_publishers_info_by_topic(topics.BEACONS)}
    assert beacon_writers == {f"/agv_{i}" for i in range(N)}
    (map_pub,) = ros_probe.node.get_publishers_info_by_topic(topics.MAP)
    assert map_pub.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL

    reports = agent_reports()
    for i in range(N):
        r = reports[f"agv_{i}"].values
        assert r["ticks"] >= 1 and r["role"] in ("head", "member", "undefined") and "tick_p50_ms" in r
    hosts = [s for s in reports if s.startswith("pico_agent_host_")]
    assert len(hosts) == 2 and sorted(reports[h].values["agents"] for h in hosts) == [1, 2]
