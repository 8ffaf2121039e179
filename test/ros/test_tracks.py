# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Tracks over every camera through the real node over real rclpy on localhost DDS."""

import json
import os
import signal
import subprocess
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import camera_info, CONFIG, Harness, keypoint_cloud, pixels
from sensor_msgs.msg import CameraInfo, PointCloud2, PointField
from std_msgs.msg import Header

from stereo_normal_ros.core.nview import NormalRig, triangulate_tracks
from stereo_normal_ros.ros.pointcloud import make_point_cloud
from stereo_normal_ros.ros.tracks import COVARIANCE_FIELDS, TRACK_POINT_FIELDS
from waiting import HANG_GUARD_S, NODE_ACTIVE_LINE, OutputLines

CAMERAS = {'left': np.array([0.30, 0.06, 0.80]), 'right': np.array([0.30, -0.06, 0.80]),
           'top': np.array([0.30, 0.0, 0.92])}
TOP_OFFSET = np.array([3.0, -2.0])


class TrackClient:
    """A tracks publisher, a track_points and a /diagnostics subscription on the harness."""

    def __init__(self, harness):
        self.harness = harness
        self.received = []
        self.diagnostics = []
        self._lock = threading.Condition()
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        client = harness.client
        self.publisher = client.create_publisher(PointCloud2, 'keypoint_tracks', reliable)
        client.create_subscription(PointCloud2, 'track_points', self._on_points, reliable)
        client.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append, 10)

    def _on_points(self, msg):
        with self._lock:
            self.received.append(msg)
            self._lock.notify_all()

    def send(self, msg, expect=1, timeout=HANG_GUARD_S):
        """Publish one tracks message; return the outputs that arrived after it."""
        self.harness.wait_for_subscribers(self.publisher)
        with self._lock:
            before = len(self.received)
        self.publisher.publish(msg)
        with self._lock:
            self._lock.wait_for(lambda: len(self.received) >= before + expect, timeout)
            return self.received[before:]

    def latest_status(self, predicate, timeout=HANG_GUARD_S):
        """Wait for a /diagnostics status of the node satisfying ``predicate``."""
        found = []

        def check():
            for array in reversed(self.diagnostics):
                for status in array.status:
                    if predicate(status):
                        found.append(status)
                        return True
            return False
        assert self.harness.wait_for(check, timeout), 'no such diagnostics status'
        return found[0]


@pytest.fixture
def harness():
    h = Harness()
    yield h
    h.close()


def terrain(count, seed=0):
    """Return points 2.5-12 m ahead that every camera's 1280 x 720 image holds."""
    rng = np.random.default_rng(seed)
    ahead = rng.uniform(2.5, 12.0, count)
    return np.stack([ahead, rng.uniform(-0.7, 0.7, count) * (ahead - 0.3),
                     rng.uniform(0.0, 1.0, count)], axis=1)


def point_at(position, uv, depth):
    """Return the base_link point seen at pixel ``uv`` at ``depth`` from a default camera."""
    u, v = uv
    return np.array([position[0] + depth, position[1] - (u - 640.0) * depth / 700.0,
                     position[2] - (v - 360.0) * depth / 700.0])


def track_columns(truth, *, noise=0.0, seed=1, top_offset=(0.0, 0.0), cameras=CAMERAS):
    rng = np.random.default_rng(seed)
    columns = []
    for name, position in cameras.items():
        uv = pixels(truth, position) + rng.normal(scale=noise, size=(len(truth), 2))
        if name == 'top':
            uv += top_offset
        columns.append(uv)
    return np.hstack(columns)


def tracks_cloud(columns, cameras=tuple(CAMERAS), stamp_ns=0, dtype=np.float32):
    header = Header(frame_id='camera')
    header.stamp.sec, header.stamp.nanosec = divmod(int(stamp_ns), 10 ** 9)
    names = [f'{axis}_{camera}' for camera in cameras for axis in ('u', 'v')]
    return make_point_cloud(header, columns, names, dtype=dtype)


def read_cloud(msg, fields):
    assert [f.name for f in msg.fields] == list(fields)
    assert all(f.datatype == PointField.FLOAT32 for f in msg.fields)
    return np.frombuffer(msg.data, dtype=np.float32).reshape(-1, len(fields))


def default_rig():
    return NormalRig.from_geometry(list(CAMERAS.values()), [1.0, 0.0, 0.0], [0.0, -1.0, 0.0],
                                   700.0, camera_names=list(CAMERAS))


def test_tracks_in_track_points_out_with_views_residuals_and_reasons(harness):
    client = TrackClient(harness)
    assert harness.send_camera_info()
    assert harness.wait_for(lambda: harness.node.tracks.geometry is not None)
    truth = terrain(8)
    columns = track_columns(truth)
    columns[1, 4:6] = np.nan                     # not seen by top: two views
    columns[2, 0:4] = np.nan                     # top only: too few views
    columns[3, 5] += 6.0                         # a wrong top observation: residual
    truth[4] = [0.6, 0.0, 0.8]                   # 0.3 m ahead: nearer than min_range_m
    columns[4] = track_columns(truth[4:5])[0]
    [out] = client.send(tracks_cloud(columns, stamp_ns=1234567890123))
    assert out.header.stamp.sec == 1234 and out.header.stamp.nanosec == 567890123
    assert out.header.frame_id == 'base_link' and out.width == 8 and not out.is_dense
    points = read_cloud(out, TRACK_POINT_FIELDS)
    good = [0, 1, 5, 6, 7]
    np.testing.assert_allclose(points[good, 0:3], truth[good], rtol=2e-5, atol=2e-5)
    np.testing.assert_array_equal(points[:, 3], [3, 2, 1, 3, 3, 3, 3, 3])
    assert np.all(points[good, 4] < 1e-3)
    assert points[3, 4] > 1.0                    # the reason stays visible
    assert np.isnan(points[[2, 3, 4], 0:3]).all()
    counts = harness.node.counts()
    assert counts['invalid_tracks.too_few_views'] == 1
    assert counts['invalid_tracks.residual'] == 1
    assert counts['invalid_tracks.too_near'] == 1
    assert counts['tracks_received'] == 8 and counts['track_messages_published'] == 1
    # Two cameras' fields, float64: the pair left/top triangulates on its own.
    [out] = client.send(tracks_cloud(columns[good][:, [0, 1, 4, 5]], ('left', 'top'),
                                     dtype=np.float64))
    points = read_cloud(out, TRACK_POINT_FIELDS)
    np.testing.assert_array_equal(points[:, 3], [2, 1, 2, 2, 2])
    keep = [0, 2, 3, 4]
    np.testing.assert_allclose(points[keep, 0:3], truth[good][keep], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize('rectified', [True, False])
def test_keypoints_outside_their_camera_image_make_a_track_invalid(rectified):
    # Raw keypoints are checked before rectification (here the identity).
    harness = Harness({'keypoints_rectified': rectified})
    try:
        _check_keypoints_outside_their_camera_image(harness)
    finally:
        harness.close()


def _check_keypoints_outside_their_camera_image(harness):
    client = TrackClient(harness)
    assert harness.send_camera_info()
    assert harness.wait_for(lambda: harness.node.tracks.geometry is not None)
    truth = terrain(6, seed=2)
    columns = track_columns(truth)
    # Consistent tracks whose keypoint falls outside one camera's 1280 x 720 image
    # by more than image_margin_px (1 px): low in top's image only ...
    truth[0] = point_at(CAMERAS['left'], (400.0, 712.0), 2.7)
    # ... left of right's image only ...
    truth[1] = point_at(CAMERAS['right'], (-2.0, 300.0), 3.0)
    # ... and, within the margin, on the far edge of left's image: inside.
    truth[2] = point_at(CAMERAS['left'], (1280.3, 100.0), 4.0)
    columns[0:3] = track_columns(truth[0:3])
    assert columns[0, 5] > 720.5 and 0.0 < columns[0, 1] < 719.5 and columns[1, 2] < -1.5
    columns[3, 4:6] = [1500.0, np.nan]           # not seen by top: top is not checked
    [out] = client.send(tracks_cloud(columns, dtype=np.float64))
    points = read_cloud(out, TRACK_POINT_FIELDS)
    assert np.isnan(points[0:2, 0:3]).all()
    np.testing.assert_array_equal(points[:, 3], [3, 3, 3, 2, 3, 3])
    np.testing.assert_allclose(points[2:, 0:3], truth[2:], rtol=2e-5, atol=2e-5)
    assert harness.node.counts()['invalid_tracks.outside_image'] == 2
    assert harness.node.set_parameters([Parameter('drop_invalid', value=True)])[0].successful
    [out] = client.send(tracks_cloud(columns))
    np.testing.assert_allclose(read_cloud(out, TRACK_POINT_FIELDS)[:, 0:3], truth[2:],
                               rtol=2e-5, atol=2e-5)
    assert harness.node.counts()['invalid_tracks.outside_image'] == 4
    # Camera info without an image size: that camera's keypoints are not checked.
    unsized = camera_info()
    unsized.width = unsized.height = 0
    harness.info_pubs['top'].publish(unsized)
    assert harness.wait_for(lambda: harness.node.pairs.models['top'].width == 0)
    [out] = client.send(tracks_cloud(columns))
    points = read_cloud(out, TRACK_POINT_FIELDS)
    assert out.width == 5 and np.isfinite(points[:, 0:3]).all()
    np.testing.assert_allclose(points[0, 0:3], truth[0], rtol=2e-5, atol=2e-5)
    assert harness.node.counts()['invalid_tracks.outside_image'] == 5


def test_covariance_fields_on_points_and_track_points_only_when_asked(harness):
    client = TrackClient(harness)
    assert harness.send_camera_info()
    assert harness.wait_for(lambda: harness.node.tracks.geometry is not None)
    truth = terrain(20)
    columns = track_columns(truth)
    [out] = client.send(tracks_cloud(columns))
    assert [f.name for f in out.fields] == list(TRACK_POINT_FIELDS)
    [pairs] = harness.send_pairs(keypoint_cloud(columns[:, 0:2], columns[:, 2:4]))
    assert len(pairs.fields) == 5
    assert harness.node.set_parameters([Parameter('publish_covariance', value=True),
                                        Parameter('pixel_noise_px', value=0.5)])[0].successful
    [out] = client.send(tracks_cloud(columns))
    values = read_cloud(out, TRACK_POINT_FIELDS + COVARIANCE_FIELDS)
    expected = triangulate_tracks(
        default_rig(), columns.reshape(-1, 3, 2).astype(np.float32).astype(np.float64),
        principal_points=np.full((3, 2), [640.0, 360.0]), pixel_noise_px=0.5).covariance
    np.testing.assert_allclose(values[:, 5:], expected, rtol=1e-4)
    # Depth variance grows with the fourth power of the range: far points are worse.
    far, near = np.argmax(truth[:, 0]), np.argmin(truth[:, 0])
    assert values[far, 5] > 10.0 * values[near, 5]
    [pairs] = harness.send_pairs(keypoint_cloud(columns[:, 0:2], columns[:, 2:4]))
    point_fields = ('x', 'y', 'z', 'disparity', 'epipolar_error') + COVARIANCE_FIELDS
    pair_values = read_cloud(pairs, point_fields)
    # Three views are better determined than the pair alone.
    assert np.all(values[:, 5] < pair_values[:, 5])
    assert np.isfinite(pair_values[:, 5:]).all()


def test_drift_monitor_warns_and_the_correction_from_tracks_agrees(harness):
    client = TrackClient(harness)
    assert harness.send_camera_info()
    assert harness.wait_for(lambda: harness.node.tracks.geometry is not None)
    truth = terrain(1500, seed=4)
    columns = track_columns(truth, noise=0.3, seed=5, top_offset=TOP_OFFSET)
    client.send(tracks_cloud(columns[:750]))
    client.send(tracks_cloud(columns[750:]))
    status = client.latest_status(lambda s: s.level == DiagnosticStatus.WARN
                                  and 'principal point drift' in s.message)
    assert 'top off by (+3.0' in status.message or 'top off by (+2.9' in status.message
    values = {kv.key: kv.value for kv in status.values}
    du, dv = (float(v) for v in values['drift.top'].split()[:2])
    np.testing.assert_allclose([du, dv], TOP_OFFSET, atol=0.1)
    assert int(values['drift_window_tracks']) == 1500
    # The correction from the same tracks, in the same gauge (the pair).
    assert harness.node.set_parameters(
        [Parameter('correction_source', value='tracks')])[0].successful
    response = harness.call('correct_principal_points')
    assert response.success, response.message
    summary, report = response.message.split('\n', 1)
    report = json.loads(report)
    assert 'tracks' in summary and report['marks'] == 0 and report['tracks'] > 1400
    for name in CAMERAS:
        np.testing.assert_allclose(report['corrections'][name], report['drift'][name],
                                   atol=0.05)
    np.testing.assert_allclose(report['corrections']['top'], TOP_OFFSET, atol=0.1)
    # Applied: the monitor now finds the rig consistent, from the same window.
    status = client.latest_status(lambda s: s.level == DiagnosticStatus.OK
                                  and {kv.key: kv.value for kv in s.values}.get(
                                      'drift_status', '').startswith('ok'))
    values = {kv.key: kv.value for kv in status.values}
    assert abs(float(values['drift.top'].split()[0])) < 0.05
    assert harness.call('clear_observations').message.startswith(
        'cleared 0 reference marks and 1500 tracks')


def test_bad_tracks_messages_are_dropped_by_reason_like_bad_pairs(harness):
    client = TrackClient(harness)
    truth = terrain(5)
    good = tracks_cloud(track_columns(truth))
    harness.wait_for_subscribers(client.publisher)
    client.publisher.publish(good)
    assert harness.wait_for(lambda: harness.node.counts().get('dropped.no_rig') == 1)
    assert harness.send_camera_info()
    assert harness.wait_for(lambda: harness.node.tracks.geometry is not None)
    one_camera = tracks_cloud(track_columns(truth)[:, 4:6], ('top',))
    wrong_type = tracks_cloud(track_columns(truth))
    wrong_type.fields[1].datatype = PointField.UINT32
    short = tracks_cloud(track_columns(truth))
    short.row_step -= 4
    big = tracks_cloud(track_columns(truth))
    big.is_bigendian = True
    half = tracks_cloud(track_columns(truth))
    half.fields = half.fields[:5]                # u_top without v_top
    for reason, msg in (('missing_field', one_camera), ('missing_field', half),
                        ('bad_datatype', wrong_type), ('bad_layout', short),
                        ('big_endian', big)):
        key = f'dropped.{reason}'
        before = harness.node.counts().get(key, 0)
        client.publisher.publish(msg)
        assert harness.wait_for(lambda: harness.node.counts().get(key, 0) == before + 1), reason
    # Dropped, not answered: nothing was published for them.
    assert harness.node.counts().get('track_messages_published', 0) == 0
    assert client.received == []
    [out] = client.send(good)
    assert out.width == 5
    empty = tracks_cloud(np.empty((0, 6)), stamp_ns=42)
    [out] = client.send(empty)
    assert out.width == 0 and out.header.stamp.nanosec == 42


def test_a_camera_with_another_focal_length_stops_tracks_not_pairs(harness):
    client = TrackClient(harness)
    assert harness.send_camera_info({'left': camera_info(), 'right': camera_info(0.12),
                                     'top': camera_info(focal=735.0)})
    assert harness.wait_for(lambda: harness.node.pairs.pair is not None)
    # The pair's camera info can be in before top's: wait for top's verdict.
    assert harness.wait_for(
        lambda: 'not a normal rig: focal lengths differ' in harness.node.tracks.status)
    assert harness.node.tracks.geometry is None
    truth = terrain(5)
    assert client.send(tracks_cloud(track_columns(truth)), timeout=0.5) == []
    assert harness.node.counts()['dropped.no_rig'] == 1
    columns = track_columns(truth)
    [out] = harness.send_pairs(keypoint_cloud(columns[:, 0:2], columns[:, 2:4]))
    assert out.width == 5
    # Track parameters are validated like the others: a bad update is rejected.
    [result] = harness.node.set_parameters([Parameter('correction_source', value='beacons')])
    assert not result.successful
    assert 'correction_source must be one of marks, tracks, both' in result.reason


def test_without_numba_the_node_says_so_once_and_tracks_run_on_numpy():
    code = ("import sys; sys.modules['numba'] = None; "
            'from stereo_normal_ros.ros.triangulation_node import main; sys.exit(main())')
    process = subprocess.Popen(
        [sys.executable, '-c', code, '--ros-args', '--params-file', str(CONFIG)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    # One reader for all of the output (a readline here and a communicate()
    # later lost what the first had buffered). Our participant after the
    # node's (waiting.NODE_ACTIVE_LINE says why).
    output = OutputLines(process)
    try:
        output.wait_for_line(NODE_ACTIVE_LINE)
    except AssertionError:
        os.killpg(process.pid, signal.SIGKILL)
        raise
    context = rclpy.Context()
    rclpy.init(context=context)
    client = rclpy.create_node('no_numba_client', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(client)
    try:
        received = []
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        client.create_subscription(PointCloud2, 'track_points', received.append, reliable)
        tracks_pub = client.create_publisher(PointCloud2, 'keypoint_tracks', reliable)
        infos = {name: client.create_publisher(CameraInfo, f'{name}/camera_info', 10)
                 for name in CAMERAS}
        truth = terrain(50, seed=9)
        deadline = time.monotonic() + HANG_GUARD_S
        while not received and time.monotonic() < deadline:
            for name, publisher in infos.items():
                publisher.publish(camera_info(0.12 if name == 'right' else 0.0))
            tracks_pub.publish(tracks_cloud(track_columns(truth)))
            executor.spin_once(timeout_sec=0.2)
        assert received, 'no track_points from the node without numba'
        points = read_cloud(received[0], TRACK_POINT_FIELDS)
        np.testing.assert_allclose(points[:, 0:3], truth, rtol=2e-5, atol=2e-5)
    finally:
        os.killpg(process.pid, signal.SIGTERM)
        text = output.finish()
        executor.shutdown()
        client.destroy_node()
        rclpy.try_shutdown(context=context)
    assert process.returncode == 0, text
    assert text.count('numba cannot be imported') == 1, text
    assert 'using the numpy kernel' in text and 'Traceback' not in text


def test_ctrl_c_while_the_kernels_compile_at_a_first_start_is_quiet(tmp_path):
    # An empty numba cache: the node compiles its kernels for seconds at start-up.
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / 'numba'))
    process = subprocess.Popen(
        [sys.executable, '-m', 'stereo_normal_ros.ros.triangulation_node', '--ros-args',
         '--params-file',
         str(CONFIG)], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True, start_new_session=True)
    output = OutputLines(process)
    try:
        # Wait for the line that says the kernels compile in the background.
        output.wait_for_line('the numba kernels compile')
        os.killpg(process.pid, signal.SIGINT)
        signalled = time.monotonic()
        text = output.finish()
        exit_s = time.monotonic() - signalled
    finally:
        if process.poll() is None:
            process.kill()
    # The compilation never delays the exit: it is left unfinished.
    assert 'the numba kernels compile' in text and 'compiled in' not in text, text
    assert exit_s < 5.0, (exit_s, text)
    assert process.returncode == 0, text
    assert 'Traceback' not in text and 'Failed to publish log message' not in text, text


def test_a_numba_failure_at_start_up_leaves_the_tracks_on_the_numpy_kernel(harness,
                                                                           monkeypatch):
    import stereo_normal_ros.ros.tracks as tracks_module

    def broken(*args):
        raise RuntimeError('LLVM ERROR: out of luck')
    monkeypatch.setattr(tracks_module, 'warm_up', broken)
    warning, line = harness.node.tracks.prepare_kernel()
    assert warning and 'out of luck' in line and 'using the numpy kernel' in line
    client = TrackClient(harness)
    assert harness.send_camera_info()
    assert harness.wait_for(lambda: harness.node.tracks.geometry is not None)
    truth = terrain(20, seed=3)
    [out] = client.send(tracks_cloud(track_columns(truth)))
    np.testing.assert_allclose(read_cloud(out, TRACK_POINT_FIELDS)[:, 0:3], truth, rtol=2e-5,
                               atol=2e-5)
    assert harness.node.tracks._backend == 'numpy'
