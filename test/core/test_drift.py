# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Tests of the principal-point drift estimator, and the correction on the same tracks."""

import math

import numpy as np
from nview_scenes import drift_scene, gauge_free, random_rig
import pytest

from stereo_normal_ros.core.correction import correct_principal_points
from stereo_normal_ros.core.drift import estimate_drift
from stereo_normal_ros.core.gauge import gauge_basis, pair_reference_map
from stereo_normal_ros.core.nview import NormalRig, project_tracks, track_residuals


def test_drift_is_the_mean_residual_when_every_track_is_seen_by_every_camera():
    rng = np.random.default_rng(30)
    rig = random_rig(rng, 4)
    uv = drift_scene(rng, rig, rng.normal(size=(4, 2)), 500, outliers=0.0, hide=0.0)
    residuals, _, _ = track_residuals(rig, uv)
    estimate = estimate_drift(rig, uv)
    np.testing.assert_allclose(estimate.offsets_px, residuals.mean(axis=0), atol=1e-10)
    assert estimate.tracks_used == 500 and estimate.gauge_reference is None
    assert estimate.inliers.all()


def test_injected_offsets_are_recovered_modulo_the_gauge_within_three_standard_errors():
    rng = np.random.default_rng(40)
    z = []
    for n in (3, 4, 5, 6):
        for _ in range(4):
            rig = random_rig(rng, n, spread=0.15, focal=700.0)
            offsets = rng.uniform(-3.0, 3.0, size=(n, 2))
            uv = drift_scene(rng, rig, offsets, 3000)
            estimate = estimate_drift(rig, uv, reference_pair=(0, 1), max_residual_px=1.0)
            assert estimate.observed.all()
            assert estimate.gauge_reference == ('0', '1')
            # The truth in the estimate's gauge: the same pair-referenced member.
            gauge = gauge_basis(rig.layout, model='digital')
            truth = pair_reference_map(gauge, rig.layout, (0, 1)) @ offsets.ravel()
            error = estimate.offsets_px.ravel() - truth
            free = estimate.standard_error_px.ravel() > 1e-9     # not fixed by the gauge
            np.testing.assert_allclose(error[~free], 0.0, atol=1e-9)
            z.append(error[free] / estimate.standard_error_px.ravel()[free])
            np.testing.assert_allclose(gauge_free(rig, estimate.offsets_px - offsets), 0.0,
                                       atol=0.05)
            # The reference pair: zero mean, zero differential along its base.
            np.testing.assert_allclose(estimate.offsets_px[0] + estimate.offsets_px[1], 0.0,
                                       atol=1e-9)
            assert estimate.noise_px == pytest.approx(0.3, rel=0.1)
            assert estimate.tracks_rejected > 0
    z = np.abs(np.concatenate(z))
    # About 140 free components: within 3 standard errors (a 0.27 % tail: at most
    # one beyond it by chance), and none beyond 4.
    assert z.size > 100
    assert np.count_nonzero(z > 3.0) <= 1 and z.max() < 4.0, z.max()


def test_drift_standard_errors_are_calibrated():
    # Over many independent small windows, the normalised errors have unit variance.
    rng = np.random.default_rng(50)
    rig = random_rig(rng, 4, spread=0.15, focal=700.0)
    offsets = rng.uniform(-2.0, 2.0, size=(4, 2))
    gauge = gauge_basis(rig.layout, model='digital')
    truth = (pair_reference_map(gauge, rig.layout, (0, 1)) @ offsets.ravel()).reshape(4, 2)
    z = []
    for _ in range(300):
        uv = drift_scene(rng, rig, offsets, 300)
        estimate = estimate_drift(rig, uv, reference_pair=(0, 1), max_residual_px=1.0)
        free = estimate.standard_error_px.ravel() > 1e-9     # the pair's fixed components
        z.append(((estimate.offsets_px - truth).ravel() / estimate.standard_error_px.ravel())
                 [free])
    z = np.concatenate(z)
    assert np.mean(z ** 2) == pytest.approx(1.0, abs=0.1)
    assert np.mean(np.abs(z) > 3.0) < 0.01


def test_no_false_warning_on_an_unbiased_rig_over_a_long_run():
    # The node's default rig and limits: 3 cameras, windows of 500 tracks, 1 px, 3 sigma.
    rig = NormalRig.from_geometry([[0.3, 0.06, 0.8], [0.3, -0.06, 0.8], [0.3, 0.0, 0.92]],
                                  [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], 700.0)
    rng = np.random.default_rng(60)
    evaluations, warnings, significant = 0, 0, 0
    for _ in range(400):
        uv = drift_scene(rng, rig, np.zeros((3, 2)), 500)
        estimate = estimate_drift(rig, uv, reference_pair=(0, 1), max_residual_px=1.0)
        evaluations += 1
        warnings += bool(estimate.exceeding(1.0, 3.0))
        significant += len(estimate.exceeding(0.0, 3.0))
    assert warnings == 0
    # Significance alone (limit 0) fires at most as often as P(chi2_2 > 9) = 1.1 %
    # per camera; well-calibrated errors make it fire now and then.
    rate = significant / (3 * evaluations)
    assert 0.0 < rate < math.exp(-4.5) + 0.005


def test_a_real_offset_is_flagged_and_named():
    rig = NormalRig.from_geometry([[0.3, 0.06, 0.8], [0.3, -0.06, 0.8], [0.3, 0.0, 0.92]],
                                  [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], 700.0,
                                  camera_names=['left', 'right', 'top'])
    rng = np.random.default_rng(61)
    offsets = np.array([[0.0, 0.0], [0.0, 0.0], [3.0, -2.0]])
    uv = drift_scene(rng, rig, offsets, 2000)
    estimate = estimate_drift(rig, uv, reference_pair=('left', 'right'), max_residual_px=1.0)
    assert estimate.exceeding(1.0, 3.0) == [2]
    # The tracks with a wrong observation are the ones left out.
    assert estimate.tracks_rejected == np.count_nonzero(~estimate.inliers & (
        np.isfinite(uv[..., 0]).sum(axis=1) >= 3))
    assert 0.02 < estimate.tracks_rejected / 2000 < 0.04
    np.testing.assert_allclose(estimate.offsets_px[2], [3.0, -2.0], atol=0.05)
    np.testing.assert_allclose(estimate.offsets_px[:2], 0.0, atol=0.05)


def test_drift_covers_only_cameras_seen_with_two_others():
    rng = np.random.default_rng(62)
    rig = random_rig(rng, 4, spread=0.15, focal=700.0)
    uv = drift_scene(rng, rig, np.zeros((4, 2)), 1000, outliers=0.0, hide=0.0)
    uv[:, 3] = np.nan
    estimate = estimate_drift(rig, uv, reference_pair=(0, 1))
    np.testing.assert_array_equal(estimate.observed, [True, True, True, False])
    assert np.isnan(estimate.offsets_px[3]).all() and np.isfinite(estimate.offsets_px[:3]).all()
    uv[:, 2] = np.nan
    with pytest.raises(ValueError, match='cover 0 cameras; the drift needs three'):
        estimate_drift(rig, uv)
    with pytest.raises(ValueError, match='reference_pair must name two different cameras'):
        estimate_drift(rig, uv, reference_pair=(0, 0))


def test_the_correction_on_the_same_tracks_agrees_with_the_drift_modulo_the_gauge():
    rng = np.random.default_rng(70)
    for n, sigma in ((3, 0.0), (4, 0.0), (3, 0.3), (5, 0.3)):
        rig = random_rig(rng, n, spread=0.15, focal=700.0)
        offsets = rng.uniform(-3.0, 3.0, size=(n, 2))
        uv = drift_scene(rng, rig, offsets, 1500, sigma=sigma, outliers=0.0)
        usable = np.isfinite(uv[..., 0]).sum(axis=1) >= 3
        estimate = estimate_drift(rig, uv)
        for weighting in ('none', 'gradient'):
            correction = correct_principal_points(uv[usable], np.zeros((n, 2)),
                                                  anchors=rig.layout, iterations=5,
                                                  weighting=weighting)
            assert correction.weighting == weighting
            difference = gauge_free(rig, correction.corrections - estimate.offsets_px)
            if sigma == 0.0:
                np.testing.assert_allclose(difference, 0.0, atol=1e-6)
            elif weighting == 'gradient':
                assert np.max(np.abs(difference)) < 5.0 * estimate.standard_error_px.max()
        if sigma == 0.0:
            np.testing.assert_allclose(gauge_free(rig, estimate.offsets_px - offsets), 0.0,
                                       atol=1e-9)


def test_concurrency_uses_less_of_the_residual_than_the_drift_estimate():
    # Per track of three views concurrency is one condition of the residual's three.
    # On terrain 2-12 m ahead of the default rig (small disparities) the unweighted
    # correction scatters twenty times more than the drift estimate, the
    # gradient-weighted one two to three times.
    rig = NormalRig.from_geometry([[0.3, 0.06, 0.8], [0.3, -0.06, 0.8], [0.3, 0.0, 0.92]],
                                  [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], 700.0)
    rng = np.random.default_rng(71)
    offsets = np.array([[0.0, 0.0], [0.0, 0.0], [3.0, -2.0]])
    errors = {'none': [], 'gradient': [], 'drift': []}
    for _ in range(8):
        ground = np.stack([rng.uniform(2.0, 12.0, 1500), rng.uniform(-2.5, 2.5, 1500),
                           rng.uniform(0.0, 1.0, 1500)], axis=1)
        uv = project_tracks(rig, ground, principal_points=offsets)
        uv += rng.normal(scale=0.3, size=uv.shape)
        errors['drift'].append(gauge_free(rig, estimate_drift(rig, uv).offsets_px - offsets))
        for weighting in ('none', 'gradient'):
            result = correct_principal_points(uv, np.zeros((3, 2)), anchors=rig.layout,
                                              iterations=3, weighting=weighting)
            errors[weighting].append(gauge_free(rig, result.corrections - offsets))
    spread = {key: float(np.sqrt(np.mean(np.square(value)))) for key, value in errors.items()}
    # Observed: 0.11, 0.014 and 0.005 px.
    assert spread['none'] > 4.0 * spread['gradient']
    assert spread['drift'] < spread['gradient'] < 4.0 * spread['drift']
    with pytest.raises(ValueError, match="weighting='gradient' is for the 'digital' model"):
        correct_principal_points(uv, np.zeros((3, 2)), model='plate', weighting='gradient')
