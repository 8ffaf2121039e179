# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The gauge of the principal-point correction: what concurrency cannot see.

A common shift of all principal points (in x and in y) and a common scaling
of their layout about its centroid leave every mark's lines concurrent: the
three *gauge* directions of the ``2n`` unknowns ``[alpha_1, beta_1, alpha_2,
...]``. The correction solver (:mod:`stereo_normal_ros.core.correction`)
returns the member orthogonal to the gauge; the drift monitor
(:mod:`stereo_normal_ros.core.drift`) and the node fix it on a reference pair
instead. Everything that builds, projects out or fixes the gauge is here.
"""

from typing import Optional, Sequence

import numpy as np
from numpy.typing import ArrayLike

from stereo_normal_ros.core.concurrency import as_points, model_moves_anchor

__all__ = ['GAUGE_DIMENSION', 'GAUGE_NAMES', 'gauge_at', 'gauge_basis', 'gauge_complement',
           'pair_reference_map', 'pair_referenced_corrections', 'remove_gauge']

#: The gauge directions, in the order of the rows of :func:`gauge_basis`.
GAUGE_NAMES = ('shift_x', 'shift_y', 'scale')
#: How many directions of the corrections concurrency cannot see.
GAUGE_DIMENSION = len(GAUGE_NAMES)


def gauge_at(anchors0: np.ndarray, corrections: np.ndarray, anchor_moves: bool) -> np.ndarray:
    """
    Return the orthonormal gauge of validated inputs, shape (3, 2n).

    Parameters
    ----------
    anchors0 : numpy.ndarray, shape (n, 2)
        The lines' anchors at zero correction (finite).
    corrections : numpy.ndarray, shape (n, 2)
        The corrections at which the gauge is taken (plate model only).
    anchor_moves : bool
        True for the plate model: the layout is ``anchors0 + corrections``;
        False for the digital one: the fixed ``anchors0``.

    Returns
    -------
    numpy.ndarray, shape (3, 2n)
        Rows ``GAUGE_NAMES`` over ``[alpha_1, beta_1, alpha_2, ...]``.

    Raises
    ------
    ValueError
        If all the layout's points coincide.

    """
    n = anchors0.shape[0]
    points = anchors0 + corrections if anchor_moves else anchors0
    centred = points - points.mean(axis=0)
    scale = centred.ravel()
    norm = np.linalg.norm(scale)
    if norm <= 1e-12 * max(1.0, float(np.abs(points).max())):
        kind = 'principal points' if anchor_moves else 'anchors'
        raise ValueError(f'all {kind} coincide: the cameras need distinct positions')
    gauge = np.zeros((GAUGE_DIMENSION, 2 * n))
    gauge[0, 0::2] = 1.0
    gauge[1, 1::2] = 1.0
    gauge[2] = scale
    # The three are orthogonal by construction (centred scaling); normalise.
    return gauge / np.linalg.norm(gauge, axis=1, keepdims=True)


def gauge_basis(anchors: ArrayLike, corrections: Optional[ArrayLike] = None, *,
                model: str = 'digital') -> np.ndarray:
    """
    Return the orthonormal unobservable directions of the corrections.

    A common shift in x, a common shift in y, and a common scaling of the
    layout about its centroid: the principal points ``anchors + corrections``
    (plate) or the fixed anchors (digital).

    Parameters
    ----------
    anchors : array_like, shape (n, 2)
        The assumed principal points (plate) or the anchors (digital).
    corrections : array_like, shape (n, 2), optional
        The corrections at which the plate gauge is taken; zero by default.
    model : {'plate', 'digital'}
        Plate: the layout is the principal points, which move with the
        corrections; digital: the fixed anchors.

    Returns
    -------
    numpy.ndarray, shape (3, 2n)
        Rows ``GAUGE_NAMES`` over ``[alpha_1, beta_1, alpha_2, ...]``.

    Raises
    ------
    ValueError
        If all the layout's points coincide, or on a bad shape.

    """
    anchor_moves = model_moves_anchor(model)
    anchors = np.asarray(anchors, dtype=np.float64)
    if anchors.ndim != 2 or anchors.shape[1] != 2:
        raise ValueError(f'anchors must have shape (n, 2), got {anchors.shape}')
    n = anchors.shape[0]
    anchors = as_points('anchors', anchors, n)
    corrections = (np.zeros((n, 2)) if corrections is None
                   else as_points('corrections', corrections, n))
    return gauge_at(anchors, corrections, anchor_moves)


def gauge_complement(gauge: np.ndarray) -> np.ndarray:
    """
    Return orthonormal columns spanning the orthogonal complement of the gauge.

    Parameters
    ----------
    gauge : numpy.ndarray, shape (3, 2n)
        Orthonormal gauge rows.

    Returns
    -------
    numpy.ndarray, shape (2n, 2n - 3)

    """
    q, _ = np.linalg.qr(gauge.T, mode='complete')
    return q[:, gauge.shape[0]:]


def remove_gauge(gauge: np.ndarray, vector: ArrayLike) -> np.ndarray:
    """
    Return ``vector`` with its components along the gauge removed.

    Parameters
    ----------
    gauge : numpy.ndarray, shape (3, 2n)
        Orthonormal gauge rows.
    vector : array_like, shape (2n,)
        Corrections (or differences of corrections), flattened
        ``[alpha_1, beta_1, alpha_2, ...]``.

    Returns
    -------
    numpy.ndarray, shape (2n,)
        ``vector - Gᵀ (G vector)``: the part concurrency can see.

    """
    return vector - gauge.T @ (gauge @ vector)  # type: ignore[operator]  # any array-like


def _pair_constraints(anchors: np.ndarray, pair_indices: Sequence[int],
                      size: int) -> np.ndarray:
    """
    Return the three constraints that fix the gauge on a pair, shape (3, size).

    Rows: the pair's mean alpha, its mean beta, and its differential
    correction along its base ``(c_b - c_a) · base / |base|``.
    """
    a, b = pair_indices
    base = np.asarray(anchors[b], dtype=np.float64) - anchors[a]
    base = base / np.linalg.norm(base)
    constraints = np.zeros((GAUGE_DIMENSION, size))
    constraints[0, [2 * a, 2 * b]] = 0.5             # mean α of the pair
    constraints[1, [2 * a + 1, 2 * b + 1]] = 0.5     # mean β of the pair
    constraints[2, 2 * b:2 * b + 2] = base           # (c_b - c_a) · base
    constraints[2, 2 * a:2 * a + 2] = -base
    return constraints


def pair_referenced_corrections(corrections: ArrayLike, gauge: ArrayLike, anchors: np.ndarray,
                                pair_indices: Sequence[int]) -> np.ndarray:
    """
    Re-fix the gauge of principal-point corrections on a reference pair.

    Concurrency cannot see a common shift or a common scaling of the
    corrections (the gauge). The correction solver returns the minimum-norm
    member of that family; a rig whose triangulating pair is calibrated as
    a stereo pair wants instead the member that leaves that pair as it is
    in the mean and along its base, so that the correction cannot bias the
    pair's disparities. Adds the gauge combination that makes the pair's
    mean correction and its differential correction along the base zero.

    Parameters
    ----------
    corrections : ndarray, shape (n, 2)
        Corrections from the solver, px.
    gauge : ndarray, shape (3, 2n)
        Unobservable directions (rows), in the solver's unknown order
        ``[α_1, β_1, α_2, β_2, ...]``.
    anchors : ndarray, shape (n, 2)
        Camera centres in the image-plane axes.
    pair_indices : tuple of 2 int
        The reference pair.

    Returns
    -------
    ndarray, shape (n, 2)
        Equivalent corrections (same concurrency), referenced to the pair.

    """
    corrections = np.asarray(corrections, dtype=np.float64)
    n = corrections.shape[0]
    constraints = _pair_constraints(anchors, pair_indices, 2 * n)
    flat = corrections.reshape(-1)
    weights = np.linalg.solve(constraints @ np.asarray(gauge).T, -(constraints @ flat))
    return (flat + np.asarray(gauge).T @ weights).reshape(n, 2)


def pair_reference_map(gauge: ArrayLike, anchors: np.ndarray,
                       pair_indices: Sequence[int]) -> np.ndarray:
    """
    Return the linear map of :func:`pair_referenced_corrections`, shape (2n, 2n).

    ``F = I - Gᵀ (C Gᵀ)⁻¹ C`` with ``G`` the gauge rows and ``C`` the three
    constraints on the pair (mean offset, differential offset along the
    base): ``F @ corrections.ravel()`` is the pair-referenced member of the
    corrections' gauge family, and ``F Σ Fᵀ`` carries a covariance ``Σ``
    of the corrections over.

    Parameters
    ----------
    gauge : ndarray, shape (3, 2n)
        Unobservable directions (rows), order ``[α_1, β_1, α_2, β_2, ...]``.
    anchors : ndarray, shape (n, 2)
        Camera centres in the image-plane axes (any common origin).
    pair_indices : tuple of 2 int
        The reference pair.

    Returns
    -------
    ndarray, shape (2n, 2n)

    """
    gauge = np.asarray(gauge, dtype=np.float64)
    size = gauge.shape[1]
    constraints = _pair_constraints(anchors, pair_indices, size)
    return np.eye(size) - gauge.T @ np.linalg.solve(constraints @ gauge.T, constraints)
