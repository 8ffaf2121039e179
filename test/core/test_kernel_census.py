# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The census descriptor: numba and numpy give the same bytes, and the right bits."""

import numpy as np
import pytest
from stereo_normal_ros.core.kernels.census import census_descriptors
from stereo_normal_ros.core.kernels.runtime import numba, read_only

BACKENDS = ['numpy'] + (['numba'] if numba is not None else [])


@pytest.mark.parametrize('backend', BACKENDS)
def test_each_brighter_pixel_sets_its_bit_in_reading_order(backend):
    gray = np.full((20, 30), 10, dtype=np.uint8)
    gray[7, 11] = 200                            # first of the 7 x 9 window around (10, 15)
    gray[13, 19] = 11                            # last one: bit 61
    gray[10, 14] = 9                             # darker: no bit
    descriptor = census_descriptors(gray, np.array([15]), np.array([10]), 3, 4,
                                    backend=backend)
    assert descriptor.dtype == np.uint8 and descriptor.shape == (1, 8)
    assert descriptor[0].tolist() == [0x80, 0, 0, 0, 0, 0, 0, 0x04]
    # Equal to the centre is not brighter; the centre itself is left out.
    gray[10, 15] = 200
    assert not census_descriptors(gray, np.array([15]), np.array([10]), 3, 4,
                                  backend=backend).any()


@pytest.mark.skipif(numba is None, reason='numba is not installed')
@pytest.mark.parametrize('half_rows, half_columns', [(3, 4), (1, 1), (2, 6), (4, 3), (0, 2)])
def test_numba_and_numpy_census_are_identical(half_rows, half_columns):
    rng = np.random.default_rng(11)
    gray = rng.integers(0, 256, (60, 80), dtype=np.uint8)
    gray[20:30] //= 32                           # ties with the centre
    rows = rng.integers(half_rows, 60 - half_rows, 500)
    columns = rng.integers(half_columns, 80 - half_columns, 500)
    expected = census_descriptors(gray, columns, rows, half_rows, half_columns,
                                  backend='numpy')
    for image in (gray, read_only(gray)):
        np.testing.assert_array_equal(
            census_descriptors(image, columns, rows, half_rows, half_columns, backend='numba'),
            expected)
    assert census_descriptors(gray, columns[:0], rows[:0], half_rows, half_columns,
                              backend='numba').shape == (0, 8)


def test_a_window_beyond_64_bits_is_refused():
    with pytest.raises(ValueError, match='needs more than 64 bits'):
        census_descriptors(np.zeros((20, 20), np.uint8), np.array([9]), np.array([9]), 3, 5)
