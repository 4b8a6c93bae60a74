"""`pico-async-agents`: PICO agents without a global tick, several in one process, over the AGV bridge
contract (the protocol: pico_ros.async_protocol; this is its rclpy adapter).

    python -m pico_ros.async_agent_node --ros-args -p ids:=[0,1,2] -p n_agents:=16 [-p model:=FILE]
        [-p preset:=fleet] [-p settings:=JSON] [-p move_s:=1.0 -p min_move_s:=0.8]
        [-p beat_s:=0.25 -p patience_s:=1.0] [-p loss:=0.05 -p loss_seed:=0] [-p stats_file:=F.json]
        [-p fleet_key_file:=KEY]

One node `pico_async_agents_<pid>`: /map and, per hosted AGV, /agv_<id>/goal and /agv_<id>/exec in,
/agv_<id>/cmd out; /pico/reports in and out (pico_msgs_py.report). A timer runs the protocol every
POLL_S (AsyncBus.poll). The clock is ROS time (the system clock: the agents' and the bridges'
hosts must agree on it). `settings`: a JSON object of sim.settings fields overriding the preset.
An agent starts deciding once its bridge's command subscription is matched.
"""
from __future__ import annotations

import json
import os
import signal
import sys
from dataclasses import dataclass

from pico_ros.async_protocol import AsyncBus, AsyncConfig
from pico_ros.params import ParamError, coerce, command_line_parameters

POLL_S = 0.02


@dataclass(frozen=True)
class AsyncAgentParams:
    """The node's parameters besides `ids` (AsyncConfig's fields, and the process's)."""

    n_agents: int = 0
    model: str = ""            # "" = the shipped models/pico_default.pt
    preset: str = "fleet"
    settings: str = "{}"       # JSON: sim.settings fields over the preset
    move_s: float = 1.0
    min_move_s: float = 0.8
    beat_s: float = 0.25
    patience_s: float = 1.0
    loss: float = 0.0
    loss_seed: int = 0
    seed: int = 0              # the policies' Generators: default_rng([seed, id])
    stats_file: str = ""
    fleet_key_file: str = ""   # empty: $PICO_FLEET_KEY_FILE, else no authentication
    ready_file: str = ""       # written once the process's DDS participant exists (pico_ros.fleet_run)

    def config(self) -> AsyncConfig:
        return AsyncConfig(self.n_agents, self.move_s, self.min_move_s, self.beat_s, self.patience_s,
                           loss=self.loss, loss_seed=self.loss_seed)


class AsyncAgentsNode:
    def __init__(self, ids, p: AsyncAgentParams, context=None):
        import torch
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import OccupancyGrid
        from rclpy.node import Node
        from std_msgs.msg import Float32MultiArray, UInt8MultiArray

        from models.async_agents import make_agents
        from pico_msgs_py import auth
        from pico_msgs_py import topics as t

        torch.set_num_threads(1)
        self.p, self.t = p, t
        self.node = Node(f"pico_async_agents_{os.getpid()}", context=context)
        key = auth.key_from(p.fleet_key_file)
        if key is None:
            self.node.get_logger().warning("no fleet key: reports and commands are not authenticated")
        options = {**json.loads(p.settings or "{}"), "preset": p.preset, "model": p.model or None}
        decider = make_agents(options)  # (ValueError for settings that need a global tick)
        self.pub_reports = self.node.create_publisher(Float32MultiArray, t.REPORTS, t.SHARED_QOS)
        self.pub_cmd = {i: self.node.create_publisher(UInt8MultiArray, t.cmd_topic(i), t.COMMAND_QOS) for i in ids}
        self.bus = AsyncBus(p.config(), ids, decider, self.pub_reports.publish,
                            lambda i, raw: self.pub_cmd[i].publish(raw), key, p.seed,
                            decider.model.message_size)
        self.bus.bridge_ready = lambda i: self.pub_cmd[i].get_subscription_count() > 0
        self.bus.log = self.node.get_logger().warning
        self.frame, self.goals = None, {}
        self.node.create_subscription(OccupancyGrid, t.MAP, self._on_map, t.LATCHED_READER_QOS, raw=True)
        self.node.create_subscription(Float32MultiArray, t.REPORTS, self.bus.receive_report, t.SHARED_QOS, raw=True)
        for i in ids:
            self.node.create_subscription(PoseStamped, t.goal_topic(i), lambda m, i=i: self._on_goal(i, m),
                                          t.LATCHED_READER_QOS)
            self.node.create_subscription(Float32MultiArray, t.exec_topic(i),
                                          lambda raw, i=i: self.bus.receive_exec(i, raw, self.now()), t.EXEC_QOS,
                                          raw=True)
        self.node.create_timer(POLL_S, lambda: self.bus.poll(self.now()))

    def now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def _on_map(self, raw: bytes) -> None:
        from nav_msgs.msg import OccupancyGrid
        from rclpy.serialization import deserialize_message

        from pico_msgs_py import GridMap
        from pico_msgs_py.counts import receive

        def handle(b):
            gm = GridMap.from_msg(deserialize_message(b, OccupancyGrid))
            why = self.bus.set_map(gm.grid)
            if why is None:
                self.frame = gm.frame
                for i, msg in list(self.goals.items()):
                    self._on_goal(i, msg)
            return why
        receive(self.bus.counts, self.t.MAP, handle, raw, self.node.get_logger().warning)

    def _on_goal(self, agent: int, msg) -> None:
        from pico_msgs_py import CellPose
        from pico_msgs_py.counts import receive

        if self.frame is None:
            self.goals[agent] = msg  # read once the map's frame is known
            return

        def handle(m):
            g = CellPose.from_msg(m, self.frame)
            self.bus.agents[agent].on_goal((g.row, g.col), g.tick)
        receive(self.bus.counts, self.t.goal_topic(agent), handle, msg, self.node.get_logger().warning)

    def write_stats(self) -> None:
        if self.p.stats_file:
            from pico_ros.files import write_json

            write_json(self.p.stats_file, {"node": self.node.get_name(), "pid": os.getpid(), **self.bus.stats()})


def main(argv: list[str] | None = None) -> int:
    """Console entry `pico-async-agents --ros-args -p ids:=[0,1] -p n_agents:=N ...`."""
    import rclpy
    from rclpy.experimental.events_executor import EventsExecutor
    from rclpy.signals import SignalHandlerOptions

    from pico_ros.env import init_ros

    args = list(sys.argv if argv is None else argv)
    stopped = []
    signal.signal(signal.SIGINT, lambda *_: stopped.append(1))
    signal.signal(signal.SIGTERM, lambda *_: stopped.append(1))
    init_ros(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        values = command_line_parameters("pico_async_agents_params")
        from pico_ros.files import mark_ready

        mark_ready(values.get("ready_file", ""))
        try:
            ids = [int(i) for i in values.get("ids", [])]
            if not ids or len(set(ids)) != len(ids):
                raise ParamError(f"ids must be distinct agent ids, got {values.get('ids')!r}: -p ids:=[0,1]")
            p = coerce(AsyncAgentParams, values, ParamError)
            if any(not 0 <= i < p.n_agents for i in ids):
                raise ParamError(f"ids {ids} are not all among the n_agents {p.n_agents}")
            node = AsyncAgentsNode(ids, p)
        except (ParamError, ValueError, OSError) as e:
            print(f"pico-async-agents: {e}", file=sys.stderr)
            return 2
        ex = EventsExecutor()
        ex.add_node(node.node)
        from models.cpu import freeze_start_up

        freeze_start_up()  # (as the agent host)
        while not stopped and rclpy.ok():
            ex.spin_once(timeout_sec=0.05)
        return 0
    finally:
        if node is not None:
            node.write_stats()
            node.node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
