# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Real camera streams into the matcher over localhost DDS, on the real pair.

Compressed images (JPEG, PNG; colour and mono), raw images rectified by the
node with their camera info, cameras stamped a few milliseconds apart, a
camera faster than the matcher, and unreadable payloads.
"""

import threading
import time

import cv2
import numpy as np
from pipeline_harness import header, Pipeline, rig_parameters
import pytest
from raw_camera import raw_camera_info, raw_image, rotation
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CompressedImage, PointCloud2
from stereo_normal_ros.ros.images import array_to_image
from stereo_normal_ros.ros.matcher_node import PAIR_FIELDS
from stereo_normal_ros.ros.pointcloud import read_float_fields
from stereo_normal_ros.ros.triangulation_node import POINT_FIELDS
from stereo_normal_ros.tools.real_pair import load_motorcycle

from test_compressed import bad_payloads
from test_real_pair import _infos, _judge, MAX_MEDIAN_RELATIVE_ERROR, MAX_WRONG_SHARE, \
    MIN_CORRECT
from waiting import HANG_GUARD_S

#: The rectified run and the raw run's median depth errors differ by at most this.
RECTIFY_TOLERANCE = 0.001


@pytest.fixture(scope='module')
def pair():
    return load_motorcycle()


def _parameters(pair, **extra):
    return rig_parameters(pair.calibration.baseline_m,
                          extra={'max_disparity_px': 80.0, **extra})


def _through_both(pipeline, images, stamp_ns):
    """Send one frame; return (pairs columns, points) of its stamp."""
    before = pipeline.count('points')
    [pairs_msg] = pipeline.send_images(images, stamp_ns)
    assert pipeline.wait_for(lambda: pipeline.count('points') > before)
    points_msg = pipeline.received['points'][before]
    assert points_msg.header.stamp == pairs_msg.header.stamp
    assert [f.name for f in pairs_msg.fields] == list(PAIR_FIELDS)
    return read_float_fields(pairs_msg, PAIR_FIELDS), read_float_fields(points_msg, POINT_FIELDS)


def _accuracy(pair, columns, points):
    correct, judged, relative = _judge(pair, columns[:, 0:2], columns[:, 2:4], points)
    return int(correct.sum()), float((judged & ~correct).sum() / judged.sum()), \
        float(np.median(relative[correct]))


def _compressed(image, codec, colour, quality=90):
    if colour:
        pixels, source = cv2.cvtColor(image, cv2.COLOR_RGB2BGR), 'bgr8'
        fmt = f'{source}; {codec} compressed bgr8'
    else:
        pixels = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        fmt = f'mono8; {codec} compressed' + (' mono8' if codec == 'jpeg' else '')
    options = [cv2.IMWRITE_JPEG_QUALITY, quality] if codec == 'jpeg' else []
    ok, data = cv2.imencode('.jpg' if codec == 'jpeg' else '.png', pixels, options)
    assert ok
    return CompressedImage(format=fmt, data=data.tobytes())


def _stamped(msg, stamp_ns, frame_id):
    msg.header = header(stamp_ns, frame_id)
    return msg


def test_jpeg_and_png_in_colour_and_mono_through_both_nodes_match_the_ground_truth(pair):
    params = _parameters(pair, image_transport='compressed')
    pipeline = Pipeline(params, params, image_topic='image_rect/compressed',
                        image_type=CompressedImage)
    try:
        assert pipeline.send_camera_info(
            _infos(pair), lambda: pipeline.triangulation.pairs.pair is not None)
        results = {}
        for stamp, (codec, colour) in enumerate(
                [('jpeg', True), ('jpeg', False), ('png', True), ('png', False)], start=1):
            images = {name: _stamped(_compressed(image, codec, colour), stamp, f'{name}_optical')
                      for name, image in (('left', pair.left), ('right', pair.right))}
            results[codec, colour] = _accuracy(pair, *_through_both(pipeline, images, stamp))
        counts = pipeline.matcher.counts()
    finally:
        pipeline.close()
    print(f'compressed (correct, wrong share, median depth error): {results}')
    for key, (correct, wrong, median) in results.items():
        assert correct >= MIN_CORRECT, key
        assert median < MAX_MEDIAN_RELATIVE_ERROR, key
        assert wrong < MAX_WRONG_SHARE, key
    assert counts['frames_published'] == 4
    assert not any(k.startswith('dropped.') for k in counts), counts


def test_every_bad_payload_is_dropped_by_reason_then_a_good_frame_is_answered(pair):
    params = _parameters(pair, image_transport='compressed')
    pipeline = Pipeline(params, image_topic='image_rect/compressed',
                        image_type=CompressedImage)
    try:
        good = _compressed(pair.right, 'jpeg', True)
        for stamp, (kind, bad) in enumerate(bad_payloads().items(), start=1):
            before = pipeline.matcher.counts().get('dropped.bad_compressed_image', 0)
            pipeline.send_images({'left': _stamped(bad, stamp, 'left_optical'),
                                  'right': _stamped(good, stamp, 'right_optical')},
                                 stamp, expect=None, timeout=0.0)
            assert pipeline.wait_for(lambda: pipeline.matcher.counts().get(
                'dropped.bad_compressed_image', 0) == before + 1), kind
        counts = pipeline.matcher.counts()
        assert counts.get('frames_published', 0) == 0
        assert 'dropped.internal_error' not in counts
        left = _stamped(_compressed(pair.left, 'png', False), 100, 'left_optical')
        [out] = pipeline.send_images({'left': left, 'right': _stamped(good, 100, 'r')}, 100)
        assert out.header.stamp.nanosec == 100 and out.width >= MIN_CORRECT
    finally:
        pipeline.close()


def _raw_infos(pair):
    """Return the raw cameras' infos: a known plumb_bob and small rectifying rotations."""
    infos = _infos(pair)
    height, width = pair.disparity_px.shape
    return {'left': raw_camera_info(width, height, infos['left'].p,
                                    rotation_matrix=rotation(0.4, (1.0, -1.0, 0.5))),
            'right': raw_camera_info(width, height, infos['right'].p,
                                     distortion=(-0.04, 0.01, -0.0006, 0.0004, 0.0),
                                     rotation_matrix=rotation(0.3, (-0.5, 1.0, 1.0)))}


def test_raw_images_rectified_by_the_node_are_as_accurate_as_rectified_input(pair):
    params = _parameters(pair)
    pipeline = Pipeline(params, params)
    try:
        assert pipeline.send_camera_info(
            _infos(pair), lambda: pipeline.triangulation.pairs.pair is not None)
        rectified = _accuracy(pair, *_through_both(
            pipeline, {'left': pair.left, 'right': pair.right}, 1))
    finally:
        pipeline.close()
    infos = _raw_infos(pair)
    raw = {name: raw_image(image, infos[name])
           for name, image in (('left', pair.left), ('right', pair.right))}
    params = _parameters(pair, rectify=True)
    pipeline = Pipeline(params, params, image_topic='image_raw')
    try:
        # Before camera info: dropped, by reason.
        pipeline.send_images(raw, 1, expect=None, timeout=0.0)
        assert pipeline.wait_for(
            lambda: pipeline.matcher.counts().get('dropped.no_camera_info', 0) == 1)
        assert pipeline.send_camera_info(
            infos, lambda: pipeline.triangulation.pairs.pair is not None and all(
                r.maps is not None for r in pipeline.matcher.matching.rectifiers.values()))
        from_raw = _accuracy(pair, *_through_both(pipeline, raw, 2))
        builds = [r.builds for r in pipeline.matcher.matching.rectifiers.values()]
    finally:
        pipeline.close()
    print(f'(correct, wrong share, median depth error): rectified input {rectified}, '
          f'raw rectified by the node {from_raw}')
    assert from_raw[0] >= MIN_CORRECT and from_raw[1] < MAX_WRONG_SHARE
    assert abs(from_raw[2] - rectified[2]) <= RECTIFY_TOLERANCE
    assert builds == [1, 1]     # camera info came many times; the maps were built once


def _mono(pair):
    return [cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) for image in (pair.left, pair.right)]


def _offset_frames(pipeline, pair, frames, offset_ns, expect):
    left, right = _mono(pair)
    outputs = []
    for k in range(frames):
        stamp = (k + 1) * 33_000_000
        msgs = {'left': array_to_image(left, 'mono8', header(stamp, 'left_optical')),
                'right': array_to_image(right, 'mono8', header(stamp + offset_ns, 'r'))}
        outputs += pipeline.send_images(msgs, stamp, expect='keypoint_pairs' if expect else None,
                                        timeout=HANG_GUARD_S if expect else 0.0)
    return outputs


def test_right_stamps_5_ms_late_pair_within_a_10_ms_tolerance_and_not_with_none(pair):
    frames = 5
    pipeline = Pipeline(_parameters(pair, sync_tolerance_s=0.010))
    try:
        outputs = _offset_frames(pipeline, pair, frames, 5_000_000, expect=True)
        report = pipeline.matcher.matching.report().values
    finally:
        pipeline.close()
    # Every frame answered, with the first camera's stamp.
    assert [o.header.stamp.nanosec for o in outputs] == [(k + 1) * 33_000_000
                                                         for k in range(frames)]
    assert all(o.width >= MIN_CORRECT for o in outputs)
    assert report['stamp_difference_ms.mean'] == 5.0
    assert report['stamp_difference_ms.max'] == 5.0
    pipeline = Pipeline(_parameters(pair))
    try:
        _offset_frames(pipeline, pair, frames, 5_000_000, expect=False)
        assert pipeline.wait_for(
            lambda: pipeline.matcher.counts().get('images_received', 0) == 2 * frames)
        assert pipeline.matcher.matching.worker.idle(10.0)
        counts = pipeline.matcher.counts()
        pending = pipeline.matcher.matching.sync.pending
        # What the pairing state says (for the silent-stall diagnostics).
        stamps = dict(pipeline.matcher.matching.stream.last_stamps)
    finally:
        pipeline.close()
    assert counts.get('frames_published', 0) == 0 and pipeline.count('keypoint_pairs') == 0
    assert counts.get('frame_sets', 0) == 0 and pending == 2 * frames   # none pairs
    assert stamps['right'] - stamps['left'] == 5_000_000


def test_a_camera_faster_than_the_matcher_is_skipped_with_a_constant_age(pair):
    left, right = _mono(pair)
    # The node's own /diagnostics would take the stream's figures every
    # second: the period read here is the test's, from report() to report().
    pipeline = Pipeline(_parameters(pair, diagnostics_period_s=3600.0), image_qos=QoSProfile(
        depth=5, reliability=ReliabilityPolicy.RELIABLE))
    arrivals = []
    lock = threading.Lock()

    def on_pairs(msg):
        with lock:
            stamp = msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec
            arrivals.append((time.time_ns() - stamp, time.monotonic()))

    try:
        messages = {name: array_to_image(image, 'mono8', header(0, f'{name}_optical'))
                    for name, image in (('left', left), ('right', right))}
        # The matcher's own frame time, here: frames one at a time.
        frame_ns = []
        for _ in range(5):
            stamp = time.time_ns()
            for msg in messages.values():
                msg.header = header(stamp, msg.header.frame_id)
            started = time.monotonic_ns()
            assert pipeline.send_images(messages, 0)
            frame_ns.append(time.monotonic_ns() - started)
        frame_s = float(np.median(frame_ns)) * 1e-9
        pipeline.client.create_subscription(
            PointCloud2, 'keypoint_pairs', on_pairs,
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        assert pipeline.wait_for(lambda: pipeline.matcher._pairs_pub.get_subscription_count() >= 2)
        # 60 Hz, or twice the matcher's rate if that is faster.
        period = min(1.0 / 60.0, frame_s / 2.0)
        frames = max(90, int(round(3.0 / period)))
        before = pipeline.matcher.counts()
        pipeline.matcher.matching.report()      # a new diagnostics period
        next_at = time.monotonic()
        for _ in range(frames):
            stamp = time.time_ns()
            for msg in messages.values():
                msg.header = header(stamp, msg.header.frame_id)
                pipeline.image_pubs['left' if msg is messages['left'] else 'right'].publish(msg)
            next_at += period
            time.sleep(max(0.0, next_at - time.monotonic()))
        # Every image taken (the executor may still be taking the last ones)
        # and matched: the counts hold still for a second with nothing waiting.
        last = {'counts': None, 'since': time.monotonic()}

        def settled():
            counts = pipeline.matcher.counts()
            now = (counts['images_received'], counts['frames_published'])
            if now != last['counts'] or not pipeline.matcher.matching.worker.idle(0.0):
                last.update(counts=now, since=time.monotonic())
            return time.monotonic() - last['since'] >= 1.0
        assert pipeline.wait_for(settled)
        report = pipeline.matcher.matching.report().values
        counts = pipeline.matcher.counts()
        published = counts['frames_published'] - before['frames_published']
        skipped = counts.get('frames_skipped', 0) - before.get('frames_skipped', 0)
        sets = counts['frame_sets'] - before['frame_sets']

        def arrived():
            with lock:
                return len(arrivals) >= published
        assert pipeline.wait_for(arrived)
    finally:
        pipeline.close()
    with lock:
        ages = np.asarray([age for age, _ in arrivals], dtype=np.float64) * 1e-9
        # The matcher's frame time under this load: the interval of its outputs.
        busy_s = float(np.median(np.diff([at for _, at in arrivals])))
    print(f'frame time {frame_s * 1e3:.1f} ms alone, {busy_s * 1e3:.1f} ms in the stream, '
          f'camera period {period * 1e3:.1f} ms, '
          f'{frames} frames sent, {published} published, {counts.get("frames_skipped")} '
          f'skipped; ages ms: median {np.median(ages) * 1e3:.1f}, max {ages.max() * 1e3:.1f}; '
          f'diagnostics {report}')
    assert skipped > 0 and len(ages) == published >= 1
    # Never behind the camera: every complete set was matched or replaced by a
    # newer one while the matcher was busy; none waited in a queue. (The ages
    # themselves depend on the machine's load and on Fast DDS's repairs of
    # large images: bench-matcher measures them.)
    assert sets == published + skipped
    assert report['age_ms.median'] > 0 and report['age_ms.max'] >= report['age_ms.median']
    assert report['input_rate_hz.left'] > report['output_rate_hz'] > 0
