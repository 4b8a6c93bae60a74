"""Authentication of PICO's envelope messages in the application: HMAC-SHA256 with a fleet key.

DDS Security is not compiled into the PyPI ROS wheels (measured: FACTS section 6), so a sealed
message carries its own tag. Sealing appends three fields to the envelope label:

    pico.cmd/1 agent=3 tick=12 from=3 seq=1766063012000017 mac=<64 hex digits>

`from` is the sender ("sim", or an agent id), `seq` its per-sender, per-topic sequence number
(it starts at the sender's start time in microseconds, so a restarted sender continues above its
old numbers), and `mac` = HMAC-SHA256(fleet key, canonical bytes) where the canonical bytes are

    "pico.auth/1" NUL topic NUL label-up-to-" mac=" NUL axes (label:size:stride, ";"-joined)
    NUL data_offset NUL the data values (little endian)

so the tag binds the payload, the header fields, the sender and the topic (a command for agent 3
cannot be replayed as one for agent 5). A receiver's Verifier checks, in this order, and drops
with the reason:

    no_tag          no (or a malformed) from/seq/mac trailer
    foreign_sender  a sender that may not publish on this topic (the sim on /agv_3/cmd, agent 5
                    on /agv_3/cmd, an id outside the fleet)
    bad_tag         the MAC does not match (no key, another key, or altered content)
    replay          a sequence number already seen, or older than the last REPLAY_WINDOW

then removes the trailer, so the schemas' from_msg read the label as before. A Verifier without a
key (authentication off) accepts every message and only removes a trailer.

The fleet key is one line of at least 32 hex digits in a file (PICO_FLEET_KEY_FILE, or the
nodes' `fleet_key_file` parameter); `pico run` makes a fresh one per run. Every member of the
fleet holds the same key: it keeps out whoever does not have it, not a member that misbehaves.
"""
from __future__ import annotations

import functools
import hashlib
import hmac
import os
import re
import secrets
import time
from pathlib import Path

import numpy as np

from . import cdr
from .errors import SchemaError

KEY_ENV = "PICO_FLEET_KEY_FILE"
MIN_KEY_HEX = 32          # 128 bits
REPLAY_WINDOW = 64        # sequence numbers out of order still accepted (reliable topics keep order)
SIM = "sim"
_TAG = b"pico.auth/1"
_MAC = re.compile(r"[0-9a-f]{64}\Z")
_SEQ = re.compile(r"[0-9]{1,19}\Z")
_SENDER = re.compile(r"(sim|[0-9]{1,4})\Z")


class FleetKeyError(ValueError):
    """A fleet key file that is missing, unreadable or not a key."""


class AuthError(SchemaError):
    """A message that fails authentication; `reason` is one of AUTH_REASONS."""

    def __init__(self, reason: str, detail: str, schema: str = "pico.auth"):
        self.reason = reason
        super().__init__(schema, detail)


AUTH_REASONS = ("no_tag", "foreign_sender", "bad_tag", "replay")


def new_key_file(path) -> Path:
    """Write a fresh random key (256 bits) to `path`, readable by its owner only."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(32) + "\n")
    return p


def load_key(path) -> bytes:
    """The key in `path` (one line of hex digits); FleetKeyError with one clear line otherwise."""
    try:
        text = Path(path).read_text().strip()
    except OSError as e:
        raise FleetKeyError(f"fleet key file {path}: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise FleetKeyError(f"fleet key file {path} is not text (one line of hex digits)") from None
    if len(text) < MIN_KEY_HEX or len(text) % 2 or not re.fullmatch(r"[0-9a-fA-F]+", text):
        raise FleetKeyError(f"fleet key file {path} must hold one line of at least {MIN_KEY_HEX} hex digits")
    return bytes.fromhex(text)


def key_from(path: str = "", environ=None) -> bytes | None:
    """The fleet key from `path`, else from the file $PICO_FLEET_KEY_FILE names; None without either."""
    env = os.environ if environ is None else environ
    path = path or env.get(KEY_ENV, "")
    return load_key(path) if path else None


def _data_bytes(data, dtype: str) -> bytes:
    if isinstance(data, (bytes, bytearray)):
        return bytes(data) if dtype == "u1" else np.frombuffer(data, np.float32).astype(dtype).tobytes()
    return np.asarray(data, dtype=dtype).tobytes()


def _canonical(topic: str, body: str, dims, offset: int, data: bytes) -> bytes:
    return _canonical_axes(topic, body, _axes(tuple((d.label, int(d.size), int(d.stride)) for d in dims)), offset, data)


@functools.lru_cache(maxsize=256)
def _axes(dims: tuple) -> str:
    """The canonical text of the payload's dims ((label, size, stride) each; one per message shape)."""
    return ";".join(f"{label}:{int(size)}:{int(stride)}" for label, size, stride in dims)


@functools.lru_cache(maxsize=256)
def _shape_text(axes: tuple, offset: int) -> tuple[bytes, bytes]:
    """The canonical text of a message shape's axes and data_offset (Signer.seal_wire's parts)."""
    return _axes(cdr.payload_dims(axes)).encode(), str(int(offset)).encode()


def _canonical_axes(topic: str, body: str, axes: str, offset: int, data: bytes) -> bytes:
    return b"\0".join((_TAG, topic.encode(), body.encode(), axes.encode(), str(int(offset)).encode(), data))


def _mac(key: bytes, topic: str, body: str, dims, offset: int, data: bytes) -> str:
    return _hex_mac(key, _canonical(topic, body, dims, offset, data))


@functools.lru_cache(maxsize=8)
def _keyed(key: bytes):
    """HMAC-SHA256 with `key` and nothing hashed yet: copied per message (the key's pads once)."""
    return hmac.new(key, digestmod=hashlib.sha256)


def _hex_mac(key: bytes, canonical: bytes) -> str:
    h = _keyed(key).copy()
    h.update(canonical)
    return h.hexdigest()


def _dtype(msg) -> str:
    """Little-endian dtype of a MultiArray's values: UInt8MultiArray -> u1, else float32."""
    if isinstance(msg, cdr.MultiArray):
        return "u1" if msg.data.dtype == np.uint8 else "<f4"
    return "u1" if type(msg).__name__ == "UInt8MultiArray" else "<f4"


class Signer:
    """Seals one sender's messages: `from`, the next sequence number of the topic, the MAC."""

    def __init__(self, key: bytes, sender: str, start: int | None = None):
        if not _SENDER.match(str(sender)):
            raise ValueError(f"sender {sender!r} must be 'sim' or an agent id")
        self.key, self.sender = key, str(sender)
        self.start = time.time_ns() // 1000 if start is None else int(start)
        self.seq: dict[str, int] = {}

    def next_seq(self, topic: str) -> int:
        s = self.seq.get(topic, self.start)
        self.seq[topic] = s + 1
        return s

    def seal_bytes(self, raw: bytes, topic: str, dtype: str = "<f4") -> bytes:
        """A serialized MultiArray (pico_msgs_py.cdr; dtype "u1" for a UInt8MultiArray), sealed."""
        # (read once as parts: the layout after dim[0]'s label and the payload are kept as they are)
        m = cdr.read_parts(raw, dtype)
        body = f"{m.label} from={self.sender} seq={self.next_seq(topic)}"
        canonical = _canonical_axes(topic, body, _axes(m.dims), m.offset, m.data)
        return m.relabel(body + " mac=" + _hex_mac(self.key, canonical))

    def seal_wire(self, label: str, axes: tuple, offset: int, data: bytes, topic: str, dtype: str = "<f4") -> bytes:
        """A message given by its parts (a schema's `wire()`: envelope label, payload axes,
        data_offset, payload bytes), serialized and sealed: the same bytes as
        seal_bytes(cdr.multiarray(...)), without building and re-reading them first."""
        body = f"{label} from={self.sender} seq={self.next_seq(topic)}"
        axes_text, offset_text = _shape_text(axes, offset)
        h = _keyed(self.key).copy()  # (as _hex_mac(key, _canonical_axes(...)), its parts per shape made once)
        h.update(b"\0".join((_TAG, topic.encode(), body.encode(), axes_text, offset_text, data)))
        return cdr.multiarray(body + " mac=" + h.hexdigest(), axes, offset, data, dtype)

    def seal_schema(self, msg, topic: str) -> bytes:
        """A schema object (pico_msgs_py: one with `wire()`) serialized and sealed."""
        return self.seal_wire(*msg.wire(), topic, msg.DTYPE)

    def seal_msg(self, msg, topic: str):
        """A rosidl MultiArray (changed in place, and returned) sealed."""
        dims = msg.layout.dim
        body = f"{dims[0].label} from={self.sender} seq={self.next_seq(topic)}"
        data = _data_bytes(msg.data, _dtype(msg))
        dims[0].label = body + " mac=" + _mac(self.key, topic, body, dims[1:], msg.layout.data_offset, data)
        return msg


def split_trailer(label: str) -> tuple[str, str, int, str] | None:
    """(envelope label, sender, seq, mac) of a sealed label; None when it has no well-formed trailer."""
    rest, sep, mac = label.rpartition(" mac=")
    if not sep or not _MAC.match(mac):
        return None
    rest, sep, seq = rest.rpartition(" seq=")
    if not sep or not _SEQ.match(seq):
        return None
    env, sep, sender = rest.rpartition(" from=")
    if not sep or not _SENDER.match(sender):
        return None
    return env, sender, int(seq), mac


class Verifier:
    """Checks sealed messages (see the module docstring); keeps a replay window per sender and topic.

    `open(msg, topic, senders)` returns (sender, msg with the trailer removed) or raises AuthError;
    `senders`: the senders that may publish on this topic (a container of strings: "sim", "3")."""

    def __init__(self, key: bytes | None):
        self.key = key
        self.windows: dict[tuple[str, str], tuple[int, int]] = {}  # (sender, topic) -> (top seq, seen bits)

    @property
    def enabled(self) -> bool:
        return self.key is not None

    def open(self, msg, topic: str, senders):
        dims = msg.layout.dim
        if not len(dims):
            if self.key is None:
                return None, msg
            raise AuthError("no_tag", f"unsealed message on {topic} (no layout)")
        label = dims[0].label
        parts = split_trailer(label) if isinstance(label, str) else None
        if self.key is None:
            return (None, msg) if parts is None else (parts[1], _relabel(msg, parts[0]))
        if parts is None:
            raise AuthError("no_tag", f"unsealed message on {topic}")
        env, sender, seq, mac = parts
        if sender not in senders:
            raise AuthError("foreign_sender", f"sender {sender} may not publish on {topic}")
        body = label[:label.rindex(" mac=")]
        want = _mac(self.key, topic, body, dims[1:], msg.layout.data_offset, _data_bytes(msg.data, _dtype(msg)))
        if not hmac.compare_digest(want, mac):
            raise AuthError("bad_tag", f"message on {topic} from {sender}: wrong MAC")
        self._check_seq(sender, topic, seq)
        return sender, _relabel(msg, env)

    def note(self, sender: str, topic: str, seq: int) -> None:
        """Record a sequence number as seen without a message (the receiver's own sends)."""
        try:
            self._check_seq(str(sender), topic, int(seq))
        except AuthError:
            pass

    def _check_seq(self, sender: str, topic: str, seq: int) -> None:
        top, bits = self.windows.get((sender, topic), (-1, 0))
        if seq > top:
            shift = seq - top
            bits = ((bits << shift) | 1) & ((1 << REPLAY_WINDOW) - 1) if shift < REPLAY_WINDOW else 1
            self.windows[(sender, topic)] = (seq, bits)
            return
        back = top - seq
        if back >= REPLAY_WINDOW or bits >> back & 1:
            raise AuthError("replay", f"sequence number {seq} from {sender} on {topic} already seen or too old")
        self.windows[(sender, topic)] = (top, bits | 1 << back)


def _relabel(msg, label: str):
    if isinstance(msg, cdr.MultiArray):
        first, *rest = msg.layout.dim
        dims = (cdr.Dim(label, first.size, first.stride), *rest)
        return cdr.MultiArray(cdr.Layout(dims, msg.layout.data_offset), msg.data)
    msg.layout.dim[0].label = label
    return msg


class Fleet:
    """The agent senders "0".."n-1" (any agent id when n is 0, unknown), for Verifier.open."""

    def __init__(self, n: int, exclude=()):
        self.n, self.exclude = int(n), frozenset(str(i) for i in exclude)

    def __contains__(self, sender) -> bool:
        return (isinstance(sender, str) and sender.isdigit() and sender not in self.exclude
                and (self.n == 0 or int(sender) < self.n))
