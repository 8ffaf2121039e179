# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Tests of the verification of a correction against marks of known coordinates."""

import math

import numpy as np
import pytest
from stereo_normal_ros.core.verification import fit_similarity


def test_fit_similarity_recovers_a_known_similarity_and_the_source_formulas():
    rng = np.random.default_rng(7)
    reference = rng.uniform(-100, 100, (9, 2))
    angle, scale, shift = 0.3, 1.7, np.array([5.0, -3.0])
    c, s = math.cos(angle), math.sin(angle)
    positions = scale * reference @ np.array([[c, -s], [s, c]]).T + shift
    similarity = fit_similarity(reference, positions)
    assert similarity.rotation_rad == pytest.approx(angle)
    assert similarity.scale == pytest.approx(scale)
    np.testing.assert_allclose(similarity.apply(reference), positions, atol=1e-10)
    # The source's s is the scale times cos(phi); tan(phi) as printed.
    o = reference - reference.mean(axis=0)
    f = positions - positions.mean(axis=0)
    dot = np.sum(f[:, 0] * o[:, 0] + f[:, 1] * o[:, 1])
    source_s = dot / np.sum(o ** 2)
    source_tan = np.sum(f[:, 1] * o[:, 0] - f[:, 0] * o[:, 1]) / dot
    assert source_s == pytest.approx(scale * c)
    assert source_tan == pytest.approx(math.tan(angle))
