# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Principal-point correction of a rig of three or more cameras.

The method of Kozubsky & Ngo (JINR preprint 13-4201, 1968), see DESIGN.md
section 2, generalised to ``n >= 3`` cameras and made well-posed.

The lines along which the cameras see a mark, projected onto the plane their
parallel axes are orthogonal to, must meet in one point: for a camera triple,
the 3x3 determinant ``D`` of the three lines' coefficients vanishes. Both
line models, ``'plate'`` (the source's plates, the anchor moves with the
correction) and ``'digital'`` (a rover rig, fixed anchors), take one code
path; :mod:`stereo_normal_ros.core.concurrency` describes them.

Concurrency cannot see a common shift of all principal points nor a common
scaling of their layout about its centroid (the *gauge*, three directions of
the ``2n`` unknowns). The solver returns the minimum-norm correction
orthogonal to the gauge and reports the gauge and the conditioning.

The determinants and their Jacobian are in
:mod:`stereo_normal_ros.core.concurrency`, the gauge in
:mod:`stereo_normal_ros.core.gauge`, the verification against marks of known
coordinates in :mod:`stereo_normal_ros.core.verification`; this module solves.
"""

from dataclasses import dataclass
import numbers
from typing import Any, Dict, Optional, Sequence

import numpy as np
from numpy.typing import ArrayLike

from stereo_normal_ros.core.concurrency import (
    as_observations, as_points, gradient_weighted, least_squares_points, model_moves_anchor,
    pairwise_intersections, system_at)
from stereo_normal_ros.core.gauge import gauge_at, gauge_complement, GAUGE_NAMES
from stereo_normal_ros.core.verification import Verification, verify

__all__ = ['COLLINEAR_RTOL', 'CorrectionResult', 'GN_TOLERANCE', 'RANK_RTOL',
           'UNDETERMINED_RATIO', 'WEIGHTINGS', 'correct_principal_points']

WEIGHTINGS = ('none', 'gradient')
# Singular values of the observable Jacobian below this fraction of the
# largest count as zero: a rank deficiency beyond the gauge.
RANK_RTOL = 1e-10
# An observable direction whose singular value is below this multiple of the
# gauge directions' (the noise floor at the solution) counts as undetermined.
UNDETERMINED_RATIO = 10.0
# Marks whose planar positions span less than this fraction of their length
# across their principal axis count as lying on one line.
COLLINEAR_RTOL = 1e-2
# Gauss-Newton stops when the step relative to the corrections (or to 1e-4 of
# the largest offset, if larger), or the cost change relative to the cost, is
# below this.
GN_TOLERANCE = 1e-10


@dataclass(frozen=True)
class CorrectionResult:
    """
    The outcome of :func:`correct_principal_points`.

    Attributes
    ----------
    model : str
        ``'plate'`` or ``'digital'``.
    camera_names : tuple of str, length n
    mark_ids : tuple, length M
    corrections : numpy.ndarray, shape (n, 2)
        ``(alpha_j, beta_j)``, in the offsets' unit: the true principal point
        is the assumed one plus this. Minimum-norm, orthogonal to ``gauge``.
    principal_points : numpy.ndarray, shape (n, 2)
        The assumed principal points, as given.
    corrected_principal_points : numpy.ndarray, shape (n, 2)
        ``principal_points + corrections``.
    gauge : numpy.ndarray, shape (3, 2n)
        Orthonormal unobservable directions (``GAUGE_NAMES``) at the solution.
    singular_values : numpy.ndarray, shape (2n,)
        Of the full Jacobian at the solution, descending (three near zero).
    gauge_singular_values : numpy.ndarray, shape (3,)
        Of the Jacobian along the gauge at the solution: the noise floor
        (zero for exactly concurrent data).
    observable_singular_values : numpy.ndarray, shape (2n - 3,)
        Of the Jacobian restricted to the orthogonal complement of the gauge.
    smallest_observable_singular_value : float
    condition_number : float
        Largest over smallest observable singular value.
    rank : int
        Numerical rank: the observable singular values clearly above the
        noise floor, ``UNDETERMINED_RATIO`` times the largest gauge one
        (``2n - 3`` for a solvable rig).
    n_residuals : int
        Number of determinants (complete triple, mark) used.
    iterations : int
        Gauss-Newton iterations done after the one-step solution.
    converged : bool
        True if the Gauss-Newton stopping rule (step or cost change relative
        below ``GN_TOLERANCE``) was met; False without iterations, when
        ``iterations`` ran out, or when a step increased the cost (that step
        is then discarded).
    cost_before, cost_after : float
        ``sum D**2`` with zero and with the returned corrections (each ``D``
        divided by its gradient's length with ``weighting='gradient'``).
    positions : numpy.ndarray, shape (M, 2)
        Mean pairwise intersection of each mark's corrected lines, in the
        plane frame; NaN for a mark seen by fewer than two cameras.
    near_base_line_pairs : tuple of tuple of (str, str), length M
        For each mark, the camera pairs whose lines meet it at less than
        ``NEAR_BASE_LINE_ANGLE_RAD`` (the mark lies near their base line).
    verification : Verification or None
        None without references.
    weighting : str
        ``'none'`` or ``'gradient'`` (see :func:`correct_principal_points`).

    """

    model: str
    camera_names: tuple
    mark_ids: tuple
    corrections: np.ndarray
    principal_points: np.ndarray
    corrected_principal_points: np.ndarray
    gauge: np.ndarray
    singular_values: np.ndarray
    gauge_singular_values: np.ndarray
    observable_singular_values: np.ndarray
    smallest_observable_singular_value: float
    condition_number: float
    rank: int
    n_residuals: int
    iterations: int
    converged: bool
    cost_before: float
    cost_after: float
    positions: np.ndarray
    near_base_line_pairs: tuple
    verification: Optional[Verification] = None
    weighting: str = 'none'

    def to_dict(self, units: Optional[str] = None) -> Dict[str, Any]:
        """
        Return a JSON-ready dict of the result.

        Parameters
        ----------
        units : str, optional
            Free text echoed as ``units``.

        Returns
        -------
        dict
            Keys ``model``, ``units``, ``cameras``, ``corrections`` (camera
            name -> ``[alpha, beta]``), ``corrected_principal_points``,
            ``gauge`` (list of 3 lists of length 2n), ``gauge_names``,
            ``singular_values``, ``gauge_singular_values``, ``observable_singular_values``,
            ``smallest_observable_singular_value``, ``condition_number``,
            ``rank``, ``n_residuals``, ``iterations``, ``converged``,
            ``cost_before``, ``cost_after``, ``delta_r_before``,
            ``delta_r_after``, ``delta_r_far_before``, ``delta_r_far_after``
            (None without references) and ``points`` (one dict per mark).

        """
        verification = self.verification
        deviations = {}
        if verification is not None:
            for row, index in enumerate(verification.mark_indices):
                deviations[int(index)] = (verification.deviations_before[row].tolist(),
                                          verification.deviations_after[row].tolist())
        points = []
        for index, mark_id in enumerate(self.mark_ids):
            before, after = deviations.get(index, (None, None))
            position = self.positions[index]
            pairs = self.near_base_line_pairs[index]
            points.append({
                'id': mark_id,
                'position': position.tolist() if np.all(np.isfinite(position)) else None,
                'deviation_before': before,
                'deviation_after': after,
                'near_base_line': bool(pairs),
                'near_base_line_pairs': [list(pair) for pair in pairs],
            })

        def optional(name):
            if verification is None:
                return None
            value = getattr(verification, name)
            return None if value is None else float(value)

        return {
            'model': self.model,
            'units': units,
            'cameras': list(self.camera_names),
            'corrections': {name: self.corrections[j].tolist()
                            for j, name in enumerate(self.camera_names)},
            'corrected_principal_points': {
                name: self.corrected_principal_points[j].tolist()
                for j, name in enumerate(self.camera_names)},
            'gauge': self.gauge.tolist(),
            'gauge_names': list(GAUGE_NAMES),
            'singular_values': self.singular_values.tolist(),
            'gauge_singular_values': self.gauge_singular_values.tolist(),
            'observable_singular_values': self.observable_singular_values.tolist(),
            'smallest_observable_singular_value': self.smallest_observable_singular_value,
            'condition_number': self.condition_number,
            'rank': self.rank,
            'n_residuals': self.n_residuals,
            'iterations': self.iterations,
            'converged': self.converged,
            'cost_before': self.cost_before,
            'cost_after': self.cost_after,
            'delta_r_before': optional('delta_r_before'),
            'delta_r_after': optional('delta_r_after'),
            'delta_r_far_before': optional('delta_r_far_before'),
            'delta_r_far_after': optional('delta_r_far_after'),
            'points': points,
            'weighting': self.weighting,
        }


def _anchor_moves_and_anchors(model, principal_points, anchors, n):
    anchor_moves = model_moves_anchor(model)
    principal_points = as_points('principal_points', principal_points, n)
    if anchor_moves:
        if anchors is not None:
            raise ValueError("anchors are used by the 'digital' model only; the "
                             "'plate' model's lines pass through the principal points")
        return anchor_moves, principal_points, principal_points
    if anchors is None:
        raise ValueError("the 'digital' model needs anchors (n, 2): the camera "
                         'centres projected onto the common plane')
    return anchor_moves, principal_points, as_points('anchors', anchors, n)


def _undetermined_cameras(jacobian, null_vectors, floor, names):
    """
    Name the cameras that carry an unobservable direction beyond the gauge.

    A camera whose own two columns of the Jacobian are (nearly) dependent
    cannot be corrected even with all others fixed: name those. Otherwise
    name the cameras that dominate the unobservable directions.
    """
    n = len(names)
    blocks = jacobian.reshape(jacobian.shape[0], n, 2).transpose(1, 0, 2)    # (n, K, 2)
    weakest = np.linalg.svd(blocks, compute_uv=False)[:, -1]
    alone = np.nonzero(weakest < UNDETERMINED_RATIO * floor)[0]
    if alone.size:
        return [names[j] for j in alone]
    weights = np.linalg.norm(null_vectors.reshape(null_vectors.shape[0], n, 2), axis=2)
    weights = weights.max(axis=0)
    return [names[j] for j in np.nonzero(weights >= 0.5 * weights.max())[0]]


def _deficiency_error(count, cameras, detail):
    return ValueError(
        f'rank deficiency beyond the gauge: {count} more direction(s) than the common '
        f'shift and scale are unobservable; the corrections of {", ".join(cameras)} '
        f'cannot be determined ({detail}; spread the marks over the plane and let '
        'each camera see several of them together with two other cameras)')


def _solve_step(system, gauge, corrections):
    """
    One Gauss-Newton step constrained to the gauge's complement.

    Minimise ``|r + J (c_new - c)|`` over ``c_new = N z`` with ``N`` an
    orthonormal basis of the gauge's complement. Return ``c_new`` (n, 2),
    the observable singular values (2n - 3,) and the unobservable directions
    beyond the gauge (k, 2n), k = 0 when the step is well-posed (else the
    rank-truncated step is returned).
    """
    basis = gauge_complement(gauge)
    u, s, vt = np.linalg.svd(system.jacobian @ basis, full_matrices=False)
    rank = int(np.count_nonzero(s > RANK_RTOL * s[0])) if s[0] > 0 else 0
    rhs = system.jacobian @ corrections.ravel() - system.residuals
    z = vt[:rank].T @ ((u[:, :rank].T @ rhs) / s[:rank])
    return (basis @ z).reshape(-1, 2), s, (basis @ vt[rank:].T).T


def _check_above_noise_floor(system, gauge, names):
    """
    Raise if an observable direction is no better determined than the gauge.

    At a solution the gauge directions' singular values are the noise floor
    (exactly zero for exact data); a direction near that floor is as
    unobservable as the gauge.
    """
    basis = gauge_complement(gauge)
    _, s, vt = np.linalg.svd(system.jacobian @ basis, full_matrices=False)
    floor = max(float(np.linalg.norm(system.jacobian @ gauge.T, 2)), RANK_RTOL * s[0])
    weak = s < UNDETERMINED_RATIO * floor
    if np.any(weak):
        null = (basis @ vt[weak].T).T
        raise _deficiency_error(
            int(np.count_nonzero(weak)),
            _undetermined_cameras(system.jacobian, null, floor, names),
            f'singular value {s[-1]:.3g} against the gauge noise floor {floor:.3g}')


def _check_not_collinear(positions, anchors, names):
    """Raise if the marks' planar positions lie on (or very near) one line."""
    located = positions[np.all(np.isfinite(positions), axis=1)]
    if located.shape[0] < 2:
        raise ValueError('too few marks with a position: the marks seen by three or '
                         'more cameras do not locate two distinct points')
    centre = located.mean(axis=0)
    _, spread, vt = np.linalg.svd(located - centre, full_matrices=False)
    layout = float(np.max(np.linalg.norm(anchors - anchors.mean(axis=0), axis=1)))
    size = float(np.max(np.linalg.norm(located - centre, axis=1)))
    if size < COLLINEAR_RTOL * layout:
        raise ValueError(
            f'the marks seen by three or more cameras all lie at one point (within '
            f'{size:.3g} plane units, for a camera layout of radius {layout:.3g}): the '
            'corrections are not determined; use marks spread over the plane')
    if spread[-1] >= COLLINEAR_RTOL * spread[0]:
        return
    extent = np.ptp((located - centre) @ vt[0])
    off_line = np.abs((anchors - centre) @ vt[-1])
    on_line = [names[j] for j in np.nonzero(off_line <= COLLINEAR_RTOL * max(extent, 1e-300))[0]]
    where = ''
    if len(on_line) == 1:
        where = f' through the anchor of {on_line[0]}'
    elif len(on_line) == 2:
        where = f' along the base line {on_line[0]}-{on_line[1]}'
    elif on_line:
        where = f' along the line of the anchors of {", ".join(on_line)}'
    raise ValueError(
        f'the marks seen by three or more cameras lie on one line{where} (width across '
        f'the line {spread[-1] / max(spread[0], 1e-300):.1e} of its length): such a set '
        'leaves the corrections singular or weakly determined; use marks spread over '
        'the plane')


def _names(name, values, count, default):
    if values is None:
        return tuple(default(i) for i in range(count))
    values = tuple(values)
    if len(values) != count:
        raise ValueError(f'{name} must have {count} entries, got {len(values)}')
    try:
        unique = len(set(values)) == count
    except TypeError:
        raise ValueError(f'{name} must be text or numbers, got {list(values)}') from None
    if not unique:
        raise ValueError(f'{name} must be unique, got {list(values)}')
    return values


def correct_principal_points(observations: ArrayLike, principal_points: ArrayLike, *,
                             anchors: Optional[ArrayLike] = None, model: str = 'digital',
                             iterations: int = 0, camera_names: Optional[Sequence[str]] = None,
                             references: Optional[ArrayLike] = None,
                             mark_ids: Optional[Sequence[Any]] = None,
                             weighting: str = 'none') -> CorrectionResult:
    """
    Find the principal-point corrections that make every mark's lines concurrent.

    Minimises ``sum D**2`` over all camera triples and marks seen by the
    whole triple: the linearised one-step solution, then up to
    ``iterations`` Gauss-Newton iterations. The common shift and scale
    (the gauge) are fixed: the result is the minimum-norm correction
    orthogonal to them.

    Parameters
    ----------
    observations : array_like, shape (M, n, 2)
        Image offsets of each mark in each camera relative to the camera's
        assumed principal point (offset unit: plate mm, pixels); NaN in both
        coordinates where the camera did not see the mark.
    principal_points : array_like, shape (n, 2)
        The assumed principal points: plate: the fiducial crosses
        ``(X_j0, Y_j0)`` in the common plate frame; digital: ``(cx, cy)``
        in pixels (not used by the geometry, echoed).
    anchors : array_like, shape (n, 2), optional
        Digital model only (required there): the camera centres projected
        onto the common plane, in plane coordinates.
    model : {'digital', 'plate'}
        The line model of DESIGN.md section 2.
    iterations : int
        Maximum number of Gauss-Newton iterations after the one-step solution.
    camera_names : sequence of str, length n, optional
        Default ``cam1 ... camn``.
    references : array_like, shape (M, 2), optional
        Known plane coordinates of the marks (NaN rows: unknown), for the
        source's verification protocol.
    mark_ids : sequence, length M, optional
        Default ``1 ... M``.
    weighting : {'none', 'gradient'}
        ``'none'``: the source's ``sum D**2``. ``'gradient'`` (digital model
        only): each ``D`` divided by the length of its gradient with respect
        to the offsets, re-evaluated at every iteration (Sampson's
        first-order distance): under equal pixel noise far marks and
        near ones then count alike, which on noisy feature tracks cuts the
        spread of the corrections several-fold.

    Returns
    -------
    CorrectionResult

    Raises
    ------
    ValueError
        Fewer than three cameras, bad shapes, non-finite numbers, too few
        residuals for the ``2n - 3`` observable unknowns, marks all on one
        line, or a rank deficiency beyond the gauge (naming the cameras).

    """
    offsets, seen = as_observations(observations)
    n_marks, n = seen.shape
    if n < 3:
        raise ValueError(f'the correction needs at least three cameras, got {n}')
    anchor_moves, principal_points, anchors0 = _anchor_moves_and_anchors(
        model, principal_points, anchors, n)
    if weighting not in WEIGHTINGS:
        raise ValueError(f'weighting must be one of {WEIGHTINGS}, got {weighting!r}')
    if weighting == 'gradient' and anchor_moves:
        raise ValueError("weighting='gradient' is for the 'digital' model only")

    def build(at):
        system = system_at(offsets, seen, anchors0, at, anchor_moves)
        return gradient_weighted(system) if weighting == 'gradient' else system
    names = _names('camera_names', camera_names, n, lambda i: f'cam{i + 1}')
    ids = _names('mark_ids', mark_ids, n_marks, lambda i: i + 1)
    if isinstance(iterations, bool) or not isinstance(iterations, numbers.Integral) \
            or iterations < 0:
        raise ValueError(f'iterations must be a non-negative integer, got {iterations!r}')
    iterations = int(iterations)
    if references is not None:
        references = np.asarray(references, dtype=np.float64)
        if references.shape != (n_marks, 2):
            raise ValueError(f'references must have shape ({n_marks}, 2), got '
                             f'{references.shape}')
        finite = np.isfinite(references)
        if np.any(finite.any(axis=1) & ~finite.all(axis=1)) \
                or np.any(np.isinf(references)):
            raise ValueError('references contain non-finite numbers: a mark without a '
                             'reference must be NaN in both coordinates')

    # Enough independent equations? A mark seen by m >= 3 cameras gives m - 2.
    per_mark = seen.sum(axis=1)
    equations = int(np.sum(np.maximum(per_mark - 2, 0)))
    if equations < 2 * n - 3:
        raise ValueError(
            f'too few marks: {n} cameras have {2 * n - 3} observable unknowns, but the '
            f'marks seen by three or more cameras give only {equations} independent '
            'concurrency equations')
    # Each camera's two unknowns need two marks it sees with two other cameras.
    shared = np.count_nonzero(seen & (per_mark >= 3)[:, None], axis=0)
    if np.any(shared < 2):
        parts = [f'{names[j]} ({"no mark" if shared[j] == 0 else "only one mark"})'
                 for j in np.nonzero(shared < 2)[0]]
        raise ValueError(
            f'the corrections of {", ".join(parts)} cannot be determined: each camera '
            'needs at least two marks that it sees together with two other cameras')
    zero = np.zeros((n, 2))
    system = build(zero)
    cost_before = system.cost
    corrections, s_obs, null = _solve_step(system, gauge_at(anchors0, zero, anchor_moves), zero)
    points = least_squares_points(offsets, seen, anchors0, corrections, anchor_moves)
    _check_not_collinear(points[per_mark >= 3],
                         anchors0 + corrections if anchor_moves else anchors0, names)
    if null.shape[0]:
        raise _deficiency_error(
            null.shape[0],
            _undetermined_cameras(system.jacobian, null, RANK_RTOL * s_obs[0], names),
            f'observable rank {s_obs.size - null.shape[0]} of {s_obs.size}')
    system = build(corrections)
    _check_above_noise_floor(system, gauge_at(anchors0, corrections, anchor_moves), names)
    cost = system.cost
    done, converged = 0, False
    # Corrections below 1e-4 of the largest offset count as zero for the step rule.
    step_floor = 1e-4 * float(np.abs(offsets).max())
    while done < iterations:
        gauge = gauge_at(anchors0, corrections, anchor_moves)
        new, s_obs, null = _solve_step(system, gauge, corrections)
        if null.shape[0]:
            raise _deficiency_error(
                null.shape[0],
                _undetermined_cameras(system.jacobian, null, RANK_RTOL * s_obs[0], names),
                f'observable rank {s_obs.size - null.shape[0]} of {s_obs.size} at '
                f'iteration {done + 1}')
        step = float(np.linalg.norm(new - corrections))
        new_system = build(new)
        new_cost = new_system.cost
        done += 1
        small_step = step <= GN_TOLERANCE * max(float(np.linalg.norm(new)), step_floor)
        small_change = abs(cost - new_cost) <= GN_TOLERANCE * cost
        if not (small_step or small_change) and new_cost > cost:
            break           # the step made things worse: keep the previous iterate
        corrections, cost, system = new, new_cost, new_system
        if small_step or small_change:
            converged = True
            break

    gauge = gauge_at(anchors0, corrections, anchor_moves)
    singular_values = np.linalg.svd(system.jacobian, compute_uv=False)
    gauge_values = np.linalg.svd(system.jacobian @ gauge.T, compute_uv=False)
    s_obs = np.linalg.svd(system.jacobian @ gauge_complement(gauge), compute_uv=False)
    floor = max(float(gauge_values[0]), RANK_RTOL * float(s_obs[0]))
    rank = int(np.count_nonzero(s_obs >= UNDETERMINED_RATIO * floor))
    positions = least_squares_points(offsets, seen, anchors0, corrections, anchor_moves)
    _, pairs, near = pairwise_intersections(offsets, seen, anchors0, corrections, anchor_moves)
    near_pairs = tuple(tuple((names[pairs[c, 0]], names[pairs[c, 1]])
                             for c in np.nonzero(near[m])[0]) for m in range(n_marks))
    verification = None
    if references is not None:
        before, _, _ = pairwise_intersections(offsets, seen, anchors0, zero, anchor_moves)
        after, _, _ = pairwise_intersections(offsets, seen, anchors0, corrections, anchor_moves)
        verification = verify(references, before, after, near.any(axis=1))
    return CorrectionResult(
        model=model, camera_names=names, mark_ids=ids, corrections=corrections,
        principal_points=principal_points,
        corrected_principal_points=principal_points + corrections, gauge=gauge,
        singular_values=singular_values, gauge_singular_values=gauge_values,
        observable_singular_values=s_obs,
        smallest_observable_singular_value=float(s_obs[-1]),
        condition_number=float(s_obs[0] / s_obs[-1]), rank=rank,
        n_residuals=int(system.residuals.size), iterations=done, converged=converged,
        cost_before=cost_before, cost_after=cost, positions=positions,
        near_base_line_pairs=near_pairs, verification=verification, weighting=weighting)
