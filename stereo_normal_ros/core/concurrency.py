# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The line models of the principal-point correction and their concurrency.

All camera axes are parallel and orthogonal to a common plane. Projected onto
that plane, camera ``j`` sees a mark along a straight line through the line's
*anchor* with direction ``offset_j - correction_j``. The lines of all cameras
that saw a mark must meet in one point; for a camera triple this is the
vanishing of the 3x3 determinant ``D`` of the three lines' coefficients
(DESIGN.md section 2).

Two line models share one code path:

``'plate'``
    the anchor is the true principal point, which moves with the correction:
    ``anchor_j = principal_point_j + correction_j`` (the source's plates).
``'digital'``
    the anchor is the camera centre projected onto the plane and stays fixed;
    the correction only turns the direction (a rover rig, pixels).

This module holds the models, the determinants with their Jacobian, and the
marks' positions as the lines' intersections; :mod:`stereo_normal_ros.core.correction`
solves for the corrections.
"""

from dataclasses import dataclass, replace
import itertools
import math
from typing import Optional, Tuple

import numpy as np
from numpy.typing import ArrayLike

__all__ = ['ConcurrencySystem', 'MODELS', 'NEAR_BASE_LINE_ANGLE_RAD', 'as_observations',
           'as_points', 'concurrency_system', 'gradient_weighted', 'least_squares_points',
           'model_moves_anchor', 'pairwise_intersections', 'system_at']

MODELS = ('plate', 'digital')

# A pair's lines meeting at less than this angle (either way round) mark a
# point close to that pair's base line: the pair determines it poorly.
NEAR_BASE_LINE_ANGLE_RAD = 0.1
# Lines meeting at an angle whose sine is below this are treated as parallel
# and give no intersection.
_PARALLEL_SINE = 1e-12


@dataclass(frozen=True)
class ConcurrencySystem:
    """
    Concurrency residuals ``D`` and their Jacobian for every complete triple.

    Attributes
    ----------
    triples : numpy.ndarray, shape (T, 3), int
        All camera triples ``i < j < k``, in ``itertools.combinations`` order.
    mark_index : numpy.ndarray, shape (K,), int
        The mark of each residual.
    triple_index : numpy.ndarray, shape (K,), int
        The row of ``triples`` of each residual.
    residuals : numpy.ndarray, shape (K,)
        The exact determinants ``D`` (offset unit cubed times anchor unit).
    jacobian : numpy.ndarray, shape (K, 2n)
        ``dD / d[alpha_1, beta_1, alpha_2, beta_2, ...]``.

    """

    triples: np.ndarray
    mark_index: np.ndarray
    triple_index: np.ndarray
    residuals: np.ndarray
    jacobian: np.ndarray

    @property
    def cost(self) -> float:
        """Return the sum of squared residuals ``sum D**2``."""
        return float(self.residuals @ self.residuals)


def model_moves_anchor(model: str) -> bool:
    """
    Return whether the lines' anchors move with the correction (the plate model).

    Parameters
    ----------
    model : {'plate', 'digital'}
        The line model.

    Returns
    -------
    bool
        True for ``'plate'``, False for ``'digital'``.

    Raises
    ------
    ValueError
        If the model is not one of ``MODELS``.

    """
    if model not in MODELS:
        raise ValueError(f'model must be one of {MODELS}, got {model!r}')
    return model == 'plate'


def as_points(name: str, value: ArrayLike, n: int) -> np.ndarray:
    """
    Return ``value`` as a finite float64 array of shape (n, 2).

    Parameters
    ----------
    name : str
        What the points are, for the error message.
    value : array_like, shape (n, 2)
        The points.
    n : int
        The number of cameras.

    Returns
    -------
    numpy.ndarray, shape (n, 2)

    Raises
    ------
    ValueError
        On another shape or a non-finite number (naming the rows).

    """
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (n, 2):
        raise ValueError(f'{name} must have shape ({n}, 2), got {array.shape}')
    if not np.all(np.isfinite(array)):
        rows = sorted({int(i) for i in np.nonzero(~np.isfinite(array))[0]})
        raise ValueError(f'{name} contain non-finite numbers (rows {rows})')
    return array


def as_observations(observations: ArrayLike) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the observations as offsets and a visibility mask.

    Parameters
    ----------
    observations : array_like, shape (M, n, 2)
        Image offsets of each mark in each camera; NaN in both coordinates
        where the camera did not see the mark.

    Returns
    -------
    offsets : numpy.ndarray, shape (M, n, 2)
        The offsets, 0 where unseen.
    seen : numpy.ndarray, shape (M, n), bool
        Which camera saw which mark.

    Raises
    ------
    ValueError
        On a bad shape, or a non-finite number other than an unseen mark's
        two NaN.

    """
    obs = np.asarray(observations, dtype=np.float64)
    if obs.ndim != 3 or obs.shape[2] != 2:
        raise ValueError(f'observations must have shape (M, n, 2), got {obs.shape}')
    missing = np.isnan(obs)
    seen = ~missing.any(axis=2)
    half = missing.any(axis=2) & ~missing.all(axis=2)
    bad = ~np.isfinite(obs) & ~missing
    if half.any() or bad.any():
        mark, camera = np.argwhere(half | bad.any(axis=2))[0]
        raise ValueError('observations contain non-finite numbers (mark index '
                         f'{mark}, camera index {camera}); an unseen mark must be '
                         'NaN in both coordinates')
    return np.where(seen[..., None], obs, 0.0), seen


def _line_rows(offsets, anchors0, corrections, anchor_moves):
    """
    Return the line rows and their derivatives, each (M, n, 3).

    Row of camera j (the source's form):
    ``[d_y, d_x, P_x d_y - P_y d_x]`` with ``d = offset - c`` and
    ``P = anchor0 + c`` (plate) or ``P = anchor0`` (digital).
    """
    k = 1.0 if anchor_moves else 0.0
    d = offsets - corrections
    p = anchors0 + k * corrections
    rows = np.empty(d.shape[:2] + (3,))
    rows[..., 0] = d[..., 1]
    rows[..., 1] = d[..., 0]
    rows[..., 2] = p[:, 0] * d[..., 1] - p[:, 1] * d[..., 0]
    d_alpha = np.zeros_like(rows)
    d_alpha[..., 1] = -1.0
    d_alpha[..., 2] = k * d[..., 1] + p[:, 1]
    d_beta = np.zeros_like(rows)
    d_beta[..., 0] = -1.0
    d_beta[..., 2] = -p[:, 0] - k * d[..., 0]
    return rows, d_alpha, d_beta


def _triples(n):
    return np.array(list(itertools.combinations(range(n), 3)), dtype=np.intp).reshape(-1, 3)


def system_at(offsets: np.ndarray, seen: np.ndarray, anchors0: np.ndarray,
              corrections: np.ndarray, anchor_moves: bool) -> ConcurrencySystem:
    """
    Return the determinants and their Jacobian for validated inputs.

    Parameters
    ----------
    offsets : numpy.ndarray, shape (M, n, 2)
        The offsets of :func:`as_observations` (0 where unseen).
    seen : numpy.ndarray, shape (M, n), bool
        Which camera saw which mark.
    anchors0 : numpy.ndarray, shape (n, 2)
        The lines' anchors at zero correction.
    corrections : numpy.ndarray, shape (n, 2)
        ``(alpha_j, beta_j)`` at which to evaluate.
    anchor_moves : bool
        True for the plate model (see :func:`model_moves_anchor`).

    Returns
    -------
    ConcurrencySystem
        One residual per (camera triple, mark seen by all three cameras).

    """
    n = offsets.shape[1]
    triples = _triples(n)
    rows, d_alpha, d_beta = _line_rows(offsets, anchors0, corrections, anchor_moves)
    valid = seen[:, triples].all(axis=2)                       # (M, T)
    mark_index, triple_index = np.nonzero(valid)
    members = triples[triple_index]                            # (K, 3)
    r = rows[mark_index[:, None], members]                     # (K, 3, 3)
    ra = d_alpha[mark_index[:, None], members]
    rb = d_beta[mark_index[:, None], members]
    # D = r_i . (r_j x r_k); dD/dc_q = dr_q . (cofactor row of q).
    cof = np.stack([np.cross(r[:, 1], r[:, 2]),
                    np.cross(r[:, 2], r[:, 0]),
                    np.cross(r[:, 0], r[:, 1])], axis=1)       # (K, 3, 3)
    residuals = np.einsum('ij,ij->i', r[:, 0], cof[:, 0])
    jacobian = np.zeros((residuals.size, 2 * n))
    row = np.arange(residuals.size)[:, None]
    jacobian[row, 2 * members] = np.einsum('kqc,kqc->kq', ra, cof)
    jacobian[row, 2 * members + 1] = np.einsum('kqc,kqc->kq', rb, cof)
    return ConcurrencySystem(triples=triples, mark_index=mark_index,
                             triple_index=triple_index, residuals=residuals,
                             jacobian=jacobian)


def gradient_weighted(system: ConcurrencySystem) -> ConcurrencySystem:
    """
    Divide each determinant and its Jacobian row by the row's length.

    For the digital model ``dD/d offset = -dD/d correction``: the row's length
    is the length of ``D``'s gradient with respect to the measurements, and
    ``D / |grad D|`` is the first-order distance of the measurements from
    concurrency (Sampson's), which equal pixel noise makes comparable across
    marks and triples.
    """
    norms = np.linalg.norm(system.jacobian, axis=1)
    scale = 1.0 / np.where(norms > 0.0, norms, 1.0)
    return replace(system, residuals=system.residuals * scale,
                   jacobian=system.jacobian * scale[:, None])


def concurrency_system(observations: ArrayLike, anchors: ArrayLike,
                       corrections: Optional[ArrayLike] = None, *,
                       model: str = 'digital') -> ConcurrencySystem:
    """
    Return the concurrency determinants and their analytic Jacobian.

    Parameters
    ----------
    observations : array_like, shape (M, n, 2)
        Image offsets of each mark in each camera, relative to the assumed
        principal point; NaN (both coordinates) where the camera did not see
        the mark.
    anchors : array_like, shape (n, 2)
        The lines' anchors at zero correction: the assumed principal points
        (plate) or the camera centres projected onto the plane (digital).
    corrections : array_like, shape (n, 2), optional
        ``(alpha_j, beta_j)`` at which to evaluate; zero by default.
    model : {'plate', 'digital'}
        Whether the anchor moves with the correction (plate) or not.

    Returns
    -------
    ConcurrencySystem
        One residual per (camera triple, mark seen by all three cameras).

    Raises
    ------
    ValueError
        On a bad shape, non-finite numbers or an unknown model.

    """
    anchor_moves = model_moves_anchor(model)
    offsets, seen = as_observations(observations)
    n = offsets.shape[1]
    anchors0 = as_points('anchors', anchors, n)
    corrections = (np.zeros((n, 2)) if corrections is None
                   else as_points('corrections', corrections, n))
    return system_at(offsets, seen, anchors0, corrections, anchor_moves)


def pairwise_intersections(
        offsets: np.ndarray, seen: np.ndarray, anchors0: np.ndarray, corrections: np.ndarray,
        anchor_moves: bool) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return the mean pairwise intersection per mark and the pairs near a base line.

    Parameters
    ----------
    offsets, seen, anchors0, corrections, anchor_moves
        As for :func:`system_at`.

    Returns
    -------
    positions : numpy.ndarray, shape (M, 2)
        Mean of the intersections of each mark's pairs of lines; NaN where
        no pair's lines intersect.
    pairs : numpy.ndarray, shape (P, 2), int
        All camera pairs ``i < j``.
    near : numpy.ndarray, shape (M, P), bool
        The pair's lines meet the mark at less than
        ``NEAR_BASE_LINE_ANGLE_RAD`` (it lies near their base line).

    """
    n = offsets.shape[1]
    k = 1.0 if anchor_moves else 0.0
    d = offsets - corrections                                  # (M, n, 2)
    p = anchors0 + k * corrections                             # (n, 2)
    pairs = np.array(list(itertools.combinations(range(n), 2)), dtype=np.intp)
    total = np.zeros((offsets.shape[0], 2))
    count = np.zeros(offsets.shape[0])
    near = np.zeros((offsets.shape[0], len(pairs)), dtype=bool)
    length = np.linalg.norm(d, axis=2)
    for column, (i, j) in enumerate(pairs):
        di, dj = d[:, i], d[:, j]
        cross = di[:, 0] * dj[:, 1] - di[:, 1] * dj[:, 0]
        with np.errstate(divide='ignore', invalid='ignore'):
            sine = np.abs(cross) / (length[:, i] * length[:, j])
        both = seen[:, i] & seen[:, j] & (length[:, i] > 0) & (length[:, j] > 0)
        usable = both & (sine > _PARALLEL_SINE)
        near[:, column] = both & ~(sine >= math.sin(NEAR_BASE_LINE_ANGLE_RAD))
        # p_i + t d_i = p_j + u d_j  ->  t = ((p_j - p_i) x d_j) / (d_i x d_j)
        b = p[j] - p[i]
        safe = np.where(usable, cross, 1.0)
        t = (b[0] * dj[:, 1] - b[1] * dj[:, 0]) / safe
        point = p[i] + t[:, None] * di
        total += np.where(usable[:, None], point, 0.0)
        count += usable
    with np.errstate(invalid='ignore'):
        positions = np.where(count[:, None] > 0, total / np.maximum(count, 1)[:, None],
                             np.nan)
    return positions, pairs, near


def least_squares_points(offsets: np.ndarray, seen: np.ndarray, anchors0: np.ndarray,
                         corrections: np.ndarray, anchor_moves: bool) -> np.ndarray:
    """
    Return the point nearest (least squares) to all of each mark's lines.

    Parameters
    ----------
    offsets, seen, anchors0, corrections, anchor_moves
        As for :func:`system_at`.

    Returns
    -------
    numpy.ndarray, shape (M, 2)
        NaN for a mark whose lines do not determine a point.

    """
    k = 1.0 if anchor_moves else 0.0
    d = offsets - corrections                                  # (M, n, 2)
    p = anchors0 + k * corrections                             # (n, 2)
    length = np.linalg.norm(d, axis=2)
    use = seen & (length > 0)
    normal = np.stack([-d[..., 1], d[..., 0]], axis=2) / np.where(use, length, 1.0)[..., None]
    normal *= use[..., None]
    a = np.einsum('mni,mnj->mij', normal, normal)              # sum n n^T, (M, 2, 2)
    b = np.einsum('mni,mn->mi', normal, np.einsum('mni,ni->mn', normal, p))
    det = a[:, 0, 0] * a[:, 1, 1] - a[:, 0, 1] * a[:, 1, 0]
    good = det > _PARALLEL_SINE * np.maximum(use.sum(axis=1), 1) ** 2
    det = np.where(good, det, 1.0)
    x = (a[:, 1, 1] * b[:, 0] - a[:, 0, 1] * b[:, 1]) / det
    y = (a[:, 0, 0] * b[:, 1] - a[:, 1, 0] * b[:, 0]) / det
    return np.where(good[:, None], np.stack([x, y], axis=1), np.nan)
