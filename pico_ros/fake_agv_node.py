"""`pico-fake-agv`: one simulated AGV as a bridge node (pico_msgs_py.bridge), on its own clock.

The robot is pico_ros.fake_agv (no rclpy); this node wires it to ROS: /map in (or `map_file`),
/agv_<id>/cmd in, /agv_<id>/exec and /agv_<id>/pose out (poses at `pose_rate_hz`, an exec state
on every change and every HEARTBEAT_S / 2), its message counts on /diagnostics. Parameters: the
fields of pico_ros.fake_agv.NodeConfig. `defect` makes it break the contract on purpose (a
pose off its cell centre, or in another frame), for checking a checker: `pico bridge-check`.
"""
from __future__ import annotations

import dataclasses
import signal
import sys

from pico_msgs_py import Command, Expect, GridMap, Metrics, auth
from pico_msgs_py.bridge import BRIDGE_SENDER, HEARTBEAT_S
from pico_msgs_py.cdr import read_multiarray
from pico_msgs_py.counts import TopicCounts, receive
from pico_ros.fake_agv import FakeAgv, FakeAgvError, NodeConfig
from pico_ros.params import ParamError, coerce, command_line_parameters

class FakeAgvNode:
    def __init__(self, cfg: NodeConfig, context=None):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from rcl_interfaces.msg import ParameterDescriptor
        from nav_msgs.msg import OccupancyGrid
        from rclpy.node import Node
        from std_msgs.msg import Float32MultiArray, UInt8MultiArray

        from pico_msgs_py import topics as t

        cfg = cfg.started()  # (with a scen: its agent's start cell)
        self.cfg, self.t = cfg, t
        self.node = Node("pico_fake_agv", namespace=t.agent_namespace(cfg.id), context=context)
        for f in dataclasses.fields(cfg):  # read-only, for `ros2 param list` and `ros2 param get`
            if not self.node.has_parameter(f.name):
                self.node.declare_parameter(f.name, getattr(cfg, f.name),
                                            ParameterDescriptor(dynamic_typing=True, read_only=True))
        key = auth.key_from(cfg.fleet_key_file)
        self.signer = auth.Signer(key, BRIDGE_SENDER) if key is not None else None
        self.verifier, self.counts = auth.Verifier(key), TopicCounts()
        self.exec_topic, self.cmd_topic = t.exec_topic(cfg.id), t.cmd_topic(cfg.id)
        self.robot, self.frame, self.last, self.last_t = None, None, None, -1e18
        self.pub_exec = self.node.create_publisher(Float32MultiArray, self.exec_topic, t.EXEC_QOS)
        self.pub_pose = self.node.create_publisher(PoseStamped, t.pose_topic(cfg.id), t.SENSOR_QOS)
        self.pub_diag = self.node.create_publisher(DiagnosticArray, t.DIAGNOSTICS, t.DIAGNOSTICS_QOS)
        self.node.create_subscription(UInt8MultiArray, self.cmd_topic, self._on_cmd, t.COMMAND_QOS, raw=True)
        if cfg.map_file:
            from sim.movingai import read_map

            self._start(GridMap(read_map(cfg.map_file), cfg.resolution))
        else:
            self.node.create_subscription(OccupancyGrid, t.MAP, self._on_map, t.LATCHED_READER_QOS)
        self.node.create_timer(1.0 / cfg.pose_rate_hz, self._on_timer)
        self.node.create_timer(2 * HEARTBEAT_S, self._on_diag)

    def now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def _start(self, gmap: GridMap) -> None:
        self.robot, self.frame = FakeAgv(self.cfg, gmap.grid), gmap.frame  # FakeAgvError: a bad start cell

    def _on_map(self, msg) -> None:
        def handle(m):
            if self.robot is not None:
                return "duplicate"  # the first map holds (a robot does not jump to another map)
            try:
                self._start(GridMap.from_msg(m))
            except FakeAgvError as e:  # its start cell is no free cell of this map: it waits for another
                self.node.get_logger().error(f"pico-fake-agv: {e}")
                return "bad_start"
        receive(self.counts, self.t.MAP, handle, msg, self.node.get_logger().warning)

    def _on_cmd(self, raw: bytes) -> None:
        def handle(b):
            m = self.verifier.open(read_multiarray(b, "u1"), self.cmd_topic, {str(self.cfg.id)})[1]
            cmd = Command.from_msg(m, Expect(agent=self.cfg.id))
            if self.robot is None:
                return "no_map"
            now = self.now()
            self.robot.command(cmd.tick, (cmd.row, cmd.col), now)
            self._publish(now, force=True)  # the answer: moving, idle (a stay) or the refusal
        receive(self.counts, self.cmd_topic, handle, raw, self.node.get_logger().warning)

    def _on_timer(self) -> None:
        if self.robot is None:
            return
        try:
            self._publish(self.now())
        except Exception as e:  # noqa: BLE001 - the robot's node keeps running; logged and counted
            self.counts.count("timer", "error")
            self.node.get_logger().warning(f"fake AGV {self.cfg.id}: {e!r}")

    def _publish(self, now: float, force: bool = False) -> None:
        st = self.robot.state(now)
        key = (st.tick, st.state, st.cell, st.dest, st.refused)
        if force or key != self.last or now - self.last_t >= HEARTBEAT_S / 2:
            raw = st.to_bytes()
            self.pub_exec.publish(self.signer.seal_bytes(raw, self.exec_topic) if self.signer else raw)
            self.counts.add_sent(self.exec_topic)
            self.last, self.last_t = key, now
        msg = self.robot.pose(now, self.frame).to_msg()
        if self.cfg.defect == "off_centre":
            msg.pose.position.x += 0.3 * self.frame.resolution
        elif self.cfg.defect == "frame":
            msg.header.frame_id = "odom"
        self.pub_pose.publish(msg)

    def _on_diag(self) -> None:
        r = self.robot
        values = {"moves": r.moves if r else 0, "refused": r.refused if r else 0, **self.counts.metric_values()}
        self.pub_diag.publish(Metrics(f"fake_agv_{self.cfg.id}", 0, 0, values, 0, "").to_msg())


def main(argv: list[str] | None = None) -> int:
    """Console entry `pico-fake-agv --ros-args -p id:=3 -p row:=4 -p col:=5 ...` (or `-p ids:=[0,1,2]`
    with `scen`: those robots in one process, each its own node, robot and seed)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from rclpy.utilities import remove_ros_args

    from pico_ros.env import init_ros

    args = list(sys.argv if argv is None else argv)
    if any(a in ("-h", "--help") for a in remove_ros_args(args)[1:]):
        print("usage: pico-fake-agv --ros-args -p name:=value ...\n\nparameters (node /agv_<id>/pico_fake_agv):\n" +
              "\n".join(f"  {f.name:<15} default {f.default!r}" for f in dataclasses.fields(NodeConfig)))
        return 0
    stopped = []
    signal.signal(signal.SIGINT, lambda *_: stopped.append(1))
    signal.signal(signal.SIGTERM, lambda *_: stopped.append(1))
    init_ros(args=args, signal_handler_options=SignalHandlerOptions.NO)
    nodes = []
    try:
        values = command_line_parameters("pico_fake_agv_params")
        try:
            ids = values.pop("ids", None)  # several robots in one process (one DDS participant)
            ids = [values.get("id", 0)] if ids is None else list(ids)
            nodes = [FakeAgvNode(coerce(NodeConfig, {**values, "id": i}, ParamError)) for i in ids]
        except (ParamError, ValueError, OSError, TypeError) as e:  # FakeAgvError, a bad key or map file: one line
            print(f"pico-fake-agv: {e}", file=sys.stderr)
            return 2
        ex = SingleThreadedExecutor()
        for node in nodes:
            ex.add_node(node.node)
        while not stopped and rclpy.ok():
            ex.spin_once(timeout_sec=0.05)
        return 0
    finally:
        for node in nodes:
            node.node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
