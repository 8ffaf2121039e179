# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Normal-stereo triangulation by Samoilenko's solution (18).

A *normal* stereo rig has two identical cameras whose optical axes are
parallel to one unit vector ``optical_axis`` (the paper's ζ0) and whose base
``b = K2 - K1`` is orthogonal to that axis. For such a rig the scene point
seen at image coordinates ``p1`` (camera 1) and ``p2`` (camera 2), each
relative to that camera's principal point, is::

    r_P = r_Kcp + (B / δ) (r0 + T p_cp)                                   (18)

with ``r_Kcp = (K1 + K2) / 2``, ``B = |b|``, ``r0 = d ζ0``, ``T`` the first two
columns of ``[M; ζ0ᵀ]⁻¹`` (``M = [iᵀ; jᵀ]``), ``p_cp = (p1 + p2) / 2`` and
``δ = |p1 - p2|``. It gives the point directly in the base frame, for any
position and orientation of the rig, with both cameras used symmetrically.

Beyond the paper, :func:`triangulate` offers the signed, epipolar-projected
disparity ``δ_s = (p1 - p2) · e`` with ``e = M b / B``: together with
``p_cp`` it is the maximum-likelihood triangulation of the pair under equal
isotropic pixel noise, and the component across the base,
``ε = (p1 - p2) · e⊥``, is the pair's epipolar error.

Conventions: the base frame is whatever frame the centres and axes are given
in (e.g. ``base_link``); ``(i, j, ζ0)`` are the x (right), y (down) and z
(forward) axes of the camera optical frame expressed in the base frame, with
``j = ζ0 × i``. Image coordinates and the focal distance ``d`` share one
unit (pixels, when ``d`` is the focal length in pixels). Positions come out
in the unit of the camera centres.

This module imports numpy and OpenCV (for its fused per-point kernels), never
rclpy or a message package.
"""

from dataclasses import dataclass
import functools
import threading
from typing import Optional, Tuple

import cv2
import numpy as np
from numpy.typing import ArrayLike, DTypeLike

__all__ = [
    'NormalStereoRig',
    'StereoTriangulation',
    'adjacent_columns',
    'pair_principal_points',
    'project',
    'solution18',
    'triangulate',
    'triangulate_photogrammetric',
    'unit_vector3',
]

# Points are processed in blocks of this many, so that every temporary of
# the formula stays in the CPU cache and only the output goes to memory.
_BLOCK_POINTS = 8192

# Default tolerance on the normal condition and on the axes' orthogonality,
# as the cosine of the angle between the two vectors (1e-6 ~ 0.2 arcsec).
DEFAULT_ORTHOGONALITY_TOLERANCE = 1e-6

_ZERO2 = np.zeros(2)


def _vector3(value, name):
    """Return ``value`` as a finite float64 3-vector or raise ``ValueError``."""
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (3,):
        raise ValueError(f'{name} must be a 3-vector, got shape {array.shape}')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{name} must be finite, got {array.tolist()}')
    return array


def unit_vector3(value: ArrayLike, name: str) -> np.ndarray:
    """
    Return ``value`` normalised to unit length.

    Parameters
    ----------
    value : array_like, shape (3,)
        A finite, non-zero 3-vector.
    name : str
        What the vector is, for the error message.

    Returns
    -------
    numpy.ndarray, shape (3,)
        The unit vector, float64.

    Raises
    ------
    ValueError
        If ``value`` is not a finite 3-vector, or is zero.

    """
    array = _vector3(value, name)
    with np.errstate(over='ignore', under='ignore'):
        norm = float(np.linalg.norm(array))
    if not np.isfinite(norm):
        raise ValueError(f'{name} {array.tolist()} is too large: its norm overflows')
    if not norm > 0.0:
        if np.any(array != 0.0):
            raise ValueError(f'{name} {array.tolist()} is too small: its norm underflows to 0')
        raise ValueError(f'{name} must be a non-zero vector, got {array.tolist()}')
    unit = array / norm
    if not abs(float(np.linalg.norm(unit)) - 1.0) < 1e-6:
        raise ValueError(f'{name} {array.tolist()} cannot be normalised in float64 '
                         f'(its norm {norm!r} is subnormal)')
    return unit


def _image_points(value, name):
    """Return ``value`` as an (N, 2) float array (float32 kept, else float64)."""
    array = np.asarray(value)
    if array.dtype != np.float32:
        array = np.asarray(array, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 2:
        raise ValueError(f'{name} must have shape (N, 2), got {array.shape}')
    return array


def _angle_deg_from_cosine(cosine):
    """Return the angle in degrees between two unit vectors from its cosine."""
    return float(np.degrees(np.arccos(np.clip(abs(cosine), 0.0, 1.0))))


@dataclass(frozen=True, eq=False)
class NormalStereoRig:
    """
    The constants of solution (18) for one normal stereo pair.

    Build it with :meth:`from_geometry`, which validates the rig once; the
    triangulation functions then trust it. All vectors are float64 and in
    the base frame; do not modify the arrays.

    Attributes
    ----------
    center_1, center_2 : ndarray, shape (3,)
        Projection centres ``K1``, ``K2`` of camera 1 and camera 2.
    optical_axis : ndarray, shape (3,)
        Unit optical-axis direction ``ζ0`` shared by both cameras.
    image_x_axis, image_y_axis : ndarray, shape (3,)
        Unit in-plane image axes ``i`` (right) and ``j = ζ0 × i`` (down).
    focal_length : float
        Distance ``d`` from a projection centre to its image plane, in image
        units (pixels for pixel coordinates).
    midpoint : ndarray, shape (3,)
        ``r_Kcp = (K1 + K2) / 2``, the midpoint of the base.
    baseline : float
        ``B = |K2 - K1|``, in the unit of the centres.
    axis_vector : ndarray, shape (3,)
        ``r0 = d ζ0``.
    image_from_base : ndarray, shape (2, 3)
        ``M = [iᵀ; jᵀ]``: base-frame vector in the image plane → image axes.
    base_from_image : ndarray, shape (3, 2)
        ``T``: the first two columns of ``[M; ζ0ᵀ]⁻¹`` (equal to ``Mᵀ``).
    epipolar_direction : ndarray, shape (2,)
        ``e = M b / B``: unit direction of ``p1 - p2`` in the image.

    """

    center_1: np.ndarray
    center_2: np.ndarray
    optical_axis: np.ndarray
    image_x_axis: np.ndarray
    image_y_axis: np.ndarray
    focal_length: float
    midpoint: np.ndarray
    baseline: float
    axis_vector: np.ndarray
    image_from_base: np.ndarray
    base_from_image: np.ndarray
    epipolar_direction: np.ndarray

    @classmethod
    def from_geometry(cls, center_1: ArrayLike, center_2: ArrayLike, optical_axis: ArrayLike,
                      image_x_axis: ArrayLike, focal_length: float, *,
                      tolerance: float = DEFAULT_ORTHOGONALITY_TOLERANCE
                      ) -> 'NormalStereoRig':
        """
        Validate a normal stereo rig and build its constants.

        Parameters
        ----------
        center_1, center_2 : array_like, shape (3,)
            Projection centres of camera 1 and camera 2, base frame.
        optical_axis : array_like, shape (3,)
            Common optical-axis direction ``ζ0`` (any non-zero length).
        image_x_axis : array_like, shape (3,)
            Image x axis ``i`` (any non-zero length); ``j = ζ0 × i``.
        focal_length : float
            Focal distance ``d`` in image units (> 0).
        tolerance : float, optional
            Largest accepted ``|cos|`` of the angle between the base and the
            optical axis, and between the image x axis and the optical axis.

        Returns
        -------
        NormalStereoRig

        Raises
        ------
        ValueError
            On a wrong shape, a non-finite value, a zero axis, coincident
            centres, a base or image x axis not orthogonal to the optical axis
            beyond ``tolerance`` (the message gives the angle), or a
            non-positive focal length.

        """
        tolerance = float(tolerance)
        if not 0.0 <= tolerance < 1.0:
            raise ValueError(f'tolerance must be in [0, 1), got {tolerance}')
        k1 = _vector3(center_1, 'center_1')
        k2 = _vector3(center_2, 'center_2')
        zeta0 = unit_vector3(optical_axis, 'optical_axis')
        i_raw = unit_vector3(image_x_axis, 'image_x_axis')
        d = float(focal_length)
        if not (np.isfinite(d) and d > 0.0):
            raise ValueError(f'focal_length must be finite and > 0, got {focal_length!r}')

        with np.errstate(over='ignore', invalid='ignore'):
            base = k2 - k1
            length = float(np.linalg.norm(base))
            scale = max(float(np.linalg.norm(k1)), float(np.linalg.norm(k2)), 1.0)
        if not (np.all(np.isfinite(base)) and np.isfinite(length) and np.isfinite(scale)):
            raise ValueError(
                f'the camera centres {k1.tolist()} and {k2.tolist()} are too large: their '
                'base K2 - K1 or its length overflows')
        if not length > 1e-12 * scale:
            raise ValueError(
                f'the camera centres coincide ({k1.tolist()}): a stereo pair needs a '
                'non-zero base')
        cos_base = float(base @ zeta0) / length
        if abs(cos_base) > tolerance:
            raise ValueError(
                'not a normal stereo rig: the base K2 - K1 = '
                f'{base.tolist()} is {90.0 - _angle_deg_from_cosine(cos_base):.6g} deg '
                f'from orthogonal to the optical axis {zeta0.tolist()} (its component '
                f'along the axis is {float(base @ zeta0):.6g}; |cos| {abs(cos_base):.3g} > '
                f'tolerance {tolerance:.3g})')
        cos_i = float(i_raw @ zeta0)
        if abs(cos_i) > tolerance:
            raise ValueError(
                f'image_x_axis {i_raw.tolist()} is '
                f'{90.0 - _angle_deg_from_cosine(cos_i):.6g} deg from orthogonal to the '
                f'optical axis {zeta0.tolist()} (|cos| {abs(cos_i):.3g} > tolerance '
                f'{tolerance:.3g})')
        # Within tolerance: make the image axes exactly orthonormal to ζ0.
        i_axis = i_raw - cos_i * zeta0
        i_axis /= np.linalg.norm(i_axis)
        j_axis = np.cross(zeta0, i_axis)

        # Huge centres overflow here; checked below, array by array.
        with np.errstate(over='ignore', invalid='ignore'):
            m = np.stack([i_axis, j_axis])                         # M, (2, 3)
            t = np.linalg.inv(np.vstack([m, zeta0]))[:, :2]         # T, (3, 2)
            e = m @ base
            e /= np.linalg.norm(e)
            arrays = {
                'center_1': k1, 'center_2': k2, 'optical_axis': zeta0, 'image_x_axis': i_axis,
                'image_y_axis': j_axis, 'midpoint': 0.5 * (k1 + k2), 'axis_vector': d * zeta0,
                'image_from_base': m, 'base_from_image': t, 'epipolar_direction': e}
        for name, array in arrays.items():
            if not np.all(np.isfinite(array)):
                raise ValueError(f'the rig constant {name} overflows ({array.tolist()}): '
                                 'the centres or the focal length are too large')
            array.setflags(write=False)
        return cls(focal_length=d, baseline=length, **arrays)

    @property
    def epipolar_normal(self) -> np.ndarray:
        """Return the unit image direction across the base, ``e⊥`` (shape (2,))."""
        e = self.epipolar_direction
        return np.array([-e[1], e[0]])


@dataclass(frozen=True, eq=False)
class StereoTriangulation:
    """
    Result of :func:`triangulate` for N pairs.

    Attributes
    ----------
    points : ndarray, shape (N, 3)
        Triangulated points, base frame, unit of the camera centres. Rows of
        invalid pairs hold NaN: they have no finite point; use ``valid``.
    disparity : ndarray, shape (N,)
        The disparity used: signed ``δ_s`` or the paper's ``|p1 - p2|``.
    epipolar_error : ndarray, shape (N,)
        ``ε = (p1 - p2) · e⊥``, the mismatch across the base (image units).
    valid : ndarray of bool, shape (N,)
        True where the input is finite and the disparity is positive.

    """

    points: np.ndarray
    disparity: np.ndarray
    epipolar_error: np.ndarray
    valid: np.ndarray


def _check_pair(uv_1, uv_2):
    """Validate two (N, 2) image-point arrays of equal length."""
    uv_1 = _image_points(uv_1, 'uv_1')
    uv_2 = _image_points(uv_2, 'uv_2')
    if uv_1.shape != uv_2.shape:
        raise ValueError(
            f'uv_1 and uv_2 must have the same shape, got {uv_1.shape} and {uv_2.shape}')
    return uv_1, uv_2


def pair_principal_points(principal_point_1: ArrayLike,
                          principal_point_2: ArrayLike) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the principal points of a pair's two cameras, validated.

    Parameters
    ----------
    principal_point_1, principal_point_2 : array_like, shape (2,)
        Principal points of camera 1 and camera 2, px.

    Returns
    -------
    tuple of 2 numpy.ndarray, shape (2,)
        The two points, float64.

    Raises
    ------
    ValueError
        If a point is not a finite 2-vector.

    """
    out = []
    for value, name in ((principal_point_1, 'principal_point_1'),
                        (principal_point_2, 'principal_point_2')):
        array = np.asarray(value, dtype=np.float64)
        if array.shape != (2,) or not np.all(np.isfinite(array)):
            raise ValueError(f'{name} must be a finite 2-vector, got {np.asarray(value)!r}')
        out.append(array)
    return out[0], out[1]


def _output(out, n, dtype, name, columns):
    """Return ``out`` checked, or a new (n, columns) or (n,) array."""
    shape = (n, columns) if columns else (n,)
    if out is None:
        return np.empty(shape, dtype=dtype)
    if out.shape != shape:
        raise ValueError(f'{name} must have shape {shape}, got {out.shape}')
    return out


@functools.lru_cache(maxsize=16)
def _cached_kernel_matrices(rig, principal_point_1, principal_point_2):
    """Return :func:`_kernel_matrices` read-only, cached per rig and principal points."""
    stages = _kernel_matrices(rig, np.array(principal_point_1), np.array(principal_point_2))
    for stage in stages:
        stage.setflags(write=False)
    return stages


def _kernel_matrices(rig, principal_point_1, principal_point_2):
    """
    Return the two per-point affine maps the block kernel applies.

    ``stage_1`` (4, 5) maps the measured ``x = (q1, q2)`` (image coordinates
    with principal points ``c1``, ``c2``, so ``p = q - c``) to
    ``g = (s, δ_s, ε)`` with ``s = p1 + p2``, ``δ_s = (p1 - p2) · e`` and
    ``ε = (p1 - p2) · e⊥``. ``stage_2`` (4, 5) maps ``(s, δ, ε, 1)`` to the
    homogeneous point ``(B r0 + (B/2) T s + r_Kcp δ, δ)``, i.e. (18)
    multiplied through by δ: ``r_P = r_Kcp + (B / δ) (r0 + T p_cp)``.
    """
    e = rig.epipolar_direction
    e_perp = rig.epipolar_normal
    stage_1 = np.zeros((4, 5))
    stage_1[:, :4] = [
        [1.0, 0.0, 1.0, 0.0],
        [0.0, 1.0, 0.0, 1.0],
        [e[0], e[1], -e[0], -e[1]],
        [e_perp[0], e_perp[1], -e_perp[0], -e_perp[1]],
    ]
    # The principal points, as a constant term: x - (c1, c2).
    stage_1[:, 4] = -(stage_1[:, :4] @ np.concatenate([principal_point_1, principal_point_2]))
    stage_2 = np.zeros((4, 5))
    stage_2[:3, 0:2] = 0.5 * rig.baseline * rig.base_from_image   # (B/2) T s
    stage_2[:3, 2] = rig.midpoint                                 # r_Kcp δ
    stage_2[:3, 4] = rig.baseline * rig.axis_vector               # B r0
    stage_2[3, 2] = 1.0                                           # δ
    return stage_1, stage_2


def _run_blocks(rig, uv_1, uv_2, points, disparity, epipolar_error, signed, principal_points):
    """
    Evaluate (18) block by block into the given outputs.

    The per-point work is two small linear maps and one perspective
    division, each one fused pass of OpenCV's float64 kernels over a block
    that stays in cache. ``disparity`` and ``epipolar_error`` may be None
    (not wanted); every row of the given outputs is written.
    """
    # A node calls this per message with the same rig: build the maps once.
    stage_1, stage_2 = _cached_kernel_matrices(
        rig, *(tuple(float(v) for v in centre) for centre in principal_points))
    pairs = adjacent_columns(uv_1, uv_2)
    n = uv_1.shape[0]
    block = _BLOCK_POINTS
    x, g, h, r, square = _scratch_buffers()
    direct = points.dtype == np.float64 and points.flags.c_contiguous
    for start in range(0, n, block):
        stop = min(start + block, n)
        k = stop - start
        xk, gk, hk = x[:k], g[:k], h[:k]
        if pairs is not None:
            np.copyto(xk[:, 0, :], pairs[start:stop])
        else:
            for column in range(2):
                np.copyto(xk[:, 0, column], uv_1[start:stop, column])
                np.copyto(xk[:, 0, 2 + column], uv_2[start:stop, column])
        cv2.transform(xk, stage_1, gk)                 # (p1 + p2, δ_s, ε)
        if not signed:
            # The paper's δ = |p1 - p2| = sqrt(δ_s² + ε²): (e, e⊥) is orthonormal.
            sq = square[:k]
            np.multiply(gk[:, 0, 2], gk[:, 0, 2], out=sq)
            sq += gk[:, 0, 3] * gk[:, 0, 3]
            np.sqrt(sq, out=gk[:, 0, 2])
        if disparity is not None:
            disparity[start:stop] = gk[:, 0, 2]
        if epipolar_error is not None:
            epipolar_error[start:stop] = gk[:, 0, 3]
        # (18), homogeneous: (B r0 + (B/2) T s + r_Kcp δ, δ), then divide by δ.
        # stage_2 ignores ε (its column is zero).
        cv2.transform(gk, stage_2, hk)
        if direct:
            cv2.convertPointsFromHomogeneous(hk, points[start:stop].reshape(k, 1, 3))
        else:
            rk = r[:k]
            cv2.convertPointsFromHomogeneous(hk, rk)
            # Column by column: numpy's 2-D strided cast of rows of 3 is 3x slower.
            for column in range(3):
                points[start:stop, column] = rk[:, 0, column]


_SCRATCH = threading.local()


def _scratch_buffers():
    """
    Return this thread's block buffers, allocated once (about 1 MiB).

    Allocating them per call would map and page-fault fresh memory on every
    call (they are above malloc's mmap threshold), which costs more than the
    arithmetic for messages of some thousand pairs.
    """
    buffers = getattr(_SCRATCH, 'buffers', None)
    if buffers is None or buffers[0].shape[0] != _BLOCK_POINTS:
        buffers = (np.empty((_BLOCK_POINTS, 1, 4)), np.empty((_BLOCK_POINTS, 1, 4)),
                   np.empty((_BLOCK_POINTS, 1, 4)), np.empty((_BLOCK_POINTS, 1, 3)),
                   np.empty(_BLOCK_POINTS))
        _SCRATCH.buffers = buffers
    return buffers


def adjacent_columns(uv_1: np.ndarray, uv_2: np.ndarray) -> Optional[np.ndarray]:
    """
    Return an (N, 4) view ``[uv_1, uv_2]`` if both are columns of one array.

    Matched pairs usually arrive as four adjacent fields of one buffer (a
    PointCloud2, an (N, 4) array); reading them as one block halves the
    cost of the conversion to float64.

    Parameters
    ----------
    uv_1, uv_2 : numpy.ndarray, shape (N, 2)
        Pixels of camera 1 and camera 2.

    Returns
    -------
    numpy.ndarray, shape (N, 4), or None
        A read-only view of the four columns, or None when ``uv_1`` and
        ``uv_2`` are not adjacent columns of one buffer.

    """
    if uv_1.dtype != uv_2.dtype or uv_1.strides != uv_2.strides or uv_1.shape[0] < 2:
        return None
    item = uv_1.dtype.itemsize
    if uv_1.strides[1] != item:
        return None
    start_1 = uv_1.__array_interface__['data'][0]
    start_2 = uv_2.__array_interface__['data'][0]
    if start_2 - start_1 != 2 * item:
        return None
    base = uv_1
    while isinstance(base.base, np.ndarray):
        base = base.base
    if not np.shares_memory(base, uv_2):
        return None
    return np.lib.stride_tricks.as_strided(
        uv_1, shape=(uv_1.shape[0], 4), strides=(uv_1.strides[0], item), writeable=False)


def solution18(rig: NormalStereoRig, uv_1: ArrayLike, uv_2: ArrayLike, *,
               principal_point_1: ArrayLike = _ZERO2, principal_point_2: ArrayLike = _ZERO2,
               dtype: DTypeLike = np.float64, out: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Triangulate pairs by the paper's solution (18) with ``δ = |p1 - p2|``.

    The literal formula, vectorised: no validity test. A pair with
    ``p1 == p2`` has ``δ = 0`` and gives a non-finite row. Use
    :func:`triangulate` for validated results.

    Parameters
    ----------
    rig : NormalStereoRig
        The rig constants.
    uv_1, uv_2 : array_like, shape (N, 2)
        Image coordinates in camera 1 and camera 2 along ``(i, j)``, relative
        to ``principal_point_1`` / ``principal_point_2``; float32 or float64.
    principal_point_1, principal_point_2 : array_like, shape (2,), optional
        Principal points subtracted from ``uv_1`` / ``uv_2`` (default 0: the
        coordinates are already relative to them). Exact: folded into the
        float64 arithmetic.
    dtype : numpy dtype, optional
        Output dtype (float64 by default; float32 to feed a PointCloud2).
        The arithmetic is float64 either way.
    out : ndarray, shape (N, 3), optional
        Where to write the result (any float dtype, may be a strided view).

    Returns
    -------
    ndarray, shape (N, 3)
        The points in the base frame.

    """
    uv_1_px, uv_2_px = _check_pair(uv_1, uv_2)
    centres = pair_principal_points(principal_point_1, principal_point_2)
    points = _output(out, uv_1_px.shape[0], dtype, 'out', 3)
    _run_blocks(rig, uv_1_px, uv_2_px, points, None, None, False, centres)
    return points


def triangulate(rig: NormalStereoRig, uv_1: ArrayLike, uv_2: ArrayLike, *, signed: bool = True,
                principal_point_1: ArrayLike = _ZERO2, principal_point_2: ArrayLike = _ZERO2,
                dtype: DTypeLike = np.float64, out: Optional[np.ndarray] = None,
                disparity_out: Optional[np.ndarray] = None,
                epipolar_error_out: Optional[np.ndarray] = None) -> StereoTriangulation:
    """
    Triangulate pairs by (18), with disparity, epipolar error and validity.

    Parameters
    ----------
    rig : NormalStereoRig
        The rig constants.
    uv_1, uv_2 : array_like, shape (N, 2)
        Image coordinates in camera 1 and camera 2 along ``(i, j)``, relative
        to ``principal_point_1`` / ``principal_point_2``; float32 or float64.
    signed : bool, optional
        True (default): the signed epipolar-projected disparity
        ``δ_s = (p1 - p2) · e`` (maximum likelihood under isotropic pixel
        noise; ``δ_s <= 0`` is behind the rig or at infinity, invalid).
        False: the paper's ``δ = |p1 - p2|``.
    principal_point_1, principal_point_2 : array_like, shape (2,), optional
        Principal points subtracted from ``uv_1`` / ``uv_2`` (default 0).
    dtype : numpy dtype, optional
        dtype of ``points`` (float64 by default). Disparity and epipolar
        error are float64.
    out : ndarray, shape (N, 3), optional
        Where to write the points.
    disparity_out, epipolar_error_out : ndarray, shape (N,), optional
        Where to write the disparity and the epipolar error (any float
        dtype, may be strided views, e.g. columns of a message buffer).

    Returns
    -------
    StereoTriangulation
        Points (NaN rows where not valid), disparity, epipolar error, valid.

    """
    uv_1_px, uv_2_px = _check_pair(uv_1, uv_2)
    centres = pair_principal_points(principal_point_1, principal_point_2)
    n = uv_1_px.shape[0]
    points = _output(out, n, dtype, 'out', 3)
    disparity = _output(disparity_out, n, np.float64, 'disparity_out', 0)
    epipolar_error = _output(epipolar_error_out, n, np.float64, 'epipolar_error_out', 0)
    _run_blocks(rig, uv_1_px, uv_2_px, points, disparity, epipolar_error, signed, centres)
    # A pair is valid when 0 < δ < inf and ε is finite: then all four inputs
    # were finite (e, e⊥ span the image plane) and the point is in front.
    valid = disparity > 0.0
    valid &= disparity < np.inf
    valid &= np.abs(epipolar_error) < np.inf
    if not valid.all():
        points[~valid] = np.nan
    return StereoTriangulation(points=points, disparity=disparity,
                               epipolar_error=epipolar_error, valid=valid)


def project(rig: NormalStereoRig, points: ArrayLike, *, camera: int = 1) -> np.ndarray:
    """
    Project base-frame points into camera 1 or 2 (the forward model).

    ``p = d M (r_P - K) / (ζ0 · (r_P - K))``.

    Parameters
    ----------
    rig : NormalStereoRig
        The rig constants.
    points : array_like, shape (N, 3)
        Points in the base frame.
    camera : {1, 2}, optional
        Which camera's centre to project through.

    Returns
    -------
    ndarray, shape (N, 2)
        Image coordinates relative to the principal point, along ``(i, j)``.
        Points with ``ζ0 · (r_P - K) <= 0`` (behind the camera) raise.

    Raises
    ------
    ValueError
        On a wrong shape, an unknown camera, or a point not in front of the
        camera.

    """
    if camera not in (1, 2):
        raise ValueError(f'camera must be 1 or 2, got {camera!r}')
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f'points must have shape (N, 3), got {points.shape}')
    center = rig.center_1 if camera == 1 else rig.center_2
    rel = points - center
    depth = rel @ rig.optical_axis
    if not np.all(depth > 0.0):
        bad = int(np.flatnonzero(~(depth > 0.0))[0])
        raise ValueError(
            f'point {bad} {points[bad].tolist()} is not in front of camera {camera} '
            f'(depth along the optical axis {depth[bad]:.6g})')
    return rig.focal_length * (rel @ rig.image_from_base.T) / depth[:, None]


def triangulate_photogrammetric(center_1: ArrayLike, baseline: float, focal_length: float,
                                uv_1: ArrayLike, uv_2: ArrayLike) -> np.ndarray:
    """
    Triangulate by the classical photogrammetric formula (the baseline).

    Valid only for a level rig aligned with the base frame: both cameras
    at the same height looking along -Z, image x along the base, the base
    along +X (camera 2 at ``center_1 + (B, 0, 0)``). With ``(x', y')`` in
    camera 1 and ``x''`` in camera 2, ``m = B / (x' - x'')``::

        X = X_K1 + m x',   Y = Y_K1 - m y',   Z = Z_K1 - B d / (x' - x'')

    Camera 1 gives the position, camera 2 only the scale.

    Parameters
    ----------
    center_1 : array_like, shape (3,)
        Projection centre of camera 1.
    baseline : float
        Base length ``B``.
    focal_length : float
        Focal distance ``d`` in image units.
    uv_1, uv_2 : array_like, shape (N, 2)
        Image coordinates in camera 1 and camera 2 (only x of camera 2 used).

    Returns
    -------
    ndarray, shape (N, 3)
        The points; non-finite where ``x' == x''``.

    """
    k1 = _vector3(center_1, 'center_1')
    uv_1_px, uv_2_px = _check_pair(uv_1, uv_2)
    uv_1_px = uv_1_px.astype(np.float64, copy=False)
    uv_2_px = uv_2_px.astype(np.float64, copy=False)
    with np.errstate(divide='ignore', invalid='ignore'):
        m = float(baseline) / (uv_1_px[:, 0] - uv_2_px[:, 0])
    out = np.empty((uv_1_px.shape[0], 3))
    out[:, 0] = k1[0] + m * uv_1_px[:, 0]
    out[:, 1] = k1[1] - m * uv_1_px[:, 1]
    out[:, 2] = k1[2] - m * float(focal_length)
    return out
