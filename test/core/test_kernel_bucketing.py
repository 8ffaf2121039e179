# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Bucketing: numba and numpy pick the same points, and the right ones."""

import numpy as np
import pytest
from stereo_normal_ros.core.kernels.bucketing import strongest_per_cell
from stereo_normal_ros.core.kernels.runtime import numba

BACKENDS = ['numpy'] + (['numba'] if numba is not None else [])


@pytest.mark.parametrize('backend', BACKENDS)
def test_strongest_per_cell_fills_cells_then_the_strongest(backend):
    cell = np.array([0, 0, 0, 1, 1, 2])
    response = np.array([5.0, 9.0, 9.0, 1.0, 3.0, 2.0])
    # Each cell's best one, strongest first; ties by index.
    assert strongest_per_cell(cell, response, 3, 1, 3, backend=backend).tolist() == [1, 4, 5]
    # A budget beyond the cells' share: the strongest of the rest fill it.
    assert strongest_per_cell(cell, response, 3, 1, 5, backend=backend).tolist() == \
        [1, 2, 0, 4, 5]
    # More kept than the budget: the strongest of those kept.
    assert strongest_per_cell(cell, response, 3, 2, 2, backend=backend).tolist() == [1, 2]
    assert strongest_per_cell(cell[:0], response[:0], 3, 2, 2, backend=backend).shape == (0,)


@pytest.mark.skipif(numba is None, reason='numba is not installed')
def test_numba_and_numpy_bucketing_are_identical():
    rng = np.random.default_rng(9)
    cell = rng.integers(0, 48, 6000)
    response = rng.integers(10, 60, 6000).astype(np.float64)    # FAST's integer responses tie
    # Whole numbers of a narrow range (ordered by counting), negative ones,
    # a range too wide to count, and fractions (both ordered by merge sort).
    for strengths in (response, response - 35.0, response * 3000.0, response + 0.5,
                      rng.normal(0.0, 1.0, 6000)):
        for per_cell, count in ((42, 2000), (1, 30), (200, 4000), (100, 7000), (5, 100)):
            np.testing.assert_array_equal(
                strongest_per_cell(cell, strengths, 48, per_cell, count, backend='numba'),
                strongest_per_cell(cell, strengths, 48, per_cell, count, backend='numpy'))
