# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Tests of the correction's line models: the concurrency determinants and their Jacobian."""

import itertools

from correction_rigs import paper_rows, rig_anchors, SIZE, SPREAD
import numpy as np
import pytest
from stereo_normal_ros.core.concurrency import concurrency_system, MODELS
from stereo_normal_ros.core.correction_sim import simulate_rig


@pytest.mark.parametrize('model', MODELS)
def test_determinant_is_the_exact_3x3_determinant(model):
    rig = simulate_rig(4, 6, model=model, seed=11)
    rng = np.random.default_rng(1)
    corrections = rng.uniform(-1, 1, (4, 2)) * SIZE[model]
    system = concurrency_system(rig.observations, rig_anchors(rig), corrections, model=model)
    rows = paper_rows(rig, corrections)
    expected = [np.linalg.det(rows[m, list(system.triples[t])])
                for m, t in zip(system.mark_index, system.triple_index)]
    assert system.residuals.shape == (6 * 4,)
    np.testing.assert_allclose(system.residuals, expected, rtol=1e-9,
                               atol=1e-12 * np.abs(expected).max())


@pytest.mark.parametrize('model', MODELS)
def test_jacobian_matches_central_finite_differences(model):
    rig = simulate_rig(5, 8, model=model, seed=3, depth_spread=SPREAD[model], visibility=0.8)
    rng = np.random.default_rng(2)
    corrections = rng.uniform(-1, 1, (5, 2)) * SIZE[model]
    system = concurrency_system(rig.observations, rig_anchors(rig), corrections, model=model)
    step = 1e-4 * SIZE[model]
    numeric = np.empty_like(system.jacobian)
    for k in range(10):
        delta = np.zeros(10)
        delta[k] = step
        plus = concurrency_system(rig.observations, rig_anchors(rig),
                                  corrections + delta.reshape(5, 2), model=model)
        minus = concurrency_system(rig.observations, rig_anchors(rig),
                                   corrections - delta.reshape(5, 2), model=model)
        numeric[:, k] = (plus.residuals - minus.residuals) / (2 * step)
    assert system.jacobian.shape == (system.residuals.size, 10)
    np.testing.assert_allclose(system.jacobian, numeric, rtol=0,
                               atol=1e-7 * np.abs(numeric).max())


def test_all_triples_are_used():
    rig = simulate_rig(6, 3, model='plate', seed=0)
    system = concurrency_system(rig.observations, rig.principal_points, model='plate')
    assert [tuple(t) for t in system.triples] == list(itertools.combinations(range(6), 3))
    assert system.residuals.size == 20 * 3
