"""What the agents perceive from, instead of an observation from the sim (std_msgs MultiArrays with
an envelope label, as pico_msgs_py.agent):

  schema          ROS type                    envelope fields                          payload
  pico.tick/1     std_msgs/Float32MultiArray  agent episode tick row col busy          none
                                              dest_row dest_col
  pico.state/1    std_msgs/Float32MultiArray  agent episode tick row col goal_row      none
                                              goal_col busy dest_row dest_col

pico.tick/1 (sim -> agent <id>, /agv_<id>/tick): tick t of episode e has begun and the AGV stands
on (row, col); busy = 1 while it is in a late move to (dest_row, dest_col) (sim.delays: it takes
no command then; else dest = its cell). pico.state/1 (agent -> agents, /pico/states): the
sender's cell and goal at tick t, what its neighbours build their observations from
(sim.observe.observe_one), and whether it is busy driving to dest (sim.safety: that cell is taken).
"""
from __future__ import annotations

from dataclasses import dataclass

from std_msgs.msg import Float32MultiArray

from .base import (ANY, Expect, Schema, check_cell, check_int, check_sender, check_tick, layout, read_layout,
                   store_int)
from .envelope import parse_ints
from .errors import RangeError


_NONE = (("none", 0),)


class LabelOnly(Schema):
    """A message that is all envelope: its fields in the label, no payload (integers unless a
    subclass checks and parses others, as pico_msgs_py.bridge.ExecState does)."""

    KEYS: tuple[str, ...] = ()
    AXES = ("none",)

    def __post_init__(self):
        for k in self.KEYS:
            store_int(self, k, check_int(self.NAME, k, getattr(self, k)))

    def to_msg(self) -> Float32MultiArray:
        return Float32MultiArray(layout=layout(self._key_label(), (("none", 0),)), data=[])

    def wire(self) -> tuple:
        return self._key_label(), _NONE, 0, b""

    @classmethod
    def from_msg(cls, msg, expect: Expect = ANY):
        label, _ = read_layout(cls.NAME, msg, cls.AXES, offset=0)
        return cls(**parse_ints(label, cls.NAME, cls.VERSION, cls.KEYS)).check(expect)

    def check(self, expect: Expect = ANY):
        check_sender(self.NAME, self.agent, expect)
        check_tick(self.NAME, self.tick, expect)
        check_cell(self.NAME, "cell", self.row, self.col, expect)
        return self


@dataclass(frozen=True, eq=False)
class TickPose(LabelOnly):
    """Sim -> agent: tick `tick` of episode `episode` has begun, the AGV stands on (row, col)."""

    NAME, VERSION = "pico.tick", 1
    KEYS = ("agent", "episode", "tick", "row", "col", "busy", "dest_row", "dest_col")

    agent: int
    episode: int
    tick: int
    row: int
    col: int
    busy: int = 0
    dest_row: int = -1  # -1: its own cell
    dest_col: int = -1

    def __post_init__(self):
        _default_dest(self)
        super().__post_init__()
        _check_busy(self)

    def check(self, expect: Expect = ANY) -> "TickPose":
        super().check(expect)
        check_cell(self.NAME, "dest", self.dest_row, self.dest_col, expect)
        return self


@dataclass(frozen=True, eq=False)
class State(LabelOnly):
    """Agent -> agents: its cell and goal at a tick (what the others' observations show of it)."""

    NAME, VERSION = "pico.state", 1
    KEYS = ("agent", "episode", "tick", "row", "col", "goal_row", "goal_col", "busy", "dest_row", "dest_col")

    agent: int
    episode: int
    tick: int
    row: int
    col: int
    goal_row: int
    goal_col: int
    busy: int = 0
    dest_row: int = -1  # -1: its own cell
    dest_col: int = -1

    def __post_init__(self):
        _default_dest(self)
        super().__post_init__()
        _check_busy(self)

    def check(self, expect: Expect = ANY) -> "State":
        super().check(expect)
        check_cell(self.NAME, "goal", self.goal_row, self.goal_col, expect)
        check_cell(self.NAME, "dest", self.dest_row, self.dest_col, expect)
        return self


def _default_dest(m) -> None:
    """dest (-1, -1) means the AGV's own cell."""
    if m.dest_row < 0 or m.dest_col < 0:
        object.__setattr__(m, "dest_row", m.row)
        object.__setattr__(m, "dest_col", m.col)


def _check_busy(m) -> None:
    """busy is 0 or 1; a busy AGV drives to a 4-neighbour of its cell, an idle one's dest is its cell."""
    if m.busy not in (0, 1):
        raise RangeError(m.NAME, f"busy must be 0 or 1, got {m.busy}")
    step = abs(m.dest_row - m.row) + abs(m.dest_col - m.col)
    if step != (1 if m.busy else 0):
        raise RangeError(m.NAME, f"dest ({m.dest_row}, {m.dest_col}) is not {'next to' if m.busy else 'at'} "
                                 f"the cell ({m.row}, {m.col})")
