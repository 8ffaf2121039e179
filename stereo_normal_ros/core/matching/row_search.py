# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The row search of rectified horizontal pairs: left corners found along the right image's rows.

A rectified pair needs no invariance to rotation or scale, so no descriptor
of the right image either: FAST corners of the left image only, the
strongest per cell of a grid
(:func:`~stereo_normal_ros.core.kernels.bucketing.strongest_per_cell`),
each one's patch (sampled every ``search_step_px``) correlated (zero-mean
normalised cross-correlation) at every whole disparity of the range along
the same row of the right image
(:func:`~stereo_normal_ros.core.kernels.matching.row_search`). A match needs a
unique best (``1 - best < uniqueness_ratio * (1 - second best)``, the second
best more than 1 px away), a best inside the searched range (at its end
the match may lie beyond it) and, with ``cross_check``, the right patch's
best along the left row within 1 px of the corner (which drops most
corners on depth edges, whose background differs in the two images). The
subpixel refinement of :mod:`~stereo_normal_ros.core.matching.refinement`
follows.

For matching along other directions (and the tracks of more cameras) the
corners carry a census descriptor: 62 bits, the 7 x 9 window's pixels
against its centre.

numpy, OpenCV's FAST and the compiled kernels; no ROS.
"""

import operator
import time
import types
from typing import Any

import cv2
import numpy as np

from stereo_normal_ros.core.kernels.bucketing import strongest_per_cell
from stereo_normal_ros.core.kernels.census import census_descriptors as census_kernel
from stereo_normal_ros.core.kernels.matching import row_search
from stereo_normal_ros.core.matching.config import MatcherConfig
from stereo_normal_ros.core.matching.descriptors import Features, PairMatches

__all__ = ['CENSUS_SIZE', 'census_descriptors', 'detect_corners', 'match_along_rows']

#: Rows and columns of the census window.
CENSUS_SIZE = (7, 9)
_CROSS_CHECK_PX = 1
_RESPONSE = operator.attrgetter('response')


class _Clock:
    """Add the time since the last call to a stage of a timings mapping (or do nothing)."""

    def __init__(self, timings):
        self.timings = timings
        self.last = time.perf_counter()

    def lap(self, stage):
        if self.timings is None:
            return
        now = time.perf_counter()
        self.timings[stage] = self.timings.get(stage, 0.0) + now - self.last
        self.last = now


def border_px(config: MatcherConfig) -> int:
    """Return the margin a corner needs: its patch, one row of refinement, the census."""
    return max(config.patch_radius_px + 1, CENSUS_SIZE[1] // 2 + 1)


def census_descriptors(gray: np.ndarray, columns: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """
    Return the census descriptor of pixels: their 7 x 9 window brighter than its centre.

    Parameters
    ----------
    gray : ndarray, shape (H, W), uint8
        The image.
    columns, rows : ndarray, shape (N,), int64
        Pixels at least 4 columns and 3 rows inside the image.

    Returns
    -------
    ndarray, shape (N, 8), uint8
        62 bits (row by row, the centre left out) and 2 zero bits.

    """
    return census_kernel(gray, columns, rows, CENSUS_SIZE[0] // 2, CENSUS_SIZE[1] // 2)


def detect_corners(gray: np.ndarray, config: MatcherConfig, fast: Any,
                   timings: dict | None = None) -> Features:
    """
    Detect FAST corners, keep the strongest per grid cell, describe them by census.

    Parameters
    ----------
    gray : ndarray, shape (H, W), uint8
        The image.
    config : MatcherConfig
        ``max_features``, the grid, the patch radius (the margin).
    fast : cv2.FastFeatureDetector
        The detector (``corner_threshold``, non-maximum suppression).
    timings : dict, optional
        Seconds added per stage: ``detection``, ``bucketing``, ``descriptors``.

    Returns
    -------
    Features
        Whole-pixel positions, census descriptors, FAST responses.

    """
    clock = _Clock(timings)
    height, width = gray.shape
    keypoints = fast.detect(gray, None)
    uv = cv2.KeyPoint_convert(keypoints).astype(np.float64).reshape(-1, 2) if keypoints \
        else np.empty((0, 2))
    response = np.fromiter(map(_RESPONSE, keypoints), dtype=np.float64, count=len(keypoints))
    clock.lap('detection')
    border = border_px(config)
    column = np.rint(uv[:, 0]).astype(np.int64)
    row = np.rint(uv[:, 1]).astype(np.int64)
    usable = np.flatnonzero((column >= border) & (column < width - border)
                            & (row >= border) & (row < height - border))
    column, row, response = column[usable], row[usable], response[usable]
    cells = config.grid_columns * config.grid_rows
    cell = (np.minimum(row * config.grid_rows // height, config.grid_rows - 1)
            * config.grid_columns
            + np.minimum(column * config.grid_columns // width, config.grid_columns - 1))
    chosen = strongest_per_cell(cell, response, cells, -(-config.max_features // cells),
                                config.max_features)
    column, row = column[chosen], row[chosen]
    clock.lap('bucketing')
    descriptors = census_descriptors(gray, column, row)
    clock.lap('descriptors')
    return Features(uv=np.column_stack([column, row]).astype(np.float64),
                    descriptors=descriptors, response=response[chosen].astype(np.float32),
                    binary=True)


def match_along_rows(gray_a: np.ndarray, gray_b: np.ndarray, features_a: Features,
                     config: MatcherConfig, offset_u: float = 0.0,
                     timings: dict | None = None) -> PairMatches:
    """
    Find each left corner along its row of the right image; ratio test, cross-check.

    Parameters
    ----------
    gray_a, gray_b : ndarray, shape (H, W), uint8
        Left and right images of a rectified horizontal pair.
    features_a : Features
        Corners of the left image at whole pixels (from `detect_corners`).
    config : MatcherConfig
        Disparity range, ``patch_radius_px``, ``search_step_px``,
        ``uniqueness_ratio``, ``cross_check``.
    offset_u : float
        ``u_left - u_right`` of a point at infinity, px.
    timings : dict, optional
        Seconds added per stage: ``candidates``, ``distances``, ``ratio_cross_check``.

    Returns
    -------
    PairMatches
        Unrefined matches at whole pixels, in the order of `features_a`;
        ``distance`` is 1 - the search's correlation, ``index_b`` -1 (the
        right image has no features).

    """
    clock = _Clock(timings)
    column = np.rint(features_a.uv[:, 0]).astype(np.int64)
    row = np.rint(features_a.uv[:, 1]).astype(np.int64)
    first = np.ceil(column - offset_u - config.max_disparity_px).astype(np.int64)
    last = np.floor(column - offset_u - config.min_disparity_px).astype(np.int64)
    radius, step = config.patch_radius_px, config.search_step_px
    clock.lap('candidates')
    best, best_score, second_score, low, high = row_search(
        gray_a, gray_b, row, column, first, last, radius, step)
    clock.lap('distances')
    counts = {'features_a': len(features_a), 'features_b': 0,
              'candidate_pairs': int(np.maximum(high - low + 1, 0).sum())}
    found = best >= 0
    distance = np.maximum(1.0 - best_score, 0.0)
    second_cost = 1.0 - second_score
    with np.errstate(divide='ignore', invalid='ignore'):
        ratio = np.where(np.isinf(second_cost), 0.0, distance / second_cost)
    ratio[second_cost <= 0.0] = 1.0                   # two perfect candidates: ambiguous
    counts['features_a_without_candidate'] = int(np.count_nonzero(~found))
    unique = found & (ratio < config.uniqueness_ratio)
    counts['rejected_ratio'] = int(np.count_nonzero(found & ~unique))
    inside = unique & (best > low) & (best < high)
    counts['rejected_range_edge'] = int(np.count_nonzero(unique & ~inside))
    keep = np.flatnonzero(inside)
    if config.cross_check and keep.size:
        x = best[keep]
        back, _, _, _, _ = row_search(
            gray_b, gray_a, row[keep], x,
            np.ceil(x + offset_u + config.min_disparity_px).astype(np.int64),
            np.floor(x + offset_u + config.max_disparity_px).astype(np.int64), radius, step)
        mutual = np.abs(back - column[keep]) <= _CROSS_CHECK_PX
        counts['rejected_cross_check'] = int(np.count_nonzero(~mutual))
        keep = keep[mutual]
    else:
        counts['rejected_cross_check'] = 0
    counts['matched'] = int(keep.size)
    clock.lap('ratio_cross_check')
    uv_a = features_a.uv[keep]
    return PairMatches(
        uv_a=uv_a, uv_b=np.column_stack([best[keep], row[keep]]).astype(np.float64),
        index_a=keep.astype(np.int64), index_b=np.full(keep.size, -1, dtype=np.int64),
        distance=distance[keep].astype(np.float32), ratio=ratio[keep].astype(np.float32),
        correlation=np.full(keep.size, np.nan, dtype=np.float32),
        counts=types.MappingProxyType(counts))
