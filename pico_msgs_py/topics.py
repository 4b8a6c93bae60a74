"""Every topic of the system, its type and its QoS, defined once.

Layout (64 agents in mind, FACTS section 6): the sim talks to each agent on that agent's own
topics under /agv_<id>; the agents talk to each other on shared topics (beacons, cluster,
broadcast, claims with local coordination on, pushes with push on, and the reports of execution without a global tick) that each message's envelope addresses, so a process hosting many agents needs one
subscription per shared topic instead of one per peer (64 x 63 subscriptions cost 525 MB and
seconds of discovery). A shared topic has a writer per agent, and a reader takes each burst of a
phase from all of them: depth 10 lost 23 % at 64 agents, and depth 128 broke 400 agents in 4
processes (every phase timed out: 21 ticks in 417 s), hence 1024 (the same run then equals `pico eval`).

QoS (REP-2003): the map and goals are latched (reliable + transient_local, depth 1) so late
joiners get them, and subscribers must ask for transient_local too. Poses are sensor-like (best
effort). The tick messages (and the debug observations) drive the lockstep: a lost one is a lost
command, so they are reliable. The agents build their observations themselves from /map, their
tick's cell, their goal and their neighbours' states (/pico/states). Commands, protocol messages, /diagnostics and markers are
reliable, volatile.
"""
from __future__ import annotations

from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float32MultiArray, UInt8MultiArray
from visualization_msgs.msg import MarkerArray


def _qos(depth: int, reliable: bool = True, latched: bool = False) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


SHARED_DEPTH = 1024

LATCHED_QOS = _qos(1, latched=True)            # /map, /agv_<id>/goal
# The agents read them with a deeper queue: a burst (another participant's messages on the same
# topic) then does not push the episode's real map or goal out before it is read.
LATCHED_READER_QOS = _qos(8, latched=True)
SENSOR_QOS = _qos(5, reliable=False)           # /agv_<id>/pose
# /agv_<id>/exec (pico_msgs_py.bridge): a late joiner gets the AGV's latest states; deep enough that
# a short move's "moving" is not overwritten by its "idle" before a reader has it.
EXEC_QOS = _qos(10, latched=True)
OBS_QOS = _qos(10)                             # /agv_<id>/obs (debug), /agv_<id>/tick
COMMAND_QOS = _qos(10)                         # /agv_<id>/cmd, /agv_<id>/intent
SHARED_QOS = _qos(SHARED_DEPTH)                # /pico/states, /pico/beacons, /pico/cluster, /pico/broadcast, /pico/claims, /pico/pushes
CLOCK_QOS = _qos(1)                            # /clock (rclpy's time source reads it best effort)
DIAGNOSTICS_QOS = _qos(10)                     # /diagnostics
MARKERS_QOS = _qos(10)                         # /pico/markers (RViz subscribes reliable)

from .names import (BEACONS, BROADCAST, CLAIMS, CLOCK, CLUSTER, DIAGNOSTICS, MAP, MARKERS, PUSHES,  # noqa: F401
                    REPORTS, SIM_NODE, STATES, agent_namespace, cmd_topic, exec_topic, goal_topic, intent_topic, obs_topic, pose_topic,
                    tick_topic)


@dataclass(frozen=True)
class TopicSpec:
    """`name` may hold "<id>" for a per-agent topic. `schema` names the pico_msgs_py schema."""

    name: str
    msg_type: type
    qos: QoSProfile
    schema: str
    publisher: str
    subscribers: str
    only_when: str = ""  # the mode the topic exists in ("": always)

    @property
    def type_name(self) -> str:
        """As the graph API and `ros2 topic list -t` spell it, e.g. std_msgs/msg/UInt8MultiArray."""
        return f"{self.msg_type.__module__.split('.')[0]}/msg/{self.msg_type.__name__}"

    def resolve(self, agent: int | None = None) -> str:
        if "<id>" in self.name:
            if agent is None:
                raise ValueError(f"topic {self.name} needs an agent id")
            return self.name.replace("<id>", str(int(agent)))
        return self.name


TOPICS = (
    TopicSpec(MAP, OccupancyGrid, LATCHED_QOS, "pico.map/1", "sim", "agents, RViz"),
    TopicSpec(CLOCK, Clock, CLOCK_QOS, "-", "sim", "nodes with use_sim_time"),
    TopicSpec("/agv_<id>/tick", Float32MultiArray, OBS_QOS, "pico.tick/1", "sim", "agent <id>"),
    TopicSpec("/agv_<id>/obs", Float32MultiArray, OBS_QOS, "pico.obs/1", "sim", "tools (debug)", "publish_obs on"),
    TopicSpec("/agv_<id>/pose", PoseStamped, SENSOR_QOS, "pico.agv_pose/1", "sim or bridge <id>", "RViz, tools"),
    TopicSpec("/agv_<id>/exec", Float32MultiArray, EXEC_QOS, "pico.exec/1", "sim or bridge <id>", "agent <id>, tools"),
    TopicSpec("/agv_<id>/goal", PoseStamped, LATCHED_QOS, "pico.pose/1", "sim", "RViz, tools"),
    TopicSpec("/agv_<id>/cmd", UInt8MultiArray, COMMAND_QOS, "pico.cmd/2", "agent <id>", "sim or bridge <id>", "shield off"),
    TopicSpec("/agv_<id>/intent", Float32MultiArray, COMMAND_QOS, "pico.intent/1", "agent <id>", "sim", "shield on"),
    TopicSpec(STATES, Float32MultiArray, SHARED_QOS, "pico.state/1", "agents", "agents"),
    TopicSpec(BEACONS, Float32MultiArray, SHARED_QOS, "pico.beacon/2", "agents", "agents"),
    TopicSpec(CLUSTER, Float32MultiArray, SHARED_QOS, "pico.cluster/1", "agents", "agents, sim (role_markers on)"),
    TopicSpec(BROADCAST, Float32MultiArray, SHARED_QOS, "pico.broadcast/1", "agents (heads)", "agents (members)"),
    TopicSpec(CLAIMS, Float32MultiArray, SHARED_QOS, "pico.claim/1", "agents", "agents", "coordinate on"),
    TopicSpec(PUSHES, Float32MultiArray, SHARED_QOS, "pico.push/1", "agents", "agents", "push on"),
    TopicSpec(REPORTS, Float32MultiArray, SHARED_QOS, "pico.report/1", "agents", "agents, monitor", "async on"),
    TopicSpec(DIAGNOSTICS, DiagnosticArray, DIAGNOSTICS_QOS, "pico.metrics/1", "sim, agents", "tools"),
    TopicSpec(MARKERS, MarkerArray, MARKERS_QOS, "pico.markers/1", "sim", "RViz"),
)
TOPIC_BY_NAME = {t.name: t for t in TOPICS}


def _qos_words(q: QoSProfile) -> str:
    rel = "reliable" if q.reliability == ReliabilityPolicy.RELIABLE else "best effort"
    dur = ", transient_local" if q.durability == DurabilityPolicy.TRANSIENT_LOCAL else ""
    return f"{rel}{dur}, depth {q.depth}"


def topic_table() -> str:
    """The topic table as Markdown (pico_msgs_py/README.md embeds it; a test keeps them equal)."""
    rows = ["| topic | type | QoS | schema | publisher | subscribers |", "|---|---|---|---|---|---|"]
    for t in TOPICS:
        when = f" ({t.only_when})" if t.only_when else ""
        rows.append(f"| `{t.name}`{when} | {t.type_name} | {_qos_words(t.qos)} | {t.schema} | "
                    f"{t.publisher} | {t.subscribers} |")
    return "\n".join(rows)


def run_topics(n_agents: int, *, shield: bool, coordinate: bool, publish_obs: bool = False,
               async_exec: bool = False, pushes: bool = False) -> list[tuple[str, TopicSpec]]:
    """Every topic of a lock-step run with `n_agents` agents in that mode, resolved: (name, spec), in
    TOPICS' order (async_exec: /pico/reports too; pushes: /pico/pushes)."""
    mode = {"shield off": not shield, "shield on": shield, "coordinate on": coordinate, "publish_obs on": publish_obs,
            "push on": pushes, "async on": async_exec}
    out = []
    for spec in TOPICS:
        if spec.only_when and not mode[spec.only_when]:
            continue
        out += [(spec.resolve(i), spec) for i in range(n_agents)] if "<id>" in spec.name else [(spec.name, spec)]
    return out
