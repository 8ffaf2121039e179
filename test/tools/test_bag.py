# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Tests of the rosbag2 helpers: write, read, replay and record over real rclpy."""

import threading
import time

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rosbags.typesys import get_typestore
from rosbags.typesys import Stores
from sensor_msgs.msg import CameraInfo
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header
from stereo_normal_ros.ros.pointcloud import make_point_cloud
from stereo_normal_ros.tools.bag import bag_topics
from stereo_normal_ros.tools.bag import BagRecord
from stereo_normal_ros.tools.bag import deserialize_record
from stereo_normal_ros.tools.bag import message_class
from stereo_normal_ros.tools.bag import message_type_name
from stereo_normal_ros.tools.bag import read_bag
from stereo_normal_ros.tools.bag import serialize_record
from stereo_normal_ros.tools.bag import write_bag
from stereo_normal_ros.tools.bag_live import BagPlayer
from stereo_normal_ros.tools.bag_live import BagRecorder
from waiting import HANG_GUARD_S
import yaml

T0_NS = 1_700_000_000_000_000_000


def _cloud(index, count=64):
    header = Header(frame_id='base_link')
    header.stamp.sec = 100 + index
    header.stamp.nanosec = 1000 * index
    values = np.random.default_rng(index).normal(size=(count, 3))
    return make_point_cloud(header, values, ('x', 'y', 'z'))


def _camera_info(index):
    msg = CameraInfo()
    msg.header.frame_id = 'left_optical_frame'
    msg.header.stamp.sec = index
    msg.width, msg.height = 1280, 720
    msg.distortion_model = 'plumb_bob'
    msg.d = [0.0] * 5
    msg.k = [700.0, 0.0, 640.0, 0.0, 700.0, 360.0, 0.0, 0.0, 1.0]
    msg.p = [700.0, 0.0, 640.0, -84.0, 0.0, 700.0, 360.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg


def _records():
    records = []
    for index in range(6):
        records.append(serialize_record('/keypoint_pairs', _cloud(index), T0_NS + index * 10))
        records.append(serialize_record('/left/camera_info', _camera_info(index),
                                        T0_NS + index * 10 + 5))
    return records


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_bag_reads_back_byte_identical(tmp_path, storage):
    records = _records()
    path = write_bag(tmp_path / 'bag', records, storage=storage)
    assert read_bag(path) == records
    assert read_bag(path, topics=['/left/camera_info']) == records[1::2]
    assert bag_topics(path) == {'/keypoint_pairs': ('sensor_msgs/msg/PointCloud2', 6),
                                '/left/camera_info': ('sensor_msgs/msg/CameraInfo', 6)}
    metadata = yaml.safe_load((path / 'metadata.yaml').read_text())
    info = metadata['rosbag2_bagfile_information']
    assert info['version'] == 9
    assert info['storage_identifier'] == storage
    assert info['message_count'] == 12


def test_records_written_out_of_order_are_read_by_time_stamp(tmp_path):
    records = _records()
    path = write_bag(tmp_path / 'bag', list(reversed(records)))
    assert [r.timestamp_ns for r in read_bag(path)] == sorted(r.timestamp_ns for r in records)


def test_bag_messages_deserialise_to_equal_messages(tmp_path):
    path = write_bag(tmp_path / 'bag', _records())
    stored = read_bag(path)
    assert deserialize_record(stored[0]) == _cloud(0)
    assert deserialize_record(stored[1]) == _camera_info(0)
    # rosbags' own CDR reader accepts rclpy's bytes (what a bag tool sees).
    typestore = get_typestore(Stores.ROS2_JAZZY)
    info = typestore.deserialize_cdr(stored[1].data, stored[1].msgtype)
    assert (info.width, info.height, info.distortion_model) == (1280, 720, 'plumb_bob')
    np.testing.assert_array_equal(info.p, _camera_info(0).p)
    cloud = typestore.deserialize_cdr(stored[0].data, stored[0].msgtype)
    assert cloud.header.stamp.sec == 100 and cloud.width == 64
    assert bytes(cloud.data) == bytes(_cloud(0).data)


def test_type_names_and_classes_round_trip():
    assert message_type_name(PointCloud2) == 'sensor_msgs/msg/PointCloud2'
    assert message_type_name(CameraInfo()) == 'sensor_msgs/msg/CameraInfo'
    assert message_class('sensor_msgs/msg/PointCloud2') is PointCloud2
    with pytest.raises(ValueError, match='not installed'):
        message_class('sensor_msgs/msg/NoSuchMessage')
    with pytest.raises(ValueError, match='package/msg/Name'):
        message_class('PointCloud2')


def test_bad_bag_requests_are_refused(tmp_path):
    path = write_bag(tmp_path / 'bag', _records()[:2])
    with pytest.raises(FileExistsError):
        write_bag(path, _records()[:2])
    with pytest.raises(ValueError, match='storage'):
        write_bag(tmp_path / 'other', _records()[:2], storage='rosbag1')
    with pytest.raises(FileNotFoundError, match='not a rosbag2 bag'):
        read_bag(tmp_path)
    mixed = [_records()[0], BagRecord('/keypoint_pairs', 'sensor_msgs/msg/CameraInfo', 1,
                                      _records()[1].data)]
    with pytest.raises(ValueError, match='type'):
        write_bag(tmp_path / 'mixed', mixed)


class _Participant:
    """An rclpy context of its own (its own DDS participant) with a spinning node."""

    def __init__(self, name):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def close(self):
        self.executor.shutdown(timeout_sec=2.0)
        self.thread.join(timeout=5.0)
        self.node.destroy_node()
        self.context.try_shutdown()


@pytest.fixture
def participants():
    made = []

    def make(name):
        made.append(_Participant(name))
        return made[-1]

    yield make
    for participant in reversed(made):
        participant.close()


def _wait(predicate, timeout_s=HANG_GUARD_S):
    end = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > end:
            return False
        time.sleep(0.01)
    return True


@pytest.mark.parametrize('rate, storage', [(1.0, 'mcap'), (None, 'mcap'), (None, 'sqlite3')],
                         ids=['recorded-timing', 'fast', 'fast-sqlite3'])
def test_replay_into_recorder_delivers_every_message_once_in_order(tmp_path, participants,
                                                                   rate, storage):
    # 40 clouds, 10 ms apart in the bag.
    source = [serialize_record('/points_in', _cloud(k, 200), T0_NS + k * 10_000_000)
              for k in range(40)]
    bag = write_bag(tmp_path / 'source', source)
    recorder_side = participants('recorder')
    player_side = participants('player')
    # The recorder's callbacks run on the participant's executor thread.
    recorder = BagRecorder(recorder_side.node, tmp_path / 'recorded',
                           {'/points_in': PointCloud2}, storage=storage)
    player = BagPlayer(player_side.node, read_bag(bag))
    assert player.wait_for_subscribers(1, timeout_s=HANG_GUARD_S)
    assert _wait(lambda: recorder.matched_topic_count() == 1)
    started = time.monotonic()
    assert player.play(rate=rate) == 40
    elapsed = time.monotonic() - started
    assert _wait(lambda: recorder.counts['/points_in'] >= 40)
    time.sleep(0.2)     # anything extra would arrive now
    recorder.close()
    if rate is not None:
        assert elapsed >= 0.39 - 0.02
    recorded = read_bag(tmp_path / 'recorded')
    assert [r.data for r in recorded] == [r.data for r in source]
    assert all(r.msgtype == 'sensor_msgs/msg/PointCloud2' for r in recorded)
    stamps = [r.timestamp_ns for r in recorded]
    assert stamps == sorted(stamps)
    metadata = yaml.safe_load((tmp_path / 'recorded' / 'metadata.yaml').read_text())
    topic = metadata['rosbag2_bagfile_information']['topics_with_message_count'][0]
    assert topic['topic_metadata']['offered_qos_profiles'][0]['reliability'] == 'reliable'


def test_recorder_lists_topics_that_got_no_message(tmp_path, participants):
    side = participants('quiet')
    recorder = BagRecorder(side.node, tmp_path / 'quiet', {'/nothing': 'sensor_msgs/msg/Imu'},
                           qos_profile=QoSProfile(depth=5,
                                                  reliability=ReliabilityPolicy.BEST_EFFORT))
    recorder.close()
    recorder.close()
    assert bag_topics(tmp_path / 'quiet') == {'/nothing': ('sensor_msgs/msg/Imu', 0)}
