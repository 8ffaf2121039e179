# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Closed-form maximum-likelihood triangulation over n views of a normal rig.

A *normal rig* of n cameras shares one orientation (optical axis ``ζ``,
image axes ``i``, ``j = ζ × i``, ``M = [iᵀ; jᵀ]``) and one focal distance
``d``, and has every projection centre ``K_k`` in one plane orthogonal to
``ζ``. A point ``P`` then lies at the same depth ``Z`` in every camera, and
its image in camera k, relative to that camera's principal point, is::

    p_k = (d / Z) (M P - M K_k) = c - a m_k,   a = d / Z,  c = a M P,  m_k = M K_k

linear in ``(a, c)``. Least squares over the cameras that see the point
(weights ``w_k`` in {0, 1}, means ``m̄``, ``p̄`` over them)::

    a = -Σ w_k (m_k - m̄)·(p_k - p̄) / Σ w_k |m_k - m̄|²,   c = p̄ + a m̄
    P = K̄ + (T p̄ + d ζ) / a            (K̄ the mean centre of those cameras)

is the maximum-likelihood point under equal isotropic pixel noise (the map
from ``(a, c)`` to ``P`` is one-to-one for ``a > 0``); for two views it is
the signed solution (18) of :mod:`stereo_normal_ros.core.geometry`. The
residuals ``r_k = p_k - c + a m_k`` have ``2v - 3`` degrees of freedom for
``v`` views.

Covariance: ``Cov(a) = σ² / S`` with ``S = Σ w_k |m_k - m̄|²``, ``p̄`` is
uncorrelated with ``a`` and has ``σ² I / v``, so to first order::

    Cov(P) = (σ² / a²) [ (P - K̄)(P - K̄)ᵀ / S + (I - ζζᵀ) / v ]

Principal-point errors ``δ_k`` (true minus assumed) add ``(I - H) δ`` to the
residuals of every point (``H`` the hat matrix of the point's design matrix);
:mod:`stereo_normal_ros.core.drift` estimates them from
:func:`track_residuals`.

numpy only; nothing here imports ROS.
"""

from dataclasses import dataclass
import functools
import math
import threading
from typing import Optional, Sequence, Tuple, Union

import numpy as np
from numpy.typing import ArrayLike, DTypeLike

from stereo_normal_ros.core.geometry import (
    DEFAULT_ORTHOGONALITY_TOLERANCE, NormalStereoRig, unit_vector3)

__all__ = [
    'COVARIANCE_COMPONENTS',
    'NormalRig',
    'TrackTriangulation',
    'pair_covariance',
    'design_matrix',
    'project_tracks',
    'rig_principal_points',
    'track_covariance',
    'track_residuals',
    'triangulate_tracks',
]

#: Order of the six covariance components in every ``(N, 6)`` covariance array.
COVARIANCE_COMPONENTS = ('xx', 'xy', 'xz', 'yy', 'yz', 'zz')
_COMPONENT_INDICES = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))

# Tracks are solved in blocks this big (per camera count) so that the
# block's input, output and temporaries stay in the CPU cache.
_BLOCK_VALUES = 65536


def _frozen(array):
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class NormalRig:
    """
    The constants of n-view triangulation for one normal rig.

    Build it with :meth:`from_geometry`, which validates the rig once. All
    arrays are float64, read-only, in the base frame (unit of the centres).

    Attributes
    ----------
    camera_names : tuple of str
        One name per camera, in the order of the tracks' camera axis.
    centers : ndarray, shape (n, 3)
        Projection centres ``K_k``.
    optical_axis, image_x_axis, image_y_axis : ndarray, shape (3,)
        Unit ``ζ``, ``i`` and ``j = ζ × i`` (orthonormal).
    focal_length : float
        ``d``, in image units (pixels for pixel coordinates).
    centroid : ndarray, shape (3,)
        Mean of the centres, ``K_c``; the solver works relative to it.
    image_from_base : ndarray, shape (2, 3)
        ``M = [iᵀ; jᵀ]``.
    layout : ndarray, shape (n, 2)
        ``m_k = M (K_k - K_c)``: the centres along the image axes, relative
        to the centroid (the correction's anchors up to a common shift).
    axial_offsets : ndarray, shape (n,)
        ``ζ · (K_k - K_c)``: how far each centre is off the common plane
        (within the tolerance it was built with).

    """

    camera_names: tuple
    centers: np.ndarray
    optical_axis: np.ndarray
    image_x_axis: np.ndarray
    image_y_axis: np.ndarray
    focal_length: float
    centroid: np.ndarray
    image_from_base: np.ndarray
    layout: np.ndarray
    axial_offsets: np.ndarray

    @classmethod
    def from_geometry(cls, centers: ArrayLike, optical_axis: ArrayLike,
                      image_x_axis: ArrayLike, focal_length: float, *,
                      camera_names: Optional[Sequence[str]] = None,
                      tolerance: float = DEFAULT_ORTHOGONALITY_TOLERANCE) -> 'NormalRig':
        """
        Validate a normal rig of two or more cameras and build its constants.

        Parameters
        ----------
        centers : array_like, shape (n, 3)
            Projection centres, base frame, n >= 2.
        optical_axis : array_like, shape (3,)
            Common optical axis ``ζ`` (any non-zero length).
        image_x_axis : array_like, shape (3,)
            Image x axis ``i`` (any non-zero length); ``j = ζ × i``.
        focal_length : float
            ``d`` in image units (> 0), shared by every camera.
        camera_names : sequence of str, optional
            Names used in messages; default ``'0'``, ``'1'``, ...
        tolerance : float, optional
            Largest accepted ``|ζ · (K_k - K_c)|`` as a fraction of the
            layout radius ``max_k |K_k - K_c|`` (for two cameras: the
            ``|cos|`` between base and axis, as for a pair), and largest
            ``|cos|`` between the image x axis and the optical axis.

        Returns
        -------
        NormalRig

        Raises
        ------
        ValueError
            On a bad shape, non-finite values, fewer than two cameras, two
            coincident centres (naming them), a centre off the common plane
            orthogonal to the axis beyond the tolerance (naming the camera
            and by how much), an image x axis not orthogonal to the axis, a
            non-positive focal length, or bad camera names.

        """
        tolerance = float(tolerance)
        if not 0.0 <= tolerance < 1.0:
            raise ValueError(f'tolerance must be in [0, 1), got {tolerance}')
        k = np.array(centers, dtype=np.float64)
        if k.ndim != 2 or k.shape[1] != 3 or k.shape[0] < 2:
            raise ValueError(f'centers must have shape (n, 3) with n >= 2, got {k.shape}')
        if not np.all(np.isfinite(k)):
            raise ValueError(f'centers must be finite, got {k.tolist()}')
        n = k.shape[0]
        names = tuple(str(i) for i in range(n)) if camera_names is None else tuple(camera_names)
        if len(names) != n or len(set(names)) != n or not all(
                isinstance(name, str) and name for name in names):
            raise ValueError(f'camera_names must be {n} distinct non-empty strings, got '
                             f'{list(names)}')
        zeta = unit_vector3(optical_axis, 'optical_axis')
        i_raw = unit_vector3(image_x_axis, 'image_x_axis')
        d = float(focal_length)
        if not (math.isfinite(d) and d > 0.0):
            raise ValueError(f'focal_length must be finite and > 0, got {focal_length!r}')
        cos_i = float(i_raw @ zeta)
        if abs(cos_i) > tolerance:
            raise ValueError(
                f'image_x_axis {i_raw.tolist()} is not orthogonal to the optical axis '
                f'{zeta.tolist()} (|cos| {abs(cos_i):.3g} > tolerance {tolerance:.3g})')
        i_axis = i_raw - cos_i * zeta
        i_axis /= np.linalg.norm(i_axis)
        j_axis = np.cross(zeta, i_axis)
        scale = max(float(np.abs(k).max()), 1.0)
        for a in range(n):
            for b in range(a + 1, n):
                if not np.linalg.norm(k[b] - k[a]) > 1e-12 * scale:
                    raise ValueError(f'cameras {names[a]!r} and {names[b]!r} have the same '
                                     f'centre {k[a].tolist()}')
        centroid = k.mean(axis=0)
        relative = k - centroid
        radius = float(np.max(np.linalg.norm(relative, axis=1)))
        axial = relative @ zeta
        worst = int(np.argmax(np.abs(axial)))
        if abs(axial[worst]) > tolerance * radius:
            raise ValueError(
                f'not a normal rig: the centre of camera {names[worst]!r} is '
                f'{axial[worst]:+.6g} off the plane orthogonal to the optical axis '
                f'{zeta.tolist()} through the centroid of the centres (more than tolerance '
                f'{tolerance:.3g} x layout radius {radius:.6g} = {tolerance * radius:.3g}, '
                f'unit of the centres)')
        m = np.stack([i_axis, j_axis])
        return cls(
            camera_names=names, centers=_frozen(k), optical_axis=_frozen(zeta),
            image_x_axis=_frozen(i_axis), image_y_axis=_frozen(j_axis), focal_length=d,
            centroid=_frozen(centroid), image_from_base=_frozen(m),
            layout=_frozen(relative @ m.T), axial_offsets=_frozen(axial))

    @property
    def camera_count(self) -> int:
        """Return n, the number of cameras."""
        return len(self.camera_names)

    def index(self, name: str) -> int:
        """
        Return the index of the camera called `name`.

        Raises
        ------
        ValueError
            If the rig has no such camera.

        """
        try:
            return self.camera_names.index(name)
        except ValueError:
            raise ValueError(f'no camera {name!r} in the rig {list(self.camera_names)}') \
                from None

    def pair(self, first: Union[str, int], second: Union[str, int]) -> NormalStereoRig:
        """
        Return the normal stereo rig of two of the cameras (for solution (18)).

        Parameters
        ----------
        first, second : str or int
            Camera names or indices (camera 1 and camera 2 of the pair).

        Returns
        -------
        NormalStereoRig

        """
        a, b = (self.index(c) if isinstance(c, str) else int(c) for c in (first, second))
        base = self.centers[b] - self.centers[a]
        # The rig was validated as a whole: accept the pair's own (small) tilt.
        cosine = abs(float(base @ self.optical_axis)) / float(np.linalg.norm(base))
        return NormalStereoRig.from_geometry(
            self.centers[a], self.centers[b], self.optical_axis, self.image_x_axis,
            self.focal_length, tolerance=max(DEFAULT_ORTHOGONALITY_TOLERANCE,
                                             2.0 * cosine))


@dataclass(frozen=True, eq=False)
class TrackTriangulation:
    """
    Result of :func:`triangulate_tracks` for N tracks.

    Attributes
    ----------
    points : ndarray, shape (N, 3)
        Points, base frame, unit of the centres; NaN rows where not valid.
    views : ndarray, shape (N,)
        Number of cameras that saw each track (both coordinates finite).
    residual : ndarray, shape (N,)
        RMS residual per degree of freedom, ``sqrt(Σ |r_k|² / (2v - 3))``,
        image units: an estimate of the pixel noise; NaN below two views.
    depth : ndarray, shape (N,)
        ``Z = d / a`` along the optical axis from the cameras' plane.
    valid : ndarray of bool, shape (N,)
        Two or more views, ``0 < a < inf`` (in front of the rig) and a
        finite residual.
    covariance : ndarray, shape (N, 6), or None
        First-order covariance of each point, components
        ``COVARIANCE_COMPONENTS``, unit of the centres squared; NaN where
        not valid. None unless asked for.

    """

    points: np.ndarray
    views: np.ndarray
    residual: np.ndarray
    depth: np.ndarray
    valid: np.ndarray
    covariance: Optional[np.ndarray] = None


def _tracks_array(rig, tracks, name='tracks'):
    array = np.asarray(tracks)
    if array.dtype != np.float32:
        array = np.asarray(array, dtype=np.float64)
    n = rig.camera_count
    if array.ndim != 3 or array.shape[1:] != (n, 2):
        raise ValueError(f'{name} must have shape (N, {n}, 2) for the {n} cameras of the '
                         f'rig, got {array.shape}')
    return array


def rig_principal_points(rig: NormalRig, principal_points: Optional[ArrayLike]) -> np.ndarray:
    """
    Return the principal points of a rig's cameras, validated.

    Parameters
    ----------
    rig : NormalRig
        The rig (for its camera count n).
    principal_points : array_like, shape (n, 2), or None
        Principal point of each camera, px; None for zeros.

    Returns
    -------
    numpy.ndarray, shape (n, 2)
        float64 (the input itself where it already is such an array).

    Raises
    ------
    ValueError
        If the points are not a finite (n, 2) array.

    """
    n = rig.camera_count
    if principal_points is None:
        return np.zeros((n, 2))
    array = np.asarray(principal_points, dtype=np.float64)
    if array.shape != (n, 2) or not np.all(np.isfinite(array)):
        raise ValueError(f'principal_points must be a finite ({n}, 2) array, got '
                         f'{np.asarray(principal_points)!r}')
    return array


def _pixel_noise(pixel_noise_px, purpose=''):
    """Return the pixel noise as a float; ValueError unless it is finite and >= 0."""
    sigma = float(pixel_noise_px) if pixel_noise_px is not None else math.nan
    if not (math.isfinite(sigma) and sigma >= 0.0):
        raise ValueError(f'pixel_noise_px must be finite and >= 0{purpose}, got '
                         f'{pixel_noise_px!r}')
    return sigma


def _output(out, shape, dtype, name):
    if out is None:
        return np.empty(shape, dtype=dtype)
    if out.shape != shape:
        raise ValueError(f'{name} must have shape {shape}, got {out.shape}')
    return out


def design_matrix(layout: np.ndarray, seen: ArrayLike) -> np.ndarray:
    """Return the (2v, 3) design matrix of the seen cameras, unknowns (a, c_x, c_y)."""
    rows = []
    for k in np.flatnonzero(seen):
        rows.append([-layout[k, 0], 1.0, 0.0])
        rows.append([-layout[k, 1], 0.0, 1.0])
    return np.array(rows, dtype=np.float64).reshape(-1, 3)


@functools.lru_cache(maxsize=16)
def _full_kernel(rig, principal_points):
    """
    Return the (2n + 2, 2n + 1) map of the all-cameras block kernel, read-only.

    It maps ``x = (q_1, ..., q_n, 1)`` (measured image coordinates) to the
    homogeneous point ``(T c + d ζ + K_c a, a)`` (the point, base frame, is
    ``h[:3] / h[3]``), the ``2n - 3`` coordinates of the residual
    in an orthonormal basis of the residual space scaled by
    ``1 / sqrt(2n - 3)`` (their squares sum to ``Σ |r_k|² / (2n - 3)``, the
    squared residual per degree of freedom), and the sum of all inputs
    (non-finite exactly when some input is, whatever the layout).
    """
    n = rig.camera_count
    pp = np.array(principal_points, dtype=np.float64).reshape(2 * n)
    design = design_matrix(rig.layout, np.ones(n, dtype=bool))
    solve = np.linalg.solve(design.T @ design, design.T)           # (3, 2n): (a, c) = L p
    to_point = np.zeros((4, 3))
    to_point[:3, 1:] = rig.image_from_base.T                        # T c
    to_point[:3, 0] = rig.centroid                                  # K_c a
    to_point[3, 0] = 1.0                                            # a
    basis = np.linalg.svd(design, full_matrices=True)[0][:, 3:]     # (2n, 2n - 3)
    kernel = np.zeros((2 * n + 2, 2 * n + 1))
    kernel[:4, :2 * n] = to_point @ solve
    kernel[:4, 2 * n] = -(to_point @ solve) @ pp
    kernel[:3, 2 * n] += rig.focal_length * rig.optical_axis       # d ζ
    per_dof = basis.T / math.sqrt(2 * n - 3)
    kernel[4:2 * n + 1, :2 * n] = per_dof
    kernel[4:2 * n + 1, 2 * n] = -per_dof @ pp
    kernel[2 * n + 1, :2 * n] = 1.0
    return _frozen(kernel)


_SCRATCH = threading.local()


def _scratch(n, block):
    """Return this thread's block buffers for n cameras (allocated once)."""
    cache = getattr(_SCRATCH, 'buffers', None)
    if cache is None:
        cache = _SCRATCH.buffers = {}
    buffers = cache.get((n, block))
    if buffers is None:
        x = np.empty((2 * n + 1, block))
        x[2 * n] = 1.0
        buffers = (x, np.empty((2 * n + 2, block)), np.empty(block), np.empty(block))
        cache[(n, block)] = buffers
    return buffers


def _block_size(n):
    return max(1024, _BLOCK_VALUES // (2 * n + 2) // 1024 * 1024)


def _masked_solve(rig, q):
    """
    Solve tracks with unseen cameras by masked sums (any pattern of views).

    ``q`` (k, n, 2) float64 is relative to the principal points, NaN (or
    inf) where unseen. Returns a dict of per-track arrays: ``a``, ``views``,
    ``points`` (base frame), ``rss`` (sum of squared residuals),
    ``residuals`` (k, n, 2; 0 where unseen), ``spread`` (``S``) and
    ``centre`` (mean centre of the seen cameras, base frame).
    """
    seen = np.isfinite(q).all(axis=2)
    w = seen.astype(np.float64)
    p0 = np.where(seen[..., None], q, 0.0)
    views = w.sum(axis=1)
    safe = np.maximum(views, 1.0)[:, None]
    layout = rig.layout
    sum_m = w @ layout
    m_bar = sum_m / safe
    p_bar = p0.sum(axis=1) / safe
    spread = w @ np.einsum('kc,kc->k', layout, layout) - np.einsum('kc,kc->k', sum_m, m_bar)
    cross = np.einsum('tkc,kc->t', p0, layout) - np.einsum('kc,kc->k', sum_m, p_bar)
    with np.errstate(divide='ignore', invalid='ignore'):
        a = -cross / spread
        c = p_bar + a[:, None] * m_bar
        residuals = (p0 - c[:, None, :] + a[:, None, None] * layout) * w[..., None]
        rss = np.einsum('tkc,tkc->t', residuals, residuals)
        z_bar = (w @ rig.axial_offsets) / safe[:, 0]
        centre = rig.centroid + m_bar @ rig.image_from_base + z_bar[:, None] * rig.optical_axis
        points = centre + (p_bar @ rig.image_from_base
                           + rig.focal_length * rig.optical_axis) / a[:, None]
    return {'a': a, 'views': views, 'points': points, 'rss': rss, 'residuals': residuals,
            'spread': spread, 'centre': centre}


def _solve_rows(rig, tracks, pp, rows, outputs, sigma):
    """Solve the tracks ``rows`` by masked sums into the outputs (errors ignored)."""
    points, views, residual, depth, valid, covariance = outputs
    solved = _masked_solve(rig, np.asarray(tracks[rows], dtype=np.float64) - pp)
    a, seen = solved['a'], solved['views']
    points[rows] = solved['points']
    depth[rows] = rig.focal_length / a
    residual[rows] = np.where(seen >= 2, np.sqrt(solved['rss'] / (2.0 * seen - 3.0)), np.nan)
    views[rows] = seen
    valid[rows] = (seen >= 2) & (a > 0.0) & (a < np.inf) & np.isfinite(solved['rss'])
    if covariance is not None:
        block = np.empty((rows.size, 6))
        _covariance_into(block, solved['points'] - solved['centre'], 1.0 / a,
                         solved['spread'], seen, rig.optical_axis, sigma * sigma)
        covariance[rows] = block


def _covariance_into(out, relative, inverse_a, spread, views, axis, variance):
    """Write ``(σ²/a²) [v vᵀ / S + (I - ζζᵀ) / views]`` into ``out`` (k, 6)."""
    scale = variance * inverse_a * inverse_a
    for column, (i, j) in enumerate(_COMPONENT_INDICES):
        plane = ((1.0 if i == j else 0.0) - axis[i] * axis[j]) / views
        out[:, column] = scale * (relative[:, i] * relative[:, j] / spread + plane)


def triangulate_tracks(rig: NormalRig, tracks: ArrayLike, *,
                       principal_points: Optional[ArrayLike] = None,
                       pixel_noise_px: Optional[float] = None, dtype: DTypeLike = np.float64,
                       out: Optional[np.ndarray] = None, views_out: Optional[np.ndarray] = None,
                       residual_out: Optional[np.ndarray] = None,
                       depth_out: Optional[np.ndarray] = None,
                       covariance_out: Optional[np.ndarray] = None) -> TrackTriangulation:
    """
    Triangulate feature tracks over the cameras of a normal rig.

    Closed form, maximum likelihood under equal isotropic pixel noise. Each
    track uses the cameras whose two coordinates are finite (NaN: unseen).
    Tracks seen by every camera go through one fused linear map per block
    of cache-resident size; the others through masked sums. float64 inside
    whatever the input and output dtypes.

    Parameters
    ----------
    rig : NormalRig
        The rig constants.
    tracks : array_like, shape (N, n, 2)
        Image coordinates of track t in camera k at ``[t, k]`` along
        ``(i, j)``, relative to ``principal_points``; float32 or float64,
        NaN where the camera did not see the track (may be a strided view).
    principal_points : array_like, shape (n, 2), optional
        Subtracted from the coordinates of each camera (default 0).
    pixel_noise_px : float, optional
        Standard deviation of the pixel noise per coordinate; needed for
        ``covariance_out``.
    dtype : numpy dtype, optional
        dtype of ``points`` when ``out`` is not given.
    out : ndarray, shape (N, 3), optional
        Where to write the points (any float dtype, may be strided).
    views_out, residual_out, depth_out : ndarray, shape (N,), optional
        Where to write the view counts, RMS residuals and depths.
    covariance_out : ndarray, shape (N, 6), optional
        Where to write each point's covariance (``COVARIANCE_COMPONENTS``);
        computed only when given (or when ``pixel_noise_px`` is given).

    Returns
    -------
    TrackTriangulation

    Raises
    ------
    ValueError
        On a wrong shape, bad principal points, or a covariance asked for
        without a finite, non-negative ``pixel_noise_px``.

    """
    tracks_px = _tracks_array(rig, tracks)
    pp = rig_principal_points(rig, principal_points)
    count, n = tracks_px.shape[0], rig.camera_count
    points = _output(out, (count, 3), dtype, 'out')
    views = _output(views_out, (count,), np.int32, 'views_out')
    residual = _output(residual_out, (count,), np.float64, 'residual_out')
    depth = _output(depth_out, (count,), np.float64, 'depth_out')
    want_covariance = covariance_out is not None or pixel_noise_px is not None
    covariance: Optional[np.ndarray] = None
    sigma = math.nan
    if want_covariance:
        sigma = _pixel_noise(pixel_noise_px, ' for a covariance')
        covariance = _output(covariance_out, (count, 6), np.float64, 'covariance_out')
    valid = np.empty(count, dtype=bool)
    kernel = _full_kernel(rig, tuple(map(tuple, pp.tolist())))
    block = _block_size(n)
    x, h, inverse, square = _scratch(n, block)
    spread_all = float(np.einsum('kc,kc->', rig.layout, rig.layout))
    flat = tracks_px.reshape(count, 2 * n) if count else tracks_px.reshape(0, 2 * n)
    d = rig.focal_length
    # a = 0 (parallel rays), inf - inf, NaN: invalid rows, no warnings.
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        for start in range(0, count, block):
            stop = min(start + block, count)
            k = stop - start
            xk, hk = x[:, :k], h[:, :k]
            inv, ss = inverse[:k], square[:k]
            np.copyto(xk[:2 * n], flat[start:stop].T)
            np.matmul(kernel, xk, out=hk)
            a = hk[3]
            np.divide(1.0, a, out=inv)
            for column in range(3):
                np.multiply(hk[column], inv, out=points[start:stop, column])
            np.einsum('ij,ij->j', hk[4:2 * n + 1], hk[4:2 * n + 1], out=ss)
            np.sqrt(ss, out=residual[start:stop])
            np.multiply(inv, d, out=depth[start:stop])
            views[start:stop] = n
            ok = valid[start:stop]
            np.greater(a, 0.0, out=ok)
            ok &= a < np.inf
            ok &= ss < np.inf
            if covariance is not None:
                relative = np.empty((k, 3))
                for column in range(3):
                    relative[:, column] = hk[column] * inv - rig.centroid[column]
                _covariance_into(covariance[start:stop], relative, inv, spread_all, float(n),
                                 rig.optical_axis, sigma * sigma)
            if not np.isfinite(hk[2 * n + 1]).all():
                # Some camera did not see some track: masked sums for those rows.
                rows = start + np.flatnonzero(~np.isfinite(hk[2 * n + 1]))
                _solve_rows(rig, tracks_px, pp, rows,
                            (points, views, residual, depth, valid, covariance), sigma)
    if not valid.all():
        bad = ~valid
        points[bad] = np.nan
        if covariance is not None:
            covariance[bad] = np.nan
    return TrackTriangulation(points=points, views=views, residual=residual, depth=depth,
                              valid=valid, covariance=covariance)


def pair_covariance(rig: NormalStereoRig, points: ArrayLike, disparity: ArrayLike,
                    pixel_noise_px: float, *, out: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Return the first-order covariance of points triangulated by signed (18).

    The two-view case of the n-view covariance: ``a = δ_s / B``,
    ``S = B² / 2``, two views, ``K̄`` the base midpoint.

    Parameters
    ----------
    rig : NormalStereoRig
        The pair.
    points : array_like, shape (N, 3)
        Points from :func:`stereo_normal_ros.core.geometry.triangulate`
        (NaN rows stay NaN).
    disparity : array_like, shape (N,)
        Their signed disparities ``δ_s``, image units.
    pixel_noise_px : float
        Standard deviation of the pixel noise per coordinate.
    out : ndarray, shape (N, 6), optional
        Where to write (any float dtype, may be strided).

    Returns
    -------
    ndarray, shape (N, 6)
        Components ``COVARIANCE_COMPONENTS``, unit of the centres squared.

    Raises
    ------
    ValueError
        On a wrong shape or a negative or non-finite noise.

    """
    sigma = _pixel_noise(pixel_noise_px)
    points = np.asarray(points, dtype=np.float64)
    disparity = np.asarray(disparity, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or disparity.shape != points.shape[:1]:
        raise ValueError(f'points must have shape (N, 3) and disparity (N,), got '
                         f'{points.shape} and {disparity.shape}')
    result = _output(out, (points.shape[0], 6), np.float64, 'out')
    base = rig.baseline
    with np.errstate(divide='ignore', invalid='ignore'):
        _covariance_into(result, points - rig.midpoint, base / disparity, 0.5 * base * base,
                         2.0, rig.optical_axis, sigma * sigma)
    return result


def track_covariance(rig: NormalRig, points: ArrayLike, seen: ArrayLike, pixel_noise_px: float,
                     *, out: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Return the first-order covariance of track points from where they are.

    The covariance of :func:`triangulate_tracks` for points computed
    elsewhere (e.g. by :mod:`stereo_normal_ros.core.kernels.tracks`): it
    depends only on the point and on which cameras saw it, since
    ``1 / a = ζ · (P - K̄) / d``.

    Parameters
    ----------
    rig : NormalRig
        The rig.
    points : array_like, shape (N, 3)
        Triangulated points, base frame (NaN rows stay NaN).
    seen : array_like of bool, shape (N, n)
        Which cameras saw each track (two or more for a finite result).
    pixel_noise_px : float
        Standard deviation of the pixel noise per coordinate.
    out : ndarray, shape (N, 6), optional
        Where to write (any float dtype, may be strided).

    Returns
    -------
    ndarray, shape (N, 6)
        Components ``COVARIANCE_COMPONENTS``, unit of the centres squared.

    Raises
    ------
    ValueError
        On a wrong shape or a negative or non-finite noise.

    """
    sigma = _pixel_noise(pixel_noise_px)
    points = np.asarray(points, dtype=np.float64)
    seen = np.asarray(seen, dtype=bool)
    n = rig.camera_count
    if points.ndim != 2 or points.shape[1] != 3 or seen.shape != (points.shape[0], n):
        raise ValueError(f'points must have shape (N, 3) and seen (N, {n}), got '
                         f'{points.shape} and {seen.shape}')
    result = _output(out, (points.shape[0], 6), np.float64, 'out')
    w = seen.astype(np.float64)
    with np.errstate(divide='ignore', invalid='ignore'):
        views = w.sum(axis=1)
        sum_m = w @ rig.layout
        m_bar = sum_m / views[:, None]
        spread = w @ np.einsum('kc,kc->k', rig.layout, rig.layout) \
            - np.einsum('kc,kc->k', sum_m, m_bar)
        z_bar = (w @ rig.axial_offsets) / views
        centre = rig.centroid + m_bar @ rig.image_from_base + z_bar[:, None] * rig.optical_axis
        relative = points - centre
        inverse_a = (relative @ rig.optical_axis) / rig.focal_length
        _covariance_into(result, relative, inverse_a, spread, views, rig.optical_axis,
                         sigma * sigma)
    return result


def project_tracks(rig: NormalRig, points: ArrayLike, *,
                   principal_points: Optional[ArrayLike] = None) -> np.ndarray:
    """
    Project base-frame points into every camera of the rig (the forward model).

    Parameters
    ----------
    rig : NormalRig
        The rig.
    points : array_like, shape (N, 3)
        Points in front of the rig.
    principal_points : array_like, shape (n, 2), optional
        Added to the image coordinates (default 0).

    Returns
    -------
    ndarray, shape (N, n, 2)
        ``d M (P - K_k) / (ζ · (P - K_k))`` plus the principal points.

    Raises
    ------
    ValueError
        On a wrong shape or a point not in front of every camera.

    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f'points must have shape (N, 3), got {points.shape}')
    relative = points[:, None, :] - rig.centers[None]                  # (N, n, 3)
    depth = relative @ rig.optical_axis
    if not np.all(depth > 0.0):
        t, k = np.argwhere(~(depth > 0.0))[0]
        raise ValueError(f'point {t} {points[t].tolist()} is not in front of camera '
                         f'{rig.camera_names[k]!r}')
    image = rig.focal_length * (relative @ rig.image_from_base.T) / depth[..., None]
    return image + rig_principal_points(rig, principal_points)


def track_residuals(rig: NormalRig, tracks: ArrayLike, *,
                    principal_points: Optional[ArrayLike] = None
                    ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return each track's residual vectors, camera by camera.

    Parameters
    ----------
    rig : NormalRig
        The rig.
    tracks : array_like, shape (N, n, 2)
        As for :func:`triangulate_tracks`.
    principal_points : array_like, shape (n, 2), optional
        Subtracted from the coordinates (default 0).

    Returns
    -------
    residuals : ndarray, shape (N, n, 2)
        ``r_k = p_k - c + a m_k`` of the least-squares fit; 0 where unseen.
    seen : ndarray of bool, shape (N, n)
        Which cameras saw each track.
    valid : ndarray of bool, shape (N,)
        As ``TrackTriangulation.valid``.

    """
    tracks_px = _tracks_array(rig, tracks)
    q = np.asarray(tracks_px, dtype=np.float64) - rig_principal_points(rig, principal_points)
    solved = _masked_solve(rig, q)
    a = solved['a']
    valid = (solved['views'] >= 2) & (a > 0.0) & (a < np.inf) & np.isfinite(solved['rss'])
    return solved['residuals'], np.isfinite(q).all(axis=2), valid
