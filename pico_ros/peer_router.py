"""The agent process's PeerBus on the wire (rclpy): one subscription per shared topic for all the
process's agents, the deadline timer, /map (the goals' frame), the start-up readiness check and
the /diagnostics reports."""
from __future__ import annotations

import os
import time

from pico_ros.agent_node import AgentNode
from pico_ros.agent_protocol import IDLE, AgentCore, PeerBus
from pico_ros.params import AgentConfig

POLL_PERIOD_S = 0.01     # deadline timer
DIAG_MAX_DELAY_S = 1.0   # a due /diagnostics report waits at most this long for the agents to be idle


class PeerRouter(PeerBus):
    """The process's PeerBus on the wire: one subscription per shared topic, the deadline timer,
    /map (the goals' frame), the start-up readiness check and /diagnostics."""

    def __init__(self, node, cfg: AgentConfig, message_size: int, batcher=None, key: bytes | None = None):
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import OccupancyGrid
        from std_msgs.msg import Float32MultiArray

        from pico_msgs_py import topics as t

        super().__init__(cfg, message_size, self._publish, batcher, key)
        self.node, self.cfg = node, cfg
        self.nodes: dict[int, AgentNode] = {}
        self.frame = None
        self.ready = False
        self.t_created = time.monotonic()
        self.t_discovered: float | None = None
        self._last_diag_tick = -1
        self._diag_due: tuple[int, float] | None = None  # (tick, since): a report to publish between ticks
        self.on_command = self._maybe_report
        self.local_only = self._local_only

        # raw: the bytes as sent, so our own echo is told apart without deserializing it
        shared = [("state", t.STATES), ("beacon", t.BEACONS), ("cluster", t.CLUSTER), ("cast", t.BROADCAST)]
        if cfg.settings.coordinate:
            shared.append(("claim", t.CLAIMS))
        if cfg.settings.push:
            shared.append(("push", t.PUSHES))
        self.subs = [node.create_subscription(Float32MultiArray, topic, lambda m, k=kind: self.receive(k, m),
                                              t.SHARED_QOS, raw=True)
                     for kind, topic in shared]
        # raw: bytes that are no OccupancyGrid are counted too (rclpy would drop them unseen)
        node.create_subscription(OccupancyGrid, t.MAP, self._on_map, t.LATCHED_READER_QOS, raw=True)
        self.pub_diag = node.create_publisher(DiagnosticArray, t.DIAGNOSTICS, t.DIAGNOSTICS_QOS)
        self.timer = node.create_timer(POLL_PERIOD_S, self._on_timer)

    def add(self, agent: "AgentNode") -> None:
        self.nodes[agent.cfg.id] = agent
        self.agents[agent.cfg.id] = agent.core


    def _publish(self, agent_id: int, kind: str, ros_msg) -> bool:
        return self.nodes[agent_id].publish(kind, ros_msg)

    def _local_only(self, agent_id: int, kind: str) -> bool:
        """PeerBus.local_only: once ready, the only subscription matched by this agent's publisher
        of `kind` is our own (one process hosting all agents). PeerBus then delivers the message
        to our agents without sealing or sending it (its echo would be all that came back: a seal,
        ~20 us of DDS and a callback per message). A recorder, a tool or an agent process that
        subscribes later is matched, and gets the messages, sealed, from then on."""
        return self.ready and self.nodes[agent_id].pub[kind].get_subscription_count() <= 1

    def log(self, line: str) -> None:
        self.node.get_logger().warning(line)

    def _on_map(self, raw: bytes) -> None:
        from nav_msgs.msg import OccupancyGrid
        from rclpy.serialization import deserialize_message

        from pico_msgs_py import GridMap, SchemaError
        from pico_msgs_py import topics as t

        try:
            try:
                msg = deserialize_message(raw, OccupancyGrid)
            except Exception:  # noqa: BLE001 - bytes that are no OccupancyGrid
                why = "malformed"
            else:
                gm = GridMap.from_msg(msg)
                why = self.add_map(gm.tick, gm.grid)  # another size than the run's, stale, ...: ours stays
        except SchemaError as e:
            why = e.reason
        except Exception as e:  # noqa: BLE001
            why = "error"
            self.log(f"error reading /map: {e!r}")
        if why is not None:
            self.counts.count(t.MAP, why)
            self.dropped[f"map_{why}"] += 1
            return
        self.counts.count(t.MAP)
        self.frame = gm.frame
        for a in self.nodes.values():  # goals that came before the map's frame: read them now
            a.read_pending_goals()

    def _on_timer(self) -> None:
        if not self.ready:
            self._check_ready()
        now = time.monotonic()
        for a in self.nodes.values():
            a.flush_cmd()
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
        host = {"agents": len(self.agents), **{f"dropped_{k}": v for k, v in sorted(self.dropped.items())},
                **self.counts.metric_values()}
        statuses.append(Metrics(self.node.get_name(), 0, tick, host).to_status())
        self.pub_diag.publish(DiagnosticArray(header=Header(stamp=tick_time(tick)), status=statuses))

    def stats(self) -> dict:
        out = {"node": self.node.get_name(), "pid": os.getpid(), **super().stats()}
        out["latency_s"] = {str(i): {k: list(v) for k, v in a.latency.items()} for i, a in sorted(self.agents.items())}
        return out
