# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Tests of the principal-point correction core and its simulator."""

import json

from correction_rigs import paper_rows, SIZE, SPREAD
import numpy as np
import pytest
from stereo_normal_ros.core.concurrency import concurrency_system
from stereo_normal_ros.core.correction import correct_principal_points
from stereo_normal_ros.core.correction_sim import (
    simulate_rig, SOURCE_LIKE_CORRECTIONS_MM, source_like_rig)
from stereo_normal_ros.core.gauge import gauge_basis

MODELS = ('plate', 'digital')


def _paper_coefficients(rig, triple):
    """
    Linearised D = l + sum a_q u_q of one triple, the source's way (plate, u = 0).

    Every row of the determinant is affine in its camera's (alpha, beta):
    ``d row / d alpha = [0, -1, Y0 + y]``, ``d row / d beta = [-1, 0, -(X0 + x)]``,
    so each coefficient is the determinant with that row replaced.
    """
    rows = paper_rows(rig, np.zeros_like(rig.true_corrections))
    x0, y0 = rig.principal_points[:, 0], rig.principal_points[:, 1]
    coefficients, constants = [], []
    for m in range(rig.observations.shape[0]):
        matrix = rows[m, list(triple)]
        a = np.zeros(2 * len(x0))
        for place, j in enumerate(triple):
            x, y = rig.observations[m, j]
            for unknown, replacement in enumerate(([0.0, -1.0, y0[j] + y],
                                                   [-1.0, 0.0, -(x0[j] + x)])):
                replaced = matrix.copy()
                replaced[place] = replacement
                a[2 * j + unknown] = np.linalg.det(replaced)
        coefficients.append(a)
        constants.append(np.linalg.det(matrix))
    return np.array(coefficients), np.array(constants)


@pytest.mark.parametrize('n, triples', [
    (3, [(0, 1, 2)]),
    (4, [(0, 1, 2), (1, 2, 3), (2, 3, 0), (3, 0, 1)]),      # ijk, jkl, kli, lij
])
def test_paper_normal_equations_equal_jtj_and_jtr(n, triples):
    rig = simulate_rig(n, 12, model='plate', seed=21)
    brackets_aa = np.zeros((2 * n, 2 * n))     # [a_p a_q]
    brackets_al = np.zeros(2 * n)              # [a_p l]
    for triple in triples:
        a, l_m = _paper_coefficients(rig, triple)
        brackets_aa += a.T @ a
        brackets_al += a.T @ l_m
    system = concurrency_system(rig.observations, rig.principal_points, model='plate')
    jtj = system.jacobian.T @ system.jacobian
    jtr = system.jacobian.T @ system.residuals
    assert brackets_aa.shape == (2 * n, 2 * n)    # 6 or 8 normal equations
    np.testing.assert_allclose(brackets_aa, jtj, rtol=1e-9, atol=1e-9 * np.abs(jtj).max())
    np.testing.assert_allclose(brackets_al, jtr, rtol=1e-9, atol=1e-9 * np.abs(jtr).max())
    # The one-step solution solves these normal equations in the gauge's complement.
    result = correct_principal_points(**rig.inputs(), iterations=0)
    q, _ = np.linalg.qr(gauge_basis(rig.principal_points, model='plate').T, mode='complete')
    basis = q[:, 3:]
    z = np.linalg.solve(basis.T @ brackets_aa @ basis, -basis.T @ brackets_al)
    np.testing.assert_allclose(result.corrections.ravel(), basis @ z, rtol=1e-7, atol=1e-12)


@pytest.mark.parametrize('model', MODELS)
@pytest.mark.parametrize('n', [3, 4, 6])
@pytest.mark.parametrize('spread', [False, True])
@pytest.mark.parametrize('noise_fraction', [0.0, 0.01, 0.1])
def test_recovers_the_observable_part_of_the_truth(model, n, spread, noise_fraction):
    size = SIZE[model]
    noise = noise_fraction * size
    rig = simulate_rig(n, 20, model=model, noise=noise, correction_size=size,
                       depth_spread=SPREAD[model] if spread else 0.0, seed=100 + n)
    result = correct_principal_points(**rig.inputs(), iterations=10)
    error = np.abs(result.corrections - rig.observable_truth()).max()
    assert result.converged
    assert 1 <= result.iterations <= 10
    assert result.rank == 2 * n - 3
    assert abs(result.gauge @ result.corrections.ravel()).max() < 1e-9 * size
    if noise == 0.0:
        assert error < 1e-12 * size
    else:
        assert error < 4.0 * noise
    # The gauge carries something: the raw truth differs from its observable part.
    assert np.abs(rig.true_corrections - rig.observable_truth()).max() > 0.05 * size


@pytest.mark.parametrize('model', MODELS)
def test_one_step_is_close_and_iterations_reach_machine_precision(model):
    rig = simulate_rig(4, 14, model=model, noise=0.0, seed=8)
    one_step = correct_principal_points(**rig.inputs(), iterations=0)
    iterated = correct_principal_points(**rig.inputs(), iterations=20)
    truth = rig.observable_truth()
    one_step_error = np.abs(one_step.corrections - truth).max()
    assert one_step.iterations == 0 and not one_step.converged
    assert 1e-10 * SIZE[model] < one_step_error < 0.05 * SIZE[model]
    assert iterated.converged and iterated.iterations < 20
    assert np.abs(iterated.corrections - truth).max() < 1e-13 * SIZE[model] * 100
    assert iterated.cost_after < 1e-20 * iterated.cost_before
    # At the solution of exact data the gauge singular values vanish.
    assert iterated.gauge_singular_values.max() < 1e-12 * iterated.singular_values[0]


def test_exactly_concurrent_data_needs_no_correction():
    rig = simulate_rig(4, 14, model='plate', noise=0.0, correction_size=0.0, seed=6)
    result = correct_principal_points(**rig.inputs(), iterations=5)
    assert np.abs(result.corrections).max() < 1e-12
    assert result.converged and result.iterations == 1


def test_missing_observations_are_allowed():
    rig = simulate_rig(6, 40, model='digital', seed=4, visibility=0.7)
    assert np.isnan(rig.observations).any()
    result = correct_principal_points(**rig.inputs(), iterations=5)
    assert np.abs(result.corrections - rig.observable_truth()).max() < 5 * rig.noise


def test_source_like_rig_reduces_delta_r_at_least_twofold():
    rig = source_like_rig(seed=0)
    assert rig.observations.shape == (14, 4, 2)
    assert -0.06 <= rig.true_corrections.min() < rig.true_corrections.max() <= 0.05
    np.testing.assert_array_equal(rig.true_corrections, SOURCE_LIKE_CORRECTIONS_MM)
    result = correct_principal_points(**rig.inputs(), iterations=5)
    verification = result.verification
    assert verification.mark_indices.size == 14
    assert verification.delta_r_after * 2 <= verification.delta_r_before
    assert verification.delta_r_far_after * 2 <= verification.delta_r_far_before
    # Nine crosses far from every base line, five near one (the last five).
    np.testing.assert_array_equal(verification.near_base_line, [False] * 9 + [True] * 5)
    assert result.near_base_line_pairs[9] == (('cam1', 'cam3'), ('cam2', 'cam4'))
    assert result.near_base_line_pairs[12] == (('cam1', 'cam4'),)
    # The similarity undoes the chamber frame (rotated by 0.02 rad) at scale 1.
    assert verification.similarity_after.rotation_rad == pytest.approx(-0.02, abs=1e-3)
    assert verification.similarity_after.scale == pytest.approx(1.0, abs=1e-3)
    assert np.abs(result.corrections - rig.observable_truth()).max() < 5 * rig.noise


def test_to_dict_is_json_ready_with_the_required_keys():
    rig = source_like_rig(seed=1)
    references = rig.references.copy()
    references[3] = np.nan
    inputs = rig.inputs()
    inputs['references'] = references
    result = correct_principal_points(**inputs, iterations=2)
    out = json.loads(json.dumps(result.to_dict(units='mm'), allow_nan=False))
    for key in ('corrections', 'gauge', 'condition_number', 'delta_r_before', 'delta_r_after',
                'points', 'model', 'units', 'iterations', 'converged'):
        assert key in out
    assert out['units'] == 'mm' and out['model'] == 'plate'
    assert list(out['corrections']) == ['cam1', 'cam2', 'cam3', 'cam4']
    np.testing.assert_allclose(out['corrections']['cam2'], result.corrections[1])
    assert np.array(out['gauge']).shape == (3, 8)
    assert len(out['points']) == 14
    assert out['points'][3]['deviation_before'] is None          # no reference
    assert len(out['points'][0]['deviation_after']) == 2
    assert out['points'][9]['near_base_line'] is True
    assert out['points'][9]['near_base_line_pairs'] == [['cam1', 'cam3'], ['cam2', 'cam4']]
    assert out['delta_r_after'] < out['delta_r_before']
    plain = correct_principal_points(rig.observations, rig.principal_points, model='plate')
    assert plain.verification is None
    out = plain.to_dict()
    assert out['delta_r_before'] is None and out['delta_r_after'] is None


def test_simulated_offsets_are_truth_plus_correction():
    rig = simulate_rig(3, 5, model='digital', noise=0.0, seed=2, depth_spread=0.5)
    depth = rig.camera_centres[None, :, 2] - rig.marks[:, None, 2]
    offsets = rig.focal_length * (rig.marks[:, None, :2] - rig.camera_centres[None, :, :2])
    expected = offsets / depth[..., None] + rig.true_corrections
    np.testing.assert_allclose(rig.observations, expected)
    assert np.all(rig.marks[:, 2] <= 0) and np.ptp(rig.marks[:, 2]) > 0
    np.testing.assert_allclose(rig.principal_points + rig.true_corrections,
                               np.tile([320.0, 240.0], (3, 1)))


# --- bad input ------------------------------------------------------------------------------

def _plate_inputs(n=4, m=14, seed=0):
    rig = simulate_rig(n, m, model='plate', seed=seed)
    return rig, {'observations': rig.observations.copy(),
                 'principal_points': rig.principal_points.copy(), 'model': 'plate'}


def test_fewer_than_three_cameras_is_rejected():
    rig, inputs = _plate_inputs()
    inputs['observations'] = inputs['observations'][:, :2]
    inputs['principal_points'] = inputs['principal_points'][:2]
    with pytest.raises(ValueError, match='at least three cameras, got 2'):
        correct_principal_points(**inputs)


@pytest.mark.parametrize('where, value, message', [
    ('observations', np.inf, 'observations contain non-finite numbers'),
    ('half', np.nan, 'NaN in both coordinates'),
    ('principal_points', np.nan, r'principal_points contain non-finite numbers \(rows \[1\]\)'),
])
def test_non_finite_numbers_are_rejected(where, value, message):
    rig, inputs = _plate_inputs()
    if where == 'principal_points':
        inputs['principal_points'][1, 0] = value
    else:
        inputs['observations'][2, 1, 0] = value
    with pytest.raises(ValueError, match=message):
        correct_principal_points(**inputs)


def test_half_missing_reference_is_rejected():
    rig, inputs = _plate_inputs()
    references = rig.references.copy()
    references[0, 1] = np.nan
    with pytest.raises(ValueError, match='references contain non-finite numbers'):
        correct_principal_points(**inputs, references=references)


def test_too_few_marks_is_rejected():
    rig, inputs = _plate_inputs(n=4, m=2)
    with pytest.raises(ValueError, match='too few marks: 4 cameras have 5 observable unknowns'):
        correct_principal_points(**inputs)


def test_marks_all_on_one_base_line_are_rejected():
    rig = simulate_rig(3, 10, model='digital', noise=0.0, seed=1)
    anchors = rig.anchors
    t = np.linspace(-1.0, 2.0, 10)[:, None]
    marks = np.column_stack([anchors[0] + t * (anchors[1] - anchors[0]), np.zeros(10)])
    depth = rig.camera_centres[None, :, 2] - marks[:, None, 2]
    observations = (rig.focal_length * (marks[:, None, :2] - anchors[None]) / depth[..., None]
                    + rig.true_corrections)
    with pytest.raises(ValueError, match='lie on one line along the base line cam1-cam2'):
        correct_principal_points(observations, rig.principal_points, anchors=anchors)


def test_marks_at_one_point_are_rejected():
    rig, inputs = _plate_inputs(n=4, m=6)
    inputs['observations'][:] = inputs['observations'][:1]
    with pytest.raises(ValueError, match='all lie at one point'):
        correct_principal_points(**inputs)


def test_camera_without_a_complete_triple_is_named():
    rig, inputs = _plate_inputs(n=5, m=20)
    inputs['observations'][:, 3] = np.nan
    inputs['observations'][0, 4] = np.nan
    inputs['observations'][1:, 4] = np.nan
    inputs['observations'][0, 4] = rig.observations[0, 4]
    with pytest.raises(ValueError, match=r'corrections of cam4 \(no mark\), cam5 \(only one '
                                         r'mark\) cannot be determined'):
        correct_principal_points(**inputs)


def test_rank_deficiency_beyond_the_gauge_names_the_camera():
    # cam4 sees only marks on one line through its own anchor: all its lines
    # coincide, so one direction of its correction is unobservable.
    rig = simulate_rig(4, 30, model='digital', seed=2)
    anchors = rig.anchors
    marks = rig.marks.copy()
    t = np.linspace(-0.6, 1.2, 6)[:, None]
    marks[:6, :2] = anchors[3] + t * np.array([0.6, 0.8])
    depth = rig.camera_centres[None, :, 2] - marks[:, None, 2]
    observations = (rig.focal_length * (marks[:, None, :2] - anchors[None]) / depth[..., None]
                    + rig.true_corrections
                    + np.random.default_rng(0).normal(0, rig.noise, (30, 4, 2)))
    observations[6:, 3] = np.nan
    with pytest.raises(ValueError, match='rank deficiency beyond the gauge: 1 more direction.*'
                                         'the corrections of cam4 cannot be determined'):
        correct_principal_points(observations, rig.principal_points, anchors=anchors)


@pytest.mark.parametrize('change, message', [
    ({'model': 'fisheye'}, "model must be one of .*got 'fisheye'"),
    ({'model': 'digital'}, 'needs anchors'),
    ({'anchors': np.zeros((4, 2))}, 'digital. model only'),
    ({'principal_points': np.zeros((3, 2))}, r'principal_points must have shape \(4, 2\), got '
                                             r'\(3, 2\)'),
    ({'observations': np.zeros((5, 4, 3))}, r'observations must have shape \(M, n, 2\), got '
                                            r'\(5, 4, 3\)'),
    ({'camera_names': ['a', 'a', 'b', 'c']}, 'camera_names must be unique'),
    ({'mark_ids': [1, 2]}, 'mark_ids must have 14 entries, got 2'),
    ({'iterations': -1}, 'iterations must be a non-negative integer'),
    ({'references': np.zeros((3, 2))}, r'references must have shape \(14, 2\)'),
])
def test_bad_arguments_are_rejected(change, message):
    rig, inputs = _plate_inputs()
    inputs.update(change)
    with pytest.raises(ValueError, match=message):
        correct_principal_points(**inputs)
