"""The envelope of PICO's own messages: schema name, version and integer header fields, carried
as text in the label of the first MultiArray dimension, e.g.

    layout.dim[0].label = "pico.cmd/1 agent=3 tick=12"

`ros2 topic echo` prints it as is. dim[0] is a real dimension of size 1 (one record), so a
generic MultiArray reader sees a well-formed array; dims 1.. name the payload's axes.
Values are ints, comma-separated int lists (may be empty) or words (e.g. role=head).
"""
from __future__ import annotations

from .errors import MalformedError, VersionError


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
    try:
        return int(raw)
    except ValueError:
        raise MalformedError(name, f"{key}={raw!r} is not an integer") from None


def to_ints(name: str, key: str, raw: str) -> tuple[int, ...]:
    if raw == "":
        return ()
    return tuple(to_int(name, key, x) for x in raw.split(","))
