"""The topic names of the system, without rclpy (pico_msgs_py.topics adds their types and QoS)."""
from __future__ import annotations

MAP = "/map"
CLOCK = "/clock"
DIAGNOSTICS = "/diagnostics"
MARKERS = "/pico/markers"
BEACONS = "/pico/beacons"
STATES = "/pico/states"
CLUSTER = "/pico/cluster"
BROADCAST = "/pico/broadcast"
CLAIMS = "/pico/claims"
PUSHES = "/pico/pushes"  # with Settings.push (sim/push.py)
REPORTS = "/pico/reports"  # execution without a global tick (pico_msgs_py.report)

SIM_NODE = "pico_sim"


def agent_namespace(agent: int) -> str:
    return f"/agv_{int(agent)}"


def obs_topic(agent: int) -> str:
    return f"{agent_namespace(agent)}/obs"


def tick_topic(agent: int) -> str:
    return f"{agent_namespace(agent)}/tick"


def pose_topic(agent: int) -> str:
    return f"{agent_namespace(agent)}/pose"


def goal_topic(agent: int) -> str:
    return f"{agent_namespace(agent)}/goal"


def exec_topic(agent: int) -> str:
    """The AGV's execution state (pico_msgs_py.bridge.ExecState), published by its bridge."""
    return f"{agent_namespace(agent)}/exec"


def cmd_topic(agent: int) -> str:
    return f"{agent_namespace(agent)}/cmd"


def intent_topic(agent: int) -> str:
    return f"{agent_namespace(agent)}/intent"
