# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Tests of the gauge of the principal-point correction."""

import math

from correction_rigs import rig_anchors, SIZE, SPREAD
import numpy as np
import pytest
from stereo_normal_ros.core.concurrency import concurrency_system, MODELS
from stereo_normal_ros.core.correction_sim import simulate_rig
from stereo_normal_ros.core.gauge import (
    gauge_basis, GAUGE_NAMES, pair_reference_map, pair_referenced_corrections, remove_gauge)


@pytest.mark.parametrize('model', MODELS)
@pytest.mark.parametrize('n', [3, 4, 6])
def test_gauge_is_exactly_the_null_space_at_the_truth(model, n):
    rig = simulate_rig(n, 15, model=model, noise=0.0, seed=n, depth_spread=SPREAD[model])
    system = concurrency_system(rig.observations, rig_anchors(rig), rig.true_corrections,
                                model=model)
    assert np.abs(system.residuals).max() < 1e-9 * np.abs(
        concurrency_system(rig.observations, rig_anchors(rig), model=model).residuals).max()
    _, s, vt = np.linalg.svd(system.jacobian)
    assert np.all(s[-3:] < 1e-12 * s[0])            # three null directions ...
    assert s[-4] > 1e-2 * s[0]                       # ... and no more
    gauge = rig.true_gauge()
    np.testing.assert_allclose(gauge @ gauge.T, np.eye(3), atol=1e-14)
    null = vt[-3:]
    # The same subspace: equal orthogonal projectors.
    np.testing.assert_allclose(null.T @ null, gauge.T @ gauge, atol=1e-9)


@pytest.mark.parametrize('model', MODELS)
def test_finite_moves_along_the_gauge_keep_the_lines_concurrent(model):
    rig = simulate_rig(4, 10, model=model, noise=0.0, seed=5)
    anchors = rig_anchors(rig)
    layout = anchors + rig.true_corrections if model == 'plate' else anchors
    shift = np.array([0.3, -0.2]) * SIZE[model]
    scaling = 1e-3 * (layout - layout.mean(axis=0))
    moved = rig.true_corrections + shift + scaling
    scale = np.abs(concurrency_system(rig.observations, anchors, model=model).residuals).max()
    residuals = concurrency_system(rig.observations, anchors, moved, model=model).residuals
    assert np.abs(residuals).max() < 1e-9 * scale


def test_gauge_basis_rows_are_named_shifts_and_scale():
    anchors = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]])
    gauge = gauge_basis(anchors, model='digital')
    assert GAUGE_NAMES == ('shift_x', 'shift_y', 'scale')
    np.testing.assert_allclose(gauge[0], np.array([1, 0, 1, 0, 1, 0]) / math.sqrt(3))
    np.testing.assert_allclose(gauge[1], np.array([0, 1, 0, 1, 0, 1]) / math.sqrt(3))
    centred = (anchors - anchors.mean(axis=0)).ravel()
    np.testing.assert_allclose(gauge[2], centred / np.linalg.norm(centred))


def test_coincident_layout_is_rejected():
    with pytest.raises(ValueError, match='all anchors coincide'):
        gauge_basis(np.ones((3, 2)), model='digital')


def test_remove_gauge_leaves_what_concurrency_sees():
    anchors = np.array([[0.0, 0.0], [2.0, 0.0], [0.5, 2.0], [-1.0, 1.0]])
    gauge = gauge_basis(anchors, model='digital')
    rng = np.random.default_rng(4)
    vector = rng.normal(size=8)
    free = remove_gauge(gauge, vector)
    np.testing.assert_allclose(gauge @ free, 0.0, atol=1e-12)
    np.testing.assert_allclose(remove_gauge(gauge, free), free, atol=1e-12)
    np.testing.assert_allclose(remove_gauge(gauge, gauge[2]), 0.0, atol=1e-12)


def test_pair_referenced_corrections_fix_the_pair_and_agree_with_the_map():
    anchors = np.array([[0.0, 0.0], [2.0, 0.0], [0.5, 2.0], [-1.0, 1.0]])
    gauge = gauge_basis(anchors, model='digital')
    rng = np.random.default_rng(5)
    corrections = rng.normal(size=(4, 2))
    referenced = pair_referenced_corrections(corrections, gauge, anchors, (0, 1))
    # The same gauge family: equal observable parts.
    np.testing.assert_allclose(remove_gauge(gauge, referenced.ravel()),
                               remove_gauge(gauge, corrections.ravel()), atol=1e-12)
    # The pair's mean correction and its differential one along the base are zero.
    np.testing.assert_allclose(referenced[[0, 1]].mean(axis=0), 0.0, atol=1e-12)
    assert (referenced[1] - referenced[0])[0] == pytest.approx(0.0, abs=1e-12)
    mapping = pair_reference_map(gauge, anchors, (0, 1))
    np.testing.assert_allclose(mapping @ corrections.ravel(), referenced.ravel(), atol=1e-12)
