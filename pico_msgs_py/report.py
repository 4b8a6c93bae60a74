"""The peer report of execution without a global tick (sim.holding.Report on the wire), on /pico/reports.

  schema          ROS type                    envelope fields                          payload (value)
  pico.report/1   std_msgs/Float32MultiArray  agent seq sec nanosec row col dest_row   precedence (1), then,
                                              dest_col claim_row claim_col claims      when decided = 1:
                                              acks decided goal_row goal_col role      priority (1), message
                                              waiting head dim                         (dim), broadcast (dim
                                                                                       when head = 1)

Agent -> agents, on every change and every heartbeat: where its AGV is (`row col`: its cell, or the
cell it is leaving; `dest`: the cell it drives to, -1 -1 when idle), the cell it claims (-1 -1:
none), how many claims it has made (`claims`; its current one is number `claims`), with the claim's
`precedence` (float32, sent unchanged: every agent ranks a claim with the same value), and `acks`:
for each agent it has heard, that agent's `claims` count in its newest report heard, as a flat
list `id,claims,id,claims,...`. `seq` (per sender, increasing) orders the reports; `sec nanosec`
is the sender's clock when it sent it (ROS time: the hosts' clocks must agree, as they do on one
host; a receiver bounds how far a silent agent can have gone from this stamp). The rule that reads
them: sim.holding; docs/real-fleet.md.

What the neighbours' decisions read of the sender's last decision (models.async_agents.Said), when
`decided` = 1: its goal, CBRP priority (float32), role (head, member or undefined; models.cbrp's
codes 1, 0, -1 in PeerReport.role), waiting count, message vector (dim) and, when head = 1, its broadcast (dim).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from std_msgs.msg import Float32MultiArray

from . import cdr
from .base import (ANY, MAX_AGENTS, MAX_INT, MAX_VECTOR, Expect, Schema, check_cell, check_int, check_sender,
                   float_array, layout, read_layout)
from .envelope import format_label, parse_label, to_int, to_ints
from .errors import RangeError, ShapeError

NONE_CELL = (-1, -1)
ROLE_CODES = {"head": 1, "member": 0, "undefined": -1}  # models.cbrp's codes (HEAD, MEMBER, UNDEFINED)
ROLE_WORDS = {v: k for k, v in ROLE_CODES.items()}


def _cell(name: str, key: str, cell) -> tuple[int, int] | None:
    """A cell, or None for (-1, -1)."""
    if cell is None or tuple(cell) == NONE_CELL:
        return None
    return (check_int(name, f"{key}_row", cell[0]), check_int(name, f"{key}_col", cell[1]))


def _adjacent(a, b) -> bool:
    return abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1


@dataclass(frozen=True, eq=False)
class PeerReport(Schema):
    """What an agent tells the others about its AGV, its claim and its last decision (module docstring)."""

    NAME, VERSION = "pico.report", 1
    KEYS = ("agent", "seq", "sec", "nanosec", "row", "col", "dest_row", "dest_col", "claim_row", "claim_col",
            "claims", "acks", "decided", "goal_row", "goal_col", "role", "waiting", "head", "dim")
    AXES = ("value",)

    agent: int
    seq: int
    sec: int
    nanosec: int
    cell: tuple[int, int]
    dest: tuple[int, int] | None = None
    claim: tuple[int, int] | None = None
    precedence: float = 0.0
    claims: int = 0
    acks: tuple[tuple[int, int], ...] = ()   # (agent, claims) pairs, ids ascending
    # the sender's last decision (None: none yet)
    goal: tuple[int, int] | None = None
    priority: float = 0.0
    role: int = 0
    waiting: int = 0
    message: np.ndarray | None = None
    cast: np.ndarray | None = None

    def __post_init__(self):
        n = self.NAME
        for k in ("agent", "seq", "sec", "nanosec", "claims", "waiting"):
            object.__setattr__(self, k, check_int(n, k, getattr(self, k), high=MAX_AGENTS - 1 if k == "agent" else MAX_INT))
        if self.nanosec >= 10**9:
            raise RangeError(n, f"nanosec={self.nanosec} is not below 10^9")
        if isinstance(self.role, bool) or self.role not in ROLE_WORDS:
            raise RangeError(n, f"role {self.role!r} is not 1 (head), 0 (member) or -1 (undefined)")
        object.__setattr__(self, "role", int(self.role))
        cell = _cell(n, "cell", self.cell)
        if cell is None:
            raise RangeError(n, "the AGV's cell is required")
        dest, claim = _cell(n, "dest", self.dest), _cell(n, "claim", self.claim)
        if dest is not None and not _adjacent(cell, dest):
            raise RangeError(n, f"dest {dest} is not next to the cell {cell}")
        if claim is not None and (dest is not None or not _adjacent(cell, claim)):
            raise RangeError(n, f"claim {claim}: only an idle AGV claims, a cell next to its own {cell}")
        object.__setattr__(self, "cell", cell)
        object.__setattr__(self, "dest", dest)
        object.__setattr__(self, "claim", claim)
        for k in ("precedence", "priority"):
            v = float(float_array(n, k, getattr(self, k), ()))
            object.__setattr__(self, k, v)
        acks = tuple((check_int(n, "acks", a, high=MAX_AGENTS - 1), check_int(n, "acks", c)) for a, c in self.acks)
        if any(x[0] >= y[0] for x, y in zip(acks, acks[1:])):
            raise RangeError(n, "acks must list each agent once, ids ascending")
        object.__setattr__(self, "acks", acks)
        if self.goal is None:
            if self.message is not None or self.cast is not None:
                raise RangeError(n, "a message or broadcast without a decision (goal)")
        else:
            object.__setattr__(self, "goal", _cell(n, "goal", self.goal))
            msg = float_array(n, "message", self.message if self.message is not None else [], (None,))
            object.__setattr__(self, "message", msg)
            if self.cast is not None:
                object.__setattr__(self, "cast", float_array(n, "cast", self.cast, (msg.shape[0],)))

    @property
    def stamp_s(self) -> float:
        return self.sec + self.nanosec * 1e-9

    @property
    def decided(self) -> bool:
        return self.goal is not None

    def check(self, expect: Expect = ANY) -> "PeerReport":
        check_sender(self.NAME, self.agent, expect)
        for key, c in (("cell", self.cell), ("dest", self.dest), ("claim", self.claim), ("goal", self.goal)):
            if c is not None:
                check_cell(self.NAME, key, c[0], c[1], expect)
        if expect.n_agents is not None and any(a >= expect.n_agents for a, _ in self.acks):
            raise RangeError(self.NAME, f"acks name an agent outside the {expect.n_agents}")
        if expect.dim is not None and self.decided and self.message.shape[0] != expect.dim:
            raise ShapeError(self.NAME, f"message of {self.message.shape[0]} values, expected {expect.dim}")
        return self

    def _fields(self) -> dict:
        d, c, g = self.dest or NONE_CELL, self.claim or NONE_CELL, self.goal or NONE_CELL
        return {"agent": self.agent, "seq": self.seq, "sec": self.sec, "nanosec": self.nanosec, "row": self.cell[0],
                "col": self.cell[1], "dest_row": d[0], "dest_col": d[1], "claim_row": c[0], "claim_col": c[1],
                "claims": self.claims, "acks": [v for pair in self.acks for v in pair], "decided": int(self.decided),
                "goal_row": g[0], "goal_col": g[1], "role": ROLE_WORDS[self.role], "waiting": self.waiting,
                "head": int(self.cast is not None), "dim": self.message.shape[0] if self.decided else 0}

    def _values(self) -> np.ndarray:
        parts = [[self.precedence]]
        if self.decided:
            parts += [[self.priority], self.message] + ([self.cast] if self.cast is not None else [])
        return np.concatenate([np.asarray(p, "<f4").ravel() for p in parts])

    def to_msg(self) -> Float32MultiArray:
        v = self._values()
        label = format_label(self.NAME, self.VERSION, self._fields())
        return Float32MultiArray(layout=layout(label, (("value", len(v)),)), data=v.tolist())

    def to_bytes(self) -> bytes:
        v = self._values()
        label = format_label(self.NAME, self.VERSION, self._fields())
        return cdr.float32_multiarray(cdr.layout(label, (("value", len(v)),)), v.tobytes())

    @classmethod
    def from_msg(cls, msg, expect: Expect = ANY) -> "PeerReport":
        n = cls.NAME
        label, sizes = read_layout(n, msg, cls.AXES, offset=0)
        raw = parse_label(label, n, cls.VERSION, cls.KEYS)
        f = {k: to_int(n, k, raw[k]) for k in cls.KEYS if k not in ("acks", "role")}
        if raw["role"] not in ROLE_CODES:
            raise RangeError(n, f"role {raw['role'][:20]!r} is not one of {tuple(ROLE_CODES)}")
        f["role"] = ROLE_CODES[raw["role"]]
        flat = to_ints(n, "acks", raw["acks"], limit=2 * MAX_AGENTS)
        if len(flat) % 2:
            raise ShapeError(n, "acks must be id,claims pairs")
        if f["decided"] not in (0, 1) or f["head"] not in (0, 1) or not 0 <= f["dim"] <= MAX_VECTOR:
            raise RangeError(n, "decided and head must be 0 or 1, dim in 0..MAX_VECTOR")
        dim = f["dim"]
        want = 1 + (1 + dim * (1 + f["head"]) if f["decided"] else 0)
        v = np.frombuffer(msg.data, dtype=np.float32) if len(msg.data) else np.zeros(0, np.float32)
        if sizes != (want,) or len(v) != want:
            raise ShapeError(n, f"{len(v)} values, expected {want}")
        if not f["decided"] and (f["head"] or dim):
            raise RangeError(n, "head and dim without a decision")
        said = {}
        if f["decided"]:
            said = {"goal": (f["goal_row"], f["goal_col"]), "priority": v[1], "message": v[2:2 + dim],
                    "cast": v[2 + dim:] if f["head"] else None}
        elif (f["goal_row"], f["goal_col"]) != NONE_CELL:
            raise RangeError(n, "a goal without a decision")
        if not math.isfinite(float(v[0])):
            raise RangeError(n, "precedence is not finite")
        return cls(f["agent"], f["seq"], f["sec"], f["nanosec"], (f["row"], f["col"]), (f["dest_row"], f["dest_col"]),
                   (f["claim_row"], f["claim_col"]), v[0], f["claims"], tuple(zip(flat[::2], flat[1::2])),
                   role=f["role"], waiting=f["waiting"], **said).check(expect)
