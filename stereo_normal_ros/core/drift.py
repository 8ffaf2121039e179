# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Principal-point drift from the residuals of ordinary feature tracks.

On a normal rig (:mod:`stereo_normal_ros.core.nview`) principal-point errors
``δ_k`` (true minus assumed) add ``(I - H) δ`` to the residuals of every
track (``H`` the hat matrix of the track's design matrix, which depends only
on which cameras saw it), whatever the point. The maximum-likelihood ``δ``,
jointly with every track's point, solves ``(Σ_t Q_t) δ = Σ_t r_t`` with
``Q_t = I - H_t`` embedded over all cameras; when every track is seen by the
same cameras this is the per-camera mean residual. ``Σ Q_t`` is singular
along the 3-dimensional gauge of the principal-point correction (a common
shift, a common scaling of the layout): the estimate is fixed on a reference
pair the way the node fixes the correction's, or minimum-norm.

numpy only; nothing here imports ROS.
"""

from dataclasses import dataclass
import math
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np
from numpy.typing import ArrayLike

from stereo_normal_ros.core.gauge import gauge_basis, GAUGE_DIMENSION, pair_reference_map
from stereo_normal_ros.core.nview import design_matrix, NormalRig, track_residuals

__all__ = ['DriftEstimate', 'estimate_drift']

# Eigenvalues of the drift normal matrix below this fraction of the largest
# count as zero (its null space is the gauge, and any camera left unseen).
_RANK_RTOL = 1e-9


@dataclass(frozen=True, eq=False)
class DriftEstimate:
    """
    Principal-point offsets estimated from the residuals of ordinary tracks.

    Attributes
    ----------
    camera_names : tuple of str
        The rig's cameras.
    offsets_px : ndarray, shape (n, 2)
        Estimated true minus assumed principal point of each camera (the
        correction to add), image units, with the gauge fixed as
        `gauge_reference` says; NaN for cameras no usable track saw with two
        others.
    covariance : ndarray, shape (2n, 2n)
        Covariance of ``offsets_px.ravel()`` (robust sandwich estimate from
        the tracks' own scatter); NaN rows and columns for unobserved cameras.
    standard_error_px : ndarray, shape (n, 2)
        Square roots of the diagonal of `covariance`.
    observed : ndarray of bool, shape (n,)
        Cameras the estimate covers.
    tracks_used : int
        Tracks of three or more views that entered the estimate.
    tracks_rejected : int
        Tracks of three or more views left out as outliers (residual above
        the limit after the offsets are taken out) or invalid.
    noise_px : float
        Pixel noise per coordinate estimated from the remaining residuals.
    inliers : ndarray of bool, shape (N,)
        Over the input tracks: those that entered the estimate.
    gauge_reference : tuple of 2 str, or None
        The pair whose mean and differential offset along its base are
        fixed at zero; None: the minimum-norm offsets (orthogonal to the
        gauge).

    """

    camera_names: tuple
    offsets_px: np.ndarray
    covariance: np.ndarray
    standard_error_px: np.ndarray
    observed: np.ndarray
    tracks_used: int
    tracks_rejected: int
    noise_px: float
    inliers: np.ndarray
    gauge_reference: Optional[Tuple[str, str]] = None

    def along_offset_error_px(self) -> np.ndarray:
        """
        Return each camera's standard error along its own offset, shape (n,).

        ``sqrt(uᵀ C_k u)`` with ``u`` the unit offset and ``C_k`` the
        camera's 2x2 covariance block; the larger axis of the block where
        the offset is zero; NaN for unobserved cameras.
        """
        n = len(self.camera_names)
        out = np.full(n, np.nan)
        for k in np.flatnonzero(self.observed):
            block = self.covariance[2 * k:2 * k + 2, 2 * k:2 * k + 2]
            norm = float(np.linalg.norm(self.offsets_px[k]))
            if norm > 0.0:
                u = self.offsets_px[k] / norm
                out[k] = math.sqrt(max(float(u @ block @ u), 0.0))
            else:
                out[k] = math.sqrt(max(float(np.linalg.eigvalsh(block)[-1]), 0.0))
        return out

    def exceeding(self, limit_px: float, sigmas: float) -> List[int]:
        """
        Return the cameras whose offset exceeds `limit_px` with significance.

        A camera is listed when ``|δ_k| - limit_px > sigmas × σ_k`` with
        ``σ_k`` its standard error along the offset: the lower confidence
        bound of the offset's length is above the limit.

        Parameters
        ----------
        limit_px : float
            The offset length to exceed, image units (>= 0).
        sigmas : float
            The one-sided significance, in standard errors.

        Returns
        -------
        list of int
            Camera indices, largest excess (in standard errors) first.

        """
        lengths = np.linalg.norm(self.offsets_px, axis=1)
        errors = self.along_offset_error_px()
        with np.errstate(divide='ignore', invalid='ignore'):
            excess = (lengths - float(limit_px)) / errors
        hits = [int(k) for k in np.flatnonzero(self.observed)
                if lengths[k] > limit_px and excess[k] > sigmas]
        return sorted(hits, key=lambda k: -excess[k])


def _projectors(layout, codes, n):
    """Return {code: (2n, 2n) residual projector of the cameras in the bit code}."""
    out = {}
    for code in codes:
        seen = np.array([(int(code) >> k) & 1 for k in range(n)], dtype=bool)
        design = design_matrix(layout, seen)
        hat = design @ np.linalg.solve(design.T @ design, design.T)
        index = np.flatnonzero(np.repeat(seen, 2))
        projector = np.zeros((2 * n, 2 * n))
        projector[np.ix_(index, index)] = np.eye(index.size) - hat
        out[int(code)] = projector
    return out


def estimate_drift(rig: NormalRig, tracks: ArrayLike, *,
                   principal_points: Optional[ArrayLike] = None,
                   reference_pair: Optional[Sequence[Union[str, int]]] = None,
                   max_residual_px: float = math.inf, iterations: int = 3) -> DriftEstimate:
    """
    Estimate the principal-point offsets of the cameras from ordinary tracks.

    Uses the tracks seen by three or more cameras and valid (in front of
    the rig). Their residuals carry ``(I - H) δ`` for the offsets ``δ``;
    the maximum-likelihood ``δ`` (jointly with every track's point) solves
    ``(Σ Q_t) δ = Σ r_t``. Robust start: per visibility pattern, the
    coordinate-wise median residual; then ``iterations`` rounds that drop
    the tracks whose residual per degree of freedom, with the current
    offsets taken out, exceeds `max_residual_px`, and re-solve.

    Parameters
    ----------
    rig : NormalRig
        The rig.
    tracks : array_like, shape (N, n, 2)
        As for :func:`triangulate_tracks` (NaN where unseen).
    principal_points : array_like, shape (n, 2), optional
        The assumed principal points, subtracted from the coordinates.
    reference_pair : tuple of 2 (str or int), optional
        Fix the gauge on this pair: its mean offset and its differential
        offset along its base are zero (as the node's correction does).
        Default: the minimum-norm offsets, orthogonal to the gauge.
    max_residual_px : float, optional
        Outlier limit on the residual per degree of freedom, image units.
    iterations : int, optional
        Rounds of outlier rejection and re-solving (>= 0).

    Returns
    -------
    DriftEstimate

    Raises
    ------
    ValueError
        On bad shapes or arguments; when fewer than three cameras are
        covered by usable tracks; when the reference pair is not covered;
        or when the tracks leave more than the gauge undetermined.

    """
    n = rig.camera_count
    if isinstance(iterations, bool) or int(iterations) != iterations or iterations < 0:
        raise ValueError(f'iterations must be a non-negative integer, got {iterations!r}')
    limit = float(max_residual_px)
    if not limit > 0.0:
        raise ValueError(f'max_residual_px must be > 0, got {max_residual_px!r}')
    pair = None
    if reference_pair is not None:
        pair = tuple(rig.index(c) if isinstance(c, str) else int(c) for c in reference_pair)
        if len(pair) != 2 or pair[0] == pair[1] or not all(0 <= c < n for c in pair):
            raise ValueError(f'reference_pair must name two different cameras of '
                             f'{list(rig.camera_names)}, got {reference_pair!r}')
    residuals, seen, valid = track_residuals(rig, tracks, principal_points=principal_points)
    views = seen.sum(axis=1)
    usable = valid & (views >= 3)
    candidates = int(np.count_nonzero(views >= 3))
    residuals, seen, views = residuals[usable], seen[usable], views[usable]
    observed = seen.any(axis=0) if seen.size else np.zeros(n, dtype=bool)
    if np.count_nonzero(observed) < 3:
        raise ValueError(f'{residuals.shape[0]} usable tracks seen by three or more cameras '
                         f'cover {np.count_nonzero(observed)} cameras; the drift needs three')
    if pair is not None and not observed[list(pair)].all():
        missing = [rig.camera_names[c] for c in pair if not observed[c]]
        raise ValueError(f'the reference pair camera(s) {", ".join(missing)} saw no usable '
                         'track together with two other cameras')
    flat = residuals.reshape(residuals.shape[0], 2 * n)
    codes = seen.astype(np.int64) @ (1 << np.arange(n, dtype=np.int64))
    unique, inverse = np.unique(codes, return_inverse=True)
    projectors = _projectors(rig.layout, unique, n)
    stack = np.stack([projectors[int(c)] for c in unique])            # (P, 2n, 2n)
    index = np.flatnonzero(np.repeat(observed, 2))
    dof = 2.0 * views - 3.0

    def normal_inverse(inliers):
        counts = np.bincount(inverse[inliers], minlength=unique.size).astype(np.float64)
        normal = np.einsum('p,pij->ij', counts, stack)[np.ix_(index, index)]
        values, vectors = np.linalg.eigh(normal)
        keep = values > _RANK_RTOL * values[-1]
        null = index.size - int(np.count_nonzero(keep))
        if null > GAUGE_DIMENSION:
            raise ValueError(
                f'the tracks leave {null - GAUGE_DIMENSION} direction(s) beyond the common '
                'shift and scale undetermined: cameras need tracks that they see together '
                'with two others spread over the layout')
        full = np.zeros((2 * n, 2 * n))
        full[np.ix_(index, index)] = (vectors[:, keep] / values[keep]) @ vectors[:, keep].T
        return full

    # Robust start: the coordinate-wise median residual of each pattern.
    medians = np.zeros((unique.size, 2 * n))
    for p in range(unique.size):
        medians[p] = stack[p] @ np.median(flat[inverse == p], axis=0)
    counts = np.bincount(inverse, minlength=unique.size).astype(np.float64)
    every = np.ones(flat.shape[0], dtype=bool)
    offsets = normal_inverse(every) @ (counts @ medians)
    inliers = every
    for _ in range(int(iterations) + 1):
        errors = flat - (stack @ offsets)[inverse]
        rms = np.sqrt(np.einsum('ti,ti->t', errors, errors) / dof)
        inliers = rms <= limit
        if np.count_nonzero(inliers) == 0:
            raise ValueError(f'every track has a residual above {limit:g} px per degree of '
                             'freedom, even with the estimated offsets taken out')
        inverse_normal = normal_inverse(inliers)
        offsets = offsets + inverse_normal @ errors[inliers].sum(axis=0)
    errors = flat[inliers] - (stack @ offsets)[inverse[inliers]]
    covariance = inverse_normal @ (errors.T @ errors) @ inverse_normal
    rank = 2 * int(np.count_nonzero(observed)) - 3
    spare = float(dof[inliers].sum()) - rank
    noise = math.sqrt(float(np.einsum('ti,ti->', errors, errors)) / spare) \
        if spare > 0 else math.nan
    if pair is not None:
        sub = np.flatnonzero(observed)
        gauge = gauge_basis(rig.layout[sub], model='digital')
        mapping = pair_reference_map(gauge, rig.layout[sub],
                                     tuple(int(np.flatnonzero(sub == c)[0]) for c in pair))
        restricted = np.zeros((2 * n, 2 * n))
        restricted[np.ix_(index, index)] = mapping
        offsets = restricted @ offsets
        covariance = restricted @ covariance @ restricted.T
    offsets = offsets.reshape(n, 2)
    offsets[~observed] = np.nan
    hidden = np.repeat(~observed, 2)
    covariance[hidden, :] = np.nan
    covariance[:, hidden] = np.nan
    for array in (offsets, covariance, observed):
        array.setflags(write=False)
    errors_px = np.sqrt(np.clip(np.diag(covariance), 0.0, None)).reshape(n, 2)
    used = np.zeros(usable.shape[0], dtype=bool)
    used[np.flatnonzero(usable)[inliers]] = True
    for array in (errors_px, used):
        array.setflags(write=False)
    return DriftEstimate(
        camera_names=rig.camera_names, offsets_px=offsets, covariance=covariance,
        standard_error_px=errors_px, observed=observed,
        tracks_used=int(np.count_nonzero(inliers)),
        tracks_rejected=candidates - int(np.count_nonzero(inliers)), noise_px=noise,
        inliers=used,
        gauge_reference=None if pair is None else tuple(rig.camera_names[c] for c in pair))
