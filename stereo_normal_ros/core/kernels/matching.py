# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The matcher's loops: Hamming distances, patch correlation and the row search.

(The census descriptors are in :mod:`~stereo_normal_ros.core.kernels.census`,
the bucketing in :mod:`~stereo_normal_ros.core.kernels.bucketing`;
:func:`warm_up` compiles them too.)

Each comes in two implementations that compute the same numbers: a numba
loop (compiled with :func:`stereo_normal_ros.core.kernels.runtime.jit`: cached on
disk, no fast-math) and a numpy reference, run where numba cannot be
imported. Identity holds by construction: the Hamming distances are
integer popcounts, and the correlation's five sums (of the patch, the
window, their squares and their product) are exact integer sums of 8-bit
pixels (the loop sums a block of matches side by side), combined into the
score by the same float64 operations in the same order in both. The row
search's sums are exact integer sums too (its loop multiplies each sampled
row of the searched image by five template taps per pass and sums the
windows from column sums: integer sums in any order), its best and
second-best choices the same comparisons in the same order (one pass in
the loop, two in numpy).
"""

from typing import Any, Dict

import numpy as np

from stereo_normal_ros.core.kernels import bucketing, census
from stereo_normal_ros.core.kernels.bucketing import strongest_per_cell
from stereo_normal_ros.core.kernels.census import census_descriptors
from stereo_normal_ros.core.kernels.runtime import (
    backend_or_default, jit, numba, read_only, warm_up_kernels)

__all__ = ['correlation_scores', 'pair_hamming_distances', 'row_search', 'warm_up']

_M1 = np.uint64(0x5555555555555555)
_M2 = np.uint64(0x3333333333333333)
_M4 = np.uint64(0x0F0F0F0F0F0F0F0F)
_H01 = np.uint64(0x0101010101010101)
# The row search multiplies a sampled row by this many template taps per pass.
_TAP_GROUP = 5
# The patch correlation sums this many matches side by side.
_SCORE_BLOCK = 64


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


def _scores_loop(gray_a, gray_b, row, column_a, column_b, radius, search, patch, region,
                 column_sum, column_square, sums, patch_sums, out):
    # A block of matches at a time, each pixel's values of the block side
    # by side (patch[tap, m], region[pixel, m]): every sum is a loop along
    # the block, the same integer sums as pixel by pixel.
    size = 2 * radius + 1
    n = float(size * size)
    shifts = 2 * search + 1
    width = size + 2 * search
    block = patch.shape[1]
    acc = sums[0]
    sw = sums[1]
    sww = sums[2]
    sum_p = patch_sums[0]
    sum_pp = patch_sums[1]
    for k0 in range(0, row.shape[0], block):
        kb = min(block, row.shape[0] - k0)
        for m in range(kb):
            k = k0 + m
            r0 = row[k] - radius
            ca = column_a[k] - radius
            cb = column_b[k] - radius - search
            total = 0
            squares = 0
            for i in range(size):
                for j in range(size):
                    p = np.int32(gray_a[r0 + i, ca + j])
                    patch[i * size + j, m] = p
                    total += p
                    squares += p * p
            sum_p[m] = total
            sum_pp[m] = squares
            for i in range(size + 2):
                for j in range(width):
                    region[i * width + j, m] = np.int32(gray_b[r0 - 1 + i, cb + j])
        for dv in range(3):
            for c in range(width):
                cs = column_sum[c]
                cq = column_square[c]
                for m in range(kb):
                    cs[m] = 0
                    cq[m] = 0
                for i in range(size):
                    pixels = region[(dv + i) * width + c]
                    for m in range(kb):
                        w = pixels[m]
                        cs[m] += w
                        cq[m] += w * w
            for du in range(shifts):
                for m in range(kb):
                    acc[m] = 0
                    sw[m] = 0
                    sww[m] = 0
                for j in range(size):
                    cs = column_sum[du + j]
                    cq = column_square[du + j]
                    for m in range(kb):
                        sw[m] += cs[m]
                        sww[m] += cq[m]
                for i in range(size):
                    for j in range(size):
                        taps = patch[i * size + j]
                        pixels = region[(dv + i) * width + du + j]
                        for m in range(kb):
                            acc[m] += taps[m] * pixels[m]
                for m in range(kb):
                    out[k0 + m, dv, du] = _score_compiled(
                        n, float(sum_p[m]), float(sum_pp[m]), float(sw[m]), float(sww[m]),
                        float(acc[m]))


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
    size, width = 2 * radius + 1, 2 * radius + 1 + 2 * search
    block = _SCORE_BLOCK
    # int32 sums are exact: at most (2 * 15 + 1) ** 2 pixels of 255 ** 2.
    _scores_compiled(np.ascontiguousarray(gray_a), np.ascontiguousarray(gray_b), row,
                     column_a, column_b, radius, search,
                     np.empty((size * size, block), dtype=np.int32),
                     np.empty(((size + 2) * width, block), dtype=np.int32),
                     np.empty((width, block), dtype=np.int32),
                     np.empty((width, block), dtype=np.int32),
                     np.empty((3, block), dtype=np.int32),
                     np.empty((2, block), dtype=np.int64), out)
    return out


# --------------------------------------------------------------------------
# The row search: a sampled patch correlated along one row of the other image
# --------------------------------------------------------------------------

def _search_bounds(width, first, last, radius):
    """Return the searched centres clipped to the image: [low, high], high < low when none."""
    return np.maximum(first, radius), np.minimum(last, width - 1 - radius)


def _row_search_numpy(gray_t, gray_s, rows, columns, first, last, radius, step):
    taps = radius // step
    offsets = np.arange(-taps, taps + 1) * step
    oi = np.repeat(offsets, offsets.size)
    oj = np.tile(offsets, offsets.size)
    n = float(oi.size)
    low, high = _search_bounds(gray_s.shape[1], first, last, radius)
    k_all = rows.shape[0]
    best = np.full(k_all, -1, dtype=np.int64)
    best_score = np.full(k_all, -np.inf)
    second_score = np.full(k_all, -np.inf)
    span = int(max(0, (high - low + 1).max(initial=0)))
    for start in range(0, k_all, 256):
        k = np.arange(start, min(start + 256, k_all))
        if span == 0:
            break
        patch = gray_t[rows[k, None] + oi, columns[k, None] + oj].astype(np.int64)
        x = low[k, None] + np.arange(span)                        # (K, Q) centres
        inside = x <= high[k, None]
        xs = np.minimum(x, gray_s.shape[1] - 1 - radius)
        window = gray_s[rows[k, None, None] + oi, xs[:, :, None] + oj].astype(np.int64)
        sp = patch.sum(axis=1).astype(np.float64)
        spp = (patch * patch).sum(axis=1).astype(np.float64)
        a = np.einsum('kt,kqt->kq', patch, window).astype(np.float64)
        b = window.sum(axis=2).astype(np.float64)
        c = (window * window).sum(axis=2).astype(np.float64)
        vp = n * spp - sp * sp
        with np.errstate(divide='ignore', invalid='ignore'):
            score = (n * a - sp[:, None] * b) / np.sqrt(vp[:, None] * (n * c - b * b))
        score[~inside | np.isnan(score)] = -np.inf
        q = score.argmax(axis=1)
        top = score[np.arange(k.size), q]
        found = np.isfinite(top)
        best[k[found]] = low[k[found]] + q[found]
        best_score[k[found]] = top[found]
        far = np.abs(np.arange(span)[None, :] - q[:, None]) > 1
        rest = np.where(far, score, -np.inf).max(axis=1, initial=-np.inf)
        second_score[k[found]] = rest[found]
    return best, best_score, second_score, low, high


def _row_search_loop(gray_t, gray_s, rows, columns, low, high, radius, step, template, lines,
                     column_sums, sums, scores, best, best_score, second_score):
    taps = radius // step
    size = 2 * taps + 1
    groups = template.shape[1] // _TAP_GROUP
    n = float(size * size)
    reach = taps * step                          # the outermost samples' offset
    column_sum = column_sums[0]
    column_square = column_sums[1]
    acc = sums[0]
    sw = sums[1]
    sww = sums[2]
    for k in range(rows.shape[0]):
        best[k] = -1
        best_score[k] = -np.inf
        second_score[k] = -np.inf
        count = high[k] - low[k] + 1
        if count <= 0:
            continue
        span = count + 2 * reach
        r0 = rows[k] - reach
        c0 = columns[k] - reach
        x0 = low[k] - reach
        sp = 0
        spp = 0
        for i in range(size):
            for j in range(size):
                p = np.int32(gray_t[r0 + i * step, c0 + j * step])
                template[i, j] = p
                sp += p
                spp += np.int64(p) * p
        for x in range(span):
            column_sum[x] = 0
            column_square[x] = 0
        for q in range(count):
            acc[q] = 0
        for i in range(size):
            # One sampled row of the searched image: its pixels, their sums
            # down the sampled rows, and the template's products with it,
            # five taps per pass (the columns past the template are zero).
            source = gray_s[r0 + i * step, x0:x0 + span]
            line = lines[i]
            for x in range(span):
                w = np.int32(source[x])
                line[x] = w
                column_sum[x] += w
                column_square[x] += w * w
            for g in range(groups):
                j = _TAP_GROUP * g
                p0 = template[i, j]
                p1 = template[i, j + 1]
                p2 = template[i, j + 2]
                p3 = template[i, j + 3]
                p4 = template[i, j + 4]
                l0 = line[j * step:]
                l1 = line[(j + 1) * step:]
                l2 = line[(j + 2) * step:]
                l3 = line[(j + 3) * step:]
                l4 = line[(j + 4) * step:]
                for q in range(count):
                    acc[q] += p0 * l0[q] + p1 * l1[q] + p2 * l2[q] + p3 * l3[q] + p4 * l4[q]
        for q in range(count):
            sw[q] = 0
            sww[q] = 0
        for j in range(size):
            sums_j = column_sum[j * step:]
            squares_j = column_square[j * step:]
            for q in range(count):
                sw[q] += sums_j[q]
                sww[q] += squares_j[q]
        sp_f = float(sp)
        vp = n * float(spp) - sp_f * sp_f
        score = scores[:count]
        for q in range(count):
            b = float(sw[q])
            score[q] = (n * float(acc[q]) - sp_f * b) / np.sqrt(vp * (n * float(sww[q]) - b * b))
        # The best (the first of equals) and the best more than 1 px from
        # it, in one pass: when a new best comes at q, the best so far of
        # the centres up to q - 2 is the second.
        top = -np.inf
        at = -1
        rest = -np.inf
        up_to_before = -np.inf                   # the best of the centres up to q - 2
        up_to_last = -np.inf                     # ... up to q - 1
        for q in range(count):
            s = score[q]
            if s > top:
                top = s
                at = q
                rest = up_to_before
            elif q - at > 1 and s > rest:
                rest = s
            up_to_before = up_to_last
            if s > up_to_last:
                up_to_last = s
        if at < 0:
            continue
        best[k] = low[k] + at
        best_score[k] = top
        second_score[k] = rest


def row_search(gray_t: np.ndarray, gray_s: np.ndarray, rows: np.ndarray, columns: np.ndarray,
               first: np.ndarray, last: np.ndarray, radius: int, step: int,
               *, backend: str | None = None) -> tuple:
    """
    Find where a sampled patch of one image correlates best along the same row of another.

    The template of point k is image t's ``2 radius + 1`` square centred on
    (``columns[k]``, ``rows[k]``), sampled every ``step`` px (``radius //
    step`` taps on each side). It is compared by zero-mean normalised
    cross-correlation with the same samples of image s centred on
    (x, ``rows[k]``) for every whole x in ``[first[k], last[k]]`` whose
    square lies inside image s. The caller keeps the template inside image t.

    Parameters
    ----------
    gray_t, gray_s : ndarray, shape (H, W), uint8
        The template's image and the searched image.
    rows, columns : ndarray, shape (K,), int64
        Template centres, px.
    first, last : ndarray, shape (K,), int64
        Searched centres of each template in image s, px (inclusive).
    radius, step : int
        Half size of the square and the sampling step, px (1 <= step <= radius).
    backend : {'numba', 'numpy'}, optional
        Implementation (default: numba where it imports).

    Returns
    -------
    best : ndarray, shape (K,), int64
        Column of the best correlation (the first of equals); -1 when no
        centre was searched or every window was flat.
    best_score, second_score : ndarray, shape (K,), float64
        The best correlation and the best more than 1 px away from it
        (-inf when there is none).
    low, high : ndarray, shape (K,), int64
        The searched centres after clipping to the image (none when high < low).

    """
    rows, columns, first, last = (np.ascontiguousarray(a, dtype=np.int64)
                                  for a in (rows, columns, first, last))
    if backend_or_default(backend) == 'numpy' or numba is None:
        return _row_search_numpy(gray_t, gray_s, rows, columns, first, last, radius, step)
    low, high = _search_bounds(gray_s.shape[1], first, last, radius)
    k = rows.shape[0]
    best = np.empty(k, dtype=np.int64)
    best_score = np.empty(k)
    second_score = np.empty(k)
    widest = int(max(0, (high - low + 1).max(initial=0)))
    size = 2 * (radius // step) + 1
    groups = -(-size // _TAP_GROUP)
    # The template's taps, padded with zero taps to whole groups of five,
    # and the sampled rows, long enough for the padded taps' reads.
    template = np.zeros((size, _TAP_GROUP * groups), dtype=np.int32)
    width = widest + _TAP_GROUP * groups * step + 1
    lines = np.zeros((size, width), dtype=np.int32)
    # int32 sums are exact: at most (2 * 15 + 1) ** 2 taps of 255 ** 2.
    column_sums = np.empty((2, width), dtype=np.int32)
    sums = np.empty((3, widest + 1), dtype=np.int32)
    scores = np.empty(widest + 1)
    _row_search_compiled(np.ascontiguousarray(gray_t), np.ascontiguousarray(gray_s), rows,
                         columns, low, high, radius, step, template, lines, column_sums, sums,
                         scores, best, best_score, second_score)
    return best, best_score, second_score, low, high


if numba is not None:
    _hamming_compiled = jit(_hamming_loop)
    _score_compiled = jit(_score, inline='always')
    _scores_compiled = jit(_scores_loop)
    _row_search_compiled = jit(_row_search_loop)
else:
    _hamming_compiled = _score_compiled = _scores_compiled = None
    _row_search_compiled = None


def warm_up() -> Dict[str, Any]:
    """
    Compile, or load from numba's cache, the matcher's kernels for the inputs it passes.

    Returns
    -------
    dict
        The report of :func:`~stereo_normal_ros.core.kernels.runtime.warm_up_kernels`
        (``backend``, ``seconds``, whether anything was compiled).

    """
    return warm_up_kernels(_warm_up_calls,
                           (_hamming_compiled, _scores_compiled, _row_search_compiled)
                           + census.compiled_kernels() + bucketing.compiled_kernels())


def _warm_up_calls() -> None:
    """Call each numba kernel on small inputs of every type the matcher passes."""
    words = np.zeros((2, 4), dtype=np.uint64)
    index = np.zeros(2, dtype=np.int64)
    pair_hamming_distances(words, words, index, index, backend='numba')
    gray = np.zeros((16, 32), dtype=np.uint8)
    row = np.full(1, 8, dtype=np.int64)
    column = np.full(1, 16, dtype=np.int64)
    # Images arrive as writeable arrays or as read-only views of a message's buffer.
    for image in (gray, read_only(gray)):
        correlation_scores(image, image, row, column, column, 2, 2, backend='numba')
        row_search(image, image, row, column, column - 4, column + 4, 2, 1, backend='numba')
        census_descriptors(image, column, row, 3, 4, backend='numba')
    strongest_per_cell(np.zeros(2, dtype=np.int64), np.zeros(2), 1, 1, 2, backend='numba')
