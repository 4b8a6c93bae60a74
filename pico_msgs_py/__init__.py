"""PICO's message schemas over standard ROS 2 types (common_interfaces only), and its topics.

Each schema is a frozen dataclass with `to_msg()` and `from_msg(msg, expect)`; `from_msg`
validates and raises a `SchemaError` subclass whose `reason` a node counts before dropping the
message. See pico_msgs_py.agent (protocol messages), .bridge (the AGV bridge contract), .grid (map, poses, clock), .metrics
(/diagnostics), .report (the peer reports without a global tick), .markers (RViz) and .topics (names and QoS). No torch here.
"""
from .agent import ROLES, Beacon, Broadcast, Claim, ClusterMessage, Command, Intent, Observation, Push
from .base import ANY, Expect
from .bridge import AgvPose, ExecState
from .errors import (REASONS, MalformedError, NonFiniteError, RangeError, SchemaError,
                     ShapeError, SpoofError, StaleTickError, UnknownAgentError, VersionError)
from .grid import CellPose, GridFrame, GridMap, clock_msg, tick_time
from .metrics import Metrics
from .report import PeerReport
from .state import State, TickPose

SCHEMAS = (Observation, Beacon, ClusterMessage, Broadcast, Command, Intent, Claim, Push, GridMap, CellPose, Metrics,
           TickPose, State, ExecState, AgvPose, PeerReport)

__all__ = [
    "ANY", "AgvPose", "Beacon", "Broadcast", "CellPose", "Claim", "ClusterMessage", "Command", "ExecState", "Expect", "GridFrame",
    "GridMap", "Intent", "MalformedError", "Metrics", "NonFiniteError", "Observation", "PeerReport", "Push", "REASONS", "ROLES",
    "RangeError", "SCHEMAS", "SchemaError", "ShapeError", "SpoofError", "StaleTickError", "State", "TickPose",
    "UnknownAgentError", "VersionError", "clock_msg", "tick_time",
]
