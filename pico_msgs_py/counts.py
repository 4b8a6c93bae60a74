"""Every message a node receives, counted once per topic by its outcome, and every one it sends.

A receive callback ends in exactly one outcome: "accepted", "own" (a process's own message coming
back on a shared topic) or a drop reason (the SchemaError / AuthError reasons, and the nodes' own:
duplicate, late, stale, error, ...). So for every topic and receiver

    messages received = accepted + own + dropped (by reason)

and, with no loss on the wire, what the senders counted as sent. `receive()` runs a handler under
this rule: whatever it raises is counted (an unexpected exception as "error", logged) and never
reaches the executor. The counts travel on /diagnostics (metric_values) and in the results JSON
(as_dict).
"""
from __future__ import annotations

from collections import Counter

from .cdr import CDRError
from .errors import SchemaError

ACCEPTED, OWN = "accepted", "own"


class TopicCounts:
    def __init__(self):
        self.received: dict[str, Counter] = {}
        self.sent: Counter = Counter()

    def count(self, topic: str, outcome: str = ACCEPTED, n: int = 1) -> None:
        self.received.setdefault(topic, Counter())[outcome] += n

    def add_sent(self, topic: str, n: int = 1) -> None:
        self.sent[topic] += n

    def dropped(self, topic: str | None = None) -> Counter:
        """Drops by reason, of one topic or of all."""
        out = Counter()
        for t, c in self.received.items():
            if topic is None or t == topic:
                out.update({k: v for k, v in c.items() if k not in (ACCEPTED, OWN)})
        return out

    def total(self, topic: str) -> int:
        return sum(self.received.get(topic, Counter()).values())

    def as_dict(self) -> dict:
        """{"received": {topic: {"accepted": n, "own": n, "dropped": {reason: n}}}, "sent": {topic: n}}."""
        rx = {}
        for t, c in sorted(self.received.items()):
            rx[t] = {"accepted": c.get(ACCEPTED, 0), "own": c.get(OWN, 0),
                     "dropped": dict(sorted((k, v) for k, v in c.items() if k not in (ACCEPTED, OWN)))}
        return {"received": rx, "sent": dict(sorted(self.sent.items()))}

    @classmethod
    def from_dict(cls, d: dict) -> "TopicCounts":
        out = cls()
        for t, c in d.get("received", {}).items():
            for k in (ACCEPTED, OWN):
                if c.get(k):
                    out.count(t, k, c[k])
            for k, v in c.get("dropped", {}).items():
                out.count(t, k, v)
        for t, v in d.get("sent", {}).items():
            out.add_sent(t, v)
        return out

    def metric_values(self) -> dict[str, int]:
        """Flat /diagnostics KeyValues: "rx:<topic>:<outcome>" and "tx:<topic>"."""
        out = {f"rx:{t}:{k}": v for t, c in sorted(self.received.items()) for k, v in sorted(c.items())}
        out.update({f"tx:{t}": v for t, v in sorted(self.sent.items())})
        return out


def receive(counts: TopicCounts, topic: str, handle, msg, log=None) -> str:
    """Run handle(msg) -> its outcome (None: accepted); count it under `topic`; return it.
    Never raises: a schema or authentication error counts under its reason, unreadable bytes as
    malformed, anything else as error (logged with `log`, a callable taking one line)."""
    try:
        outcome = handle(msg) or ACCEPTED
    except SchemaError as e:
        outcome = e.reason
    except CDRError:
        outcome = "malformed"
    except Exception as e:  # noqa: BLE001 - whatever arrives, the node keeps running
        outcome = "error"
        if log is not None:
            try:
                log(f"error handling a message on {topic}: {e!r}")
            except Exception:  # noqa: BLE001
                pass
    counts.count(topic, outcome)
    return outcome
