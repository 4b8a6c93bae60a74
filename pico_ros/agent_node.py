"""One AGV's PICO agent as an rclpy node (`/agv_<id>/pico_agent`): its own topics (the tick's
cell and its goal in, its state, beacons, cluster messages, broadcasts, claims, pushes and its command out) around the
agent's protocol (pico_ros.agent_protocol.AgentCore). The process's shared subscriptions are
pico_ros.peer_router's; the process (one or many agents, `pico-agent` / `pico-agent-host`) is
pico_ros.agent_host.
"""
from __future__ import annotations

from pico_ros.agent_protocol import AgentCore
from pico_ros.params import AgentConfig, agent_parameters

MAX_PENDING_GOALS = 8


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
            "state": self.node.create_publisher(Float32MultiArray, t.STATES, t.SHARED_QOS),
            "beacon": self.node.create_publisher(Float32MultiArray, t.BEACONS, t.SHARED_QOS),
            "cluster": self.node.create_publisher(Float32MultiArray, t.CLUSTER, t.SHARED_QOS),
            "cast": self.node.create_publisher(Float32MultiArray, t.BROADCAST, t.SHARED_QOS),
        }
        if cfg.settings.coordinate:
            self.pub["claim"] = self.node.create_publisher(Float32MultiArray, t.CLAIMS, t.SHARED_QOS)
        if cfg.settings.push:
            self.pub["push"] = self.node.create_publisher(Float32MultiArray, t.PUSHES, t.SHARED_QOS)
        self.pub_cmd = None  # created once the peers are discovered (the sim waits for it)
        self.held_cmd = None  # a command sent before our writer matched its reader (flush_cmd)
        self.goals: list = []  # goals received before the map's frame, read once it is known
        self.tick_topic, self.goal_topic = t.tick_topic(cfg.id), t.goal_topic(cfg.id)
        # raw: read with pico_msgs_py.cdr, ~30 us faster than a rosidl message (64 a tick); and bytes
        # that are no message are counted too. The tick's cell (pico.tick/1): the agent observes
        # itself, from /map, its goal and the neighbours' states (AgentCore.on_tick).
        self.node.create_subscription(Float32MultiArray, self.tick_topic, self._on_tick, t.OBS_QOS, raw=True)
        self.node.create_subscription(PoseStamped, self.goal_topic, self._on_goal, t.LATCHED_READER_QOS, raw=True)

    def make_ready(self) -> None:
        from std_msgs.msg import Float32MultiArray, UInt8MultiArray

        from pico_msgs_py import topics as t

        if self.pub_cmd is None:  # with the shield on, the agent's intents take the commands' place
            if self.cfg.settings.shield:
                self.pub_cmd = self.node.create_publisher(Float32MultiArray, t.intent_topic(self.cfg.id), t.COMMAND_QOS)
            else:
                self.pub_cmd = self.node.create_publisher(UInt8MultiArray, t.cmd_topic(self.cfg.id), t.COMMAND_QOS)

    def _on_goal(self, raw: bytes) -> None:
        from geometry_msgs.msg import PoseStamped
        from rclpy.serialization import deserialize_message

        try:
            msg = deserialize_message(raw, PoseStamped)
        except Exception:  # noqa: BLE001 - bytes that are no PoseStamped
            self._count_goal("malformed")
            return
        self.goals.append(msg)
        del self.goals[:-MAX_PENDING_GOALS]  # (a flood before the map: the newest few are kept)
        self.read_pending_goals()  # now, if the map's frame is known (else when the map comes)

    def read_pending_goals(self) -> None:
        if self.router.frame is None:
            return
        goals, self.goals = self.goals, []
        for msg in goals:
            self._read_goal(msg)

    def _read_goal(self, msg) -> None:
        from pico_msgs_py import CellPose, SchemaError
        from pico_ros.intake import goal_outcome

        core = self.core
        try:
            g = CellPose.from_msg(msg, self.router.frame)
            held = core.held_goal_stamp()
            why = goal_outcome(g.tick, held, core.tick)
        except SchemaError as e:
            why = e.reason
        except Exception as e:  # noqa: BLE001 - a bad message never stops the agent
            self.router.log(f"error reading {self.goal_topic}: {e!r}")
            why = "error"
        self._count_goal(why)
        if why is None:
            core.on_goal(g.row, g.col, g.tick)

    def _count_goal(self, why) -> None:
        self.router.counts.count(self.goal_topic, why or "accepted")
        if why is not None:
            self.core.counters[f"goal_{why}"] += 1

    def _on_tick(self, raw: bytes) -> None:
        """The sim's tick (pico.tick/1): checked, counted and started by PeerBus.receive_tick."""
        self.router.receive_tick(self.core, raw, self.tick_topic)

    def flush_cmd(self) -> None:
        """Send the held command once our writer has matched a reader (the poll timer calls it)."""
        if self.held_cmd is not None and self.pub_cmd.get_subscription_count() > 0:
            msg, self.held_cmd = self.held_cmd, None
            self.pub_cmd.publish(msg)

    def publish(self, kind: str, msg) -> bool:
        """msg: a message, or its serialized bytes."""
        if kind == "cmd":
            if self.pub_cmd is None:
                self.core.counters["cmd_not_ready"] += 1
                return False
            if self.pub_cmd.get_subscription_count() == 0:
                # The sim starts once its reader has matched our writer, but our writer may match
                # that reader a moment later, and a volatile sample sent in between is lost (a CI
                # run lost tick 0's commands of one agent process so). Held; sent once matched.
                self.held_cmd = msg
                self.core.counters["cmd_held"] += 1
                return True
            self.held_cmd = None
            self.pub_cmd.publish(msg)
        else:
            self.pub[kind].publish(msg)
        return True
