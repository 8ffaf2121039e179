# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The stereo matcher's settings: the detectors and one validated `MatcherConfig`.

numpy only; no ROS.
"""

from collections.abc import Mapping
from dataclasses import dataclass, fields
import math
import types
from typing import Any

import numpy as np

__all__ = ['DETECTORS', 'MatcherConfig']

#: Detector names and what they are.
DETECTORS = types.MappingProxyType({
    'row_search': 'FAST corners of the left image found along the rows of the right one by '
                  'sampled-patch correlation (horizontal pairs; 62-bit census descriptors, '
                  'Hamming, for other directions)',
    'orb': 'oriented FAST keypoints, rotated BRIEF descriptors (256-bit, Hamming)',
    'sift': 'SIFT keypoints and 128-float descriptors (L2)',
    'akaze': 'AKAZE keypoints and MLDB binary descriptors (486-bit, Hamming)',
})


@dataclass(frozen=True)
class MatcherConfig:
    """
    Settings of the stereo matcher; validated on construction.

    Attributes
    ----------
    detector : str
        One of `DETECTORS`; ``row_search`` (the default) needs no
        descriptor of the right image of a horizontal pair.
    max_features : int
        Features kept per image after bucketing (>= 1).
    grid_columns, grid_rows : int
        Bucketing grid; each cell keeps its strongest features (1 x 1: no
        bucketing, the strongest overall).
    candidate_factor : float
        ORB with several levels and SIFT are asked for ``candidate_factor *
        max_features`` features, from which bucketing picks (>= 1); ORB at
        one level (every FAST corner) and AKAZE offer all they find.
    orb_levels : int
        ORB pyramid levels (1: one scale; a rectified pair needs no scale
        invariance).
    orb_scale_factor : float
        ORB pyramid decimation ratio (> 1).
    fast_threshold : int
        ORB's FAST threshold, intensity levels (1..254).
    corner_threshold : int
        FAST threshold of the row search's corners, intensity levels (1..254).
    max_row_difference_px : float
        Largest distance across the base (rows, for a horizontal pair)
        between the two points of a candidate pair, px (>= 0); the row
        search looks along the same row (its refinement one row up and down).
    min_disparity_px, max_disparity_px : float
        Range of the disparity along the base (``u_left - u_right`` for a
        horizontal pair), px; min < max.
    ratio : float
        Lowe's ratio of descriptor matching: a match needs best < ratio *
        second best (0 < ratio <= 1).
    uniqueness_ratio : float
        The row search's ratio: a match needs ``1 - best < uniqueness_ratio
        * (1 - second best)`` of the correlations, the second best more than
        1 px from the best (0 < uniqueness_ratio <= 1).
    search_step_px : int
        The row search samples its patch (``patch_radius_px``) every this
        many pixels (1..patch_radius_px); the refinement uses every pixel.
    cross_check : bool
        Keep only mutual best matches.
    subpixel : bool
        Refine the disparity by patch correlation (horizontal pairs).
    patch_radius_px : int
        Half size of the correlation patch, px (patch ``2r + 1`` square, 1..15).
    search_radius_px : int
        Disparity search of the refinement around the descriptor match, px
        (1..16); a best correlation at the edge of the search drops the match.
    min_correlation : float
        Smallest accepted zero-mean normalised cross-correlation (-1..1).

    """

    detector: str = 'row_search'
    max_features: int = 2000
    grid_columns: int = 8
    grid_rows: int = 6
    candidate_factor: float = 2.0
    orb_levels: int = 1
    orb_scale_factor: float = 1.2
    fast_threshold: int = 12
    corner_threshold: int = 20
    max_row_difference_px: float = 1.0
    min_disparity_px: float = 0.0
    max_disparity_px: float = 256.0
    ratio: float = 0.8
    uniqueness_ratio: float = 0.5
    search_step_px: int = 2
    cross_check: bool = True
    subpixel: bool = True
    patch_radius_px: int = 4
    search_radius_px: int = 2
    min_correlation: float = 0.6

    def __post_init__(self) -> None:
        """Check every setting; raise ValueError naming the first bad one."""
        if self.detector not in DETECTORS:
            raise ValueError(f'detector must be one of {", ".join(DETECTORS)}, got '
                             f'{self.detector!r}')
        _integer(self, 'max_features', 1, 1_000_000)
        _integer(self, 'grid_columns', 1, 1000)
        _integer(self, 'grid_rows', 1, 1000)
        _integer(self, 'orb_levels', 1, 16)
        _integer(self, 'fast_threshold', 1, 254)
        _integer(self, 'corner_threshold', 1, 254)
        _integer(self, 'patch_radius_px', 1, 15)
        _integer(self, 'search_radius_px', 1, 16)
        _number(self, 'candidate_factor', 1.0, 100.0)
        _number(self, 'orb_scale_factor', 1.0 + 1e-6, 4.0)
        _number(self, 'max_row_difference_px', 0.0, 1e4)
        _number(self, 'min_disparity_px', -1e5, 1e5)
        _number(self, 'max_disparity_px', -1e5, 1e5)
        _number(self, 'ratio', 1e-6, 1.0)
        _number(self, 'uniqueness_ratio', 1e-6, 1.0)
        _integer(self, 'search_step_px', 1, 15)
        if self.search_step_px > self.patch_radius_px:
            raise ValueError(f'search_step_px ({self.search_step_px}) must not exceed '
                             f'patch_radius_px ({self.patch_radius_px})')
        _number(self, 'min_correlation', -1.0, 1.0)
        if not self.min_disparity_px < self.max_disparity_px:
            raise ValueError(f'min_disparity_px ({self.min_disparity_px:g}) must be less than '
                             f'max_disparity_px ({self.max_disparity_px:g})')
        for name in ('cross_check', 'subpixel'):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f'{name} must be true or false, got {getattr(self, name)!r}')

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> 'MatcherConfig':
        """
        Build from a mapping of field names to values (unknown names are errors).

        Raises
        ------
        ValueError
            On an unknown name or a bad value.

        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f'unknown matcher settings {unknown}; known: {sorted(known)}')
        return cls(**dict(values))


def _integer(config, name, low, high):
    value = getattr(config, name)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) \
            or not low <= value <= high:
        raise ValueError(f'{name} must be an integer in [{low}, {high}], got {value!r}')


def _number(config, name, low, high):
    value = getattr(config, name)
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) \
            or not (math.isfinite(value) and low <= value <= high):
        raise ValueError(f'{name} must be a number in [{low:g}, {high:g}], got {value!r}')
