"""The map and the agents' cells in standard ROS types: nav_msgs/OccupancyGrid, PoseStamped, /clock.

Frame "map" (REP-105), metres, x east, y north. Cell (row, col) has its centre at
    x = (col + 0.5) * resolution,  y = (H - row - 0.5) * resolution
so that row 0 (the top line of a MovingAI file) is the northmost, as map_server lays out an
image, and the actions read naturally: north (row - 1) is +y, east (col + 1) is +x.
The OccupancyGrid's data therefore starts with grid row H-1; 100 = obstacle, 0 = free.
One tick is one second of sim time: a message of tick t is stamped t s.

These types' meaning is fixed by ROS, and RViz needs frame_id == "map" exactly, so they carry no
envelope; the convention above is pico.map/1 and pico.pose/1 (NAME/VERSION below), checked
structurally on receipt: frame, stamp, cell centres, sizes, cell values.
"""
from __future__ import annotations

import array
import struct
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseStamped
from nav_msgs.msg import MapMetaData, OccupancyGrid
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Header

from .base import ANY, MAX_MAP_CELLS, MAX_MAP_SIDE, Expect, Schema, check_cell, check_int, check_tick
from .errors import MalformedError, NonFiniteError, RangeError, ShapeError

FRAME = "map"
OBSTACLE, FREE = 100, 0

# A PoseStamped in the frame FRAME, serialized (CDR, little endian; alignment counts from after
# the 4-byte encapsulation header): stamp, frame_id (length with its NUL, then the text), padding
# to 8, position, orientation.
_FRAME_CDR = struct.pack("<I", len(FRAME) + 1) + FRAME.encode() + b"\0"
_POSE_HEAD = b"\x00\x01\x00\x00"
_POSE_PAD = b"\0" * (-(8 + len(_FRAME_CDR)) % 8)
_POSE_TAIL = struct.pack("<5d", 0.0, 0.0, 0.0, 0.0, 1.0)  # z, then the identity quaternion (x, y, z, w)


def tick_time(tick: int) -> Time:
    return Time(sec=int(tick), nanosec=0)


def time_tick(schema: str, stamp) -> int:
    if stamp.nanosec != 0:
        raise RangeError(schema, f"stamp {stamp.sec}.{stamp.nanosec:09d} is not a whole tick")
    return int(stamp.sec)


def clock_msg(tick: int) -> Clock:
    return Clock(clock=tick_time(tick))


def _header(tick: int) -> Header:
    return Header(stamp=tick_time(tick), frame_id=FRAME)


def _check_frame(schema: str, header) -> None:
    if header.frame_id != FRAME:
        raise MalformedError(schema, f"frame_id {header.frame_id!r}, expected {FRAME!r}")


def _check_size(schema: str, h: int, w: int) -> None:
    if not (1 <= h <= MAX_MAP_SIDE and 1 <= w <= MAX_MAP_SIDE and h * w <= MAX_MAP_CELLS):
        raise ShapeError(schema, f"a {h}x{w} map: sides 1..{MAX_MAP_SIDE}, at most {MAX_MAP_CELLS} cells")


@dataclass(frozen=True)
class GridFrame:
    """Cell <-> metres for an H x W grid of square cells `resolution` metres wide."""

    height: int
    width: int
    resolution: float = 1.0

    def __post_init__(self):
        if self.height < 1 or self.width < 1:
            raise ValueError(f"GridFrame: size {self.height}x{self.width} must be positive")
        if not (np.isfinite(self.resolution) and self.resolution > 0):
            raise ValueError(f"GridFrame: resolution {self.resolution} must be finite and > 0")

    def cell_to_xy(self, row, col):
        """Cell centre (x, y) in metres; floats for one cell, arrays for arrays of cells."""
        x = (np.asarray(col, dtype=float) + 0.5) * self.resolution
        y = (self.height - np.asarray(row, dtype=float) - 0.5) * self.resolution
        return (float(x), float(y)) if x.ndim == 0 else (x, y)

    def xy_to_cell(self, x: float, y: float, schema: str = "pico.pose") -> tuple[int, int]:
        """The cell whose centre is (x, y); RangeError off-centre (more than 1 % of a cell) or off-map."""
        if not (np.isfinite(x) and np.isfinite(y)):
            raise NonFiniteError(schema, f"position ({x}, {y}) is not finite")
        c, rr = x / self.resolution - 0.5, self.height - y / self.resolution - 0.5
        col, row = int(round(c)), int(round(rr))
        if abs(c - col) > 0.01 or abs(rr - row) > 0.01:
            raise RangeError(schema, f"position ({x}, {y}) is not a cell centre")
        if not (0 <= row < self.height and 0 <= col < self.width):
            raise RangeError(schema, f"position ({x}, {y}) = cell ({row}, {col}) is off the map")
        return row, col


@dataclass(frozen=True, eq=False)
class GridMap(Schema):
    """The obstacle grid (H, W) bool, True = obstacle, published at `tick` (an episode's start)."""

    NAME, VERSION = "pico.map", 1

    grid: np.ndarray
    resolution: float = 1.0
    tick: int = 0

    def __post_init__(self):
        g = np.array(self.grid)
        if g.ndim != 2 or 0 in g.shape:
            raise ShapeError(self.NAME, f"grid must be a non-empty 2-D array, got shape {g.shape}")
        _check_size(self.NAME, *g.shape)
        if g.dtype != bool:
            raise MalformedError(self.NAME, f"grid must be bool, got {g.dtype}")
        g.flags.writeable = False
        object.__setattr__(self, "grid", g)
        object.__setattr__(self, "tick", check_int(self.NAME, "tick", self.tick))
        res = float(self.resolution)
        if not (np.isfinite(res) and res > 0):
            raise RangeError(self.NAME, f"resolution {res} must be finite and > 0")
        # Stored as the float32 the message carries, so a round trip is exact.
        object.__setattr__(self, "resolution", float(np.float32(res)))

    @property
    def frame(self) -> GridFrame:
        return GridFrame(self.grid.shape[0], self.grid.shape[1], self.resolution)

    def check(self, expect: Expect = ANY) -> "GridMap":
        if expect.shape is not None and tuple(self.grid.shape) != tuple(expect.shape):
            raise ShapeError(self.NAME, f"map is {self.grid.shape}, expected {expect.shape}")
        check_tick(self.NAME, self.tick, expect)
        return self

    def to_msg(self) -> OccupancyGrid:
        h, w = self.grid.shape
        data = np.where(self.grid[::-1], OBSTACLE, FREE).astype(np.int8)
        info = MapMetaData(map_load_time=tick_time(self.tick), resolution=self.resolution,
                           width=w, height=h, origin=Pose())
        msg = OccupancyGrid(header=_header(self.tick), info=info)
        msg.data = array.array("b", data.tobytes())
        return msg

    @classmethod
    def from_msg(cls, msg, expect: Expect = ANY) -> "GridMap":
        _check_frame(cls.NAME, msg.header)
        info = msg.info
        h, w = int(info.height), int(info.width)
        _check_size(cls.NAME, h, w)
        if h * w != len(msg.data) or h * w == 0:
            raise ShapeError(cls.NAME, f"{len(msg.data)} cells for a {h}x{w} map")
        o = info.origin
        if (o.position.x, o.position.y, o.position.z) != (0.0, 0.0, 0.0) or \
                (o.orientation.x, o.orientation.y, o.orientation.z, o.orientation.w) != (0.0, 0.0, 0.0, 1.0):
            raise RangeError(cls.NAME, "map origin must be the identity pose at (0, 0, 0)")
        data = np.array(msg.data, dtype=np.int8)
        bad = (data != OBSTACLE) & (data != FREE)
        if bad.any():
            raise RangeError(cls.NAME, f"cell value {int(data[bad][0])}, expected {FREE} or {OBSTACLE}")
        grid = (data.reshape(h, w) == OBSTACLE)[::-1]
        return cls(np.ascontiguousarray(grid), info.resolution,
                   time_tick(cls.NAME, msg.header.stamp)).check(expect)


@dataclass(frozen=True, eq=False)
class CellPose(Schema):
    """An agent's cell (its pose) or its goal at a tick, as a PoseStamped on the cell centre.
    The agent is the topic's owner (/agv_<id>/pose, /agv_<id>/goal)."""

    NAME, VERSION = "pico.pose", 1

    row: int
    col: int
    tick: int

    def __post_init__(self):
        for k in ("row", "col", "tick"):
            object.__setattr__(self, k, check_int(self.NAME, k, getattr(self, k)))

    def check(self, expect: Expect = ANY) -> "CellPose":
        check_tick(self.NAME, self.tick, expect)
        check_cell(self.NAME, "cell", self.row, self.col, expect)
        return self

    def _xy(self, frame: GridFrame) -> tuple[float, float]:
        """The cell's centre in metres; RangeError off the map."""
        if not (self.row < frame.height and self.col < frame.width):
            raise RangeError(self.NAME, f"cell ({self.row}, {self.col}) outside the "
                                        f"{frame.height}x{frame.width} map")
        return frame.cell_to_xy(self.row, self.col)

    def to_msg(self, frame: GridFrame) -> PoseStamped:
        msg = PoseStamped(header=_header(self.tick))
        msg.pose.position.x, msg.pose.position.y = self._xy(frame)
        return msg

    def pose_bytes(self, frame: GridFrame) -> bytes:
        """to_msg(frame) serialized, built directly (a publisher sends bytes as they are): the sim
        sends a pose per AGV and tick, and rclpy's conversion of a Python message costs ~100 us."""
        x, y = self._xy(frame)
        return b"".join((_POSE_HEAD, struct.pack("<iI", self.tick, 0), _FRAME_CDR, _POSE_PAD,
                         struct.pack("<2d", x, y), _POSE_TAIL))

    @classmethod
    def from_msg(cls, msg, frame: GridFrame, expect: Expect = ANY) -> "CellPose":
        _check_frame(cls.NAME, msg.header)
        p = msg.pose.position
        if not np.isfinite(p.z) or abs(p.z) > 1e-6:
            raise RangeError(cls.NAME, f"z = {p.z}, a grid pose lies in the plane z = 0")
        row, col = frame.xy_to_cell(p.x, p.y, cls.NAME)
        return cls(row, col, time_tick(cls.NAME, msg.header.stamp)).check(expect)
