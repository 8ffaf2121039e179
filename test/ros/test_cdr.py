# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""PointCloud2 read from and written to its serialized bytes, checked against rclpy's own."""

import array

import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from rclpy.serialization import serialize_message
from sensor_msgs.msg import PointCloud2
from sensor_msgs.msg import PointField
from std_msgs.msg import Header
from stereo_normal_ros.ros.cdr import CloudReader
from stereo_normal_ros.ros.cdr import CloudRecordWriter
from stereo_normal_ros.ros.cdr import CloudView
from stereo_normal_ros.ros.cdr import read_cloud
from stereo_normal_ros.ros.cdr import Stamp
from stereo_normal_ros.ros.pointcloud import CloudFormatError
from stereo_normal_ros.ros.pointcloud import KEYPOINT_PAIR_FIELDS
from stereo_normal_ros.ros.pointcloud import make_point_cloud
from stereo_normal_ros.ros.pointcloud import PointCloudWriter
from stereo_normal_ros.ros.pointcloud import read_keypoint_block
from stereo_normal_ros.ros.pointcloud import read_keypoint_pairs

from test_pointcloud import FORMAT_ERRORS

POINT_FIELDS = ('x', 'y', 'z', 'disparity', 'epipolar_error')


def _random_cloud(rng):
    """Return a PointCloud2 with random sizes, names, offsets, padding, flags and bytes."""
    msg = PointCloud2()
    msg.header.stamp.sec = int(rng.integers(-2 ** 31, 2 ** 31))
    msg.header.stamp.nanosec = int(rng.integers(0, 10 ** 9))
    msg.header.frame_id = ''.join(rng.choice(list('abcxyz_/é中'), int(rng.integers(0, 12))))
    msg.height = int(rng.integers(0, 4))
    msg.width = int(rng.integers(0, 40))
    fields = []
    for k in range(int(rng.integers(0, 7))):
        name = ''.join(rng.choice(list('uvxyz_lr'), int(rng.integers(1, 9)))) + str(k)
        fields.append(PointField(name=name, offset=int(rng.integers(0, 64)),
                                 datatype=int(rng.integers(0, 256)),
                                 count=int(rng.integers(0, 5))))
    msg.fields = fields
    msg.is_bigendian = bool(rng.integers(0, 2))
    msg.point_step = int(rng.integers(0, 80))
    msg.row_step = int(rng.integers(0, 4000))
    msg.data = array.array('B', rng.integers(0, 256, int(rng.integers(0, 3000)), dtype=np.uint8))
    msg.is_dense = bool(rng.integers(0, 2))
    return msg


def _assert_same_cloud(view, msg):
    assert isinstance(view, CloudView)
    assert (view.header.stamp.sec, view.header.stamp.nanosec) == \
        (msg.header.stamp.sec, msg.header.stamp.nanosec)
    assert view.header.frame_id == msg.header.frame_id
    assert (view.height, view.width, view.point_step, view.row_step) == \
        (msg.height, msg.width, msg.point_step, msg.row_step)
    assert [(f.name, f.offset, f.datatype, f.count) for f in view.fields] == \
        [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    assert view.is_bigendian is msg.is_bigendian
    assert view.is_dense is msg.is_dense
    assert bytes(view.data) == bytes(msg.data)


def test_random_clouds_read_as_rclpy_deserialises_them():
    rng = np.random.default_rng(20261214)
    reader = CloudReader()
    for _ in range(500):
        msg = _random_cloud(rng)
        wire = serialize_message(msg)
        _assert_same_cloud(reader.read(wire), deserialize_message(wire, PointCloud2))


def test_the_layout_of_the_last_cloud_is_reused_only_when_every_byte_of_it_matches():
    rng = np.random.default_rng(5)
    reader = CloudReader()
    base = make_point_cloud(Header(frame_id='cam'), rng.normal(size=(50, 4)),
                            KEYPOINT_PAIR_FIELDS)
    variants = [base]
    for change in ({'width': 49}, {'point_step': 20}, {'row_step': 900}, {'height': 2}):
        msg = make_point_cloud(Header(frame_id='cam'), rng.normal(size=(50, 4)),
                               KEYPOINT_PAIR_FIELDS)
        for key, value in change.items():
            setattr(msg, key, value)
        variants.append(msg)
    renamed = make_point_cloud(Header(frame_id='a much longer frame name'),
                               rng.normal(size=(50, 4)),
                               ('u_left', 'v_left', 'u_rigXt', 'v_right'))
    retyped = make_point_cloud(Header(frame_id='cam'), rng.normal(size=(50, 4)),
                               KEYPOINT_PAIR_FIELDS)
    retyped.fields = [PointField(name=f.name, offset=f.offset, datatype=f.datatype, count=2)
                      if k == 3 else f for k, f in enumerate(retyped.fields)]
    variants += [renamed, retyped, base]
    for _ in range(3):
        for msg in variants + variants[::-1]:
            _assert_same_cloud(reader.read(serialize_message(msg)), msg)


def test_a_truncated_or_altered_payload_is_never_read_as_a_cloud_view():
    msg = make_point_cloud(Header(frame_id='cam'), np.ones((3, 4)), KEYPOINT_PAIR_FIELDS)
    wire = serialize_message(msg)
    reader = CloudReader()
    reader.read(wire)      # its layout is now cached
    for cut in range(len(wire)):
        try:
            result = reader.read(wire[:cut])
        except ValueError as exc:
            assert 'cannot be deserialised' in str(exc)
        else:
            assert not isinstance(result, CloudView), cut
    # A bool other than 0 or 1, or non-zero bytes after the last member.
    for altered in (wire[:-1] + b'\x02', wire + b'\x00\x07'):
        try:
            result = reader.read(altered)
        except ValueError:
            continue
        assert not isinstance(result, CloudView)
    # Zero bytes of alignment after the last member are accepted.
    _assert_same_cloud(reader.read(wire + b'\x00\x00\x00'), msg)


def test_another_encapsulation_goes_to_rclpy_and_garbage_is_one_value_error():
    msg = make_point_cloud(Header(frame_id='cam'), np.ones((3, 4)), KEYPOINT_PAIR_FIELDS)
    wire = serialize_message(msg)
    big_endian = b'\x00\x00' + wire[2:]     # the same bytes, declared big-endian
    try:
        result = read_cloud(big_endian)
    except ValueError as exc:
        assert 'cannot be deserialised' in str(exc)
    else:
        assert isinstance(result, PointCloud2)
    with pytest.raises(ValueError, match=r'cannot be deserialised \(5 bytes\)'):
        read_cloud(b'\x00\x01\xff\xff\xff')


def test_keypoint_pairs_read_from_bytes_equal_those_read_from_the_message():
    rng = np.random.default_rng(8)
    reader = CloudReader()
    for dtype in (np.float32, np.float64):
        for n in (0, 1, 300):
            msg = make_point_cloud(Header(frame_id='cam'), rng.normal(size=(n, 4)),
                                   KEYPOINT_PAIR_FIELDS, dtype=dtype)
            view = reader.read(serialize_message(msg))
            for _ in range(2):      # once checked, once from the cached layout
                block = read_keypoint_block(view)
                assert block.dtype == dtype and not block.flags.writeable
                np.testing.assert_array_equal(block, np.hstack(read_keypoint_pairs(msg)))


@pytest.mark.parametrize('reason, corrupt, message', FORMAT_ERRORS)
def test_each_format_error_is_found_in_the_bytes_too(reason, corrupt, message):
    reader = CloudReader()
    good = make_point_cloud(Header(frame_id='cam'), np.ones((6, 4)), KEYPOINT_PAIR_FIELDS)
    read_keypoint_block(reader.read(serialize_message(good)))
    # Twice: a layout that failed is not remembered as checked.
    for _ in range(2):
        bad = corrupt(make_point_cloud(Header(frame_id='cam'), np.ones((6, 4)),
                                       KEYPOINT_PAIR_FIELDS))
        with pytest.raises(CloudFormatError, match=message) as error:
            read_keypoint_block(reader.read(serialize_message(bad)))
        assert error.value.reason == reason
    np.testing.assert_array_equal(read_keypoint_block(reader.read(serialize_message(good))),
                                  np.ones((6, 4)))


def _expected(names, rows, stamp, frame_id, dense):
    """Return the same cloud built as a typed message by PointCloudWriter."""
    writer = PointCloudWriter(names)
    writer.columns(len(rows))[:] = rows
    header = Header(frame_id=frame_id)
    header.stamp.sec, header.stamp.nanosec = stamp
    return writer.message(header.stamp, frame_id, len(rows), dense)


@pytest.mark.parametrize('names', [POINT_FIELDS, POINT_FIELDS + ('cov_xx', 'cov_zz'), ('v',)])
def test_the_record_writer_serializes_what_rclpy_would(names):
    rng = np.random.default_rng(3)
    writer = CloudRecordWriter(names)
    # Growing, shrinking past a quarter, a new frame name, kept < asked.
    cases = [(7, 7, 'base_link'), (1000, 1000, 'base_link'), (3, 3, 'base_link'),
             (0, 0, 'base_link'), (60000, 59000, 'map'), (10, 4, 'ünïcode frame')]
    for asked, kept, frame_id in cases:
        columns = writer.columns(frame_id, asked)
        assert columns.shape == (asked, len(names)) and columns.dtype == np.float32
        rows = rng.normal(size=(asked, len(names))).astype(np.float32)
        rows[::5, 0] = np.nan
        columns[:] = rows
        stamp = (int(rng.integers(-2 ** 31, 2 ** 31)), int(rng.integers(0, 10 ** 9)))
        for dense in (True, False):
            wire = writer.serialized(Stamp(*stamp), kept, dense)
            expected = _expected(names, rows[:kept], stamp, frame_id, dense)
            assert deserialize_message(wire, PointCloud2) == expected
            assert len(wire) == len(serialize_message(expected))


def test_the_record_writer_refuses_more_points_than_it_made_room_for():
    writer = CloudRecordWriter(POINT_FIELDS)
    writer.columns('base_link', 10)
    with pytest.raises(ValueError, match='11 points do not fit'):
        writer.serialized(Header().stamp, 11, True)
    with pytest.raises(ValueError, match='distinct non-empty strings'):
        CloudRecordWriter(('x', 'x'))


def _random_image(rng):
    from sensor_msgs.msg import Image
    msg = Image()
    msg.header.stamp.sec = int(rng.integers(-2 ** 31, 2 ** 31))
    msg.header.stamp.nanosec = int(rng.integers(0, 10 ** 9))
    msg.header.frame_id = ''.join(rng.choice(list('abcxyz_/é'), int(rng.integers(0, 12))))
    msg.height, msg.width = int(rng.integers(0, 50)), int(rng.integers(0, 50))
    msg.encoding = str(rng.choice(['mono8', 'rgb8', 'mono16', '']))
    msg.is_bigendian = bool(rng.integers(0, 2))
    msg.step = int(rng.integers(0, 200))
    msg.data = array.array('B', rng.integers(0, 256, int(rng.integers(0, 3000)), dtype=np.uint8))
    return msg


def test_images_read_from_their_bytes_equal_rclpys_in_place():
    from stereo_normal_ros.ros.cdr import ImageReader, ImageView
    rng = np.random.default_rng(11)
    reader = ImageReader()
    for _ in range(200):
        msg = _random_image(rng)
        serialized = serialize_message(msg)
        view = reader.image(serialized)
        assert isinstance(view, ImageView)
        assert (view.header.stamp.sec, view.header.stamp.nanosec, view.header.frame_id) == \
            (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id)
        assert (view.height, view.width, view.encoding, view.is_bigendian, view.step) == \
            (msg.height, msg.width, msg.encoding, msg.is_bigendian, msg.step)
        assert bytes(view.data) == msg.data.tobytes() and view.data.readonly
        # A view of the received buffer, not a copy.
        assert view.data.obj is serialized


def test_compressed_images_read_from_their_bytes_and_anything_else_falls_back():
    from sensor_msgs.msg import CompressedImage, Image
    from stereo_normal_ros.ros.cdr import CompressedImageView, ImageReader
    reader = ImageReader()
    msg = CompressedImage(format='bgr8; jpeg compressed bgr8', data=bytes(range(250)) * 3)
    msg.header.frame_id = 'cam'
    msg.header.stamp.sec = 12
    view = reader.compressed(serialize_message(msg))
    assert isinstance(view, CompressedImageView)
    assert view.format == msg.format and bytes(view.data) == bytes(msg.data)
    assert view.header.stamp.sec == 12 and view.header.frame_id == 'cam'
    # Trailing bytes it does not accept: rclpy's deserialiser reads the message.
    image = Image(height=1, width=2, encoding='mono8', step=2, data=b'\x01\x02')
    fallback = reader.image(serialize_message(image) + b'trailing bytes')
    assert isinstance(fallback, Image) and fallback.data.tobytes() == b'\x01\x02'
    with pytest.raises(ValueError, match='cannot be deserialised'):
        reader.compressed(b'\x00\x01\x00\x00\xff')
