# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Regenerate ``test/data/replay_small``, the rosbag2 bag of the replay tests.

Run ``.venv/bin/python test/data/make_replay_bag.py [--output DIR] [--force]``
from anywhere (default output: ``replay_small`` beside this script; an
existing bag is replaced only with ``--force``).

The bag (mcap, rosbag2 format 9, about 250 KiB) is 2.45 s of the synthetic
rover scene of :mod:`stereo_normal_ros.tools.scene` on the default rig
(``config/stereo_normal.yaml``), seed 5, the top camera's true principal
point (+3, -2) px off its camera info:

- ``/left/camera_info``, ``/right/camera_info``, ``/top/camera_info``:
  10 Hz from the start (stamps 0.0 ... 2.4 s), rectified, the stated
  principal points; offered QoS sensor-data (best effort);
- ``/reference_observations``: 3 clouds of 40 marks each (fields
  ``u_<camera>, v_<camera>``, 0.05 px noise) at 0.15, 0.25, 0.35 s;
- ``/keypoint_pairs``: 20 frames of 300 pairs, 10 Hz from 0.55 s (after
  six rounds of camera info, as a recording that starts before the matcher
  does), 0.3 px noise, 3 % wrong matches;
- ground truth as topics, each message with the stamp of the message it
  describes: ``/truth/points`` (float32 ``x, y, z, wrong_match`` in
  base_link, one point per pair, the point behind the left keypoint) and
  ``/truth/reference_marks`` (float32 ``x, y, z`` per mark).

The truth lives in the bag rather than in an .npz beside it: one artefact,
aligned with its inputs by stamp, readable by any rosbag2 tool (``ros2 bag
play`` publishes it too, for rviz next to ``/points``). The generation
parameters are in the metadata's ``custom_data`` (``stereo_normal_ros.*``).

Reproducible byte for byte: the messages are built with the scene's
builders, serialised by rclpy and re-serialised with the rosbags Jazzy type
store, which writes CDR alignment padding as zeros (rclpy leaves those bytes
uninitialised); rosbags writes no wall-clock time or random content into
the mcap file or metadata.yaml. Everything stored is float32 (the truth
too), so a last-bit difference of float64 maths on another CPU does not
reach the bytes. ``test/test_replay.py`` regenerates the bag and compares
every file byte for byte.
"""

import argparse
import json
import pathlib
import shutil
import sys

import numpy as np
from stereo_normal_ros.tools.dependencies import MissingDependencyError, require
from stereo_normal_ros.tools.ros_env import (
    configure_ros_environment, default_config_file, domain_note)

SEED = 5
FRAMES = 20
PAIRS_PER_FRAME = 300
MARK_MESSAGES = 3
MARKS_PER_MESSAGE = 40
PERIOD_NS = 100_000_000                   # 10 Hz
START_NS = 1_767_225_600 * 10 ** 9        # 2026-01-01T00:00:00Z
CAMERA_INFO_ROUNDS = 25                   # 0.0 ... 2.4 s
FIRST_MARKS_NS = START_NS + 150_000_000
FIRST_FRAME_NS = START_NS + 550_000_000
BAG_NAME = 'replay_small'
DEFAULT_OUTPUT = pathlib.Path(__file__).resolve().parent / BAG_NAME

TOPIC_KEYPOINTS = '/keypoint_pairs'
TOPIC_OBSERVATIONS = '/reference_observations'
TOPIC_TRUTH_POINTS = '/truth/points'
TOPIC_TRUTH_MARKS = '/truth/reference_marks'
POINT_CLOUD2 = 'sensor_msgs/msg/PointCloud2'
CAMERA_INFO = 'sensor_msgs/msg/CameraInfo'


def _header(stamp_ns, frame_id):
    from std_msgs.msg import Header
    header = Header(frame_id=frame_id)
    header.stamp.sec, header.stamp.nanosec = divmod(int(stamp_ns), 10 ** 9)
    return header


def _qos(reliable, depth):
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness
    from rosbags.interfaces import QosReliability, QosTime
    zero = QosTime(sec=0, nsec=0)
    return Qos(history=QosHistory.KEEP_LAST, depth=depth,
               reliability=QosReliability.RELIABLE if reliable else
               QosReliability.BEST_EFFORT,
               durability=QosDurability.VOLATILE, deadline=zero, lifespan=zero,
               liveliness=QosLiveliness.SYSTEM_DEFAULT, liveliness_lease_duration=zero,
               avoid_ros_namespace_conventions=False)


def build_records():
    """
    Simulate the scene and return the bag's content.

    Returns
    -------
    records : list of tuple
        ``(timestamp_ns, topic, msgtype, rclpy message)`` in time order.
    custom_data : dict
        str -> str, the generation parameters.

    """
    from stereo_normal_ros.ros.pointcloud import make_point_cloud
    from stereo_normal_ros.tools.scene import (
        DEFAULT_MARK_NOISE_PX, DEFAULT_PIXEL_NOISE_PX, DEFAULT_WRONG_MATCH_FRACTION, RoverScene,
        simulate_frame, simulate_reference_marks)
    from stereo_normal_ros.tools.scene_messages import (
        camera_info_message, keypoint_pairs_message, optical_frame,
        reference_observations_message)

    rng = np.random.default_rng(SEED)
    scene = RoverScene.from_config_file(default_config_file(), rng)
    records = []
    for k in range(CAMERA_INFO_ROUNDS):
        stamp = START_NS + k * PERIOD_NS
        for name in scene.camera_names:
            records.append((stamp, f'/{name}/camera_info', CAMERA_INFO,
                            camera_info_message(scene, name, _header(stamp, ''))))
    for k in range(MARK_MESSAGES):
        stamp = FIRST_MARKS_NS + k * PERIOD_NS
        marks = simulate_reference_marks(scene, rng, MARKS_PER_MESSAGE,
                                         noise_px=DEFAULT_MARK_NOISE_PX)
        records.append((stamp, TOPIC_OBSERVATIONS, POINT_CLOUD2,
                        reference_observations_message(marks, _header(stamp, ''))))
        records.append((stamp, TOPIC_TRUTH_MARKS, POINT_CLOUD2, make_point_cloud(
            _header(stamp, scene.base_frame), marks.points_base_m, ('x', 'y', 'z'))))
    left = scene.triangulation_pair[0]
    for k in range(FRAMES):
        stamp = FIRST_FRAME_NS + k * PERIOD_NS
        frame = simulate_frame(scene, rng, PAIRS_PER_FRAME, noise_px=DEFAULT_PIXEL_NOISE_PX,
                               wrong_match_fraction=DEFAULT_WRONG_MATCH_FRACTION)
        records.append((stamp, TOPIC_KEYPOINTS, POINT_CLOUD2, keypoint_pairs_message(
            frame, _header(stamp, optical_frame(left)))))
        truth = np.column_stack([frame.points_base_m, frame.wrong_match])
        records.append((stamp, TOPIC_TRUTH_POINTS, POINT_CLOUD2, make_point_cloud(
            _header(stamp, scene.base_frame), truth, ('x', 'y', 'z', 'wrong_match'))))
    records.sort(key=lambda record: record[0])      # stable: topic order within a stamp
    errors = {camera.name: camera.principal_point_error_px.tolist()
              for camera in scene.cameras}
    custom_data = {
        'stereo_normal_ros.generator': 'test/data/make_replay_bag.py',
        'stereo_normal_ros.seed': str(SEED),
        'stereo_normal_ros.parameters': 'config/stereo_normal.yaml',
        'stereo_normal_ros.pixel_noise_px': repr(DEFAULT_PIXEL_NOISE_PX),
        'stereo_normal_ros.wrong_match_fraction': repr(DEFAULT_WRONG_MATCH_FRACTION),
        'stereo_normal_ros.mark_noise_px': repr(DEFAULT_MARK_NOISE_PX),
        'stereo_normal_ros.principal_point_errors_px': json.dumps(errors, sort_keys=True),
        'stereo_normal_ros.frames': str(FRAMES),
        'stereo_normal_ros.pairs_per_frame': str(PAIRS_PER_FRAME),
    }
    return records, custom_data


def _offered_qos(topic):
    if topic.endswith('/camera_info'):
        return _qos(reliable=False, depth=5)        # sensor data (REP-2003)
    return _qos(reliable=True, depth=100 if topic == TOPIC_OBSERVATIONS else 10)


def write(path):
    """
    Write the bag into the new directory `path`; return it.

    Raises
    ------
    FileExistsError
        If `path` exists.

    """
    from rclpy.serialization import serialize_message
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores

    path = pathlib.Path(path)
    if path.exists():
        raise FileExistsError(f'{path} exists')
    typestore = get_typestore(Stores.ROS2_JAZZY)
    records, custom_data = build_records()
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    for key, value in custom_data.items():
        writer.set_custom_data(key, value)
    writer.open()
    try:
        connections = {}
        for timestamp, topic, msgtype, msg in records:
            if topic not in connections:
                connections[topic] = writer.add_connection(
                    topic, msgtype, typestore=typestore, serialization_format='cdr',
                    offered_qos_profiles=[_offered_qos(topic)])
            # rclpy's bytes, re-serialised by rosbags: same message, zero padding.
            data = typestore.serialize_cdr(
                typestore.deserialize_cdr(serialize_message(msg), msgtype), msgtype)
            writer.write(connections[topic], timestamp, bytes(data))
    finally:
        writer.close()
    return path


def main(argv=None):
    """Regenerate the bag; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--output', type=pathlib.Path, default=DEFAULT_OUTPUT,
                        help=f'bag directory to write (default: {DEFAULT_OUTPUT})')
    parser.add_argument('--force', action='store_true', help='replace an existing bag')
    args = parser.parse_args(argv)
    try:
        require('rosbags', what='make_replay_bag.py')
    except MissingDependencyError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    # Serialising loads rclpy: keep it on this machine, in a free domain of its own,
    # like every rclpy process of the package's tools.
    configure_ros_environment()
    print(f'make_replay_bag: {domain_note()}', flush=True)
    if args.output.exists():
        if not args.force:
            print(f'error: {args.output} exists (use --force to replace it)', file=sys.stderr)
            return 2
        if not (args.output / 'metadata.yaml').is_file():
            print(f'error: {args.output} is not a rosbag2 bag; not removing it',
                  file=sys.stderr)
            return 2
        shutil.rmtree(args.output)
    path = write(args.output)
    size = sum(f.stat().st_size for f in path.iterdir())
    print(f'wrote {path} ({size / 1024:.0f} KiB)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
