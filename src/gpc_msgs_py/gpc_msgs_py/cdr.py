"""Serialized ``sensor_msgs/JointState``, ``tf2_msgs/TFMessage`` and ``geometry_msgs/PoseStamped`` for the
per-step publishers, without building a message; and ``JointState`` bytes read back without rclpy.

``rclpy`` publishes ``bytes`` as an already serialized message (``Publisher.publish`` takes either).
Converting a Python ``JointState`` to its C form costs most of a publish (about 28 µs of 33 µs for
six joints, 38 µs for a 25-field status on the development machine; ``docs/performance.md``), and
the names, the part that costs most, are the same in every message of a stream. :class:`JointStateCdr`
serializes them once and fills in only the stamp and the numbers; :class:`TFMessageCdr` does the same
for a ``/tf`` message of fixed frames (building its nested Python message cost 0.3 to 1.4 ms per
message in the composed loop), and :class:`PoseStampedCdr` for ``/flange_pose``.
:class:`JointStateDecoder` reads ``JointState`` bytes (a bag's) into a :class:`JointStateView`, the names
parsed once per stream: ``rclpy``'s deserialization of a six-joint state costs about 20 times more.

The encoding is the one every ROS 2 middleware uses on the wire and rosbag2 stores: a 4-byte
encapsulation header for little-endian plain CDR (``00 01 00 00``) and then the fields in order,
each aligned to its own size counted from the end of that header (OMG DDS-XTypes 1.3, 7.4.3.5,
"XCDR version 1"). Padding is zero, so the bytes equal those of a CDR serializer that zeroes its
padding (rosbags' ``serialize_cdr``; the test compares them bit for bit).
"""
from __future__ import annotations

import struct
from typing import NamedTuple, Sequence

import numpy as np

from gpc_msgs_py.errors import MessageError

CDR_LE_HEADER = b"\x00\x01\x00\x00"
"""Encapsulation header: plain CDR, little-endian (representation id ``CDR_LE``, options 0)."""

_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1


_STAMP_BY_ENDIANNESS = {0: struct.Struct(">iI"), 1: _STAMP}


def header_stamp_ns(data: bytes) -> int:
    """The ``header.stamp`` (ns) of a serialized message whose first field is a ``std_msgs/Header``.

    Reads the 8 bytes after the encapsulation header, in the byte order it names, without deserializing.

    Raises
    ------
    MessageError
        If ``data`` is too short or its encapsulation is not plain CDR.
    """
    if len(data) < 12 or data[0] != 0 or data[1] > 1:
        raise MessageError(f"not a plain CDR message with a header ({len(data)} bytes)")
    sec, nanosec = _STAMP_BY_ENDIANNESS[data[1]].unpack_from(data, 4)
    return sec * 1_000_000_000 + nanosec


def _pad(offset: int, align: int) -> bytes:
    return b"\x00" * (-offset % align)


def _cdr_string(text: str, offset: int) -> bytes:
    """A CDR string at payload ``offset``: padding to 4, length with the terminating NUL, bytes, NUL."""
    data = text.encode("utf-8")
    if b"\x00" in data:
        raise MessageError(f"string {text!r} holds a NUL character, which CDR cannot carry")
    return _pad(offset, 4) + _U32.pack(len(data) + 1) + data + b"\x00"


class JointStateCdr:
    """Serializes ``JointState`` messages with fixed ``name`` and ``frame_id``.

    Parameters
    ----------
    names : sequence of str
        ``name`` of every message.
    frame_id : str
        ``header.frame_id`` of every message.

    Examples
    --------
    >>> enc = JointStateCdr(["joint1"])
    >>> len(enc.encode(1_500_000_000, [0.25]))
    60
    """

    def __init__(self, names: Sequence[str], frame_id: str = "") -> None:
        self.names = tuple(names)
        self.frame_id = frame_id
        # Payload offsets count from the end of the encapsulation header; the stamp is 8 bytes.
        head = _cdr_string(frame_id, 8)
        head += _pad(8 + len(head), 4) + _U32.pack(len(self.names))
        for name in self.names:
            head += _cdr_string(name, 8 + len(head))
        self._head = head
        self._end = 8 + len(head)
        self._layouts: dict[tuple[int, int, int], struct.Struct] = {}

    def _layout(self, counts: tuple[int, int, int]) -> struct.Struct:
        """The whole message as one ``struct`` format for these sequence lengths (cached)."""
        fmt = f"<4siI{len(self._head)}s"
        offset = self._end
        for count in counts:
            fmt += "x" * (-offset % 4) + "I"
            offset += -offset % 4 + 4
            if count:
                fmt += "x" * (-offset % 8) + f"{count}d"
                offset += -offset % 8 + 8 * count
        layout = self._layouts[counts] = struct.Struct(fmt)
        return layout

    def encode(self, stamp_ns: int, position: Sequence[float],
               velocity: Sequence[float] = (), effort: Sequence[float] = ()) -> bytes:
        """The serialized message stamped ``stamp_ns`` (ns since the clock's epoch) with these numbers.

        The sequences are of floats (a list is fastest; ``ndarray.tolist()`` first).

        Raises
        ------
        MessageError
            If ``stamp_ns`` is beyond the int32 seconds of ``builtin_interfaces/Time``, or
            a sequence holds something other than numbers.
        """
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        if not _INT32_MIN <= sec <= _INT32_MAX:
            raise MessageError(f"stamp {stamp_ns} ns is outside builtin_interfaces/Time's int32 seconds "
                               f"{_INT32_MIN}..{_INT32_MAX} s")
        counts = (len(position), len(velocity), len(effort))
        layout = self._layouts.get(counts) or self._layout(counts)
        try:
            return layout.pack(CDR_LE_HEADER, sec, nanosec, self._head, counts[0], *position, counts[1], *velocity,
                               counts[2], *effort)
        except struct.error as exc:
            raise MessageError(f"JointState sequences must hold numbers: {exc}") from None


class TFMessageCdr:
    """Serializes ``tf2_msgs/TFMessage`` messages of fixed ``(frame_id, child_frame_id)`` pairs, one stamp.

    Every offset of such a message is fixed, so the whole message is one ``struct`` format.

    Parameters
    ----------
    frames : sequence of (str, str)
        ``(header.frame_id, child_frame_id)`` of each ``TransformStamped``, in order.

    Examples
    --------
    >>> enc = TFMessageCdr([("base_link", "link1")])
    >>> len(enc.encode(0, [[0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 1.0]]))
    100
    """

    def __init__(self, frames: Sequence[tuple[str, str]]) -> None:
        self.frames = tuple((str(a), str(b)) for a, b in frames)
        fmt = "<4sI"
        offset = 4  # payload offset after the sequence length
        blocks: list[bytes] = []
        for parent, child in self.frames:
            # TransformStamped: header (stamp, frame_id), child_frame_id, translation (3 d), rotation (4 d).
            fmt += "x" * (-offset % 4) + "iI"
            offset += -offset % 4 + 8
            strings = _cdr_string(parent, offset)
            strings += _cdr_string(child, offset + len(strings))
            blocks.append(strings)
            fmt += f"{len(strings)}s"
            offset += len(strings)
            fmt += "x" * (-offset % 8) + "7d"
            offset += -offset % 8 + 56
        self._strings = blocks
        self._layout = struct.Struct(fmt)

    def encode(self, stamp_ns: int, transforms: Sequence[Sequence[float]]) -> bytes:
        """The serialized message stamped ``stamp_ns``; ``transforms[i]`` is ``(x, y, z, qx, qy, qz, qw)`` of frame pair i.

        Raises
        ------
        MessageError
            If the stamp is beyond the int32 seconds of ``builtin_interfaces/Time``, the number of
            transforms is not the number of frame pairs, or one is not seven numbers.
        """
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        if not _INT32_MIN <= sec <= _INT32_MAX:
            raise MessageError(f"stamp {stamp_ns} ns is outside builtin_interfaces/Time's int32 seconds "
                               f"{_INT32_MIN}..{_INT32_MAX} s")
        if len(transforms) != len(self.frames):
            raise MessageError(f"{len(transforms)} transforms for {len(self.frames)} frame pairs")
        args: list[object] = [CDR_LE_HEADER, len(self.frames)]
        for strings, values in zip(self._strings, transforms):
            if len(values) != 7:
                raise MessageError(f"a transform is (x, y, z, qx, qy, qz, qw), got {len(values)} numbers")
            args += (sec, nanosec, strings, *values)
        try:
            return self._layout.pack(*args)
        except struct.error as exc:
            raise MessageError(f"TFMessage transforms must hold numbers: {exc}") from None


class PoseStampedCdr:
    """Serializes ``geometry_msgs/PoseStamped`` messages of one ``header.frame_id``.

    Every offset is fixed: the stamp, the frame id, then the position (x, y, z) and the orientation
    quaternion (x, y, z, w) as seven float64 aligned to 8.

    Examples
    --------
    >>> len(PoseStampedCdr("base_link").encode(0, (0.0, 0.0, 0.5), (0.0, 0.0, 0.0, 1.0)))
    84
    """

    def __init__(self, frame_id: str) -> None:
        self.frame_id = str(frame_id)
        self._frame = _cdr_string(self.frame_id, 8)
        offset = 8 + len(self._frame)
        self._layout = struct.Struct(f"<4siI{len(self._frame)}s{'x' * (-offset % 8)}7d")

    def encode(self, stamp_ns: int, position_m: Sequence[float], orientation_xyzw: Sequence[float]) -> bytes:
        """The serialized message stamped ``stamp_ns`` with this position and unit quaternion (x, y, z, w).

        Raises
        ------
        MessageError
            If the stamp is beyond the int32 seconds of ``builtin_interfaces/Time``, or the position
            is not three numbers or the orientation not four.
        """
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        if not _INT32_MIN <= sec <= _INT32_MAX:
            raise MessageError(f"stamp {stamp_ns} ns is outside builtin_interfaces/Time's int32 seconds "
                               f"{_INT32_MIN}..{_INT32_MAX} s")
        if len(position_m) != 3 or len(orientation_xyzw) != 4:
            raise MessageError(f"a pose is a position of 3 and a quaternion of 4 numbers, got {len(position_m)} "
                               f"and {len(orientation_xyzw)}")
        try:
            return self._layout.pack(CDR_LE_HEADER, sec, nanosec, self._frame, *position_m, *orientation_xyzw)
        except struct.error as exc:
            raise MessageError(f"PoseStamped values must be numbers: {exc}") from None


class Stamp(NamedTuple):
    """``builtin_interfaces/Time`` of a :class:`JointStateView`."""

    sec: int
    nanosec: int


class Header(NamedTuple):
    """``std_msgs/Header`` of a :class:`JointStateView`."""

    stamp: Stamp
    frame_id: str


class JointStateView(NamedTuple):
    """A deserialized ``sensor_msgs/JointState`` with the generated class's field names.

    ``position``, ``velocity`` and ``effort`` are float64 arrays (read-only views of the message's bytes
    when they are in the machine's byte order).
    """

    header: Header
    name: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


class JointStateDecoder:
    """Deserializes ``sensor_msgs/JointState`` CDR bytes into :class:`JointStateView`.

    The frame id and the names of a stream rarely change: the decoder keeps the bytes of the last few
    it parsed and recognises them by comparison, so a message costs a ``memcmp`` and three
    ``numpy.frombuffer``. Plain CDR, either byte order (the encapsulation header says which).

    Examples
    --------
    >>> data = JointStateCdr(["joint1"]).encode(1_500_000_000, [0.25])
    >>> view = JointStateDecoder().decode(data)
    >>> view.header.stamp, view.name, view.position.tolist(), view.velocity.size
    (Stamp(sec=1, nanosec=500000000), ('joint1',), [0.25], 0)
    """

    _KEEP = 8
    """Name blocks remembered (a stream's, plus a few others: a rogue publisher's, a reconfiguration's)."""

    def __init__(self) -> None:
        self._known: list[tuple[bytes, str, tuple[str, ...]]] = []

    def decode(self, data: bytes) -> JointStateView:
        """The message in ``data``.

        Raises
        ------
        MessageError
            If ``data`` is not a plain CDR ``JointState``: a wrong encapsulation, truncated, or a
            string that is not UTF-8 or lacks its terminating NUL. Bytes after the message are
            ignored, as ``rclpy`` ignores them (its own serializer can leave some).
        """
        if not isinstance(data, bytes):
            data = bytes(data)
        if len(data) < 12 or data[0] != 0 or data[1] > 1:
            raise MessageError(f"not a plain CDR message ({len(data)} bytes, encapsulation {data[:4].hex()})")
        little = data[1] == 1
        order = "<" if little else ">"
        try:
            sec, nanosec = (_STAMP if little else _STAMP_BY_ENDIANNESS[0]).unpack_from(data, 4)
            for block, frame_id, names in self._known:
                if data.startswith(block, 12):
                    off = 12 + len(block)
                    break
            else:
                frame_id, names, off = self._parse_names(data, order)
            arrays = []
            for _field in range(3):
                off += -(off - 4) % 4
                (count,) = struct.unpack_from(order + "I", data, off)
                off += 4
                if count:
                    off += -(off - 4) % 8
                values = np.frombuffer(data, order + "f8", count, off)
                arrays.append(values if values.dtype == np.float64 else values.astype(np.float64))
                off += 8 * count
        except (struct.error, ValueError) as exc:
            raise MessageError(f"JointState CDR of {len(data)} bytes is truncated or malformed: {exc}") from None
        return JointStateView(Header(Stamp(sec, nanosec), frame_id), names, arrays[0], arrays[1], arrays[2])

    def _parse_names(self, data: bytes, order: str) -> tuple[str, tuple[str, ...], int]:
        """Frame id and names from payload offset 8 on; remembers their bytes."""
        u32 = struct.Struct(order + "I")

        def string(off: int) -> tuple[str, int]:
            off += -(off - 4) % 4
            (size,) = u32.unpack_from(data, off)
            raw = data[off + 4: off + 4 + size]
            if size == 0 or len(raw) != size or raw[-1] != 0:
                raise MessageError(f"JointState CDR string at {off} of {size} bytes is truncated or not NUL-terminated")
            try:
                return raw[:-1].decode("utf-8"), off + 4 + size
            except UnicodeDecodeError as exc:
                raise MessageError(f"JointState CDR string at {off} is not UTF-8: {exc}") from None

        frame_id, off = string(12)
        off += -(off - 4) % 4
        (count,) = u32.unpack_from(data, off)
        off += 4
        if count > len(data):
            raise MessageError(f"JointState CDR names count {count} exceeds the {len(data)} bytes")
        names = []
        for _ in range(count):
            name, off = string(off)
            names.append(name)
        entry = (data[12:off], frame_id, tuple(names))
        self._known = [entry, *self._known[: self._KEEP - 1]]
        return entry[1], entry[2], off
