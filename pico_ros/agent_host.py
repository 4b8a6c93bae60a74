"""The agent process: `pico-agent-host` (several AGV agent nodes in one process, one loaded model,
one executor) and `pico-agent` (one AGV in its own process).

Each AGV keeps its own rclpy node (pico_ros.agent_node: `/agv_<id>/pico_agent`, its own publishers
and its obs, goal subscriptions); the process adds one host node (`pico_agent_host_<pid>`) that
owns the process's single subscription per shared topic (pico_ros.peer_router.PeerRouter), the
deadline timer, /map (for the goal's frame) and the /diagnostics reports. The executor is rclpy's EventsExecutor: the default
SingleThreadedExecutor delivers only a fraction of 64 agents' traffic (FACTS section 6).

    pico-agent-host --ros-args -p ids:=[0,1,2,3] -p n_agents:=8 [-p model:=FILE] [--params-file f.yaml]
    pico-agent      --ros-args -p id:=3 [...]       (python -m pico_ros.agent_host -p id:=3 alike)

Host-only parameters: `fleet_key_file` (pico_msgs_py.auth; empty: the file $PICO_FLEET_KEY_FILE
names, else no authentication), `ids` (or `id` for one agent), `draw_seeds` (each id's
AgentConfig.draw_seed, in the order of ids), `stats_file` (a JSON of every agent's
counters and latencies, written at exit). All others are AgentConfig's (pico_ros.params), the
same for every agent of the process; each agent node declares them too, so they can be
inspected per AGV.
"""
from __future__ import annotations

import dataclasses
import os
import signal
import sys
import time

from models.cpu import freeze_start_up
from pico_ros.agent_node import AgentNode
from pico_ros.batching import BatchingModule, warm_up
from pico_ros.env import init_ros, run_profiled
from pico_ros.params import AGENT_PARAMETERS, AgentConfigError, agent_config
from pico_ros.peer_router import PeerRouter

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


def _draw_seeds(values, ids: list[int]) -> dict:
    """The host's `draw_seeds` (one per id, in the order of ids) as {id: seed}; {} when not given."""
    if values is None:
        return {}
    seeds = list(values)
    if len(seeds) != len(ids) or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds):
        raise AgentConfigError(f"draw_seeds must be {len(ids)} integers >= 0, one per id, got {seeds}")
    return dict(zip(ids, seeds))


class AgentHost:
    """The host node, its router and agent nodes, and the loop."""

    def __init__(self, context=None, single: bool = False):
        import torch
        from rclpy.node import Node

        from models.export import load_model
        from models.policy import DEFAULT_MODEL, AgentPolicy

        self.node = Node(f"pico_agent_host_{os.getpid()}", context=context)
        names = list(AGENT_PARAMETERS) + ["ids", "draw_seeds", "stats_file", "fleet_key_file"]
        values = _param_values(self.node, names)
        self.ids = _ids(values, single)
        self.stats_file = str(values.pop("stats_file", ""))
        from pico_msgs_py import auth

        key = auth.key_from(str(values.pop("fleet_key_file", "")))  # else $PICO_FLEET_KEY_FILE; FleetKeyError
        if key is None:
            self.node.get_logger().warning("no fleet key: peer messages are not authenticated (pico_msgs_py.auth)")
        values.pop("ids", None)
        seeds = _draw_seeds(values.pop("draw_seeds", None), self.ids)
        base = agent_config({**values, "id": self.ids[0]})
        torch.set_num_threads(1)  # many agent processes share few cores
        path = base.model or str(DEFAULT_MODEL)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"PICO model {path} not found: pass -p model:=FILE (`pico export` writes one)")
        loaded = load_model(path)  # loaded once, shared by every agent here
        warm_up(loaded, base.fov)
        self.model = dataclasses.replace(loaded, module=BatchingModule(loaded.module))
        self.router = PeerRouter(self.node, base, self.model.message_size, self.model.module, key)
        self.agents = []
        for i in self.ids:
            cfg = dataclasses.replace(base, id=i, draw_seed=seeds.get(i, base.draw_seed))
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
            from pico_ros.files import write_json

            write_json(self.stats_file, self.router.stats())

    def destroy(self) -> None:
        for n in [self.node] + [a.node for a in self.agents]:
            self.executor.remove_node(n)
            n.destroy_node()
        self.executor.shutdown()


def main(argv: list[str] | None = None, single: bool = False) -> int:
    """Console entry `pico-agent-host --ros-args -p ids:=[...] ...` (single: `pico-agent`)."""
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
        freeze_start_up()  # (the GC's full collections no longer rescan the model and the nodes each tick)
        run_profiled(host.spin, "agent_host")
        return 0
    finally:
        if host is not None:
            host.write_stats()
            host.destroy()
        rclpy.try_shutdown()


def main_one(argv: list[str] | None = None) -> int:
    """Console entry `pico-agent --ros-args -p id:=3 [-p model:=FILE ...] [--params-file f.yaml]`:
    one AGV in its own process."""
    return main(argv, single=True)


if __name__ == "__main__":
    sys.exit(main())
