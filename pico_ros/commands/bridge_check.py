"""`pico bridge-check --id N`: check a running bridge (a real AGV's driver, `pico fake-agv`) against
the bridge contract (pico_msgs_py.bridge), clause by clause (pico_ros.bridge_check); exit 0 when
every clause passes, 1 otherwise. It drives the AGV: a stay, one move to a free neighbour and
back, and one command to a non-adjacent cell, so run it on an AGV that may move."""
from __future__ import annotations

import sys
import time

HELP = "check a running AGV bridge against the bridge contract (PASS/FAIL per clause)"


def add_arguments(p):
    p.add_argument("--id", type=int, required=True, help="the AGV (agent) id: topics /agv_<id>/...")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the bridge, and per move")
    p.add_argument("--map", default="", help="a MovingAI .map instead of /map")
    p.add_argument("--resolution", type=float, default=1.0, help="metres per cell, with --map")
    p.add_argument("--fleet-key-file", default="", help="the fleet key (else $PICO_FLEET_KEY_FILE; none: unsealed)")


def run(args) -> int:
    from sim.errors import InputError

    if args.id < 0 or not args.timeout > 0:
        raise InputError("--id must be >= 0 and --timeout > 0")
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from pico_ros.env import init_ros

    init_ros(args=[], signal_handler_options=SignalHandlerOptions.NO)
    try:
        checker = _Adapter(args).run()
    finally:
        rclpy.try_shutdown()
    from pico_ros.bridge_check import format_report

    rows = checker.report()
    print(format_report(args.id, rows))
    return 0 if all(ok for _, ok, _ in rows) else 1


class _Adapter:
    """The rclpy side: subscriptions feed the Checker, its commands go out on /agv_<id>/cmd."""

    def __init__(self, args):
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import OccupancyGrid
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from std_msgs.msg import Float32MultiArray, UInt8MultiArray

        from pico_msgs_py import GridMap, auth
        from pico_msgs_py import topics as t
        from pico_ros.bridge_check import Checker

        self.args, self.t = args, t
        self.checker = Checker(args.id, args.timeout)
        key = auth.key_from(args.fleet_key_file)
        self.signer = auth.Signer(key, str(args.id)) if key is not None else None  # as agent <id>
        self.verifier = auth.Verifier(key)
        self.node = Node(f"pico_bridge_check_{args.id}")
        self.exec_topic, self.cmd_topic = t.exec_topic(args.id), t.cmd_topic(args.id)
        self.node.create_subscription(Float32MultiArray, self.exec_topic, self._on_exec, t.EXEC_QOS, raw=True)
        self.node.create_subscription(PoseStamped, t.pose_topic(args.id), self._on_pose, t.SENSOR_QOS)
        self.pub = self.node.create_publisher(UInt8MultiArray, self.cmd_topic, t.COMMAND_QOS)
        if args.map:
            from sim.movingai import read_map

            g = GridMap(read_map(args.map), args.resolution)
            self.checker.on_map(g.grid, g.frame)
        else:
            self.node.create_subscription(OccupancyGrid, t.MAP, self._on_map, t.LATCHED_READER_QOS)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)

    def _on_map(self, msg):
        from pico_msgs_py import GridMap, SchemaError

        try:
            g = GridMap.from_msg(msg)
        except SchemaError:
            return  # not a map of ours: the discovery clause says so if none comes
        self.checker.on_map(g.grid, g.frame)

    def _on_exec(self, raw: bytes):
        from pico_msgs_py import Expect, SchemaError
        from pico_msgs_py.bridge import BRIDGE_SENDER, ExecState
        from pico_msgs_py.cdr import CDRError, read_multiarray

        c = self.checker
        shape = c.grid.shape if c.grid is not None else None
        try:
            m = self.verifier.open(read_multiarray(raw), self.exec_topic, {BRIDGE_SENDER})[1]
            c.on_exec(time.monotonic(), ExecState.from_msg(m, Expect(shape=shape)))
        except (SchemaError, CDRError) as e:
            c.on_exec(time.monotonic(), None, str(e))

    def _on_pose(self, msg):
        from pico_msgs_py import SchemaError
        from pico_msgs_py.bridge import AgvPose

        c = self.checker
        if c.frame is None:
            return  # judged once the map is in
        try:
            c.on_pose(time.monotonic(), AgvPose.from_msg(msg, c.frame))
        except SchemaError as e:
            c.on_pose(time.monotonic(), None, str(e))

    def run(self):
        c = self.checker
        while not c.done:
            self.executor.spin_once(timeout_sec=0.02)
            cmd = c.poll(time.monotonic())
            if cmd is not None:
                end = time.monotonic() + 2.0  # the bridge's subscription may not be matched yet
                while self.pub.get_subscription_count() == 0 and time.monotonic() < end:
                    self.executor.spin_once(timeout_sec=0.02)
                raw = cmd.to_bytes()
                self.pub.publish(self.signer.seal_bytes(raw, self.cmd_topic, "u1") if self.signer else raw)
        self.node.destroy_node()
        return c
