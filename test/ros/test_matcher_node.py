# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The matcher node over real rclpy on localhost DDS: outputs, bad images, QoS, tracks."""

import pathlib

import cv2
import numpy as np
from pipeline_harness import camera_info, header, Pipeline, rig_parameters
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from stereo_normal_ros.ros.images import array_to_image
from stereo_normal_ros.ros.matcher_node import NODE_NAME, PAIR_FIELDS
from stereo_normal_ros.ros.pointcloud import read_float_fields, read_keypoint_pairs
from waiting import HANG_GUARD_S

CONFIG_DIR = pathlib.Path(__file__).resolve().parents[2] / 'config'
BASELINE_M = 0.12
DISPARITY_PX = 6.0


def texture(height=240, width=320, seed=0):
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.normal(0.0, 1.0, (height, width)).astype(np.float32),
                             (0, 0), 1.5)
    return cv2.normalize(noise, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


def shifted(image, du, dv=0.0):
    matrix = np.float32([[1, 0, du], [0, 1, dv]])
    return cv2.warpAffine(image, matrix, image.shape[::-1], borderMode=cv2.BORDER_REFLECT)


LEFT = texture()
RIGHT = shifted(LEFT, -DISPARITY_PX)


@pytest.fixture
def pipeline():
    p = Pipeline(rig_parameters(BASELINE_M, extra={'max_features': 500}))
    yield p
    p.close()


def _pairs(msg):
    assert [f.name for f in msg.fields] == list(PAIR_FIELDS)
    return read_float_fields(msg, PAIR_FIELDS)


def test_a_frame_in_gives_keypoint_pairs_out_with_its_stamp(pipeline):
    [out] = pipeline.send_images({'left': LEFT, 'right': RIGHT}, 1_234_000_000_005,
                                 encoding='mono8')
    assert out.header.stamp.sec == 1234 and out.header.stamp.nanosec == 5
    assert out.header.frame_id == 'left_optical'
    columns = _pairs(out)
    assert len(columns) > 150
    # What the triangulation node reads of it.
    uv_left, uv_right = read_keypoint_pairs(out)
    np.testing.assert_array_equal(np.hstack([uv_left, uv_right]), columns[:, 0:4])
    np.testing.assert_allclose(np.median(columns[:, 0] - columns[:, 2]), DISPARITY_PX,
                               atol=0.05)
    # Every supported encoding and row padding gives the same pairs.
    bgr = [cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) for image in (LEFT, RIGHT)]
    for stamp, (encoding, images, step) in enumerate([
            ('bgr8', bgr, 320 * 3 + 8),
            ('rgb8', [b[..., ::-1].copy() for b in bgr], None),
            ('bgra8', [cv2.cvtColor(b, cv2.COLOR_BGR2BGRA) for b in bgr], None),
            ('mono16', [image.astype(np.uint16) * 256 for image in (LEFT, RIGHT)], 700)],
            start=1_234_000_000_006):
        msgs = {name: array_to_image(image, encoding, header(stamp), step=step,
                                     big_endian=encoding == 'mono16')
                for name, image in zip(('left', 'right'), images)}
        [again] = pipeline.send_images(msgs, stamp)
        np.testing.assert_allclose(_pairs(again), columns, atol=1e-3, err_msg=encoding)


def _expect_drop(pipeline, images, stamp, reason):
    before = pipeline.matcher.counts().get(f'dropped.{reason}', 0)
    published = pipeline.matcher.counts().get('frames_published', 0)
    pipeline.send_images(images, stamp, expect=None, timeout=0.0)
    assert pipeline.wait_for(
        lambda: pipeline.matcher.counts().get(f'dropped.{reason}', 0) == before + 1), reason
    assert pipeline.matcher.counts().get('frames_published', 0) == published


def test_bad_images_are_dropped_with_a_reason_and_counted(pipeline):
    good = array_to_image(RIGHT, 'mono8', header(1))
    wrong = array_to_image(LEFT, 'mono8', header(1))
    wrong.encoding = '32FC1'
    _expect_drop(pipeline, {'left': wrong, 'right': good}, 1, 'bad_encoding')
    short = array_to_image(LEFT, 'mono8', header(2))
    short.step = 100
    _expect_drop(pipeline, {'left': short, 'right': array_to_image(RIGHT, 'mono8', header(2))},
                 2, 'bad_step')
    empty = array_to_image(np.zeros((0, 0), np.uint8), 'mono8', header(3))
    _expect_drop(pipeline, {'left': array_to_image(LEFT, 'mono8', header(3)), 'right': empty},
                 3, 'empty_image')
    _expect_drop(pipeline, {'left': array_to_image(LEFT, 'mono8', header(4)),
                            'right': array_to_image(RIGHT[:200], 'mono8', header(4))},
                 4, 'mismatched_size')
    # A frame with no match (no texture) is answered by an empty cloud, counted.
    flat = np.full((240, 320), 128, np.uint8)
    [out] = pipeline.send_images({'left': flat, 'right': flat}, 5, encoding='mono8')
    assert out.width == 0 and out.header.stamp.nanosec == 5
    counts = pipeline.matcher.counts()
    assert counts['frames_without_matches'] == 1
    # The node is still fine.
    [out] = pipeline.send_images({'left': LEFT, 'right': RIGHT}, 6, encoding='mono8')
    assert out.width > 150
    assert 'dropped.internal_error' not in pipeline.matcher.counts()


def test_frames_without_their_partner_are_counted(pipeline):
    left_only = {'left': array_to_image(LEFT, 'mono8', header(10))}
    pipeline.send_images(left_only, 10, expect=None, timeout=0.0)
    [out] = pipeline.send_images({'left': LEFT, 'right': RIGHT}, 11, encoding='mono8')
    assert out.header.stamp.nanosec == 11
    counts = pipeline.matcher.counts()
    assert counts['frames_without_partner'] == 1 and counts['sync.unmatched.left'] == 1


def test_diagnostics_report_the_counts(pipeline):
    from diagnostic_msgs.msg import DiagnosticArray
    seen = []
    pipeline.client.create_subscription(DiagnosticArray, '/diagnostics', seen.append, 10)
    pipeline.send_images({'left': LEFT, 'right': RIGHT}, 20, encoding='mono8')
    pipeline.matcher.publish_diagnostics()
    assert pipeline.wait_for(lambda: any(
        s.name == NODE_NAME and any(v.key == 'frames_published' and v.value == '1'
                                    for v in s.values)
        for msg in seen for s in msg.status))


def test_a_bad_parameter_update_is_rejected_and_a_good_one_applied(pipeline):
    [result] = pipeline.matcher.set_parameters([Parameter('detector', value='surf')])
    assert not result.successful and 'detector must be one of' in result.reason
    [result] = pipeline.matcher.set_parameters([Parameter('max_features', value=50)])
    assert result.successful
    [out] = pipeline.send_images({'left': LEFT, 'right': RIGHT}, 30, encoding='mono8')
    assert 10 < out.width <= 50


def test_image_qos_is_reliable_and_the_standard_override_makes_it_best_effort():
    overrides = {'qos_overrides./left/image_rect.subscription.reliability': 'best_effort'}
    pipeline = Pipeline(rig_parameters(BASELINE_M, extra=overrides), image_qos=QoSProfile(
        depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
    try:
        client = pipeline.client

        def reliability(topic):
            found = [e for e in client.get_subscriptions_info_by_topic(topic)
                     if e.node_name == NODE_NAME]
            return found[0].qos_profile.reliability.name if found else None
        assert pipeline.wait_for(lambda: reliability('/right/image_rect') is not None)
        assert reliability('/left/image_rect') == 'BEST_EFFORT'
        assert reliability('/right/image_rect') == 'RELIABLE'
        [publisher] = [e for e in client.get_publishers_info_by_topic('/keypoint_pairs')
                       if e.node_name == NODE_NAME]
        assert publisher.qos_profile.reliability.name == 'RELIABLE'
        # A best-effort publisher matches the overridden subscription only.
        assert pipeline.image_pubs['left'].get_subscription_count() == 1
        assert pipeline.image_pubs['right'].get_subscription_count() == 0
    finally:
        pipeline.close()


def test_three_cameras_publish_keypoint_tracks():
    # The top camera sits above the pair's midpoint: its base to the left
    # camera points down and right in the image.
    cameras = ('left', 'right', 'top')
    pipeline = Pipeline(rig_parameters(BASELINE_M, cameras, extra={'max_features': 500}),
                        cameras=cameras)
    focal, depth = 500.0, 10.0
    # A fronto-parallel textured plane at 10 m: shifts are focal * base / depth.
    shift_right = focal * BASELINE_M / depth
    top = shifted(LEFT, -focal * BASELINE_M / 2 / depth, focal * BASELINE_M / depth)
    right = shifted(LEFT, -shift_right)
    try:
        images = {'left': LEFT, 'right': right, 'top': top}
        [pairs] = pipeline.send_images(images, 40, encoding='mono8')
        assert pipeline.matcher.counts()['tracks_skipped.no_camera_info'] == 1
        infos = {name: camera_info(320, 240, focal, (160.0, 120.0)) for name in cameras}
        assert pipeline.send_camera_info(infos, lambda: all(
            v is not None for v in pipeline.matcher.matching.principal_points.values()))
        before = pipeline.count('keypoint_tracks')
        pipeline.send_images(images, 41, encoding='mono8')
        assert pipeline.wait_for(lambda: pipeline.count('keypoint_tracks') > before)
        msg = pipeline.received['keypoint_tracks'][-1]
        # A frame without features gives empty pairs and empty tracks, no error.
        flat = np.full((240, 320), 128, np.uint8)
        pipeline.send_images({name: flat for name in cameras}, 42, encoding='mono8')
        assert pipeline.wait_for(lambda: pipeline.count('keypoint_tracks') > before + 1)
        assert pipeline.received['keypoint_tracks'][-1].width == 0
        assert 'dropped.internal_error' not in pipeline.matcher.counts()
    finally:
        pipeline.close()
    names = ['u_left', 'v_left', 'u_right', 'v_right', 'u_top', 'v_top']
    assert [f.name for f in msg.fields] == names
    tracks = read_float_fields(msg, names)
    seen_top = np.isfinite(tracks[:, 4])
    seen_right = np.isfinite(tracks[:, 2])
    assert seen_top.sum() > 100 and seen_right.sum() > 100 and (seen_top & seen_right).sum() > 50
    np.testing.assert_allclose(np.median(tracks[seen_top, 0:2] - tracks[seen_top, 4:6], axis=0),
                               [focal * BASELINE_M / 2 / depth, -focal * BASELINE_M / depth],
                               atol=0.5)
    assert not msg.is_dense       # NaN where a camera did not see the feature


def test_a_set_parameters_request_is_judged_as_one_change(pipeline):
    from rcl_interfaces.srv import SetParameters
    client = pipeline.client.create_client(SetParameters, f'/{NODE_NAME}/set_parameters')
    assert client.wait_for_service(timeout_sec=HANG_GUARD_S)

    def call(parameters):
        future = client.call_async(SetParameters.Request(
            parameters=[p.to_parameter_msg() for p in parameters]))
        assert pipeline.wait_for(future.done, 10.0)
        return future.result().results
    # One by one, min_disparity_px 300 is above the old max (256): refused.
    # As one request, as the triangulation node takes it, the pair is consistent.
    results = call([Parameter('min_disparity_px', value=300.0),
                    Parameter('max_disparity_px', value=400.0)])
    assert [r.successful for r in results] == [True, True]
    matcher = pipeline.matcher.config.matcher
    assert (matcher.min_disparity_px, matcher.max_disparity_px) == (300.0, 400.0)
    # An integer where a float is declared, as ros2 param set sends one.
    [result] = call([Parameter('max_row_difference_px', value=2)])
    assert result.successful
    assert pipeline.matcher.get_parameter('max_row_difference_px').value == 2.0
    # A request that is wrong as a whole falls back to one by one.
    results = call([Parameter('ratio', value=0.5), Parameter('detector', value='surf')])
    assert [r.successful for r in results] == [True, False]
    assert pipeline.matcher.config.matcher.ratio == 0.5
    pipeline.client.destroy_client(client)


def test_integers_for_floats_are_accepted_and_a_type_mistake_is_one_line(tmp_path):
    import subprocess
    import sys

    import yaml
    from stereo_normal_ros.ros.parameter_file import load_node_parameters
    matcher = load_node_parameters(CONFIG_DIR / 'stereo_normal.yaml', NODE_NAME)
    # Integers where floats are meant: what a hand-written params file says.
    matcher['max_disparity_px'] = 200
    for camera, position in {'left': [1, 1, 1], 'right': [1, -1, 1], 'top': [1, 0, 2]}.items():
        matcher['cameras'][camera]['position'] = position
    good = tmp_path / 'integers.yaml'
    good.write_text(yaml.safe_dump({NODE_NAME: {'ros__parameters': matcher}}))
    code = ('import sys, rclpy; from stereo_normal_ros.ros.matcher_node import MatcherNode; '
            'rclpy.init(args=sys.argv); node = MatcherNode(); '
            "print(node.get_parameter('max_disparity_px').value, "
            "node.get_parameter('cameras.left.position').value); node.destroy_node()")
    result = subprocess.run([sys.executable, '-c', code, '--ros-args', '--params-file',
                             str(good)], capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert result.returncode == 0, result.stderr
    assert '200.0 [1.0, 1.0, 1.0]' in result.stdout
    matcher['ratio'] = 'high'
    bad = tmp_path / 'typo.yaml'
    bad.write_text(yaml.safe_dump({NODE_NAME: {'ros__parameters': matcher}}))
    result = subprocess.run(
        [sys.executable, '-m', 'stereo_normal_ros.ros.matcher_node', '--ros-args',
         '--params-file', str(bad)], capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert result.returncode == 1
    assert 'Traceback' not in result.stderr
    assert "parameter ratio must be a number, got 'high' (a string)" in result.stderr


def _matcher_status(pipeline, seen):
    """Publish the matcher's /diagnostics now; return its status as ``seen`` receives it."""
    del seen[:]
    assert pipeline.wait_for(
        lambda: pipeline.matcher._diagnostics_pub.get_subscription_count() > 0)
    pipeline.matcher.publish_diagnostics()
    assert pipeline.wait_for(lambda: any(s.name == NODE_NAME for msg in seen for s in msg.status))
    return next(s for msg in seen for s in msg.status if s.name == NODE_NAME)


@pytest.mark.parametrize('right_fx, right_tx, expected', [
    (700.0, BASELINE_M, None),
    (700.0, 0.15, 'camera info baseline |(Tx, Ty)| = 0.1500 m (-P[0,3]/P[0,0], -P[1,3]/P[1,1] '
                  'of right) disagrees with the configured centres (0.1200 m apart) by more '
                  'than baseline_tolerance_m 0.005'),
    (710.0, BASELINE_M, 'focal lengths differ, left fx = 700 px, right fx = 710 px (relative '
                        'difference 0.0141 > focal_length_tolerance 0.001)'),
])
def test_camera_info_that_disagrees_with_the_rig_turns_the_status_warn(
        right_fx, right_tx, expected):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    # The diagnostics timer never fires in the test: its statuses are the ones asked for.
    pipeline = Pipeline(rig_parameters(BASELINE_M, extra={'max_features': 500,
                                                          'diagnostics_period_s': 3600.0}))
    try:
        seen = []
        pipeline.client.create_subscription(DiagnosticArray, '/diagnostics', seen.append, 10)
        matching = pipeline.matcher.matching
        infos = {'left': camera_info(320, 240, 700.0, (160.0, 120.0)),
                 'right': camera_info(320, 240, right_fx, (160.0, 120.0), tx_m=right_tx)}

        def taken(infos):
            models = matching.models
            return all(models[name] is not None
                       and models[name].focal_length_px == info.p[0]
                       and models[name].baseline_m == -info.p[3] / info.p[0]
                       for name, info in infos.items())
        assert pipeline.send_camera_info(infos, lambda: taken(infos))
        status = _matcher_status(pipeline, seen)
        if expected is None:
            assert status.level == DiagnosticStatus.OK, status.message
            assert 'camera info' not in status.message and 'differ' not in status.message
        else:
            assert status.level == DiagnosticStatus.WARN
            assert expected in status.message, status.message
            # The matcher goes on matching.
            [out] = pipeline.send_images({'left': LEFT, 'right': RIGHT}, 40, encoding='mono8')
            assert out.width > 100
            # Camera info that agrees again: OK again.
            agreeing = dict(infos, right=camera_info(320, 240, 700.0, (160.0, 120.0),
                                                     tx_m=BASELINE_M))
            assert pipeline.send_camera_info(agreeing, lambda: taken(agreeing))
            again = _matcher_status(pipeline, seen)
            assert again.level == DiagnosticStatus.OK, again.message
            assert expected not in again.message
    finally:
        pipeline.close()
