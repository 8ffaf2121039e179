# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Keypoint matching for rectified stereo images: features in, matched pairs out.

The front end of the triangulation. By default (``row_search``,
:mod:`~stereo_normal_ros.core.matching.row_search`) a horizontal pair's left
FAST corners are found along the right image's rows by patch correlation,
with no right-image features at all. Otherwise: detect features in each
image (ORB, SIFT or AKAZE; the row search's census corners), keep the best
of them per cell of a grid so they cover the image, and match them under the
epipolar constraint of a rectified pair: corresponding points lie on one
line along the base (the same row for a horizontal pair), within
``max_row_difference_px``, at a disparity within ``[min_disparity_px,
max_disparity_px]``. A match must pass Lowe's ratio test (best / second-best
descriptor distance among the candidates on that line) and a left-right
cross-check (each is the other's best). For a horizontal pair, each match
can then be refined to subpixel accuracy by zero-mean normalised
cross-correlation of a patch around the left point along its row (and one
row up and down, so the vertical parallax stays measured and a wrong match
still shows it).

Everything per point is vectorised: candidate pairs come from sorting by
the coordinate across the base and one ``searchsorted``; descriptor
distances are computed for the candidate pairs only (Hamming distance with
64-bit popcounts for binary descriptors, L2 for SIFT); best, second best and
the cross-check are group reductions over the sorted pairs. The only
per-keypoint Python step is reading OpenCV's KeyPoint responses.

numpy and OpenCV only; no ROS.
"""

from stereo_normal_ros.core.matching.config import DETECTORS, MatcherConfig
from stereo_normal_ros.core.matching.descriptors import (
    bucket_indices, Features, hamming_distances, match_features, PairMatches)
from stereo_normal_ros.core.matching.matcher import StereoMatcher
from stereo_normal_ros.core.matching.refinement import refine_along_rows

__all__ = [
    'DETECTORS',
    'Features',
    'MatcherConfig',
    'PairMatches',
    'StereoMatcher',
    'bucket_indices',
    'hamming_distances',
    'match_features',
    'refine_along_rows',
]
