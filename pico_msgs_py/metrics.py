"""Metrics on /diagnostics (diagnostic_msgs/DiagnosticArray), readable with `ros2 topic echo`.

One DiagnosticStatus per report: name "pico: <source>" (the diagnostic_aggregator's
"<node>: <what>" convention), hardware_id "pico", and KeyValues, the first three always
schema=pico.metrics/1, episode, tick; then the metric values. Numbers travel as text: ints
as digits, floats as repr() (so they round-trip exactly); other text stays text.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Header

from .base import ANY, Expect, Schema, check_int, check_tick
from .envelope import parse_label
from .errors import MalformedError, NonFiniteError, RangeError
from .grid import tick_time, time_tick

LEVELS = {"OK": 0, "WARN": 1, "ERROR": 2, "STALE": 3}
_INT = re.compile(r"-?\d+\Z")
_NAME_PREFIX = "pico: "


def _format(v) -> str:
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _parse(raw: str):
    if _INT.match(raw):
        return int(raw)
    try:
        return float(raw)
    except ValueError:
        return raw


@dataclass(frozen=True, eq=False)
class Metrics(Schema):
    """`values`: metric name -> int, finite float or str (e.g. the instance name)."""

    NAME, VERSION = "pico.metrics", 1

    source: str
    episode: int
    tick: int
    values: dict = field(default_factory=dict)
    level: int = 0
    message: str = ""

    def __post_init__(self):
        n = self.NAME
        if not self.source or " " in self.source:
            raise MalformedError(n, f"source {self.source!r} must be one non-empty word")
        for k in ("episode", "tick"):
            object.__setattr__(self, k, check_int(n, k, getattr(self, k)))
        object.__setattr__(self, "level", check_int(n, "level", self.level, 0, 3))
        vals = {}
        for k, v in dict(self.values).items():
            if not isinstance(k, str) or not k or k in ("schema", "episode", "tick"):
                raise MalformedError(n, f"bad metric name {k!r}")
            if hasattr(v, "item"):  # numpy scalar
                v = v.item()
            if isinstance(v, float) and not math.isfinite(v):
                raise NonFiniteError(n, f"metric {k} = {v}")
            if not isinstance(v, (int, float, str)):
                raise MalformedError(n, f"metric {k} has type {type(v).__name__}")
            vals[k] = int(v) if isinstance(v, bool) else v
        object.__setattr__(self, "values", vals)

    def check(self, expect: Expect = ANY) -> "Metrics":
        check_tick(self.NAME, self.tick, expect)
        return self

    def to_status(self) -> DiagnosticStatus:
        kv = [KeyValue(key="schema", value=f"{self.NAME}/{self.VERSION}"),
              KeyValue(key="episode", value=str(self.episode)), KeyValue(key="tick", value=str(self.tick))]
        kv += [KeyValue(key=k, value=_format(v)) for k, v in self.values.items()]
        return DiagnosticStatus(level=bytes([self.level]), name=_NAME_PREFIX + self.source,
                                message=self.message, hardware_id="pico", values=kv)

    def to_msg(self) -> DiagnosticArray:
        return DiagnosticArray(header=Header(stamp=tick_time(self.tick)), status=[self.to_status()])

    @classmethod
    def from_status(cls, st, expect: Expect = ANY) -> "Metrics":
        kv = [(x.key, x.value) for x in st.values]
        if len(kv) < 3 or kv[0][0] != "schema":
            raise MalformedError(cls.NAME, "status does not start with a schema key")
        parse_label(kv[0][1], cls.NAME, cls.VERSION, ())
        if [k for k, _ in kv[1:3]] != ["episode", "tick"]:
            raise MalformedError(cls.NAME, "keys 2 and 3 must be episode and tick")
        if not st.name.startswith(_NAME_PREFIX):
            raise MalformedError(cls.NAME, f"status name {st.name!r} lacks {_NAME_PREFIX!r}")
        values = {}
        for k, v in kv[3:]:
            if k in values:
                raise MalformedError(cls.NAME, f"repeated metric {k!r}")
            values[k] = _parse(v)
        ep, tick = _parse(kv[1][1]), _parse(kv[2][1])
        if not isinstance(ep, int) or not isinstance(tick, int):
            raise MalformedError(cls.NAME, f"episode {kv[1][1]!r} / tick {kv[2][1]!r} not integers")
        level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
        return cls(st.name[len(_NAME_PREFIX):], ep, tick, values, level, st.message).check(expect)

    @classmethod
    def from_msg(cls, msg, expect: Expect = ANY) -> list["Metrics"]:
        """Every pico status in the array (other nodes' statuses are skipped, not errors)."""
        out = []
        for st in msg.status:
            if st.hardware_id == "pico":
                m = cls.from_status(st, expect)
                if m.tick != time_tick(cls.NAME, msg.header.stamp):
                    raise RangeError(cls.NAME, f"status tick {m.tick} != header stamp {msg.header.stamp.sec}")
                out.append(m)
        return out
