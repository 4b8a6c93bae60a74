"""The serialized (CDR, little endian) form of the std_msgs MultiArrays the schemas use, built
directly: publishing these bytes skips building a rosidl message object (~30 us for the layout's
dimension objects) and rclpy's conversion of it (a 64-agent process sends ~200 messages a tick).
`Publisher.publish(bytes)` sends them as they are; subscribers of the ordinary type read them as
usual. tests/test_msgs.py checks that they deserialize to exactly `to_msg()`.

  Float32MultiArray / UInt8MultiArray = layout: dim[] (label string, size uint32, stride uint32),
  data_offset uint32; data[] (float32 / uint8). Strings: uint32 length with the NUL, bytes, NUL.
  Every field is 4-byte aligned, relative to the end of the 4-byte encapsulation header.
"""
from __future__ import annotations

import functools
import struct
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

HEADER = b"\x00\x01\x00\x00"  # CDR little endian, no options
_U32 = struct.Struct("<I")
_II = struct.Struct("<II")


def _string(s: str) -> bytes:
    b = s.encode() + b"\x00"
    return _U32.pack(len(b)) + b + b"\x00" * (-len(b) % 4)


def layout(label: str, axes: tuple[tuple[str, int], ...], offset: int = 0) -> bytes:
    """The layout of pico_msgs_py.base.layout: dim[0] the envelope (size 1), then the axes."""
    head, rest = _layout_parts(tuple(axes), int(offset))
    return head + _string(label) + rest


@functools.lru_cache(maxsize=256)
def _layout_parts(axes: tuple[tuple[str, int], ...], offset: int) -> tuple[bytes, bytes]:
    """What surrounds the label: the dim count before it; dim[0]'s size and stride, the axes'
    dims and data_offset after it (the same for every message of a shape)."""
    sizes = [1] + [int(n) for _, n in axes]
    strides, acc = [], 1
    for n in reversed(sizes):
        acc *= n
        strides.append(acc)
    strides.reverse()
    rest = [struct.pack("<II", 1, strides[0])]
    for (name, _), n, s in zip(axes, sizes[1:], strides[1:]):
        rest += [_string(name), struct.pack("<II", n, s)]
    rest.append(_U32.pack(offset))
    return _U32.pack(len(sizes)), b"".join(rest)


@functools.lru_cache(maxsize=256)
def payload_dims(axes: tuple[tuple[str, int], ...]) -> tuple:
    """The payload's dims (dim[1:]) as read_parts reads them: (label, size, stride) of each axis."""
    sizes = [int(n) for _, n in axes]
    strides, acc = [], 1
    for n in reversed(sizes):
        acc *= n
        strides.append(acc)
    strides.reverse()
    return tuple((name, n, s) for (name, _), n, s in zip(axes, sizes, strides))


def multiarray(label: str, axes: tuple[tuple[str, int], ...], offset: int, data: bytes, dtype: str = "<f4") -> bytes:
    """A whole serialized MultiArray from its parts (a schema's `wire()`): Float32MultiArray, or
    UInt8MultiArray for dtype "u1"."""
    lay = layout(label, axes, offset)
    return HEADER + lay + _U32.pack(len(data) if dtype == "u1" else len(data) // 4) + data


def float32_multiarray(layout_bytes: bytes, data: bytes) -> bytes:
    """data: the float32 values' bytes (little endian)."""
    return HEADER + layout_bytes + _U32.pack(len(data) // 4) + data


def uint8_multiarray(layout_bytes: bytes, data: bytes) -> bytes:
    return HEADER + layout_bytes + _U32.pack(len(data)) + data


# --- reading -----------------------------------------------------------------------------------


class CDRError(ValueError):
    """Bytes that are not a well-formed serialized MultiArray."""


@dataclass(frozen=True)
class Dim:
    label: str
    size: int
    stride: int


@dataclass(frozen=True)
class Layout:
    dim: tuple
    data_offset: int


@dataclass(frozen=True)
class MultiArray:
    """A serialized MultiArray read without building a rosidl message: the same fields the
    schemas' from_msg read (layout.dim[i].label / size / stride, layout.data_offset, data),
    with `data` a read-only numpy view of the payload."""

    layout: Layout
    data: np.ndarray


def read_multiarray(raw: bytes, dtype: str = "<f4") -> MultiArray:
    """Parse a serialized Float32MultiArray (dtype "<f4") or UInt8MultiArray ("u1"); raises
    CDRError on anything malformed (truncated, a bad string, trailing bytes)."""
    dims, offset, at, count, _ = _parse(raw, dtype)
    try:
        data = np.frombuffer(raw, dtype=dtype, count=count, offset=at)
    except (ValueError, TypeError) as e:
        raise CDRError(str(e)) from None
    return MultiArray(Layout(tuple(Dim(*d) for d in dims), offset), data)


class Parts(NamedTuple):
    """What sealing needs of a serialized MultiArray, without building one (pico_msgs_py.auth):
    dim[0]'s label, the other dims as (label, size, stride), data_offset, the payload's bytes, and
    `after`: the bytes that follow dim[0]'s label up to the payload's end (the rest of the layout,
    the count and the payload), which a relabelled message keeps as they are."""

    label: str
    dims: tuple
    offset: int
    data: bytes
    after: bytes

    def relabel(self, label: str) -> bytes:
        """The same message with dim[0]'s label replaced (serialized as read_multiarray reads it)."""
        return HEADER + _U32.pack(len(self.dims) + 1) + _string(label) + self.after


def read_parts(raw: bytes, dtype: str = "<f4") -> Parts:
    """read_multiarray's checks, returning Parts (CDRError on anything malformed; no dims: one)."""
    dims, offset, at, count, label_end = _parse(raw, dtype)
    if not dims:
        raise CDRError("no dims")
    end = at + count * np.dtype(dtype).itemsize
    return Parts(dims[0][0], tuple(dims[1:]), offset, bytes(raw[at:end]), bytes(raw[label_end:end]))


def _parse(raw: bytes, dtype: str) -> tuple[list, int, int, int, int]:
    """(dims as (label, size, stride), data_offset, where the payload starts, its count, where
    dim[0]'s label string (with its padding) ends); CDRError on anything malformed."""
    try:
        if raw[:4] != HEADER:
            raise CDRError("not little-endian plain CDR")
        at, base = 4, 4
        (n_dims,) = _U32.unpack_from(raw, at)
        at += 4
        if n_dims > 16:
            raise CDRError(f"{n_dims} dims")
        dims, label_end = [], at
        for _ in range(n_dims):
            (n,) = _U32.unpack_from(raw, at)
            at += 4
            if n == 0 or at + n > len(raw) or raw[at + n - 1] != 0:
                raise CDRError("bad dim label")
            label = raw[at:at + n - 1].decode()
            at += n + (-(at + n - base) % 4)
            if not dims:
                label_end = at
            size, stride = _II.unpack_from(raw, at)
            at += 8
            dims.append((label, size, stride))
        offset, count = _II.unpack_from(raw, at)
        at += 8
        end = at + count * np.dtype(dtype).itemsize
        # Between processes the payload arrives padded with zeros to a multiple of 4 bytes (a
        # UInt8MultiArray's 1-byte action gets 3): that padding, and nothing else, may follow.
        pad = raw[end:]
        if len(raw) < end or len(pad) > 3 or len(raw) % 4 and pad or pad.strip(b"\x00"):
            raise CDRError(f"{len(raw) - at} payload bytes for {count} values")
    except (struct.error, UnicodeDecodeError, IndexError, TypeError) as e:
        raise CDRError(str(e)) from None
    return dims, offset, at, count, label_end
