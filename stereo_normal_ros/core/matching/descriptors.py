# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Descriptor matching under the epipolar constraint: features in, matched pairs out.

Candidate pairs come from sorting by the coordinate across the base and one
``searchsorted``; descriptor distances are computed for the candidate pairs
only (Hamming distance with 64-bit popcounts for binary descriptors, L2 for
SIFT); best, second best and the cross-check are group reductions over the
sorted pairs.

numpy only (and the compiled Hamming distances); no ROS.
"""

from dataclasses import dataclass
import types

import numpy as np
import numpy.typing as npt

from stereo_normal_ros.core.kernels.matching import pair_hamming_distances
from stereo_normal_ros.core.matching.config import MatcherConfig

__all__ = ['Features', 'PairMatches', 'bucket_indices', 'hamming_distances', 'match_features']


# Lowe's ratio for a row band that holds a single candidate: nothing to be
# confused with, so it passes the ratio test.
_SINGLE_CANDIDATE_RATIO = 0.0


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

    def __len__(self) -> int:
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

    def __len__(self) -> int:
        """Return the number of matches."""
        return self.uv_a.shape[0]


# --------------------------------------------------------------------------
# Bucketing
# --------------------------------------------------------------------------

def bucket_indices(uv: npt.ArrayLike, response: npt.ArrayLike, image_size: tuple[int, int],
                   count: int, grid_columns: int, grid_rows: int) -> np.ndarray:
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


def hamming_distances(words_a: np.ndarray, words_b: np.ndarray) -> np.ndarray:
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


def match_features(features_a: Features, features_b: Features, config: MatcherConfig, *,
                   direction: npt.ArrayLike = (1.0, 0.0),
                   offset: npt.ArrayLike = (0.0, 0.0)) -> PairMatches:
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
