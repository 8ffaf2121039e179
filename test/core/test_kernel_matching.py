# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The matcher's loops: numba and numpy give the same numbers, and the right ones."""

import cv2
import numpy as np
import pytest
from stereo_normal_ros.core.kernels.matching import (
    correlation_scores, pair_hamming_distances, row_search)
from stereo_normal_ros.core.kernels.runtime import numba

BACKENDS = ['numpy'] + (['numba'] if numba is not None else [])


@pytest.mark.parametrize('backend', BACKENDS)
def test_pair_hamming_distances_agree_with_opencv(backend):
    rng = np.random.default_rng(4)
    a = rng.integers(0, 256, (40, 32), dtype=np.uint8)
    b = rng.integers(0, 256, (30, 32), dtype=np.uint8)
    index_a = rng.integers(0, 40, 200)
    index_b = rng.integers(0, 30, 200)
    expected = [cv2.norm(a[i], b[j], cv2.NORM_HAMMING) for i, j in zip(index_a, index_b)]
    got = pair_hamming_distances(a.view(np.uint64), b.view(np.uint64), index_a, index_b,
                                 backend=backend)
    np.testing.assert_array_equal(got, expected)
    assert pair_hamming_distances(a.view(np.uint64), b.view(np.uint64), index_a[:0],
                                  index_b[:0], backend=backend).shape == (0,)


@pytest.mark.parametrize('backend', BACKENDS)
def test_correlation_scores_of_a_known_shift(backend):
    rng = np.random.default_rng(5)
    a = rng.integers(0, 256, (40, 60), dtype=np.uint8)
    b = np.roll(a, -3, axis=1)                   # b[v, u] = a[v, u + 3]
    row, column_a, column_b = np.array([20, 21]), np.array([30, 25]), np.array([28, 22])
    score = correlation_scores(a, b, row, column_a, column_b, 4, 2, backend=backend)
    assert score.shape == (2, 3, 5)
    assert score[0, 1, 1] == pytest.approx(1.0)  # column 28 - 2 + 1 = 27 = 30 - 3
    assert score[1, 1, 2] == pytest.approx(1.0)  # column 22 = 25 - 3, same row
    assert np.all(score <= 1.0 + 1e-12) and np.all(score >= -1.0 - 1e-12)
    down = np.roll(b, 1, axis=0)                 # down[v] = b[v - 1]: one row lower
    assert correlation_scores(a, down, row, column_a, column_b, 4, 2,
                              backend=backend)[0, 2, 1] == pytest.approx(1.0)
    flat = np.full((40, 60), 7, np.uint8)
    assert np.all(np.isnan(correlation_scores(flat, b, row, column_a, column_b, 4, 2,
                                              backend=backend)))


@pytest.mark.skipif(numba is None, reason='numba is not installed')
def test_numba_and_numpy_correlation_are_identical():
    rng = np.random.default_rng(6)
    a = rng.integers(0, 256, (80, 120), dtype=np.uint8)
    b = rng.integers(0, 256, (80, 120), dtype=np.uint8)
    row = rng.integers(8, 72, 300)
    column_a = rng.integers(8, 112, 300)
    column_b = rng.integers(10, 110, 300)
    # 300 matches: whole blocks of the compiled loop and a part block.
    for radius, search in ((4, 2), (3, 3), (7, 1)):
        np.testing.assert_array_equal(
            correlation_scores(a, b, row, column_a, column_b, radius, search, backend='numba'),
            correlation_scores(a, b, row, column_a, column_b, radius, search, backend='numpy'))
    assert correlation_scores(a, b, row[:0], column_a[:0], column_b[:0], 4, 2,
                              backend='numba').shape == (0, 3, 5)


@pytest.mark.parametrize('backend', BACKENDS)
def test_row_search_finds_a_known_shift_and_its_second_best(backend):
    rng = np.random.default_rng(7)
    a = rng.integers(0, 256, (40, 120), dtype=np.uint8)
    b = np.roll(a, -9, axis=1)                   # b[v, u] = a[v, u + 9]: disparity 9
    rows, columns = np.array([20, 12, 30]), np.array([60, 100, 7])
    best, top, second, low, high = row_search(a, b, rows, columns, columns - 40, columns,
                                              4, 2, backend=backend)
    assert best[:2].tolist() == [51, 91] and np.all(top[:2] == pytest.approx(1.0))
    assert np.all(second[:2] < 0.9)              # random texture: nothing else alike
    assert low.tolist() == [20, 60, 4] and high.tolist() == [60, 100, 7]
    # Nothing to search: the clipped range is empty.
    none = row_search(a, b, rows, columns, columns + 200, columns + 210, 4, 2, backend=backend)
    assert none[0].tolist() == [-1, -1, -1] and np.all(np.isneginf(none[1]))
    flat = np.full((40, 120), 9, np.uint8)
    assert np.all(row_search(a, flat, rows, columns, columns - 40, columns, 4, 2,
                             backend=backend)[0] == -1)


@pytest.mark.skipif(numba is None, reason='numba is not installed')
def test_numba_and_numpy_row_search_are_identical():
    from stereo_normal_ros.tools.real_pair import load_motorcycle
    pair = load_motorcycle()
    gray = [cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) for image in (pair.left, pair.right)]
    rng = np.random.default_rng(8)
    rows = rng.integers(16, 484, 400)
    columns = rng.integers(16, 725, 400)
    # Templates of 3 to 31 taps a row: whole groups of five taps and padded ones.
    for radius, step in ((4, 2), (4, 1), (3, 3), (6, 4), (5, 1), (7, 1), (15, 1), (15, 2)):
        first = columns - rng.integers(0, 120, 400)
        last = first + rng.integers(-3, 90, 400)
        numba_result = row_search(*gray, rows, columns, first, last, radius, step,
                                  backend='numba')
        numpy_result = row_search(*gray, rows, columns, first, last, radius, step,
                                  backend='numpy')
        for got, expected in zip(numba_result, numpy_result):
            np.testing.assert_array_equal(got, expected)


@pytest.mark.parametrize('backend', BACKENDS)
def test_row_search_ties_take_the_first_best_and_the_next_as_second(backend):
    # A texture of period 7: equal best correlations every 7 px.
    rng = np.random.default_rng(10)
    a = np.tile(rng.integers(0, 256, (40, 7), dtype=np.uint8), (1, 20))
    searched = a.copy()
    searched[:, 50:] = 50                        # flat: windows centred at 54 and on score none
    rows = np.array([20, 20, 15])
    columns = np.array([60, 61, 70])
    best, top, second, low, _ = row_search(a, searched, rows, columns, columns - 40, columns,
                                           4, 2, backend=backend)
    assert low.tolist() == [20, 21, 30]
    assert best.tolist() == [25, 26, 35]         # the first of the equal bests
    assert np.all(top == pytest.approx(1.0)) and np.all(second == pytest.approx(1.0))
