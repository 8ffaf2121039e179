# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Tests of the PointCloud2 <-> numpy conversions, on real sensor_msgs messages."""

import array
import subprocess
import sys

import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from rclpy.serialization import serialize_message
from sensor_msgs.msg import PointCloud2
from sensor_msgs.msg import PointField
from std_msgs.msg import Header
from stereo_normal_ros.ros.pointcloud import CLOUD_FORMAT_ERROR_REASONS
from stereo_normal_ros.ros.pointcloud import CloudFormatError
from stereo_normal_ros.ros.pointcloud import KEYPOINT_PAIR_FIELDS
from stereo_normal_ros.ros.pointcloud import make_point_cloud
from stereo_normal_ros.ros.pointcloud import read_float_fields
from stereo_normal_ros.ros.pointcloud import read_keypoint_pairs
from stereo_normal_ros.ros.pointcloud import read_reference_observations

F32, F64 = PointField.FLOAT32, PointField.FLOAT64
_NUMPY_FORMATS = {PointField.UINT8: 'u1', PointField.INT16: '<i2', F32: '<f4', F64: '<f8'}


def _header(frame_id='cam', sec=12, nanosec=345):
    header = Header(frame_id=frame_id)
    header.stamp.sec = sec
    header.stamp.nanosec = nanosec
    return header


def _hand_cloud(specs, values, height, width, point_step, row_padding=0):
    """
    Build a PointCloud2 byte by byte through a structured numpy dtype.

    Parameters
    ----------
    specs : list of (name, offset, datatype)
        The declared fields.
    values : dict of name -> array of shape (height, width)
        Values of the fields to write (others stay zero).
    height, width, point_step : int
        Cloud size and bytes per point.
    row_padding : int
        Extra bytes at the end of every row.

    """
    dtype = np.dtype({
        'names': [name for name, _, _ in specs],
        'formats': [_NUMPY_FORMATS[datatype] for _, _, datatype in specs],
        'offsets': [offset for _, offset, _ in specs],
        'itemsize': point_step})
    points = np.zeros((height, width), dtype=dtype)
    for name, column in values.items():
        points[name] = column
    row_step = width * point_step + row_padding
    rows = np.full((height, row_step), 0xAB, dtype=np.uint8)   # padding is garbage
    rows[:, :width * point_step] = points.view(np.uint8).reshape(height, width * point_step)
    msg = PointCloud2(header=_header(), height=height, width=width,
                      point_step=point_step, row_step=row_step, is_bigendian=False)
    msg.fields = [PointField(name=name, offset=offset, datatype=datatype, count=1)
                  for name, offset, datatype in specs]
    msg.data = array.array('B', rows.tobytes())
    return msg


def _keypoint_values(rng, height, width):
    return {name: rng.uniform(-50.0, 1300.0, (height, width)) for name in KEYPOINT_PAIR_FIELDS}


def _padded_mixed_cloud(rng, height=3, width=7):
    """Keypoint cloud with odd offsets, mixed dtypes, extra fields and padding."""
    specs = [('x', 0, F64), ('u_left', 9, F32), ('intensity', 13, PointField.UINT8),
             ('v_right', 14, F64), ('v_left', 22, F64), ('u_right', 31, F32),
             ('ring', 35, PointField.INT16)]
    values = _keypoint_values(rng, height, width)
    values['x'] = rng.normal(size=(height, width))
    msg = _hand_cloud(specs, values, height, width, point_step=44, row_padding=13)
    return msg, values


def _expected_pairs(values, dtypes):
    """Return the expected (uv_left, uv_right) after storing `values` with `dtypes`."""
    cast = {name: values[name].astype(dtypes[name]).astype(np.float64).reshape(-1)
            for name in KEYPOINT_PAIR_FIELDS}
    return (np.column_stack([cast['u_left'], cast['v_left']]),
            np.column_stack([cast['u_right'], cast['v_right']]))


# --------------------------------------------------------------------------
# make_point_cloud -> read_keypoint_pairs
# --------------------------------------------------------------------------

@pytest.mark.parametrize('dtype, datatype', [(np.float32, F32), (np.float64, F64)])
def test_round_trip_is_bit_exact_and_zero_copy(dtype, datatype):
    rng = np.random.default_rng(1)
    pairs = rng.uniform(-10.0, 1290.0, (500, 4)).astype(dtype)
    msg = make_point_cloud(_header(), pairs, KEYPOINT_PAIR_FIELDS, dtype=dtype)

    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
        (name, k * pairs.itemsize, datatype, 1) for k, name in enumerate(KEYPOINT_PAIR_FIELDS)]
    assert (msg.height, msg.width) == (1, 500)
    assert msg.point_step == 4 * pairs.itemsize
    assert msg.row_step == 500 * msg.point_step
    assert len(msg.data) == msg.row_step
    assert not msg.is_bigendian and msg.is_dense

    uv_left, uv_right = read_keypoint_pairs(msg)
    assert uv_left.dtype == dtype and uv_right.dtype == dtype
    assert uv_left.shape == (500, 2) and uv_right.shape == (500, 2)
    assert uv_left.tobytes() == np.ascontiguousarray(pairs[:, :2]).tobytes()
    assert uv_right.tobytes() == np.ascontiguousarray(pairs[:, 2:]).tobytes()
    buffer = np.frombuffer(msg.data, dtype=np.uint8)
    assert np.shares_memory(uv_left, buffer) and np.shares_memory(uv_right, buffer)
    assert not uv_left.flags.writeable and not uv_right.flags.writeable


def test_make_point_cloud_points_output_fields_and_density():
    rng = np.random.default_rng(2)
    names = ('x', 'y', 'z', 'disparity', 'epipolar_error')
    points = rng.normal(size=(100, 5))
    header = _header('base_link', 7, 8)
    msg = make_point_cloud(header, points, names)

    assert [f.name for f in msg.fields] == list(names)
    assert [f.offset for f in msg.fields] == [0, 4, 8, 12, 16]
    assert {f.datatype for f in msg.fields} == {F32}
    assert (msg.point_step, msg.row_step, msg.width, msg.height) == (20, 2000, 100, 1)
    assert msg.is_dense
    np.testing.assert_array_equal(
        np.frombuffer(msg.data, dtype='<f4').reshape(100, 5), points.astype(np.float32))
    assert (msg.header.frame_id, msg.header.stamp.sec, msg.header.stamp.nanosec) == (
        'base_link', 7, 8)
    msg.header.frame_id = 'changed'
    msg.header.stamp.sec = 99
    assert (header.frame_id, header.stamp.sec) == ('base_link', 7)   # not shared

    for bad in (np.nan, np.inf, -np.inf):
        with_bad = points.copy()
        with_bad[37, 2] = bad
        assert not make_point_cloud(header, with_bad, names).is_dense
    # Beyond float32's range: +-inf in the cloud, not a crash, and not dense.
    huge = make_point_cloud(header, np.array([[1e300, -1e300]]), ('a', 'b'))
    np.testing.assert_array_equal(np.frombuffer(huge.data, '<f4'), [np.inf, -np.inf])
    assert not huge.is_dense


@pytest.mark.parametrize('layout', [
    'fortran', 'reversed_columns', 'float32_every_other_row', 'int', 'list'])
def test_make_point_cloud_casts_and_destrides_any_input(layout):
    rng = np.random.default_rng(3)
    base = rng.integers(-1000, 1000, (64, 3)).astype(np.float64) / 8.0
    source = {
        'fortran': np.asfortranarray(base),
        'reversed_columns': np.ascontiguousarray(base[:, ::-1])[:, ::-1],
        'float32_every_other_row': np.repeat(base.astype(np.float32), 2, axis=0)[::2],
        'int': (base * 8).astype(np.int32),
        'list': base.tolist(),
    }[layout]
    assert isinstance(source, list) or not (
        source.flags.c_contiguous and source.dtype == np.float32)
    expected = np.asarray(source, dtype=np.float32)
    msg = make_point_cloud(_header(), source, ('a', 'b', 'c'))
    np.testing.assert_array_equal(np.frombuffer(msg.data, '<f4').reshape(64, 3), expected)


def test_make_point_cloud_takes_a_packed_structured_array():
    rng = np.random.default_rng(4)
    names = ('x', 'y', 'z')
    points = np.zeros(50, dtype=[(name, '<f4') for name in names])
    for name in names:
        points[name] = rng.normal(size=50)
    msg = make_point_cloud(_header(), points, names)
    assert bytes(msg.data) == points.tobytes()
    with pytest.raises(ValueError, match=r"structured columns have fields \('x', 'y', 'z'\)"):
        make_point_cloud(_header(), points, ('x', 'z', 'y'))


def test_make_point_cloud_rejects_bad_arguments():
    with pytest.raises(ValueError, match=r'shape \(N, 4\).*got \(10, 3\)'):
        make_point_cloud(_header(), np.zeros((10, 3)), KEYPOINT_PAIR_FIELDS)
    with pytest.raises(ValueError, match=r'shape \(N, 2\).*got \(10,\)'):
        make_point_cloud(_header(), np.zeros(10), ('a', 'b'))
    with pytest.raises(ValueError, match='dtype must be float32 or float64, got int32'):
        make_point_cloud(_header(), np.zeros((1, 2)), ('a', 'b'), dtype=np.int32)
    with pytest.raises(ValueError, match='field_names must be distinct'):
        make_point_cloud(_header(), np.zeros((1, 2)), ('a', 'a'))
    with pytest.raises(ValueError, match='real numbers'):
        make_point_cloud(_header(), np.zeros((1, 2), dtype=complex), ('a', 'b'))


def test_empty_cloud_round_trips_to_zero_rows():
    msg = make_point_cloud(_header(), np.empty((0, 4)), KEYPOINT_PAIR_FIELDS)
    assert (msg.width, msg.height, len(msg.data), msg.row_step) == (0, 1, 0, 0)
    assert msg.point_step == 16 and msg.is_dense
    uv_left, uv_right = read_keypoint_pairs(msg)
    assert uv_left.shape == (0, 2) and uv_right.shape == (0, 2)
    assert uv_left.dtype == np.float32


def test_empty_cloud_without_the_fields_is_still_missing_field():
    with pytest.raises(CloudFormatError, match=r"no field 'u_left'.*fields present: none") as e:
        read_keypoint_pairs(PointCloud2())
    assert e.value.reason == 'missing_field'


# --------------------------------------------------------------------------
# Hand-built clouds: offsets, padding, organised, extra fields
# --------------------------------------------------------------------------

def test_reads_organised_padded_cloud_with_odd_offsets_and_extra_fields():
    rng = np.random.default_rng(5)
    msg, values = _padded_mixed_cloud(rng)
    uv_left, uv_right = read_keypoint_pairs(msg)
    assert uv_left.dtype == np.float64 and uv_left.shape == (21, 2)
    expected_left, expected_right = _expected_pairs(
        values, {'u_left': '<f4', 'v_left': '<f8', 'u_right': '<f4', 'v_right': '<f8'})
    np.testing.assert_array_equal(uv_left, expected_left)
    np.testing.assert_array_equal(uv_right, expected_right)
    assert not uv_left.flags.writeable


def test_reads_padded_all_float32_cloud_as_float32():
    rng = np.random.default_rng(6)
    height, width = 4, 5
    specs = [('v_right', 3, F32), ('u_left', 7, F32), ('u_right', 11, F32),
             ('v_left', 19, F32)]
    values = _keypoint_values(rng, height, width)
    msg = _hand_cloud(specs, values, height, width, point_step=27, row_padding=5)
    uv_left, uv_right = read_keypoint_pairs(msg)
    assert uv_left.dtype == np.float32 and uv_right.dtype == np.float32
    expected_left, expected_right = _expected_pairs(values, dict.fromkeys(values, '<f4'))
    np.testing.assert_array_equal(uv_left, expected_left)
    np.testing.assert_array_equal(uv_right, expected_right)


@pytest.mark.parametrize('row_padding', [0, 8])
def test_adjacent_fields_of_an_organised_cloud_are_viewed_unless_rows_are_padded(row_padding):
    rng = np.random.default_rng(7)
    height, width = 3, 4
    specs = [('x', 0, F64)] + [(name, 8 + 8 * k, F64)
                               for k, name in enumerate(KEYPOINT_PAIR_FIELDS)]
    values = _keypoint_values(rng, height, width)
    msg = _hand_cloud(specs, values, height, width, point_step=48, row_padding=row_padding)
    uv_left, uv_right = read_keypoint_pairs(msg)
    viewed = np.shares_memory(uv_left, np.frombuffer(msg.data, np.uint8))
    assert viewed == (row_padding == 0)
    expected_left, expected_right = _expected_pairs(values, dict.fromkeys(values, '<f8'))
    np.testing.assert_array_equal(uv_left, expected_left)
    np.testing.assert_array_equal(uv_right, expected_right)


def test_custom_field_names_are_read_in_the_order_given():
    rng = np.random.default_rng(8)
    pairs = rng.normal(size=(20, 4))
    msg = make_point_cloud(_header(), pairs, ('a', 'b', 'c', 'd'), dtype=np.float64)
    uv_left, uv_right = read_keypoint_pairs(msg, fields=('c', 'd', 'a', 'b'))
    np.testing.assert_array_equal(uv_left, pairs[:, 2:])
    np.testing.assert_array_equal(uv_right, pairs[:, :2])
    with pytest.raises(ValueError, match='must name 4 fields'):
        read_keypoint_pairs(msg, fields=('a', 'b', 'c'))


def test_non_finite_values_are_returned_not_rejected():
    pairs = np.arange(12.0).reshape(3, 4)
    pairs[0, 1] = np.nan
    pairs[2, 2] = np.inf
    msg = make_point_cloud(_header(), pairs, KEYPOINT_PAIR_FIELDS)
    assert not msg.is_dense
    uv_left, uv_right = read_keypoint_pairs(msg)
    np.testing.assert_array_equal(uv_left, pairs[:, :2])
    np.testing.assert_array_equal(uv_right, pairs[:, 2:])


@pytest.mark.parametrize('build', ['hand', 'make_point_cloud'])
def test_serialised_and_deserialised_cloud_reads_the_same(build):
    rng = np.random.default_rng(9)
    if build == 'hand':
        msg, _ = _padded_mixed_cloud(rng)
    else:
        msg = make_point_cloud(_header(), rng.normal(size=(300, 4)), KEYPOINT_PAIR_FIELDS)
    wire = serialize_message(msg)
    received = deserialize_message(wire, PointCloud2)
    assert received is not msg
    for before, after in zip(read_keypoint_pairs(msg), read_keypoint_pairs(received)):
        assert before.dtype == after.dtype
        np.testing.assert_array_equal(before, after)


# --------------------------------------------------------------------------
# Every CloudFormatError reason
# --------------------------------------------------------------------------

def _valid_cloud():
    return make_point_cloud(_header(), np.ones((6, 4)), KEYPOINT_PAIR_FIELDS)


def _set_field(msg, index, **changes):
    fields = list(msg.fields)
    old = fields[index]
    values = {key: getattr(old, key) for key in ('name', 'offset', 'datatype', 'count')}
    values.update(changes)
    fields[index] = PointField(**values)
    msg.fields = fields
    return msg


def _missing(msg):
    msg.fields = [f for f in msg.fields if f.name != 'v_right']
    return msg


def _duplicate(msg):
    msg.fields = list(msg.fields) + [PointField(name='u_left', offset=0, datatype=F32, count=1)]
    return msg


def _big_endian(msg):
    msg.is_bigendian = True
    return msg


def _short_row_step(msg):
    msg.row_step = 90
    return msg


def _short_point_step(msg):
    msg.point_step = 12
    msg.row_step = 6 * 12
    msg.data = msg.data[:72]
    return msg


def _short_data(msg):
    msg.data = msg.data[:-4]
    return msg


def _long_data(msg):
    msg.data = msg.data + array.array('B', bytes(16))
    return msg


def _organised_short_data(msg):
    msg.height, msg.width = 2, 3
    msg.row_step = 3 * 16 + 8      # padded rows, but data was not padded
    return msg


FORMAT_ERRORS = [
    ('missing_field', _missing, r"PointCloud2 has no field 'v_right' \(fields present: "
                                r"'u_left', 'v_left', 'u_right'\)"),
    ('duplicate_field', _duplicate, r"declares field 'u_left' twice \(offsets 0 and 0\)"),
    ('big_endian', _big_endian, r'big-endian \(is_bigendian = true\)'),
    ('bad_datatype', lambda m: _set_field(m, 1, datatype=PointField.UINT16),
     r"field 'v_left' has datatype 4 \(UINT16\); expected 7 \(FLOAT32\) or 8 \(FLOAT64\)"),
    ('bad_datatype', lambda m: _set_field(m, 0, datatype=42),
     r"field 'u_left' has datatype 42 \(unknown\)"),
    ('bad_count', lambda m: _set_field(m, 2, count=2), r"field 'u_right' has count 2; expected 1"),
    ('bad_count', lambda m: _set_field(m, 2, count=0), r"field 'u_right' has count 0; expected 1"),
    ('bad_layout', lambda m: _set_field(m, 3, datatype=F64),
     r"field 'v_right' \(offset 12, 8 bytes\) ends at byte 20, past point_step 16 \(by 4 bytes\)"),
    ('bad_layout', _short_point_step,
     r"field 'v_right' \(offset 12, 4 bytes\) ends at byte 16, past point_step 12"),
    ('bad_layout', lambda m: _set_field(m, 1, offset=2),
     r"fields 'u_left' and 'v_left' overlap: 'u_left' ends at byte 4, 'v_left' starts at "
     r'byte 2'),
    ('bad_layout', _short_row_step,
     r'row_step 90 < width 6 \* point_step 16 = 96 \(short by 6 bytes\)'),
    ('bad_layout', _short_data,
     r'len\(data\) = 92 bytes but height 1 \* row_step 96 = 96 \(too short by 4 bytes\)'),
    ('bad_layout', _long_data, r'len\(data\) = 112 bytes .* \(too long by 16 bytes\)'),
    ('bad_layout', _organised_short_data,
     r'len\(data\) = 96 bytes but height 2 \* row_step 56 = 112 \(too short by 16 bytes\)'),
]


@pytest.mark.parametrize('reason, corrupt, message', FORMAT_ERRORS)
def test_each_format_error_has_its_reason_and_says_what_is_wrong(reason, corrupt, message):
    msg = corrupt(_valid_cloud())
    with pytest.raises(CloudFormatError, match=message) as error:
        read_keypoint_pairs(msg)
    assert error.value.reason == reason
    assert isinstance(error.value, ValueError)


def test_the_reason_list_is_complete_and_every_reason_is_tested():
    assert set(CLOUD_FORMAT_ERROR_REASONS) == {reason for reason, _, _ in FORMAT_ERRORS}
    with pytest.raises(ValueError, match='unknown CloudFormatError reason'):
        CloudFormatError('no_such_reason', 'text')


def test_fields_other_than_the_requested_ones_are_not_validated():
    msg = _valid_cloud()
    msg.fields = list(msg.fields) + [
        PointField(name='rgb', offset=40, datatype=PointField.UINT8, count=3),
        PointField(name='rgb', offset=0, datatype=PointField.UINT8, count=3)]
    uv_left, _ = read_keypoint_pairs(msg)
    np.testing.assert_array_equal(uv_left, np.ones((6, 2)))


def test_any_named_float_fields_read_as_float64_with_the_same_checks():
    rng = np.random.default_rng(12)
    msg, values = _padded_mixed_cloud(rng)
    columns = read_float_fields(msg, ('u_right', 'x', 'v_left'))
    assert columns.dtype == np.float64 and columns.flags.writeable
    expected = np.column_stack([values['u_right'].astype(np.float32).reshape(-1),
                                values['x'].reshape(-1), values['v_left'].reshape(-1)])
    np.testing.assert_array_equal(columns, expected)
    with pytest.raises(CloudFormatError, match="no field 'z'") as error:
        read_float_fields(msg, ('x', 'z'))
    assert error.value.reason == 'missing_field'
    with pytest.raises(CloudFormatError) as error:
        read_float_fields(msg, ('intensity',))
    assert error.value.reason == 'bad_datatype'


# --------------------------------------------------------------------------
# Reference observations
# --------------------------------------------------------------------------

def test_reference_observations_with_missing_cameras_are_nan():
    rng = np.random.default_rng(10)
    height, width = 2, 5
    names = ('u_left', 'v_left', 'u_mid', 'v_mid')
    values = {name: rng.uniform(0.0, 1280.0, (height, width)) for name in names}
    values['u_mid'][1, 3] = np.nan   # a mark the mid camera did not see
    values['v_mid'][1, 3] = np.nan
    specs = [('u_mid', 0, F64), ('label', 8, PointField.UINT8), ('v_mid', 9, F64),
             ('v_left', 17, F32), ('u_left', 21, F32)]
    msg = _hand_cloud(specs, values, height, width, point_step=28, row_padding=3)

    observations = read_reference_observations(msg, ['right', 'left', 'mid'])
    assert observations.shape == (10, 3, 2) and observations.dtype == np.float64
    assert observations.flags.writeable
    assert np.isnan(observations[:, 0]).all()          # 'right' has no fields
    np.testing.assert_array_equal(observations[:, 1, 0],
                                  values['u_left'].astype('<f4').reshape(-1))
    np.testing.assert_array_equal(observations[:, 1, 1],
                                  values['v_left'].astype('<f4').reshape(-1))
    np.testing.assert_array_equal(observations[:, 2, 0], values['u_mid'].reshape(-1))
    np.testing.assert_array_equal(observations[:, 2, 1], values['v_mid'].reshape(-1))
    assert np.isnan(observations[8, 2]).all()


def test_reference_observations_round_trip_through_make_point_cloud():
    rng = np.random.default_rng(11)
    cameras = ('left', 'right', 'aux')
    marks = rng.uniform(0.0, 720.0, (14, 3, 2))
    marks[3, 2] = np.nan
    names = [f'{axis}_{camera}' for camera in cameras for axis in 'uv']
    msg = make_point_cloud(_header(), marks.reshape(14, 6), names, dtype=np.float64)
    received = deserialize_message(serialize_message(msg), PointCloud2)
    np.testing.assert_array_equal(read_reference_observations(received, cameras), marks)


def test_reference_observations_errors():
    msg = make_point_cloud(_header(), np.zeros((3, 3)), ('x', 'u_mid', 'y'))
    with pytest.raises(CloudFormatError, match="camera 'mid' has field 'u_mid' but no 'v_mid'"):
        read_reference_observations(msg, ['left', 'mid'])
    with pytest.raises(CloudFormatError,
                       match=r"none of the fields 'u_left', 'v_left', 'u_right', 'v_right' of "
                             r"cameras 'left', 'right' \(fields present: 'x', 'u_mid', 'y'\)"
                       ) as error:
        read_reference_observations(msg, ['left', 'right'])
    assert error.value.reason == 'missing_field'

    good = make_point_cloud(_header(), np.zeros((3, 2)), ('u_left', 'v_left'))
    good.row_step = 20     # the same layout validation as the keypoint reader
    with pytest.raises(CloudFormatError, match=r'row_step 20 < width 3') as error:
        read_reference_observations(good, ['left'])
    assert error.value.reason == 'bad_layout'
    with pytest.raises(ValueError, match='sequence of names'):
        read_reference_observations(good, 'left')
    with pytest.raises(ValueError, match='non-empty strings'):
        read_reference_observations(good, [])


def test_empty_reference_observation_cloud_has_zero_marks():
    msg = make_point_cloud(_header(), np.empty((0, 2)), ('u_left', 'v_left'))
    assert read_reference_observations(msg, ['left', 'right']).shape == (0, 2, 2)


# --------------------------------------------------------------------------
# Layering
# --------------------------------------------------------------------------

def test_module_imports_without_rclpy():
    code = ('import sys, stereo_normal_ros.ros.pointcloud; '
            'sys.exit(sorted(m for m in sys.modules if m.startswith("rclpy")) != [])')
    assert subprocess.run([sys.executable, '-c', code], check=False).returncode == 0


def test_make_point_cloud_with_no_points():
    header = Header(frame_id='base_link')
    for columns in (np.empty((0, 5), dtype=np.float32), np.empty((0, 5))):
        msg = make_point_cloud(header, columns, ('x', 'y', 'z', 'disparity', 'epipolar_error'))
        assert msg.width == 0 and len(msg.data) == 0 and msg.point_step == 20


def test_point_cloud_writer_reuses_one_message_and_matches_make_point_cloud():
    from builtin_interfaces.msg import Time

    from stereo_normal_ros.ros.pointcloud import PointCloudWriter
    names = ('x', 'y', 'z', 'disparity', 'epipolar_error')
    writer = PointCloudWriter(names)
    rng = np.random.default_rng(0)
    messages = []
    for count in (7, 3, 12, 0, 5):
        values = rng.normal(size=(count, 5)).astype(np.float32)
        columns = writer.columns(count)
        assert columns.shape == (count, 5) and columns.dtype == np.float32
        columns[:] = values
        del columns
        kept = max(count - 2, 0)
        msg = writer.message(Time(sec=count, nanosec=9), 'base_link', kept, kept == count)
        expected = make_point_cloud(Header(frame_id='base_link'), values[:kept], names)
        assert bytes(msg.data) == bytes(expected.data)
        assert (msg.width, msg.row_step, msg.point_step) == \
            (expected.width, expected.row_step, expected.point_step)
        assert [(f.name, f.offset, f.datatype) for f in msg.fields] == \
            [(f.name, f.offset, f.datatype) for f in expected.fields]
        assert msg.header.stamp.sec == count and msg.header.frame_id == 'base_link'
        assert msg.is_dense == (kept == count)
        # What a subscriber gets: the serialised message reads back the same.
        back = deserialize_message(serialize_message(msg), PointCloud2)
        assert bytes(back.data) == bytes(expected.data)
        messages.append(msg)
    assert all(m is messages[0] for m in messages)
