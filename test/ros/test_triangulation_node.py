# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Integration tests: the real node over real rclpy on localhost DDS."""

import json
import math

import numpy as np
import pytest
from rclpy.parameter import Parameter
from ros_harness import camera_info, Harness, keypoint_cloud, LEFT, pixels, RIGHT, scene, TOP
from sensor_msgs.msg import PointCloud2, PointField

from stereo_normal_ros.ros.pointcloud import read_keypoint_pairs
from stereo_normal_ros.ros.triangulation_node import NODE_NAME, POINT_FIELDS
from waiting import HANG_GUARD_S, wait_until


@pytest.fixture
def harness():
    h = Harness()
    yield h
    h.close()


def read_points(msg):
    names = [f.name for f in msg.fields]
    assert names == list(POINT_FIELDS)
    assert all(f.datatype == PointField.FLOAT32 for f in msg.fields)
    return np.frombuffer(msg.data, dtype=np.float32).reshape(-1, len(POINT_FIELDS))


def test_triangulates_a_frame_into_base_link(harness):
    assert harness.send_camera_info()
    truth = scene()
    msg = keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT), stamp_ns=1234567890123)
    [out] = harness.send_pairs(msg)
    assert out.header.stamp.sec == 1234 and out.header.stamp.nanosec == 567890123
    assert out.header.frame_id == 'base_link'
    assert out.height == 1 and out.width == len(truth) and out.is_dense
    points = read_points(out)
    np.testing.assert_allclose(points[:, :3], truth, rtol=2e-5, atol=2e-5)
    # float32 pixels of up to 1280 carry 6e-5 px of rounding each.
    np.testing.assert_allclose(points[:, 3], 0.12 * 700.0 / (truth[:, 0] - 0.30), atol=2e-4)
    np.testing.assert_allclose(points[:, 4], 0.0, atol=1e-3)


def test_invalid_pairs_are_nan_or_dropped_and_counted(harness):
    assert harness.send_camera_info()
    truth = scene(4)
    uv_left, uv_right = pixels(truth, LEFT), pixels(truth, RIGHT)
    uv_right[0, 1] += 5.0                        # 5 px off the epipolar line
    uv_left[1, 0], uv_right[1, 0] = 100.0, 200.0  # negative disparity: behind the rig
    uv_left[2, 0] = np.nan
    [out] = harness.send_pairs(keypoint_cloud(uv_left, uv_right))
    points = read_points(out)
    assert not out.is_dense
    assert np.isnan(points[:3, :3]).all() and np.isfinite(points[3]).all()
    assert points[0, 4] == pytest.approx(-5.0, abs=1e-3)   # the reason stays visible
    counts = harness.node.counts()
    assert counts['invalid_pairs.epipolar_error'] == 1
    assert counts['invalid_pairs.non_positive_disparity'] == 1
    assert counts['invalid_pairs.non_finite'] == 1
    assert harness.node.set_parameters([Parameter('drop_invalid', value=True)])[0].successful
    [out] = harness.send_pairs(keypoint_cloud(uv_left, uv_right))
    assert out.width == 1 and out.is_dense
    np.testing.assert_allclose(read_points(out)[0, :3], truth[3], rtol=1e-5, atol=2e-5)


def test_pairs_before_camera_info_are_counted_and_the_node_recovers(harness):
    truth = scene(10)
    msg = keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT))
    harness.send_pairs(msg, expect=0, timeout=0.0)
    assert harness.wait_for(lambda: harness.node.counts().get('dropped.no_rig', 0) == 1)
    assert harness.send_camera_info()
    [out] = harness.send_pairs(msg)
    # Nothing was published for the first cloud: on one topic it would have come first.
    assert harness.received == [out]
    np.testing.assert_allclose(read_points(out)[:, :3], truth, rtol=2e-5, atol=2e-4)


def _bad_clouds():
    truth = scene(5)
    good = keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT))
    missing = keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT))
    missing.fields = missing.fields[:3]
    wrong_type = keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT))
    wrong_type.fields[1].datatype = PointField.UINT32
    short = keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT))
    short.row_step -= 4
    truncated = keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT))
    truncated.data = truncated.data[:-16]
    big = keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT))
    big.is_bigendian = True
    # Bytes that are no PointCloud2 at all (a writer publishing serialized data).
    garbage = b'\x00\x01\x00\x00' + bytes(range(7, 40))
    return good, [('missing_field', missing), ('bad_datatype', wrong_type),
                  ('bad_layout', short), ('bad_layout', truncated), ('big_endian', big),
                  ('undecodable', garbage)]


def test_bad_clouds_are_dropped_with_a_reason_and_the_node_keeps_running(harness):
    assert harness.send_camera_info()
    good, bad = _bad_clouds()
    for second, (reason, msg) in enumerate(bad, start=1):
        key = f'dropped.{reason}'
        before = harness.node.counts().get(key, 0)
        harness.send_pairs(msg, expect=0, timeout=0.0)
        assert harness.wait_for(lambda: harness.node.counts().get(key, 0) > before), reason
        assert harness.node.counts()[key] == before + 1, reason
        # Nothing was published for it: on one topic, in order, the next answer
        # is that of the good cloud sent after it.
        good.header.stamp.sec = second
        [out] = harness.send_pairs(good)
        assert out.header.stamp.sec == second, reason
    good.header.stamp.sec = 0
    [out] = harness.send_pairs(good)
    assert out.width == 5
    # An empty frame is answered by an empty cloud with the same stamp.
    empty = keypoint_cloud(np.empty((0, 2)), np.empty((0, 2)), stamp_ns=42)
    [out] = harness.send_pairs(empty)
    assert out.width == 0 and out.header.stamp.nanosec == 42


def test_bad_camera_info_and_a_non_normal_pair_publish_nothing_wrong(harness):
    zero = camera_info(focal=0.0)

    # Refused once counted (the callback that counts it would have taken it as the model).
    def counted():
        return harness.node.counts().get('dropped.bad_camera_info', 0) >= 1
    assert harness.publish_until([(harness.info_pubs['left'], zero)], counted)
    assert harness.node.pairs.models.get('left') is None
    assert harness.node.pairs.pair is None
    # Focal lengths differ by 5 %: not a normal pair.
    assert harness.send_camera_info({'left': camera_info(), 'right': camera_info(
        0.12, focal=735.0)})
    assert harness.node.pairs.pair is None
    assert 'not a normal pair: focal lengths differ' in harness.node.pairs.rig_status
    truth = scene(5)
    assert harness.send_pairs(keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT)),
                              timeout=1.0) == []
    assert harness.node.counts()['dropped.no_rig'] == 1


def test_an_update_that_breaks_the_normal_condition_is_rejected(harness):
    assert harness.send_camera_info()
    [result] = harness.node.set_parameters(
        [Parameter('cameras.right.position', value=[0.4, -0.06, 0.8])])
    assert not result.successful
    assert 'not a normal stereo rig' in result.reason
    assert list(harness.node.get_parameter('cameras.right.position').value) == list(RIGHT)
    truth = scene(20)
    [out] = harness.send_pairs(keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT)))
    np.testing.assert_allclose(read_points(out)[:, :3], truth, rtol=2e-5, atol=2e-4)
    # A valid update is applied: a 1 px principal-point correction moves the points.
    [result] = harness.node.set_parameters(
        [Parameter('cameras.left.principal_point_correction', value=[1.0, 0.0])])
    assert result.successful
    [out] = harness.send_pairs(keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT)))
    assert not np.allclose(read_points(out)[:, :3], truth, rtol=1e-3)


def _observation_cloud(marks, offset_top):
    from stereo_normal_ros.ros.pointcloud import make_point_cloud
    from std_msgs.msg import Header
    columns = np.hstack([pixels(marks, LEFT), pixels(marks, RIGHT),
                         pixels(marks, TOP) + offset_top])
    return make_point_cloud(Header(), columns, ('u_left', 'v_left', 'u_right', 'v_right',
                                                'u_top', 'v_top'))


def test_correction_service_recovers_the_top_camera_offset(harness):
    assert harness.send_camera_info()
    response = harness.call('correct_principal_points')
    assert not response.success and 'no reference observations' in response.message
    rng = np.random.default_rng(3)
    marks = np.stack([rng.uniform(3.0, 10.0, 30), rng.uniform(-2.0, 2.0, 30),
                      rng.uniform(0.0, 1.5, 30)], axis=1)
    offset = np.array([3.0, -2.0])
    harness.wait_for_subscribers(harness.observations_pub)
    harness.observations_pub.publish(_observation_cloud(marks, offset))
    assert harness.wait_for(lambda: harness.node.marks.stored().shape[0] == 30)
    response = harness.call('correct_principal_points')
    assert response.success, response.message
    summary, report = response.message.split('\n', 1)
    report = json.loads(report)
    assert 'corrected the principal points of 3 cameras from 30 marks' in summary
    np.testing.assert_allclose(report['corrections']['top'], offset, atol=1e-3)
    np.testing.assert_allclose(report['corrections']['left'], 0.0, atol=1e-3)
    np.testing.assert_allclose(report['corrections']['right'], 0.0, atol=1e-3)
    applied = harness.node.get_parameter('cameras.top.principal_point_correction').value
    np.testing.assert_allclose(applied, offset, atol=1e-3)
    assert harness.call('clear_observations').message == 'cleared 30 reference marks'
    assert harness.node.marks.stored().shape[0] == 0


def test_graph_shows_the_interface_like_ros2_topic_and_node_info(harness):
    client = harness.client
    assert harness.wait_for(lambda: NODE_NAME in client.get_node_names())
    topics = dict(client.get_topic_names_and_types())
    assert topics['/points'] == ['sensor_msgs/msg/PointCloud2']
    assert topics['/keypoint_pairs'] == ['sensor_msgs/msg/PointCloud2']
    assert topics['/left/camera_info'] == ['sensor_msgs/msg/CameraInfo']
    assert topics['/top/camera_info'] == ['sensor_msgs/msg/CameraInfo']
    assert topics['/diagnostics'] == ['diagnostic_msgs/msg/DiagnosticArray']
    [info_sub] = [e for e in client.get_subscriptions_info_by_topic('/left/camera_info')
                  if e.node_name == NODE_NAME]
    assert info_sub.qos_profile.reliability.name == 'BEST_EFFORT'     # REP-2003
    [pairs_sub] = [e for e in client.get_subscriptions_info_by_topic('/keypoint_pairs')
                   if e.node_name == NODE_NAME]
    assert pairs_sub.qos_profile.reliability.name == 'RELIABLE'
    assert pairs_sub.qos_profile.durability.name == 'VOLATILE'
    [points_pub] = client.get_publishers_info_by_topic('/points')
    assert points_pub.node_name == NODE_NAME
    assert points_pub.qos_profile.reliability.name == 'RELIABLE'
    # Services are discovered on their own schedule: wait for the last one created.
    assert harness.wait_for(lambda: f'/{NODE_NAME}/clear_observations' in dict(
        client.get_service_names_and_types_by_node(NODE_NAME, '/')))
    services = dict(client.get_service_names_and_types_by_node(NODE_NAME, '/'))
    assert services[f'/{NODE_NAME}/change_state'] == ['lifecycle_msgs/srv/ChangeState']
    assert services[f'/{NODE_NAME}/get_state'] == ['lifecycle_msgs/srv/GetState']
    assert services[f'/{NODE_NAME}/correct_principal_points'] == ['std_srvs/srv/Trigger']
    assert services[f'/{NODE_NAME}/clear_observations'] == ['std_srvs/srv/Trigger']


def test_diagnostics_carry_the_counts(harness):
    from diagnostic_msgs.msg import DiagnosticArray
    arrived = []
    harness.client.create_subscription(DiagnosticArray, '/diagnostics', arrived.append, 10)
    assert harness.send_camera_info()
    good, bad = _bad_clouds()
    harness.send_pairs(bad[0][1], expect=0, timeout=0.0)
    assert harness.wait_for(lambda: harness.node.counts().get(f'dropped.{bad[0][0]}'))
    harness.send_pairs(good)

    def latest():
        for array in reversed(arrived):
            values = {kv.key: kv.value for kv in array.status[0].values}
            if values.get('messages_published') == '1':
                return values
        return None
    assert harness.wait_for(lambda: latest() is not None)
    values = latest()
    assert values['rig_ready'] == 'true'
    assert values['messages_received'] == '2'
    assert values['dropped.missing_field'] == '1'


def test_float64_and_extra_fields_are_read(harness):
    assert harness.send_camera_info()
    truth = scene(7)
    msg = keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT), dtype=np.float64)
    assert read_keypoint_pairs(msg)[0].dtype == np.float64
    [out] = harness.send_pairs(msg)
    np.testing.assert_allclose(read_points(out)[:, :3], truth, rtol=1e-6)
    assert isinstance(out, PointCloud2)


def test_observations_load_from_a_file_in_the_correction_format(tmp_path):
    rng = np.random.default_rng(4)
    marks = np.stack([rng.uniform(3.0, 10.0, 12), rng.uniform(-2.0, 2.0, 12),
                      rng.uniform(0.0, 1.5, 12)], axis=1)
    cameras = {'left': LEFT, 'right': RIGHT, 'top': TOP}
    document = {'units': 'px', 'model': 'digital', 'cameras': {
        name: {'principal_point': [640.0, 360.0], 'anchor': [-float(p[1]), -float(p[2])]}
        for name, p in cameras.items()}, 'marks': [
        {'id': index, 'observations': {
            name: (pixels(marks[index:index + 1], p)[0] - [640.0, 360.0]).tolist()
            for name, p in cameras.items()}} for index in range(12)]}
    path = tmp_path / 'marks.yaml'
    path.write_text(__import__('yaml').safe_dump(document))
    h = Harness({'reference_observations_file': str(path)})
    try:
        stored = h.node.marks.stored()
        assert stored.shape == (12, 3, 2)
        np.testing.assert_allclose(stored[:, 2], pixels(marks, TOP), atol=1e-9)
    finally:
        h.close()


def test_range_limits_reject_too_near_and_too_far_points(harness):
    assert harness.send_camera_info()
    # Depths along the axis (x - 0.30): 0.2 m (< min_range_m 0.5), 5 m, 150 m (> 100 m).
    truth = np.array([[0.50, 0.0, 0.8], [5.30, 0.5, 0.2], [150.30, 1.0, 0.0]])
    [out] = harness.send_pairs(keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT)))
    points = read_points(out)
    assert np.isnan(points[[0, 2], :3]).all()
    np.testing.assert_allclose(points[1, :3], truth[1], rtol=1e-5)
    counts = harness.node.counts()
    assert counts['invalid_pairs.too_near'] == 1 and counts['invalid_pairs.too_far'] == 1
    [result] = harness.node.set_parameters([Parameter('min_range_m', value=200.0)])
    assert not result.successful and 'must be less than max_range_m' in result.reason


def test_correction_with_too_few_marks_fails_with_the_reason(harness):
    assert harness.send_camera_info()
    marks = np.array([[5.0, 0.3, 0.2], [7.0, -0.5, 0.6]])
    harness.wait_for_subscribers(harness.observations_pub)
    harness.observations_pub.publish(_observation_cloud(marks, np.zeros(2)))
    assert harness.wait_for(lambda: harness.node.marks.stored().shape[0] == 2)
    response = harness.call('correct_principal_points')
    assert not response.success
    assert response.message.startswith('correction failed: ') and 'marks' in response.message
    # Nothing was applied.
    assert list(harness.node.get_parameter('cameras.top.principal_point_correction').value) \
        == [0.0, 0.0]


def test_correction_on_a_two_camera_rig_fails_with_the_reason():
    # Its own test: two nodes of one name in the domain would share the service.
    two = Harness({'camera_names': ['left', 'right']})
    try:
        response = two.call('correct_principal_points')
        assert not response.success
        assert 'needs three or more cameras, the rig has 2' in response.message
    finally:
        two.close()


def test_raw_keypoints_are_undistorted_and_rectified_with_camera_info():
    import cv2
    distortion = np.array([-0.25, 0.08, 0.001, -0.0005, 0.0])
    infos = {}
    for name, tx in (('left', 0.0), ('right', 0.12), ('top', 0.0)):
        info = camera_info(tx)
        info.d = distortion.tolist()
        infos[name] = info
    truth = scene(100, seed=5)
    raw = {}
    for name, position in (('left', LEFT), ('right', RIGHT)):
        rel = truth - position
        optical = np.stack([-rel[:, 1], -rel[:, 2], rel[:, 0]], axis=1)   # x right, y down
        k = np.array(infos[name].k).reshape(3, 3)
        raw[name] = cv2.projectPoints(optical, np.zeros(3), np.zeros(3), k, distortion)[0][:, 0]
    # The distortion is large: raw pixels are far from the ideal ones.
    assert np.abs(raw['left'] - pixels(truth, LEFT)).max() > 5.0
    h = Harness({'keypoints_rectified': False})
    try:
        assert h.send_camera_info(infos)
        [out] = h.send_pairs(keypoint_cloud(raw['left'], raw['right'], dtype=np.float64))
        np.testing.assert_allclose(read_points(out)[:, :3], truth, rtol=1e-5, atol=1e-4)
    finally:
        h.close()


def test_a_camera_info_baseline_that_disagrees_with_the_centres_is_warned_about(harness):
    assert harness.send_camera_info({'left': camera_info(), 'right': camera_info(0.15),
                                     'top': camera_info()})
    assert harness.wait_for(lambda: harness.node.pairs.pair is not None)
    [warning] = harness.node.pairs.pair.warnings
    assert 'camera info baseline |(Tx, Ty)| = 0.1500 m' in warning
    assert '(0.1200 m apart)' in warning
    # A warning, not an error: the configured centres are used.
    truth = scene(10)
    [out] = harness.send_pairs(keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT)))
    np.testing.assert_allclose(read_points(out)[:, :3], truth, rtol=2e-5, atol=2e-4)


def test_the_node_process_keeps_freed_memory_for_reuse():
    import platform
    from stereo_normal_ros.ros.runtime import retain_freed_memory
    # glibc on Linux (this machine, and a robot's Ubuntu): mallopt accepts both settings.
    assert platform.libc_ver()[0] == 'glibc'
    assert retain_freed_memory() is True


def test_a_principal_point_override_replaces_camera_info(harness):
    assert harness.send_camera_info()
    truth = scene(20)
    shifted = pixels(truth, LEFT, centre=(650.0, 355.0))
    [result] = harness.node.set_parameters(
        [Parameter('cameras.left.principal_point_override', value=[650.0, 355.0])])
    assert result.successful
    [out] = harness.send_pairs(keypoint_cloud(shifted, pixels(truth, RIGHT)))
    np.testing.assert_allclose(read_points(out)[:, :3], truth, rtol=2e-5, atol=2e-4)
    [result] = harness.node.set_parameters(
        [Parameter('cameras.left.principal_point_override', value=[650.0, math.nan])])
    assert not result.successful
    assert 'cameras.left.principal_point_override must be 2 finite numbers' in result.reason


def test_queued_clouds_are_answered_in_order_up_to_the_depth_per_executor_round():
    import rclpy
    from rclpy.duration import Duration
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from ros_harness import config_parameters
    from stereo_normal_ros.ros.triangulation_node import TriangulationNode

    depth = 6
    context = rclpy.Context()
    rclpy.init(context=context)
    node = TriangulationNode(context=context, parameter_overrides=config_parameters(
        {'keypoint_qos_depth': depth}))
    client = rclpy.create_node('burst_client', context=context)
    try:
        received = []
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        client.create_subscription(PointCloud2, 'points', received.append, reliable)
        publisher = client.create_publisher(PointCloud2, 'keypoint_pairs', reliable)
        for camera, info in {'left': camera_info(), 'right': camera_info(0.12),
                             'top': camera_info()}.items():
            node._on_camera_info(info, camera)
        node_executor = SingleThreadedExecutor(context=context)
        node_executor.add_node(node)
        client_executor = SingleThreadedExecutor(context=context)
        client_executor.add_node(client)
        while publisher.get_subscription_count() == 0 or \
                node._points_pub.get_subscription_count() == 0:
            client_executor.spin_once(timeout_sec=0.05)
            node_executor.spin_once(timeout_sec=0.05)
        truth = scene(20)
        # Nine clouds wait in the node's history (depth 6 keeps the last six)
        # while it does not spin: all there once its reader acknowledged them
        # (reliable). Then two executor rounds.
        for k in range(depth + 3):
            publisher.publish(keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT),
                                             stamp_ns=1000 + k))
        assert publisher.wait_for_all_acked(Duration(seconds=HANG_GUARD_S)), \
            'the node did not acknowledge the nine clouds'
        node_executor.spin_once(timeout_sec=1.0)
        assert node.counts()['messages_published'] == depth
        wait_until(lambda: len(received) >= depth, f'{depth} point clouds from the node',
                   step=lambda: client_executor.spin_once(timeout_sec=0.05))
        # The six newest, each once, in order; the history had dropped the three oldest.
        assert [m.header.stamp.nanosec for m in received] == list(range(1003, 1000 + depth + 3))
        node_executor.spin_once(timeout_sec=0.2)
        assert node.counts()['messages_published'] == depth
    finally:
        node.destroy_node()
        client.destroy_node()
        rclpy.shutdown(context=context)
