"""The envelope of PICO's own messages: schema name, version and integer header fields, carried
as text in the label of the first MultiArray dimension, e.g.

    layout.dim[0].label = "pico.cmd/1 agent=3 tick=12"

`ros2 topic echo` prints it as is. dim[0] is a real dimension of size 1 (one record), so a
generic MultiArray reader sees a well-formed array; dims 1.. name the payload's axes.
Values are ints, comma-separated int lists (may be empty) or words (e.g. role=head).
"""
from __future__ import annotations

import functools
import re

from .errors import MalformedError, RangeError, VersionError

MAX_LABEL = 32768  # characters: a longer label is not one of ours (a broadcast to 4096 agents fits)
# ASCII digits only, at most 12 of them: Python's int() would also take "1_000", " 7", "\u0663"
# and million-digit strings (seconds to parse).
_INT = re.compile(r"-?[0-9]{1,12}\Z")


def format_label(name: str, version: int, fields: dict) -> str:
    parts = [f"{name}/{version}"]
    for k, v in fields.items():
        if isinstance(v, (tuple, list)):
            v = ",".join(str(int(x)) for x in v)
        parts.append(f"{k}={v}")
    return " ".join(parts)


def parse_label(label: str, name: str, version: int, keys: tuple[str, ...]) -> dict[str, str]:
    """Check name and version; return the raw field strings, exactly `keys`."""
    if not isinstance(label, str) or not label:
        raise MalformedError(name, "no envelope label in layout.dim[0]")
    if len(label) > MAX_LABEL:
        raise MalformedError(name, f"envelope label of {len(label)} characters, at most {MAX_LABEL}")
    head, *rest = label.split(" ")
    got_name, sep, got_ver = head.partition("/")
    if got_name != name or not sep:
        raise MalformedError(name, f"envelope {head!r} is not {name}/<version>")
    if got_ver != str(version):
        raise VersionError(name, f"version {got_ver!r}, this code speaks {version}")
    fields = {}
    for tok in rest:
        k, sep, v = tok.partition("=")
        if not sep or not k or k in fields:
            raise MalformedError(name, f"bad or repeated envelope field {tok!r}")
        fields[k] = v
    if set(fields) != set(keys):
        missing, extra = sorted(set(keys) - set(fields)), sorted(set(fields) - set(keys))
        raise MalformedError(name, f"envelope fields: missing {missing}, unexpected {extra}")
    return fields


def to_int(name: str, key: str, raw: str) -> int:
    if not _INT.match(raw):
        raise MalformedError(name, f"{key}={raw[:40]!r} is not a decimal integer of at most 12 digits")
    return int(raw)


def to_ints(name: str, key: str, raw: str, limit: int = 4096) -> tuple[int, ...]:
    if raw == "":
        return ()
    parts = raw.split(",")
    if len(parts) > limit:
        raise RangeError(name, f"{key} lists {len(parts)} values, at most {limit}")
    return tuple(to_int(name, key, x) for x in parts)


@functools.lru_cache(maxsize=64)
def _in_order(name: str, version: int, keys: tuple[str, ...]) -> re.Pattern:
    """A label of exactly `keys` in this order, each a decimal integer as to_int takes it."""
    return re.compile(re.escape(f"{name}/{version}") + "".join(f" {re.escape(k)}=(-?[0-9]{{1,12}})" for k in keys)
                      + r"\Z")


def parse_ints(label: str, name: str, version: int, keys: tuple[str, ...]) -> dict[str, int]:
    """parse_label, then to_int of every field, for a label of integer fields only: the form the
    schemas write (the keys in order) in one match; anything else through parse_label and to_int
    (the same checks, the same errors)."""
    if isinstance(label, str):
        m = _in_order(name, version, keys).match(label)
        if m is not None:
            return dict(zip(keys, map(int, m.groups())))
    raw = parse_label(label, name, version, keys)
    return {k: to_int(name, k, raw[k]) for k in keys}
