# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Subpixel refinement of horizontal matches by zero-mean normalised cross-correlation.

numpy and the compiled correlation; no ROS.
"""

import numpy as np

from stereo_normal_ros.core.kernels.matching import correlation_scores
from stereo_normal_ros.core.matching.config import MatcherConfig

__all__ = ['refine_along_rows']


def _parabola_peak(minus, centre, plus):
    """Return the offset in [-0.5, 0.5] of the peak of a parabola through 3 samples."""
    curvature = minus - 2.0 * centre + plus
    with np.errstate(divide='ignore', invalid='ignore'):
        shift = np.where(curvature < 0.0, 0.5 * (minus - plus) / curvature, 0.0)
    return np.clip(shift, -0.5, 0.5)


def refine_along_rows(gray_a: np.ndarray, gray_b: np.ndarray, uv_a: np.ndarray,
                      uv_b: np.ndarray, config: MatcherConfig
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                 dict[str, int]]:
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
