# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The matcher and its dense peers timed in interleaved rounds on the same frames.

A round times every method once, one after the other, on the same pair of
rgb8 messages and on one core (``cv2.setNumThreads(1)``): the row search
(the matcher's default), StereoBM, StereoSGBM, then the matcher's other
variants (:data:`VARIANTS`). Other work on a shared machine that comes and
goes then falls on all of them alike instead of on whichever was timed
while it ran. Each method's figure is its median over the rounds; a peer's
speed against the matcher is given both as the ratio of the medians and
as the median of the per-round ratios (the two times of a round are at most
a few hundred milliseconds apart). SGBM, several times slower than BM, runs
in :data:`SGBM_ROUNDS` rounds spread over the run. Round 0 warms every
method up (numba's kernels are compiled or loaded from their cache there)
and is not counted.

Every method searches the same disparity range: stereo_image_proc's, the
smallest multiple of 16 (at least 64) covering the pair's ground truth
scaled to the size (:func:`disparity_range_at`: 64 px at 741 x 500, 112 px
at 1280 x 720), StereoBM's and SGBM's ``numDisparities`` and the matcher's
``max_disparity_px``. A frame is both images converted from their
sensor_msgs/Image to grey and the method's work: for the matcher
detection, matching and refinement, as its node does it; for the peers the
disparity and ``reprojectImageTo3D``, as stereo_image_proc does it.
"""

import os
import time

import cv2
import numpy as np

__all__ = ['DEFAULT_VARIANT', 'SGBM_ROUNDS', 'SIZES', 'STAGES', 'VARIANTS', 'disparity_range_at',
           'images', 'interleaved_rounds', 'sgbm_rounds']

#: Frame sizes measured (width, height); None: the pair as shipped (741 x 500).
SIZES = {'real': None, '720p': (1280, 720)}
#: The matcher's variants, named as in the rows, with their settings; the default first.
VARIANTS: tuple[tuple[str, dict], ...] = (
    ('row search (default)', {}),
    ('orb, 1 level', {'detector': 'orb'}),
    ('orb, 8 levels', {'detector': 'orb', 'orb_levels': 8}),
    ('row search, no subpixel', {'subpixel': False}),
)
DEFAULT_VARIANT = VARIANTS[0][0]
#: The stages of a matcher frame, in order, as the breakdown names them.
STAGES = ('grey_conversion', 'detection', 'bucketing', 'descriptors', 'candidates',
          'distances', 'ratio_cross_check', 'refinement')
#: Rounds in which StereoSGBM is timed (at most; spread over the run).
SGBM_ROUNDS = 10


def images(size):
    """Return (left, right, calibration) of the real pair at `size` (None: as shipped)."""
    from stereo_normal_ros.tools.real_pair import Calibration, load_motorcycle
    pair = load_motorcycle()
    if size is None:
        return pair.left, pair.right, pair.calibration
    height, width = pair.left.shape[:2]
    sx, sy = size[0] / width, size[1] / height
    left, right = (cv2.resize(image, size, interpolation=cv2.INTER_LINEAR)
                   for image in (pair.left, pair.right))
    # Stretched images keep the node's square-pixel check happy with one
    # focal length: the points are not the scene's, the timing is the same.
    c = pair.calibration
    calibration = Calibration(
        focal_length_px=c.focal_length_px * sx,
        principal_point_left_px=(c.principal_point_left_px[0] * sx,
                                 c.principal_point_left_px[1] * sy),
        principal_point_right_px=(c.principal_point_right_px[0] * sx,
                                  c.principal_point_right_px[1] * sy),
        baseline_m=c.baseline_m)
    return left, right, calibration


def disparity_range_at(size) -> int:
    """Return the disparity range every method searches at `size`: stereo_image_proc's."""
    from stereo_normal_ros.tools.real_pair import load_motorcycle
    from stereo_normal_ros.tools.stereo_peers import disparity_range
    pair = load_motorcycle()
    scale = 1.0 if size is None else size[0] / pair.left.shape[1]
    return disparity_range(float(np.nanmax(pair.disparity_px)) * scale)


def sgbm_rounds(repeat: int) -> set:
    """Return the counted rounds (of 1 .. `repeat`) in which SGBM runs: `SGBM_ROUNDS`, spread."""
    count = min(repeat, SGBM_ROUNDS)
    return {int(round(1 + index * (repeat - 1) / max(count - 1, 1))) for index in range(count)}


def _matcher_frame(settings, disparities, messages):
    from stereo_normal_ros.core.matching import MatcherConfig, StereoMatcher
    from stereo_normal_ros.ros.images import image_to_gray
    matcher = StereoMatcher(MatcherConfig(max_disparity_px=float(disparities), **settings))

    def frame(stages):
        start = time.perf_counter()
        gray_left, gray_right = (image_to_gray(msg) for msg in messages)
        stages['grey_conversion'] = time.perf_counter() - start
        return matcher.match(gray_left, gray_right, timings=stages)
    return frame


def _peer_frame(name, disparities, messages, calibration):
    from stereo_normal_ros.ros.images import image_to_gray
    from stereo_normal_ros.tools.stereo_peers import dense_matcher, q_matrix, run_dense
    matcher = dense_matcher(name, disparities)
    q = q_matrix(calibration.focal_length_px, calibration.principal_point_left_px,
                 calibration.baseline_m, calibration.doffs_px)

    def frame(stages):
        gray_left, gray_right = (image_to_gray(msg) for msg in messages)
        return run_dense(matcher, gray_left, gray_right, q)
    return frame


def _median_ms(seconds):
    return 1e3 * float(np.median(seconds))


def _per_round_ms(times):
    """Return [[round, ms], ...] of a method's timed rounds, in order."""
    return [[index, 1e3 * seconds] for index, seconds in sorted(times.items())]


def interleaved_rounds(size_name: str, repeat: int) -> dict:
    """
    Time the matcher's variants and the dense peers in interleaved rounds at one size.

    Parameters
    ----------
    size_name : str
        A key of `SIZES`.
    repeat : int
        Rounds counted (after one warm-up round).

    Returns
    -------
    dict
        ``frame_rate``: one row per matcher variant (``median_ms``,
        ``frames_per_s``, ``best_ms``, ``features``, ``matches``, the
        accuracy, ``stages_ms``: each of `STAGES`' own median, which need
        not add up to the frame's); ``peers``: one row per dense peer
        (``median_ms``, ``best_ms``, ``frames``, ``points``, the accuracy);
        each row also ``per_round_ms``, ``[round, ms]`` of every round timed;
        ``ratios``: per peer, its time over the default matcher's as the
        ratio of the medians (``peer_over_matcher``) and as the median of
        the per-round ratios (``per_round_ratio``, with its lowest and
        highest), and the accuracy differences; ``disparities`` (the range
        all searched) and ``load_average`` (1, 5 and 15 minutes) before and
        after the rounds.

    """
    from stereo_normal_ros.ros.images import array_to_image
    from stereo_normal_ros.tools.real_pair import load_motorcycle
    from stereo_normal_ros.tools.stereo_peers import dense_result, judge, PEERS

    pair = load_motorcycle()
    size = SIZES[size_name]
    left, right, calibration = images(size)
    size_text = f'{left.shape[1]}x{left.shape[0]}'
    messages = [array_to_image(image, 'rgb8') for image in (left, right)]
    disparities = disparity_range_at(size)
    variants = [(name, _matcher_frame(settings, disparities, messages))
                for name, settings in VARIANTS]
    peers = [(name, _peer_frame(name, disparities, messages, calibration)) for name in PEERS]
    # The order of a round: the default, the peers, the other variants.
    order = variants[:1] + peers + variants[1:]
    with_sgbm = sgbm_rounds(repeat)
    times: dict = {name: {} for name, _ in order}
    stages: dict = {name: [] for name, _ in variants}
    last: dict = {}
    load_before = _load_average()
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        for round_index in range(repeat + 1):
            for name, frame in order:
                if name == 'StereoSGBM' and round_index and round_index not in with_sgbm:
                    continue
                stage: dict = {}
                start = time.perf_counter()
                last[name] = frame(stage)
                elapsed = time.perf_counter() - start
                if round_index:
                    times[name][round_index] = elapsed
                    if name in stages:
                        stages[name].append(stage)
    finally:
        cv2.setNumThreads(threads)
    load_after = _load_average()

    frame_rate = []
    for name, _ in variants:
        matches = last[name]
        seconds = list(times[name].values())
        verdict = judge(pair, matches.uv_a, matches.uv_a[:, 0] - matches.uv_b[:, 0], size)
        ms = _median_ms(seconds)
        frame_rate.append({
            'size': size_text, 'variant': name, 'disparities': disparities,
            'frames': len(seconds), 'median_ms': ms, 'frames_per_s': 1e3 / ms,
            'best_ms': 1e3 * float(np.min(seconds)), 'per_round_ms': _per_round_ms(times[name]),
            'features': int(matches.counts['features_a']), 'matches': len(matches),
            'judged': verdict.judged, 'correct_percent': verdict.correct_percent,
            'median_depth_error_percent': verdict.median_depth_error_percent,
            'stages_ms': {stage: _median_ms([frame.get(stage, 0.0) for frame in stages[name]])
                          for stage in STAGES}})
    peer_rows = []
    for name, _ in peers:
        disparity16, points = last[name]
        result = dense_result(disparity16, points)
        verdict = judge(pair, result.uv, result.disparity_px, size)
        seconds = list(times[name].values())
        ms = _median_ms(seconds)
        peer_rows.append({
            'size': size_text, 'peer': name, 'disparities': disparities,
            'frames': len(seconds), 'median_ms': ms, 'frames_per_s': 1e3 / ms,
            'best_ms': 1e3 * float(np.min(seconds)), 'per_round_ms': _per_round_ms(times[name]),
            'points': result.points,
            'judged': verdict.judged, 'correct_percent': verdict.correct_percent,
            'median_depth_error_percent': verdict.median_depth_error_percent})
    ours = frame_rate[0]
    ratios = []
    for row in peer_rows:
        rounds = times[row['peer']]
        per_round = [seconds / times[DEFAULT_VARIANT][index] for index, seconds in rounds.items()]
        ratios.append({
            'size': size_text, 'peer': row['peer'], 'rounds': len(per_round),
            'peer_over_matcher': row['median_ms'] / ours['median_ms'],
            'per_round_ratio': float(np.median(per_round)),
            'per_round_ratio_range': [float(np.min(per_round)), float(np.max(per_round))],
            'correct_points_difference': ours['correct_percent'] - row['correct_percent'],
            'depth_error_ratio': ours['median_depth_error_percent']
            / row['median_depth_error_percent']})
    return {'frame_rate': frame_rate, 'peers': peer_rows, 'ratios': ratios,
            'disparities': disparities, 'size': size_text,
            'load_average': {'before': load_before, 'after': load_after}}


def _load_average():
    """Return the load average (1, 5, 15 minutes), or None where the system has none."""
    try:
        return [round(value, 2) for value in os.getloadavg()]
    except (AttributeError, OSError):
        return None
