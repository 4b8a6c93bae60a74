"""The AGV bridge contract: what a bridge between one AGV and its PICO agent publishes and takes.

A bridge is whatever moves AGV <id>: the sim node (all AGVs at once, in lock-step ticks),
`pico-fake-agv` (one simulated robot on its own clock) or a real AGV's driver. Every topic has a
standard ROS 2 type (common_interfaces), so any ROS 2 install can echo it. Docs: docs/real-fleet.md.

  topic              type                       QoS (REP-2003)                   schema            dir
  /map               nav_msgs/OccupancyGrid     reliable, transient_local, 1     pico.map/1        -> bridge
  /agv_<id>/pose     geometry_msgs/PoseStamped  best effort, volatile, 5         pico.agv_pose/1   bridge ->
  /agv_<id>/exec     std_msgs/Float32MultiArray reliable, transient_local, 10    pico.exec/1       bridge ->
  /agv_<id>/cmd      std_msgs/UInt8MultiArray   reliable, volatile, 10           pico.cmd/2        -> bridge

Frames (REP-103/105): poses in frame "map", metres, x east, y north, z = 0, the orientation a unit
quaternion about z (the heading; the agents ignore it). Cell (row, col) of the H x W map with
resolution r has its centre at x = (col + 0.5) r, y = (H - row - 0.5) r (pico_msgs_py.grid:
GridFrame, the /map OccupancyGrid's resolution, origin (0, 0)).

pico.agv_pose/1 (AgvPose): idle, the AGV stands on its cell's centre (within CENTRE_TOL cells);
moving or stalled from A to B, it lies on the segment between their centres (within CENTRE_TOL).
Stamped with the bridge's clock (ROS time; the sim's /clock with use_sim_time).

pico.exec/1 (ExecState), label only (pico_msgs_py.envelope):

    pico.exec/1 agent=3 tick=12 state=moving row=4 col=5 dest_row=4 dest_col=6 sec=17 nanosec=500000000 refused=0 why=none

  state    idle     standing on (row, col); dest = (row, col); it takes a command with tick >= `tick`
           moving   driving from (row, col) to the 4-neighbour (dest_row, dest_col), command `tick`
           stalled  on its way from (row, col) to dest but not moving (it holds both cells)
           fault    it cannot take commands; it holds (row, col) and dest (its cell or a neighbour)
  tick     idle: the lowest tick of the next command it takes (0 at start, a finished command's
           tick + 1); moving / stalled: the tick of the command it is carrying out
  sec, nanosec  the stamp, the bridge's clock
  refused  how many commands it has refused since it started (monotonic)
  why      the reason of the last refusal: none, non_adjacent (not its cell nor a 4-neighbour),
           blocked (an obstacle of the map), off_map, busy (not idle), stale (tick behind `tick`)

pico.cmd/2 (pico_msgs_py.agent.Command): agent -> bridge, `agent tick row col`, the next cell to
drive to (its own cell: stay). A bridge takes a command only from its own agent (agent = <id>,
and with a fleet key only sealed by that agent: pico_msgs_py.auth), while idle, with tick >= its
`tick` (the lock-step sim takes exactly the current tick). A legal command is answered within
ACK_TIMEOUT_S by a state with that tick (moving or stalled; for a stay, idle with tick + 1), a
refused one by a state whose `refused` went up, the AGV standing where it was. Malformed,
spoofed, unsealed or foreign commands are dropped and counted, not refused (no answer).

A late joiner of /agv_<id>/exec receives up to 10 past states (transient_local): the one with the
latest stamp is the AGV's state.

Rates: an exec state on every change and at least every HEARTBEAT_S; a pose at least every
HEARTBEAT_S and at every change of state (pico-fake-agv sends poses at 10 Hz while it moves).
A consumer that hears no exec state from a bridge for TIMEOUT_S treats its AGV as in fault
at its last reported cells. Times are in the bridge's clock (for the sim: 1 tick = 1 s).
With a fleet key a bridge seals its exec states as sender "sim" (the world's side).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import PoseStamped

from .agent import Command
from .base import ANY, Expect, Schema, check_cell, check_int, check_sender, read_layout
from .envelope import parse_label, to_int
from .errors import MalformedError, NonFiniteError, RangeError
from .grid import FRAME, GridFrame
from .state import LabelOnly
from .names import cmd_topic, exec_topic, pose_topic  # noqa: F401  (the contract's topics)

IDLE, MOVING, STALLED, FAULT = "idle", "moving", "stalled", "fault"
STATES = (IDLE, MOVING, STALLED, FAULT)
REFUSALS = ("none", "non_adjacent", "blocked", "off_map", "busy", "stale")

HEARTBEAT_S = 1.0      # the longest gap between two exec states, and between two poses
TIMEOUT_S = 3.0        # no exec state for this long: the AGV is taken to be in fault
ACK_TIMEOUT_S = 1.0    # a command's answer (a state with its tick, or a refusal) comes within this
CENTRE_TOL = 0.1       # cells: how far a reported pose may be off its cell centre / segment
BRIDGE_SENDER = "sim"  # the sender a bridge seals its exec states with (pico_msgs_py.auth)

__all__ = ["ACK_TIMEOUT_S", "AgvPose", "BRIDGE_SENDER", "CENTRE_TOL", "Command", "ExecState", "FAULT",
           "HEARTBEAT_S", "IDLE", "MOVING", "REFUSALS", "STALLED", "STATES", "TIMEOUT_S", "refusal",
           "segment_offset"]


def _neighbours(a: tuple[int, int], b: tuple[int, int]) -> bool:
    return abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1


@dataclass(frozen=True, eq=False)
class ExecState(LabelOnly):
    """Bridge -> agent <id> (and tools): what the AGV is doing, on /agv_<id>/exec."""

    NAME, VERSION = "pico.exec", 1
    KEYS = ("agent", "tick", "state", "row", "col", "dest_row", "dest_col", "sec", "nanosec", "refused", "why")
    INTS = ("agent", "tick", "row", "col", "dest_row", "dest_col", "sec", "nanosec", "refused")
    AXES = ("none",)

    agent: int
    tick: int
    state: str
    row: int
    col: int
    dest_row: int = -1   # -1: its own cell
    dest_col: int = -1
    sec: int = 0
    nanosec: int = 0
    refused: int = 0
    why: str = "none"

    def __post_init__(self):
        n = self.NAME
        if self.dest_row < 0 or self.dest_col < 0:
            object.__setattr__(self, "dest_row", self.row)
            object.__setattr__(self, "dest_col", self.col)
        for k in self.INTS:
            object.__setattr__(self, k, check_int(n, k, getattr(self, k)))
        if self.nanosec >= 10**9:
            raise RangeError(n, f"nanosec={self.nanosec} is not below 10^9")
        if self.state not in STATES:
            raise RangeError(n, f"state {self.state!r} is not one of {STATES}")
        if self.why not in REFUSALS:
            raise RangeError(n, f"why {self.why!r} is not one of {REFUSALS}")
        cell, dest = self.cell, self.dest
        if self.state == IDLE and dest != cell:
            raise RangeError(n, f"idle at {cell} with dest {dest}: an idle AGV's dest is its cell")
        if self.state in (MOVING, STALLED) and not _neighbours(cell, dest):
            raise RangeError(n, f"{self.state} from {cell} to {dest}: not a 4-neighbour")
        if self.state == FAULT and dest != cell and not _neighbours(cell, dest):
            raise RangeError(n, f"fault between {cell} and {dest}: not the cell nor a 4-neighbour")

    @property
    def cell(self) -> tuple[int, int]:
        return (self.row, self.col)

    @property
    def dest(self) -> tuple[int, int]:
        return (self.dest_row, self.dest_col)

    @property
    def stamp_s(self) -> float:
        return self.sec + self.nanosec * 1e-9

    @property
    def held(self) -> tuple[tuple[int, int], ...]:
        """The cells the AGV may occupy now: its cell, and dest when on its way (or in fault) there."""
        return (self.cell,) if self.dest == self.cell else (self.cell, self.dest)

    def check(self, expect: Expect = ANY) -> "ExecState":
        check_sender(self.NAME, self.agent, expect)
        check_cell(self.NAME, "cell", self.row, self.col, expect)
        check_cell(self.NAME, "dest", self.dest_row, self.dest_col, expect)
        return self

    @classmethod
    def from_msg(cls, msg, expect: Expect = ANY) -> "ExecState":
        label, _ = read_layout(cls.NAME, msg, cls.AXES, offset=0)
        raw = parse_label(label, cls.NAME, cls.VERSION, cls.KEYS)
        ints = {k: to_int(cls.NAME, k, raw[k]) for k in cls.INTS}
        return cls(**ints, state=raw["state"], why=raw["why"]).check(expect)


@dataclass(frozen=True, eq=False)
class AgvPose(Schema):
    """Bridge -> tools and agents: the AGV's pose in the map frame, on /agv_<id>/pose (PoseStamped).

    x, y metres, yaw radians (about z), the stamp (sec, nanosec) of the bridge's clock."""

    NAME, VERSION = "pico.agv_pose", 1

    x: float
    y: float
    yaw: float = 0.0
    sec: int = 0
    nanosec: int = 0

    def __post_init__(self):
        n = self.NAME
        for k in ("x", "y", "yaw"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise MalformedError(n, f"{k} must be a number, got {type(v).__name__}")
            if not math.isfinite(float(v)):
                raise NonFiniteError(n, f"{k} = {v} is not finite")
            object.__setattr__(self, k, float(v))
        for k in ("sec", "nanosec"):
            object.__setattr__(self, k, check_int(n, k, getattr(self, k)))
        if self.nanosec >= 10**9:
            raise RangeError(n, f"nanosec={self.nanosec} is not below 10^9")

    @property
    def stamp_s(self) -> float:
        return self.sec + self.nanosec * 1e-9

    @classmethod
    def at(cls, frame: GridFrame, row: float, col: float, yaw: float = 0.0, stamp_s: float = 0.0) -> "AgvPose":
        """The pose at fractional cell coordinates (row, col) (a cell centre when both are whole)."""
        x, y = frame.cell_to_xy(row, col)
        sec = int(math.floor(stamp_s))
        return cls(x, y, yaw, sec, min(int(round((stamp_s - sec) * 1e9)), 10**9 - 1))

    def cell_coords(self, frame: GridFrame) -> tuple[float, float]:
        """(row, col) as floats: the inverse of GridFrame.cell_to_xy."""
        return frame.height - self.y / frame.resolution - 0.5, self.x / frame.resolution - 0.5

    def to_msg(self) -> PoseStamped:
        msg = PoseStamped()
        msg.header.frame_id = FRAME
        msg.header.stamp.sec, msg.header.stamp.nanosec = self.sec, self.nanosec
        msg.pose.position.x, msg.pose.position.y = self.x, self.y
        msg.pose.orientation.z, msg.pose.orientation.w = math.sin(self.yaw / 2), math.cos(self.yaw / 2)
        return msg

    @classmethod
    def from_msg(cls, msg, frame: GridFrame, expect: Expect = ANY) -> "AgvPose":
        """Checked: frame "map", finite, z = 0, a unit quaternion about z, inside the map's rectangle."""
        n = cls.NAME
        if msg.header.frame_id != FRAME:
            raise MalformedError(n, f"frame_id {msg.header.frame_id!r}, expected {FRAME!r}")
        p, q = msg.pose.position, msg.pose.orientation
        vals = (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
        if not all(math.isfinite(v) for v in vals):
            raise NonFiniteError(n, "pose holds NaN or infinity")
        if abs(p.z) > 1e-3:
            raise RangeError(n, f"z = {p.z}: a grid pose lies in the plane z = 0")
        if abs(q.x) > 1e-3 or abs(q.y) > 1e-3 or abs(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w - 1) > 1e-3:
            raise RangeError(n, f"orientation ({q.x}, {q.y}, {q.z}, {q.w}) is not a unit rotation about z")
        w, h = frame.width * frame.resolution, frame.height * frame.resolution
        if not (0 <= p.x <= w and 0 <= p.y <= h):
            raise RangeError(n, f"position ({p.x}, {p.y}) is off the {w} x {h} m map")
        st = msg.header.stamp
        return cls(p.x, p.y, 2 * math.atan2(q.z, q.w), int(st.sec), int(st.nanosec))


def segment_offset(pose: AgvPose, frame: GridFrame, a: tuple[int, int], b: tuple[int, int] | None = None) -> float:
    """How far (in cells) the pose is from cell a's centre, or from the segment between the centres
    of a and b: the contract wants at most CENTRE_TOL (idle: b None or a; moving or stalled: b)."""
    r, c = pose.cell_coords(frame)
    a0, a1 = float(a[0]), float(a[1])
    if b is None or tuple(b) == tuple(a):
        return math.hypot(r - a0, c - a1)
    d0, d1 = float(b[0]) - a0, float(b[1]) - a1
    t = min(1.0, max(0.0, ((r - a0) * d0 + (c - a1) * d1) / (d0 * d0 + d1 * d1)))
    return math.hypot(r - a0 - t * d0, c - a1 - t * d1)


def refusal(grid: np.ndarray, cell: tuple[int, int], target: tuple[int, int]) -> str:
    """Why a bridge standing idle on `cell` refuses to drive to `target` ("none": it may).
    grid: (H, W) bool, True = obstacle (the /map)."""
    h, w = grid.shape
    if not (0 <= target[0] < h and 0 <= target[1] < w):
        return "off_map"
    if tuple(target) != tuple(cell) and not _neighbours(tuple(cell), tuple(target)):
        return "non_adjacent"
    if grid[target[0], target[1]]:
        return "blocked"
    return "none"
