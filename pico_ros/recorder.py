"""`pico-record`: one rclpy node that writes every topic of a run to a rosbag2 bag in MCAP.

What `ros2 bag record -a -s mcap` writes, without a ROS install: a folder with metadata.yaml and
<name>.mcap (ros2msg schemas, cdr messages, each topic's offered QoS profiles in the metadata
and the channel), written by the rosbags library (pico_ros.bag). Messages are taken raw
(subscriptions with raw=True: the CDR bytes as they came off the wire, never deserialized), each
stamped with its receive time.

Subscriptions: the run's topics (parameter `topics`, from pico_msgs_py.topics.run_topics) are
subscribed at start-up with their specified QoS, before any publisher exists, so that nothing
of tick 0 is missed. pico run starts it, then the agents; once it has matched their publishers
(parameter `publishers`) it writes `ready_file` and pico run starts the sim, which waits for this
node's subscriptions on the sim's own topics before tick 0. Every other
topic the graph shows (/rosout, /parameter_events, a tool's topic) is subscribed when it
appears, with the QoS that matches its publishers (REP-2003, as rosbag2 adapts it): reliable
only if every publisher is, transient_local only if every publisher is (so the latched /map of
a late joiner still arrives). SIGINT or SIGTERM: take what is still queued, close the bag.
"""
from __future__ import annotations

import importlib
import signal
import sys
import time
from pathlib import Path

from pico_ros.env import init_ros

DISCOVERY_S = 0.25   # how often the graph is read for new topics
DRAIN_S = 0.5        # after a stop request, spin this long for messages still in flight
READER_DEPTH = 1000  # a reader's queue: the callback only appends, but a burst must not overwrite


def msg_class(type_name: str):
    """The rclpy message class of 'pkg/msg/Name'."""
    pkg, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def reader_qos(offered):
    """REP-2003 matching for a recorder: reliable / transient_local only when every publisher offers it."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    offered = list(offered)
    reliable = bool(offered) and all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
    latched = bool(offered) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=READER_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def _is_hidden(name: str) -> bool:
    return any(part.startswith("_") for part in name.split("/"))


class Recorder:
    def __init__(self, context=None, overrides: dict | None = None):
        """Parameters: bag (the folder, required, must not exist), topics (subscribed at once),
        publishers (['topic=count', ...]: ready_file is written once these topics have that many
        publishers matched), ready_file, custom_data (['key=value', ...], into the metadata)."""
        from rcl_interfaces.msg import ParameterDescriptor
        from rclpy.node import Node

        from pico_msgs_py.topics import TOPIC_BY_NAME
        from pico_ros.bag import BagWriter

        self.node = Node("pico_recorder", context=context)
        desc = ParameterDescriptor(dynamic_typing=True)
        p = {k: self.node.declare_parameter(k, (overrides or {}).get(k), desc).value
             for k in ("bag", "topics", "publishers", "ready_file", "custom_data")}
        if not p["bag"]:
            raise ValueError("parameter bag (the bag's folder) is required")
        self.ready_file = p["ready_file"] or ""
        self.expect = {k: int(v) for k, v in (kv.split("=", 1) for kv in (p["publishers"] or []))}
        self.ready = False
        custom = dict(kv.split("=", 1) for kv in (p["custom_data"] or []) if "=" in kv)
        self.bag = BagWriter(p["bag"], custom)
        self.subs: dict[str, object] = {}
        self.types: dict[str, str] = {}
        self.offered: dict[str, list] = {}  # publishers' QoS of topics with no message yet
        self.stop_requested = False
        for name in p["topics"] or []:
            spec = TOPIC_BY_NAME.get(name) or TOPIC_BY_NAME.get(_agent_pattern(name))
            if spec is None:
                self.bag.abort()
                raise ValueError(f"{name} is not a topic of pico_msgs_py.topics")
            self._subscribe(name, spec.type_name, _with_depth(spec.qos))
        self.timer = self.node.create_timer(DISCOVERY_S, self.discover)

    def _subscribe(self, name: str, type_name: str, qos) -> None:
        self.types[name] = type_name
        self.subs[name] = self.node.create_subscription(msg_class(type_name), name, self._on_message(name, type_name),
                                                        qos, raw=True)

    def _on_message(self, name: str, type_name: str):
        def cb(data: bytes):
            if not self.bag.has(name):  # the first message: its publishers are known now
                self.bag.add_topic(name, type_name, [p.qos_profile for p in self.node.get_publishers_info_by_topic(name)])
            self.bag.write(name, time.time_ns(), data)
        return cb

    def discover(self) -> None:
        """Subscribe to topics that appeared in the graph since the last look (and note the
        publishers of topics still without a message: a topic listed with 0 messages has them)."""
        if not self.ready and all(name in self.subs and self.subs[name].get_publisher_count() >= n
                                  for name, n in self.expect.items()):
            self.ready = True
            if self.ready_file:
                Path(self.ready_file).write_text("ready\n")
        for name in self.types:
            if not self.bag.has(name):
                pubs = self.node.get_publishers_info_by_topic(name)
                if pubs:
                    self.offered[name] = [p.qos_profile for p in pubs]
        for name, types in self.node.get_topic_names_and_types():
            if name in self.subs or _is_hidden(name) or len(types) != 1:
                continue
            pubs = self.node.get_publishers_info_by_topic(name)
            if not pubs:
                continue  # only subscribers so far: the QoS to match is not known yet
            try:
                self._subscribe(name, types[0], reader_qos(p.qos_profile for p in pubs))
            except (ImportError, AttributeError, ValueError) as e:  # a type this install lacks
                self.node.get_logger().warning(f"not recording {name} ({types[0]}): {e}")
                self.subs[name] = None
                self.types.pop(name, None)

    def run(self) -> int:
        from rclpy.executors import SingleThreadedExecutor

        ex = SingleThreadedExecutor(context=self.node.context)
        ex.add_node(self.node)
        while not self.stop_requested:
            ex.spin_once(timeout_sec=0.1)
        end = time.monotonic() + DRAIN_S
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        ex.remove_node(self.node)
        ex.shutdown()
        return 0

    def close(self) -> dict:
        for name, type_name in self.types.items():  # subscribed, never a message: listed with 0
            if not self.bag.has(name):
                self.bag.add_topic(name, type_name, self.offered.get(name, []))
        counts = self.bag.close()
        self.node.destroy_node()
        return counts


def _agent_pattern(name: str) -> str:
    parts = name.split("/")  # /agv_7/obs -> /agv_<id>/obs
    if len(parts) == 3 and parts[1].startswith("agv_") and parts[1][4:].isdigit():
        return f"/agv_<id>/{parts[2]}"
    return name


def _with_depth(qos):
    from rclpy.qos import QoSProfile

    return QoSProfile(history=qos.history, depth=max(qos.depth, READER_DEPTH), reliability=qos.reliability,
                      durability=qos.durability)


def usage() -> str:
    return ("usage: pico-record --ros-args -p bag:=DIR [-p topics:=\"['/map', ...]\"] [-p ready_file:=F]\n"
            "  [-p publishers:=\"['/pico/beacons=16', ...]\"] [-p custom_data:=\"['key=value', ...]\"]\n"
            "Records the listed topics from the start and every other topic as it appears, until SIGINT.")


def main(argv: list[str] | None = None) -> int:
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from rclpy.utilities import remove_ros_args

    args = list(sys.argv if argv is None else argv)
    if any(a in ("-h", "--help") for a in remove_ros_args(args)[1:]):
        print(usage())
        return 0
    init_ros(args=args, signal_handler_options=SignalHandlerOptions.NO)
    rec = None
    try:
        try:
            rec = Recorder()
        except (ValueError, OSError) as e:
            print(f"pico-record: {e}", file=sys.stderr)
            return 2

        def stop(signum, frame):
            rec.stop_requested = True

        signal.signal(signal.SIGINT, stop)
        signal.signal(signal.SIGTERM, stop)
        return rec.run()
    finally:
        if rec is not None:
            counts = rec.close()
            print(f"pico-record: {sum(counts.values())} messages on {len(counts)} topics", flush=True)
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
