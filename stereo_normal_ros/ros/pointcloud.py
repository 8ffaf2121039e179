# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Conversions between sensor_msgs/PointCloud2 and numpy arrays.

It imports the message packages and numpy, never rclpy's Node machinery, so
it is importable (and testable) without a running node.

Reading a PointCloud2
---------------------
`read_keypoint_pairs` and `read_reference_observations` accept any
little-endian cloud whose named fields are FLOAT32 or FLOAT64 with count 1,
at any offsets, with any extra fields, any padding in `point_step` and in
`row_step`, and any `height` (organised clouds are read row by row, all
rows). A malformed cloud raises `CloudFormatError`, whose `reason` is one of
`CLOUD_FORMAT_ERROR_REASONS`.

Two things are deliberately *not* format errors:

- An empty cloud (``width * height == 0``) whose fields and layout are
  valid is a frame in which the matcher found nothing. It reads as arrays
  with zero rows, so the node can answer it with an empty ``points`` cloud
  carrying the same stamp (one output per input). A cloud without the
  fields is still ``missing_field``, empty or not.
- Non-finite values (NaN, inf) are returned as they are; the node masks
  them per pair (and NaN is the convention for "unseen" in reference
  observations).
"""

import array
from collections.abc import Sequence
import types

from builtin_interfaces.msg import Time
import numpy as np
from numpy.lib import recfunctions
import numpy.typing as npt
from sensor_msgs.msg import PointCloud2
from sensor_msgs.msg import PointField
from std_msgs.msg import Header

from stereo_normal_ros.ros.cdr import CloudView

__all__ = [
    'CLOUD_FORMAT_ERROR_REASONS',
    'PointCloudWriter',
    'CloudFormatError',
    'KEYPOINT_PAIR_FIELDS',
    'make_point_cloud',
    'read_float_fields',
    'read_keypoint_block',
    'read_keypoint_pairs',
    'read_reference_observations',
]

#: Every value `CloudFormatError.reason` can take, with its meaning. The codes
#: are stable (the node counts dropped messages by them).
CLOUD_FORMAT_ERROR_REASONS = types.MappingProxyType({
    'big_endian': 'is_bigendian is true; only little-endian clouds are read',
    'missing_field': 'a field the reader needs is absent',
    'duplicate_field': 'a field the reader needs is declared more than once',
    'bad_datatype': 'a field the reader needs is not FLOAT32 (7) or FLOAT64 (8)',
    'bad_count': 'a field the reader needs has a count other than 1',
    'bad_layout': (
        'a field extends past point_step or overlaps another field the reader '
        'needs, row_step < width * point_step, or len(data) != height * row_step'
    ),
})

#: Default field names of a keypoint-pair cloud, in the order
#: (u_left, v_left, u_right, v_right); pixels.
KEYPOINT_PAIR_FIELDS = ('u_left', 'v_left', 'u_right', 'v_right')

_FLOAT_DTYPES = {
    PointField.FLOAT32: np.dtype('<f4'),
    PointField.FLOAT64: np.dtype('<f8'),
}
_DATATYPE_NAMES = {
    PointField.INT8: 'INT8',
    PointField.UINT8: 'UINT8',
    PointField.INT16: 'INT16',
    PointField.UINT16: 'UINT16',
    PointField.INT32: 'INT32',
    PointField.UINT32: 'UINT32',
    PointField.FLOAT32: 'FLOAT32',
    PointField.FLOAT64: 'FLOAT64',
}


class CloudFormatError(ValueError):
    """
    A PointCloud2 whose layout or fields cannot be read.

    Attributes
    ----------
    reason : str
        A stable snake_case code, one of `CLOUD_FORMAT_ERROR_REASONS`.

    """

    def __init__(self, reason: str, message: str) -> None:
        if reason not in CLOUD_FORMAT_ERROR_REASONS:
            raise ValueError(f'unknown CloudFormatError reason {reason!r}')
        super().__init__(message)
        self.reason = reason


# --------------------------------------------------------------------------
# Reading PointCloud2
# --------------------------------------------------------------------------

def _field_names_text(msg):
    names = [field.name for field in msg.fields]
    return ', '.join(repr(name) for name in names) if names else 'none'


def _find_fields(msg, names):
    """
    Return {name: PointField} for those of `names` the cloud declares.

    Raises `CloudFormatError` for a big-endian cloud or a wanted name that is
    declared twice; absent names are simply not in the result.
    """
    if msg.is_bigendian:
        raise CloudFormatError(
            'big_endian', 'PointCloud2 is big-endian (is_bigendian = true); '
            'only little-endian clouds are supported')
    wanted = set(names)
    found = {}
    for field in msg.fields:
        if field.name not in wanted:
            continue
        if field.name in found:
            raise CloudFormatError(
                'duplicate_field', f'PointCloud2 declares field {field.name!r} twice '
                f'(offsets {found[field.name].offset} and {field.offset})')
        found[field.name] = field
    return found


def _check_layout(msg, fields):
    """
    Validate datatypes, extents and the cloud's sizes; return the dtypes.

    Parameters
    ----------
    msg : sensor_msgs.msg.PointCloud2
        The cloud.
    fields : list of sensor_msgs.msg.PointField
        The fields that will be read.

    Returns
    -------
    list of numpy.dtype
        Little-endian float dtype of each field, in order.

    """
    dtypes = []
    for field in fields:
        if field.datatype not in _FLOAT_DTYPES:
            found = _DATATYPE_NAMES.get(field.datatype, 'unknown')
            raise CloudFormatError(
                'bad_datatype', f'field {field.name!r} has datatype {field.datatype} '
                f'({found}); expected 7 (FLOAT32) or 8 (FLOAT64)')
        if field.count != 1:
            raise CloudFormatError(
                'bad_count', f'field {field.name!r} has count {field.count}; expected 1')
        dtypes.append(_FLOAT_DTYPES[field.datatype])
    point_step = msg.point_step
    spans = []
    for field, dtype in zip(fields, dtypes):
        end = field.offset + dtype.itemsize
        if end > point_step:
            raise CloudFormatError(
                'bad_layout', f'field {field.name!r} (offset {field.offset}, '
                f'{dtype.itemsize} bytes) ends at byte {end}, past point_step '
                f'{point_step} (by {end - point_step} bytes)')
        spans.append((field.offset, end, field.name))
    spans.sort()
    for (_, end_a, name_a), (start_b, end_b, name_b) in zip(spans, spans[1:]):
        if start_b < end_a:
            raise CloudFormatError(
                'bad_layout', f'fields {name_a!r} and {name_b!r} overlap: {name_a!r} ends '
                f'at byte {end_a}, {name_b!r} starts at byte {start_b}')
    row_bytes = msg.width * point_step
    if msg.row_step < row_bytes:
        raise CloudFormatError(
            'bad_layout', f'row_step {msg.row_step} < width {msg.width} * point_step '
            f'{point_step} = {row_bytes} (short by {row_bytes - msg.row_step} bytes)')
    expected = msg.height * msg.row_step
    if len(msg.data) != expected:
        difference = len(msg.data) - expected
        raise CloudFormatError(
            'bad_layout', f'len(data) = {len(msg.data)} bytes but height {msg.height} '
            f'* row_step {msg.row_step} = {expected} '
            f'({"too long" if difference > 0 else "too short"} by {abs(difference)} bytes)')
    return dtypes


def _field_view(msg, field, dtype):
    """Return the (height, width) strided view of one field of `msg.data`."""
    return np.ndarray(
        shape=(msg.height, msg.width), dtype=dtype, buffer=msg.data,
        offset=field.offset, strides=(msg.row_step, msg.point_step))


def _column_plan(msg, fields, dtypes):
    """
    Return how `_read_columns` reads these fields: ``(out_dtype, view)``.

    ``view`` is true when the fields share a dtype, lie next to each other in
    the order asked and rows carry no padding (or height is 1): then the
    columns are a zero-copy view of the data.
    """
    out_dtype = np.dtype(np.float32 if all(d.itemsize == 4 for d in dtypes) else np.float64)
    itemsize = dtypes[0].itemsize
    adjacent = all(
        dtype == dtypes[0] and field.offset == fields[0].offset + k * itemsize
        for k, (field, dtype) in enumerate(zip(fields, dtypes)))
    unpadded = msg.height == 1 or msg.row_step == msg.width * msg.point_step
    return out_dtype, adjacent and unpadded


def _read_columns(msg, fields, dtypes, plan=None):
    """
    Return the named fields as one read-only (N, k) array, N = height * width.

    A zero-copy view of `msg.data` when `_column_plan` says so, otherwise one
    copy. The dtype is float32 when every field is FLOAT32, float64
    otherwise. ``plan``: `_column_plan`'s result, if known.
    """
    count = msg.height * msg.width
    out_dtype, view = plan or _column_plan(msg, fields, dtypes)
    if count == 0:
        columns = np.empty((0, len(fields)), dtype=out_dtype)
        columns.flags.writeable = False
        return columns
    if view:
        itemsize = dtypes[0].itemsize
        columns = np.ndarray(
            shape=(count, len(fields)), dtype=dtypes[0], buffer=msg.data,
            offset=fields[0].offset, strides=(msg.point_step, itemsize))
    else:
        columns = np.empty((count, len(fields)), dtype=out_dtype)
        grid = columns.reshape(msg.height, msg.width, len(fields))   # a view: C-contiguous
        for k, (field, dtype) in enumerate(zip(fields, dtypes)):
            grid[:, :, k] = _field_view(msg, field, dtype)
    columns.flags.writeable = False
    return columns


def _check_names(names, what):
    if isinstance(names, str):
        raise ValueError(f'{what} must be a sequence of names, got the string {names!r}')
    names = tuple(names)
    if not names or not all(isinstance(name, str) and name for name in names):
        raise ValueError(f'{what} must be non-empty strings, got {names!r}')
    if len(set(names)) != len(names):
        raise ValueError(f'{what} must be distinct, got {names!r}')
    return names


def _required_fields(msg, names):
    """Return the PointFields called `names`, in order; CloudFormatError if one is absent."""
    found = _find_fields(msg, names)
    missing = [name for name in names if name not in found]
    if missing:
        raise CloudFormatError(
            'missing_field', f'PointCloud2 has no field '
            f'{", ".join(repr(name) for name in missing)} '
            f'(fields present: {_field_names_text(msg)})')
    return [found[name] for name in names]


def read_float_fields(msg: PointCloud2 | CloudView, names: Sequence[str]) -> np.ndarray:
    """
    Read named FLOAT32/FLOAT64 fields of a PointCloud2 as one (N, k) float64 array.

    The checks of `read_keypoint_pairs` (little-endian, each field present
    once with count 1, the layout consistent with the data), for any names;
    a new, writeable array, N = height * width, row-major.

    Raises
    ------
    CloudFormatError
        If the cloud cannot be read; ``reason`` says why.
    ValueError
        If `names` are not distinct non-empty strings.

    """
    names = _check_names(names, 'names')
    ordered = _required_fields(msg, names)
    return _read_columns(msg, ordered, _check_layout(msg, ordered)).astype(np.float64)


# The last layout read_keypoint_block checked: ((layout, names), plan). A
# stream repeats its layout from message to message; `CloudView.layout` holds
# everything the checks read, so an equal key means the same verdict.
_LAST_PAIR_PLAN = None


def read_keypoint_block(msg: PointCloud2 | CloudView,
                        fields: Sequence[str] = KEYPOINT_PAIR_FIELDS) -> np.ndarray:
    """
    Read matched keypoint pairs as one (N, 4) array ``[u_left, v_left, u_right, v_right]``.

    What `read_keypoint_pairs` returns, as one block (its two halves): a
    read-only zero-copy view of the data under the same conditions, else a
    copy. The layout checks of a `CloudView` (ros/cdr.py) are done once for a
    stream that repeats its layout.

    Raises
    ------
    CloudFormatError, ValueError
        As `read_keypoint_pairs`.

    """
    global _LAST_PAIR_PLAN
    layout = getattr(msg, 'layout', None)
    key = (layout, fields) if layout is not None and type(fields) is tuple else None
    last = _LAST_PAIR_PLAN
    if key is not None and last is not None and last[0] == key:
        ordered, dtypes, plan = last[1]
    else:
        names = _check_names(fields, 'fields')
        if len(names) != 4:
            raise ValueError(f'fields must name 4 fields (u_left, v_left, u_right, v_right), '
                             f'got {len(names)}: {names!r}')
        ordered = _required_fields(msg, names)
        dtypes = _check_layout(msg, ordered)
        plan = _column_plan(msg, ordered, dtypes)
        if key is not None:
            _LAST_PAIR_PLAN = (key, (ordered, dtypes, plan))
    return _read_columns(msg, ordered, dtypes, plan)


def read_keypoint_pairs(
        msg: PointCloud2 | CloudView,
        fields: Sequence[str] = KEYPOINT_PAIR_FIELDS) -> tuple[np.ndarray, np.ndarray]:
    """
    Read matched keypoint pairs from a PointCloud2 (one point per pair).

    Parameters
    ----------
    msg : sensor_msgs.msg.PointCloud2 or CloudView
        Little-endian cloud of any height; fields FLOAT32 or FLOAT64 with
        count 1, any offsets, extra fields ignored, padding allowed. A
        `CloudView` (ros/cdr.py) is a cloud read from its serialized bytes.
    fields : sequence of 4 str
        Names of (u_left, v_left, u_right, v_right), pixels.

    Returns
    -------
    uv_left : numpy.ndarray, shape (N, 2)
        Left-camera image coordinates (u, v) in pixels, N = height * width,
        row-major over an organised cloud.
    uv_right : numpy.ndarray, shape (N, 2)
        Right-camera image coordinates (u, v) in pixels.

    Both arrays are read-only and share one dtype: float32 when all four
    fields are FLOAT32, float64 otherwise. When the four fields are adjacent
    in this order with one dtype and rows are unpadded, they are zero-copy
    views of ``msg.data`` (which they keep alive). An empty cloud gives
    (0, 2) arrays. Non-finite values are returned unchanged.

    Raises
    ------
    CloudFormatError
        If the cloud cannot be read; ``reason`` says why.
    ValueError
        If `fields` is not 4 distinct names.

    """
    columns = read_keypoint_block(msg, fields)
    return columns[:, 0:2], columns[:, 2:4]


def read_reference_observations(msg: PointCloud2 | CloudView,
                                camera_names: Sequence[str]) -> np.ndarray:
    """
    Read reference-mark observations from a PointCloud2 (one point per mark).

    A camera whose fields ``u_<camera>`` and ``v_<camera>`` are both absent
    saw none of the marks: its column is NaN. Only when no camera of the rig
    has fields at all is the cloud an error.

    Parameters
    ----------
    msg : sensor_msgs.msg.PointCloud2 or CloudView
        Little-endian cloud of any height with fields ``u_<camera>``,
        ``v_<camera>`` (FLOAT32 or FLOAT64, count 1) in pixels, NaN where
        the camera did not see the mark; extra fields ignored.
    camera_names : sequence of str
        The rig's cameras, in the order of the result's second axis.

    Returns
    -------
    numpy.ndarray, shape (M, n, 2), float64
        Image coordinates (u, v) in pixels of mark m in camera c at
        ``[m, c]``; M = height * width, n = len(camera_names). A new,
        writeable array; non-finite values are returned unchanged.

    Raises
    ------
    CloudFormatError
        ``missing_field`` if no camera's fields are present, or a camera has
        one of its two fields but not the other; any other reason as for
        `read_keypoint_pairs`.
    ValueError
        If `camera_names` is empty or not distinct strings.

    """
    cameras = _check_names(camera_names, 'camera_names')
    wanted = [(f'u_{camera}', f'v_{camera}') for camera in cameras]
    found = _find_fields(msg, [name for pair in wanted for name in pair])
    if not found:
        expected = ', '.join(repr(name) for pair in wanted for name in pair)
        raise CloudFormatError(
            'missing_field', f'PointCloud2 has none of the fields {expected} of cameras '
            f'{", ".join(repr(c) for c in cameras)} (fields present: {_field_names_text(msg)})')
    for camera, (u_name, v_name) in zip(cameras, wanted):
        if (u_name in found) != (v_name in found):
            has, lacks = (u_name, v_name) if u_name in found else (v_name, u_name)
            raise CloudFormatError(
                'missing_field', f'camera {camera!r} has field {has!r} but no {lacks!r} '
                f'(fields present: {_field_names_text(msg)})')
    present = [name for pair in wanted for name in pair if name in found]
    fields = [found[name] for name in present]
    dtypes = dict(zip(present, _check_layout(msg, fields)))
    observations = np.full((msg.height * msg.width, len(cameras), 2), np.nan)
    if observations.shape[0] == 0:
        return observations
    grid = observations.reshape(msg.height, msg.width, len(cameras), 2)   # a view
    for c, pair in enumerate(wanted):
        for axis, name in enumerate(pair):
            if name in found:
                grid[:, :, c, axis] = _field_view(msg, found[name], dtypes[name])
    return observations


# --------------------------------------------------------------------------
# Building PointCloud2
# --------------------------------------------------------------------------

def _as_columns(columns, names):
    """Return `columns` as an (N, K) numeric array, viewing structured input."""
    if isinstance(columns, np.ndarray) and columns.dtype.names is not None:
        if tuple(columns.dtype.names) != names:
            raise ValueError(f'structured columns have fields {columns.dtype.names!r}, '
                             f'but field_names are {names!r}')
        if columns.ndim != 1:
            raise ValueError(f'structured columns must have shape (N,), got {columns.shape}')
        # A view when the fields share one dtype and are packed, else a copy.
        return recfunctions.structured_to_unstructured(columns, copy=False)
    array_2d = np.asarray(columns)
    if array_2d.ndim != 2 or array_2d.shape[1] != len(names):
        raise ValueError(f'columns must have shape (N, {len(names)}) for fields {names!r}, '
                         f'got {array_2d.shape}')
    if not (np.issubdtype(array_2d.dtype, np.floating)
            or np.issubdtype(array_2d.dtype, np.integer)
            or array_2d.dtype == np.bool_):
        raise ValueError(f'columns must be real numbers, got dtype {array_2d.dtype}')
    return array_2d


def make_point_cloud(header: Header, columns: npt.ArrayLike, field_names: Sequence[str],
                     dtype: npt.DTypeLike = np.float32) -> PointCloud2:
    """
    Build an unorganised (height 1), little-endian PointCloud2 from columns.

    Parameters
    ----------
    header : std_msgs.msg.Header
        Stamp and frame of the cloud; copied, so the caller's header (often
        an input message's) is never shared with the output.
    columns : array_like, shape (N, K), or numpy structured array, shape (N,)
        One row per point, one column per field. A structured array must
        have exactly the fields `field_names`, in order. Values are cast to
        `dtype`; values beyond float32's range become +-inf.
    field_names : sequence of K str
        Names of the fields, in column order (offsets follow that order).
    dtype : numpy.float32 or numpy.float64
        Datatype of every field (FLOAT32 or FLOAT64).

    Returns
    -------
    sensor_msgs.msg.PointCloud2
        ``height = 1``, ``width = N``, ``point_step = K * itemsize``,
        ``row_step = N * point_step``, ``is_bigendian = false`` and
        ``is_dense`` false exactly when some value is non-finite.

    Raises
    ------
    ValueError
        If the shape does not match `field_names`, the names are not
        distinct strings, or `dtype` is not float32 or float64.

    Notes
    -----
    ``data`` is filled from the numpy buffer with one copy: the bytes of a
    C-contiguous little-endian array of `dtype` (or such a packed structured
    array) are copied as they are; anything else is cast and de-strided in
    that same single pass into the message's buffer.

    """
    names = _check_names(field_names, 'field_names')
    out_dtype = np.dtype(dtype)
    if out_dtype not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise ValueError(f'dtype must be float32 or float64, got {out_dtype}')
    out_dtype = out_dtype.newbyteorder('<')
    values = _as_columns(columns, names)
    count, width = values.shape[0], len(names)
    datatype = PointField.FLOAT32 if out_dtype.itemsize == 4 else PointField.FLOAT64

    if values.dtype == out_dtype and values.flags.c_contiguous:
        data = array.array('B')
        data.frombytes(memoryview(values.reshape(-1)).cast('B'))
        view = values
    else:
        data = array.array('B', b'\0') * (count * width * out_dtype.itemsize)
        view = np.frombuffer(data, dtype=out_dtype).reshape(count, width)
        with np.errstate(over='ignore'):
            np.copyto(view, values, casting='same_kind')

    # check_fields=True makes the generated data setter keep our array.array
    # as it is; with the default (ROS_PYTHON_CHECK_FIELDS unset) it would copy
    # the whole buffer once more.
    msg = PointCloud2(check_fields=True)
    msg.header = Header(frame_id=header.frame_id)
    msg.header.stamp.sec = header.stamp.sec
    msg.header.stamp.nanosec = header.stamp.nanosec
    msg.height = 1
    msg.width = count
    msg.fields = [
        PointField(name=name, offset=k * out_dtype.itemsize, datatype=datatype, count=1)
        for k, name in enumerate(names)]
    msg.is_bigendian = False
    msg.point_step = width * out_dtype.itemsize
    msg.row_step = count * msg.point_step
    msg.data = data
    msg.is_dense = bool(np.isfinite(view).all())
    return msg


class PointCloudWriter:
    """
    One PointCloud2 of float32 fields, reused from frame to frame and written in place.

    A node that publishes a cloud per input fills :meth:`columns` (a view of
    the message's own buffer, so there is no copy between the computation
    and the message) and publishes :meth:`message`. The buffer grows and
    shrinks with the frames; the message's fields are built once. Publishing
    serialises the message, so it may be reused right after ``publish``.

    Parameters
    ----------
    field_names : sequence of str
        Names of the float32 fields, in column order.

    """

    def __init__(self, field_names: Sequence[str]) -> None:
        self._names = _check_names(field_names, 'field_names')
        self._width = len(self._names)
        self._step = 4 * self._width
        self._data = array.array('B')
        msg = PointCloud2(check_fields=True)
        msg.height = 1
        msg.fields = [PointField(name=name, offset=4 * k, datatype=PointField.FLOAT32, count=1)
                      for k, name in enumerate(self._names)]
        msg.is_bigendian = False
        msg.point_step = self._step
        self._msg = msg

    def _resize(self, count):
        size = count * self._step
        current = len(self._data)
        if size < current:
            del self._data[size:]
        elif size > current:
            self._data.frombytes(bytes(size - current))

    def columns(self, count: int) -> np.ndarray:
        """
        Return the message's buffer for ``count`` points as an (count, K) float32 view.

        Drop the view before the next call of either method (the buffer may
        move when it is resized).
        """
        self._resize(int(count))
        if not count:
            return np.empty((0, self._width), dtype=np.float32)
        return np.frombuffer(self._data, dtype='<f4').reshape(int(count), self._width)

    def message(self, stamp: Time, frame_id: str, count: int, dense: bool) -> PointCloud2:
        """
        Return the message: the first ``count`` rows of the buffer, with this header.

        Parameters
        ----------
        stamp : builtin_interfaces.msg.Time
            Copied into the header.
        frame_id : str
            The header's frame.
        count : int
            Points to publish (at most what :meth:`columns` was asked for).
        dense : bool
            ``is_dense``: whether every value is finite.

        """
        self._resize(int(count))
        msg = self._msg
        msg.header.stamp.sec = stamp.sec
        msg.header.stamp.nanosec = stamp.nanosec
        msg.header.frame_id = frame_id
        msg.width = int(count)
        msg.row_step = int(count) * self._step
        msg.data = self._data
        msg.is_dense = bool(dense)
        return msg
