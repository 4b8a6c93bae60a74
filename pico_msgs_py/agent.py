"""The per-tick messages of the PICO protocol, as std_msgs MultiArrays with an envelope label
(pico_msgs_py.envelope). All vectors are float32, as the model computes them, so they round-trip
exactly.

  schema            ROS type                  envelope fields                     payload
  pico.obs/1        std_msgs/Float32MultiArray agent episode tick row col          goal vector (3, in the
                                                                                  data_offset prefix) +
                                                                                  fov (channel, row, col)
  pico.beacon/2     std_msgs/Float32MultiArray agent tick row col role waiting    priority (1)
  pico.cluster/1    std_msgs/Float32MultiArray agent head tick                    message (D); head:
                                                                                  own id = head, -1 =
                                                                                  undefined, else member
  pico.broadcast/1  std_msgs/Float32MultiArray agent tick to=<ids>                message (D)
  pico.cmd/2        std_msgs/UInt8MultiArray   agent tick row col                 none; (row, col) = the
                                                                                  next cell (bridge.py)
  pico.intent/1     std_msgs/Float32MultiArray agent tick                         logits (5), priority,
                                                                                  stuck (0/1); sent
                                                                                  instead of pico.cmd
                                                                                  when the sim shields
  pico.claim/1      std_msgs/Float32MultiArray agent tick row col action          priority (1); the move
                                                                                  chosen, before local
                                                                                  coordination settles it
  pico.push/1       std_msgs/Float32MultiArray agent tick row col off_goal    scores (5; -inf: never),
                                                                                  priority (1); with push
                                                                                  on, before the claim

`agent` is always the sender. `tick` is the global sim tick (= /clock seconds), monotonic over
episodes; `episode` counts episodes from 0 so an agent knows when to reset its memory.
"""
from __future__ import annotations

import array
import math
import struct
from dataclasses import dataclass

import numpy as np
from std_msgs.msg import Float32MultiArray, UInt8MultiArray

from . import cdr
from .base import (ANY, MAX_AGENTS, MAX_FOV, MAX_INT, Expect, Schema, check_agent, check_cell, check_int,
                   check_sender, check_tick, float_array, layout, read_layout, store_int)
from .envelope import format_label, parse_ints, parse_label, to_int, to_ints
from .errors import MalformedError, NonFiniteError, RangeError, ShapeError

N_CHANNELS = 4
N_ACTIONS = 5
# (d_row, d_col) per action, as sim.actions.DELTAS (pico_msgs_py does not import sim)
_DELTAS = ((0, 0), (0, 1), (1, 0), (0, -1), (-1, 0))
ROLES = ("member", "head", "undefined")


def _f32_data(*parts) -> array.array:
    return array.array("f", np.concatenate([np.asarray(p, np.float32).ravel() for p in parts]).tobytes())


def _f32_values(msg) -> np.ndarray:
    return np.frombuffer(msg.data, dtype=np.float32) if len(msg.data) else np.zeros(0, np.float32)


_F32 = struct.Struct("<f")
_PRIORITY = (("priority", 1),)


def observation_bytes(agent: int, episode: int, tick: int, row: int, col: int, fov: int, values) -> bytes:
    """A serialized pico.obs/1 message from trusted values (the sim's own observation, not
    re-validated): `values` = goal vector (3) + the (4, fov, fov) window flattened, float32."""
    label = format_label(Observation.NAME, Observation.VERSION,
                         {"agent": agent, "episode": episode, "tick": tick, "row": row, "col": col})
    return cdr.float32_multiarray(cdr.layout(label, tuple(zip(Observation.AXES, (N_CHANNELS, fov, fov))), offset=3),
                                  np.asarray(values, "<f4").tobytes())


def _high(key: str) -> int:
    """The largest value an integer envelope field may take."""
    return MAX_AGENTS - 1 if key in ("agent", "head", "to") else MAX_INT


def _ints(schema: str, fields: dict, keys: tuple[str, ...]) -> dict[str, int]:
    return {k: to_int(schema, k, fields[k]) for k in keys}


@dataclass(frozen=True, eq=False)
class Observation(Schema):
    """One agent's view at a tick: fov (4, F, F) binary channels as sim.observe makes them, goal
    vector [dx/|d|, dy/|d|, min(|d|, cap)], and its own cell (row, col) for its beacon."""

    NAME, VERSION = "pico.obs", 1
    KEYS = ("agent", "episode", "tick", "row", "col")
    AXES = ("channel", "row", "col")

    agent: int
    episode: int
    tick: int
    row: int
    col: int
    fov: np.ndarray
    goal_vec: np.ndarray

    def __post_init__(self):
        n = self.NAME
        for k in self.KEYS:
            object.__setattr__(self, k, check_int(n, k, getattr(self, k), high=_high(k)))
        fov = float_array(n, "fov", self.fov, (N_CHANNELS, None, None))
        if fov.shape[1] != fov.shape[2] or fov.shape[1] % 2 != 1 or fov.shape[1] > MAX_FOV:
            raise ShapeError(n, f"fov must be (4, F, F) with F odd and at most {MAX_FOV}, got {fov.shape}")
        if not ((fov == 0.0) | (fov == 1.0)).all():
            raise RangeError(n, "fov channels must be binary (0 or 1)")
        g = float_array(n, "goal_vec", self.goal_vec, (3,))
        if abs(g[0]) > 1.0 + 1e-6 or abs(g[1]) > 1.0 + 1e-6 or g[2] < 0:
            raise RangeError(n, f"goal_vec {g.tolist()} is not [unit dx, unit dy, distance >= 0]")
        object.__setattr__(self, "fov", fov)
        object.__setattr__(self, "goal_vec", g)

    @classmethod
    def trusted(cls, agent: int, episode: int, tick: int, row: int, col: int, fov: np.ndarray,
                goal_vec: np.ndarray) -> "Observation":
        """An observation an agent made itself (sim.observe's float32 arrays, from checked
        inputs), taken as it is: without __post_init__'s checks and copies, as
        observation_bytes trusts the sim's."""
        obs = object.__new__(cls)
        for k, v in zip(("agent", "episode", "tick", "row", "col", "fov", "goal_vec"),
                        (agent, episode, tick, row, col, fov, goal_vec)):
            object.__setattr__(obs, k, v)
        return obs

    def check(self, expect: Expect = ANY) -> "Observation":
        check_sender(self.NAME, self.agent, expect)
        check_tick(self.NAME, self.tick, expect)
        check_cell(self.NAME, "cell", self.row, self.col, expect)
        return self

    def to_msg(self) -> Float32MultiArray:
        f = self.fov.shape[1]
        label = format_label(self.NAME, self.VERSION, {k: getattr(self, k) for k in self.KEYS})
        return Float32MultiArray(
            layout=layout(label, tuple(zip(self.AXES, (N_CHANNELS, f, f))), offset=3),
            data=_f32_data(self.goal_vec, self.fov))

    def to_bytes(self) -> bytes:
        """to_msg(), serialized (pico_msgs_py.cdr)."""
        return observation_bytes(self.agent, self.episode, self.tick, self.row, self.col, self.fov.shape[1],
                                 np.concatenate([self.goal_vec, self.fov.ravel()]))

    @classmethod
    def from_msg(cls, msg, expect: Expect = ANY) -> "Observation":
        label, sizes = read_layout(cls.NAME, msg, cls.AXES, offset=3)
        fields = parse_ints(label, cls.NAME, cls.VERSION, cls.KEYS)
        v = _f32_values(msg)
        return cls(**fields, fov=v[3:].reshape(sizes), goal_vec=v[:3]).check(expect)


@dataclass(frozen=True, eq=False)
class Beacon(Schema):
    """CBRP beacon an agent sends every tick: where it is, its CBRP election priority (higher
    leads: the learned priority logit or the heuristic -mh_t/mh_0; any finite float32, sent
    unchanged so that every peer ranks with exactly the value its sender computed) and its
    current CBRP role (one of ROLES); `waiting`: the ticks it has not moved while off its goal (0 on
    it), for the neighbours' yield rule (models.policy.PolicyConfig.yield_after)."""

    NAME, VERSION = "pico.beacon", 2
    KEYS = ("agent", "tick", "row", "col", "role", "waiting")
    AXES = ("priority",)

    agent: int
    tick: int
    row: int
    col: int
    role: str
    priority: float
    waiting: int = 0

    def __post_init__(self):
        n = self.NAME
        for k in ("agent", "tick", "row", "col", "waiting"):
            store_int(self, k, check_int(n, k, getattr(self, k), high=_high(k)))
        if self.waiting < 0:
            raise RangeError(n, f"waiting must be >= 0, got {self.waiting}")
        if self.role not in ROLES:
            raise RangeError(n, f"role {self.role!r} is not one of {ROLES}")
        try:
            p = float(np.float32(self.priority))  # what travels: a float32
        except (TypeError, ValueError):
            raise MalformedError(n, "priority is not numeric") from None
        if not math.isfinite(p):
            raise NonFiniteError(n, "priority is NaN or infinity")
        object.__setattr__(self, "priority", p)

    def check(self, expect: Expect = ANY) -> "Beacon":
        check_sender(self.NAME, self.agent, expect)
        check_tick(self.NAME, self.tick, expect)
        check_cell(self.NAME, "cell", self.row, self.col, expect)
        return self

    def to_msg(self) -> Float32MultiArray:
        label = format_label(self.NAME, self.VERSION, {k: getattr(self, k) for k in self.KEYS})
        return Float32MultiArray(layout=layout(label, (("priority", 1),)),
                                 data=_f32_data([self.priority]))

    def wire(self) -> tuple:
        return self._key_label(), _PRIORITY, 0, _F32.pack(self.priority)

    @classmethod
    def from_msg(cls, msg, expect: Expect = ANY) -> "Beacon":
        label, _ = read_layout(cls.NAME, msg, cls.AXES, offset=0)
        if len(msg.layout.dim) == 2 and msg.layout.dim[1].size != 1:
            raise ShapeError(cls.NAME, f"priority has size {msg.layout.dim[1].size}, expected 1")
        raw = parse_label(label, cls.NAME, cls.VERSION, cls.KEYS)
        ints = _ints(cls.NAME, raw, ("agent", "tick", "row", "col", "waiting"))
        return cls(**ints, role=raw["role"], priority=_f32_values(msg)[0]).check(expect)


def _check_vector(schema: str, v, expect: Expect) -> None:
    if expect.dim is not None and v.shape[0] != expect.dim:
        raise ShapeError(schema, f"message has {v.shape[0]} values, expected {expect.dim}")


@dataclass(frozen=True, eq=False)
class ClusterMessage(Schema):
    """After the election, every agent's message vector (its LSTM cell state) and its new CBRP
    role in `head`: the sender's own id when it is a head, its head's id when a member, -1 when
    undefined (no head in view). Heads average the ones of the agents in their view."""

    NAME, VERSION = "pico.cluster", 1
    KEYS = ("agent", "head", "tick")
    AXES = ("message",)

    agent: int
    head: int
    tick: int
    vector: np.ndarray

    def __post_init__(self):
        for k in self.KEYS:
            low = -1 if k == "head" else 0  # head -1: undefined
            store_int(self, k, check_int(self.NAME, k, getattr(self, k), low, _high(k)))
        object.__setattr__(self, "vector", float_array(self.NAME, "vector", self.vector, (None,)))

    @property
    def role(self) -> str:
        """The sender's role after the election (one of ROLES)."""
        return "head" if self.head == self.agent else "undefined" if self.head < 0 else "member"

    def check(self, expect: Expect = ANY) -> "ClusterMessage":
        check_sender(self.NAME, self.agent, expect)
        if self.head >= 0:
            check_agent(self.NAME, "head", self.head, expect)
        check_tick(self.NAME, self.tick, expect)
        _check_vector(self.NAME, self.vector, expect)
        return self

    def to_msg(self) -> Float32MultiArray:
        label = format_label(self.NAME, self.VERSION, {k: getattr(self, k) for k in self.KEYS})
        return Float32MultiArray(layout=layout(label, (("message", self.vector.shape[0]),)),
                                 data=_f32_data(self.vector))

    def wire(self) -> tuple:
        return self._key_label(), (("message", self.vector.shape[0]),), 0, self.vector.astype("<f4").tobytes()

    @classmethod
    def from_msg(cls, msg, expect: Expect = ANY) -> "ClusterMessage":
        label, _ = read_layout(cls.NAME, msg, cls.AXES, offset=0)
        fields = parse_ints(label, cls.NAME, cls.VERSION, cls.KEYS)
        return cls(**fields, vector=_f32_values(msg)).check(expect)


@dataclass(frozen=True, eq=False)
class Broadcast(Schema):
    """Head -> members: the aggregated message vector, for the agents listed in `to`."""

    NAME, VERSION = "pico.broadcast", 1
    KEYS = ("agent", "tick", "to")
    AXES = ("message",)

    agent: int
    tick: int
    to: tuple
    vector: np.ndarray

    def __post_init__(self):
        n = self.NAME
        for k in ("agent", "tick"):
            store_int(self, k, check_int(n, k, getattr(self, k), high=_high(k)))
        if len(self.to) > MAX_AGENTS:
            raise RangeError(n, f"{len(self.to)} recipients, at most {MAX_AGENTS}")
        to = tuple(check_int(n, "to", a, high=_high("to")) for a in self.to)
        if len(set(to)) != len(to):
            raise MalformedError(n, f"repeated recipient in to={list(to)}")
        object.__setattr__(self, "to", to)
        object.__setattr__(self, "vector", float_array(n, "vector", self.vector, (None,)))

    def check(self, expect: Expect = ANY) -> "Broadcast":
        check_sender(self.NAME, self.agent, expect)
        for a in self.to:
            check_agent(self.NAME, "to", a, expect)
        check_tick(self.NAME, self.tick, expect)
        _check_vector(self.NAME, self.vector, expect)
        return self

    def to_msg(self) -> Float32MultiArray:
        label = format_label(self.NAME, self.VERSION, {"agent": self.agent, "tick": self.tick, "to": self.to})
        return Float32MultiArray(layout=layout(label, (("message", self.vector.shape[0]),)),
                                 data=_f32_data(self.vector))

    def wire(self) -> tuple:
        label = format_label(self.NAME, self.VERSION, {"agent": self.agent, "tick": self.tick, "to": self.to})
        return label, (("message", self.vector.shape[0]),), 0, self.vector.astype("<f4").tobytes()

    @classmethod
    def from_msg(cls, msg, expect: Expect = ANY) -> "Broadcast":
        label, _ = read_layout(cls.NAME, msg, cls.AXES, offset=0)
        raw = parse_label(label, cls.NAME, cls.VERSION, cls.KEYS)
        ints = _ints(cls.NAME, raw, ("agent", "tick"))
        return cls(**ints, to=to_ints(cls.NAME, "to", raw["to"]), vector=_f32_values(msg)).check(expect)


@dataclass(frozen=True, eq=False)
class Command(Schema):
    """Agent -> its AGV's bridge (the sim, a pico-fake-agv, a real AGV's driver): the next cell to
    drive to, (row, col), for the agent's tick `tick` (pico_msgs_py.bridge: the contract). The cell
    is the AGV's own (stay) or a 4-neighbour of it; the bridge refuses any other (counted)."""

    NAME, VERSION = "pico.cmd", 2
    DTYPE = "u1"
    KEYS = ("agent", "tick", "row", "col")
    AXES = ("none",)

    agent: int
    tick: int
    row: int
    col: int

    def __post_init__(self):
        for k in self.KEYS:
            # row/col -1: a move off the map's north or west edge, which the bridge refuses (off_map)
            low = -1 if k in ("row", "col") else 0
            store_int(self, k, check_int(self.NAME, k, getattr(self, k), low, _high(k)))

    @classmethod
    def move(cls, agent: int, tick: int, cell, action: int) -> "Command":
        """The command for `action` (sim.actions: 0 stay, 1 east, 2 south, 3 west, 4 north) from `cell`."""
        if not 0 <= int(action) < N_ACTIONS:
            raise RangeError(cls.NAME, f"action {action} is not in 0..{N_ACTIONS - 1}")
        dr, dc = _DELTAS[int(action)]
        return cls(agent, tick, int(cell[0]) + dr, int(cell[1]) + dc)

    def action_from(self, cell) -> int:
        """The action that drives from `cell` to this command's cell; RangeError when not adjacent."""
        d = (self.row - int(cell[0]), self.col - int(cell[1]))
        if d not in _DELTAS:
            raise RangeError(self.NAME, f"({self.row}, {self.col}) is not (next to) the cell {tuple(cell)}")
        return _DELTAS.index(d)

    def check(self, expect: Expect = ANY) -> "Command":
        check_sender(self.NAME, self.agent, expect)
        check_tick(self.NAME, self.tick, expect)
        return self

    def to_msg(self) -> UInt8MultiArray:
        return UInt8MultiArray(layout=layout(self._key_label(), (("none", 0),)), data=[])

    def wire(self) -> tuple:
        return self._key_label(), (("none", 0),), 0, b""

    @classmethod
    def from_msg(cls, msg, expect: Expect = ANY) -> "Command":
        label, _ = read_layout(cls.NAME, msg, cls.AXES, offset=0)
        fields = parse_ints(label, cls.NAME, cls.VERSION, cls.KEYS)
        return cls(**fields).check(expect)


@dataclass(frozen=True, eq=False)
class Intent(Schema):
    """Agent -> sim, in place of a Command when the sim runs the collision shield (sim/pibt.py):
    the agent's act() logits for the tick (5, in action order), its priority, and whether its
    unstick rule fires (1) or not (0). The sim chooses the joint action from every agent's."""

    NAME, VERSION = "pico.intent", 1
    KEYS = ("agent", "tick")
    AXES = ("intent",)
    SIZE = N_ACTIONS + 2

    agent: int
    tick: int
    logits: np.ndarray
    priority: float
    stuck: bool

    def __post_init__(self):
        for k in self.KEYS:
            object.__setattr__(self, k, check_int(self.NAME, k, getattr(self, k), high=_high(k)))
        object.__setattr__(self, "logits", float_array(self.NAME, "logits", self.logits, (N_ACTIONS,)))
        p = float_array(self.NAME, "priority", self.priority, ())
        object.__setattr__(self, "priority", float(p))
        stuck = float(float_array(self.NAME, "stuck", self.stuck, ()))
        if stuck not in (0.0, 1.0):
            raise RangeError(self.NAME, f"stuck must be 0 or 1, got {stuck!r}")
        object.__setattr__(self, "stuck", stuck == 1.0)

    def check(self, expect: Expect = ANY) -> "Intent":
        check_sender(self.NAME, self.agent, expect)
        check_tick(self.NAME, self.tick, expect)
        return self

    def _values(self) -> np.ndarray:
        return np.concatenate([self.logits, [self.priority, float(self.stuck)]]).astype("<f4")

    def to_msg(self) -> Float32MultiArray:
        label = format_label(self.NAME, self.VERSION, {"agent": self.agent, "tick": self.tick})
        return Float32MultiArray(layout=layout(label, (("intent", self.SIZE),)), data=_f32_data(self._values()))

    def wire(self) -> tuple:
        label = format_label(self.NAME, self.VERSION, {"agent": self.agent, "tick": self.tick})
        return label, (("intent", self.SIZE),), 0, self._values().tobytes()

    @classmethod
    def from_msg(cls, msg, expect: Expect = ANY) -> "Intent":
        label, sizes = read_layout(cls.NAME, msg, cls.AXES, offset=0)
        v = _f32_values(msg)
        if sizes != (cls.SIZE,) or len(v) != cls.SIZE:
            raise ShapeError(cls.NAME, f"intent has {len(v)} values, expected {cls.SIZE}")
        fields = parse_ints(label, cls.NAME, cls.VERSION, cls.KEYS)
        return cls(**fields, logits=v[:N_ACTIONS], priority=v[N_ACTIONS], stuck=float(v[N_ACTIONS + 1])).check(expect)


@dataclass(frozen=True)
class Claim(Schema):
    """Agent -> the agents in view, with local coordination on (sim/coordinate.py): the move it
    chose this tick (its move into an obstacle or off the map already dropped) and its priority,
    which ranks the claims on a contested cell. Every agent settles its own move from the claims of
    the agents in its view."""

    NAME, VERSION = "pico.claim", 1
    KEYS = ("agent", "tick", "row", "col", "action")
    AXES = ("priority",)

    agent: int
    tick: int
    row: int
    col: int
    action: int
    priority: float

    def __post_init__(self):
        n = self.NAME
        for k in self.KEYS:
            store_int(self, k, check_int(n, k, getattr(self, k), high=_high(k)))
        if not 0 <= self.action < N_ACTIONS:
            raise RangeError(n, f"action {self.action} is not in 0..{N_ACTIONS - 1}")
        object.__setattr__(self, "priority", float(float_array(n, "priority", self.priority, ())))

    def check(self, expect: Expect = ANY) -> "Claim":
        check_sender(self.NAME, self.agent, expect)
        check_tick(self.NAME, self.tick, expect)
        check_cell(self.NAME, "cell", self.row, self.col, expect)
        return self

    def to_msg(self) -> Float32MultiArray:
        return Float32MultiArray(layout=layout(self._key_label(), (("priority", 1),)), data=_f32_data([self.priority]))

    def wire(self) -> tuple:
        return self._key_label(), _PRIORITY, 0, _F32.pack(self.priority)

    @classmethod
    def from_msg(cls, msg, expect: Expect = ANY) -> "Claim":
        label, sizes = read_layout(cls.NAME, msg, cls.AXES, offset=0)
        v = _f32_values(msg)
        if sizes != (1,) or len(v) != 1:
            raise ShapeError(cls.NAME, f"priority has {len(v)} values, expected 1")
        fields = parse_ints(label, cls.NAME, cls.VERSION, cls.KEYS)
        return cls(**fields, priority=v[0]).check(expect)

    def as_tuple(self) -> tuple[int, int, int, int, float]:
        """The form sim.coordinate.resolve_one takes: (id, row, col, action, priority)."""
        return (self.agent, self.row, self.col, self.action, self.priority)


@dataclass(frozen=True, eq=False)
class Push(Schema):
    """Agent -> the agents in view, with Settings.push on (sim/push.py): its cell, the scores of
    its 5 moves (float32, in action order; -inf: never, as staying for a forced agent and every
    move but staying for one in a late move), its priority and whether it is off its goal (1) or on
    it (0), PIBT's first key. Every agent runs PIBT over the pushes in its view and claims its own move."""

    NAME, VERSION = "pico.push", 1
    KEYS = ("agent", "tick", "row", "col", "off_goal")
    AXES = ("push",)
    SIZE = N_ACTIONS + 1

    agent: int
    tick: int
    row: int
    col: int
    off_goal: int
    scores: np.ndarray
    priority: float

    def __post_init__(self):
        n = self.NAME
        for k in self.KEYS:
            store_int(self, k, check_int(n, k, getattr(self, k), high=1 if k == "off_goal" else _high(k)))
        try:
            s = np.array(self.scores, dtype=np.float32)
        except (TypeError, ValueError):
            raise MalformedError(n, "scores is not numeric") from None
        if s.shape != (N_ACTIONS,):
            raise ShapeError(n, f"scores has shape {s.shape}, expected ({N_ACTIONS},)")
        if np.isnan(s).any() or (s == np.inf).any():
            raise NonFiniteError(n, "scores hold NaN or +infinity (only -infinity, never, is a score)")
        s.flags.writeable = False
        object.__setattr__(self, "scores", s)
        object.__setattr__(self, "priority", float(float_array(n, "priority", self.priority, ())))

    def check(self, expect: Expect = ANY) -> "Push":
        check_sender(self.NAME, self.agent, expect)
        check_tick(self.NAME, self.tick, expect)
        check_cell(self.NAME, "cell", self.row, self.col, expect)
        return self

    def _values(self) -> np.ndarray:
        return np.concatenate([self.scores, [self.priority]]).astype("<f4")

    def to_msg(self) -> Float32MultiArray:
        return Float32MultiArray(layout=layout(self._key_label(), (("push", self.SIZE),)), data=_f32_data(self._values()))

    def wire(self) -> tuple:
        return self._key_label(), (("push", self.SIZE),), 0, self._values().tobytes()

    @classmethod
    def from_msg(cls, msg, expect: Expect = ANY) -> "Push":
        label, sizes = read_layout(cls.NAME, msg, cls.AXES, offset=0)
        v = _f32_values(msg)
        if sizes != (cls.SIZE,) or len(v) != cls.SIZE:
            raise ShapeError(cls.NAME, f"push has {len(v)} values, expected {cls.SIZE}")
        fields = parse_ints(label, cls.NAME, cls.VERSION, cls.KEYS)
        return cls(**fields, scores=v[:N_ACTIONS], priority=v[N_ACTIONS]).check(expect)

    def as_tuple(self) -> tuple:
        """The form sim.push.plan_one takes: (id, row, col, scores (5,), priority, off_goal)."""
        return (self.agent, self.row, self.col, tuple(self.scores.astype(np.float64).tolist()), self.priority, self.off_goal)
