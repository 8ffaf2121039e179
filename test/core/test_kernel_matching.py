# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The matcher's loops: numba and numpy give the same numbers, and the right ones."""

import cv2
import numpy as np
import pytest
from stereo_normal_ros.core.kernels.matching import correlation_scores, pair_hamming_distances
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
    for radius, search in ((4, 2), (3, 3), (7, 1)):
        np.testing.assert_array_equal(
            correlation_scores(a, b, row, column_a, column_b, radius, search, backend='numba'),
            correlation_scores(a, b, row, column_a, column_b, radius, search, backend='numpy'))
