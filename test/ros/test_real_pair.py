# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
A real stereo pair with ground truth through the nodes over localhost DDS.

Middlebury 2014 Motorcycle (scikit-image's copy, 741 x 500 px, 1/4 of the
published resolution; see :mod:`stereo_normal_ros.tools.real_pair`).

What the ground truth allows: its disparities are subpixel-accurate (the
dataset's structured-light ground truth is refined to a fraction of a pixel
at full size; taking 0.2 px there, 0.05 px at this scale), and they are the
mean of 4 x 4 full-size pixels, which mixes foreground and background at
depth edges: points whose 3 x 3 ground-truth neighbourhood spans more than 1 px of
disparity, or lacks ground truth, are not judged. A match is *correct* when
its disparity is within 1 px of the ground truth (4 px at full size).

The bound on the median relative depth error of correct matches: depth is
``B f / (d + doffs)`` and ``d + doffs`` is at least 36.8 px in this scene
(the farthest point, vmin / 4 + doffs), so a median disparity error of
0.3 px (what subpixel refinement of keypoints should reach) plus 0.05 px of
ground truth is at most 0.95 % of depth: the median must be below 1 %.
"""

import importlib.resources

import cv2
import numpy as np
from pipeline_harness import camera_info, Pipeline, rig_parameters
import pytest
from stereo_normal_ros.ros.matcher_node import PAIR_FIELDS
from stereo_normal_ros.ros.pointcloud import read_float_fields
from stereo_normal_ros.ros.triangulation_node import POINT_FIELDS
from stereo_normal_ros.tools.real_pair import ground_truth_at, load_motorcycle

MAX_MEDIAN_RELATIVE_ERROR = 0.01
MIN_CORRECT = 300
# The triangulation node's validation (epipolar error, range) cannot see a
# wrong match along the row: the matcher's ratio test, cross-check and
# correlation must keep such matches rare among the valid points.
MAX_WRONG_SHARE = 0.10
CORRECT_PX = 1.0


@pytest.fixture(scope='module')
def pair():
    return load_motorcycle()


def _infos(pair):
    calibration = pair.calibration
    height, width = pair.disparity_px.shape
    return {'left': camera_info(width, height, calibration.focal_length_px,
                                calibration.principal_point_left_px),
            'right': camera_info(width, height, calibration.focal_length_px,
                                 calibration.principal_point_right_px,
                                 tx_m=calibration.baseline_m)}


def _judge(pair, uv_left, uv_right, points):
    """Return (correct mask, judged mask, relative depth error) of triangulated pairs."""
    truth = ground_truth_at(pair, uv_left)
    judged = np.isfinite(truth) & np.all(np.isfinite(points[:, :3]), axis=1)
    estimated = uv_left[:, 0] - uv_right[:, 0]
    correct = judged & (np.abs(estimated - truth) <= CORRECT_PX)
    depth_truth = pair.calibration.depth_m(truth)
    with np.errstate(invalid='ignore'):
        relative = np.abs(points[:, 0] - depth_truth) / depth_truth
    return correct, judged, relative


def test_the_pair_loads_offline_with_its_calibration(pair):
    # Shipped inside the installed wheel: nothing to download.
    data = importlib.resources.files('skimage') / 'data'
    for name in ('motorcycle_left.png', 'motorcycle_right.png', 'motorcycle_disp.npz'):
        assert (data / name).is_file(), name
    assert pair.left.shape == (500, 741, 3) and pair.right.shape == (500, 741, 3)
    assert pair.disparity_px.shape == (500, 741)
    known = np.isfinite(pair.disparity_px)
    assert 0.9 < known.mean() < 0.95
    # The published range at full size is 23..245 px: a quarter of it here.
    assert 23 / 4 <= np.nanmin(pair.disparity_px) and np.nanmax(pair.disparity_px) <= 245 / 4
    assert pair.calibration.doffs_px == pytest.approx(124.343 / 4)
    assert pair.calibration.depth_m(23 / 4) == pytest.approx(0.193001 * 3979.911 / (23 + 124.343))


def _run_pipeline(pair, triangulation=True):
    params = rig_parameters(pair.calibration.baseline_m, extra={'max_disparity_px': 80.0})
    pipeline = Pipeline(params, params if triangulation else None)
    return pipeline


def _through_both_nodes(pipeline, pair):
    """Send the pair's camera info, then its images; return (keypoint_pairs, points)."""
    assert pipeline.send_camera_info(
        _infos(pair), lambda: pipeline.triangulation.pairs.pair is not None)
    [pairs_msg] = pipeline.send_images({'left': pair.left, 'right': pair.right},
                                       stamp_ns=10 ** 9)
    assert pipeline.wait_for(lambda: pipeline.count('points') == 1)
    [points_msg] = pipeline.received['points']
    return pairs_msg, points_msg


def test_images_to_points_through_both_nodes_match_the_ground_truth(pair):
    pipeline = _run_pipeline(pair)
    try:
        pairs_msg, points_msg = _through_both_nodes(pipeline, pair)
        counts = pipeline.matcher.counts()
    finally:
        pipeline.close()
    assert [f.name for f in pairs_msg.fields] == list(PAIR_FIELDS)
    assert points_msg.header.stamp == pairs_msg.header.stamp
    assert points_msg.width == pairs_msg.width
    columns = read_float_fields(pairs_msg, PAIR_FIELDS)
    points = read_float_fields(points_msg, POINT_FIELDS)
    uv_left, uv_right = columns[:, 0:2], columns[:, 2:4]
    correct, judged, relative = _judge(pair, uv_left, uv_right, points)
    wrong = judged & ~correct
    share_wrong = wrong.sum() / judged.sum()
    median = float(np.median(relative[correct]))
    print(f'matcher + triangulation: {len(columns)} pairs, {judged.sum()} valid and judged, '
          f'{correct.sum()} correct, wrong share {share_wrong:.1%}, median relative depth '
          f'error {median:.3%}; matcher counts {counts}')
    assert correct.sum() >= MIN_CORRECT
    assert median < MAX_MEDIAN_RELATIVE_ERROR
    assert share_wrong < MAX_WRONG_SHARE
    # The score and ratio fields are what the matcher promised: distances, ratios < 0.8.
    assert np.all(columns[:, 4] >= 0) and np.all(columns[:, 5] < 0.8)
    assert counts['frames_published'] == 1 and counts['frames_without_partner'] == 0


def test_plain_opencv_matches_through_the_triangulation_node_match_the_ground_truth(pair):
    """The node alone, on matches no code of this package made."""
    gray = [cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) for image in (pair.left, pair.right)]
    orb = cv2.ORB_create(nfeatures=3000)
    (kp_left, desc_left), (kp_right, desc_right) = (orb.detectAndCompute(g, None) for g in gray)
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(desc_left, desc_right)
    uv_left = cv2.KeyPoint_convert([kp_left[m.queryIdx] for m in matches]).astype(np.float64)
    uv_right = cv2.KeyPoint_convert([kp_right[m.trainIdx] for m in matches]).astype(np.float64)
    # Keep plausible rectified matches only, then let the truth pick the correct ones.
    rows = np.abs(uv_left[:, 1] - uv_right[:, 1]) <= 0.5
    uv_left, uv_right = uv_left[rows], uv_right[rows]
    params = rig_parameters(pair.calibration.baseline_m)
    pipeline = Pipeline(None, params)
    try:
        assert pipeline.send_camera_info(
            _infos(pair), lambda: pipeline.triangulation.pairs.pair is not None)
        from ros_harness import keypoint_cloud
        pipeline.wait_for_subscribers(pipeline.pairs_pub)
        pipeline.pairs_pub.publish(keypoint_cloud(uv_left, uv_right, stamp_ns=7))
        assert pipeline.wait_for(lambda: pipeline.count('points') == 1)
        points = read_float_fields(pipeline.received['points'][0], POINT_FIELDS)
    finally:
        pipeline.close()
    correct, judged, relative = _judge(pair, uv_left, uv_right, points)
    median = float(np.median(relative[correct]))
    print(f'OpenCV matches + triangulation: {len(uv_left)} pairs, {correct.sum()} correct, '
          f'median relative depth error {median:.3%}')
    # ORB keypoints without refinement are quantised to whole pixels (to 1.2^k
    # px at pyramid level k): allow twice the refined bound.
    assert correct.sum() >= MIN_CORRECT
    assert median < 2 * MAX_MEDIAN_RELATIVE_ERROR
    # Where the disparity is exact, so is the depth: the node is (18) on these pixels.
    exact = judged & (np.abs(uv_left[:, 0] - uv_right[:, 0]
                             - ground_truth_at(pair, uv_left)) < 0.05)
    assert exact.sum() >= 10
    assert np.median(relative[exact]) < 0.002
