# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The stereo matcher core on synthetic shifted texture and on the real pair (no ROS)."""

import cv2
import numpy as np
import pytest
from stereo_normal_ros.core.matching import (
    bucket_indices, Features, hamming_distances, match_features, MatcherConfig, StereoMatcher)
from stereo_normal_ros.tools.real_pair import ground_truth_at, load_motorcycle


def texture(height=240, width=320, seed=0):
    """Return smoothed random texture, uint8 (corners everywhere, no repetition)."""
    rng = np.random.default_rng(seed)
    noise = rng.normal(0.0, 1.0, (height, width)).astype(np.float32)
    smooth = cv2.GaussianBlur(noise, (0, 0), 1.5)
    return cv2.normalize(smooth, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


def shifted(image, du, dv=0.0):
    """Return `image` moved by (du, dv) px (subpixel, bilinear)."""
    matrix = np.float32([[1, 0, du], [0, 1, dv]])
    return cv2.warpAffine(image, matrix, image.shape[::-1], flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REFLECT)


def test_subpixel_disparity_of_a_shifted_texture():
    left = texture()
    right = shifted(left, -7.3)             # u_right = u_left - 7.3: disparity 7.3 px
    matches = StereoMatcher(MatcherConfig(max_features=500)).match(left, right)
    disparity = matches.uv_a[:, 0] - matches.uv_b[:, 0]
    assert len(matches) > 200
    assert np.median(np.abs(disparity - 7.3)) < 0.1
    assert np.mean(np.abs(disparity - 7.3) < 0.5) > 0.95
    assert np.median(np.abs(matches.uv_b[:, 1] - matches.uv_a[:, 1])) < 0.1
    assert np.all(np.isfinite(matches.correlation)) and np.all(matches.correlation >= 0.6)
    # Without refinement the descriptor match is on whole pixels.
    coarse = StereoMatcher(MatcherConfig(max_features=500, subpixel=False)).match(left, right)
    coarse_error = np.abs(coarse.uv_a[:, 0] - coarse.uv_b[:, 0] - 7.3)
    assert np.median(coarse_error) > 0.2 and np.all(np.isnan(coarse.correlation))


def test_the_row_constraint_and_the_disparity_range_hold():
    left = texture()
    matcher = StereoMatcher(MatcherConfig(max_features=500))
    off = matcher.match(left, shifted(left, -7.0, 3.0))                  # 3 rows off
    assert len(off) < 0.05 * off.counts['features_a']      # chance look-alikes only
    assert not np.any(np.abs(off.uv_a - off.uv_b - (7.0, -3.0)).max(axis=1) < 1.0)
    behind = matcher.match(left, shifted(left, 7.0))                     # disparity -7
    assert len(behind) < 0.05 * behind.counts['features_a']
    assert not np.any(np.abs(behind.uv_a[:, 0] - behind.uv_b[:, 0] + 7.0) < 1.0)
    narrow = StereoMatcher(MatcherConfig(max_features=500, max_disparity_px=5.0))
    beyond = narrow.match(left, shifted(left, -7.0))
    assert len(beyond) < 0.05 * beyond.counts['features_a']
    assert np.all(beyond.uv_a[:, 0] - beyond.uv_b[:, 0] <= 5.0 + 0.5)
    # Descriptor matching takes candidates within max_row_difference_px of the
    # row (the row search looks along the row itself).
    assert len(StereoMatcher(MatcherConfig(detector='orb', max_features=500,
                                           max_row_difference_px=3.5, subpixel=False)).match(
        left, shifted(left, -7.0, 3.0))) > 100


def test_a_repetitive_pattern_fails_the_ratio_test():
    stripes = np.tile(texture(240, 32), (1, 10))       # the same 32 px column block, 10 times
    matcher = StereoMatcher(MatcherConfig(max_features=500))
    matches = matcher.match(stripes, shifted(stripes, -5.0))
    assert matches.counts['rejected_ratio'] > 0.6 * matches.counts['features_a']
    plain = texture()
    distinct = matcher.match(plain, shifted(plain, -5.0))
    assert distinct.counts['rejected_ratio'] < 0.3 * distinct.counts['features_a']


def test_general_epipolar_directions_match_like_rows():
    left = texture(seed=3)
    down = shifted(left, 0.0, -6.0)          # vertical pair: uv_a - uv_b = (0, 6)
    matcher = StereoMatcher(MatcherConfig(max_features=500))
    matches = matcher.match(left, down, direction=(0.0, 1.0))
    assert len(matches) > 150
    np.testing.assert_allclose(np.median(matches.uv_a - matches.uv_b, axis=0), [0.0, 6.0],
                               atol=0.01)
    with pytest.raises(ValueError, match='refinement needs a horizontal pair'):
        matcher.match(left, down, direction=(0.0, 1.0), refine=True)


def test_a_horizontal_pair_is_told_apart_as_np_allclose_does():
    row_search = StereoMatcher(MatcherConfig())
    for direction in [(1.0, 0.0), (1.0 + 1e-5, 0.0), (1.0 + 2e-5, 0.0), (1.0, 1e-9),
                      (1.0, 2e-9), (-1.0, 0.0), (0.0, 1.0), (float('nan'), 0.0),
                      (1.0, float('inf')), np.array([0.99999, 0.0], dtype=np.float32)]:
        horizontal = bool(np.allclose(direction, (1.0, 0.0), atol=1e-9))
        assert row_search.needs_features_b(direction) is not horizontal, direction


def test_only_matchers_that_use_image_b_features_ask_for_them():
    left = texture(seed=4)
    right = shifted(left, -5.0)
    row_search = StereoMatcher(MatcherConfig(max_features=500))
    # The row search of a horizontal pair looks in image b itself.
    assert not row_search.needs_features_b((1.0, 0.0))
    assert row_search.needs_features_b((1.0, 0.0), offset=(0.0, 2.0))
    assert row_search.needs_features_b((0.0, 1.0))
    assert StereoMatcher(MatcherConfig(detector='orb')).needs_features_b((1.0, 0.0))
    # So features given for b change nothing there.
    empty = Features(uv=np.empty((0, 2)), descriptors=np.empty((0, 32), dtype=np.uint8),
                     response=np.empty(0, dtype=np.float32), binary=True)
    with_b = row_search.match(left, right, features_b=row_search.detect(right))
    without = row_search.match(left, right, features_b=empty)
    assert len(with_b) > 150
    np.testing.assert_array_equal(with_b.uv_b, without.uv_b)


def test_bucketing_covers_the_grid_and_keeps_the_strongest():
    rng = np.random.default_rng(1)
    uv = rng.uniform(0, 100, (1000, 2))
    response = rng.uniform(0, 1, 1000)
    response[uv[:, 0] < 50] += 10.0           # the left half is much stronger
    chosen = bucket_indices(uv, response, (100, 100), 100, 4, 4)
    assert len(chosen) == 100 and len(set(chosen.tolist())) == 100
    cells = set(zip((uv[chosen, 0] // 25).astype(int), (uv[chosen, 1] // 25).astype(int)))
    assert len(cells) == 16                   # every cell has features
    plain = bucket_indices(uv, response, (100, 100), 100, 1, 1)
    np.testing.assert_array_equal(np.sort(plain), np.sort(np.argsort(-response)[:100]))
    # Sparse cells hand their budget to the strongest elsewhere.
    few = bucket_indices(uv[:20], response[:20], (100, 100), 50, 4, 4)
    assert len(few) == 20


def test_hamming_distances_agree_with_opencv():
    rng = np.random.default_rng(2)
    a = rng.integers(0, 256, (50, 61), dtype=np.uint8)      # AKAZE's 61-byte descriptors
    b = rng.integers(0, 256, (50, 61), dtype=np.uint8)
    pad = np.zeros((50, 3), np.uint8)
    words_a = np.hstack([a, pad]).view(np.uint64)
    words_b = np.hstack([b, pad]).view(np.uint64)
    expected = [cv2.norm(a[i], b[i], cv2.NORM_HAMMING) for i in range(50)]
    np.testing.assert_array_equal(hamming_distances(words_a, words_b), expected)


def test_cross_check_keeps_mutual_best_only():
    uv_a = np.array([[50.0, 10.0], [60.0, 10.0]])
    uv_b = np.array([[40.0, 10.0]])
    descriptors = np.zeros((2, 32), np.uint8)
    descriptors[1, :2] = 255                  # a1 is 16 bits away from b0, a0 is 0
    features_a = Features(uv_a, descriptors, np.ones(2, np.float32), True)
    features_b = Features(uv_b, np.zeros((1, 32), np.uint8), np.ones(1, np.float32), True)
    config = MatcherConfig(subpixel=False)
    matches = match_features(features_a, features_b, config)
    assert matches.index_a.tolist() == [0] and matches.counts['rejected_cross_check'] == 1
    assert matches.ratio.tolist() == [0.0]    # one candidate on the row: nothing to confuse
    unchecked = match_features(features_a, features_b, MatcherConfig(cross_check=False))
    assert unchecked.index_a.tolist() == [0, 1]


@pytest.mark.parametrize('settings, message', [
    ({'detector': 'surf'}, 'detector must be one of row_search, orb, sift, akaze'),
    ({'max_features': 0}, r'max_features must be an integer in \[1, 1000000\], got 0'),
    ({'ratio': 1.5}, 'ratio must be a number in'),
    ({'max_features': 2.5}, 'max_features must be an integer'),
    ({'min_disparity_px': 10.0, 'max_disparity_px': 5.0}, 'must be less than'),
    ({'subpixel': 'yes'}, 'subpixel must be true or false'),
    ({'uniqueness_ratio': 0.0}, 'uniqueness_ratio must be a number in'),
    ({'search_step_px': 5}, r'search_step_px \(5\) must not exceed patch_radius_px \(4\)'),
    ({'corner_threshold': 255}, r'corner_threshold must be an integer in \[1, 254\]'),
    ({'max_row_difference_px': float('nan')}, 'max_row_difference_px must be a number'),
])
def test_bad_settings_are_refused(settings, message):
    with pytest.raises(ValueError, match=message):
        MatcherConfig(**settings)


def test_images_are_checked():
    matcher = StereoMatcher(MatcherConfig())
    with pytest.raises(ValueError, match='differ in size: 320x240 and 320x200'):
        matcher.match(texture(), texture(200, 320))
    with pytest.raises(ValueError, match='single-channel uint8'):
        matcher.detect(np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(ValueError, match='unknown matcher settings'):
        MatcherConfig.from_mapping({'ratios': 0.5})
    flat = np.full((100, 100), 128, np.uint8)         # no texture, no features, no error
    assert len(matcher.detect(flat)) == 0 and len(matcher.match(flat, flat)) == 0


@pytest.mark.parametrize('detector', ['sift', 'akaze'])
def test_sift_and_akaze_match_the_real_pair(detector):
    pair = load_motorcycle()
    gray = [cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) for image in (pair.left, pair.right)]
    matches = StereoMatcher(MatcherConfig(detector=detector, max_features=1000,
                                          max_disparity_px=80.0)).match(*gray)
    truth = ground_truth_at(pair, matches.uv_a)
    judged = np.isfinite(truth)
    error = np.abs(matches.uv_a[:, 0] - matches.uv_b[:, 0] - truth)[judged]
    assert judged.sum() > 200
    assert np.mean(error <= 1.0) > 0.85 and np.median(error) < 0.3


@pytest.mark.parametrize('size', [None, (1280, 720)])
def test_the_real_pair_is_matched_as_well_as_stereo_image_proc(size):
    from stereo_normal_ros.tools.stereo_peers import (
        dense_matcher, dense_result, disparity_range, judge, q_matrix, run_dense)
    pair = load_motorcycle()
    images = [pair.left, pair.right]
    if size is not None:
        images = [cv2.resize(image, size, interpolation=cv2.INTER_LINEAR) for image in images]
    gray = [cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) for image in images]
    scale = gray[0].shape[1] / pair.left.shape[1]
    matches = StereoMatcher(MatcherConfig(max_disparity_px=round(80.0 * scale))).match(*gray)
    ours = judge(pair, matches.uv_a, matches.uv_a[:, 0] - matches.uv_b[:, 0], size)
    c = pair.calibration
    q = q_matrix(c.focal_length_px * scale, c.principal_point_left_px, c.baseline_m,
                 c.doffs_px * scale)
    bm = dense_matcher('StereoBM', disparity_range(float(np.nanmax(pair.disparity_px)) * scale))
    dense = dense_result(*run_dense(bm, *gray, q))
    theirs = judge(pair, dense.uv, dense.disparity_px, size)
    assert ours.judged > 800 and 1000 <= len(matches) <= 2000
    assert ours.correct_percent >= theirs.correct_percent - 1.0
    assert ours.median_depth_error_percent <= theirs.median_depth_error_percent


def test_the_row_search_reports_its_stages_and_keeps_orb_selectable():
    left = texture()
    right = shifted(left, -7.0)
    timings = {}
    matches = StereoMatcher(MatcherConfig(max_features=500)).match(left, right, timings=timings)
    assert set(timings) == {'detection', 'bucketing', 'descriptors', 'candidates', 'distances',
                            'ratio_cross_check', 'refinement'}
    assert all(value >= 0.0 for value in timings.values())
    assert np.all(matches.index_b == -1) and np.all(matches.ratio < 0.5)
    assert np.all(matches.distance >= 0.0) and matches.counts['features_b'] == 0
    orb = StereoMatcher(MatcherConfig(detector='orb', max_features=500)).match(left, right)
    assert len(orb) > 200 and np.all(orb.index_b >= 0)
    np.testing.assert_allclose(np.median(orb.uv_a[:, 0] - orb.uv_b[:, 0]), 7.0, atol=0.05)
