# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The source's verification of a correction against marks of known coordinates.

The marks' positions (the mean pairwise intersections of their lines) are
brought onto the known coordinates by a least-squares planar similarity; the
deviations ``(dX, dY)`` left over and their RMS ``delta_r`` tell how much the
correction improved the rig (Kozubsky & Ngo 1968, DESIGN.md section 2).
"""

from dataclasses import dataclass
import math
from typing import Optional

import numpy as np
from numpy.typing import ArrayLike

__all__ = ['Similarity', 'Verification', 'fit_similarity', 'verify']


@dataclass(frozen=True)
class Similarity:
    """
    A planar similarity ``p -> centre_to + scale * R(rotation) (p - centre_from)``.

    Attributes
    ----------
    centre_from : numpy.ndarray, shape (2,)
        Centroid of the points mapped (the known reference coordinates).
    centre_to : numpy.ndarray, shape (2,)
        Centroid of the target points (the rig-frame positions).
    rotation_rad : float
        The rotation angle, ``tan(rotation) = sum(Y_f X_o - X_f Y_o) /
        sum(X_f X_o + Y_f Y_o)`` on centred coordinates.
    scale : float
        The scale; ``scale * cos(rotation)`` is the source's
        ``s = sum(X_f X_o + Y_f Y_o) / sum(X_o**2 + Y_o**2)``.

    """

    centre_from: np.ndarray
    centre_to: np.ndarray
    rotation_rad: float
    scale: float

    def apply(self, points: ArrayLike) -> np.ndarray:
        """Map ``points`` (N, 2) into the target frame; return (N, 2)."""
        points = np.asarray(points, dtype=np.float64)
        c, s = math.cos(self.rotation_rad), math.sin(self.rotation_rad)
        rotation = self.scale * np.array([[c, -s], [s, c]])
        return self.centre_to + (points - self.centre_from) @ rotation.T


@dataclass(frozen=True)
class Verification:
    """
    The source's verification against marks of known coordinates.

    Attributes
    ----------
    mark_indices : numpy.ndarray, shape (N,), int
        The marks verified: those with a reference seen by two or more
        cameras whose lines intersect.
    positions_before, positions_after : numpy.ndarray, shape (N, 2)
        Mean pairwise line intersections without / with the correction, in
        the rig's plane frame.
    deviations_before, deviations_after : numpy.ndarray, shape (N, 2)
        ``(dX, dY)``: position minus the similarity-mapped reference.
    delta_r_before, delta_r_after : float
        ``sqrt(sum(dX**2 + dY**2) / N)``, in the rig's plane unit.
    near_base_line : numpy.ndarray, shape (N,), bool
        The mark lies close to the base line of at least one camera pair.
    delta_r_far_before, delta_r_far_after : float or None
        ``delta_r`` over the marks not near any base line (None if none).
    similarity_before, similarity_after : Similarity
        The fitted similarity reference -> rig frame.

    """

    mark_indices: np.ndarray
    positions_before: np.ndarray
    positions_after: np.ndarray
    deviations_before: np.ndarray
    deviations_after: np.ndarray
    delta_r_before: float
    delta_r_after: float
    near_base_line: np.ndarray
    delta_r_far_before: Optional[float]
    delta_r_far_after: Optional[float]
    similarity_before: Similarity
    similarity_after: Similarity


def fit_similarity(references: ArrayLike, positions: ArrayLike) -> Similarity:
    """
    Least-squares similarity bringing ``references`` onto ``positions``.

    Parameters
    ----------
    references : array_like, shape (N, 2)
        Known coordinates ``(X_o, Y_o)``, N >= 2.
    positions : array_like, shape (N, 2)
        Measured rig-frame coordinates ``(X_f, Y_f)``.

    Returns
    -------
    Similarity
        Translation from the centroids; on centred coordinates
        ``tan(phi) = sum(Y_f X_o - X_f Y_o) / sum(X_f X_o + Y_f Y_o)`` and
        ``scale cos(phi) = sum(X_f X_o + Y_f Y_o) / sum(X_o**2 + Y_o**2)``.

    Raises
    ------
    ValueError
        If the shapes differ or the references coincide.

    """
    o = np.asarray(references, dtype=np.float64)
    f = np.asarray(positions, dtype=np.float64)
    if o.ndim != 2 or o.shape[1] != 2 or o.shape != f.shape or o.shape[0] < 2:
        raise ValueError('references and positions must both have shape (N, 2) with '
                         f'N >= 2, got {o.shape} and {f.shape}')
    o_mean, f_mean = o.mean(axis=0), f.mean(axis=0)
    oc, fc = o - o_mean, f - f_mean
    norm = float(np.sum(oc * oc))
    if norm <= 0.0:
        raise ValueError('the reference coordinates all coincide')
    dot = float(np.sum(fc[:, 0] * oc[:, 0] + fc[:, 1] * oc[:, 1]))
    cross = float(np.sum(fc[:, 1] * oc[:, 0] - fc[:, 0] * oc[:, 1]))
    return Similarity(centre_from=o_mean, centre_to=f_mean,
                      rotation_rad=math.atan2(cross, dot), scale=math.hypot(dot, cross) / norm)


def verify(references: np.ndarray, positions_before: np.ndarray, positions_after: np.ndarray,
           near_any: np.ndarray) -> Verification:
    """
    Verify the marks' positions before and after a correction against references.

    Parameters
    ----------
    references : numpy.ndarray, shape (M, 2)
        Known plane coordinates of the marks (NaN rows: unknown).
    positions_before, positions_after : numpy.ndarray, shape (M, 2)
        Mean pairwise line intersections without / with the correction
        (NaN where none).
    near_any : numpy.ndarray, shape (M,), bool
        The mark lies close to the base line of some camera pair.

    Returns
    -------
    Verification
        Over the marks with a reference and a position before and after.

    Raises
    ------
    ValueError
        If fewer than three marks can be verified.

    """
    known = np.all(np.isfinite(references), axis=1)
    usable = known & np.all(np.isfinite(positions_before), axis=1) \
        & np.all(np.isfinite(positions_after), axis=1)
    indices = np.nonzero(usable)[0]
    if indices.size < 3:
        raise ValueError('the verification needs at least 3 marks with a reference '
                         f'that two or more cameras saw, got {indices.size}')
    refs = references[indices]
    results = []
    for positions in (positions_before[indices], positions_after[indices]):
        similarity = fit_similarity(refs, positions)
        deviations = positions - similarity.apply(refs)
        results.append((similarity, deviations))
    near = near_any[indices]

    def delta_r(deviations, select):
        if not np.any(select):
            return None
        return float(np.sqrt(np.sum(deviations[select] ** 2) / np.count_nonzero(select)))

    everything = np.ones(indices.size, dtype=bool)
    (sim_b, dev_b), (sim_a, dev_a) = results
    return Verification(
        mark_indices=indices, positions_before=positions_before[indices],
        positions_after=positions_after[indices], deviations_before=dev_b,
        deviations_after=dev_a, delta_r_before=delta_r(dev_b, everything),
        delta_r_after=delta_r(dev_a, everything), near_base_line=near,
        delta_r_far_before=delta_r(dev_b, ~near), delta_r_far_after=delta_r(dev_a, ~near),
        similarity_before=sim_b, similarity_after=sim_a)
