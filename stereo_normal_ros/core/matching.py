# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Keypoint matching for rectified stereo images: features in, matched pairs out.

The front end of the triangulation: detect features in each image (ORB by
default, SIFT or AKAZE by choice), keep the best of them per cell of a grid
so they cover the image, and match them under the epipolar constraint of a
rectified pair: corresponding points lie on one line along the base (the
same row for a horizontal pair), within ``max_row_difference_px``, at a
disparity within ``[min_disparity_px, max_disparity_px]``. A match must pass
Lowe's ratio test (best / second-best descriptor distance among the
candidates on that line) and a left-right cross-check (each is the other's
best). For a horizontal pair, each match can then be refined to subpixel
accuracy by zero-mean normalised cross-correlation of a patch around the
left point along its row (and one row up and down, so the vertical
parallax stays measured and a wrong match still shows it).

Everything per point is vectorised: candidate pairs come from sorting by
the coordinate across the base and one ``searchsorted``; descriptor
distances are computed for the candidate pairs only (Hamming distance with
64-bit popcounts for binary descriptors, L2 for SIFT); best, second best and
the cross-check are group reductions over the sorted pairs. The only
per-keypoint Python step is reading OpenCV's KeyPoint objects.

numpy and OpenCV only; no ROS.
"""

from dataclasses import dataclass, fields
import math
import operator
import types

import cv2
import numpy as np

from stereo_normal_ros.core.kernels.matching import correlation_scores, pair_hamming_distances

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

#: Detector names and what they are.
DETECTORS = types.MappingProxyType({
    'orb': 'oriented FAST keypoints, rotated BRIEF descriptors (256-bit, Hamming)',
    'sift': 'SIFT keypoints and 128-float descriptors (L2)',
    'akaze': 'AKAZE keypoints and MLDB binary descriptors (486-bit, Hamming)',
})

# Lowe's ratio for a row band that holds a single candidate: nothing to be
# confused with, so it passes the ratio test.
_SINGLE_CANDIDATE_RATIO = 0.0
# ORB's descriptor needs this margin (its patch, rotated, and the blur).
_ORB_BORDER_PX = 31


@dataclass(frozen=True)
class MatcherConfig:
    """
    Settings of the stereo matcher; validated on construction.

    Attributes
    ----------
    detector : str
        One of `DETECTORS`.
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
    max_row_difference_px : float
        Largest distance across the base (rows, for a horizontal pair)
        between the two points of a candidate pair, px (>= 0).
    min_disparity_px, max_disparity_px : float
        Range of the disparity along the base (``u_left - u_right`` for a
        horizontal pair), px; min < max.
    ratio : float
        Lowe's ratio: a match needs best < ratio * second best (0 < ratio <= 1).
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

    detector: str = 'orb'
    max_features: int = 2000
    grid_columns: int = 8
    grid_rows: int = 6
    candidate_factor: float = 2.0
    orb_levels: int = 1
    orb_scale_factor: float = 1.2
    fast_threshold: int = 12
    max_row_difference_px: float = 1.0
    min_disparity_px: float = 0.0
    max_disparity_px: float = 256.0
    ratio: float = 0.8
    cross_check: bool = True
    subpixel: bool = True
    patch_radius_px: int = 4
    search_radius_px: int = 2
    min_correlation: float = 0.6

    def __post_init__(self):
        """Check every setting; raise ValueError naming the first bad one."""
        if self.detector not in DETECTORS:
            raise ValueError(f'detector must be one of {", ".join(DETECTORS)}, got '
                             f'{self.detector!r}')
        _integer(self, 'max_features', 1, 1_000_000)
        _integer(self, 'grid_columns', 1, 1000)
        _integer(self, 'grid_rows', 1, 1000)
        _integer(self, 'orb_levels', 1, 16)
        _integer(self, 'fast_threshold', 1, 254)
        _integer(self, 'patch_radius_px', 1, 15)
        _integer(self, 'search_radius_px', 1, 16)
        _number(self, 'candidate_factor', 1.0, 100.0)
        _number(self, 'orb_scale_factor', 1.0 + 1e-6, 4.0)
        _number(self, 'max_row_difference_px', 0.0, 1e4)
        _number(self, 'min_disparity_px', -1e5, 1e5)
        _number(self, 'max_disparity_px', -1e5, 1e5)
        _number(self, 'ratio', 1e-6, 1.0)
        _number(self, 'min_correlation', -1.0, 1.0)
        if not self.min_disparity_px < self.max_disparity_px:
            raise ValueError(f'min_disparity_px ({self.min_disparity_px:g}) must be less than '
                             f'max_disparity_px ({self.max_disparity_px:g})')
        for name in ('cross_check', 'subpixel'):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f'{name} must be true or false, got {getattr(self, name)!r}')

    @classmethod
    def from_mapping(cls, values):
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


@dataclass(frozen=True, eq=False)
class Features:
    """
    The features of one image.

    Attributes
    ----------
    uv : ndarray, shape (N, 2), float64
        Keypoint positions (u, v), px.
    descriptors : ndarray, shape (N, K)
        uint8 rows (binary descriptors, K bytes) or float32 rows (SIFT).
    response : ndarray, shape (N,), float32
        Detector response (strength).
    binary : bool
        Whether descriptors compare by Hamming distance (else L2).

    """

    uv: np.ndarray
    descriptors: np.ndarray
    response: np.ndarray
    binary: bool

    def __len__(self):
        """Return the number of features."""
        return self.uv.shape[0]


@dataclass(frozen=True, eq=False)
class PairMatches:
    """
    Matched features of one pair of images.

    Attributes
    ----------
    uv_a, uv_b : ndarray, shape (M, 2), float64
        Matched positions in image a (left) and image b (right), px.
    index_a, index_b : ndarray, shape (M,), int64
        Indices of the matched features in each image's `Features`.
    distance : ndarray, shape (M,), float32
        Descriptor distance of each match (Hamming bits or L2).
    ratio : ndarray, shape (M,), float32
        Best / second-best distance (0 when one candidate was on the line).
    correlation : ndarray, shape (M,), float32
        Correlation of the subpixel refinement (NaN when not refined).
    counts : mapping str -> int
        What happened: ``features_a``, ``features_b``, ``candidate_pairs``,
        ``matched`` and ``rejected_<reason>`` for each filter.

    """

    uv_a: np.ndarray
    uv_b: np.ndarray
    index_a: np.ndarray
    index_b: np.ndarray
    distance: np.ndarray
    ratio: np.ndarray
    correlation: np.ndarray
    counts: types.MappingProxyType

    def __len__(self):
        """Return the number of matches."""
        return self.uv_a.shape[0]


# --------------------------------------------------------------------------
# Bucketing
# --------------------------------------------------------------------------

def bucket_indices(uv, response, image_size, count, grid_columns, grid_rows):
    """
    Pick up to `count` features so that they cover the image.

    Each cell of a ``grid_columns x grid_rows`` grid keeps its strongest
    ``ceil(count / cells)`` features; the remaining budget (cells with too
    few features) goes to the strongest of the rest, wherever they are.

    Parameters
    ----------
    uv : array_like, shape (N, 2)
        Positions (u, v), px.
    response : array_like, shape (N,)
        Strengths; larger is better.
    image_size : tuple of 2 int
        (width, height), px.
    count : int
        Features to keep.
    grid_columns, grid_rows : int
        Grid size.

    Returns
    -------
    ndarray, shape (min(N, count),), int64
        Indices into `uv`, strongest first within the selection order.

    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    response = np.asarray(response, dtype=np.float64).reshape(-1)
    if response.shape[0] != uv.shape[0]:
        raise ValueError(f'response must have one value per point ({uv.shape[0]}), got '
                         f'{response.shape[0]}')
    n = uv.shape[0]
    if n <= count:
        return np.argsort(-response, kind='stable')
    width, height = image_size
    column = np.clip((uv[:, 0] * grid_columns / max(width, 1)).astype(np.int64), 0,
                     grid_columns - 1)
    row = np.clip((uv[:, 1] * grid_rows / max(height, 1)).astype(np.int64), 0, grid_rows - 1)
    cell = row * grid_columns + column
    order = np.lexsort((-response, cell))                 # by cell, strongest first
    sorted_cell = cell[order]
    first = np.searchsorted(sorted_cell, sorted_cell, side='left')
    rank = np.arange(n) - first                           # rank within the cell
    per_cell = -(-count // (grid_columns * grid_rows))
    keep = rank < per_cell
    chosen = order[keep]
    if chosen.shape[0] > count:                           # rounding up overfilled: trim
        chosen = chosen[np.argsort(-response[chosen], kind='stable')[:count]]
    elif chosen.shape[0] < count:                         # sparse cells: fill globally
        rest = order[~keep]
        best = rest[np.argsort(-response[rest], kind='stable')[:count - chosen.shape[0]]]
        chosen = np.concatenate([chosen, best])
    return chosen[np.argsort(-response[chosen], kind='stable')]


# --------------------------------------------------------------------------
# Descriptor distances
# --------------------------------------------------------------------------

_M1 = np.uint64(0x5555555555555555)
_M2 = np.uint64(0x3333333333333333)
_M4 = np.uint64(0x0F0F0F0F0F0F0F0F)
_H01 = np.uint64(0x0101010101010101)


def _as_words(descriptors):
    """Return binary descriptors (N, K) uint8 as (N, ceil(K / 8)) uint64, zero-padded."""
    descriptors = np.ascontiguousarray(descriptors, dtype=np.uint8)
    pad = (-descriptors.shape[1]) % 8
    if pad:
        descriptors = np.pad(descriptors, ((0, 0), (0, pad)))
    return descriptors.view(np.uint64)


def _popcount64(x):
    """Return the number of set bits of every uint64 in `x` (SWAR; modifies `x`)."""
    x -= (x >> np.uint64(1)) & _M1
    x = (x & _M2) + ((x >> np.uint64(2)) & _M2)
    x = (x + (x >> np.uint64(4))) & _M4
    x *= _H01
    x >>= np.uint64(56)
    return x


def hamming_distances(words_a, words_b):
    """
    Return the Hamming distance of each row pair of two uint64 descriptor arrays.

    Parameters
    ----------
    words_a, words_b : ndarray, shape (P, W), uint64
        Binary descriptors as 64-bit words (see the module's ``_as_words``).

    Returns
    -------
    ndarray, shape (P,), int64
        Differing bits per row.

    """
    x = np.bitwise_xor(words_a, words_b)
    return _popcount64(x).sum(axis=1, dtype=np.int64)


def _distances(features_a, features_b, index_a, index_b):
    if features_a.binary:
        words_a = _as_words(features_a.descriptors)
        words_b = _as_words(features_b.descriptors)
        return pair_hamming_distances(words_a, words_b, index_a, index_b).astype(np.float32)
    difference = features_a.descriptors[index_a] - features_b.descriptors[index_b]
    return np.sqrt(np.einsum('ij,ij->i', difference, difference)).astype(np.float32)


# --------------------------------------------------------------------------
# Matching
# --------------------------------------------------------------------------

def _candidate_pairs(uv_a, uv_b, direction, offset, config):
    """
    Return index arrays (a, b) of the pairs on one epipolar line within range.

    ``a`` comes out sorted (each feature of image a's candidates together).
    """
    e = np.asarray(direction, dtype=np.float64)
    normal = np.array([-e[1], e[0]])
    across_a = uv_a @ normal - float(offset @ normal)
    across_b = uv_b @ normal
    order_b = np.argsort(across_b, kind='stable')
    sorted_b = across_b[order_b]
    tolerance = config.max_row_difference_px
    low = np.searchsorted(sorted_b, across_a - tolerance, side='left')
    high = np.searchsorted(sorted_b, across_a + tolerance, side='right')
    counts = high - low
    total = int(counts.sum())
    index_a = np.repeat(np.arange(uv_a.shape[0]), counts)
    starts = np.repeat(low - (np.cumsum(counts) - counts), counts)
    index_b = order_b[starts + np.arange(total)]
    disparity = (uv_a @ e - float(offset @ e))[index_a] - (uv_b @ e)[index_b]
    within = (disparity >= config.min_disparity_px) & (disparity <= config.max_disparity_px)
    return index_a[within], index_b[within]


def _sort_by_key_then_distance(keys, distance, integral):
    """Return the permutation sorting pairs by key, then by distance."""
    if integral and distance.size:
        # Hamming distances are small integers: one int64 key sorts both.
        top = int(distance.max()) + 1
        return np.argsort(keys.astype(np.int64) * top + distance.astype(np.int64),
                          kind='stable')
    return np.lexsort((distance, keys))


def _group_best(keys, distance, integral, grouped=False):
    """
    Return, per distinct key, the pair with the smallest distance and the second.

    Returns (best, second_distance): ``best`` are positions (into the pair
    arrays) of each key's best pair, in increasing key order;
    ``second_distance`` is that key's second-best distance (inf when the key
    has one pair). ``grouped``: the keys are already sorted.
    """
    if grouped and keys.size:
        order = None
        first = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
        # Smallest and second smallest per contiguous group, without a sort.
        best_distance = np.minimum.reduceat(distance, first)
        group = np.repeat(np.arange(first.size), np.diff(np.r_[first, keys.size]))
        is_best = distance == best_distance[group]
        # The first pair reaching the minimum is the group's best.
        first_best = np.flatnonzero(is_best)
        first_best = first_best[np.r_[True, group[first_best[1:]] != group[first_best[:-1]]]]
        masked = distance.astype(np.float64)
        masked[first_best] = np.inf
        second_distance = np.minimum.reduceat(masked, first)
        return first_best, second_distance
    order = _sort_by_key_then_distance(keys, distance, integral)
    sorted_keys = keys[order]
    first = np.flatnonzero(np.r_[True, sorted_keys[1:] != sorted_keys[:-1]]) \
        if keys.size else np.empty(0, dtype=np.int64)
    second = first + 1
    has_second = np.zeros(first.shape, dtype=bool)
    inside = second < sorted_keys.shape[0]
    has_second[inside] = sorted_keys[second[inside]] == sorted_keys[first[inside]]
    second_distance = np.full(first.shape, np.inf, dtype=np.float64)
    second_distance[has_second] = distance[order[second[has_second]]]
    return order[first], second_distance


def match_features(features_a, features_b, config, *, direction=(1.0, 0.0), offset=(0.0, 0.0)):
    """
    Match two images' features under the epipolar, ratio and cross-check tests.

    Parameters
    ----------
    features_a, features_b : Features
        Features of image a (left) and image b (right); same descriptor kind.
    config : MatcherConfig
        Tolerances, disparity range, ratio, cross-check.
    direction : array_like, shape (2,)
        Unit image direction of ``uv_a - uv_b`` for a point in front of the
        rig (``(1, 0)`` for a horizontal left/right pair).
    offset : array_like, shape (2,)
        ``uv_a - uv_b`` of a point at infinity (the principal points'
        difference), px.

    Returns
    -------
    PairMatches
        Unrefined matches (``correlation`` NaN), in the order of image a.

    """
    if features_a.binary != features_b.binary:
        raise ValueError('both images need the same kind of descriptor (binary or float)')
    offset = np.asarray(offset, dtype=np.float64).reshape(2)
    direction = np.asarray(direction, dtype=np.float64).reshape(2)
    counts = {'features_a': len(features_a), 'features_b': len(features_b)}
    index_a, index_b = _candidate_pairs(features_a.uv, features_b.uv, direction, offset,
                                        config)
    counts['candidate_pairs'] = int(index_a.shape[0])
    distance = _distances(features_a, features_b, index_a, index_b)
    integral = features_a.binary
    best, second = _group_best(index_a, distance, integral, grouped=True)
    best_distance = distance[best].astype(np.float64)
    with np.errstate(divide='ignore', invalid='ignore'):
        ratio = np.where(np.isinf(second), _SINGLE_CANDIDATE_RATIO, best_distance / second)
    ratio[(second == 0.0)] = 1.0                       # two perfect candidates: ambiguous
    passed = ratio < config.ratio
    counts['features_a_without_candidate'] = len(features_a) - int(best.shape[0])
    counts['rejected_ratio'] = int(np.count_nonzero(~passed))
    best, ratio = best[passed], ratio[passed]
    if config.cross_check and best.shape[0]:
        best_b, _ = _group_best(index_b, distance, integral)
        best_of_b = np.full(len(features_b), -1, dtype=np.int64)
        best_of_b[index_b[best_b]] = index_a[best_b]
        mutual = best_of_b[index_b[best]] == index_a[best]
        counts['rejected_cross_check'] = int(np.count_nonzero(~mutual))
        best, ratio = best[mutual], ratio[mutual]
    else:
        counts['rejected_cross_check'] = 0
    chosen_a, chosen_b = index_a[best], index_b[best]
    counts['matched'] = int(chosen_a.shape[0])
    return PairMatches(
        uv_a=features_a.uv[chosen_a], uv_b=features_b.uv[chosen_b],
        index_a=chosen_a, index_b=chosen_b, distance=distance[best],
        ratio=ratio.astype(np.float32),
        correlation=np.full(chosen_a.shape[0], np.nan, dtype=np.float32),
        counts=types.MappingProxyType(counts))


# --------------------------------------------------------------------------
# Subpixel refinement
# --------------------------------------------------------------------------

def _parabola_peak(minus, centre, plus):
    """Return the offset in [-0.5, 0.5] of the peak of a parabola through 3 samples."""
    curvature = minus - 2.0 * centre + plus
    with np.errstate(divide='ignore', invalid='ignore'):
        shift = np.where(curvature < 0.0, 0.5 * (minus - plus) / curvature, 0.0)
    return np.clip(shift, -0.5, 0.5)


def refine_along_rows(gray_a, gray_b, uv_a, uv_b, config):
    """
    Refine matches of a horizontal pair by patch correlation.

    The point in image a is snapped to its pixel (the patch centre); the
    patch is correlated (zero-mean normalised cross-correlation) with image
    b at whole-pixel shifts of up to ``search_radius_px`` along the row and
    one row up and down, around the matched point; a parabola through the
    best score and its neighbours gives the subpixel position.

    Parameters
    ----------
    gray_a, gray_b : ndarray, shape (H, W), uint8
        The two single-channel images.
    uv_a, uv_b : ndarray, shape (M, 2)
        Matched positions, px.
    config : MatcherConfig
        ``patch_radius_px``, ``search_radius_px``, ``min_correlation``.

    Returns
    -------
    uv_a, uv_b : ndarray, shape (K, 2), float64
        Refined positions of the kept matches.
    correlation : ndarray, shape (K,), float32
        Their best correlation.
    kept : ndarray, shape (M,), bool
        Which input matches were kept.
    reasons : dict str -> int
        Dropped matches by reason: ``refine_border`` (patch leaves the
        image), ``refine_search_edge`` (best shift at the edge of the
        search), ``low_correlation``.

    """
    r, s = config.patch_radius_px, config.search_radius_px
    height, width = gray_a.shape
    column_a = np.rint(uv_a[:, 0]).astype(np.int64)
    row = np.rint(uv_a[:, 1]).astype(np.int64)
    column_b = np.rint(uv_b[:, 0]).astype(np.int64)
    inside = ((row - r - 1 >= 0) & (row + r + 1 < height)
              & (column_a - r >= 0) & (column_a + r < width)
              & (column_b - r - s >= 0) & (column_b + r + s < width))
    reasons = {'refine_border': int(np.count_nonzero(~inside))}
    index = np.flatnonzero(inside)
    column_a, row, column_b = column_a[index], row[index], column_b[index]
    score = correlation_scores(gray_a, gray_b, row, column_a, column_b, r, s)
    score[~np.isfinite(score)] = -1.0
    flat = score.reshape(score.shape[0], -1).argmax(axis=1)
    best_row, best_column = np.divmod(flat, 2 * s + 1)
    k = np.arange(score.shape[0])
    best = score[k, best_row, best_column]
    on_edge = (best_column == 0) | (best_column == 2 * s)
    low = best < config.min_correlation
    reasons['refine_search_edge'] = int(np.count_nonzero(on_edge))
    reasons['low_correlation'] = int(np.count_nonzero(low & ~on_edge))
    good = ~on_edge & ~low
    k, best_row, best_column = k[good], best_row[good], best_column[good]
    shift_u = _parabola_peak(score[k, best_row, best_column - 1], score[k, best_row, best_column],
                             score[k, best_row, best_column + 1])
    middle = best_row == 1
    shift_v = np.zeros(k.shape[0])
    shift_v[middle] = _parabola_peak(score[k[middle], 0, best_column[middle]],
                                     score[k[middle], 1, best_column[middle]],
                                     score[k[middle], 2, best_column[middle]])
    refined_a = np.column_stack([column_a[k], row[k]]).astype(np.float64)
    refined_b = np.column_stack([column_b[k] + (best_column - s) + shift_u,
                                 row[k] + (best_row - 1) + shift_v])
    kept = np.zeros(uv_a.shape[0], dtype=bool)
    kept[index[good]] = True
    return refined_a, refined_b, best[good].astype(np.float32), kept, reasons


# --------------------------------------------------------------------------
# The matcher
# --------------------------------------------------------------------------

class StereoMatcher:
    """
    Detect and match features of rectified images with one `MatcherConfig`.

    Holds the OpenCV detector built once from the config (rebuild the
    matcher to change settings). Not thread-safe: use one per thread.
    """

    def __init__(self, config):
        if not isinstance(config, MatcherConfig):
            raise ValueError(f'config must be a MatcherConfig, got {type(config).__name__}')
        self.config = config
        candidates = max(config.max_features,
                         int(math.ceil(config.candidate_factor * config.max_features)))
        self._fast = None
        self._border = 0
        if config.detector == 'orb':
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

    def detect(self, gray):
        """
        Detect, bucket and describe the features of one single-channel image.

        Parameters
        ----------
        gray : ndarray, shape (H, W), uint8
            The image.

        Returns
        -------
        Features

        """
        gray = _check_gray(gray, 'gray')
        config = self.config
        detector = self._fast if self._fast is not None else self._detector
        keypoints = detector.detect(gray, None)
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
        return Features(uv=uv, descriptors=descriptors, response=response, binary=self._binary)

    def match(self, gray_a, gray_b, *, features_a=None, features_b=None,
              direction=(1.0, 0.0), offset=(0.0, 0.0), refine=None):
        """
        Match two rectified images; refine horizontal pairs to subpixel.

        Parameters
        ----------
        gray_a, gray_b : ndarray, shape (H, W), uint8
            Images a (left) and b (right), same size.
        features_a, features_b : Features, optional
            Already detected features (detected here when omitted).
        direction, offset : array_like, shape (2,)
            Epipolar geometry, as for `match_features`.
        refine : bool, optional
            Subpixel refinement; default: ``config.subpixel`` when the pair
            is horizontal (``direction`` = (1, 0)).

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
        features_a = self.detect(gray_a) if features_a is None else features_a
        features_b = self.detect(gray_b) if features_b is None else features_b
        matches = match_features(features_a, features_b, self.config, direction=direction,
                                 offset=offset)
        horizontal = np.allclose(direction, (1.0, 0.0), atol=1e-9)
        if refine is None:
            refine = self.config.subpixel and horizontal
        if not refine or len(matches) == 0:
            return matches
        if not horizontal:
            raise ValueError(f'subpixel refinement needs a horizontal pair (direction (1, 0)), '
                             f'got {tuple(direction)}')
        uv_a, uv_b, correlation, kept, reasons = refine_along_rows(
            gray_a, gray_b, matches.uv_a, matches.uv_b, self.config)
        counts = dict(matches.counts)
        counts.update({f'rejected_{k}': v for k, v in reasons.items()})
        counts['matched'] = int(np.count_nonzero(kept))
        return PairMatches(
            uv_a=uv_a, uv_b=uv_b, index_a=matches.index_a[kept],
            index_b=matches.index_b[kept], distance=matches.distance[kept],
            ratio=matches.ratio[kept], correlation=correlation,
            counts=types.MappingProxyType(counts))


def _check_gray(image, name):
    image = np.asarray(image)
    if image.ndim != 2 or image.dtype != np.uint8:
        raise ValueError(f'{name} must be a single-channel uint8 image (H, W), got '
                         f'{image.dtype} with shape {image.shape}')
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f'{name} is empty ({image.shape[1]}x{image.shape[0]})')
    return image
