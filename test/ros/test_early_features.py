# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""An image's front half starts as it arrives: the same pairs, the settings of the frame."""

from concurrent.futures import ThreadPoolExecutor
import threading

import numpy as np
import pytest
from ros_harness import camera_info, CONFIG
from std_msgs.msg import Header

from stereo_normal_ros.ros.early_features import EarlyFeatures, KEPT_PER_CAMERA
from stereo_normal_ros.ros.frame_matching import FrameMatcher
from stereo_normal_ros.ros.frame_worker import NewestWorker
from stereo_normal_ros.ros.images import array_to_image
from stereo_normal_ros.ros.matcher_config import matcher_config_from_parameters, NODE_NAME
from stereo_normal_ros.ros.parameter_file import flat_parameters, load_node_parameters
from stereo_normal_ros.ros.reporting import Reporter
from waiting import HANG_GUARD_S

NAMES = ('left', 'right', 'top')


class _Logger:
    def info(self, text):
        pass

    warn = error = info


def _images(seed=0, height=240, width=320):
    rng = np.random.default_rng(seed)
    texture = rng.integers(0, 256, (height, width + 24), dtype=np.uint8)
    left = np.ascontiguousarray(texture[:, 12:332])
    right = np.ascontiguousarray(texture[:, 18:338])     # disparity 6 px
    return {'left': left, 'right': right, 'top': np.ascontiguousarray(np.roll(left, 6, 0))}


def _values(**changes):
    values = flat_parameters(load_node_parameters(CONFIG, NODE_NAME))
    values.update(changes)
    return values


def _matcher(**changes):
    published, tracks = [], []
    matcher = FrameMatcher(NAMES, matcher_config_from_parameters(_values(**changes)), 10,
                           Reporter(_Logger(), drop_noun='frame'), published.append,
                           tracks.append)
    for camera in NAMES:
        matcher.on_camera_info(camera_info(0.12 if camera == 'right' else 0.0), camera)
    return matcher, published, tracks


def _send(matcher, camera, image, sec):
    header = Header(frame_id=camera)
    header.stamp.sec = sec
    matcher.on_image(array_to_image(image, 'mono8', header), camera)


def _run(matcher, frames, between=None):
    """Send every camera's image of each frame, the set's last one after ``between()``."""
    images = _images()
    for sec in range(1, frames + 1):
        for camera in NAMES[:-1]:
            _send(matcher, camera, images[camera], sec)
        if between is not None:
            between()
        _send(matcher, NAMES[-1], images[NAMES[-1]], sec)
        assert matcher.worker.idle(HANG_GUARD_S)


def _bytes(clouds):
    return [bytes(cloud.data) for cloud in clouds]


def test_early_front_halves_give_the_pairs_and_tracks_of_a_late_start(monkeypatch):
    early, early_pairs, early_tracks = _matcher()
    try:
        _run(early, 3)
        assert early._last['cameras_started_early'] == 3
        assert early._early.used == 9
    finally:
        early.shut_down()
    # A busy worker starts nothing early: every front half in the frame's own turn.
    monkeypatch.setattr(NewestWorker, 'idle_now', property(lambda self: False))
    late, late_pairs, late_tracks = _matcher()
    try:
        _run(late, 3)
        assert late._early.started == 0 and late._last['cameras_started_early'] == 0
    finally:
        late.shut_down()
    assert len(early_pairs) == 3 and len(early_tracks) == 3
    assert min(cloud.width for cloud in early_pairs) > 50
    assert _bytes(early_pairs) == _bytes(late_pairs)
    assert _bytes(early_tracks) == _bytes(late_tracks)


def test_a_parameter_change_before_the_set_completes_drops_the_early_results():
    changed = matcher_config_from_parameters(_values(max_features=300))
    matcher, pairs, _ = _matcher()
    try:
        # left and right started early with the old settings; top after the change.
        _run(matcher, 1, between=lambda: matcher.set_config(changed))
        assert matcher._last['cameras_started_early'] == 1
    finally:
        matcher.shut_down()
    reference, reference_pairs, _ = _matcher(max_features=300)
    try:
        _run(reference, 1)
    finally:
        reference.shut_down()
    assert pairs[0].width <= 300
    assert _bytes(pairs) == _bytes(reference_pairs)


def test_only_the_newest_results_of_a_camera_are_kept_and_taken_once():
    with ThreadPoolExecutor(1) as pool:
        gate = threading.Event()
        early = EarlyFeatures(pool, lambda camera, msg, token: (gate.wait(HANG_GUARD_S), msg)[1])
        token = object()
        for stamp in range(1, 5):
            early.start('left', stamp, f'image {stamp}', token)
        early.start('right', 4, 'right image', token)
        gate.set()
        # Only the newest KEPT_PER_CAMERA of left are still there.
        assert KEPT_PER_CAMERA == 2
        assert early.take('left', 1, token) is None
        assert early.take('left', 2, token) is None
        assert early.take('left', 4, token).result(HANG_GUARD_S) == 'image 4'
        # Taking 4 dropped 3, and a result is taken once.
        assert early.take('left', 3, token) is None
        assert early.take('left', 4, token) is None
        # Other settings: not used.
        assert early.take('right', 4, object()) is None
        assert early.started == 5 and early.used == 1


def test_a_shut_down_pool_starts_nothing_and_clear_drops_everything():
    pool = ThreadPoolExecutor(1)
    early = EarlyFeatures(pool, lambda camera, msg, token: msg)
    token = object()
    early.start('left', 1, 'image', token)
    early.clear()
    assert early.take('left', 1, token) is None
    pool.shutdown()
    early.start('left', 2, 'image', token)
    assert early.started == 1 and early.take('left', 2, token) is None


@pytest.mark.parametrize('camera', NAMES)
def test_a_bad_image_started_early_is_dropped_with_its_reason(camera):
    matcher, pairs, _ = _matcher()
    images = _images()
    try:
        for each in NAMES:
            image = images[each]
            if each == camera:
                image = np.ascontiguousarray(image[:, :200])   # not the camera info's size
            _send(matcher, each, image, 1)
        assert matcher.worker.idle(HANG_GUARD_S)
        assert pairs == []
        assert matcher.counts().get('dropped.mismatched_size', 0) == 1
    finally:
        matcher.shut_down()


def _pair_matcher(**changes):
    published = []
    matcher = FrameMatcher(NAMES[:2], matcher_config_from_parameters(
        _values(camera_names=list(NAMES[:2]), **changes)), 10,
        Reporter(_Logger(), drop_noun='frame'), published.append, None)
    for camera in NAMES[:2]:
        matcher.on_camera_info(camera_info(0.12 if camera == 'right' else 0.0), camera)
    return matcher, published


@pytest.mark.parametrize('detector, detected', [('row_search', ['left']),
                                                ('orb', ['left', 'right'])])
def test_a_pair_detects_the_right_image_only_where_its_matcher_uses_its_features(
        monkeypatch, detector, detected):
    from stereo_normal_ros.core.matching.matcher import StereoMatcher
    calls = []
    detect = StereoMatcher.detect

    def counted(self, gray, **kwargs):
        calls.append(self)
        return detect(self, gray, **kwargs)
    monkeypatch.setattr(StereoMatcher, 'detect', counted)
    matcher, pairs = _pair_matcher(detector=detector)
    images = _images()
    try:
        for sec in (1, 2):
            for camera in NAMES[:2]:
                _send(matcher, camera, images[camera], sec)
            assert matcher.worker.idle(HANG_GUARD_S)
        assert matcher._last['cameras_started_early'] == 2
        by_camera = {id(m): camera for camera, m in matcher._matchers.items()}
        assert sorted({by_camera[id(m)] for m in calls}) == detected
        assert len(calls) == 2 * len(detected)
        # The pairs of the matcher given both cameras' features.
        reference = StereoMatcher(matcher.config.matcher)
        expected = reference.match(images['left'], images['right'],
                                   features_a=detect(reference, images['left']),
                                   features_b=detect(reference, images['right']),
                                   direction=matcher.config.pair_direction)
    finally:
        matcher.shut_down()
    assert len(pairs) == 2 and pairs[0].width == len(expected) > 50
    uv = np.frombuffer(bytes(pairs[1].data), dtype=np.float32).reshape(-1, 6)[:, :4]
    np.testing.assert_array_equal(uv, np.hstack([expected.uv_a, expected.uv_b]).astype(np.float32))
