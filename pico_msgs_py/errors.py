"""Why a message was rejected. Nodes drop a rejected message and count it under `reason`."""
from __future__ import annotations


class SchemaError(ValueError):
    """A message that does not satisfy its schema. `schema` names it, `reason` is a short
    counter key (malformed, version, shape, range, nonfinite, unknown_agent, stale, spoofed)."""

    reason = "malformed"

    def __init__(self, schema: str, detail: str):
        self.schema, self.detail = schema, detail
        super().__init__(f"{schema}: {detail}")


class MalformedError(SchemaError):
    """Not this schema at all: wrong envelope label, missing or extra fields, bad layout."""

    reason = "malformed"


class VersionError(SchemaError):
    """The right schema in a version this code does not speak."""

    reason = "version"


class ShapeError(SchemaError):
    reason = "shape"


class RangeError(SchemaError):
    reason = "range"


class NonFiniteError(SchemaError):
    reason = "nonfinite"


class UnknownAgentError(SchemaError):
    """An agent id outside 0..n_agents-1."""

    reason = "unknown_agent"


class StaleTickError(SchemaError):
    """A tick other than the current one (late, early or from another episode)."""

    reason = "stale"


class SpoofError(SchemaError):
    """The agent id in the message is not that of the sender the topic belongs to."""

    reason = "spoofed"


REASONS = ("malformed", "version", "shape", "range", "nonfinite", "unknown_agent", "stale", "spoofed",
           "no_tag", "foreign_sender", "bad_tag", "replay")  # the last four: pico_msgs_py.auth
