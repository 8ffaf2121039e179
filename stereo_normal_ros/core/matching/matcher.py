# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The stereo matcher: one `MatcherConfig`, two rectified images, matched pairs.

numpy and OpenCV; no ROS.
"""

import math
import operator
import time
import types
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from stereo_normal_ros.core.matching.config import MatcherConfig
from stereo_normal_ros.core.matching.descriptors import (
    bucket_indices, Features, match_features, PairMatches)
from stereo_normal_ros.core.matching.refinement import refine_along_rows
from stereo_normal_ros.core.matching.row_search import detect_corners, match_along_rows

__all__ = ['StereoMatcher']

# ORB's descriptor needs this margin (its patch, rotated, and the blur).
_ORB_BORDER_PX = 31


class StereoMatcher:
    """
    Detect and match features of rectified images with one `MatcherConfig`.

    Holds the OpenCV detector built once from the config (rebuild the
    matcher to change settings). Not thread-safe: use one per thread.
    """

    def __init__(self, config: MatcherConfig) -> None:
        if not isinstance(config, MatcherConfig):
            raise ValueError(f'config must be a MatcherConfig, got {type(config).__name__}')
        self.config = config
        candidates = max(config.max_features,
                         int(math.ceil(config.candidate_factor * config.max_features)))
        self._fast: Any = None
        self._border = 0
        if config.detector == 'row_search':
            self._detector: Any = None
            self._fast = cv2.FastFeatureDetector_create(
                threshold=config.corner_threshold, nonmaxSuppression=True)
        elif config.detector == 'orb':
            self._detector = cv2.ORB_create(
                nfeatures=candidates, scaleFactor=config.orb_scale_factor,
                nlevels=config.orb_levels, edgeThreshold=_ORB_BORDER_PX,
                fastThreshold=config.fast_threshold, scoreType=cv2.ORB_FAST_SCORE)
            if config.orb_levels == 1:
                # One scale: what ORB does at its first level (FAST with
                # non-maximum suppression), but bucketed before orientation
                # and descriptors are computed for the chosen few.
                self._fast = cv2.FastFeatureDetector_create(
                    threshold=config.fast_threshold, nonmaxSuppression=True)
                self._border = _ORB_BORDER_PX
        elif config.detector == 'sift':
            self._detector = cv2.SIFT_create(nfeatures=candidates)
        else:
            self._detector = cv2.AKAZE_create()
        self._binary = config.detector != 'sift'

    def detect(self, gray: np.ndarray, *, timings: dict | None = None) -> Features:
        """
        Detect, bucket and describe the features of one single-channel image.

        Parameters
        ----------
        gray : ndarray, shape (H, W), uint8
            The image.
        timings : dict, optional
            Seconds added per stage: ``detection``, ``bucketing``, ``descriptors``.

        Returns
        -------
        Features

        """
        gray = _check_gray(gray, 'gray')
        config = self.config
        if config.detector == 'row_search':
            return detect_corners(gray, config, self._fast, timings)
        clock = time.perf_counter()
        detector = self._fast if self._fast is not None else self._detector
        keypoints = detector.detect(gray, None)
        clock = _lap(timings, 'detection', clock)
        if keypoints:
            uv = cv2.KeyPoint_convert(keypoints).astype(np.float64).reshape(-1, 2)
            response = np.fromiter((k.response for k in keypoints), dtype=np.float64,
                                   count=len(keypoints))
            height, width = gray.shape
            border = self._border
            usable = np.flatnonzero((uv[:, 0] >= border) & (uv[:, 0] < width - border)
                                    & (uv[:, 1] >= border) & (uv[:, 1] < height - border))
            chosen = usable[bucket_indices(uv[usable], response[usable], (width, height),
                                           config.max_features, config.grid_columns,
                                           config.grid_rows)]
        clock = _lap(timings, 'bucketing', clock)
        if keypoints and chosen.size:
            keypoints = operator.itemgetter(*chosen)(keypoints) if chosen.size > 1 else \
                [keypoints[int(chosen[0])]]
            keypoints, descriptors = self._detector.compute(gray, list(keypoints))
        else:
            keypoints, descriptors = (), None
        if not keypoints or descriptors is None:
            width = 128 if not self._binary else 32
            return Features(uv=np.empty((0, 2)), descriptors=np.empty(
                (0, width), dtype=np.uint8 if self._binary else np.float32),
                response=np.empty(0, dtype=np.float32), binary=self._binary)
        uv = cv2.KeyPoint_convert(keypoints).astype(np.float64).reshape(-1, 2)
        response = np.fromiter((k.response for k in keypoints), dtype=np.float32,
                               count=len(keypoints))
        if not self._binary:
            descriptors = descriptors.astype(np.float32, copy=False)
        _lap(timings, 'descriptors', clock)
        return Features(uv=uv, descriptors=descriptors, response=response, binary=self._binary)

    def needs_features_b(self, direction: npt.ArrayLike = (1.0, 0.0),
                         offset: npt.ArrayLike = (0.0, 0.0)) -> bool:
        """
        Whether :meth:`match` uses image b's features (``features_b``, or detected there).

        Not for the row search of a horizontal pair without a vertical
        offset: it looks for image a's features in image b itself.
        """
        offset_px = np.asarray(offset, dtype=np.float64).reshape(2)
        return not (self.config.detector == 'row_search' and _horizontal(direction)
                    and offset_px[1] == 0.0)

    def match(self, gray_a: np.ndarray, gray_b: np.ndarray, *,
              features_a: Features | None = None, features_b: Features | None = None,
              direction: npt.ArrayLike = (1.0, 0.0), offset: npt.ArrayLike = (0.0, 0.0),
              refine: bool | None = None, timings: dict | None = None) -> PairMatches:
        """
        Match two rectified images; refine horizontal pairs to subpixel.

        Parameters
        ----------
        gray_a, gray_b : ndarray, shape (H, W), uint8
            Images a (left) and b (right), same size.
        features_a, features_b : Features, optional
            Already detected features (detected here when omitted; b's only
            where :meth:`needs_features_b`).
        direction, offset : array_like, shape (2,)
            Epipolar geometry, as for `match_features`.
        refine : bool, optional
            Subpixel refinement; default: ``config.subpixel`` when the pair
            is horizontal (``direction`` = (1, 0)).
        timings : dict, optional
            Seconds added per stage: ``detection``, ``bucketing``,
            ``descriptors``, ``candidates``, ``distances``,
            ``ratio_cross_check``, ``refinement``.

        Returns
        -------
        PairMatches

        Raises
        ------
        ValueError
            If the images are not single-channel uint8 of one size.

        """
        gray_a = _check_gray(gray_a, 'gray_a')
        gray_b = _check_gray(gray_b, 'gray_b')
        if gray_a.shape != gray_b.shape:
            raise ValueError(f'the images differ in size: {gray_a.shape[1]}x{gray_a.shape[0]} '
                             f'and {gray_b.shape[1]}x{gray_b.shape[0]}')
        features_a = self.detect(gray_a, timings=timings) if features_a is None else features_a
        horizontal = _horizontal(direction)
        offset_px = np.asarray(offset, dtype=np.float64).reshape(2)
        if not self.needs_features_b(direction, offset):
            matches = match_along_rows(gray_a, gray_b, features_a, self.config,
                                       float(offset_px[0]), timings)
        else:
            features_b = self.detect(gray_b, timings=timings) if features_b is None \
                else features_b
            clock = time.perf_counter()
            matches = match_features(features_a, features_b, self.config, direction=direction,
                                     offset=offset)
            _lap(timings, 'distances', clock)
        if refine is None:
            refine = self.config.subpixel and horizontal
        if not refine or len(matches) == 0:
            return matches
        if not horizontal:
            raise ValueError(f'subpixel refinement needs a horizontal pair (direction (1, 0)), '
                             f'got {tuple(np.ravel(direction))}')
        clock = time.perf_counter()
        uv_a, uv_b, correlation, kept, reasons = refine_along_rows(
            gray_a, gray_b, matches.uv_a, matches.uv_b, self.config)
        _lap(timings, 'refinement', clock)
        counts = dict(matches.counts)
        counts.update({f'rejected_{k}': v for k, v in reasons.items()})
        counts['matched'] = int(np.count_nonzero(kept))
        return PairMatches(
            uv_a=uv_a, uv_b=uv_b, index_a=matches.index_a[kept],
            index_b=matches.index_b[kept], distance=matches.distance[kept],
            ratio=matches.ratio[kept], correlation=correlation,
            counts=types.MappingProxyType(counts))


def _horizontal(direction: npt.ArrayLike) -> bool:
    """Whether an epipolar direction is (1, 0): a horizontal pair."""
    # np.allclose(direction, (1, 0), atol=1e-9) written out for two numbers:
    # it is asked several times per frame, and allclose costs ~25 us a call.
    x, y = (float(value) for value in np.asarray(direction, dtype=np.float64).reshape(2))
    return abs(x - 1.0) <= 1e-9 + 1e-5 and abs(y) <= 1e-9


def _lap(timings, stage, since):
    """Add the seconds since `since` to a stage of `timings` (if given); return now."""
    now = time.perf_counter()
    if timings is not None:
        timings[stage] = timings.get(stage, 0.0) + now - since
    return now


def _check_gray(image, name):
    image = np.asarray(image)
    if image.ndim != 2 or image.dtype != np.uint8:
        raise ValueError(f'{name} must be a single-channel uint8 image (H, W), got '
                         f'{image.dtype} with shape {image.shape}')
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f'{name} is empty ({image.shape[1]}x{image.shape[0]})')
    return image
