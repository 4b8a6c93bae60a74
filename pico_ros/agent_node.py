"""One AGV's PICO agent as an rclpy node (`/agv_<id>/pico_agent`): its own topics (observation
and goal in, beacons, cluster messages, broadcasts, claims and its command out) around the
agent's protocol (pico_ros.agent_protocol.AgentCore). The process's shared subscriptions are
pico_ros.peer_router's; the process (one or many agents, `pico-agent` / `pico-agent-host`) is
pico_ros.agent_host.
"""
from __future__ import annotations

from pico_ros.agent_protocol import AgentCore
from pico_ros.params import AgentConfig, agent_parameters


class AgentNode:
    """The rclpy side of one AGV: namespace /agv_<id>, its topics, its AgentCore."""

    def __init__(self, cfg: AgentConfig, policy, router, context=None):
        from rcl_interfaces.msg import ParameterDescriptor
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from std_msgs.msg import Float32MultiArray
        from geometry_msgs.msg import PoseStamped

        from pico_msgs_py import topics as t

        self.cfg, self.router = cfg, router
        declared = agent_parameters(cfg)
        overrides = [Parameter(k, value=v) for k, v in declared.items()]
        self.node = Node("pico_agent", namespace=t.agent_namespace(cfg.id), context=context,
                         parameter_overrides=overrides)
        desc = ParameterDescriptor(dynamic_typing=True, read_only=True)
        for k, v in declared.items():
            self.node.declare_parameter(k, v, desc)
        self.core = AgentCore(cfg, policy, router)
        self.pub = {
            "beacon": self.node.create_publisher(Float32MultiArray, t.BEACONS, t.SHARED_QOS),
            "cluster": self.node.create_publisher(Float32MultiArray, t.CLUSTER, t.SHARED_QOS),
            "cast": self.node.create_publisher(Float32MultiArray, t.BROADCAST, t.SHARED_QOS),
        }
        if cfg.settings.coordinate:
            self.pub["claim"] = self.node.create_publisher(Float32MultiArray, t.CLAIMS, t.SHARED_QOS)
        self.pub_cmd = None  # created once the peers are discovered (the sim waits for it)
        self.goal_msg, self.goal_fresh = None, False
        # raw: read with pico_msgs_py.cdr, ~30 us faster than a rosidl message (64 a tick)
        self.node.create_subscription(Float32MultiArray, t.obs_topic(cfg.id), self._on_obs, t.OBS_QOS, raw=True)
        self.node.create_subscription(PoseStamped, t.goal_topic(cfg.id), self._on_goal, t.LATCHED_QOS)

    def make_ready(self) -> None:
        from std_msgs.msg import Float32MultiArray, UInt8MultiArray

        from pico_msgs_py import topics as t

        if self.pub_cmd is None:  # with the shield on, the agent's intents take the commands' place
            if self.cfg.settings.shield:
                self.pub_cmd = self.node.create_publisher(Float32MultiArray, t.intent_topic(self.cfg.id), t.COMMAND_QOS)
            else:
                self.pub_cmd = self.node.create_publisher(UInt8MultiArray, t.cmd_topic(self.cfg.id), t.COMMAND_QOS)

    def _on_goal(self, msg) -> None:
        self.goal_msg, self.goal_fresh = msg, True
        self._read_goal()  # now, if the map's frame is known (else when the map or next observation comes)

    def _on_obs(self, raw: bytes) -> None:
        from pico_msgs_py import Expect, Observation, SchemaError
        from pico_msgs_py.cdr import CDRError, read_multiarray

        core = self.core
        try:
            obs = Observation.from_msg(read_multiarray(raw), Expect(agent=self.cfg.id, n_agents=self.cfg.n_agents or None))
        except SchemaError as e:
            core.counters[f"obs_{e.reason}"] += 1
            return
        except CDRError:
            core.counters["obs_malformed"] += 1
            return
        except Exception:  # noqa: BLE001 - a bad message never stops the agent
            core.counters["obs_error"] += 1
            return
        if self.goal_fresh or obs.episode != core.episode:
            self._read_goal()
        self.router.observation(core, obs)

    def _read_goal(self) -> None:
        from pico_msgs_py import CellPose, SchemaError

        if self.goal_msg is None or self.router.frame is None:
            return  # (still fresh: read again with the next observation)
        self.goal_fresh = False
        try:
            g = CellPose.from_msg(self.goal_msg, self.router.frame)
        except SchemaError as e:
            self.core.counters[f"goal_{e.reason}"] += 1
            return
        self.core.on_goal(g.row, g.col, g.tick)

    def publish(self, kind: str, msg) -> bool:
        """msg: a message, or its serialized bytes."""
        if kind == "cmd":
            if self.pub_cmd is None:
                self.core.counters["cmd_not_ready"] += 1
                return False
            self.pub_cmd.publish(msg)
        else:
            self.pub[kind].publish(msg)
        return True
