# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
sensor_msgs PointCloud2, Image and CompressedImage in serialized (CDR) form, without messages.

The node's hot path receives keypoint clouds and publishes point clouds of
thousands of points many times a second. Through rclpy's typed messages each
one is converted field by field into Python objects on arrival (a
``PointField`` per field, a ``Header``, a copy of ``data``) and back into C
on publishing, which costs more than the triangulation itself. A subscription
created with ``raw=True`` hands over the serialized bytes instead, and
``Publisher.publish`` accepts bytes; this module reads and writes those bytes
for PointCloud2 directly:

- :func:`read_cloud` returns a :class:`CloudView` with the attributes of a
  PointCloud2 that the readers in :mod:`.pointcloud` use, whose ``data`` is
  a zero-copy view of the received bytes. Anything but a well-formed
  little-endian CDR payload (another encapsulation, a truncated or
  inconsistent buffer) goes through rclpy's own deserialiser, so the result
  is never weaker than a typed subscription's.
- :class:`CloudRecordWriter` keeps one serialized output message whose data
  the caller fills in place, and returns it as bytes to publish.
- :class:`ImageReader` does for the matcher's images what :class:`CloudReader`
  does for clouds: an :class:`ImageView` (sensor_msgs/Image) or a
  :class:`CompressedImageView` (sensor_msgs/CompressedImage) whose ``data``
  is a zero-copy view of the received bytes, and rclpy's deserialiser for
  anything it does not accept.

The wire format is OMG CDR (XCDR version 1) as Fast DDS and every ROS 2
middleware writes it for ROS messages: a 4-byte encapsulation header (0x0001
little-endian, then two option bytes) and the members in
order, each primitive aligned to its size relative to the end of that header;
a string is a uint32 length counting its NUL, the characters and the NUL; a
sequence is a uint32 count and its elements.
"""

import collections
from collections.abc import Iterable
import struct
from typing import Any

import numpy as np

__all__ = ['CloudReader', 'CloudRecordWriter', 'CloudView', 'CompressedImageView',
           'ImageReader', 'ImageView', 'read_cloud', 'Stamp']

_ENCAPSULATION = 4
_CDR_LE = b'\x00\x01'

Stamp = collections.namedtuple('Stamp', 'sec nanosec')
Header = collections.namedtuple('Header', 'stamp frame_id')
Field = collections.namedtuple('Field', 'name offset datatype count')


class CloudView:
    """
    A received PointCloud2 read from its serialized bytes.

    Has the attributes of ``sensor_msgs.msg.PointCloud2`` (``header.stamp.sec``
    and ``nanosec``, ``header.frame_id``, ``height``, ``width``, ``fields``
    with ``name``, ``offset``, ``datatype``, ``count``, ``is_bigendian``,
    ``point_step``, ``row_step``, ``data``, ``is_dense``); treat them as
    read-only. ``data`` is a read-only memoryview of the received buffer; ``layout`` is
    a hashable summary of everything but the stamp, frame and data, equal for
    two clouds exactly when their fields and sizes are.
    """

    __slots__ = ('header', 'height', 'width', 'fields', 'is_bigendian', 'point_step',
                 'row_step', 'data', 'is_dense', 'layout')

    def __init__(self, header: Header, height: int, width: int, fields: tuple[Field, ...],
                 is_bigendian: bool, point_step: int, row_step: int, data: memoryview,
                 is_dense: bool) -> None:
        self.header = header
        self.height = height
        self.width = width
        self.fields = fields
        self.is_bigendian = is_bigendian
        self.point_step = point_step
        self.row_step = row_step
        self.data = data
        self.is_dense = is_dense
        self.layout = (height, width, fields, is_bigendian, point_step, row_step, len(data))


class _Reader:
    """Sequential aligned reads from one CDR payload; IndexError past its end."""

    __slots__ = ('buffer', 'position', 'end')

    def __init__(self, buffer):
        self.buffer = buffer
        self.position = _ENCAPSULATION
        self.end = len(buffer)

    def align(self, size):
        offset = (self.position - _ENCAPSULATION) % size
        if offset:
            self.position += size - offset

    def unpack(self, layout):
        """Read with a struct format (already aligned by the caller)."""
        values = layout.unpack_from(self.buffer, self.position)
        self.position += layout.size
        if self.position > self.end:
            raise IndexError('past the end of the buffer')
        return values

    def string(self, uint32):
        self.align(4)
        (length,) = self.unpack(uint32)
        start = self.position
        stop = start + length
        if length < 1 or stop > self.end or self.buffer[stop - 1] != 0:
            raise IndexError('not a CDR string')
        self.position = stop
        return str(self.buffer[start:stop - 1], 'utf-8')


class _Formats:
    """The struct formats of the members, little-endian."""

    uint32 = struct.Struct('<I')
    stamp = struct.Struct('<iI')
    sizes = struct.Struct('<II')
    field_tail = struct.Struct('<IB')
    steps = sizes


def _read_plain(buffer, read_body):
    """
    Read a plain little-endian CDR message whose first member is a std_msgs/Header.

    Return ``read_body(reader, header)``, the reader standing 4-aligned after
    the header; None for another encapsulation or for bytes that are not a
    well-formed message (`read_body` may return None too, or raise
    IndexError, struct.error or UnicodeDecodeError for that).
    """
    if bytes(buffer[0:2]) != _CDR_LE:
        return None
    formats = _Formats
    reader = _Reader(buffer)
    try:
        sec, nanosec = reader.unpack(formats.stamp)
        frame_id = reader.string(formats.uint32)
        reader.align(4)
        return read_body(reader, Header(Stamp(sec, nanosec), frame_id))
    except (IndexError, struct.error, UnicodeDecodeError):
        return None


class CloudReader:
    """
    Reads serialized PointCloud2s; see :func:`read_cloud`.

    Keeps the layout (sizes, fields, steps: the bytes between the frame name
    and the data) of the last cloud it read. A stream repeats it from message
    to message, and then only the stamp, the frame name and the data are read
    anew; a cloud whose layout bytes differ in any byte is read in full.
    """

    def __init__(self):
        self._last = None          # the layout bytes of the last cloud
        self._last_layout = None   # and what they read as

    def read(self, serialized: bytes) -> Any:
        """Return what :func:`read_cloud` returns for `serialized`."""
        view = self._parse(serialized)
        if view is not None:
            return view
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import PointCloud2
        try:
            return deserialize_message(serialized, PointCloud2)
        except Exception as exc:    # noqa: B902 - rclpy raises RuntimeError or its own types
            raise ValueError(f'the PointCloud2 bytes cannot be deserialised '
                             f'({len(serialized)} bytes): {exc}') from None

    def _parse(self, buffer):
        """Return the CloudView of a plain-CDR payload, or None if it is not one."""
        return _read_plain(buffer, self._read_body)

    def _read_body(self, reader, header):
        """Read the members after the header; None if they do not end the message."""
        buffer = reader.buffer
        layout_at = reader.position
        last = self._last
        if last is not None and buffer[layout_at:layout_at + len(last)] == last:
            layout = self._last_layout
            reader.position += len(last)
        else:
            layout = _read_layout(reader, _Formats)
            self._last = bytes(buffer[layout_at:reader.position])
            self._last_layout = layout
        size = layout[-1]
        start = reader.position
        stop = start + size
        if stop >= reader.end:
            return None
        is_dense = buffer[stop]
        # Only zero bytes (alignment a writer may add) can follow the last member.
        if reader.end - stop - 1 > 7 or stop + 1 < reader.end and any(buffer[stop + 1:]):
            return None
        if is_dense > 1:
            return None     # a bool is 0 or 1 on the wire
        height, width, fields, is_bigendian, point_step, row_step, _ = layout
        data = memoryview(buffer)[start:stop]
        return CloudView(header, height, width, fields,
                         is_bigendian, point_step, row_step, data, bool(is_dense))


def _read_layout(reader, formats):
    """Read height through the data's length; return them as a tuple."""
    height, width = reader.unpack(formats.sizes)
    (field_count,) = reader.unpack(formats.uint32)
    if field_count > (reader.end - reader.position) // 13:
        raise IndexError('more fields than bytes')     # each takes at least 13
    fields = []
    for _ in range(field_count):
        name = reader.string(formats.uint32)
        reader.align(4)
        offset, datatype = reader.unpack(formats.field_tail)
        reader.align(4)
        (count,) = reader.unpack(formats.uint32)
        fields.append(Field(name, offset, datatype, count))
    is_bigendian = reader.buffer[reader.position]
    if is_bigendian > 1:
        raise IndexError('not a bool')
    reader.position += 1
    reader.align(4)
    point_step, row_step = reader.unpack(formats.steps)
    (size,) = reader.unpack(formats.uint32)
    return height, width, tuple(fields), bool(is_bigendian), point_step, row_step, size


def read_cloud(serialized: bytes) -> Any:
    """
    Read a serialized PointCloud2 (what a ``raw=True`` subscription receives).

    Parameters
    ----------
    serialized : bytes
        The CDR payload, encapsulation header first.

    Returns
    -------
    CloudView or sensor_msgs.msg.PointCloud2
        A view over `serialized` for little-endian CDR (what every writer on
        a little-endian machine sends); any other payload deserialised by
        rclpy, and then the typed message.

    Raises
    ------
    ValueError
        If rclpy cannot deserialise the payload either (the message says why).

    """
    return CloudReader().read(serialized)


class ImageView:
    """
    A received sensor_msgs/Image read from its serialized bytes.

    Has the attributes of ``sensor_msgs.msg.Image`` (``header.stamp.sec`` and
    ``nanosec``, ``header.frame_id``, ``height``, ``width``, ``encoding``,
    ``is_bigendian``, ``step``, ``data``); treat them as read-only. ``data``
    is a read-only memoryview of the received buffer.
    """

    __slots__ = ('header', 'height', 'width', 'encoding', 'is_bigendian', 'step', 'data')

    def __init__(self, header: Header, height: int, width: int, encoding: str,
                 is_bigendian: bool, step: int, data: memoryview) -> None:
        self.header = header
        self.height = height
        self.width = width
        self.encoding = encoding
        self.is_bigendian = is_bigendian
        self.step = step
        self.data = data


class CompressedImageView:
    """
    A received sensor_msgs/CompressedImage read from its serialized bytes.

    Attributes ``header``, ``format`` and ``data`` (a read-only memoryview of
    the received buffer), as in ``sensor_msgs.msg.CompressedImage``.
    """

    __slots__ = ('header', 'format', 'data')

    def __init__(self, header: Header, format: str, data: memoryview) -> None:  # noqa: A002
        self.header = header
        self.format = format
        self.data = data


def _data_end(reader, formats):
    """Read a sequence<uint8>'s length; return (start, stop) of its bytes, checked."""
    reader.align(4)
    (size,) = reader.unpack(formats.uint32)
    start = reader.position
    stop = start + size
    # Only zero bytes (alignment a writer may add) can follow the last member.
    if stop > reader.end or reader.end - stop > 7 or any(reader.buffer[stop:]):
        raise IndexError('not the end of the message')
    return start, stop


class ImageReader:
    """
    Reads serialized sensor_msgs/Image and CompressedImage (a ``raw=True`` subscription's).

    :meth:`image` returns an :class:`ImageView`, :meth:`compressed` a
    :class:`CompressedImageView`, for a well-formed little-endian CDR
    payload; anything else goes through rclpy's own deserialiser (and then
    the typed message comes back), so the result is never weaker than a
    typed subscription's.
    """

    def image(self, serialized: bytes) -> object:
        """Return the Image of `serialized` (ValueError if nothing can read it)."""
        view = self._parse_image(serialized)
        return view if view is not None else _deserialize(serialized, 'Image')

    def compressed(self, serialized: bytes) -> object:
        """Return the CompressedImage of `serialized` (ValueError if nothing can read it)."""
        view = self._parse_compressed(serialized)
        return view if view is not None else _deserialize(serialized, 'CompressedImage')

    @staticmethod
    def _parse_image(buffer):
        return _read_plain(buffer, _read_image)

    @staticmethod
    def _parse_compressed(buffer):
        return _read_plain(buffer, _read_compressed)


def _read_image(reader, header):
    """Read an Image's members after the header."""
    formats = _Formats
    height, width = reader.unpack(formats.sizes)
    encoding = reader.string(formats.uint32)
    is_bigendian = reader.buffer[reader.position]
    if is_bigendian > 1:
        return None
    reader.position += 1
    reader.align(4)
    (step,) = reader.unpack(formats.uint32)
    start, stop = _data_end(reader, formats)
    return ImageView(header, height, width, encoding, bool(is_bigendian), step,
                     memoryview(reader.buffer)[start:stop])


def _read_compressed(reader, header):
    """Read a CompressedImage's members after the header."""
    format_ = reader.string(_Formats.uint32)
    start, stop = _data_end(reader, _Formats)
    return CompressedImageView(header, format_, memoryview(reader.buffer)[start:stop])


def _deserialize(serialized, type_name):
    from rclpy.serialization import deserialize_message
    from sensor_msgs import msg
    try:
        return deserialize_message(serialized, getattr(msg, type_name))
    except Exception as exc:    # noqa: B902 - rclpy raises RuntimeError or its own types
        raise ValueError(f'the {type_name} bytes cannot be deserialised '
                         f'({len(serialized)} bytes): {exc}') from None


def _string(text):
    encoded = text.encode('utf-8') + b'\0'
    return struct.pack('<I', len(encoded)) + encoded


class _Writer:
    """Little-endian CDR members appended to a bytearray, aligned as on the wire."""

    def __init__(self):
        self.buffer = bytearray(b'\x00\x01\x00\x00')

    def align(self, size):
        offset = (len(self.buffer) - _ENCAPSULATION) % size
        if offset:
            self.buffer += bytes(size - offset)

    def pack(self, layout, *values):
        self.align(4)
        self.buffer += struct.pack(layout, *values)

    def string(self, text):
        self.align(4)
        self.buffer += _string(text)


class CloudRecordWriter:
    """
    One serialized PointCloud2 of float32 fields, reused and written in place.

    The prefix (header, sizes, fields, steps) is serialized once per frame
    name; per message only the stamp and the sizes change. Fill
    :meth:`columns`, then publish :meth:`serialized` with
    ``Publisher.publish``: subscribers receive an ordinary PointCloud2 of
    ``height`` 1, little-endian, ``point_step`` 4 bytes per field.

    Parameters
    ----------
    field_names : sequence of str
        Names of the float32 fields, in column order.

    """

    def __init__(self, field_names: Iterable[str]) -> None:
        names = tuple(field_names)
        if not names or len(set(names)) != len(names) or \
                not all(isinstance(name, str) and name for name in names):
            raise ValueError(f'field_names must be distinct non-empty strings, got {names!r}')
        self._names = names
        self._width = len(names)
        self._step = 4 * self._width
        self._frame_id = None
        self._buffer = bytearray()
        self._prefix = 0
        self._capacity = 0
        self._asked = 0
        self._offsets: Any = None     # (stamp, width, row_step, size) positions

    def _build_prefix(self, frame_id):
        writer = _Writer()
        stamp_at = len(writer.buffer)
        writer.pack('<iI', 0, 0)
        writer.string(frame_id)
        writer.align(4)
        width_at = len(writer.buffer) + 4
        writer.pack('<II', 1, 0)      # height, width
        writer.pack('<I', self._width)
        for k, name in enumerate(self._names):
            writer.string(name)
            writer.pack('<IB', 4 * k, 7)    # offset, FLOAT32
            writer.pack('<I', 1)            # count
        writer.buffer += b'\x00'            # is_bigendian
        writer.align(4)
        row_step_at = len(writer.buffer) + 4
        writer.pack('<II', self._step, 0)  # point_step, row_step
        size_at = len(writer.buffer)
        writer.pack('<I', 0)               # len(data)
        return bytes(writer.buffer), (stamp_at, width_at, row_step_at, size_at)

    def _reserve(self, frame_id, count):
        """Make room for `count` points after the prefix of `frame_id`."""
        need = count * self._step
        grow = need > self._capacity
        shrink = self._capacity > 4 * need and self._capacity > 2 ** 20
        if grow or shrink or frame_id != self._frame_id:
            prefix, self._offsets = self._build_prefix(frame_id)
            # A quarter more than asked: frames vary in size from one to the next.
            capacity = need + need // 4 if grow or shrink else self._capacity
            self._buffer = bytearray(len(prefix) + capacity + 1)
            self._buffer[:len(prefix)] = prefix
            self._prefix, self._capacity, self._frame_id = len(prefix), capacity, frame_id

    def columns(self, frame_id: str, count: int) -> np.ndarray:
        """
        Return the data for `count` points as a writeable (count, K) float32 view.

        Drop the view before the next call of :meth:`columns` (the buffer may
        be replaced then).
        """
        count = int(count)
        self._reserve(frame_id, count)
        self._asked = count
        return np.frombuffer(self._buffer, dtype='<f4', count=count * self._width,
                             offset=self._prefix).reshape(count, self._width)

    def serialized(self, stamp: Any, count: int, dense: bool) -> bytes:
        """
        Return the message as bytes: the first `count` rows of :meth:`columns`.

        Parameters
        ----------
        stamp : builtin_interfaces.msg.Time or Stamp
            The header's stamp (``sec``, ``nanosec``).
        count : int
            Points to publish (at most what :meth:`columns` was asked for).
        dense : bool
            ``is_dense``: whether every value is finite.

        """
        count = int(count)
        if not 0 <= count <= self._asked:
            raise ValueError(f'{count} points do not fit the {self._asked} that columns() '
                             'made room for')
        size = count * self._step
        stamp_at, width_at, row_step_at, size_at = self._offsets
        buffer = self._buffer
        struct.pack_into('<iI', buffer, stamp_at, stamp.sec, stamp.nanosec)
        struct.pack_into('<I', buffer, width_at, count)
        struct.pack_into('<I', buffer, row_step_at, size)
        struct.pack_into('<I', buffer, size_at, size)
        end = self._prefix + size
        buffer[end] = 1 if dense else 0
        with memoryview(buffer) as whole:
            return bytes(whole[:end + 1])
