# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""No silent bad state: silent cameras, stalls and camera info that disagrees, in words."""

import collections

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
from ros_harness import camera_info, CONFIG, Harness, keypoint_cloud, LEFT, pixels, RIGHT, scene
from std_msgs.msg import Header

from stereo_normal_ros.ros.frame_matching import FrameMatcher
from stereo_normal_ros.ros.images import array_to_image
from stereo_normal_ros.ros.matcher_config import matcher_config_from_parameters, NODE_NAME
from stereo_normal_ros.ros.parameter_file import flat_parameters, load_node_parameters
from stereo_normal_ros.ros.reporting import Arrivals, OK, Progress, Reporter, WARN
from stereo_normal_ros.ros.triangulation_report import stall_texts

NAMES = ('left', 'right', 'top')


@pytest.fixture
def harness():
    h = Harness()
    yield h
    h.close()


class _Logger:
    def __init__(self):
        self.lines = []

    def info(self, text):
        self.lines.append(text)

    warn = error = info


class _Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def _texture(seed=0, height=240, width=320):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (height, width + 24), dtype=np.uint8)


def _images():
    texture = _texture()
    left = np.ascontiguousarray(texture[:, 12:332])
    right = np.ascontiguousarray(texture[:, 18:338])     # disparity 6 px
    return {'left': left, 'right': right, 'top': np.ascontiguousarray(np.roll(left, 6, 0))}


def _matcher():
    values = flat_parameters(load_node_parameters(CONFIG, NODE_NAME))
    published = collections.OrderedDict()
    tracks = []
    clock = _Clock()
    reporter = Reporter(_Logger(), drop_noun='frame')
    matcher = FrameMatcher(NAMES, matcher_config_from_parameters(values), 10, reporter,
                           lambda msg: published.setdefault(msg.header.stamp.sec, msg),
                           tracks.append)
    matcher.arrivals = Arrivals(NAMES, clock=clock)
    for camera in NAMES:
        # The shipped rig: right 12 cm from left (camera info that disagrees is a WARN).
        matcher.on_camera_info(camera_info(0.12 if camera == 'right' else 0.0), camera)
    return matcher, published, tracks, clock


def _send(matcher, camera, image, sec, nanosec=0, encoding='mono8'):
    header = Header(frame_id=camera)
    header.stamp.sec, header.stamp.nanosec = sec, nanosec
    matcher.on_image(array_to_image(image, encoding, header), camera)
    # The matcher matches in a thread of its own: one set at a time here.
    assert matcher.worker.idle(60.0)


def test_pairs_go_out_while_the_third_camera_is_silent_and_tracks_wait_for_it():
    matcher, published, tracks, clock = _matcher()
    images = _images()
    try:
        for sec in (1, 2, 3):
            for camera in ('left', 'right'):
                _send(matcher, camera, images[camera], sec)
            clock.now += 0.1
        # Each set waits for the pair's next one: 1 and 2 out, 3 waits.
        assert list(published) == [1, 2]
        assert tracks == []
        for sec in range(5, 30):
            for camera in ('left', 'right'):
                _send(matcher, camera, images[camera], sec)
            clock.now += 0.1
        report = matcher.report(2.0)
        assert report.level == WARN
        assert 'no images from top yet' in report.message
        assert 'no images from left' not in report.message
        assert list(published) == [1, 2, 3] + list(range(5, 29))
        # top comes back: full sets again, with tracks.
        for camera in NAMES:
            _send(matcher, camera, images[camera], 40)
        # 29 goes out as the pair's next set (40) completes; 40 with every camera.
        assert list(published)[-2:] == [29, 40] and len(tracks) == 1
        assert matcher.counts()['pair_only_sets'] == 28
    finally:
        matcher.shut_down()


def test_a_camera_that_stops_is_named_after_two_periods():
    matcher, published, tracks, clock = _matcher()
    images = _images()
    try:
        for sec in range(1, 6):
            for camera in NAMES:
                _send(matcher, camera, images[camera], sec)
            clock.now += 0.5
        assert matcher.report(2.0).level == OK
        for sec in range(6, 12):
            for camera in ('left', 'top'):
                _send(matcher, camera, images[camera], sec)
            clock.now += 0.5
            if sec == 8:
                matcher.report(2.0)
        report = matcher.report(2.0)
        assert report.level == WARN
        assert 'no images from right for 3.5 s' in report.message
        assert 'waiting for images of right' in report.message
    finally:
        matcher.shut_down()


def test_stamps_that_never_pair_are_explained_with_their_difference():
    matcher, published, tracks, clock = _matcher()
    images = _images()
    try:
        matcher.report(2.0)
        for step in range(4):
            _send(matcher, 'left', images['left'], 12 + step)
            _send(matcher, 'right', images['right'], 12 + step, 13_000_000)
            _send(matcher, 'top', images['top'], 12 + step)
            clock.now += 0.5
        assert not published
        report = matcher.report(2.0)
        assert report.level == WARN
        assert ('left and right images arrive but no stamps pair: last left 15.000 s, right '
                '15.013 s, difference 13 ms > sync_tolerance_s 0') in report.message
    finally:
        matcher.shut_down()


def test_frames_that_are_all_dropped_say_their_reason():
    from sensor_msgs.msg import Image
    matcher, published, tracks, clock = _matcher()
    try:
        matcher.report(2.0)
        for sec in range(3):
            for camera in NAMES:
                msg = Image(height=24, width=32, encoding='32FC1', step=128,
                            data=bytes(24 * 128))
                msg.header.stamp.sec = sec
                matcher.on_image(msg, camera)
            assert matcher.worker.idle(60.0)
            clock.now += 0.5
        report = matcher.report(2.0)
        assert report.level == WARN
        assert 'every frame is dropped: bad_encoding (' in report.message
        assert '32FC1' in report.message
    finally:
        matcher.shut_down()


def test_progress_counts_a_stall_over_the_window_only():
    progress = Progress(2)
    counts = {'in': 0, 'out': 0}
    assert not progress.update(counts, 'in', 'out')['stalled']
    counts['in'] = 5
    counts['dropped.no_rig'] = 5
    window = progress.update(counts, 'in', 'out')
    assert window['stalled'] and window['drops'] == {'no_rig': 5}
    counts['out'] = 1
    assert not progress.update(counts, 'in', 'out')['stalled']
    counts['in'] = 9
    assert not progress.update(counts, 'in', 'out')['stalled']     # out grew in the window
    counts['in'] = 12
    assert progress.update(counts, 'in', 'out')['stalled']


def test_stall_texts_name_the_drop_reason():
    windows = {'keypoint_pairs': {'stalled': True, 'drops': {'no_rig': 3}}}
    texts = stall_texts(windows, {'no_rig': 'waiting for camera info of right'})
    assert texts == ['keypoint clouds arrive but none is answered: no_rig '
                     '(waiting for camera info of right)']


def _diagnostics(harness):
    from diagnostic_msgs.msg import DiagnosticArray
    statuses = []
    harness.client.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda msg: statuses.extend(s for s in msg.status if s.name.endswith('triangulation')),
        10)
    return statuses


def test_the_triangulation_node_says_why_clouds_are_not_answered():
    harness = Harness({'diagnostics_period_s': 0.2})
    try:
        statuses = _diagnostics(harness)
        truth = scene(20)
        harness.wait_for_subscribers(harness.pairs_pub)
        text = 'keypoint clouds arrive but none is answered: no_rig (waiting for camera info'

        def warned():
            harness.pairs_pub.publish(keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT)))
            return any(text in s.message and s.level == DiagnosticStatus.WARN
                       for s in statuses)
        assert harness.wait_for(warned, 20), [s.message for s in statuses[-3:]]
    finally:
        harness.close()


def test_a_camera_info_baseline_that_disagrees_with_the_rig_turns_the_status_warn(harness):
    infos = {'left': camera_info(), 'right': camera_info(0.20), 'top': camera_info()}
    assert harness.send_camera_info(infos)
    assert harness.wait_for(lambda: harness.node.pairs.pair is not None)
    level, message = harness.node.status()
    assert level == DiagnosticStatus.WARN
    assert 'camera info baseline |(Tx, Ty)| = 0.2000 m' in message
    assert '0.1200 m apart' in message
    assert harness.send_camera_info()
    assert harness.wait_for(lambda: harness.node.status()[0] == DiagnosticStatus.OK)
