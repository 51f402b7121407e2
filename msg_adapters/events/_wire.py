"""Byte-level pieces of the two ROS serializations, for the numpy codecs in this package.

ROS 1 packs fields with no padding; ROS 2 CDR (XCDR1) prefixes a 4-byte encapsulation
header and aligns every primitive to its size, counted from the end of that header. Only
the primitives that event messages use are here: a reading cursor that names the message
and field in every error, writers for the ``std_msgs/Header`` prefix, and
:func:`malformed_input`, the guard that turns what numpy or struct raise on malformed
bytes into the package's error.
"""

from __future__ import annotations

import contextlib
import struct
from collections.abc import Iterator

import numpy as np

from msg_adapters.errors import MessageAdapterError
from msg_adapters.stamp import NS_PER_S, checked_stamp_ns

__all__ = [
    'CDR_LITTLE_ENDIAN',
    'WireCursor',
    'as_byte_array',
    'cdr_align',
    'cdr_header',
    'malformed_input',
    'ros1_header',
    'split_stamp',
]

#: Encapsulation header of little-endian plain CDR, what ROS 2 writes on x86 and ARM.
CDR_LITTLE_ENDIAN = b'\x00\x01\x00\x00'
_CDR_KINDS = {b'\x00\x00': '>', b'\x00\x01': '<'}  # CDR_BE, CDR_LE


#: What numpy, struct and the codecs' arithmetic raise on malformed input.
_MALFORMED_INPUT_ERRORS = (ValueError, TypeError, LookupError, OverflowError, MemoryError, struct.error)


@contextlib.contextmanager
def malformed_input(what: str) -> Iterator[None]:
    """Raise :class:`MessageAdapterError` naming ``what`` for a library error in the block.

    The codecs check every field they read, so what still escapes them from hostile
    bytes (a numpy ``ValueError`` or ``OverflowError``, a ``struct.error``, a
    ``MemoryError``) is reported like any other bad message, with the original chained.
    """
    try:
        yield
    except _MALFORMED_INPUT_ERRORS as err:
        msg = f'{what}: malformed message ({type(err).__name__}: {err})'
        raise MessageAdapterError(msg) from err


def as_byte_array(data: object) -> np.ndarray:
    """View bytes, bytearray, memoryview, array.array('B') or a uint8 sequence as uint8."""
    if isinstance(data, np.ndarray):
        return data.view(np.uint8).reshape(-1) if data.dtype.itemsize == 1 else data.view(np.uint8)
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except TypeError:
        return np.asarray(data, dtype=np.uint8)


def split_stamp(stamp_ns: int) -> tuple[int, int]:
    """Split int nanoseconds into (sec, nanosec) with 0 <= nanosec < 1e9."""
    sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
    return sec, nanosec


def cdr_align(buffer: bytearray, alignment: int) -> None:
    """Pad ``buffer`` (which starts with the 4-byte encapsulation) to ``alignment``."""
    buffer.extend(b'\x00' * (-(len(buffer) - 4) % alignment))


def ros1_header(*, seq: int, stamp_ns: int, frame_id: str) -> bytearray:
    """Serialize a ROS 1 ``std_msgs/Header``."""
    sec, nanosec = split_stamp(stamp_ns)
    if not 0 <= sec < 2**32:
        msg = f'header stamp {stamp_ns} ns does not fit ROS 1 time (unsigned 32-bit seconds)'
        raise MessageAdapterError(msg)
    name = frame_id.encode()
    return bytearray(struct.pack(f'<IIII{len(name)}s', seq & 0xFFFFFFFF, sec, nanosec, len(name), name))


def cdr_header(*, stamp_ns: int, frame_id: str) -> bytearray:
    """Serialize the encapsulation header plus a ROS 2 ``std_msgs/Header`` (little-endian)."""
    sec, nanosec = split_stamp(stamp_ns)
    if not -(2**31) <= sec < 2**31:
        msg = f'header stamp {stamp_ns} ns does not fit ROS 2 time (signed 32-bit seconds)'
        raise MessageAdapterError(msg)
    name = frame_id.encode() + b'\x00'
    return bytearray(CDR_LITTLE_ENDIAN + struct.pack(f'<iII{len(name)}s', sec, nanosec, len(name), name))


class WireCursor:
    """Sequential reader over one serialized message; every short read raises naming it.

    ``cdr=True`` reads the encapsulation header (little- or big-endian CDR) and aligns
    each read; ``cdr=False`` reads ROS 1 packed little-endian data.
    """

    def __init__(self, data: object, *, cdr: bool, what: str) -> None:
        self.data = as_byte_array(data)
        self.what = what
        self.cdr = cdr
        self.order = '<'
        self.offset = 0
        if cdr:
            kind = bytes(self.take(4, 'CDR encapsulation header')[:2])
            if kind not in _CDR_KINDS:
                msg = f'{what}: unsupported CDR encapsulation {kind.hex()}; expected 0000 or 0001'
                raise MessageAdapterError(msg)
            self.order = _CDR_KINDS[kind]

    def align(self, size: int) -> None:
        """Skip CDR padding before a primitive of ``size`` bytes (no-op for ROS 1)."""
        if self.cdr:
            self.offset += -(self.offset - 4) % size

    def take(self, count: int, field: str) -> np.ndarray:
        """Return the next ``count`` bytes, or raise naming ``field``."""
        end = self.offset + count
        if count < 0 or end > self.data.size:
            msg = (
                f'{self.what}: truncated message, field {field} needs {count} bytes at offset '
                f'{self.offset} but only {self.data.size - self.offset} remain'
            )
            raise MessageAdapterError(msg)
        chunk = self.data[self.offset:end]
        self.offset = end
        return chunk

    def scalar(self, code: str, field: str) -> int:
        """Read one struct-module primitive (``'I'``, ``'i'``, ``'Q'``, ``'B'``)."""
        size = struct.calcsize(code)
        self.align(size)
        return struct.unpack(self.order + code, self.take(size, field).tobytes())[0]

    def string(self, field: str) -> str:
        """Read a string: ROS 1 without, CDR with a terminating NUL counted in its length."""
        length = self.scalar('I', f'{field} length')
        raw = self.take(length, field).tobytes()
        return (raw[:-1] if self.cdr and raw.endswith(b'\x00') else raw).decode(errors='replace')

    def header(self) -> tuple[int, str]:
        """Read a ``std_msgs/Header``; returns (stamp ns, frame_id)."""
        if not self.cdr:
            self.scalar('I', 'header.seq')
        sec = self.scalar('i' if self.cdr else 'I', 'header.stamp.sec')
        nanosec = self.scalar('I', 'header.stamp.nanosec')
        return checked_stamp_ns(sec, nanosec, f'{self.what} header.stamp'), self.string('header.frame_id')
