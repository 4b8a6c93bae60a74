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

HEADER = b"\x00\x01\x00\x00"  # CDR little endian, no options
_U32 = struct.Struct("<I")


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


def float32_multiarray(layout_bytes: bytes, data: bytes) -> bytes:
    """data: the float32 values' bytes (little endian)."""
    return HEADER + layout_bytes + _U32.pack(len(data) // 4) + data


def uint8_multiarray(layout_bytes: bytes, data: bytes) -> bytes:
    return HEADER + layout_bytes + _U32.pack(len(data)) + data
