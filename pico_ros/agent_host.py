"""`pico-agent-host`: several AGV agent nodes in one process, one loaded model, one executor.

Each AGV keeps its own rclpy node (`/agv_<id>/pico_agent`, its own publishers and its obs, goal
subscriptions); the process adds one host node (`pico_agent_host_<pid>`) that owns the process's
single subscription per shared topic (`PeerRouter`), the deadline timer, /map (for the goal's
frame) and the /diagnostics reports. The executor is rclpy's EventsExecutor: the default
SingleThreadedExecutor delivers only a fraction of 64 agents' traffic (FACTS section 6).

    pico-agent-host --ros-args -p ids:=[0,1,2,3] -p n_agents:=8 [-p model:=FILE] [--params-file f.yaml]

Host-only parameters: `ids` (or `id` for one agent), `stats_file` (a JSON of every agent's
counters and latencies, written at exit). All others are AgentConfig's, the same for every agent
of the process; each agent node declares them too, so they can be inspected per AGV.
"""
from __future__ import annotations

import dataclasses
import os
import signal
import sys
import time

from pico_ros.agent_node import IDLE, AgentCore, BatchingModule, PeerBus
from pico_ros.params import AGENT_PARAMETERS, AgentConfig, AgentConfigError, agent_config, agent_parameters
from pico_ros.env import init_ros

POLL_PERIOD_S = 0.01     # deadline timer
DIAG_MAX_DELAY_S = 1.0   # a due /diagnostics report waits at most this long for the agents to be idle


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


class PeerRouter(PeerBus):
    """The process's PeerBus on the wire: one subscription per shared topic, the deadline timer,
    /map (the goals' frame), the start-up readiness check and /diagnostics."""

    def __init__(self, node, cfg: AgentConfig, message_size: int, batcher: BatchingModule | None = None):
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import OccupancyGrid
        from std_msgs.msg import Float32MultiArray

        from pico_msgs_py import topics as t

        super().__init__(cfg, message_size, self._publish, batcher)
        self.node, self.cfg = node, cfg
        self.nodes: dict[int, AgentNode] = {}
        self.frame = None
        self.ready = False
        self.t_created = time.monotonic()
        self.t_discovered: float | None = None
        self._last_diag_tick = -1
        self._diag_due: tuple[int, float] | None = None  # (tick, since): a report to publish between ticks
        self.on_command = self._maybe_report

        # raw: the bytes as sent, so our own echo is told apart without deserializing it
        shared = [("beacon", t.BEACONS), ("cluster", t.CLUSTER), ("cast", t.BROADCAST)]
        if cfg.settings.coordinate:
            shared.append(("claim", t.CLAIMS))
        self.subs = [node.create_subscription(Float32MultiArray, topic, lambda m, k=kind: self.receive(k, m),
                                              t.SHARED_QOS, raw=True)
                     for kind, topic in shared]
        node.create_subscription(OccupancyGrid, t.MAP, self._on_map, t.LATCHED_QOS)
        self.pub_diag = node.create_publisher(DiagnosticArray, t.DIAGNOSTICS, t.DIAGNOSTICS_QOS)
        self.timer = node.create_timer(POLL_PERIOD_S, self._on_timer)

    def add(self, agent: "AgentNode") -> None:
        self.nodes[agent.cfg.id] = agent
        self.agents[agent.cfg.id] = agent.core


    def _publish(self, agent_id: int, kind: str, ros_msg) -> None:
        self.nodes[agent_id].publish(kind, ros_msg)

    def _on_map(self, msg) -> None:
        from pico_msgs_py import GridMap, SchemaError

        try:
            gm = GridMap.from_msg(msg)
        except SchemaError as e:
            self.dropped[f"map_{e.reason}"] += 1
            return
        self.frame = gm.frame
        self.add_map(gm.tick, gm.grid)
        for a in self.nodes.values():  # goals that came before the map's frame: read them now
            if a.goal_fresh:
                a._read_goal()

    def _on_timer(self) -> None:
        if not self.ready:
            self._check_ready()
        now = time.monotonic()
        self.poll(now)
        if self._diag_due is not None:
            idle = not self.pending_obs and all(a.phase == IDLE for a in self.agents.values())
            if idle or now - self._diag_due[1] > DIAG_MAX_DELAY_S:
                self.publish_diagnostics(self._diag_due[0])
                self._diag_due = None

    def _check_ready(self) -> None:
        """Ready once the shared publishers of all n_agents agents are discovered (any number when
        n_agents is 0) and settle_s has passed, or after ready_timeout_s whatever discovery says."""
        now = time.monotonic()
        if self.t_discovered is None:
            seen = min(s.get_publisher_count() for s in self.subs)
            full = seen >= self.n
            if full or now - self.t_created >= self.cfg.ready_timeout_s:
                if not full:
                    self.node.get_logger().warning(
                        f"only {seen} of {self.n} agents discovered after {self.cfg.ready_timeout_s} s; "
                        "starting anyway")
                self.t_discovered = now
        if self.t_discovered is not None and now - self.t_discovered >= self.cfg.settle_s:
            for a in self.nodes.values():
                a.make_ready()
            self.ready = True

    def _maybe_report(self, core: AgentCore) -> None:
        """Due every diagnostics_every ticks; published by the timer once the process is between
        ticks (building 64 agents' reports takes milliseconds that the tick's commands should not wait)."""
        every, tick = self.cfg.diagnostics_every, core.tick
        if every and tick // every > self._last_diag_tick // every:
            self._last_diag_tick = tick
            self._diag_due = (tick, time.monotonic())

    def publish_diagnostics(self, tick: int) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from std_msgs.msg import Header

        from pico_msgs_py import Metrics, tick_time

        statuses = [Metrics(f"agv_{i}", max(a.episode, 0), tick, a.report()).to_status()
                    for i, a in sorted(self.agents.items())]
        host = {"agents": len(self.agents), **{f"dropped_{k}": v for k, v in sorted(self.dropped.items())}}
        statuses.append(Metrics(self.node.get_name(), 0, tick, host).to_status())
        self.pub_diag.publish(DiagnosticArray(header=Header(stamp=tick_time(tick)), status=statuses))

    def stats(self) -> dict:
        out = {"node": self.node.get_name(), "pid": os.getpid(), **super().stats()}
        out["latency_s"] = {str(i): {k: list(v) for k, v in a.latency.items()} for i, a in sorted(self.agents.items())}
        return out


# --- the process -------------------------------------------------------------------------------


def _param_values(node, names) -> dict:
    """Values of the node's parameters given on the command line or in a params file."""
    from rcl_interfaces.msg import ParameterDescriptor

    desc = ParameterDescriptor(dynamic_typing=True)
    out = {}
    for name in names:
        p = node.declare_parameter(name, None, desc)
        if p.value is not None:
            out[name] = p.value
    return out


def _ids(values: dict, single: bool) -> list[int]:
    if single or "id" in values:
        if "ids" in values and "id" in values:
            raise AgentConfigError("give id or ids, not both")
        if "id" not in values:
            raise AgentConfigError("parameter id (the AGV's id) is required: --ros-args -p id:=N")
        ids = [values["id"]]
    else:
        if "ids" not in values:
            raise AgentConfigError("parameter ids (the AGVs this process hosts) is required: -p ids:=[0,1]")
        ids = list(values["ids"])
    if not ids or any(isinstance(i, bool) or not isinstance(i, int) for i in ids) or len(set(ids)) != len(ids):
        raise AgentConfigError(f"ids must be distinct integers, got {ids}")
    return [int(i) for i in ids]


def warm_up(model, fov: int, runs: int = 3) -> None:
    """Run the model a few times on zeros: TorchScript optimises a method on its first calls,
    which made an agent's first tick take ~0.4 s and miss its peers' deadlines."""
    import torch

    hs, ms = model.hidden_size, model.message_size
    with torch.inference_mode():
        for _ in range(runs):
            feats, *_ = model.module.encode(torch.zeros(1, 4, fov, fov), torch.zeros(1, 3),
                                            torch.zeros(1, hs), torch.zeros(1, hs))
            model.module.act(feats, torch.zeros(1, ms))


class AgentHost:
    """The host node, its router and agent nodes, and the loop."""

    def __init__(self, context=None, single: bool = False):
        import torch
        from rclpy.node import Node

        from models.export import load_model
        from models.policy import DEFAULT_MODEL, AgentPolicy

        self.node = Node(f"pico_agent_host_{os.getpid()}", context=context)
        names = list(AGENT_PARAMETERS) + ["ids", "stats_file"]
        values = _param_values(self.node, names)
        self.ids = _ids(values, single)
        self.stats_file = str(values.pop("stats_file", ""))
        values.pop("ids", None)
        base = agent_config({**values, "id": self.ids[0]})
        torch.set_num_threads(1)  # many agent processes share few cores
        path = base.model or str(DEFAULT_MODEL)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"PICO model {path} not found: pass -p model:=FILE (`pico export` writes one)")
        loaded = load_model(path)  # loaded once, shared by every agent here
        warm_up(loaded, base.fov)
        self.model = dataclasses.replace(loaded, module=BatchingModule(loaded.module))
        self.router = PeerRouter(self.node, base, self.model.message_size, self.model.module)
        self.agents = []
        for i in self.ids:
            cfg = dataclasses.replace(base, id=i)
            if cfg.n_agents and i >= cfg.n_agents:
                raise AgentConfigError(f"id {i} is not one of the {cfg.n_agents} agents")
            a = AgentNode(cfg, AgentPolicy(self.model, i, cfg.policy_config()), self.router, context)
            self.router.add(a)
            self.agents.append(a)
        from rclpy.experimental.events_executor import EventsExecutor

        self.executor = EventsExecutor(context=context)
        for n in [self.node] + [a.node for a in self.agents]:
            self.executor.add_node(n)
        self.stop_requested = False

    def spin(self, seconds: float | None = None) -> None:
        end = None if seconds is None else time.monotonic() + seconds
        while not self.stop_requested and (end is None or time.monotonic() < end):
            self.executor.spin_once(timeout_sec=0.05)

    def write_stats(self) -> None:
        if self.stats_file:
            from pico_ros.sim_node import write_json

            write_json(self.stats_file, self.router.stats())

    def destroy(self) -> None:
        for n in [self.node] + [a.node for a in self.agents]:
            self.executor.remove_node(n)
            n.destroy_node()
        self.executor.shutdown()


def main(argv: list[str] | None = None, single: bool = False) -> int:
    """Console entry `pico-agent-host --ros-args -p ids:=[...] ...`."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    args = list(sys.argv if argv is None else argv)
    init_ros(args=args, signal_handler_options=SignalHandlerOptions.NO)
    host = None
    prog = "pico-agent" if single else "pico-agent-host"
    stopped = []

    def stop(signum, frame):  # installed first: a stop during the model's loading is clean too
        stopped.append(signum)
        if host is not None:
            host.stop_requested = True

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    try:
        try:
            host = AgentHost(single=single)
        except (AgentConfigError, ValueError, OSError) as e:
            print(f"{prog}: {e}", file=sys.stderr)
            return 2
        host.stop_requested = bool(stopped)
        host.spin()
        return 0
    finally:
        if host is not None:
            host.write_stats()
            host.destroy()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
