# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The matcher's per-match loops: Hamming distances of candidate pairs and patch correlation.

Both come in two implementations that compute the same numbers: a numba
loop (compiled with :func:`stereo_normal_ros.core.kernels.runtime.jit`: cached on
disk, no fast-math) and a numpy reference, run where numba cannot be
imported. Identity holds by construction: the Hamming distances are
integer popcounts, and the correlation's five sums (of the patch, the
window, their squares and their product) are exact integer sums of 8-bit
pixels, combined into the score by the same float64 operations in the
same order in both.
"""

import time
from typing import Any, Dict

import numpy as np

from stereo_normal_ros.core.kernels.runtime import (
    backend_or_default, jit, numba, numpy_report, read_only, warm_up_report)

__all__ = ['correlation_scores', 'pair_hamming_distances', 'warm_up']

_M1 = np.uint64(0x5555555555555555)
_M2 = np.uint64(0x3333333333333333)
_M4 = np.uint64(0x0F0F0F0F0F0F0F0F)
_H01 = np.uint64(0x0101010101010101)


# --------------------------------------------------------------------------
# Hamming distances of candidate pairs
# --------------------------------------------------------------------------

def _hamming_numpy(words_a, words_b, index_a, index_b):
    x = np.bitwise_xor(words_a[index_a], words_b[index_b])
    x -= (x >> np.uint64(1)) & _M1
    x = (x & _M2) + ((x >> np.uint64(2)) & _M2)
    x = (x + (x >> np.uint64(4))) & _M4
    x *= _H01
    x >>= np.uint64(56)
    return x.sum(axis=1, dtype=np.int64)


def _hamming_loop(words_a, words_b, index_a, index_b, out):
    width = words_a.shape[1]
    m1 = np.uint64(0x5555555555555555)
    m2 = np.uint64(0x3333333333333333)
    m4 = np.uint64(0x0F0F0F0F0F0F0F0F)
    h01 = np.uint64(0x0101010101010101)
    for p in range(index_a.shape[0]):
        a = index_a[p]
        b = index_b[p]
        total = 0
        for w in range(width):
            x = words_a[a, w] ^ words_b[b, w]
            x = x - ((x >> np.uint64(1)) & m1)
            x = (x & m2) + ((x >> np.uint64(2)) & m2)
            x = (x + (x >> np.uint64(4))) & m4
            total += np.int64((x * h01) >> np.uint64(56))
        out[p] = total


def pair_hamming_distances(words_a: np.ndarray, words_b: np.ndarray, index_a: np.ndarray,
                           index_b: np.ndarray, *, backend: str | None = None) -> np.ndarray:
    """
    Return the Hamming distance of ``words_a[index_a[p]]`` and ``words_b[index_b[p]]``.

    Parameters
    ----------
    words_a, words_b : ndarray, shape (Na, W) and (Nb, W), uint64
        Binary descriptors as 64-bit words.
    index_a, index_b : ndarray, shape (P,), int64
        The candidate pairs.
    backend : {'numba', 'numpy'}, optional
        Implementation (default: numba where it imports).

    Returns
    -------
    ndarray, shape (P,), int64
        Differing bits per pair.

    """
    words_a = np.ascontiguousarray(words_a, dtype=np.uint64)
    words_b = np.ascontiguousarray(words_b, dtype=np.uint64)
    index_a = np.ascontiguousarray(index_a, dtype=np.int64)
    index_b = np.ascontiguousarray(index_b, dtype=np.int64)
    if backend_or_default(backend) == 'numpy' or numba is None:
        return _hamming_numpy(words_a, words_b, index_a, index_b)
    out = np.empty(index_a.shape[0], dtype=np.int64)
    _hamming_compiled(words_a, words_b, index_a, index_b, out)
    return out


# --------------------------------------------------------------------------
# Zero-mean normalised cross-correlation on a grid of shifts
# --------------------------------------------------------------------------

def _score(n, sum_p, sum_pp, sum_w, sum_ww, sum_pw):
    """ZNCC from exact integer sums (float64, one order of operations)."""
    cross = n * sum_pw - sum_p * sum_w
    variance = (n * sum_pp - sum_p * sum_p) * (n * sum_ww - sum_w * sum_w)
    return cross / np.sqrt(variance)


def _scores_numpy(gray_a, gray_b, row, column_a, column_b, radius, search):
    size = 2 * radius + 1
    n = float(size * size)
    windows_a = np.lib.stride_tricks.sliding_window_view(gray_a, (size, size))
    windows_b = np.lib.stride_tricks.sliding_window_view(gray_b, (size + 2, size + 2 * search))
    patch = windows_a[row - radius, column_a - radius].astype(np.int64)
    region = windows_b[row - radius - 1, column_b - radius - search].astype(np.int64)
    sum_p = patch.sum(axis=(1, 2)).astype(np.float64)
    sum_pp = np.einsum('kij,kij->k', patch, patch).astype(np.float64)
    out = np.empty((row.shape[0], 3, 2 * search + 1), dtype=np.float64)
    for dv in range(3):
        for du in range(2 * search + 1):
            window = region[:, dv:dv + size, du:du + size]
            sum_w = window.sum(axis=(1, 2)).astype(np.float64)
            sum_ww = np.einsum('kij,kij->k', window, window).astype(np.float64)
            sum_pw = np.einsum('kij,kij->k', window, patch).astype(np.float64)
            with np.errstate(divide='ignore', invalid='ignore'):
                out[:, dv, du] = _score(n, sum_p, sum_pp, sum_w, sum_ww, sum_pw)
    return out


def _scores_loop(gray_a, gray_b, row, column_a, column_b, radius, search, out):
    size = 2 * radius + 1
    n = float(size * size)
    shifts = 2 * search + 1
    width = size + 2 * search
    patch = np.empty((size, size), dtype=np.int32)
    region = np.empty((size + 2, width), dtype=np.int32)
    for k in range(row.shape[0]):
        r0 = row[k] - radius
        ca = column_a[k] - radius
        cb = column_b[k] - radius - search
        sum_p = 0
        sum_pp = 0
        for i in range(size):
            for j in range(size):
                p = np.int32(gray_a[r0 + i, ca + j])
                patch[i, j] = p
                sum_p += p
                sum_pp += p * p
        for i in range(size + 2):
            for j in range(width):
                region[i, j] = np.int32(gray_b[r0 - 1 + i, cb + j])
        for dv in range(3):
            for du in range(shifts):
                sum_w = 0
                sum_ww = 0
                sum_pw = 0
                for i in range(size):
                    for j in range(size):
                        w = region[dv + i, du + j]
                        sum_w += w
                        sum_ww += w * w
                        sum_pw += w * patch[i, j]
                out[k, dv, du] = _score_compiled(n, float(sum_p), float(sum_pp), float(sum_w),
                                                 float(sum_ww), float(sum_pw))


def correlation_scores(gray_a: np.ndarray, gray_b: np.ndarray, row: np.ndarray,
                       column_a: np.ndarray, column_b: np.ndarray, radius: int, search: int,
                       *, backend: str | None = None) -> np.ndarray:
    """
    Return the ZNCC of each patch of image a with image b on a grid of shifts.

    The patch of match k is the ``2 radius + 1`` square of image a centred
    on (``column_a[k]``, ``row[k]``); it is compared with the same square of
    image b centred on (``column_b[k] + du - search``, ``row[k] + dv - 1``)
    for ``du`` in ``0 .. 2 search`` and ``dv`` in ``0 .. 2``. The caller
    keeps every square inside both images.

    Parameters
    ----------
    gray_a, gray_b : ndarray, shape (H, W), uint8
        The two images.
    row, column_a, column_b : ndarray, shape (K,), int64
        Patch centres, px.
    radius, search : int
        Patch half size and the search along the row, px.
    backend : {'numba', 'numpy'}, optional
        Implementation (default: numba where it imports).

    Returns
    -------
    ndarray, shape (K, 3, 2 search + 1), float64
        Scores in [-1, 1]; NaN where either square is flat.

    """
    row = np.ascontiguousarray(row, dtype=np.int64)
    column_a = np.ascontiguousarray(column_a, dtype=np.int64)
    column_b = np.ascontiguousarray(column_b, dtype=np.int64)
    if backend_or_default(backend) == 'numpy' or numba is None:
        return _scores_numpy(gray_a, gray_b, row, column_a, column_b, radius, search)
    out = np.empty((row.shape[0], 3, 2 * search + 1), dtype=np.float64)
    _scores_compiled(np.ascontiguousarray(gray_a), np.ascontiguousarray(gray_b), row,
                     column_a, column_b, radius, search, out)
    return out


if numba is not None:
    _hamming_compiled = jit(_hamming_loop)
    _score_compiled = jit(_score, inline='always')
    _scores_compiled = jit(_scores_loop)
else:
    _hamming_compiled = _score_compiled = _scores_compiled = None


def warm_up() -> Dict[str, Any]:
    """
    Compile, or load from numba's cache, the matcher's kernels for the inputs it passes.

    Returns
    -------
    dict
        ``backend``, ``seconds`` taken, and for numba ``version``,
        ``loaded_from_cache`` (True when nothing had to be compiled) and
        ``cache_error`` (why nothing is cached, or None).

    """
    start = time.perf_counter()
    if numba is None:
        return numpy_report()
    words = np.zeros((2, 4), dtype=np.uint64)
    index = np.zeros(2, dtype=np.int64)
    pair_hamming_distances(words, words, index, index, backend='numba')
    gray = np.zeros((16, 32), dtype=np.uint8)
    row = np.full(1, 8, dtype=np.int64)
    column = np.full(1, 16, dtype=np.int64)
    # Images arrive as writeable arrays or as read-only views of a message's buffer.
    for image in (gray, read_only(gray)):
        correlation_scores(image, image, row, column, column, 2, 2, backend='numba')
    return warm_up_report(start, (_hamming_compiled, _scores_compiled))
