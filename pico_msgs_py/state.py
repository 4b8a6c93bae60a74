"""What the agents perceive from, instead of an observation from the sim (std_msgs MultiArrays with
an envelope label, as pico_msgs_py.agent):

  schema          ROS type                    envelope fields                          payload
  pico.tick/1     std_msgs/Float32MultiArray  agent episode tick row col               none
  pico.state/1    std_msgs/Float32MultiArray  agent episode tick row col goal_row      none
                                              goal_col

pico.tick/1 (sim -> agent <id>, /agv_<id>/tick): tick t of episode e has begun and the AGV stands
on (row, col). pico.state/1 (agent -> agents, /pico/states): the sender's cell and goal at tick t,
what its neighbours build their observations from (sim.observe.observe_one).
"""
from __future__ import annotations

from dataclasses import dataclass

from std_msgs.msg import Float32MultiArray

from . import cdr
from .base import ANY, Expect, Schema, check_cell, check_int, check_sender, check_tick, layout, read_layout
from .envelope import format_label, parse_label, to_int


class _LabelOnly(Schema):
    """A message that is all envelope: integer fields in the label, no payload."""

    KEYS: tuple[str, ...] = ()
    AXES = ("none",)

    def __post_init__(self):
        for k in self.KEYS:
            object.__setattr__(self, k, check_int(self.NAME, k, getattr(self, k)))

    def _label(self) -> str:
        return format_label(self.NAME, self.VERSION, {k: getattr(self, k) for k in self.KEYS})

    def to_msg(self) -> Float32MultiArray:
        return Float32MultiArray(layout=layout(self._label(), (("none", 0),)), data=[])

    def to_bytes(self) -> bytes:
        return cdr.float32_multiarray(cdr.layout(self._label(), (("none", 0),)), b"")

    @classmethod
    def from_msg(cls, msg, expect: Expect = ANY):
        label, _ = read_layout(cls.NAME, msg, cls.AXES, offset=0)
        raw = parse_label(label, cls.NAME, cls.VERSION, cls.KEYS)
        return cls(**{k: to_int(cls.NAME, k, raw[k]) for k in cls.KEYS}).check(expect)

    def check(self, expect: Expect = ANY):
        check_sender(self.NAME, self.agent, expect)
        check_tick(self.NAME, self.tick, expect)
        check_cell(self.NAME, "cell", self.row, self.col, expect)
        return self


@dataclass(frozen=True, eq=False)
class TickPose(_LabelOnly):
    """Sim -> agent: tick `tick` of episode `episode` has begun, the AGV stands on (row, col)."""

    NAME, VERSION = "pico.tick", 1
    KEYS = ("agent", "episode", "tick", "row", "col")

    agent: int
    episode: int
    tick: int
    row: int
    col: int


@dataclass(frozen=True, eq=False)
class State(_LabelOnly):
    """Agent -> agents: its cell and goal at a tick (what the others' observations show of it)."""

    NAME, VERSION = "pico.state", 1
    KEYS = ("agent", "episode", "tick", "row", "col", "goal_row", "goal_col")

    agent: int
    episode: int
    tick: int
    row: int
    col: int
    goal_row: int
    goal_col: int

    def check(self, expect: Expect = ANY) -> "State":
        super().check(expect)
        check_cell(self.NAME, "goal", self.goal_row, self.goal_col, expect)
        return self
