"""What every schema shares: the receiver's expectations, field checks, the MultiArray layout."""
from __future__ import annotations

import dataclasses
import operator
from dataclasses import dataclass

import numpy as np
from std_msgs.msg import MultiArrayDimension, MultiArrayLayout

from . import cdr
from .errors import (MalformedError, NonFiniteError, RangeError, ShapeError, SpoofError,
                     StaleTickError, UnknownAgentError)

# Bounds on what a message may carry, whatever the receiver's context: every integer field fits
# an int32 (numpy index arithmetic on int64 never overflows), and sizes stay small enough that a
# forged message cannot make a receiver allocate much.
MAX_INT = 2**31 - 1
MAX_AGENTS = 4096          # ids 0..MAX_AGENTS-1; a broadcast's recipient list at most this long
MAX_VECTOR = 4096          # message vector length
MAX_FOV = 101              # observation window side
MAX_MAP_SIDE = 8192        # map height and width
MAX_MAP_CELLS = 2**24


@dataclass(frozen=True)
class Expect:
    """What the receiver knows; None skips that check.

    n_agents: ids must be in 0..n_agents-1.  tick: the current tick (anything else is stale).
    agent: the sender this topic belongs to (another id is spoofed).  shape: the map's (H, W),
    for positions.  dim: the message vector length.
    """

    n_agents: int | None = None
    tick: int | None = None
    agent: int | None = None
    shape: tuple[int, int] | None = None
    dim: int | None = None

    def replace(self, **kw) -> "Expect":
        return dataclasses.replace(self, **kw)


ANY = Expect()
_LABELS: dict = {}  # schema class -> (label template, getter of its KEYS, more than one key)


class Schema:
    """Mixin for the frozen schema dataclasses: NAME, VERSION, and equality that understands
    numpy fields. Subclasses validate intrinsic properties in __post_init__ and contextual ones
    in check(expect)."""

    NAME = ""
    VERSION = 0
    DTYPE = "<f4"  # the MultiArray's values: float32 ("u1": a UInt8MultiArray)

    def _key_label(self) -> str:
        """envelope.format_label(NAME, VERSION, the fields KEYS), for fields that are ints or
        words: the same text, from a template made once per class."""
        got = _LABELS.get(type(self))
        if got is None:
            keys = self.KEYS
            got = _LABELS[type(self)] = (" ".join([f"{self.NAME}/{self.VERSION}"] + [f"{k}={{}}" for k in keys]),
                                         operator.attrgetter(*keys), len(keys) > 1)
        template, get, many = got
        return template.format(*get(self)) if many else template.format(get(self))

    def wire(self) -> tuple:
        """(envelope label, payload axes ((name, size), ...), data_offset, payload bytes): what
        to_bytes serializes and auth.Signer.seal_wire seals."""
        raise NotImplementedError

    def to_bytes(self) -> bytes:
        """to_msg(), serialized (pico_msgs_py.cdr)."""
        return cdr.multiarray(*self.wire(), self.DTYPE)

    def __eq__(self, other):
        if type(other) is not type(self):
            return NotImplemented
        for f in dataclasses.fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if not (np.shape(a) == np.shape(b) and np.array_equal(a, b)):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None

    def check(self, expect: Expect = ANY) -> "Schema":
        return self


def store_int(m, key: str, v: int) -> None:
    """Store check_int's result `v` in the frozen schema `m` (unless it is the value there already)."""
    if getattr(m, key) is not v:
        object.__setattr__(m, key, v)


def check_int(schema: str, key: str, v, low: int = 0, high: int = MAX_INT) -> int:
    if type(v) is int and low <= v <= high:  # (the common case, without the calls below)
        return v
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
        raise MalformedError(schema, f"{key} must be an int, got {type(v).__name__}")
    v = int(v)
    if not low <= v <= high:
        raise RangeError(schema, f"{key}={v} outside {low}..{high}")
    return v


def check_agent(schema: str, key: str, agent: int, expect: Expect) -> None:
    if expect.n_agents is not None and not 0 <= agent < expect.n_agents:
        raise UnknownAgentError(schema, f"{key}={agent} is not one of the {expect.n_agents} agents")


def check_sender(schema: str, agent: int, expect: Expect) -> None:
    check_agent(schema, "agent", agent, expect)
    if expect.agent is not None and agent != expect.agent:
        raise SpoofError(schema, f"agent={agent} on the topic of agent {expect.agent}")


def check_tick(schema: str, tick: int, expect: Expect) -> None:
    if expect.tick is not None and tick != expect.tick:
        raise StaleTickError(schema, f"tick {tick}, current tick is {expect.tick}")


def check_cell(schema: str, key: str, row: int, col: int, expect: Expect) -> None:
    if expect.shape is not None:
        h, w = expect.shape
        if not (0 <= row < h and 0 <= col < w):
            raise RangeError(schema, f"{key} ({row}, {col}) outside the {h}x{w} map")


def float_array(schema: str, key: str, v, shape: tuple | None = None) -> np.ndarray:
    """A read-only float32 copy of v, checked for shape (None entries: any) and finiteness."""
    try:
        a = np.array(v, dtype=np.float32)
    except (TypeError, ValueError):
        raise MalformedError(schema, f"{key} is not numeric") from None
    if shape is not None and (a.ndim != len(shape) or any(
            s is not None and s != n for s, n in zip(shape, a.shape))):
        raise ShapeError(schema, f"{key} has shape {a.shape}, expected {shape}")
    if a.ndim == 1 and a.shape[0] > MAX_VECTOR:
        raise ShapeError(schema, f"{key} has {a.shape[0]} values, at most {MAX_VECTOR}")
    if not np.isfinite(a).all():
        raise NonFiniteError(schema, f"{key} holds NaN or infinity")
    a.flags.writeable = False
    return a


def layout(label: str, axes: tuple[tuple[str, int], ...], offset: int = 0) -> MultiArrayLayout:
    """dim[0] = the envelope (size 1), then the payload axes; strides as ROS defines them
    (stride[i] = product of sizes i..end)."""
    sizes = [1] + [int(n) for _, n in axes]
    strides = _strides(sizes)
    labels = [label] + [k for k, _ in axes]
    dims = [MultiArrayDimension(label=lab, size=n, stride=s) for lab, n, s in zip(labels, sizes, strides)]
    return MultiArrayLayout(dim=dims, data_offset=int(offset))


def _strides(sizes: list[int]) -> list[int]:
    out, acc = [], 1
    for n in reversed(sizes):
        acc *= n
        out.append(acc)
    return out[::-1]


def read_layout(schema: str, msg, axes: tuple[str, ...], offset: int | None = None) -> tuple[str, tuple[int, ...]]:
    """Check a MultiArray's layout against the axis names; return (envelope label, sizes).

    `offset`: the exact data_offset required (None: any). The data length must equal
    data_offset + product of the sizes.
    """
    dims = list(msg.layout.dim)
    if len(dims) != len(axes) + 1:
        raise MalformedError(schema, f"layout has {len(dims)} dims, expected {len(axes) + 1}")
    if dims[0].size != 1:
        raise ShapeError(schema, f"envelope dim has size {dims[0].size}, expected 1")
    for d, name in zip(dims[1:], axes):
        if d.label != name:
            raise MalformedError(schema, f"layout axis {d.label!r}, expected {name!r}")
    sizes = tuple(int(d.size) for d in dims[1:])
    expect_strides = _strides([1, *sizes])
    if [int(d.stride) for d in dims] != expect_strides:
        raise MalformedError(schema, f"layout strides {[d.stride for d in dims]}, expected {expect_strides}")
    off = int(msg.layout.data_offset)
    if offset is not None and off != offset:
        raise ShapeError(schema, f"data_offset {off}, expected {offset}")
    if len(msg.data) != off + expect_strides[0]:
        raise ShapeError(schema, f"{len(msg.data)} data values for layout {sizes} + offset {off}")
    return dims[0].label, sizes
